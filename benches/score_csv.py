#!/usr/bin/env python3
"""Scores a `dispwatch analyze` CSV against a generated sequence's truth.csv (a developer tool,
not part of CI; the standard library only).

Usage: python3 benches/score_csv.py OUT.csv DIR/truth.csv [LABEL]

Prints, over the samples that claim a value (ok or suspect): the RMS radial error, the RMS
claimed sigma_px, their ratio (measured / claimed), the share of ok samples, how many ok
samples are more than 0.1 px off and the largest error of an ok sample.
"""
import csv
import math
import sys


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out, truth = sys.argv[1], sys.argv[2]
    label = sys.argv[3] if len(sys.argv) > 3 else out
    with open(truth, newline="") as f:
        t = {
            (int(r["frame"]), int(r["target"])): (float(r["dx_px"]), float(r["dy_px"]))
            for r in csv.DictReader(f)
        }
    e2, s2, ok, off, n, max_ok = [], [], 0, 0, 0, 0.0
    with open(out, newline="") as f:
        for r in csv.DictReader(f):
            k = (int(r["frame"]), int(r["target"]))
            if k not in t or r["status"] == "lost" or not r["dx_px"]:
                continue
            e = math.hypot(float(r["dx_px"]) - t[k][0], float(r["dy_px"]) - t[k][1])
            n += 1
            e2.append(e * e)
            s = float(r["sigma_px"]) if r["sigma_px"] else float("nan")
            if math.isfinite(s):
                s2.append(s * s)
            if r["status"] == "ok":
                ok += 1
                max_ok = max(max_ok, e)
                off += e > 0.1
    if n == 0:
        sys.exit(f"{out}: no sample claims a value")
    rms = math.sqrt(sum(e2) / len(e2))
    srms = math.sqrt(sum(s2) / len(s2)) if s2 else float("nan")
    print(
        f"{label}: rms {rms:.4f} px, sigma {srms:.4f} px, measured/claimed {rms / srms:.2f}, "
        f"ok {100 * ok / n:.1f} %, {off} ok off > 0.1 px, max ok {max_ok:.4f} px, {n} samples"
    )


if __name__ == "__main__":
    main()
