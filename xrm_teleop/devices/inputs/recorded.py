"""Replay the stick stream of an earlier trial, or of a whole session, from its trial tables.

``recorded:PATH`` takes one trial table (``.parquet``) or a session folder holding one
``NN-<task>.parquet`` per task (as ``xrm-teleop session`` writes them). With a session folder
``begin_task(task)`` selects that task's table and restarts replay at its first row, so
re-running the session's protocol with this input re-simulates every task from what the
person did. With a single table ``begin_task`` restarts it, and refuses (ConfigError) a task
the table was not recorded in.

``read(now_s)`` returns the logged sample of the tick whose time matches ``now_s``, found by
tick count (``round((now_s - start) / period)``, so float drift in ``now_s`` cannot pick a
neighbouring row), with ``stick_x``, ``stick_y``, ``stick_buttons`` and ``input_ok`` exactly
as logged: within a task the replayed commands are bit for bit the recorded ones. Without
``begin_task`` the table's own ``time_s`` is the clock (``now_s = time_s`` reads that row);
after ``begin_task`` the first read is the first row. After the last row it returns ok=False
("recording ended"). A replay does not see: ``vision`` is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.devices.inputs import LossTracker, lost_sample
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.events import EventLog
from xrm_teleop.signals import StickSample
from xrm_teleop.sim.stages import ArmView, InputDefaults
from xrm_teleop.trial_file import parse_trial_name, read_trial_file, session_trials

STICK_COLUMNS = ("time_s", "stick_x", "stick_y", "stick_buttons", "input_ok")


@dataclass(frozen=True)
class StickStream:
    """One task's logged stick columns (row i = tick i of that task)."""

    path: Path
    task: str | None  # the task it was recorded in, None when the table does not say
    time_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    buttons: np.ndarray
    ok: np.ndarray
    period_s: float

    def __len__(self) -> int:
        return len(self.time_s)


def _task_of_name(path: Path) -> str | None:
    parsed = parse_trial_name(path.name)
    return parsed[1] if parsed else None


def read_streams(
    path: Path, task: str | None = None, period_s: float | None = None, allow_empty: bool = False
) -> dict[str | None, StickStream]:
    """The stick streams of one trial table, one per value of its ``task`` column.

    Without a ``task`` column the whole table is one stream, keyed by the task its file name
    gives (``NN-<task>.parquet``) or None. ``task`` keeps only that task's rows.
    ``allow_empty``: a table with no rows (a task aborted before its first tick) is an empty
    stream instead of a DataError.
    """
    trial = read_trial_file(path, (*STICK_COLUMNS, "task"), required=STICK_COLUMNS)
    data = dict(trial.columns)
    if period_s is None:
        period_s = trial.period_s
    n = len(data["time_s"])
    if n == 0 and not allow_empty:
        raise DataError(f"{path}: the trial table has no rows")
    groups: dict[str | None, np.ndarray]
    if "task" in data and n > 0:
        kinds = np.asarray([str(v) for v in data.pop("task")])
        groups = {str(k): kinds == k for k in dict.fromkeys(kinds.tolist())}  # first-seen order
    else:
        data.pop("task", None)
        groups = {_task_of_name(path): np.ones(n, dtype=bool)}
    if task is not None:
        if task not in groups and None not in groups:
            raise DataError(
                f"{path}: no rows for task {task!r} (it holds {', '.join(map(str, groups))})"
            )
        groups = {task: groups[task] if task in groups else groups[None]}
    return {
        key: _stream(path, key, {name: v[keep] for name, v in data.items()}, period_s)
        for key, keep in groups.items()
    }


def _stream(
    path: Path, task: str | None, data: dict[str, np.ndarray], period_s: float
) -> StickStream:
    time_s = np.asarray(data["time_s"], dtype=np.float64)
    if not period_s > 0 or (len(time_s) > 1 and not np.median(np.diff(time_s)) > 0):
        raise DataError(f"{path}: time_s does not increase; cannot replay it")
    return StickStream(
        path=path,
        task=task,
        time_s=time_s,
        x=np.asarray(data["stick_x"], dtype=np.float64),
        y=np.asarray(data["stick_y"], dtype=np.float64),
        buttons=np.asarray(data["stick_buttons"], dtype=np.int64),
        ok=np.asarray(data["input_ok"], dtype=bool),
        period_s=period_s,
    )


class RecordedInput(InputDefaults):
    """Logged stick streams as an InputSource: one trial table or a whole session folder."""

    # replay adds no dead zone of its own: the logged x/y are exactly what the recorded
    # device delivered (after its dead zone, if it had one) and go to the controller unchanged
    applies_deadzone: bool = False

    def __init__(
        self,
        path: str | Path,
        events: EventLog,
        task: str | None = None,
        period_s: float | None = None,
    ) -> None:
        path = Path(path)
        self.events = events
        self._tracker = LossTracker(events, "recorded")
        self.session_folder: Path | None = None
        self.streams: dict[str | None, StickStream] = {}
        if path.is_dir():
            tables = session_trials(path, f"recorded:{path}")
            if tables:
                self.session_folder = path
                for kind, table in tables.items():
                    # a session's file holds one task, named by the file; an aborted task may
                    # have no rows: its replay simply ends at once
                    self.streams[kind] = read_streams(table, kind, period_s, allow_empty=True)[kind]
            else:
                self.streams = read_streams(_single_table(path), task, period_s)
        elif path.exists():  # a file; read_streams refuses a FIFO or device, naming it
            self.streams = read_streams(path, task, period_s)
        else:
            raise DataError(
                f"recorded:{path}: no such trial table or session folder; give a trial's "
                ".parquet or a session folder with NN-<task>.parquet files"
            )
        self.path = path
        if task is not None and task not in self.streams:
            raise ConfigError(self._missing_task_message(task))
        first = task if task is not None else next(iter(self.streams))
        self.task: str | None = first
        self._select(first)
        self._start_s = self.t0  # without begin_task the table's own time_s is the clock

    # -- the selected stream (attributes kept for callers of the single-table input)

    def _select(self, key: str | None) -> None:
        s = self.streams[key]
        self.stream = s
        self.time_s, self.x, self.y, self.buttons, self.ok = s.time_s, s.x, s.y, s.buttons, s.ok
        self.period_s = s.period_s
        self.t0 = float(s.time_s[0]) if len(s) else 0.0

    @property
    def tasks(self) -> tuple[str, ...]:
        """The tasks this input can replay (empty if its one table does not say)."""
        return tuple(k for k in self.streams if k is not None)

    def __len__(self) -> int:
        return len(self.time_s)

    # -- session

    def begin_task(
        self, task: str, instructions: str = "", arm_view: ArmView | None = None
    ) -> None:
        """Select ``task``'s stream and restart it: the next read is its first row.

        ``instructions`` and ``arm_view`` are ignored (a replay neither reads nor sees).
        ConfigError if this recording has no stream for ``task``.
        """
        if task in self.streams:
            key: str | None = task
        elif self.session_folder is None and set(self.streams) == {None}:
            key = None  # the table does not say which task it was: replay it for any
        else:
            raise ConfigError(self._missing_task_message(task))
        self.task = task
        self._select(key)
        self._start_s = None  # anchored at the next read
        self._tracker.lost = False  # each task's replay is its own stream: no device_back

    def _missing_task_message(self, task: str) -> str:
        if self.session_folder is not None:
            have = ", ".join(f"{p.path.name}" for p in self.streams.values())
            return (
                f"recorded:{self.session_folder}: this session has no trial table for task "
                f"{task!r} (it has {have}); run only its tasks (--tasks "
                f"{','.join(self.tasks)}) or give another session"
            )
        have = " and ".join(repr(k) for k in self.tasks)
        return (
            f"recorded:{self.path}: this trial table holds task {have}, not {task!r}; give its "
            f"session folder (recorded:{self.path.parent}) to replay every task, or run only "
            f"--tasks {','.join(self.tasks)}"
        )

    # -- InputSource

    def index_at(self, now_s: float) -> int:
        """Row index of the tick at ``now_s`` (may be out of range)."""
        if self._start_s is None:
            self._start_s = now_s
        rel_s = now_s - self._start_s  # time since the stream's first row
        i = int(round(rel_s / self.period_s))
        if 0 <= i < len(self.time_s) and abs(self.time_s[i] - self.t0 - rel_s) > self.period_s / 2:
            # Irregular timestamps: fall back to the nearest logged time.
            want = self.t0 + rel_s
            j = int(np.searchsorted(self.time_s, want))
            candidates = [k for k in (j - 1, j) if 0 <= k < len(self.time_s)]
            i = min(candidates, key=lambda k: abs(self.time_s[k] - want))
        return i

    def read(self, now_s: float) -> StickSample:
        """The logged sample for this tick; ok=False before the start or after the end."""
        i = self.index_at(now_s)
        if i < 0 or i >= len(self.time_s):
            detail = "recording ended" if i >= 0 else "before the recording starts"
            self._tracker.mark_lost(detail, path=str(self.stream.path))
            return lost_sample(now_s, detail)
        self._tracker.mark_back()
        ok = bool(self.ok[i])
        return StickSample(
            float(self.x[i]),
            float(self.y[i]),
            int(self.buttons[i]),
            float(self.time_s[i]),
            ok,
            "" if ok else "recorded: the input was not ok on this tick",
        )

    def close(self) -> None:
        """Nothing to release (the tables are in memory)."""


def _single_table(folder: Path) -> Path:
    tables = sorted(folder.glob("*.parquet"))
    if len(tables) != 1:
        raise DataError(
            f"recorded:{folder}: not a session folder (no NN-<task>.parquet files) and not one "
            f"trial table (found {len(tables)} .parquet); give a session folder or the file "
            "itself (recorded:PATH/TO/trial.parquet)"
        )
    return tables[0]


def open_recorded(target: str | None, events: EventLog, **options: Any) -> RecordedInput:
    """Factory for ``INPUTS["recorded"]``: target = a trial table or a session folder.

    Options: ``task`` (start on that task; for a single table, only its rows), ``period_s``
    (tick period if not inferable). Other options are ignored.
    """
    if not target:
        raise DataError(
            "--input recorded needs a path: --input recorded:SESSION_FOLDER or "
            "recorded:PATH/TO/trial.parquet"
        )
    return RecordedInput(
        target, events, task=options.pop("task", None), period_s=options.pop("period_s", None)
    )
