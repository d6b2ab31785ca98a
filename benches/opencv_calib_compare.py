#!/usr/bin/env python3
"""Dev-only: dispwatch's checkerboard detection and camera calibration beside OpenCV's.

Not run in CI. Needs OpenCV for Python and a built dispwatch:

    python3 -m venv /tmp/cvenv && /tmp/cvenv/bin/pip install opencv-python-headless numpy
    cargo build --release
    /tmp/cvenv/bin/python benches/opencv_calib_compare.py \
        --dispwatch target/release/dispwatch [IMAGES...]

Without IMAGES it uses OpenCV's sample photographs left01..left14.jpg (9x6 inner corners,
25 mm squares) from /usr/share/doc/opencv-doc/examples/data (Debian `opencv-doc`; or
`apt-get download opencv-doc && dpkg -x opencv-doc_*.deb x` and pass --data-dir).

Prints, per image: whether each detector found the board, the RMS residual of a homography
fitted to each one's corners after undistorting them with OpenCV's calibration of the whole set
(the lower, the closer the corners are to a flat board seen through that lens), and the RMS
distance between the two corner sets (dispwatch's `--corners-out` against `cornerSubPix`).
Then both calibrations (camera matrix, k1 k2 p1 p2 k3, RMS) side by side.
"""

import argparse
import glob
import os
import re
import subprocess
import sys
import tempfile

import cv2
import numpy as np


def opencv_corners(path, cols, rows):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(img, (cols, rows), None)
    if not ok:
        return img.shape[::-1], None
    c = cv2.cornerSubPix(
        img, c, (11, 11), (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001))
    return img.shape[::-1], c.reshape(-1, 2)


def homography_rms(obj, pts, k, d):
    und = cv2.undistortPoints(pts.reshape(-1, 1, 2), k, d, P=k).reshape(-1, 2)
    h, _ = cv2.findHomography(obj[:, :2], und, 0)
    proj = cv2.perspectiveTransform(obj[:, :2].reshape(-1, 1, 2), h).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((proj - und) ** 2, axis=1))))


def dispwatch_single(exe, path, cols, rows, sq, yml, corners_csv):
    """dispwatch's homography RMS (after OpenCV's undistortion) and its refined corners."""
    if os.path.exists(corners_csv):
        os.remove(corners_csv)
    r = subprocess.run(
        [exe, "calibrate", "--checkerboard", f"{cols}x{rows}", "--square-mm", str(sq),
         "--distortion", yml, "--corners-out", corners_csv, path],
        capture_output=True, text=True)
    m = re.search(r"fit to a flat board: ([0-9.]+) px RMS", r.stdout)
    corners = None
    if os.path.exists(corners_csv):
        corners = np.loadtxt(corners_csv, delimiter=",", skiprows=1)[:, 2:4]
    return (float(m.group(1)) if m else None), corners


def corner_distance_rms(a, b):
    """RMS distance between two detections of one board, each corner of `a` paired with the
    nearest of `b` (the two detectors may number the board from different corners)."""
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2))
    return float(np.sqrt(np.mean(d.min(axis=1) ** 2)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("images", nargs="*")
    ap.add_argument("--dispwatch", default="target/release/dispwatch")
    ap.add_argument("--data-dir", default="/usr/share/doc/opencv-doc/examples/data")
    ap.add_argument("--board", default="9x6")
    ap.add_argument("--square-mm", type=float, default=25.0)
    a = ap.parse_args()
    cols, rows = map(int, a.board.lower().split("x"))
    images = a.images or sorted(glob.glob(os.path.join(a.data_dir, "left[0-9][0-9].jpg")))
    if not images:
        sys.exit("no images: pass them or --data-dir")
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * a.square_mm

    found = []
    size = None
    for p in images:
        size, c = opencv_corners(p, cols, rows)
        found.append(c)
    ok = [c is not None for c in found]
    rms, k, d, _, _ = cv2.calibrateCamera(
        [obj] * sum(ok), [c.astype(np.float32) for c in found if c is not None], size, None, None)
    with tempfile.TemporaryDirectory() as tmp:
        yml = os.path.join(tmp, "opencv.yml")
        fs = cv2.FileStorage(yml, cv2.FILE_STORAGE_WRITE)
        fs.write("camera_matrix", k)
        fs.write("distortion_coefficients", d)
        fs.release()
        print(f"{'image':<14} {'OpenCV found':>12} {'dispwatch found':>15} "
              f"{'OpenCV H-RMS px':>15} {'dispwatch H-RMS px':>18} {'corner dist RMS px':>18}")
        dists, h_ocv, h_ours, ours_all = [], [], [], []
        for p, c in zip(images, found):
            ocv = homography_rms(obj, c, k, d) if c is not None else None
            ours, mine = dispwatch_single(
                a.dispwatch, p, cols, rows, a.square_mm, yml, os.path.join(tmp, "c.csv"))
            dist = None
            if mine is not None:
                ours_all.append(mine.astype(np.float32))
            if c is not None and mine is not None:
                dist = corner_distance_rms(mine, c)
                dists.append(dist)
                if ours is not None:
                    h_ocv.append(ocv)
                    h_ours.append(ours)
            f = lambda v: "-" if v is None else f"{v:.3f}"
            print(f"{os.path.basename(p):<14} {str(c is not None):>12} {str(ours is not None):>15} "
                  f"{f(ocv):>15} {f(ours):>18} {f(dist):>18}")
        if dists:
            print(f"found by both: {len(dists)}; corner distance RMS median {np.median(dists):.3f} px, "
                  f"max {max(dists):.3f} px; homography RMS median OpenCV {np.median(h_ocv):.3f} px, "
                  f"dispwatch {np.median(h_ours):.3f} px")
        out = os.path.join(tmp, "cam.toml")
        r = subprocess.run(
            [a.dispwatch, "calibrate", "--checkerboard", a.board, "--square-mm",
             str(a.square_mm), *images, "--out", out], capture_output=True, text=True)
    print()
    print("OpenCV calibrateCamera:")
    print(f"  fx {k[0,0]:.2f} fy {k[1,1]:.2f} cx {k[0,2]:.2f} cy {k[1,2]:.2f}")
    print("  k1 k2 p1 p2 k3 = " + " ".join(f"{v:+.5f}" for v in d.ravel()[:5]))
    print(f"  RMS {rms:.3f} px over {sum(ok)} views")
    if len(ours_all) >= 2:
        rms2, k2, d2, _, _ = cv2.calibrateCamera(
            [obj] * len(ours_all), ours_all, size, None, None)
        print("OpenCV calibrateCamera on dispwatch's corners:")
        print(f"  fx {k2[0,0]:.2f} fy {k2[1,1]:.2f} cx {k2[0,2]:.2f} cy {k2[1,2]:.2f}")
        print("  k1 k2 p1 p2 k3 = " + " ".join(f"{v:+.5f}" for v in d2.ravel()[:5]))
        print(f"  RMS {rms2:.3f} px over {len(ours_all)} views")
    print("dispwatch calibrate:")
    for line in r.stdout.splitlines():
        if line.startswith(("camera matrix", "distortion", "reprojection", "coverage")):
            print("  " + line)
    if r.returncode != 0:
        print("  failed: " + r.stderr.strip())


if __name__ == "__main__":
    main()
