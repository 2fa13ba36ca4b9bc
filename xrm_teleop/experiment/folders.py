"""The subjects/ tree on disk: IDs, fresh session folders, the event file, what a session records.

    subjects/<ID>/profile.toml                   pseudonymous ID (+ operator model if simulated)
    subjects/<ID>/sessions/<UTC timestamp>/
        session.toml        fully resolved config, software and URDF versions, seed, task order
        01-training.parquet 01-training.rrd  02-no_feedback.parquet ...   one pair per task
        weights.npz         the learner after training
        events.jsonl        every event (task start/end, tactor on/off, device lost/back, marks)

An existing session folder is never reused and nothing here overwrites a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop import __version__
from xrm_teleop.config import SAFE_NAME, check_name
from xrm_teleop.durable import AppendFile, DiskGuard, atomic_write
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.events import Event

SUBJECT_ID = SAFE_NAME
# Refuse to record below this: a 5-minute trial takes a few MB, a 4-hour one ~150 MB.
MIN_FREE_BYTES = 200 * 1024 * 1024


def check_subject_id(subject_id: str) -> str:
    return check_name(subject_id, "subject ID")


def check_subject_case(subjects_dir: Path, subject_id: str) -> None:
    """Refuse an ID that differs only by case from an existing subject's folder: on a
    case-insensitive file system (macOS, Windows) S01 and s01 would share one folder."""
    try:
        existing = [p.name for p in Path(subjects_dir).iterdir() if p.is_dir()]
    except OSError:
        return  # no subjects folder yet
    for name in existing:
        if name != subject_id and name.casefold() == subject_id.casefold():
            raise ConfigError(
                f"subject ID {subject_id!r} differs only by case from the existing subject "
                f"{name!r} in {subjects_dir}: use {name!r} for that subject, or another ID"
            )


def nearest_existing(folder: Path) -> Path:
    """``folder`` if it exists, else its nearest ancestor that does."""
    folder = Path(folder).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_writable(folder: Path, need_bytes: int | None = None, *, create: bool = True) -> None:
    """Refuse (DataError) when ``folder`` cannot be created or written, or has less than
    ``need_bytes`` free (default ``MIN_FREE_BYTES``, read when called).

    ``create=False`` leaves a folder that does not exist yet uncreated and checks the folder
    it would be made in instead, so a command refused later (a bad option, a device that
    does not open) leaves nothing behind."""
    if need_bytes is None:
        need_bytes = MIN_FREE_BYTES
    if not create and not Path(folder).exists():
        parent = nearest_existing(folder)
        if not parent.is_dir():
            raise DataError(
                f"cannot create the recording folder {folder}: {parent} is not a folder; "
                "choose a writable data folder (--subjects-dir)"
            )
        folder = parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(
            f"cannot create the recording folder {folder} ({exc.strerror or exc}); "
            "choose a writable data folder (--subjects-dir)"
        ) from None
    if not folder.is_dir():
        raise DataError(
            f"the recording folder {folder} is not a folder; choose a data folder (--subjects-dir)"
        )
    try:
        # A real write: os.access() lies for root and on some network mounts. Unique names,
        # as study workers share folders.
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise DataError(
            f"the recording folder {folder} is not writable ({exc.strerror or exc}); "
            "fix its permissions or choose another data folder (--subjects-dir)"
        ) from None
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise DataError(
            f"only {free / 1e6:.1f} MB free in {folder}; recording needs at least "
            f"{need_bytes / 1e6:.0f} MB: free some space or record elsewhere (--subjects-dir)"
        )


# Written (O_EXCL) into every output folder a run takes: a second run on the same --out, even
# one started in the same instant, finds it there and is refused.
RUN_CLAIM = ".xrm-teleop-run"


def claim_out_dir(out: Path, option: str = "--out") -> Path:
    """Take ``out`` (new, or an existing empty folder) for this run alone, or ConfigError.

    The check and the claim are one atomic step (an O_EXCL claim file inside it), so two runs
    given one ``--out`` can never both write there: the second is refused, nothing made."""
    out = Path(out)
    if os.path.lexists(out) and not out.is_dir():
        raise ConfigError(f"{option} {out}: is a file, not a folder; give a folder for the run")
    if out.is_dir() and any(p.name != RUN_CLAIM for p in out.iterdir()):
        raise ConfigError(
            f"{option} {out}: already holds an earlier run; nothing there is reused or "
            "overwritten: give a new folder (or move that one away)"
        )
    made = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {out}: cannot create it ({exc.strerror or exc})") from None
    claim = out / RUN_CLAIM
    try:
        fd = os.open(claim, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise ConfigError(
            f"{option} {out}: another run has taken it (its {RUN_CLAIM} is there); give a new "
            "folder"
        ) from None
    except OSError as exc:
        if made:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise ConfigError(f"{option} {out}: cannot write in it ({exc.strerror or exc})") from None
    with os.fdopen(fd, "w") as fh:
        fh.write(json.dumps({"pid": os.getpid(), "utc": datetime.now(UTC).isoformat()}) + "\n")
    return out


def new_session_dir(subject_dir: Path, now: datetime | None = None) -> Path:
    """A fresh sessions/<UTC timestamp> folder; never an existing one."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    sessions = subject_dir / "sessions"
    sessions.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        candidate = sessions / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            continue
    raise DataError(f"{sessions}: could not create a new session folder")


def write_human_profile(subject_dir: Path, subject_id: str) -> None:
    """profile.toml for a person: the pseudonymous ID only (never overwrites one)."""
    import tomli_w

    profile = subject_dir / "profile.toml"
    if profile.exists():
        return
    profile.write_text(
        "# Pseudonymous subject profile: no names or identifying details here.\n"
        + tomli_w.dumps(
            {
                "id": subject_id,
                "simulated": False,
                "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            }
        ),
        encoding="utf-8",
    )


def software_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    versions = {
        "xrm_teleop": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    for dist in ("pybullet", "rerun-sdk", "pyarrow", "pygame", "pyserial"):
        with contextlib.suppress(PackageNotFoundError):
            versions[dist] = version(dist)
    return versions


def urdf_digests(urdf_dir: Path) -> dict[str, str]:
    return {
        name: hashlib.sha256((urdf_dir / name).read_bytes()).hexdigest()[:16]
        for name in ("xrm.urdf", "workspace.urdf")
    }


def write_session_toml(folder: Path, data: dict[str, Any], guard: DiskGuard | None = None) -> Path:
    """session.toml, replaced atomically (it is rewritten as the session goes: workload
    answers), through ``guard`` when given (a full disk keeps it in memory, retried)."""
    import tomli_w

    from xrm_teleop.config import to_mapping

    path = folder / "session.toml"
    blob = tomli_w.dumps(to_mapping(data)).encode("utf-8")
    if guard is None:
        atomic_write(path, blob)
    else:
        guard.write_file(path, blob)
    return path


class EventFile:
    """Appends each event to events.jsonl as it happens (one write per line: survives a
    crash). Through a ``DiskGuard``: on a full disk the lines wait in memory, in order."""

    def __init__(self, path: Path, guard: DiskGuard | None = None) -> None:
        self.path = path
        self.guard = guard if guard is not None else DiskGuard()
        self._file = AppendFile(path, self.guard)
        self.task = ""

    def __call__(self, event: Event) -> None:
        record = {
            "task": self.task,
            "tick": event.tick,
            "time_s": round(event.time_s, 6),
            "kind": event.kind,
            "message": event.message,
            "data": event.data,
            "utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
        }
        self._file.append(json.dumps(record, default=str) + "\n")

    def close(self) -> None:
        self._file.close()
