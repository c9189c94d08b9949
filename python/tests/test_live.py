"""larc.Localizer is `larc localize` without Zenoh: fed a query traversal's frames in order,
its estimates are the run's offline `route` run, step for step."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

import larc
from conftest import frames, linked_folder, pipeline

N = 40


@pytest.fixture(scope="module")
def maps(tmp_path_factory, gardens):
    tmp = tmp_path_factory.mktemp("live")
    inputs = {
        "day_left": linked_folder(tmp / "day_left", frames(gardens / "day_left", N)),
        "day_right": linked_folder(tmp / "day_right", frames(gardens / "day_right", N)),
    }
    out = {}
    for profile in ("robust", "thesis"):
        pipe = pipeline(tmp / f"{profile}.toml", inputs, "day_left", ["day_right"], profile)
        out[profile] = larc.run(pipe, out=tmp / profile)
    return out


def route(run):
    t = pq.read_table(run.path / "posteriors" / "day_right.parquet").to_pydict()
    rows = [i for i, r in enumerate(t["run"]) if r == "route"]
    return {k: [t[k][i] for i in rows] for k in ("argmax", "argmax_frame", "probability", "entropy", "peak_entropy")}


@pytest.mark.parametrize("profile,how", [("robust", "gray"), ("thesis", "bytes")])
def test_estimates_are_the_offline_route_run(maps, gardens, profile, how):
    run = maps[profile]
    loc = larc.Localizer(run)  # a Run is its folder's path
    # The thesis filters with its [hmm] as given; the robust profile with the band it learned.
    assert loc.locations == N and ("[hmm]" if profile == "thesis" else "learned") in loc.hmm
    offline = route(run)
    for step, f in enumerate(frames(gardens / "day_right", N)):
        # The robust map describes the JPEG's luma; the thesis map its colour and luma: bytes
        # give both exactly as the run decoded them.
        image = larc.read_image(f, mode="gray") if how == "gray" else f.read_bytes()
        e = loc.observe(image)
        assert isinstance(e, larc.Estimate)
        assert (e.seq, e.frame_index) == (step, step)
        assert e.location == offline["argmax"][step]
        assert e.reference_traversal == "day_left" and e.reference_frame == offline["argmax_frame"][step]
        # The robust profile's fused observation is summed in another order live than in the
        # offline kernel: the same to within rounding (as `larc localize` is, tested to 1e-12).
        assert e.probability == pytest.approx(offline["probability"][step], rel=1e-12, abs=0)
        assert e.entropy == pytest.approx(offline["entropy"][step], rel=1e-12, abs=1e-12)
        assert e.peak_entropy == pytest.approx(offline["peak_entropy"][step], rel=1e-12, abs=1e-12)
        assert e.top[0][0] == e.location and e.top[0][3] == e.probability
        assert (e.keypoints > 0) == (profile == "thesis")
    # Back to the uniform belief: the first estimate again.
    loc.reset()
    first = frames(gardens / "day_right", 1)[0]
    again = loc.observe(larc.read_image(first, mode="gray") if how == "gray" else first.read_bytes())
    assert again.seq == 0 and again.probability == pytest.approx(offline["probability"][0], rel=1e-12, abs=0)


def test_predicting_across_lost_frames_moves_the_belief(maps, gardens):
    files = frames(gardens / "day_right", 12)
    a, b = larc.Localizer(maps["robust"].path), larc.Localizer(maps["robust"].path)
    for f in files[:6]:
        image = larc.read_image(f, mode="gray")
        a.observe(image)
        b.observe(image)
    b.predict(frames=3)
    ea, eb = a.observe(larc.read_image(files[6], mode="gray")), b.observe(larc.read_image(files[9], mode="gray"))
    assert (ea.frame_index, eb.frame_index) == (6, 9)
    assert eb.location != ea.location or eb.probability != ea.probability


def test_observe_takes_one_image(maps):
    loc = larc.Localizer(maps["robust"].path)
    with pytest.raises(ValueError, match=r"observe takes one image, not 2"):
        loc.observe(np.zeros((2, 64, 64, 1), np.uint8))
    with pytest.raises(TypeError, match=r"dtype float64"):
        loc.observe(np.zeros((64, 64)))


def test_a_kidnapped_robot_is_found_again(maps, gardens):
    """The route's second half, then the robot carried back to its start: the default
    relocalises within a few frames; relocalise_after=None is the filter alone."""
    files = frames(gardens / "day_right", N)
    order = list(range(N // 2, N)) + list(range(N // 2))
    half = N // 2
    images = [larc.read_image(files[i], mode="gray") for i in order]

    def run(loc):
        return [loc.observe(im) for im in images]

    def settled_after(est, start, window=5):
        ok = [abs(e.reference_frame - order[i]) <= 2 for i, e in enumerate(est)]
        return next((i - start for i in range(start, len(est) - window) if all(ok[i:i + window])), None)

    found = run(larc.Localizer(maps["robust"].path))
    relocalised = [i for i, e in enumerate(found) if e.relocalised]
    assert relocalised and min(relocalised) >= half, relocalised
    found_after = settled_after(found, half)
    assert found_after is not None and found_after <= 10, found_after
    assert all(e.lost_evidence >= 0 for e in found)

    # Without relocalisation only the learned jump term finds the robot, later if at all.
    lost = run(larc.Localizer(maps["robust"].path, relocalise_after=None))
    assert not any(e.relocalised for e in lost)
    lost_after = settled_after(lost, half)
    assert lost_after is None or lost_after > found_after, (found_after, lost_after)


def test_the_relocaliser_says_what_it_weighs_under(maps):
    # A thesis map's filter is not calibrated: its query scores are, at load.
    assert "calibration of day_right's scores, learned at load" in larc.Localizer(maps["thesis"].path).relocalise
    assert "calibration learned from day_right" in larc.Localizer(maps["robust"].path).relocalise
    assert larc.Localizer(maps["thesis"].path, relocalise_after=None).relocalise is None


def test_a_threshold_that_is_not_positive_is_refused(maps):
    with pytest.raises(larc.LarcError, match=r"relocalise_after"):
        larc.Localizer(maps["robust"].path, relocalise_after=0.0)


@pytest.fixture(scope="module")
def whole_route(tmp_path_factory, gardens):
    """A robust map of all of day_left (the default's channels, calibrated from day_right), and
    day_right's frames."""
    tmp = tmp_path_factory.mktemp("whole")
    files = {t: frames(gardens / t, 200) for t in ("day_left", "day_right")}
    inputs = {t: linked_folder(tmp / t, f) for t, f in files.items()}
    pipe = pipeline(tmp / "robust.toml", inputs, "day_left", ["day_right"], "robust")
    return larc.run(pipe, out=tmp / "robust"), [larc.read_image(f, mode="gray") for f in files["day_right"]]


def test_kidnaps_from_anywhere_to_anywhere_on_the_route_are_found_again(whole_route):
    """Beyond the one kidnap of the e2e tests: 30 frames on the route, then carried to each of
    several other places, forwards and back. Nothing relocalises before the move, and every
    move is found again, most within the 10 frames issue 26 asks for."""
    run, images = whole_route
    found = {}
    for a in (60, 100, 140, 180):
        for b in (0, 40, 80, 120, 150):
            if abs(a - b) < 30:
                continue
            order = list(range(a - 30, a)) + list(range(b, min(b + 40, 200)))
            loc = larc.Localizer(run.path)
            est = [loc.observe(images[i]) for i in order]
            early = [i for i in range(30) if est[i].relocalised]
            assert not early, f"{a} → {b}: relocalised at {early} before the move"
            ok = [abs(e.reference_frame - order[i]) <= 2 for i, e in enumerate(est)]
            found[(a, b)] = next((i - 30 for i in range(30, len(est) - 5) if all(ok[i:i + 5])), None)
    print("frames to recover:", found)
    missed = [k for k, v in found.items() if v is None]
    assert not missed, f"never found again: {missed} ({found})"
    within = sorted(found.values())
    assert within[len(within) // 2] <= 10, f"frames to recover, sorted: {within}"
