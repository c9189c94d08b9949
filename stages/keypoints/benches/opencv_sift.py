#!/usr/bin/env python3
"""Times OpenCV's SIFT detector, single-threaded, on every PNG of a folder.

The reference of larc's keypoints benchmark (issue 3): `cv2.SIFT_create().detect` with default
settings (which doubles the image first, as Lowe does) and `cv2.setNumThreads(1)`.
Prints one JSON line: {"ms_per_frame": median, "frames": n, "keypoints_mean": m, "opencv": version}.

Usage: opencv_sift.py DIR [REPEATS]   (install: pip install opencv-python-headless)
"""
import json
import os
import statistics
import sys
import time

import cv2


def main() -> None:
    folder = sys.argv[1]
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    cv2.setNumThreads(1)
    names = sorted(n for n in os.listdir(folder) if n.endswith(".png"))
    images = [cv2.imread(os.path.join(folder, n), cv2.IMREAD_GRAYSCALE) for n in names]
    if not images or any(img is None for img in images):
        sys.exit(f"{folder}: no readable PNG images")
    sift = cv2.SIFT_create()
    sift.detect(images[0], None)  # warm-up
    times = []
    counts = []
    for _ in range(repeats):
        for img in images:
            start = time.perf_counter()
            kps = sift.detect(img, None)
            times.append((time.perf_counter() - start) * 1000.0)
            counts.append(len(kps))
    print(
        json.dumps(
            {
                "ms_per_frame": statistics.median(times),
                "frames": len(images),
                "keypoints_mean": statistics.mean(counts),
                "opencv": cv2.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
