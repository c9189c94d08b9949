"""describe and similarity on real Gardens Point frames equal the kernels' tables bit for bit:
the same frames through `larc run` (the command) give the global descriptors, the scores and
the thesis' descriptors the Python calls give."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

import larc
from conftest import bits, cli, frames, linked_folder, pipeline, write_png

# More than one batch of the kernels (32 frames), and not a multiple of it.
N = 40


@pytest.fixture(scope="module")
def jpegs(gardens):
    return {
        "day_left": frames(gardens / "day_left", N),  # 960×540 colour
        "night_right": frames(gardens / "night_right", N),  # 640×360, grey pixels in a colour JPEG
    }


def run_cli(larc_bin, tmp, inputs, profile):
    """`larc run` of a map (day_left) and a query traversal (night_right) over image folders."""
    pipe = pipeline(tmp / f"{profile}.toml", inputs, "day_left", ["night_right"], profile)
    out = tmp / f"run_{profile}"
    cli(larc_bin, "run", pipe, "--out", out)
    return out


@pytest.fixture(scope="module")
def jpeg_runs(tmp_path_factory, jpegs, larc_bin):
    tmp = tmp_path_factory.mktemp("channels")
    inputs = {t: linked_folder(tmp / t, fs) for t, fs in jpegs.items()}
    return {p: run_cli(larc_bin, tmp, inputs, p) for p in ("robust", "baseline")}


# Where a run keeps each channel's descriptors, and each channel's scores.
TABLE = {"shift_hog": "global", "regional": "regional", "thumbnail": "thumbnail"}


def scores_path(run, channel, profile, query):
    """The robust profile fuses its channels into scores/ and keeps each in channels/<name>/; the
    baseline's scores are its one channel's."""
    if profile == "robust":
        return run / "channels" / channel / f"{query}.parquet"
    return run / "scores" / f"{query}.parquet"


def table_values(path):
    t = pq.read_table(path)
    return np.asarray(t.column("values").to_pylist(), dtype=np.float32), t


def dense_scores(path, queries, locations):
    """A scores table as a (queries × locations) matrix."""
    t = pq.read_table(path).to_pydict()
    m = np.full((queries, locations), np.nan)
    m[t["query"], t["location"]] = t["score"]
    assert not np.isnan(m).any(), "every (query, location) pair has a row"
    return m


@pytest.mark.parametrize(
    "channel,profile", [("shift_hog", "robust"), ("regional", "robust"), ("thumbnail", "baseline")]
)
def test_describe_equals_the_global_stage_bit_for_bit(jpegs, jpeg_runs, channel, profile):
    run = jpeg_runs[profile]
    for t, files in jpegs.items():
        expected, table = table_values(run / TABLE[channel] / f"{t}.parquet")
        assert set(table.column("channel").to_pylist()) == {channel}
        # Encoded frames, decoded as the stage decodes them.
        from_bytes = larc.describe([f.read_bytes() for f in files], channel=channel)
        assert from_bytes.dtype == np.float32 and from_bytes.shape == expected.shape
        np.testing.assert_array_equal(bits(from_bytes), bits(expected))
        # Grey arrays: the JPEG's luma, which is what the stage describes.
        grey = [larc.read_image(f, mode="gray") for f in files]
        assert grey[0].dtype == np.uint8 and grey[0].ndim == 2
        np.testing.assert_array_equal(bits(larc.describe(grey, channel=channel)), bits(expected))
        # A stack (N×H×W×1) is a list.
        stack = np.stack(grey)[..., None]
        np.testing.assert_array_equal(bits(larc.describe(stack, channel=channel)), bits(expected))


def test_rgb_arrays_equal_the_stage_on_the_same_pixels(tmp_path, jpegs, larc_bin):
    """H×W×3 arrays are described as the stage describes RGB frames (a lossless PNG of them)."""
    rgb = {t: [larc.read_image(f) for f in fs[:12]] for t, fs in jpegs.items()}
    inputs = {}
    for t, images in rgb.items():
        folder = tmp_path / t
        folder.mkdir()
        for i, a in enumerate(images):
            write_png(folder / f"{i:03d}.png", a)
        inputs[t] = folder
    run = run_cli(larc_bin, tmp_path, inputs, "robust")
    for t, images in rgb.items():
        assert images[0].shape[2] == 3
        expected, _ = table_values(run / "global" / f"{t}.parquet")
        np.testing.assert_array_equal(bits(larc.describe(images)), bits(expected))
        # A non-contiguous view of the same pixels gives the same descriptors.
        flipped = [np.ascontiguousarray(a[:, ::-1])[:, ::-1] for a in images]
        assert not flipped[0].flags.c_contiguous
        np.testing.assert_array_equal(bits(larc.describe(flipped)), bits(expected))


@pytest.mark.parametrize(
    "channel,profile", [("shift_hog", "robust"), ("regional", "robust"), ("thumbnail", "baseline")]
)
def test_similarity_normalised_equals_the_scores_table(jpegs, jpeg_runs, channel, profile):
    run = jpeg_runs[profile]
    queries = [f.read_bytes() for f in jpegs["night_right"]]
    refs = [f.read_bytes() for f in jpegs["day_left"]]
    expected = dense_scores(scores_path(run, channel, profile, "night_right"), N, N)
    got = larc.similarity(queries, refs, channel=channel, normalise="z_exp")
    assert got.dtype == np.float64 and got.shape == (N, N)
    np.testing.assert_array_equal(bits(got), bits(expected))
    # Descriptors in, the same similarities out; raw similarities rank as the observations.
    dq = larc.describe(queries, channel=channel)
    dr = larc.describe(refs, channel=channel)
    raw = larc.similarity(dq, dr, channel=channel)
    assert raw.dtype == np.float32
    np.testing.assert_array_equal(bits(raw), bits(larc.similarity(queries, refs, channel=channel)))
    np.testing.assert_array_equal(np.argmax(raw, axis=1), np.argmax(expected, axis=1))
    # Another normalisation acts.
    soft = larc.similarity(dq, dr, channel=channel, normalise={"method": "softmax", "temperature": 0.5})
    np.testing.assert_allclose(soft.sum(axis=1), 1.0, rtol=1e-9)
    assert not np.array_equal(soft, got)


def test_channel_parameters_act(jpegs):
    images = [f.read_bytes() for f in jpegs["day_left"][:4]]
    default = larc.describe(images)
    assert default.shape == (4, 16 * 8 * 9)  # 128×64 pixels, 8-pixel cells, 9 bins
    small = larc.describe(images, params={"width_px": 64, "height_px": 32})
    assert small.shape == (4, 8 * 4 * 9)
    thumbs = larc.describe(images, channel="thumbnail", params={"width_px": 32, "height_px": 16})
    assert thumbs.shape == (4, 32 * 16)


def test_arrow_output_is_the_global_table(jpegs, jpeg_runs):
    table = larc.describe([f.read_bytes() for f in jpegs["day_left"]], output="arrow")
    stage = larc.open_run(jpeg_runs["robust"]).table("global/day_left")
    for column in ("frame_index", "keypoint", "channel", "values", "radius_px", "clipped", "grey"):
        assert table.column(column).to_pylist() == stage.column(column).to_pylist(), column
    meta = table.schema.metadata
    assert meta[b"larc.table"] == b"descriptors" and meta[b"larc.stage"] == b"global"
    assert meta[b"larc.params"] == stage.schema.metadata[b"larc.params"]


def test_thesis_channel_equals_keypoints_and_histograms(tmp_path, jpegs, larc_bin):
    files = jpegs["day_left"][:N]
    folder = linked_folder(tmp_path / "day_left", files)
    f, k, d = tmp_path / "frames.parquet", tmp_path / "keypoints.parquet", tmp_path / "descriptors.parquet"
    cli(larc_bin, "decode", folder, "--out", f)
    cli(larc_bin, "keypoints", "--frames", f, "--out", k)
    cli(larc_bin, "histograms", "--frames", f, "--keypoints", k, "--out", d)
    stage = pq.read_table(d)
    got = larc.describe([p.read_bytes() for p in files], channel="thesis")
    assert got.num_rows == stage.num_rows > N
    for column in ("frame_index", "keypoint", "channel", "radius_px", "clipped", "grey"):
        assert got.column(column).to_pylist() == stage.column(column).to_pylist(), column
    for a, b in zip(got.column("values").to_pylist(), stage.column("values").to_pylist()):
        np.testing.assert_array_equal(bits(np.asarray(a, np.float32)), bits(np.asarray(b, np.float32)))
    assert set(got.column("channel").to_pylist()) == {"colour", "edge", "texture"}
    # Its parameters act (fewer keypoints per frame).
    fewer = larc.describe([p.read_bytes() for p in files[:3]], channel="thesis", params={"keypoints": {"keypoints": 5}})
    assert max(fewer.column("keypoint").to_pylist()) == 4


def test_the_gil_is_released_while_larc_works(jpegs):
    """Python code runs on other threads while describe works: this thread ticks during the
    call (with the GIL held for the call, no tick could fall inside it)."""
    import threading
    import time

    images = [larc.read_image(f, mode="gray") for f in jpegs["day_left"]] * 4
    done = threading.Event()
    call = []

    def work():
        call.append(time.perf_counter())
        larc.describe(images)
        call.append(time.perf_counter())
        done.set()

    ticks = []
    t = threading.Thread(target=work)
    t.start()
    while not done.is_set():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    t.join()
    start, end = call
    inside = sum(start < tick < end for tick in ticks)
    assert inside >= 3, (inside, end - start)
