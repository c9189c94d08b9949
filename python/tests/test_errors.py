"""Bad inputs raise clear errors: wrong dtypes and shapes, NaN and negative scores, an empty
map, unknown channels and parameters; larc's own errors carry the command's messages."""

from __future__ import annotations

import json
import re

import numpy as np
import pyarrow.parquet as pq
import pytest

import larc
from conftest import REPO, cli, frames


@pytest.fixture(scope="module")
def image(gardens):
    return larc.read_image(frames(gardens / "day_left", 1)[0], mode="gray")


def test_images_of_the_wrong_dtype_or_shape(image):
    with pytest.raises(TypeError, match=r"dtype float32; larc takes uint8 images"):
        larc.describe(image.astype(np.float32))
    with pytest.raises(TypeError, match=r"images\[1\] has dtype int64"):
        larc.describe([image, image.astype(np.int64)])
    with pytest.raises(ValueError, match=r"shape \(540, 960, 4\).*drop the alpha"):
        larc.describe(np.zeros((540, 960, 4), np.uint8))
    with pytest.raises(ValueError, match=r"shape \(960,\)"):
        larc.describe(image[0])
    with pytest.raises(ValueError, match=r"shape \(0, 960\): an image needs at least one pixel"):
        larc.describe(image[:0])
    with pytest.raises(ValueError, match=r"shape \(2, 540, 960\).*a\[\.\.\., None\]"):
        larc.describe(np.stack([image, image]))
    with pytest.raises(ValueError, match=r"images\[0\] is a stack of 2 images"):
        larc.describe([np.stack([image, image])[..., None]])
    with pytest.raises(TypeError, match=r"images\[0\] is a str"):
        larc.describe(["Image000.jpg"])
    with pytest.raises(larc.LarcError, match=r"neither a JPEG nor a PNG"):
        larc.describe(b"GIF89a not an image")
    with pytest.raises(ValueError, match=r"no images to describe"):
        larc.describe([])


def test_channels_and_parameters(image):
    with pytest.raises(ValueError, match=r"unknown channel `sift`; larc's channels: shift_hog, thumbnail, regional, thesis"):
        larc.describe(image, channel="sift")
    assert larc.CHANNELS == ("shift_hog", "thumbnail", "regional", "thesis")
    with pytest.raises(larc.LarcError, match=r"unknown field `widht_px`, expected one of"):
        larc.describe(image, params={"widht_px": 64})
    with pytest.raises(larc.LarcError, match=r"global parameter `width_px` = 100"):
        larc.describe(image, params={"width_px": 100})
    with pytest.raises(ValueError, match=r"output `pandas`"):
        larc.describe(image, output="pandas")
    with pytest.raises(ValueError, match=r"channel thesis .*\(output=\"arrow\"\)"):
        larc.describe(image, channel="thesis", output="numpy")
    with pytest.raises(ValueError, match=r"channel thesis compares images by visual words"):
        larc.similarity(image, image, channel="thesis")
    with pytest.raises(larc.LarcError, match=r"normalise: .*z_exp"):
        larc.similarity(image, image, normalise="z-score")
    with pytest.raises(TypeError, match=r"float64 matrix; descriptors are float32"):
        larc.similarity(np.zeros((2, 1152)), image)
    with pytest.raises(larc.LarcError, match=r"descriptor|expected|cells"):
        larc.similarity(np.zeros((2, 10), np.float32), image)


def test_an_empty_map():
    with pytest.raises(ValueError, match=r"references: the map is empty"):
        larc.similarity(np.zeros((8, 8), np.uint8), [])
    with pytest.raises(larc.LarcError, match=r"scores has no columns: the map is empty"):
        larc.filter(np.zeros((10, 0)))
    with pytest.raises(larc.LarcError, match=r"scores has no rows"):
        larc.metrics(np.zeros((0, 10)), ground_truth=2)


def test_bad_scores():
    m = np.ones((5, 6))
    m[3, 4] = np.nan
    with pytest.raises(larc.LarcError, match=r"scores\[3, 4\]: score NaN is not a finite, non-negative number"):
        larc.filter(m)
    m[3, 4] = -0.5
    with pytest.raises(larc.LarcError, match=r"scores\[3, 4\]: score -0.5 is not a finite, non-negative number"):
        larc.metrics(m, ground_truth=1)
    with pytest.raises(TypeError, match=r"dtype int64; a score matrix is float64 or float32"):
        larc.filter(np.ones((5, 6), np.int64))
    with pytest.raises(ValueError, match=r"shape \(5,\); a score matrix is 2-D"):
        larc.filter(np.ones(5))
    with pytest.raises(TypeError, match=r"scores is a list"):
        larc.filter([[1.0, 2.0]])
    with pytest.raises(larc.LarcError, match=r"unknown field `transtion`"):
        larc.filter(np.ones((5, 6)), hmm={"transtion": [0.5, 0.5]})
    with pytest.raises(larc.LarcError, match=r"jump"):
        larc.filter(np.ones((5, 6)), hmm={"jump": 2.0})
    with pytest.raises(larc.LarcError, match=r"give exactly one ground truth"):
        larc.metrics(np.ones((5, 6)), ground_truth={})
    with pytest.raises(TypeError, match=r"match matrix is a 2-D boolean array"):
        larc.metrics(np.ones((5, 6)), ground_truth=np.ones((5, 6)))


def test_a_nan_in_a_scores_table_is_the_commands_error(tmp_path, larc_bin):
    """The same table through the command and through Python: the same message, the table named
    by its path there and by the argument here."""
    table = larc.scores_table(np.ones((4, 5)), query="q", reference="r")
    scores = table.column("score").to_numpy().copy()
    scores[7] = np.nan
    bad = table.set_column(table.schema.get_field_index("score"), table.schema.field("score"), [scores])
    bad = bad.replace_schema_metadata(table.schema.metadata)
    path = tmp_path / "bad.parquet"
    pq.write_table(bad, path)
    done = cli(larc_bin, "filter", "--scores", path, "--out", tmp_path / "p.parquet", check=False)
    assert done.returncode == 1
    message = done.stderr.strip().removeprefix("error: ")
    assert str(path) in message and "not a finite, non-negative number" in message
    with pytest.raises(larc.LarcError) as e:
        larc.filter(bad)
    assert str(e.value) == message.replace(str(path), "scores")


def test_run_errors_are_the_commands(tmp_path, larc_bin, monkeypatch):
    monkeypatch.chdir(tmp_path)
    done = cli(larc_bin, "run", "missing.toml", "--out", "r", check=False)
    with pytest.raises(larc.LarcError) as e:
        larc.run("missing.toml", out="r")
    assert str(e.value) == done.stderr.strip().removeprefix("error: ")
    example = REPO / "examples" / "gardens_point.toml"
    done = cli(larc_bin, "run", example, "--out", "r", "--set", "keypoints.keypionts=5", check=False)
    with pytest.raises(larc.LarcError) as e:
        larc.run(example, out="r", set={"keypoints.keypionts": 5})
    assert str(e.value) == done.stderr.strip().removeprefix("error: ")
    assert "keypionts" in str(e.value)
    with pytest.raises(ValueError, match=r"profile 'fast': expected one of robust, thesis, baseline, fused"):
        larc.run(example, out="r", profile="fast")
    with pytest.raises(larc.LarcError, match=r"not a run folder"):
        larc.open_run(tmp_path)
    with pytest.raises(larc.LarcError, match=r"not a run folder"):
        larc.Localizer(tmp_path)
