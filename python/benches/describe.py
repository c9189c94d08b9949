"""What larc.describe costs against the global stage of `larc run` on the same frames, and the
overhead of one call on one frame, measured in one process.

    python python/benches/describe.py [--frames 200] [--repeat 7]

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    folder = SHARED / "datasets" / "gardens_point_walking" / "day_left"
    files = sorted(folder.glob("Image*.jpg"))[: args.frames]
    if len(files) < args.frames:
        print(f"{folder}: {len(files)} frames, {args.frames} wanted", file=sys.stderr)
        return 2
    n = len(files)
    jpeg = [f.read_bytes() for f in files]
    grey = [larc.read_image(f, mode="gray") for f in files]
    rgb = [larc.read_image(f) for f in files]
    tiny = np.zeros((16, 16), np.uint8)
    larc.describe(jpeg[:4])  # warm up (thread pool, tables)

    def timed(f):
        t = time.perf_counter()
        f()
        return time.perf_counter() - t

    # Rounds that interleave the stage and the calls, so that a change in the machine's load
    # (it is shared) falls on all of them alike; medians over the rounds.
    times = {k: [] for k in ("stage", "bytes", "grey", "rgb", "one", "tiny")}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        folder = tmp / "day_left"
        folder.mkdir()
        for f in files:
            (folder / f.name).symlink_to(f)
        pipe = tmp / "p.toml"
        pipe.write_text(
            f'profile = "robust"\n[inputs.day_left]\npath = "{folder}"\n'
            '[roles]\nvocabulary = []\nreference = ["day_left"]\nqueries = ["day_left"]\n'
        )
        for i in range(args.repeat):
            run = larc.run(pipe, out=tmp / f"run{i}")
            times["stage"].append(next(x["wall_s"] for x in run.nodes if x["name"] == "global/day_left"))
            times["bytes"].append(timed(lambda: larc.describe(jpeg)))
            times["grey"].append(timed(lambda: larc.describe(grey)))
            times["rgb"].append(timed(lambda: larc.describe(rgb)))
            times["one"].append(timed(lambda: [larc.describe(g) for g in grey]) / n)
            times["tiny"].append(timed(lambda: [larc.describe(tiny) for _ in range(1000)]) / 1000)
    m = {k: statistics.median(v) for k, v in times.items()}
    stage_s = m["stage"]

    def line(what, s):
        return f"{what:<58} {s * 1e3:8.1f} ms  {s / n * 1e3:6.2f} ms/frame  {s / stage_s:.2f} × the stage"

    print(f"{n} Gardens Point day_left frames (960×540 JPEG), shift-HOG, {args.repeat} interleaved rounds, medians")
    print(f"{'larc run, global stage (frames table → descriptors table)':<58} {stage_s * 1e3:8.1f} ms  {stage_s / n * 1e3:6.2f} ms/frame")
    print(line("larc.describe, JPEG bytes (decode + describe: the same work)", m["bytes"]))
    print(line("larc.describe, grey arrays (describe only)", m["grey"]))
    print(line("larc.describe, RGB arrays (copy, luma, describe)", m["rgb"]))
    print(f"{'one call per frame (grey 960×540), 200 calls':<58} {m['one'] * 1e3:8.3f} ms/call")
    print(f"{'one call on a 16×16 image (the fixed cost of a call)':<58} {m['tiny'] * 1e6:8.0f} µs/call")

    # RGB against the same work: raw rgb8 frames (RTAB-Map's recording), which the stage turns
    # into luma as describe does RGB arrays.
    mcap = SHARED / "fixtures" / "mcap" / "rtabmap_raw_rgb8.mcap"
    if mcap.is_file():
        raw = {"stage": [], "rgb": []}
        with tempfile.TemporaryDirectory() as tmp:
            tmp = pathlib.Path(tmp)
            pipe = tmp / "rgb.toml"
            pipe.write_text(
                f'profile = "robust"\n[inputs.rtab]\npath = "{mcap}"\n'
                '[roles]\nvocabulary = []\nreference = ["rtab"]\nqueries = ["rtab"]\n'
            )
            frames = None
            for i in range(args.repeat):
                run = larc.run(pipe, out=tmp / f"run{i}")
                raw["stage"].append(next(x["wall_s"] for x in run.nodes if x["name"] == "global/rtab"))
                if frames is None:
                    t = run.table("frames/rtab").to_pydict()
                    assert set(t["format"]) == {"rgb8"}
                    frames = [
                        np.frombuffer(d, np.uint8).reshape(h, w, 3)
                        for d, w, h in zip(t["data"], t["width"], t["height"])
                    ]
                raw["rgb"].append(timed(lambda: larc.describe(frames)))
        r = {k: statistics.median(v) for k, v in raw.items()}
        k = len(frames)
        h, w, _ = frames[0].shape
        print(f"{k} RTAB-Map frames ({w}×{h} raw rgb8), shift-HOG, {args.repeat} rounds, medians")
        print(f"{'larc run, global stage (frames table → descriptors table)':<58} {r['stage'] * 1e3:8.1f} ms  {r['stage'] / k * 1e3:6.2f} ms/frame")
        print(
            f"{'larc.describe, the same RGB arrays':<58} {r['rgb'] * 1e3:8.1f} ms  {r['rgb'] / k * 1e3:6.2f} ms/frame  "
            f"{r['rgb'] / r['stage']:.2f} × the stage"
        )
    if m["bytes"] > 1.10 * stage_s:
        print(f"describe on JPEG bytes costs {m['bytes'] / stage_s:.2f} × the stage, more than 1.10 ×", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
