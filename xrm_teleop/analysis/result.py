"""Everything analysis computes, as one result object: load -> metrics -> bins -> stats.

``compute_analysis`` is all numbers; figures and the report (``report.py``) are drawn from the
``AnalysisResult`` alone, never from the trial files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.analysis.load import Skipped, Trial, load_trials
from xrm_teleop.analysis.metrics import (
    BinSummary,
    MetricsConfig,
    TrialMetrics,
    bin_summaries,
    trial_metrics,
)
from xrm_teleop.analysis.reach import REACH_FIELDS, reach_stats
from xrm_teleop.analysis.settings import (
    SettingGroup,
    SubjectSettings,
    setting_groups,
    subject_settings,
)
from xrm_teleop.analysis.stats import COMPARISONS, StatsResult, summed_load_stats
from xrm_teleop.analysis.tasks import ordered_tasks
from xrm_teleop.analysis.workload import WorkloadSummary, workload_summary
from xrm_teleop.errors import DataError
from xrm_teleop.paper import REACH_TASKS

# Per subject x task columns of summary.csv (each the mean over that subject's trials).
SUMMARY_FIELDS: tuple[str, ...] = (
    "summed_load",
    "mean_load",
    "peak_load",
    "time_in_contact_s",
    "n_contacts",
    "n_cues",
    "cue_on_s",
    "false_alarms",
    "cued_contacts",
    "median_lead_time_s",
    "time_at_walls_s",
    "time_free_s",
    "input_lost_s",
    "duration_s",
    *REACH_FIELDS,
)


@dataclass
class SubjectTaskRow:
    """One row of summary.csv: a subject's mean measures in one task."""

    subject: str
    task: str
    n_trials: int
    sessions: list[str]
    values: dict[str, float]
    contact_unknown: int = 0  # trials without ground-truth contact (their contact measures NaN)

    @property
    def contact_known(self) -> bool:
        """At least one trial had contact, so the contact measures are means over those."""
        return self.contact_unknown < self.n_trials


@dataclass
class AnalysisResult:
    """Everything analysis computed; figures and the report are drawn from this alone."""

    source: Path
    config: MetricsConfig
    trials: list[TrialMetrics]
    skipped: list[Skipped]
    rows: list[SubjectTaskRow]
    stats: StatsResult
    bins: dict[str, BinSummary]
    settings: dict[str, list[SettingGroup]]  # key -> [(value, [trial labels])]
    seeds: dict[str, Any]  # trial label -> seed
    subject: str | None  # whose bins Fig. 5 shows
    subject_settings: list[SubjectSettings] = field(default_factory=list)
    contact_unknown: list[str] = field(default_factory=list)  # labels of trials without contact
    # trial label -> its device faults ("sleeve: device_lost at 12.3 s"), the ones recorded in
    # its metadata (a device lost or failing during the trial, or already at its start)
    device_faults: dict[str, list[str]] = field(default_factory=dict)
    workload: WorkloadSummary | None = None  # questionnaire ratings, when sessions asked any
    reach: dict[str, StatsResult] | None = None  # the reach tasks' statistics, per measure
    out_dir: Path | None = None
    report_path: Path | None = None
    figures: dict[str, Path] = field(default_factory=dict)

    @property
    def subjects(self) -> list[str]:
        return sorted({m.subject for m in self.trials})

    @property
    def tasks(self) -> list[str]:
        return ordered_tasks({m.task for m in self.trials})


def _nanmean(values: list[float]) -> float:
    arr = np.array(values, dtype=float)
    arr = arr[~np.isnan(arr)]
    return float(arr.mean()) if arr.size else math.nan


def subject_task_rows(metrics: list[TrialMetrics]) -> list[SubjectTaskRow]:
    """One row per subject x task: the mean of each SUMMARY_FIELDS measure over its trials."""
    rows = []
    for subject in sorted({m.subject for m in metrics}):
        for task in ordered_tasks({m.task for m in metrics if m.subject == subject}):
            mine = [m for m in metrics if m.subject == subject and m.task == task]
            values = {f: _nanmean([getattr(m, f) for m in mine]) for f in SUMMARY_FIELDS}
            sessions = sorted({m.session for m in mine})
            unknown = sum(not m.contact_known for m in mine)
            rows.append(SubjectTaskRow(subject, task, len(mine), sessions, values, unknown))
    return rows


def summed_load_by_task(rows: list[SubjectTaskRow]) -> dict[str, dict[str, float]]:
    """{task: {subject: mean summed load}}, tasks in the paper's order: what stats tests."""
    per_task: dict[str, dict[str, float]] = {}
    for r in rows:
        per_task.setdefault(r.task, {})[r.subject] = r.values["summed_load"]
    return {t: per_task[t] for t in ordered_tasks(per_task)}


def figure_subject(bins: dict[str, BinSummary], requested: str | None) -> str:
    """The subject the single-subject figure shows: ``requested``, else the one with the most
    conditions (first by name among equals)."""
    subjects = sorted({s for b in bins.values() for s in b.subjects})
    if requested is not None:
        if requested not in subjects:
            raise DataError(
                f"subject {requested!r} not found; subjects here: {', '.join(subjects)}"
            )
        return requested
    return max(
        subjects,
        key=lambda s: (sum(s in b.subjects for b in bins.values()), -subjects.index(s)),
    )


def trial_faults(metadata: dict[str, Any]) -> list[str]:
    """A trial's ``device_faults`` (session.DeviceFaults) as short lines, in order."""
    faults = metadata.get("device_faults")
    if not isinstance(faults, list):
        return []
    lines = []
    for f in faults:
        if isinstance(f, dict):
            when = "from the start" if f.get("carried") else f"at {f.get('time_s', '?')} s"
            lines.append(f"{f.get('device', '?')}: {f.get('kind', '?')} {when}")
    return lines


def _usable_trials(
    path: str | Path, all_sessions: bool, include_incomplete: bool
) -> tuple[list[Trial], list[Skipped]]:
    loaded = load_trials(path, all_sessions=all_sessions, include_incomplete=include_incomplete)
    if not loaded.trials:
        reasons = "; ".join(f"{s.path.name}: {s.reason}" for s in loaded.skipped)
        raise DataError(f"{path}: no usable trials ({reasons})")
    return loaded.trials, loaded.skipped


def compute_analysis(
    path: str | Path,
    *,
    all_sessions: bool = False,
    include_incomplete: bool = False,
    config: MetricsConfig | None = None,
    subject: str | None = None,
) -> AnalysisResult:
    """Load every trial under ``path`` and compute metrics, bin profiles and statistics."""
    config = config or MetricsConfig()
    config.validate()
    trials, skipped = _usable_trials(path, all_sessions, include_incomplete)
    metrics = [trial_metrics(t, config) for t in trials]
    rows = subject_task_rows(metrics)
    bins = bin_summaries(metrics)
    return AnalysisResult(
        source=Path(path),
        config=config,
        trials=metrics,
        skipped=skipped,
        rows=rows,
        stats=summed_load_stats(summed_load_by_task(rows), COMPARISONS),
        bins=bins,
        settings=setting_groups(trials),
        seeds={t.label: t.meta.seed for t in trials},
        subject=figure_subject(bins, subject),
        subject_settings=subject_settings(trials),
        contact_unknown=[
            t.label for t, m in zip(trials, metrics, strict=True) if not m.contact_known
        ],
        device_faults={t.label: faults for t in trials if (faults := trial_faults(t.meta.raw))},
        workload=workload_summary({t.path.parent for t in trials}),
        reach=reach_stats(rows) if any(r.task in REACH_TASKS for r in rows) else None,
    )
