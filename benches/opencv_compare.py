#!/usr/bin/env python3
"""Side-by-side check against OpenCV's pyramidal LK (a developer tool, not part of CI).

Usage: pip install opencv-python-headless numpy
       dispwatch generate NAME DIR          # any sequence from `dispwatch generate --list`
       python3 benches/opencv_compare.py DIR [DIR ...]

For each sequence it tracks every target the way OpenCV is usually used for displacement
monitoring: goodFeaturesToTrack in the region of frame 0, calcOpticalFlowPyrLK (21x21 window,
3 levels, the defaults) from frame 0 to every frame k (no drift), the median of the points that
report status 1, and the reference region subtracted when the sequence has one. Then it runs
`dispwatch analyze` on the same folder and prints both errors against truth.csv.
"""
import csv, math, os, re, subprocess, sys

import cv2
import numpy as np


def opts(seq_dir):
    text = open(os.path.join(seq_dir, "sequence.txt")).read()
    line = [l for l in text.splitlines() if l.startswith("analyze options:")][0]
    return line.split(":", 1)[1].split()


def rois(o):
    out, ref = [], None
    for i, a in enumerate(o):
        if a == "--roi":
            out.append(tuple(int(v) for v in o[i + 1].split(",")))
        if a == "--reference-roi":
            ref = tuple(int(v) for v in o[i + 1].split(","))
    return out, ref


def truth(seq_dir):
    t = {}
    for r in csv.DictReader(open(os.path.join(seq_dir, "truth.csv"))):
        t[(int(r["frame"]), int(r["target"]))] = (float(r["dx_px"]), float(r["dy_px"]), r["occluded"] == "1")
    return t


def opencv_track(frames, roi, chained=False):
    """From frame 0 to each frame k, or (chained) frame to frame, accumulating."""
    x, y, w, h = roi
    mask = np.zeros_like(frames[0])
    mask[y:y + h, x:x + w] = 255
    p0 = cv2.goodFeaturesToTrack(frames[0], 16, 0.01, 8, mask=mask)
    res = [(0.0, 0.0, True)]
    prev, pprev = frames[0], p0
    for f in frames[1:]:
        src, ps = (prev, pprev) if chained else (frames[0], p0)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(src, f, ps, None, winSize=(21, 21), maxLevel=3)
        if chained:
            prev, pprev = f, p1
        good = st.ravel() == 1
        if not good.any():
            res.append((float("nan"), float("nan"), False))
            continue
        d = (p1[good] - p0[good]).reshape(-1, 2)
        res.append((float(np.median(d[:, 0])), float(np.median(d[:, 1])), True))
    return res


def errors(tracks, rtrack, t):
    e = []
    for i, tr in enumerate(tracks):
        for k, (dx, dy, ok) in enumerate(tr):
            tx, ty, occ = t[(k, i)]
            if occ or k == 0:
                continue
            if rtrack:
                dx -= rtrack[k][0]
                dy -= rtrack[k][1]
            e.append(math.hypot(dx - tx, dy - ty))
    return e


def score(errs):
    errs = [e for e in errs if not math.isnan(e)]
    if not errs:
        return "   -      -  "
    return f"{math.sqrt(sum(e * e for e in errs) / len(errs)):8.4f} {max(errs):8.4f}"


def h264_round_trip(seq):
    """The frames of `seq` through libx264 (CRF 23, yuv420p, GOP 60) and back, as PNGs in a
    temporary copy of the folder (truth.csv and sequence.txt copied), like `bench accuracy`."""
    import shutil, tempfile
    out = tempfile.mkdtemp(prefix="dispwatch-h264-")
    for f in ("truth.csv", "sequence.txt"):
        shutil.copy(os.path.join(seq, f), out)
    mkv = os.path.join(out, "v.mkv")
    subprocess.run(["ffmpeg", "-y", "-loglevel", "error", "-framerate", "30", "-i", os.path.join(seq, "frame_%05d.png"),
                    "-c:v", "libx264", "-crf", "23", "-g", "60", "-keyint_min", "60", "-sc_threshold", "0",
                    "-pix_fmt", "yuv420p", mkv], check=True)
    subprocess.run(["ffmpeg", "-y", "-loglevel", "error", "-i", mkv, "-pix_fmt", "gray",
                    "-start_number", "0", os.path.join(out, "frame_%05d.png")], check=True)
    os.remove(mkv)
    return out


def main():
    exe = os.environ.get("DISPWATCH", "target/release/dispwatch")
    print(f"| sequence | OpenCV from frame 0: RMS, max px | OpenCV frame to frame: RMS, max px | dispwatch: RMS, max px |")
    print("|---|---|---|---|")
    for seq in sys.argv[1:]:
        if open(os.path.join(seq, "sequence.txt")).read().startswith("h264"):
            seq = h264_round_trip(seq)
        o = opts(seq)
        targets, ref = rois(o)
        files = sorted(f for f in os.listdir(seq) if f.endswith(".png"))
        frames = [cv2.imread(os.path.join(seq, f), cv2.IMREAD_GRAYSCALE) for f in files]
        t = truth(seq)
        e_cv = errors([opencv_track(frames, r) for r in targets], opencv_track(frames, ref) if ref else None, t)
        e_ch = errors([opencv_track(frames, r, True) for r in targets], opencv_track(frames, ref, True) if ref else None, t)
        out = subprocess.run([exe, "analyze", seq, *o, "--quiet"], capture_output=True, text=True, check=True).stdout
        e_dw = []
        for r in csv.DictReader(out.splitlines()):
            k, i = int(r["frame"]), int(r["target"])
            tx, ty, occ = t[(k, i)]
            if occ or k == 0 or r["status"] == "lost":
                continue
            e_dw.append(math.hypot(float(r["dx_px"]) - tx, float(r["dy_px"]) - ty))
        name = open(os.path.join(seq, "sequence.txt")).read().split(":", 1)[0]
        print(f"| {name} | {score(e_cv)} | {score(e_ch)} | {score(e_dw)} |")


if __name__ == "__main__":
    main()
