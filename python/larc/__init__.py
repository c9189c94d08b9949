"""larc from Python: visual location awareness for mobile robots.

A thin layer over larc's kernels (the Rust extension module ``larc._larc``): the functions
here compute nothing themselves; they call the same code as the ``larc`` command, and give
the same numbers and the same error messages.

- Runs and tables: :func:`run`, :func:`open_run`, :class:`Run`, :func:`read_table`.
- Channels on arrays: :func:`describe`, :func:`similarity`, :func:`read_image`.
- The filter and the metrics on anyone's scores: :func:`filter`, :func:`metrics`,
  :func:`scores_table`.
- Live: :class:`Localizer` and its :class:`Estimate`.

Progress goes to the ``logging`` logger ``"larc"`` (INFO: stages and notes, DEBUG: counts).
Long calls release the GIL and stop at the next batch on Ctrl-C (``KeyboardInterrupt``).
Errors of larc's are :class:`LarcError` (a ``ValueError``) with the ``larc`` command's message.
"""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

from . import _larc
from ._larc import Estimate, LarcError, Localizer

__all__ = [
    "CHANNELS",
    "Estimate",
    "LarcError",
    "Localizer",
    "Posteriors",
    "Run",
    "describe",
    "filter",
    "metrics",
    "open_run",
    "read_image",
    "read_table",
    "run",
    "scores_table",
    "similarity",
]

__version__: str = _larc.__version__

#: The descriptor channels :func:`describe` and :func:`similarity` know.
CHANNELS: tuple = tuple(_larc.CHANNELS)

PathLike = Union[str, "os.PathLike[str]"]

_PROFILES = ("robust", "thesis", "baseline", "fused")


def _json(value: Any) -> Optional[str]:
    """Parameters as JSON for the extension (numpy scalars and arrays as Python values)."""
    if value is None:
        return None

    def plain(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, os.PathLike):
            return os.fspath(o)
        raise TypeError(f"{type(o).__name__} is not a parameter value (numbers, strings, lists, dicts)")

    return json.dumps(value, default=plain)


def _toml(value: Any) -> str:
    """A Python value as the TOML value of ``--set section.key=value``."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not np.isfinite(value):
            raise ValueError(f"{value} is not a TOML number")
        return repr(value)
    if isinstance(value, (str, os.PathLike)):
        # JSON's escapes are TOML's, but for the \uD83D surrogate pairs of ensure_ascii.
        return json.dumps(os.fspath(value), ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml(str(k))} = {_toml(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"{type(value).__name__} is not a pipeline value (bool, number, string, list, dict)")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:  # pragma: no cover - pyarrow is a dependency of the package
        raise ImportError("larc's tables need pyarrow: pip install pyarrow") from e
    return pa, pq


def read_table(path: PathLike):
    """A larc table file as a ``pyarrow.Table``, with its provenance (the ``larc.*`` keys) as
    the schema's metadata.

    pyarrow takes a file's schema from its stored Arrow schema, which larc writes before the
    provenance is known (the provenance goes into the footer when the table is complete), so
    a plain ``pyarrow.parquet.read_table`` shows no ``larc.*`` keys; here they are put back.
    The metadata is what :func:`filter` and :func:`metrics` need of a table (``larc.locations``,
    ``larc.traversals``)."""
    _, pq = _pyarrow()
    table = pq.read_table(path)
    footer = pq.read_metadata(path).metadata or {}
    meta = {k: v for k, v in footer.items() if k != b"ARROW:schema"}
    meta.update(table.schema.metadata or {})
    return table.replace_schema_metadata(meta)


# --- Runs and tables -------------------------------------------------------------------


class Run:
    """A run folder (what ``larc run --out`` writes): its metrics, tables and report."""

    def __init__(self, path: PathLike, nodes: Optional[List[dict]] = None):
        self.path = pathlib.Path(path)
        if not (self.path / "manifest.json").is_file():
            raise LarcError(f"{self.path}: not a run folder (no manifest.json); give the folder `larc run --out` wrote")
        self._nodes = nodes

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    def __fspath__(self) -> str:
        """A Run is its folder's path: ``Localizer(run)``, ``os.fspath(run)``."""
        return os.fspath(self.path)

    @property
    def metrics(self) -> dict:
        """``metrics.json``: LA-R (``lar``) and LA-RC (``larc``) metrics per query traversal,
        the HMM models (``models``) and the kidnapping experiment (``kidnap``)."""
        path = self.path / "metrics.json"
        if not path.is_file():
            raise LarcError(f"{path}: no metrics yet (the run has not reached its metrics stage)")
        return json.loads(path.read_text())

    @property
    def nodes(self) -> List[dict]:
        """The run's artifacts: ``name``, ``stage``, ``status`` (computed, reused, copied; for
        an opened run, as recorded), ``rows`` and ``wall_s``, the seconds its stage took."""
        if self._nodes is not None:
            return list(self._nodes)
        manifest = json.loads((self.path / "manifest.json").read_text())
        return [
            {"name": name, "stage": a["stage"], "status": "recorded", "rows": a["rows"], "wall_s": a["wall_s"]}
            for name, a in manifest["artifacts"].items()
        ]

    def tables(self) -> List[str]:
        """Names of the run's tables, as :meth:`table` takes them (``scores/day_right``)."""
        return sorted(
            p.relative_to(self.path).with_suffix("").as_posix()
            for p in self.path.rglob("*.parquet")
            if not any(part.startswith(".") for part in p.relative_to(self.path).parts)
        )

    def table(self, name: str):
        """A table of the run as a ``pyarrow.Table`` (with larc's provenance as its schema's
        metadata): ``frames/day_left``, ``global/day_left``, ``scores/day_right``,
        ``posteriors/day_right``, ``location_index``, ``metrics``, … (see :meth:`tables`)."""
        rel = name if name.endswith(".parquet") else name + ".parquet"
        path = self.path / rel
        if not path.is_file():
            raise LarcError(f"{self.path}: no table `{name}`; its tables: {', '.join(self.tables()) or 'none'}")
        return read_table(path)

    def report(self, query: Optional[str] = None, start: Optional[int] = None) -> pathlib.Path:
        """Writes the report (``larc report``: the thesis' figures and a summary page) into
        ``RUN/report/`` and returns the path of its ``index.html``."""
        written = json.loads(_larc.report(os.fspath(self.path), query, start))
        return pathlib.Path(written["index_html"])


def run(
    pipeline: PathLike,
    *,
    out: PathLike,
    profile: Optional[str] = None,
    set: Optional[Mapping[str, Any]] = None,
) -> Run:
    """Runs a pipeline file into the run folder ``out``, as ``larc run PIPELINE --out OUT``.

    ``profile`` is ``--profile`` (fused, the default, robust, thesis, baseline); ``set`` maps
    ``"section.key"`` to a value, as ``--set section.key=value`` (``{"keypoints.regions": [4, 2]}``).
    Reruns reuse what is current. Relative paths are resolved from the working directory, as
    the command resolves them. Returns the :class:`Run`.
    """
    sets = []
    for key, value in (set or {}).items():
        if not isinstance(key, str):
            raise TypeError(f"set: keys are 'section.key' strings, not {type(key).__name__}")
        sets.append(f"{key}={_toml(value)}")
    if profile is not None:
        if profile not in _PROFILES:
            raise ValueError(f"profile {profile!r}: expected one of {', '.join(_PROFILES)}")
        sets.append(f"profile={profile}")
    report = json.loads(_larc.run_pipeline(os.fspath(pipeline), os.fspath(out), sets))
    return Run(report["run"], nodes=report["nodes"])


def open_run(path: PathLike) -> Run:
    """An existing run folder."""
    return Run(path)


# --- Channels on arrays ----------------------------------------------------------------


def read_image(source: Union[PathLike, bytes], *, mode: str = "rgb") -> np.ndarray:
    """An image file (or JPEG/PNG bytes) decoded as larc decodes recorded frames: an H×W×3
    ``uint8`` array (``mode="rgb"``) or H×W (``mode="gray"``, JPEG's own luma, as the
    grey channels see it)."""
    return _larc.read_image(source, mode)


def _table_from_stream(stream: np.ndarray):
    pa, _ = _pyarrow()
    return pa.ipc.open_stream(pa.py_buffer(stream)).read_all()


def describe(
    images: Any,
    *,
    channel: str = "shift_hog",
    params: Optional[Mapping[str, Any]] = None,
    output: Optional[str] = None,
):
    """Every image's descriptor in one of larc's channels.

    ``images``: numpy ``uint8`` arrays (H×W grey, H×W×3 RGB, H×W×1), a stack of them
    (N×H×W×3, N×H×W×1), a list of them, or JPEG/PNG bytes. ``channel``: one of
    :data:`CHANNELS`. ``params``: the channel's parameters, as in a pipeline file
    (``[global.shift_hog]`` for ``shift_hog``, ``[global.regional]`` for ``regional``,
    ``[global.thumbnail]`` for ``thumbnail``,
    ``{"keypoints": {...}, "histograms": {...}}`` for ``thesis``).

    Whole-image channels give a float32 matrix, one row per image (``output="numpy"``, the
    default), equal bit for bit to the ``values`` of ``global/<t>.parquet`` of a run on the
    same pixels (``regional/<t>.parquet`` for ``regional``); ``output="arrow"`` gives that table. The thesis channel (keypoints and
    their colour, edge and texture histograms) gives the descriptors table ``larc
    histograms`` writes.
    """
    kind, value = _larc.describe(images, channel, _json(params), output)
    return value if kind == "numpy" else _table_from_stream(value)


def similarity(
    queries: Any,
    references: Any,
    *,
    channel: str = "shift_hog",
    params: Optional[Mapping[str, Any]] = None,
    normalise: Union[None, str, Mapping[str, Any]] = None,
) -> np.ndarray:
    """The (queries × references) similarity matrix of a whole-image channel.

    ``queries`` and ``references`` are images (as :func:`describe` takes them) or the float32
    matrices :func:`describe` returned for the channel. Higher is more alike: shift-HOG's
    shifted correlation, the regional channel's mean best region match, the thumbnail's negated SAD (float32). With ``normalise``
    (``"z_exp"``, ``"softmax"`` or ``{"method": ..., "temperature": ...}``, as
    ``[global.normalise]``) each query's row becomes the observations the scores stage writes
    (float64): a robust run's ``scores/<q>.parquet`` as a matrix.
    """
    if isinstance(normalise, str):
        normalise = {"method": normalise}
    return _larc.similarity(queries, references, channel, _json(params), _json(normalise))


# --- The filter and the metrics on anyone's scores -------------------------------------


def _is_arrow(obj: Any) -> bool:
    try:
        import pyarrow as pa
    except ImportError:  # pragma: no cover
        return False
    return isinstance(obj, (pa.Table, pa.RecordBatch))


class _Workdir:
    """A temporary folder for the tables handed to the kernels, removed with its owner."""

    def __init__(self):
        self._dir = tempfile.TemporaryDirectory(prefix="larc-")
        self.path = pathlib.Path(self._dir.name)

    def file(self, name: str) -> pathlib.Path:
        return self.path / name


def _scores_file(scores: Any, work: _Workdir, query: Optional[str], reference: Optional[str]):
    """``scores`` (a matrix or a scores table) as a Parquet file in ``work``."""
    path = work.file("scores.parquet")
    if _is_arrow(scores):
        if query is not None or reference is not None:
            raise ValueError("query and reference name a score matrix's rows and columns; a scores table names its own traversals")
        _, pq = _pyarrow()
        pq.write_table(scores, path)
    else:
        _larc.write_matrix_scores(scores, os.fspath(path), query or "query", reference or "reference")
    return path


def scores_table(matrix: np.ndarray, *, query: str = "query", reference: str = "reference"):
    """A (queries × locations) score matrix as larc's scores table (a ``pyarrow.Table``):
    row ``i`` is frame ``i`` of traversal ``query``, column ``j`` location ``j`` (frame ``j`` of
    traversal ``reference``), every pair ranked per query. Write it with
    ``pyarrow.parquet.write_table`` for ``larc filter --scores`` and ``larc metrics``."""
    work = _Workdir()
    return read_table(_scores_file(matrix, work, query, reference))


class Posteriors:
    """The HMM filter's output (LA-RC): the posteriors table and the scores it filtered."""

    def __init__(self, work: _Workdir, hmm: dict, learned: Optional[dict]):
        self._work = work
        #: The posteriors table (``larc filter``'s output), a ``pyarrow.Table``.
        self.table = read_table(work.file("posteriors.parquet"))
        #: The scores table that was filtered.
        self.scores = read_table(work.file("scores.parquet"))
        #: The HMM parameters filtered with (as given).
        self.hmm = hmm
        #: The learned model (``hmm={"learn": True}``), else None.
        self.learned = learned

    def __repr__(self) -> str:
        return f"Posteriors({self.table.num_rows} rows)"

    def route(self, query: Optional[str] = None) -> Dict[str, np.ndarray]:
        """The route run of one query traversal (the only one, by default) as arrays:
        ``query``, ``argmax``, ``argmax_frame``, ``probability``, ``entropy``, one per frame."""
        t = self.table.to_pydict()
        names = sorted({q for q, r in zip(t["query_traversal"], t["run"]) if r == "route"})
        if query is None:
            if len(names) != 1:
                raise ValueError(f"the posteriors have route runs of {names}; name one with query=")
            query = names[0]
        keep = [i for i, (q, r) in enumerate(zip(t["query_traversal"], t["run"])) if q == query and r == "route"]
        if not keep:
            raise ValueError(f"no route run of {query!r}; query traversals: {names}")
        out = {}
        for col, dtype in [("query", np.uint32), ("argmax", np.uint32), ("argmax_frame", np.uint32),
                           ("probability", np.float64), ("entropy", np.float64)]:
            out[col] = np.asarray([t[col][i] for i in keep], dtype=dtype)
        return out


def filter(
    scores: Any,
    *,
    hmm: Optional[Mapping[str, Any]] = None,
    query: Optional[str] = None,
    reference: Optional[str] = None,
) -> Posteriors:
    """The HMM forward filter along the route (LA-RC, thesis eq. 4.1), as ``larc filter``.

    ``scores``: a numpy (queries × locations) matrix of finite, non-negative scores (row
    ``i`` = query frame ``i`` in time order, column ``j`` = location ``j`` along the
    reference route) or a ``pyarrow.Table`` of the scores schema (with its ``larc.*``
    metadata). ``hmm``: the ``[hmm]`` parameters (default: the thesis'; ``{"learn": True}``
    learns the band first). ``query``/``reference`` name a matrix's traversals.
    """
    work = _Workdir()
    path = _scores_file(scores, work, query, reference)
    out = work.file("posteriors.parquet")
    renames = [(os.fspath(out), "posteriors"), (os.fspath(path), "scores")]
    params, learned = _larc.filter_table(os.fspath(path), "scores", os.fspath(out), _json(hmm), renames)
    return Posteriors(work, json.loads(params), json.loads(learned) if learned else None)


def _truth(ground_truth: Any, work: _Workdir, query: str, reference: str) -> str:
    if isinstance(ground_truth, (bool, np.bool_)):
        raise TypeError("ground_truth: a tolerance K (int), a boolean match matrix, or a dict")
    if isinstance(ground_truth, (int, np.integer)):
        if ground_truth < 0:
            raise ValueError(f"ground_truth: tolerance {ground_truth} is negative")
        return json.dumps({"tolerance": int(ground_truth)})
    if isinstance(ground_truth, np.ndarray):
        if ground_truth.dtype != np.bool_ or ground_truth.ndim != 2:
            raise TypeError(
                f"ground_truth: a match matrix is a 2-D boolean array (queries × locations), not {ground_truth.dtype} of shape {ground_truth.shape}"
            )
        path = work.file("matches.csv")
        lines = ["query_traversal,query,reference_traversal,reference_frame"]
        lines += [f"{query},{i},{reference},{j}" for i, j in np.argwhere(ground_truth)]
        path.write_text("\n".join(lines) + "\n")
        return json.dumps({"matches_csv": os.fspath(path)})
    if isinstance(ground_truth, Mapping):
        return _json(dict(ground_truth))
    raise TypeError(f"ground_truth: a tolerance K (int), a boolean match matrix, or a dict, not {type(ground_truth).__name__}")


def metrics(
    data: Any,
    *,
    ground_truth: Any,
    scores: Any = None,
    query: Optional[str] = None,
    reference: Optional[str] = None,
) -> dict:
    """The metrics ``larc run`` computes, on anyone's scores.

    ``data``: scores (a numpy matrix or a scores table: LA-R) or posteriors (what
    :func:`filter` returned, or a posteriors table with its ``scores``: LA-RC and LA-R).
    ``ground_truth``: a tolerance K (query frame ``i`` matches reference frames ``i ± K``), a
    boolean (queries × locations) match matrix, or a dict of ``[ground_truth]``
    (``tolerance`` and ``settings``, ``matches_csv`` or ``matches_bmp``).

    Returns ``{"lar": ..., "larc": ...}``: ``lar`` is ``larc metrics --scores S --json``
    (``recall_at_1``, ``roc_auc``, ...), ``larc`` is ``larc metrics --posteriors P --scores S
    --json`` (``recall_at_1``, ``lar_recall_at_1``, per-step ``accuracy``, ``mean_entropy``,
    ...), the reports ``larc run`` writes per query traversal in ``metrics.json``.
    """
    work = _Workdir()
    q, r = query or "query", reference or "reference"
    renames = []
    if isinstance(data, Posteriors):
        if scores is not None:
            raise ValueError("scores: the posteriors of larc.filter carry the scores they filtered")
        if query is not None or reference is not None:
            raise ValueError("query and reference name a score matrix's rows and columns; the posteriors name their own")
        scores_path = data._work.file("scores.parquet")
        post_path = data._work.file("posteriors.parquet")
        renames += [(os.fspath(scores_path), "scores"), (os.fspath(post_path), "posteriors")]
        # A match matrix names the posteriors' own traversals.
        meta = data.scores.schema.metadata or {}
        traversals = list(json.loads(meta.get(b"larc.traversals", b"{}")))
        q = traversals[0] if len(traversals) == 1 else q
        refs = json.loads(meta.get(b"larc.reference", b"[]"))
        r = refs[0] if len(refs) == 1 else r
    elif _is_arrow(data) and (data.schema.metadata or {}).get(b"larc.table") == b"posteriors":
        _, pq = _pyarrow()
        if query is not None or reference is not None:
            raise ValueError("query and reference name a score matrix's rows and columns; a table names its own traversals")
        post_path = work.file("posteriors.parquet")
        pq.write_table(data, post_path)
        scores_path = _scores_file(scores, work, None, None) if scores is not None else None
        renames.append((os.fspath(post_path), "posteriors"))
    else:
        if scores is not None:
            raise ValueError("scores: give them as the first argument (LA-R), or with posteriors (LA-RC)")
        post_path = None
        scores_path = _scores_file(data, work, query, reference)
    if scores_path is not None:
        renames.append((os.fspath(scores_path), "scores"))
    truth = _truth(ground_truth, work, q, r)
    report = _larc.metrics_tables(
        os.fspath(scores_path) if scores_path is not None else None,
        os.fspath(post_path) if post_path is not None else None,
        truth,
        renames,
    )
    return json.loads(report)
