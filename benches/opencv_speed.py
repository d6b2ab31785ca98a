#!/usr/bin/env python3
"""The OpenCV-on-Python baseline of `dispwatch bench e2e` (which runs this file itself; a
developer tool, not part of CI).

It does what `dispwatch analyze` does, the way OpenCV is usually driven for displacement
monitoring: read every frame as grey (a folder of images with cv2.imread, sorted by name, or
a video with cv2.VideoCapture), goodFeaturesToTrack in the region of frame 0 (16 points),
calcOpticalFlowPyrLK from frame 0 to every frame k (21x21 window, 3 levels), the median of the
points with status 1, one CSV line per frame.

Usage: pip install opencv-python-headless numpy
       python3 benches/opencv_speed.py INPUT X,Y,W,H
Prints: frames=N loop_s=S   (S: the wall time from the first read to the last line)
"""
import os
import sys
import time

import cv2
import numpy as np


def frames(path):
    if os.path.isdir(path):
        exts = (".pgm", ".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")
        for name in sorted(os.listdir(path)):
            if name.lower().endswith(exts):
                yield cv2.imread(os.path.join(path, name), cv2.IMREAD_GRAYSCALE)
    else:
        cap = cv2.VideoCapture(path)
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def main():
    path = sys.argv[1]
    x, y, w, h = (int(v) for v in sys.argv[2].split(","))
    t0 = time.perf_counter()
    out = open(os.devnull, "w")
    it = frames(path)
    f0 = next(it)
    mask = np.zeros_like(f0)
    mask[y:y + h, x:x + w] = 255
    p0 = cv2.goodFeaturesToTrack(f0, 16, 0.01, 8, mask=mask)
    n = 1
    for f in it:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(f0, f, p0, None, winSize=(21, 21), maxLevel=3)
        good = st.ravel() == 1
        if good.any():
            d = (p1[good] - p0[good]).reshape(-1, 2)
            dx, dy = float(np.median(d[:, 0])), float(np.median(d[:, 1]))
        else:
            dx = dy = float("nan")
        out.write(f"{n},{dx:.6f},{dy:.6f}\n")
        n += 1
    print(f"frames={n} loop_s={time.perf_counter() - t0:.6f}")


if __name__ == "__main__":
    main()
