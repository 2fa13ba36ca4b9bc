"""Find and read trial tables (Parquet) under a trial file, session, subject or study folder.

Layout read (written by ``experiment.session`` and ``experiment.recording``; the file itself
is ``xrm_teleop.trial_file``): ``subjects/<ID>/sessions/<UTC timestamp>/NN-<task>.parquet``,
each with its metadata object (subject, task, complete, thresholds, ...). Reading is
tolerant: a missing metadata key is ``None``; a missing optional column is simply absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xrm_teleop.errors import DataError
from xrm_teleop.trial_file import (
    TrialMeta,
    parse_trial_name,
    read_trial_file,
    read_trial_metadata,
    tick_period,
)
from xrm_teleop.trial_table import TUNING_COLUMNS

TUNED_COLUMN_NAMES: tuple[str, ...] = tuple(c[0] for c in TUNING_COLUMNS)
# Columns analysis uses; only these are read (a trial table has ~40).
WANTED_COLUMNS: tuple[str, ...] = (
    "tick",
    "time_s",
    "shoulder_position",
    "shoulder_speed",
    "shoulder_load_magnitude",
    "prediction",
    "tactor_shoulder",
    "contact",
    "input_ok",
    # the reach tasks' measures (analysis/reach.py): every joint, the switches, the command
    *(f"{j}_{what}" for j in ("elbow", "wrist", "hand") for what in ("position", "load")),
    "shoulder_load",
    "switched",
    "stick_buttons",  # the user's signal presses (analysis/cue_timing.py)
    *TUNED_COLUMN_NAMES,  # tuned trials only
    "command_velocity",
)
REQUIRED_COLUMNS: tuple[str, ...] = ("shoulder_position", "shoulder_load_magnitude")


@dataclass
class Trial:
    """One trial table: where it came from, its metadata and the columns analysis needs."""

    path: Path
    subject: str
    session: str
    task: str
    task_index: int | None
    meta: TrialMeta
    columns: dict[str, np.ndarray]

    @property
    def period_s(self) -> float:
        """Tick period, s (``trial_file.tick_period``: metadata, else time_s, else 50 ms)."""
        return tick_period(self.meta.period_s, self.columns.get("time_s"))

    @property
    def label(self) -> str:
        return f"{self.subject}/{self.session}/{self.path.name}"


@dataclass(frozen=True)
class Skipped:
    """A trial file left out of the analysis, and why."""

    path: Path
    reason: str


@dataclass
class LoadResult:
    trials: list[Trial]
    skipped: list[Skipped]


def read_metadata(path: str | Path) -> TrialMeta:
    """The trial's metadata (``trial_file.read_trial_metadata``)."""
    return read_trial_metadata(path)


def _names_from_path(path: Path) -> tuple[str | None, str, int | None, str | None]:
    """(subject, session, task_index, task) guessed from ``subjects/<ID>/sessions/<ts>/NN-task``."""
    parsed = parse_trial_name(path.name)
    index, task = parsed if parsed else (None, None)
    session = path.parent.name
    subject = None
    if path.parent.parent.name == "sessions":
        subject = path.parent.parent.parent.name
    return subject, session, index, task


def read_trial(path: str | Path) -> Trial:
    """Read one trial table. Raises DataError if unreadable or a required column is missing."""
    path = Path(path)
    trial = read_trial_file(path, WANTED_COLUMNS, required=REQUIRED_COLUMNS)
    meta, columns = trial.meta, trial.columns
    p_subject, session, p_index, p_task = _names_from_path(path)
    return Trial(
        path=path,
        subject=meta.subject or p_subject or "unknown",
        session=session,
        task=meta.task or p_task or "unknown",
        task_index=meta.task_index if meta.task_index is not None else p_index,
        meta=meta,
        columns=columns,
    )


def _session_trials(session_dir: Path) -> list[Path]:
    return sorted(p for p in session_dir.glob("*.parquet") if p.is_file())


def _subject_sessions(subject_dir: Path, all_sessions: bool) -> list[Path]:
    sessions_dir = subject_dir / "sessions"
    # UTC timestamps sort lexically in time order; sessions without trials do not count.
    sessions = sorted(d for d in sessions_dir.iterdir() if d.is_dir() and _session_trials(d))
    if not all_sessions:
        sessions = sessions[-1:]
    return sessions


def _is_subject_dir(d: Path) -> bool:
    return (d / "sessions").is_dir()


def find_trial_files(path: str | Path, all_sessions: bool = False) -> list[Path]:
    """Trial files under ``path`` (a trial file, session, subject, subjects/ or study folder).

    For a subject, only its latest session is used unless ``all_sessions`` (``load_trials``
    then adds tasks the latest session lacks from earlier ones: resumed sessions).
    """
    path = Path(path)
    if not path.exists():
        raise DataError(
            f"{path}: no such file or folder; give a trial file or a session/subject folder"
        )
    if path.is_file():
        if path.suffix != ".parquet":
            raise DataError(f"{path}: not a trial table (.parquet)")
        return [path]
    if _session_trials(path):
        return _session_trials(path)
    if _is_subject_dir(path):
        subject_dirs = [path]
    else:
        root = path / "subjects" if (path / "subjects").is_dir() else path
        subject_dirs = sorted(d for d in root.iterdir() if d.is_dir() and _is_subject_dir(d))
        if not subject_dirs:
            # A study folder may nest subjects/ one level deeper (e.g. one folder per condition).
            subject_dirs = sorted({p.parent for p in path.glob("**/sessions") if p.is_dir()})
    files: list[Path] = []
    for subject_dir in subject_dirs:
        for session in _subject_sessions(subject_dir, all_sessions):
            files += _session_trials(session)
    return files


def load_trials(
    path: str | Path, *, all_sessions: bool = False, include_incomplete: bool = False
) -> LoadResult:
    """Read every trial under ``path``; unreadable and (by default) incomplete trials are
    skipped, with the reason."""
    files = find_trial_files(path, all_sessions)
    if not files:
        raise DataError(
            f"{path}: no trial tables (NN-<task>.parquet) found; give a trial file, a session "
            "folder, a subject folder or a folder holding subjects/"
        )
    trials: list[Trial] = []
    skipped: list[Skipped] = []
    for f in files:
        try:
            trial = read_trial(f)
        except DataError as exc:
            skipped.append(Skipped(f, str(exc).removeprefix(f"{f}: ")))
            continue
        if trial.meta.complete is False and not include_incomplete:
            skipped.append(Skipped(f, "incomplete (complete=false); use --include-incomplete"))
            continue
        if _is_empty(trial):
            skipped.append(Skipped(f, "no rows"))
            continue
        trials.append(trial)
    if not all_sessions:
        trials += _resumed_tasks(path, files, trials)
    return LoadResult(trials, skipped)


def _is_empty(trial: Trial) -> bool:
    return len(trial.columns["shoulder_position"]) == 0


def _resumed_tasks(path: str | Path, used: list[Path], trials: list[Trial]) -> list[Trial]:
    """Tasks a subject's latest session lacks, from its newest earlier session that has them
    complete: a session interrupted and resumed (``--tasks``) spreads one subject's tasks over
    two folders, and the analysis should see them together."""
    path = Path(path)
    if path.is_file() or _session_trials(path):
        return []
    have = {(t.subject, t.task) for t in trials}
    extra: list[Trial] = []
    earlier = sorted(set(find_trial_files(path, all_sessions=True)) - set(used), reverse=True)
    for f in earlier:  # newest session first: timestamps sort as text
        try:
            trial = read_trial(f)
        except DataError:
            continue
        key = (trial.subject, trial.task)
        if trial.meta.complete is False or key in have or _is_empty(trial):
            continue
        have.add(key)
        extra.append(trial)
    return extra
