"""The trial table: one row per tick, the analysis source of truth.

This module is the single definition of its columns. Writers (recording.py) and readers
(learner replay, analysis) use ``COLUMNS`` and ``row_values``; nothing else spells the
column list out.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.signals import (
    JOINTS,
    TACTORS,
    Cue,
    JointCommand,
    Prediction,
    ServoReadings,
    StickSample,
)

# (name, numpy dtype, unit / meaning)
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("tick", "int64", "control tick index from 0"),
    ("time_s", "float64", "trial time, s (tick * period)"),
    ("task", "str", "task name"),
    ("stick_x", "float64", "stick x in [-1, 1] (drives the active joint, + = CCW)"),
    ("stick_y", "float64", "stick y in [-1, 1]"),
    ("stick_buttons", "int32", "button bitmask"),
    ("input_ok", "bool", "input device delivered a fresh sample"),
    ("active_joint", "int8", "index into JOINTS"),
    ("command_velocity", "float64", "commanded active-joint velocity, rad/s"),
    ("switched", "bool", "active joint changed on this tick"),
    *(
        col
        for j in JOINTS
        for col in (
            (f"{j}_position", "int16", "Present Position, raw 0-1023"),
            (f"{j}_speed", "int16", "Present Speed, raw 0-2047 (bit 10 = CW)"),
            (f"{j}_load", "int16", "Present Load, raw 0-2047 (bit 10 = CW)"),
            (f"{j}_goal", "int16", "Goal Position held, raw 0-1023"),
            (f"{j}_temperature", "int16", "Present Temperature, deg C"),
            (f"{j}_torque_nm", "float64", "true applied motor torque, N*m (ground truth)"),
        )
    ),
    ("voltage", "int16", "shoulder Present Voltage, 0.1 V"),
    ("shoulder_load_magnitude", "int16", "shoulder Present Load bits 0-9, 0-1023"),
    ("feature_bin", "int16", "position bin of the learner's active feature"),
    ("feature_direction", "int8", "0 none, 1 CCW, 2 CW"),
    ("feature_index", "int16", "active one-hot index of x_t (bias excluded), -1 = none"),
    ("cumulant", "float64", "tau_t"),
    ("prediction", "float64", "p_t = w.x_t on the trial's prediction_scale"),
    ("learning", "bool", "weights updated on this tick"),
    *(
        (f"prediction_{j}", "float64", f"{j} load GVF's p_t (NaN unless one GVF per joint is on)")
        for j in JOINTS
    ),
    *((f"tactor_{t}", "float32", "tactor intensity 0-1") for t in TACTORS),
    (
        "contact",
        "bool",
        "arm touches the box (physics ground truth, never shown to the subject; null on a real "
        "arm)",
    ),
    ("late_tick", "bool", "tick started later than its deadline (real-time clock)"),
)

COLUMN_NAMES: tuple[str, ...] = tuple(c[0] for c in COLUMNS)
# Columns that may hold null: ``contact`` is unknown on a real arm (ServoReadings.contact None).
NULLABLE_COLUMNS: frozenset[str] = frozenset({"contact"})
_NO_PER_JOINT = (float("nan"),) * len(JOINTS)


def row_values(
    tick: int,
    time_s: float,
    task: str,
    sample: StickSample,
    command: JointCommand,
    readings: ServoReadings,
    pred: Prediction,
    cue: Cue,
    late: bool,
) -> tuple:
    """Values of one row, in ``COLUMN_NAMES`` order."""
    per_joint = []
    for i in range(len(JOINTS)):
        per_joint += (
            readings.position[i],
            readings.speed[i],
            readings.load[i],
            readings.goal[i],
            readings.temperature[i],
            readings.torque_nm[i],
        )
    return (
        tick,
        time_s,
        task,
        sample.x,
        sample.y,
        sample.buttons,
        sample.ok,
        command.active_joint,
        command.velocity_rad_s,
        command.switched,
        *per_joint,
        readings.voltage[0],
        readings.load_magnitude(),
        pred.feature_bin,
        pred.feature_direction,
        pred.feature_index,
        pred.cumulant,
        pred.value,
        pred.learning,
        *(pred.per_joint or _NO_PER_JOINT),
        *cue.intensity,
        readings.contact,
        late,
    )


def rising_edges(on: Any) -> np.ndarray:
    """The ticks where a per-tick flag turns on: cue onsets, contact onsets, crossings.

    A run already on at tick 0 counts as an onset at 0. Before a trial's first tick every
    tactor is off and nothing touches (the loop's ``tactor_on`` event comes at tick 0 too), so
    a cue on from the start is a cue the subject felt start, and analysis, replay and the
    event log count it alike.
    """
    on = np.asarray(on, dtype=bool)
    if on.size == 0:
        return np.zeros(0, dtype=np.int64)
    prev = np.concatenate(([False], on[:-1]))
    return np.flatnonzero(on & ~prev)


def known_contact(contact: Any) -> np.ndarray | None:
    """Ground-truth contact per tick, or None when it is unknown.

    Unknown: no column, or any tick null (None) or NaN, as a real arm records it. A partly
    known column counts as unknown too: contacts counted on the known ticks alone would look
    like fewer contacts, not like missing data.
    """
    if contact is None:
        return None
    values = np.asarray(contact)
    # pyarrow hands a column holding nulls over as objects; ColumnBuffer, as a masked float
    # array whose data holds NaN for them
    if values.dtype == object:
        values = np.array([np.nan if v is None else v for v in values], dtype=float)
    if values.dtype.kind == "f" and np.isnan(values).any():
        return None
    return values.astype(bool)


class ColumnBuffer:
    """Preallocated column arrays that grow by doubling; cheap per-tick appends.

    A nullable bool column (``NULLABLE_COLUMNS``) is stored as bool until the first None
    arrives; from then on as float64 (1.0 / 0.0, NaN for null), and ``column`` hands it out as a
    masked array (masked = null). Both consumers then read it right without knowing: pyarrow
    turns the mask into nulls (``pa.array(..., type=pa.bool_())``), and ``astype(float)`` gives
    NaN (the rerun log's gaps). A table that never sees None (the simulated arm) keeps its
    plain bool column, bit for bit.
    """

    def __init__(self, capacity: int = 1024) -> None:
        self._n = 0
        self._cap = max(1, capacity)
        self._arrays = {name: self._alloc(dtype, self._cap) for name, dtype, _ in COLUMNS}
        self._order = [self._arrays[name] for name in COLUMN_NAMES]
        self._nullable = tuple(
            (i, name) for i, name in enumerate(COLUMN_NAMES) if name in NULLABLE_COLUMNS
        )
        self._widened: set[str] = set()

    @staticmethod
    def _alloc(dtype: str, n: int) -> np.ndarray:
        return np.empty(n, dtype=object if dtype == "str" else dtype)

    def __len__(self) -> int:
        return self._n

    def append(self, values: tuple) -> None:
        if self._n == self._cap:
            self._grow()
        for i, name in self._nullable:
            if values[i] is None and name not in self._widened:
                self._widen(i, name)
        n = self._n
        for arr, v in zip(self._order, values):
            arr[n] = v  # None into a float64 array is NaN
        self._n = n + 1

    def _widen(self, index: int, name: str) -> None:
        self._arrays[name] = self._arrays[name].astype(np.float64)
        self._order[index] = self._arrays[name]
        self._widened.add(name)

    def _grow(self) -> None:
        self._cap *= 2
        for name in COLUMN_NAMES:
            old = self._arrays[name]
            new = np.empty(self._cap, dtype=old.dtype)
            new[: self._n] = old[: self._n]
            self._arrays[name] = new
        self._order = [self._arrays[name] for name in COLUMN_NAMES]

    def column(self, name: str) -> np.ndarray:
        """A view of the rows appended so far (a masked array for a column holding nulls)."""
        values = self._arrays[name][: self._n]
        return np.ma.masked_invalid(values, copy=False) if name in self._widened else values

    def columns(self) -> dict[str, np.ndarray]:
        return {name: self.column(name) for name in COLUMN_NAMES}


def json_default(value: Any) -> Any:
    """Make numpy values, paths and dataclasses JSON-serialisable without losing their type."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, set | frozenset):
        return sorted(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")
