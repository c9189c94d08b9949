"""The filter and the metrics on a score matrix written by numpy (an external descriptor's)
equal `larc filter` and `larc metrics` on the same matrix written as a scores table."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import larc
from conftest import cli, cli_json, frames


def external_descriptor(files):
    """A descriptor larc does not have, in numpy: each frame's luma averaged into 24×12 blocks,
    zero-mean and unit-norm (a stand-in for NetVLAD or AnyLoc)."""
    out = []
    for f in files:
        g = larc.read_image(f, mode="gray").astype(np.float64)
        h, w = g.shape
        g = g[: h - h % 12, : w - w % 24]
        blocks = g.reshape(12, g.shape[0] // 12, 24, g.shape[1] // 24).mean(axis=(1, 3)).ravel()
        blocks -= blocks.mean()
        out.append(blocks / np.linalg.norm(blocks))
    return np.asarray(out)


@pytest.fixture(scope="module")
def matrix(gardens):
    """day_right (queries) against day_left (the map): exp-sharpened cosine similarities."""
    q = external_descriptor(frames(gardens / "day_right", 200))
    r = external_descriptor(frames(gardens / "day_left", 200))
    cos = q @ r.T
    return np.exp(8.0 * (cos - cos.max(axis=1, keepdims=True)))


SCHEMA = pa.schema(
    [
        pa.field("query_traversal", pa.string(), nullable=False),
        pa.field("query", pa.uint32(), nullable=False),
        pa.field("location", pa.uint32(), nullable=False),
        pa.field("location_traversal", pa.string(), nullable=False),
        pa.field("location_frame", pa.uint32(), nullable=False),
        pa.field("score", pa.float64(), nullable=False),
        pa.field("rank", pa.uint32(), nullable=False),
    ]
)


def numpy_scores_table(m, query="day_right", reference="day_left"):
    """The matrix as a scores table, built here with numpy and pyarrow (the layout of
    schemas/src/scores.rs: every pair, ranked per query by score, then location)."""
    n_q, n_l = m.shape
    cols = {k: [] for k in SCHEMA.names}
    for i in range(n_q):
        order = np.lexsort((np.arange(n_l), -m[i]))
        cols["query_traversal"] += [query] * n_l
        cols["query"].append(np.full(n_l, i, np.uint32))
        cols["location"].append(order.astype(np.uint32))
        cols["location_traversal"] += [reference] * n_l
        cols["location_frame"].append(order.astype(np.uint32))
        cols["score"].append(m[i, order])
        cols["rank"].append(np.arange(1, n_l + 1, dtype=np.uint32))
    for k in ("query", "location", "location_frame", "score", "rank"):
        cols[k] = np.concatenate(cols[k])
    meta = {
        "larc.table": "scores",
        "larc.schema_version": "1",
        "larc.traversals": json.dumps({query: n_q}),
        "larc.locations": json.dumps([{"traversal": reference, "first_frame": 0, "width": 1, "count": n_l}]),
    }
    return pa.table(cols, schema=SCHEMA.with_metadata(meta))


def data(table):
    """A table's columns as Python values (its metadata, which names files, left out)."""
    return {name: table.column(name).to_pylist() for name in table.schema.names}


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory, matrix, larc_bin):
    tmp = tmp_path_factory.mktemp("scores")
    s = tmp / "scores.parquet"
    pq.write_table(numpy_scores_table(matrix), s)
    p, learned = tmp / "posteriors.parquet", tmp / "learned.parquet"
    cli(larc_bin, "filter", "--scores", s, "--out", p)
    cli(larc_bin, "filter", "--scores", s, "--out", learned, "--learn")
    return {
        "scores": s,
        "posteriors": larc.read_table(p),
        "learned": larc.read_table(learned),
        "lar": cli_json(larc_bin, "metrics", "--scores", s, "--tolerance", 2, "--json"),
        "larc": cli_json(larc_bin, "metrics", "--posteriors", p, "--scores", s, "--tolerance", 2, "--json"),
    }


def test_filter_of_a_matrix_equals_larc_filter(matrix, cli_results):
    post = larc.filter(matrix, query="day_right", reference="day_left")
    # The route run, and a run of 10 steps from every start (shorter near the end).
    runs = 200 + sum(min(10, 200 - start) for start in range(200))
    assert post.table.num_rows == cli_results["posteriors"].num_rows == runs
    assert data(post.table) == data(cli_results["posteriors"])
    # The scores it filtered are the table numpy wrote.
    assert data(post.scores) == data(pq.read_table(cli_results["scores"]))
    assert data(larc.scores_table(matrix, query="day_right", reference="day_left")) == data(post.scores)
    route = post.route()
    assert route["argmax"].shape == (200,)


def test_filter_of_a_table_equals_larc_filter(matrix, cli_results):
    post = larc.filter(larc.read_table(cli_results["scores"]))
    assert data(post.table) == data(cli_results["posteriors"])


def test_metrics_equal_larc_metrics(matrix, cli_results):
    post = larc.filter(matrix, query="day_right", reference="day_left")
    m = larc.metrics(post, ground_truth=2)
    assert m["lar"] == cli_results["lar"]
    assert m["larc"] == cli_results["larc"]
    # LA-RC beats the single-image match on this route, as the thesis' filter should.
    assert m["larc"]["recall_at_1"] > m["lar"]["recall_at_1"] > 0.05
    # Scores alone: LA-R; a posteriors table with its scores: both.
    assert larc.metrics(matrix, ground_truth=2, query="day_right", reference="day_left") == {"lar": cli_results["lar"]}
    both = larc.metrics(cli_results["posteriors"], scores=larc.read_table(cli_results["scores"]), ground_truth=2)
    assert both == m


def test_a_match_matrix_is_ground_truth(matrix, cli_results):
    i, j = np.indices(matrix.shape)
    truth = np.abs(i - j) <= 2
    post = larc.filter(matrix, query="day_right", reference="day_left")
    m = larc.metrics(post, ground_truth=truth)
    for section in ("lar", "larc"):
        for key in ("recall_at_1", "recall_at_5", "roc_auc", "pr_auc", "accuracy", "mean_entropy"):
            if key in cli_results[section]:
                assert m[section][key] == cli_results[section][key], (section, key)


def test_hmm_parameters_act_as_larc_filters_flags(matrix, cli_results, tmp_path, larc_bin):
    learned = larc.filter(matrix, query="day_right", reference="day_left", hmm={"learn": True})
    assert data(learned.table) == data(cli_results["learned"])
    assert learned.learned is not None and learned.learned["iterations"] > 0
    p = tmp_path / "p.parquet"
    cli(larc_bin, "filter", "--scores", cli_results["scores"], "--out", p, "--transition", "0.5,0.5", "--steps", 4)
    given = larc.filter(matrix, query="day_right", reference="day_left", hmm={"transition": [0.5, 0.5], "steps": 4})
    assert data(given.table) == data(pq.read_table(p))
    assert data(given.table) != data(cli_results["posteriors"])
