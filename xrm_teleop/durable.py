"""Durable writes: every file a session writes goes through one policy for a failing disk.

A full disk (ENOSPC), a quota (EDQUOT), an I/O error (EIO) or any other ``OSError`` from a
write never ends a session and never loses what is in memory:

1. what could not be written is **kept in memory** (the bytes of a whole file, the lines
   of an append-only file, a trial's rows in its recorder);
2. the first failure of each file emits **one** ``warning`` event (not one per tick);
3. every write is **retried** at the next chance (each flush of the trial table, each task
   boundary, the end of the session); a file written again after an error says so;
4. at the end, ``DiskGuard.report()`` says exactly which files are on disk and which are
   not, so the session can print what was kept and how to resume.

Whole files (``weights.npz``, ``session.toml``, the final trial table) are replaced
atomically: written to ``<name>.tmp`` in the same folder, fsynced, renamed over the old
one, and the folder fsynced, so a SIGKILL or a power cut at any moment leaves either the old
file or the new one, never a torn or empty one. Append-only files (``events.jsonl``, a
trial's journal) are truncated back to their last good length when a write fails half-way,
so a retry never leaves a torn record in the middle.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from xrm_teleop.events import EventLog

try:
    import fcntl
except ImportError:  # Windows: no advisory locks
    fcntl = None  # type: ignore[assignment]


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a power cut could otherwise bring the old file back)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def tmp_path_of(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def write_all(fd: int, data: bytes | memoryview) -> None:
    """os.write until every byte is out (a short write is not an error, just unfinished)."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def append_record(fd: int, data: bytes | memoryview, size: int, sync: bool = False) -> int:
    """Append one whole record at ``size`` (the file's last good length) or none: a failed
    write (or fsync: EIO) is cut back to ``size``, so a retry never leaves a torn or doubled
    record. Returns the new good length."""
    try:
        write_all(fd, data)
        if sync:
            os.fsync(fd)
    except OSError:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, size)
            os.lseek(fd, size, os.SEEK_SET)  # a descriptor without O_APPEND stays past the cut
        raise
    return size + memoryview(data).nbytes


def atomic_write(path: Path, data: bytes | Callable[[int], None]) -> None:
    """Replace ``path`` with ``data`` (bytes, or a function writing to an fd) atomically.

    On any failure the temporary file is removed and the old ``path`` is left untouched.
    """
    path = Path(path)
    tmp = tmp_path_of(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            if callable(data):
                data(fd)
            else:
                write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def describe_error(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


class Pending(Protocol):
    """Something not (fully) on disk yet that knows how to try again.

    ``heavy`` items (a whole trial table, a rebuilt .rrd: 10-1000 ms) are not retried from
    inside a running trial's tick, only between tasks and at the end (``retry_all``).
    """

    path: Path

    @property
    def heavy(self) -> bool: ...

    def retry(self) -> None:
        """Write what is missing; raise OSError if the disk still refuses."""
        ...

    def describe(self) -> str:
        """What is missing, for the final report (e.g. '6000 rows in memory')."""
        ...


@dataclass
class _WholeFile:
    path: Path
    data: bytes
    heavy: bool = False  # weights, session.toml: a few kB

    def retry(self) -> None:
        atomic_write(self.path, self.data)

    def describe(self) -> str:
        return f"{len(self.data)} bytes in memory"


@dataclass
class DiskGuard:
    """The policy above, for one session (or one recorder used on its own).

    ``events`` receives the warnings; it may be None (tests, tools). Files are keyed by path.
    """

    events: EventLog | None = None
    pending: dict[Path, Pending] = field(default_factory=dict)
    failed: dict[Path, str] = field(default_factory=dict)  # path -> first error, ever
    lost: dict[Path, str] = field(default_factory=dict)  # never to be written (e.g. review .rrd)

    def warn(self, message: str, path: Path) -> None:
        if self.events is not None:
            self.events.emit("warning", message, path=str(path))

    def failure(self, path: Path, exc: OSError, kept: str) -> None:
        """Note a failed write of ``path``; warn only on its first failure."""
        path = Path(path)
        if path in self.failed:
            return
        self.failed[path] = describe_error(exc)
        self.warn(
            f"cannot write {path.name} ({describe_error(exc)}): {kept}; retrying as the session "
            "goes on. Free some disk space: nothing is lost while the program runs",
            path,
        )

    def recovered(self, path: Path) -> None:
        self.warn(f"{Path(path).name} written after the earlier disk error", path)

    def attempt(self, item: Pending) -> bool:
        """Try ``item`` now; on failure keep it pending (warned once). True when written."""
        try:
            item.retry()
        except OSError as exc:
            self.pending[item.path] = item
            self.failure(item.path, exc, item.describe())
            return False
        if self.pending.pop(item.path, None) is not None:
            self.recovered(item.path)
        return True

    def write_file(self, path: Path, data: bytes) -> bool:
        """Replace ``path`` with ``data`` atomically, now or at a later retry."""
        return self.attempt(_WholeFile(Path(path), bytes(data)))

    def retry_all(self, heavy: bool = True) -> bool:
        """Retry everything pending (without ``heavy``: only the light items, as from inside
        a trial's tick); True when nothing is pending any more."""
        for item in list(self.pending.values()):
            if heavy or not item.heavy:
                self.attempt(item)  # a pending path has warned already: no second warning
        return not self.pending

    def give_up(self, path: Path, why: str) -> None:
        """``path`` will not be (fully) written; say so in the report."""
        self.lost[Path(path)] = why

    @property
    def clean(self) -> bool:
        return not self.failed and not self.lost

    def report(self) -> str:
        """What is on disk and what is not, after any disk error (empty if there was none)."""
        if self.clean:
            return ""
        lines = []
        if self.pending:
            lines.append("NOT written (the disk refused; the data was in memory only):")
            lines += [f"  {p}: {item.describe()}" for p, item in self.pending.items()]
        if self.lost:
            lines.append("Incomplete for good:")
            lines += [f"  {path}: {why}" for path, why in self.lost.items()]
        recovered = [p for p in self.failed if p not in self.pending and p not in self.lost]
        if recovered:
            lines.append("Written after a disk error (complete on disk):")
            lines += [f"  {p}" for p in recovered]
        return "\n".join(lines)


class AppendFile:
    """An append-only text file (``events.jsonl``) whose lines survive a failing disk.

    Each line is written with one ``os.write`` (no fsync: a crashed process loses nothing
    that was written; the kernel has it). Lines that cannot be written wait in memory, in
    order, and go out before the next line; a half-written line is cut off again. The file is
    flock-ed while open: a repair leaves a live session's folder alone.
    """

    heavy = False

    def __init__(self, path: Path, guard: DiskGuard) -> None:
        self.path = Path(path)
        self.guard = guard
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if fcntl is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self._size = os.fstat(self._fd).st_size
        self._queue: list[bytes] = []
        self._busy = False  # a warning emitted from inside a write comes back here

    def append(self, line: str) -> None:
        self._queue.append(line.encode("utf-8"))
        if not self._busy:
            self.guard.attempt(self)

    def retry(self) -> None:
        if self._fd < 0:
            raise OSError(f"{self.path} is closed")
        self._busy = True
        try:
            while self._queue:
                self._size = append_record(self._fd, b"".join(self._queue), self._size)
                del self._queue[: len(self._queue)]
        finally:
            self._busy = False

    def describe(self) -> str:
        return f"{len(self._queue)} lines in memory"

    def close(self) -> None:
        if self._fd >= 0:
            self.guard.attempt(self)
            os.close(self._fd)
            self._fd = -1
