"""Shared pieces of the Python package's tests: the real data in ../shared, the larc binary
the results are compared with, and small helpers to run it and to lay out inputs."""

from __future__ import annotations

import json
import os
import pathlib
import struct
import subprocess
import zlib

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
GARDENS = SHARED / "datasets" / "gardens_point_walking"
MCAP = SHARED / "fixtures" / "mcap"


def _required() -> bool:
    return os.environ.get("LARC_REQUIRE_SHARED") == "1"


def _missing(what: str):
    if _required():
        pytest.fail(f"{what} (LARC_REQUIRE_SHARED=1: CI must run these tests)")
    pytest.skip(what)


@pytest.fixture(scope="session")
def gardens() -> pathlib.Path:
    """The Gardens Point Walking frames (../shared/datasets/gardens_point_walking)."""
    if not (GARDENS / "day_left" / "Image000.jpg").is_file():
        _missing(f"the shared Gardens Point data is not at {GARDENS} (put ../shared next to the repository)")
    return GARDENS


@pytest.fixture(scope="session")
def recordings() -> pathlib.Path:
    """The Gardens Point recordings (../shared/fixtures/mcap) examples/gardens_point.toml reads."""
    if not (MCAP / "gardens_point_day_left.mcap").is_file():
        _missing(f"the shared recordings are not at {MCAP} (put ../shared next to the repository)")
    return MCAP


@pytest.fixture(scope="session")
def larc_bin() -> pathlib.Path:
    """The larc command: $LARC_BIN, else target/release/larc or target/debug/larc."""
    given = os.environ.get("LARC_BIN")
    candidates = [pathlib.Path(given)] if given else [REPO / "target" / p / "larc" for p in ("release", "debug")]
    for c in candidates:
        if c.is_file():
            return c
    _missing(f"no larc binary at {', '.join(map(str, candidates))}: build it with `cargo build -p larc` or set LARC_BIN")


def cli(larc_bin, *args, cwd=None, check=True):
    """Runs the larc command; its result (stdout, stderr, returncode)."""
    done = subprocess.run([str(larc_bin), "--quiet", *map(str, args)], cwd=cwd, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise AssertionError(f"larc {' '.join(map(str, args))} failed:\n{done.stderr}")
    return done


def cli_json(larc_bin, *args, cwd=None):
    return json.loads(cli(larc_bin, *args, cwd=cwd).stdout)


def frames(folder: pathlib.Path, count: int):
    """The first `count` JPEG files of a Gardens Point traversal, in order."""
    files = sorted(folder.glob("Image*.jpg"))[:count]
    assert len(files) == count, f"{folder} has {len(files)} frames, {count} wanted"
    return files


def linked_folder(dst: pathlib.Path, files) -> pathlib.Path:
    """A folder of symbolic links to `files` (an image-folder input without copying the data)."""
    dst.mkdir(parents=True)
    for f in files:
        (dst / f.name).symlink_to(f)
    return dst


def write_png(path: pathlib.Path, image: np.ndarray):
    """A lossless PNG of a uint8 H×W×3 array, written with zlib alone (8-bit RGB, no filter),
    so that larc reads exactly these pixels back."""
    h, w, c = image.shape
    assert c == 3 and image.dtype == np.uint8
    raw = b"".join(b"\x00" + image[y].tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 1)) + chunk(b"IEND", b""))


def pipeline(path: pathlib.Path, inputs: dict, reference: str, queries, profile: str, extra: str = "") -> pathlib.Path:
    """A pipeline file over image folders."""
    lines = [f'profile = "{profile}"', ""]
    for name, folder in inputs.items():
        lines += [f"[inputs.{name}]", f'path = "{folder}"', ""]
    vocabulary = f'["{reference}"]' if profile in ("thesis", "fused") else "[]"
    roles = [
        f"vocabulary = {vocabulary}",
        f'reference = ["{reference}"]',
        "queries = [" + ", ".join(f'"{q}"' for q in queries) + "]",
    ]
    lines += ["[roles]", *roles, "", extra]
    path.write_text("\n".join(lines))
    return path


def bits(a: np.ndarray) -> np.ndarray:
    """The bit patterns of a float array, for bit-for-bit comparisons."""
    a = np.ascontiguousarray(a)
    return a.view(np.uint32 if a.dtype == np.float32 else np.uint64)
