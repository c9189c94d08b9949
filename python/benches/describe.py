"""What larc.describe costs against the global stage of `larc run` on the same frames, and the
overhead of one call on one frame, measured in one process.

    python python/benches/describe.py [--frames 200] [--repeat 5]

Needs the extension built in release (`maturin develop --release -m python/Cargo.toml`, or
`pip install ./python`) and the Gardens Point frames in ../shared. The global stage's time is
the `wall_s` larc.run records for `global/day_left` (reading the frames table, decoding every
JPEG to luma, the shift-HOG descriptors, writing the table); describe on the same JPEG bytes
does the same work on frames already in memory, and on decoded arrays the descriptors alone.
Exits with 1 when describe on the JPEG bytes costs more than 1.10 × the stage.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np

import larc

SHARED = pathlib.Path(__file__).resolve().parents[2].parent / "shared"


def median_time(f, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    folder = SHARED / "datasets" / "gardens_point_walking" / "day_left"
    files = sorted(folder.glob("Image*.jpg"))[: args.frames]
    if len(files) < args.frames:
        print(f"{folder}: {len(files)} frames, {args.frames} wanted", file=sys.stderr)
        return 2
    n = len(files)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        frames = tmp / "day_left"
        frames.mkdir()
        for f in files:
            (frames / f.name).symlink_to(f)
        pipe = tmp / "p.toml"
        pipe.write_text(
            f'profile = "robust"\n[inputs.day_left]\npath = "{frames}"\n'
            '[roles]\nvocabulary = []\nreference = ["day_left"]\nqueries = ["day_left"]\n'
        )
        stage = []
        for i in range(args.repeat):
            run = larc.run(pipe, out=tmp / f"run{i}")
            stage.append(next(x["wall_s"] for x in run.nodes if x["name"] == "global/day_left"))
        stage_s = statistics.median(stage)

    jpeg = [f.read_bytes() for f in files]
    grey = [larc.read_image(f, mode="gray") for f in files]
    rgb = [larc.read_image(f) for f in files]
    larc.describe(jpeg[:4])  # warm up (thread pool, tables)
    bytes_s = median_time(lambda: larc.describe(jpeg), args.repeat)
    grey_s = median_time(lambda: larc.describe(grey), args.repeat)
    rgb_s = median_time(lambda: larc.describe(rgb), args.repeat)

    # One frame per call, every frame: the per-call overhead is what a call costs beyond the
    # frame's share of a batch call.
    one_s = median_time(lambda: [larc.describe(g) for g in grey], args.repeat) / n
    tiny = np.zeros((16, 16), np.uint8)
    tiny_s = median_time(lambda: [larc.describe(tiny) for _ in range(1000)], args.repeat) / 1000

    ms = lambda s: f"{s * 1e3:8.1f} ms"  # noqa: E731
    per = lambda s: f"{s / n * 1e3:6.2f} ms/frame"  # noqa: E731
    print(f"{n} Gardens Point day_left frames (960×540 JPEG), shift-HOG, {args.repeat} repeats, medians")
    print(f"larc run, global stage (frames table → descriptors table) {ms(stage_s)}  {per(stage_s)}")
    print(f"larc.describe, JPEG bytes (decode + describe)             {ms(bytes_s)}  {per(bytes_s)}  {bytes_s / stage_s:.2f} × the stage")
    print(f"larc.describe, grey arrays (describe only)                {ms(grey_s)}  {per(grey_s)}  {grey_s / stage_s:.2f} × the stage")
    print(f"larc.describe, RGB arrays (luma + describe)               {ms(rgb_s)}  {per(rgb_s)}  {rgb_s / stage_s:.2f} × the stage")
    print(f"one call per grey frame                                   {one_s * 1e3:8.3f} ms/call (batch: {grey_s / n * 1e3:.3f} ms/frame; overhead {max(one_s - grey_s / n, 0) * 1e6:.0f} µs/call)")
    print(f"one call on a 16×16 image                                 {tiny_s * 1e6:8.0f} µs/call")
    if bytes_s > 1.10 * stage_s:
        print(f"describe on JPEG bytes costs {bytes_s / stage_s:.2f} × the stage, more than 1.10 ×", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
