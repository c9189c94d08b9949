"""larc.run is `larc run`: the same metrics on examples/gardens_point.toml, its tables as
pyarrow tables, its report, progress through logging, and Ctrl-C honoured."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

import pyarrow as pa
import pytest

import larc
from conftest import REPO, cli, frames, linked_folder, pipeline

EXAMPLE = "examples/gardens_point.toml"


@pytest.fixture(scope="module")
def example_runs(tmp_path_factory, recordings, larc_bin):
    """examples/gardens_point.toml run by the command and by Python, from the repository root
    as its paths ask (the thesis profile: DoG keypoints, histograms, words, TF-IDF, HMM)."""
    tmp = tmp_path_factory.mktemp("example")
    cli(larc_bin, "run", EXAMPLE, "--out", tmp / "cli", cwd=REPO)
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        records = []
        handler = logging.Handler()
        handler.emit = records.append
        logger = logging.getLogger("larc")
        logger.addHandler(handler)
        logger.setLevel(logging.DEBUG)
        py = larc.run(EXAMPLE, out=tmp / "py")
        logger.removeHandler(handler)
    finally:
        os.chdir(cwd)
    return {"cli": larc.open_run(tmp / "cli"), "py": py, "log": records}


def test_run_gives_the_commands_metrics(example_runs):
    cli_run, py = example_runs["cli"], example_runs["py"]
    assert py.metrics == cli_run.metrics
    assert set(py.metrics["larc"]) == {"day_right", "night_right"}
    assert py.metrics["kidnap"] is not None
    # Every table is the command's, byte for byte (tables name their inputs relative to the
    # run folder, so two folders hold the same bytes).
    assert py.tables() == cli_run.tables()
    for name in py.tables():
        assert (py.path / f"{name}.parquet").read_bytes() == (cli_run.path / f"{name}.parquet").read_bytes(), name


def test_tables_and_nodes(example_runs):
    py = example_runs["py"]
    scores = py.table("scores/day_right")
    assert isinstance(scores, pa.Table) and scores.num_rows > 0
    assert scores.schema.metadata[b"larc.table"] == b"scores"
    assert py.table("location_index").num_rows == 200
    with pytest.raises(larc.LarcError, match=r"no table `scores/day_middle`; its tables: "):
        py.table("scores/day_middle")
    computed = {n["name"]: n for n in py.nodes}
    assert computed["scores/day_right"]["status"] == "computed"
    assert computed["scores/day_right"]["wall_s"] > 0
    reopened = larc.open_run(py.path)
    assert reopened.metrics == py.metrics
    assert {n["name"] for n in reopened.nodes} == set(computed)


def test_progress_goes_to_logging(example_runs):
    records = example_runs["log"]
    messages = [r.getMessage() for r in records]
    assert all(r.name == "larc" for r in records)
    assert any("computed in" in m and r.levelno == logging.INFO for m, r in zip(messages, records))
    assert any(m.startswith("keypoints: started") for m in messages)
    assert any(r.levelno == logging.DEBUG for r in records), "counts at DEBUG"


def test_report(example_runs):
    index = example_runs["py"].report()
    assert index.name == "index.html" and index.is_file()
    assert list(index.parent.glob("*.png"))


def test_a_rerun_reuses_and_set_acts(tmp_path, gardens, monkeypatch):
    inputs = {
        "day_left": linked_folder(tmp_path / "day_left", frames(gardens / "day_left", 16)),
        "day_right": linked_folder(tmp_path / "day_right", frames(gardens / "day_right", 16)),
    }
    pipe = pipeline(tmp_path / "p.toml", inputs, "day_left", ["day_right"], "robust")
    first = larc.run(pipe, out=tmp_path / "run")
    again = larc.run(pipe, out=tmp_path / "run")
    assert {n["status"] for n in again.nodes} == {"reused"}
    assert again.metrics == first.metrics
    other = larc.run(pipe, out=tmp_path / "other", set={"global.shift_hog.width_px": 64, "hmm.steps": 4})
    assert json.loads(other.table("global/day_left").schema.metadata[b"larc.params"])["shift_hog"]["width_px"] == 64
    assert len(other.metrics["larc"]["day_right"]["accuracy"]) == 4
    baseline = larc.run(pipe, out=tmp_path / "baseline", profile="baseline")
    assert baseline.table("thumbnail/day_left").column("channel")[0].as_py() == "thumbnail"


def test_ctrl_c_stops_a_run(tmp_path, recordings):
    """SIGINT during a run: KeyboardInterrupt within a batch, no temporary file left, the run
    folder usable (a rerun completes)."""
    script = textwrap.dedent(
        f"""
        import signal, sys, larc
        # A child started in the background of a shell without job control inherits SIGINT
        # ignored, and Python then keeps it ignored: the test is of larc, not of its launcher.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            larc.run({EXAMPLE!r}, out={str(tmp_path / 'run')!r})
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(3)
        print("finished", flush=True)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Into the keypoints of day_left: decoding is done, several batches are left.
    deadline = time.time() + 300
    while not (tmp_path / "run" / "keypoints").is_dir() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    sent = time.time()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, (out, err)
    assert out.strip() == "interrupted"
    assert time.time() - sent < 30, "stopped at the next batch, not at the end of the run"
    left = [p for p in (tmp_path / "run").rglob("*") if p.name.endswith(".tmp") or p.name == ".lock"]
    assert not left, left
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert "keypoints/day_left" not in manifest["artifacts"]
