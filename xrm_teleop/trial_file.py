"""The trial file: one task's table on disk, its name, its metadata, and the one reader.

A session folder holds one ``NN-<task>.parquet`` per task (``trial_file_name``; 01-training,
02-no_feedback, ...). Its columns are the trial table's (``trial_table.COLUMNS``, as Arrow:
``TRIAL_SCHEMA``); its schema metadata holds, under ``METADATA_KEY``, a JSON object with the
session's record of the trial (``TrialMeta`` is its typed view) plus ``complete`` and
``rows``. While a trial runs (or after a kill) the ``.parquet`` is a 0-row header marked
``"journal": true`` and the rows are in ``<name>.parquet.journal`` (``experiment/recording.py``
writes both). ``read_trial_file`` reads either form, so every reader (analysis, replay, the
``recorded:`` input, the session's calibration) sees every flushed tick.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from xrm_teleop.errors import DataError
from xrm_teleop.trial_table import COLUMNS, NULLABLE_COLUMNS, json_default

METADATA_KEY = b"xrm_teleop"
SUFFIX = ".parquet"
JOURNAL_SUFFIX = ".journal"
# Used only when a table says nothing of its period (no ``period_s``, no usable ``time_s``):
# the paper's 50 ms tick (sim.arm.ArmConfig.period_s, not imported: sim pulls in pybullet).
FALLBACK_PERIOD_S = 0.05

_TRIAL_NAME = re.compile(r"^(?P<index>\d+)-(?P<task>[A-Za-z0-9_]+)\.parquet$")

_ARROW_TYPES: dict[str, pa.DataType] = {
    "int64": pa.int64(),
    "int32": pa.int32(),
    "int16": pa.int16(),
    "int8": pa.int8(),
    "float64": pa.float64(),
    "float32": pa.float32(),
    "bool": pa.bool_(),
    "str": pa.string(),
}

# Field metadata carries each column's unit, so a table read without this package explains itself.
TRIAL_SCHEMA = pa.schema(
    [
        pa.field(
            name,
            _ARROW_TYPES[dtype],
            nullable=name in NULLABLE_COLUMNS,  # contact: null on a real arm
            metadata={b"unit": unit.encode()},
        )
        for name, dtype, unit in COLUMNS
    ]
)


# ---- names -------------------------------------------------------------------------------------
def trial_file_name(index: int, task: str) -> str:
    """``01-training.parquet``: the task's place in the session (from 1) and its kind."""
    return f"{index:02d}-{task}{SUFFIX}"


def trial_stem(folder: Path, index: int, task: str) -> Path:
    """``folder/01-training``: the stem of a trial's ``.parquet`` and ``.rrd``."""
    return Path(folder) / Path(trial_file_name(index, task)).stem


def parse_trial_name(name: str) -> tuple[int, str] | None:
    """``"02-no_feedback.parquet"`` -> (2, "no_feedback"); None for any other name."""
    m = _TRIAL_NAME.match(name)
    return (int(m["index"]), m["task"]) if m else None


def session_trials(folder: Path, what: str = "") -> dict[str, Path]:
    """``{task: path}`` of a session folder's trial files, in file order; a task found twice
    is a DataError (``what`` prefixes the message, e.g. ``recorded:FOLDER``)."""
    found: dict[str, Path] = {}
    for path in sorted(Path(folder).glob(f"*{SUFFIX}")):
        parsed = parse_trial_name(path.name)
        if parsed is None:
            continue
        task = parsed[1]
        if task in found:
            raise DataError(
                f"{what or folder}: two trial tables for task {task!r} ({found[task].name}, "
                f"{path.name}); give one of them"
            )
        found[task] = path
    return found


def journal_path(parquet_path: Path) -> Path:
    return parquet_path.with_name(parquet_path.name + JOURNAL_SUFFIX)


# ---- metadata ----------------------------------------------------------------------------------
def file_metadata(
    meta: Mapping[str, Any], complete: bool, rows: int, journal: bool = False
) -> dict[str, Any]:
    """The JSON object a trial file carries: the session's ``meta`` plus the file's state."""
    out = {**meta, "complete": bool(complete), "rows": int(rows)}
    if journal:
        out["journal"] = True
    return out


def schema_metadata(meta: Mapping[str, Any]) -> dict[bytes, bytes]:
    """``meta`` as a table's schema metadata: JSON under ``METADATA_KEY``."""
    return {METADATA_KEY: json.dumps(meta, default=json_default).encode()}


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


@dataclass(frozen=True)
class TrialMeta:
    """The typed view of a trial file's metadata; a key missing (or of the wrong type) is None.

    ``raw`` is the whole JSON object as written, for the keys not typed here.
    ``prediction_scale`` is the learner's (``"sum"``: w.x, ``"load"``: (1 - gamma) w.x).
    """

    subject: str | None = None
    task: str | None = None
    task_index: int | None = None
    protocol: Any = None
    period_s: float | None = None
    alpha: float | None = None
    gamma: float | None = None
    lambda_: float | None = None
    prediction_scale: Literal["sum", "load"] | None = None
    thresholds: dict[str, Any] | None = None
    threshold_source: str | None = None
    feedback: str | None = None
    feedback_threshold: float | None = None
    calibration: Any = None
    controller_deadzone: float | None = None
    seed: Any = None
    versions: Any = None
    complete: bool | None = None
    rows: int | None = None
    simulated: bool | None = None  # the subject was the simulated one (not the arm: "arm")
    raw: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_raw(cls, raw: Mapping[str, Any]) -> TrialMeta:
        index = raw.get("task_index")
        rows = raw.get("rows")
        scale = raw.get("prediction_scale")
        thresholds = raw.get("thresholds")
        return cls(
            subject=_text(raw.get("subject")),
            task=_text(raw.get("task")),
            task_index=index if isinstance(index, int) and not isinstance(index, bool) else None,
            protocol=raw.get("protocol"),
            period_s=_number(raw.get("period_s")),
            alpha=_number(raw.get("alpha")),
            gamma=_number(raw.get("gamma")),
            lambda_=_number(raw.get("lambda")),
            prediction_scale=scale if scale in ("sum", "load") else None,
            thresholds=dict(thresholds) if isinstance(thresholds, dict) else None,
            threshold_source=_text(raw.get("threshold_source")),
            feedback=_text(raw.get("feedback")),
            feedback_threshold=_number(raw.get("feedback_threshold")),
            calibration=raw.get("calibration"),
            controller_deadzone=_number(raw.get("controller_deadzone")),
            seed=raw.get("seed"),
            versions=raw.get("versions"),
            complete=raw["complete"] if isinstance(raw.get("complete"), bool) else None,
            rows=rows if isinstance(rows, int) and not isinstance(rows, bool) else None,
            simulated=raw["simulated"] if isinstance(raw.get("simulated"), bool) else None,
            raw=dict(raw),
        )


def _metadata_of(schema: pa.Schema, path: Path) -> dict[str, Any]:
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if not raw:
        return {}
    try:
        metadata = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: metadata {METADATA_KEY!r} is not JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise DataError(f"{path}: metadata {METADATA_KEY!r} is not a JSON object")
    return metadata


def _schema(path: Path) -> pa.Schema:
    from xrm_teleop.reading import check_table

    if not os.path.lexists(path):
        raise DataError(f"{path}: trial table not found")
    check_table(path)  # a regular file of a sane size: pyarrow would block on a FIFO
    try:
        return pq.read_schema(path)
    except FileNotFoundError:
        raise DataError(f"{path}: trial table not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise DataError(f"{path}: cannot read the trial table ({exc}); is it Parquet?") from None


def read_file_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata object exactly as the file holds it (a header keeps ``"journal": true``)."""
    path = Path(path)
    return _metadata_of(_schema(path), path)


def read_trial_metadata(path: str | Path) -> TrialMeta:
    """A trial file's metadata alone (cheap: the schema only). A header of a running or killed
    trial reads as incomplete; its ``rows`` are those of ``read_trial_file``."""
    raw = read_file_metadata(path)
    if raw.pop("journal", None) is True:
        raw.update(complete=False, rows=None)
    return TrialMeta.from_raw(raw)


# ---- the reader ---------------------------------------------------------------------------------
def read_journal(path: Path) -> tuple[pa.Schema | None, list[pa.RecordBatch]]:
    """The schema and the whole record batches of a trial journal (a torn tail is dropped)."""
    from xrm_teleop.reading import MAX_TABLE_BYTES, read_capped

    if not os.path.lexists(path):
        return None, []
    # a regular file, read no further than a trial table could be (never a FIFO)
    data = read_capped(path, "trial journal", MAX_TABLE_BYTES, DataError)
    try:
        reader = pa.ipc.open_stream(pa.py_buffer(data))
    except (OSError, pa.ArrowException):
        return None, []  # killed before its header was out: it holds no rows
    batches = []
    with contextlib.suppress(OSError, pa.ArrowException):  # a batch cut short by SIGKILL
        batches.extend(reader)
    return reader.schema, batches


@dataclass
class TrialFile:
    """One trial file as read: its columns (name -> numpy array) and metadata.

    ``metadata`` is the JSON object (for a journal, with ``complete`` false and ``rows`` the
    journal's); ``meta`` its typed view.
    """

    path: Path
    columns: dict[str, np.ndarray]
    metadata: dict[str, Any]
    table: pa.Table

    @property
    def meta(self) -> TrialMeta:
        return TrialMeta.from_raw(self.metadata)

    @property
    def period_s(self) -> float:
        """The tick period, s (``tick_period``)."""
        return tick_period(self.meta.period_s, self.columns.get("time_s"))


def read_trial_file(
    path: str | Path,
    columns: Iterable[str] | None = None,
    *,
    required: Iterable[str] = (),
) -> TrialFile:
    """Read a trial file, journal and all: every tick flushed so far (``complete`` false for a
    running or killed trial). ``columns``: only these (those present); ``required``: a
    DataError unless the file has them. Any unreadable file is a DataError naming it."""
    path = Path(path)
    schema = _schema(path)
    metadata = _metadata_of(schema, path)
    missing = [c for c in required if c not in schema.names]
    if missing:
        raise DataError(f"{path}: not a trial table (missing columns {', '.join(missing)})")
    wanted = list(schema.names) if columns is None else [c for c in columns if c in schema.names]
    try:
        table = pq.read_table(path, columns=wanted)
    except (OSError, pa.ArrowException) as exc:
        raise DataError(f"{path}: cannot read the trial table ({exc}); is it Parquet?") from None
    if metadata.get("journal") is True:
        _, batches = read_journal(journal_path(path))
        if batches:
            rows = pa.Table.from_batches(batches).select(wanted)
            table = rows.cast(table.schema.remove_metadata()).replace_schema_metadata(
                table.schema.metadata
            )
        metadata.pop("journal")
        metadata.update(complete=False, rows=table.num_rows)
    values = {name: table.column(name).to_numpy(zero_copy_only=False) for name in wanted}
    return TrialFile(path, values, metadata, table)


def read_trial_table(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``read_trial_file``'s columns and metadata object, as a pair."""
    trial = read_trial_file(path)
    return trial.columns, trial.metadata


def tick_period(period_s: float | None, time_s: Any = None) -> float:
    """A trial's tick period, s: its metadata's ``period_s``, else the median step of its
    ``time_s``, else ``FALLBACK_PERIOD_S``."""
    if period_s is not None and period_s > 0 and math.isfinite(period_s):
        return float(period_s)
    if time_s is not None and len(time_s) > 1:
        step = float(np.median(np.diff(np.asarray(time_s, dtype=np.float64))))
        if step > 0 and math.isfinite(step):
            return step
    return FALLBACK_PERIOD_S


__all__ = [
    "FALLBACK_PERIOD_S",
    "JOURNAL_SUFFIX",
    "METADATA_KEY",
    "TRIAL_SCHEMA",
    "TrialFile",
    "TrialMeta",
    "file_metadata",
    "journal_path",
    "parse_trial_name",
    "read_file_metadata",
    "read_journal",
    "read_trial_file",
    "read_trial_metadata",
    "read_trial_table",
    "schema_metadata",
    "session_trials",
    "tick_period",
    "trial_file_name",
    "trial_stem",
]
