#!/usr/bin/env python3
"""The vibration analysis against SciPy (a developer tool, not part of CI).

Usage: pip install scipy numpy
       dispwatch generate modal-random DIR        # or modal-free-decay, or any frame folder
       python3 benches/scipy_compare.py DIR [--dispwatch PATH]

It runs `dispwatch analyze DIR <the sequence's options> --out track.csv --spectrum spec.csv
--modes modes.csv` into a temporary folder, then
1. recomputes the Welch PSD of each target's dx and dy from track.csv with
   `scipy.signal.welch` (the same segment length 1024, 50 % overlap, Hann window, linear
   detrend per segment, density scaling) and prints the largest relative difference from
   dispwatch's spectrum over the bins within 8 decades of the peak (the two should agree to
   rounding: the same estimator);
2. runs a peak-picked frequency domain decomposition (FDD, Brincker 2001) on the same samples:
   the first singular value of the dx/dy cross-spectral matrix of every target, its peaks
   standing a decade above their surroundings (scipy.signal.find_peaks, prominence 1 in log10), and the half-power bandwidth of each peak
   for a damping; and prints those next to dispwatch's modes and, for the generated
   sequences, the truth.

Only samples with status ok are used; the script stops if a target has others (Welch on
gaps needs the hole handling that dispwatch does and SciPy does not).
"""
import argparse, csv, os, subprocess, sys, tempfile

import numpy as np
from scipy import signal

TRUTH = {
    "modal-free-decay": [(1.8, 0.01), (5.2, 0.02)],
    "modal-random": [(1.8, 0.02), (5.2, 0.02)],
}


def seq_options(seq_dir):
    text = open(os.path.join(seq_dir, "sequence.txt")).read()
    name = text.split(":", 1)[0].strip()
    line = [l for l in text.splitlines() if l.startswith("analyze options:")][0]
    return name, line.split(":", 1)[1].split()


def fps_of(opts):
    return float(opts[opts.index("--fps") + 1]) if "--fps" in opts else 30.0


def read_track(path):
    rows = list(csv.DictReader(open(path)))
    targets = sorted({int(r["target"]) for r in rows})
    out = {}
    for t in targets:
        rs = [r for r in rows if int(r["target"]) == t]
        bad = [r for r in rs if r["status"] != "ok"]
        if bad:
            sys.exit(f"target {t}: {len(bad)} samples not ok (first at frame {bad[0]['frame']})")
        out[t] = (np.array([float(r["dx_px"]) for r in rs]), np.array([float(r["dy_px"]) for r in rs]))
    return out


def read_spectrum(path):
    rows = list(csv.reader(open(path)))
    head, rows = rows[0], rows[1:]
    out = {}
    for r in rows:
        t = int(r[0])
        out.setdefault(t, []).append([float(v) for v in r[1:5]])
    return head, {t: np.array(v) for t, v in out.items()}


def fdd(channels, fs, nperseg=1024):
    n = len(channels)
    f, _ = signal.csd(channels[0], channels[0], fs=fs, nperseg=nperseg, window="hann", detrend="linear")
    g = np.zeros((len(f), n, n), dtype=complex)
    for i in range(n):
        for j in range(n):
            _, g[:, i, j] = signal.csd(channels[i], channels[j], fs=fs, nperseg=nperseg, window="hann", detrend="linear")
    s1 = np.array([np.linalg.svd(g[k], compute_uv=False)[0] for k in range(len(f))])
    band = (f >= 0.5) & (f <= min(12.0, 0.45 * fs))
    # Peaks of log s1 standing a decade above their surroundings (what one picks by eye).
    floor = np.median(s1[band])
    logs = np.log10(np.where(band, s1, floor))
    idx, _ = signal.find_peaks(logs, prominence=1.0)
    modes = []
    for k in sorted(idx, key=lambda k: -s1[k])[:4]:
        # Parabolic sub-bin frequency on log s1, half-power crossings for the damping.
        a, b, c = np.log(s1[k - 1 : k + 2])
        d = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) < 0 else 0.0
        fk = f[k] + d * (f[1] - f[0])
        half = s1[k] / 2
        lo = k
        while lo > 0 and s1[lo] > half:
            lo -= 1
        hi = k
        while hi < len(s1) - 1 and s1[hi] > half:
            hi += 1
        zeta = (f[hi] - f[lo]) / (2 * fk) if hi > lo else float("nan")
        modes.append((fk, zeta))
    return sorted(modes)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--dispwatch", default="dispwatch")
    a = ap.parse_args()
    name, opts = seq_options(a.dir)
    fs = fps_of(opts)
    with tempfile.TemporaryDirectory() as tmp:
        track, spec, modes = (os.path.join(tmp, n) for n in ("track.csv", "spec.csv", "modes.csv"))
        subprocess.run([a.dispwatch, "analyze", a.dir, *opts, "--quiet", "--out", track,
                        "--spectrum", spec, "--modes", modes], check=True)
        series = read_track(track)
        _, ours = read_spectrum(spec)
        our_modes = list(csv.DictReader(open(modes)))
    for t, (dx, dy) in series.items():
        for col, x in ((1, dx), (2, dy)):
            f, p = signal.welch(x, fs=fs, nperseg=1024, noverlap=512, window="hann", detrend="linear", scaling="density")
            mine = ours[t]
            if len(mine) != len(f):
                print(f"target {t}: {len(mine)} bins vs SciPy {len(f)} (record shorter than a segment?)")
                continue
            keep = p > p.max() * 1e-8
            rel = np.abs(mine[keep, col] - p[keep]) / p[keep]
            print(f"target {t} {'dx' if col == 1 else 'dy'}: Welch PSD vs scipy.signal.welch, "
                  f"{keep.sum()} bins: max relative difference {rel.max():.2e}, median {np.median(rel):.2e}")
    chans = [c for t in sorted(series) for c in series[t]]
    print("FDD (first singular value, peak-picked, half-power damping):")
    for fk, z in fdd(chans, fs):
        print(f"  {fk:.4f} Hz  damping {100 * z:.2f} %")
    print("dispwatch:")
    for m in our_modes:
        print(f"  target {m['target']}: {float(m['frequency_hz']):.4f} Hz +- {float(m['frequency_sd_hz']):.4f}  "
              f"damping {100 * float(m['damping'] or 'nan'):.2f} % ({m['damping_method']})")
    if name in TRUTH:
        print("truth: " + ", ".join(f"{f} Hz / {100 * z:.1f} %" for f, z in TRUTH[name]))


if __name__ == "__main__":
    main()
