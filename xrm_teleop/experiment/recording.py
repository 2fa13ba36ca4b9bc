"""Crash-safe trial recording: the trial table as Parquet, and a rerun ``.rrd`` for review.

``TrialRecorder`` is the loop's recorder stage (``sim.stages.Recorder``). Per tick it only
appends one row to a ``ColumnBuffer`` (a few µs). While the trial runs, the rows go to disk
as an append-only **journal**, so the crash-safe write costs the same at minute 1 and at
hour 4 (``make bench``: "flush"):

1. at open, ``<stem>.parquet.journal`` is created exclusively (this claims the stem) with
   the Arrow IPC stream header (schema + trial metadata), and ``<stem>.parquet`` is written
   atomically as a 0-row table whose metadata says ``"journal": true``: from the first
   moment, no path here is ever an empty or torn file;
2. every ``flush_every_s`` of wall-clock time the rows since the last flush are appended to
   the journal as one IPC record batch and fsynced;
3. at close the whole table is written once to ``<stem>.parquet`` (tmp, fsync, rename:
   ``durable.atomic_write``) and the journal is removed.

A SIGKILL at any moment therefore leaves either the finished table, or the header table
plus a journal: ``trial_file.read_trial_file`` (every reader here) reads the header's
journal rows (a torn last batch is dropped), i.e. every tick up to the last flush, marked
``complete = false``, and ``repair_trials`` (run by ``view``, ``analyze`` and ``replay``)
consolidates such a pair into a plain Parquet table any other reader can open too. A kill
between the final table's fsync and its rename leaves the whole table as ``<stem>.parquet.tmp``:
the repair keeps that complete copy (the journal lacks up to the last second). In a session
folder no session holds any more (``durable.AppendFile`` locks its ``events.jsonl``), it also
removes half-written whole files (``weights.npz.tmp`` ...) and a torn last line of
``events.jsonl``.

Every write goes through a ``durable.DiskGuard``: a full or failing disk keeps the rows in
memory, warns once, retries at each flush and at each later chance, and the guard's report
names what never reached the disk. The ``.rrd`` (rerun, every ``rerun_flush_every_s``,
default 5 s) is the review copy and never stops the table: if its writer dies (rerun's file
sink does on ENOSPC) the recorder stops feeding it, warns, and at close rebuilds it from
memory if the disk allows (``rerun_log.write_trial_rrd``). The layout and blueprint are in
``rerun_log.py``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; repair then trusts the caller
    fcntl = None  # type: ignore[assignment]

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from xrm_teleop.assets import URDF_DIR
from xrm_teleop.durable import (
    DiskGuard,
    append_record,
    atomic_write,
    describe_error,
    fsync_dir,
    tmp_path_of,
)
from xrm_teleop.errors import DataError
from xrm_teleop.events import Event, EventLog
from xrm_teleop.experiment.folders import MIN_FREE_BYTES, check_writable
from xrm_teleop.experiment.rerun_log import (
    LiveTarget,
    RerunTrialLog,
    recording_id,
    write_trial_rrd,
)
from xrm_teleop.signals import (
    Cue,
    JointCommand,
    Prediction,
    ServoReadings,
    StickSample,
)
from xrm_teleop.trial_file import (
    JOURNAL_SUFFIX,
    file_metadata,
    journal_path,
    read_file_metadata,
    read_trial_file,
    schema_metadata,
    trial_schema,
)
from xrm_teleop.trial_table import ColumnBuffer, json_default, row_values

# Parquet codec: zstd makes a 5-minute table ~3x smaller than snappy for ~the same write time.
PARQUET_COMPRESSION = "zstd"


def _schema(meta: dict[str, Any], base: pa.Schema) -> pa.Schema:
    """The trial-table schema carrying ``meta`` (journal header, header and final tables)."""
    return base.with_metadata(schema_metadata(meta))


# ---- repair ------------------------------------------------------------------------------------
def _live(journal: Path) -> bool:
    """True while a recorder holds the journal (an flock, released when its process dies)."""
    if fcntl is None:
        return False
    try:
        fd = os.open(journal, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def _whole_copy(tmp: Path, parquet_path: Path) -> bool:
    """True when ``tmp`` is the trial's final table, whole, with at least the rows on disk
    beside it (a kill came between its fsync and its rename); a torn one does not read."""
    try:
        meta = pq.read_metadata(tmp)
        info = read_file_metadata(tmp)
    except (OSError, DataError, pa.ArrowException):
        return False
    if info.get("journal") is True or meta.num_rows != info.get("rows"):
        return False  # the 0-row header table, or not a table this recorder wrote
    try:
        on_disk = len(read_trial_file(parquet_path, ["tick"]).columns["tick"])
    except DataError:
        on_disk = 0
    return meta.num_rows >= on_disk


def repair_trial(parquet_path: Path) -> bool:
    """Consolidate a header table + journal (a killed trial) into one plain Parquet table.

    Returns True if anything was repaired. Atomic: killed half-way, it leaves the pair as it
    was. A trial still being recorded (its journal locked) is left alone. A whole final table
    left as ``.tmp`` (killed just before its rename) becomes the table; a journal whose header
    table was never written holds no rows and is removed, as are stale temporaries.
    """
    parquet_path = Path(parquet_path)
    journal = journal_path(parquet_path)
    if journal.exists() and _live(journal):
        return False
    repaired = False
    tmp = tmp_path_of(parquet_path)
    if tmp.exists() and _whole_copy(tmp, parquet_path):
        os.replace(tmp, parquet_path)  # the complete copy: every tick, complete as recorded
        fsync_dir(parquet_path.parent)
        repaired = True
    elif parquet_path.exists() and read_file_metadata(parquet_path).get("journal") is True:
        trial = read_trial_file(parquet_path)
        metadata = {**trial.metadata, "repaired_from_journal": True}
        # only the metadata changes: the columns stay as the killed trial wrote them
        fixed = trial.table.replace_schema_metadata(schema_metadata(metadata))
        atomic_write(parquet_path, lambda fd: _write_parquet_fd(fixed, fd))
        repaired = True
    for stale in (journal, tmp_path_of(parquet_path)):
        if stale.exists():
            stale.unlink()
            repaired = True
    return repaired


def _write_parquet_fd(table: pa.Table, fd: int) -> None:
    with os.fdopen(os.dup(fd), "wb") as fh:
        pq.write_table(table, fh, compression=PARQUET_COMPRESSION)


# ---- helpers -----------------------------------------------------------------------------------
def _paths(stem: Path) -> tuple[Path, Path, Path]:
    if stem.suffix in (".parquet", ".rrd"):
        stem = stem.with_suffix("")
    folder, name = stem.parent, stem.name
    parquet = folder / f"{name}.parquet"
    return parquet, journal_path(parquet), folder / f"{name}.rrd"


def _json_ready(metadata: dict) -> dict:
    meta = dict(metadata)
    try:
        json.dumps(meta, default=json_default)
    except (TypeError, ValueError) as exc:
        raise DataError(f"trial metadata is not JSON-serialisable: {exc}") from None
    return meta


def _plotted_thresholds(raw: Any) -> dict[str, float]:
    """The finite numeric thresholds of a name -> value mapping (others are not drawn)."""
    if not isinstance(raw, dict):
        return {}
    return {
        str(k): float(v)
        for k, v in raw.items()
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    }


# ---- the recorder ------------------------------------------------------------------------------
class TrialRecorder:
    """Records one trial to ``<stem>.parquet`` (+ ``<stem>.rrd``); conforms to ``loop.Recorder``.

    ``metadata`` is stored as JSON under the Parquet schema metadata key
    (``trial_file.METADATA_KEY``), with ``"complete"`` (true only after
    ``close(complete=True)``) and ``"rows"`` added (``trial_file.file_metadata``).
    ``thresholds`` (name -> value, e.g. ``{"predictive": 900}``; default
    ``metadata["thresholds"]``) are drawn as lines beside the prediction in the rerun view.
    ``clock`` is wall-clock seconds (injectable); flushes happen every ``flush_every_s`` of it.
    The folder must be writable with ``min_free_bytes`` free (DataError otherwise; None: the
    caller has checked). ``guard`` applies the failing-disk policy (``durable``); by default
    the recorder has its own, warning on ``events``.
    Events emitted on ``events`` while the recorder is open go to the .rrd text log.
    ``live`` also streams the .rrd's content to a running viewer (needs ``rerun``).
    ``extra_columns`` (e.g. ``trial_table.TUNING_COLUMNS``) are added after the usual ones,
    their values on each tick from ``extra_values()`` (called right after ``log``'s row).
    """

    def __init__(
        self,
        stem: Path,
        metadata: dict,
        *,
        events: EventLog | None = None,
        rerun: bool = True,
        flush_every_s: float = 1.0,
        urdf_dir: Path | None = None,
        thresholds: dict | None = None,
        clock: Callable[[], float] = time.monotonic,
        min_free_bytes: int | None = MIN_FREE_BYTES,
        rerun_flush_every_s: float = 5.0,
        capacity: int = 6000,
        guard: DiskGuard | None = None,
        live: LiveTarget | None = None,
        extra_columns: tuple[tuple[str, str, str], ...] = (),
        extra_values: Callable[[], tuple] | None = None,
    ) -> None:
        if bool(extra_columns) != (extra_values is not None):
            raise DataError("extra_columns and extra_values go together")
        if not (flush_every_s > 0 and math.isfinite(flush_every_s)):
            raise DataError(
                f"flush_every_s must be a positive number of seconds, got {flush_every_s}"
            )
        self.parquet_path, self.journal_path, self.rrd_path = _paths(Path(stem))
        self.path = self.parquet_path  # durable.Pending
        self.folder = self.parquet_path.parent
        self._refuse_existing(rerun)
        if min_free_bytes is not None:
            check_writable(self.folder, min_free_bytes)
        self.metadata = _json_ready(metadata)
        self.task = str(self.metadata.get("task", ""))
        self.thresholds = _plotted_thresholds(
            thresholds if thresholds is not None else self.metadata.get("thresholds")
        )
        self.flush_every_s = float(flush_every_s)
        # rerun batches no more often than this: 1 s batches (20 rows at 20 Hz) make ~4x
        # larger .rrd files and cost 2x; the Parquet table is the record, the .rrd the review.
        self.rerun_flush_every_s = max(float(rerun_flush_every_s), self.flush_every_s)
        self.flushes = 0
        self.complete = False
        self.closed = False
        self.written = False  # the final table is on disk
        self.guard = guard if guard is not None else DiskGuard(events)
        self._clock = clock
        self._events = events
        self._buffer = ColumnBuffer(capacity, extra_columns)
        self._extra_values = extra_values
        self._table_schema = trial_schema(extra_columns)
        self._fd = -1  # the journal
        self._journal_size = 0  # bytes of whole records in it
        self._journaled_rows = 0
        self._header_written = False
        self._final_complete = False
        self._rerun: RerunTrialLog | None = None
        self._rerun_broken = False
        self._live_target = live
        self._live: RerunTrialLog | None = None  # the same object, only while streaming live
        self._urdf_dir = Path(urdf_dir) if urdf_dir else URDF_DIR
        self._trial_events: list[Event] = []
        try:
            self._claim()
            self.guard.attempt(self)  # journal header and the 0-row table (or later, if refused)
            if rerun:
                self._open_rerun()
        except DataError:
            raise
        except BaseException:  # Ctrl-C/SIGTERM right now: the caller never gets this recorder
            with contextlib.suppress(BaseException):
                if self._fd >= 0:
                    self.close(complete=False)
                elif self.journal_path.stat().st_size == 0:  # claimed a moment ago, by us
                    self.journal_path.unlink()
            raise
        if events is not None:
            events.subscribe(self._on_event)
        now = clock()
        self._next_flush_s = now + self.flush_every_s
        self._next_rerun_s = now + self.rerun_flush_every_s

    def _refuse_existing(self, rerun: bool) -> None:
        for path in (
            self.parquet_path,
            self.journal_path,
            self.rrd_path if rerun else None,
        ):
            if path is not None and path.exists():
                raise DataError(
                    f"{path} already exists (from another run); it is never overwritten: "
                    "use a new trial name or session folder"
                )

    def _claim(self) -> None:
        """Create the journal exclusively: two runs racing for one stem cannot both win."""
        try:
            self._fd = os.open(self.journal_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise DataError(f"{self.journal_path} already exists (from another run)") from None
        except OSError as exc:
            raise DataError(f"cannot create {self.journal_path}: {describe_error(exc)}") from None
        if fcntl is not None:  # tells repair_trial that this trial is alive
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)

    def _open_rerun(self) -> None:
        try:
            self._rerun = RerunTrialLog(
                self.rrd_path,
                **self._rrd_header(),
                live=self._live_target,
                clock=self._clock,
                warn=self._warn,
            )
            self._live = self._rerun if self._live_target is not None else None
        except DataError:  # a missing URDF is a set-up error: refuse the trial, leave nothing
            os.close(self._fd)
            self._fd = -1
            for path in (self.parquet_path, self.journal_path, self.rrd_path):
                path.unlink(missing_ok=True)
            raise
        except Exception as exc:  # the disk, or rerun itself: the table goes on without it
            self._rerun_failed(exc)

    def _rrd_header(self) -> dict[str, Any]:
        """The .rrd's recording id, scene, task, thresholds and metadata: the same whether
        rerun writes it during the trial or it is rebuilt from memory at close."""
        return {
            "recording_id": recording_id(self.parquet_path),
            "urdf_dir": self._urdf_dir,
            "task": self.task,
            "thresholds": self.thresholds,
            "metadata": self.metadata,
        }

    # ---- per tick: keep it tiny ----
    def log(
        self,
        tick: int,
        time_s: float,
        sample: StickSample,
        command: JointCommand,
        readings: ServoReadings,
        pred: Prediction,
        cue: Cue,
        late: bool,
    ) -> None:
        """Append one row; flush if ``flush_every_s`` of wall-clock time has passed."""
        row = row_values(tick, time_s, self.task, sample, command, readings, pred, cue, late)
        if self._extra_values is not None:
            row += self._extra_values()
        self._buffer.append(row)
        if self._live is not None and not late:  # a late tick does not take on a live batch
            self._live.send_live(self._buffer)
        if self._clock() >= self._next_flush_s:
            self.flush()

    def __len__(self) -> int:
        return len(self._buffer)

    def columns(self) -> dict[str, np.ndarray]:
        """The rows logged so far (views, as ``MemoryRecorder.columns``)."""
        return self._buffer.columns()

    def _warn(self, message: str) -> None:
        if self._events is not None:
            self._events.emit("warning", message)

    def _on_event(self, event: Event) -> None:
        self._trial_events.append(event)
        if self._rerun is not None:
            self._rerun.add_event(event)

    # ---- flushing ----
    def flush(self) -> bool:
        """Append the rows since the last flush to the journal; send rerun batches if due.

        Returns False if the disk refused: every row stays in memory, one ``warning`` event
        is emitted (on the first failure), and the write is retried at the next flush.
        """
        now = self._clock()
        self._next_flush_s = now + self.flush_every_s
        ok = self.guard.attempt(self)
        if len(self.guard.pending) > (0 if ok else 1):
            # other small files waiting for space (events, weights, session.toml); whole
            # tables and .rrd rebuilds wait for the end of the task, not to delay a tick
            self.guard.retry_all(heavy=False)
        if now >= self._next_rerun_s:
            self._next_rerun_s = now + self.rerun_flush_every_s
            self._send_rerun()
        return ok

    @property
    def heavy(self) -> bool:
        """durable.Pending: the final table is a whole-file write; a journal append is not."""
        return self.closed

    def retry(self) -> None:
        """durable.Pending: write what is missing (journal while open, the table once closed)."""
        if self.closed:
            self._write_final()
        else:
            self._sync_journal()

    def describe(self) -> str:
        n = len(self._buffer)
        on_disk = (
            f"{self._journaled_rows} rows readable on disk (incomplete)"
            if self._header_written
            else "nothing on disk"
        )
        state = "trial closed" if self.closed else "trial running"
        return f"{n} rows in memory, {on_disk} ({state})"

    def _sync_journal(self) -> None:
        if self._fd < 0:
            raise OSError(f"{self.journal_path} is closed")
        if self._journal_size == 0:
            meta = file_metadata(self.metadata, complete=False, rows=0, journal=True)
            self._append(_schema(meta, self._table_schema).serialize())
        if not self._header_written:
            self._write_table(self._table(complete=False, journal=True))
            self._header_written = True
        n = len(self._buffer)
        if n > self._journaled_rows:
            batch = pa.RecordBatch.from_arrays(
                self._arrays(self._journaled_rows, n), schema=self._table_schema
            )
            self._append(batch.serialize(), sync=True)
            self._journaled_rows = n
            self.flushes += 1

    def _append(self, data: pa.Buffer, sync: bool = False) -> None:
        """One whole batch in the journal or none (``durable.append_record``)."""
        self._journal_size = append_record(self._fd, data, self._journal_size, sync)

    def _send_rerun(self) -> None:
        if self._rerun is None:
            return
        try:
            self._rerun.send(self._buffer)
        except Exception as exc:  # the review log must never stop the trial table
            self._rerun_failed(exc)

    def _rerun_failed(self, exc: Exception) -> None:
        """Stop feeding a dead rerun writer; warn once; rebuild the .rrd at close."""
        self._rerun_broken = True
        self._live = None
        if self._rerun is not None:
            with contextlib.suppress(Exception):
                self._rerun.close()
            self._rerun = None
        with contextlib.suppress(OSError):  # an empty review file would only puzzle the viewer
            if self.rrd_path.stat().st_size == 0:
                self.rrd_path.unlink()
        error = exc if isinstance(exc, OSError) else OSError(str(exc))
        self.guard.failure(
            self.rrd_path,
            error,
            "the review recording stopped; the trial table (the record) goes on, and the "
            ".rrd is rebuilt from memory when the trial ends if the disk allows",
        )

    def _arrays(self, a: int, b: int) -> list[pa.Array]:
        return [
            pa.array(self._buffer.column(name)[a:b], type=field.type)
            for name, field in zip(self._buffer.names, self._table_schema)
        ]

    def _table(self, complete: bool, journal: bool = False) -> pa.Table:
        n = 0 if journal else len(self._buffer)
        meta = file_metadata(self.metadata, complete, n, journal)
        return pa.Table.from_arrays(self._arrays(0, n), schema=_schema(meta, self._table_schema))

    def _write_table(self, table: pa.Table) -> None:
        atomic_write(self.parquet_path, lambda fd: _write_parquet_fd(table, fd))

    def _write_final(self) -> None:
        self._write_table(self._table(self._final_complete))
        self.written = True
        self.complete = self._final_complete
        # the table holds every row now; the journal's are a duplicate
        self.journal_path.unlink(missing_ok=True)
        fsync_dir(self.folder)

    # ---- end ----
    def close(self, complete: bool) -> bool:
        """Final write (``complete`` recorded). Returns False if the disk refused it: the
        rows stay in memory, pending in ``guard``, retried at its next chance."""
        if self.closed:
            return self.written
        if self._fd >= 0:
            # every row into the journal first: a kill during what follows (rerun's last
            # send, the whole table) then keeps every tick, not all but the last flush's
            self.guard.attempt(self)
        if self._events is not None:
            self._events.unsubscribe(self._on_event)
        self._send_rerun()
        if self._rerun is not None:
            try:
                self._rerun.close(self._buffer)  # the live viewer also gets its last rows
            except Exception as exc:
                self._rerun_failed(exc)
            self._rerun = None
            self._live = None
        self._final_complete = bool(complete)
        self.closed = True
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        self.guard.attempt(self)
        if self._rerun_broken:
            self._rebuild_rrd()
        return self.written

    def _rebuild_rrd(self) -> None:
        """The .rrd again, from the rows in memory, if rerun's writer died during the trial;
        while the disk refuses, the rebuild waits in the guard like any other write."""
        self.guard.attempt(_RrdRebuild(self))


class _RrdRebuild:
    """durable.Pending: a trial's .rrd rebuilt from its recorder's rows in memory."""

    heavy = True

    def __init__(self, recorder: TrialRecorder) -> None:
        self.recorder = recorder
        self.path = recorder.rrd_path

    def retry(self) -> None:
        r = self.recorder
        try:
            write_trial_rrd(r.rrd_path, r._buffer, r._trial_events, **r._rrd_header())
        except OSError:
            raise
        except Exception as exc:  # rerun's writer reports a full disk as RuntimeError
            raise OSError(str(exc)) from None

    def describe(self) -> str:
        return (
            f"review recording of {len(self.recorder)} rows in memory, rebuilt when the disk "
            "allows (the trial table is the record)"
        )


EVENTS_FILE = "events.jsonl"
# whole files a session replaces atomically: a <name>.tmp beside them is a write cut short
WHOLE_FILES = ("weights.npz", "session.toml", "resume.txt", "profile.toml")


def repair_session_files(folder: Path) -> bool:
    """In a session folder no session holds any more: remove half-written whole files and
    cut a torn last line off ``events.jsonl``. True if anything was repaired."""
    events = Path(folder) / EVENTS_FILE
    if events.exists() and _live(events):
        return False  # a session is running there
    repaired = False
    for name in WHOLE_FILES:
        stale = tmp_path_of(Path(folder) / name)
        with contextlib.suppress(FileNotFoundError):
            stale.unlink()
            repaired = True
    with contextlib.suppress(OSError), open(events, "rb+") as fh:
        data = fh.read()
        if data and not data.endswith(b"\n"):  # killed inside a line's write
            fh.truncate(data.rfind(b"\n") + 1)
            repaired = True
    return repaired


def repair_trials(path: str | Path, repair_rrds: bool = True) -> list[Path]:
    """``repair_trial`` for every trial at or below ``path`` (a trial table, a session, a
    subject or a whole data folder) left by a killed run; their ``.rrd`` files are closed
    too (``rerun_log.repair_rrd``) when rerun's tool is at hand. Returns the tables repaired.
    """
    from xrm_teleop.errors import DeviceError
    from xrm_teleop.experiment.rerun_log import repair_rrd
    from xrm_teleop.experiment.viewer import rerun_binary

    path = Path(path)
    if path.is_file() or path.suffix == ".parquet":
        candidates = {path if path.suffix == ".parquet" else path.with_suffix(".parquet")}
    elif path.is_dir():
        leftovers = [*path.rglob(f"*.parquet{JOURNAL_SUFFIX}"), *path.rglob("*.parquet.tmp")]
        candidates = {p.with_name(p.name.rsplit(".", 1)[0]) for p in leftovers}
    else:
        return []
    repaired = [p for p in sorted(candidates) if repair_trial(p)]
    folders = {p.parent for p in candidates}
    if path.is_dir():
        folders |= {p.parent for p in path.rglob(EVENTS_FILE)}
    for folder in sorted(folders):
        repair_session_files(folder)
    binary = None
    if repair_rrds:
        with contextlib.suppress(DeviceError):
            binary = rerun_binary()
    for table in repaired if binary else ():
        rrd = table.with_suffix(".rrd")
        if binary and rrd.is_file():
            with contextlib.suppress(DataError, OSError, subprocess.SubprocessError):
                repair_rrd(rrd, binary)
    return [p for p in repaired if p.exists()]
