"""Workload ratings (NASA-TLX / PROS-TLX) per condition, beside the load they go with.

Each session folder the analysis read may hold ``workload.csv`` (one row per task, see
``questionnaire.py``). Rows not answered (simulated subjects, non-interactive runs,
skipped questions) are missing, never zero; a subject counts once per condition (the mean of
their answered sessions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from xrm_teleop.analysis.stats import COMPARISONS, StatsResult, paired_stats
from xrm_teleop.analysis.tasks import ordered_tasks
from xrm_teleop.questionnaire import FILE_NAME, read_answers


@dataclass
class WorkloadSummary:
    questionnaire: str  # "nasa-tlx", "pros-tlx" (or "nasa-tlx, pros-tlx" if mixed)
    stats: StatsResult  # per condition: each subject's index
    answered: int  # rows with every subscale rated (in the table)
    missing: int  # rows recorded without ratings
    partial: list[str] = field(default_factory=list)  # "subject task: 4/6 subscales", not tabulated


def workload_summary(session_folders: set[Path]) -> WorkloadSummary | None:
    """The ratings in these session folders; None when no session asked a questionnaire."""
    rows = []
    for folder in sorted(session_folders):
        path = folder / FILE_NAME
        if path.is_file():
            rows += read_answers(path)
    if not rows:
        return None
    per_task: dict[str, dict[str, list[float]]] = {}
    answered = 0
    partial: list[str] = []
    for row in rows:
        index = float(row["index"]) if row.get("index") else math.nan
        if math.isnan(index):
            continue
        if row.get("partial") == "yes":
            partial.append(
                f"{row['subject']} {row['task']}: {row.get('subscales_rated', '?')} subscales"
            )
            continue
        answered += 1
        per_task.setdefault(row["task"], {}).setdefault(row["subject"], []).append(index)
    means = {
        task: {s: sum(v) / len(v) for s, v in subjects.items()}
        for task, subjects in per_task.items()
    }
    kinds = ", ".join(sorted({row["questionnaire"] for row in rows}))
    measure = f"{kinds} index (unweighted mean of the subscales, 0-100), per subject mean"
    stats = paired_stats({t: means[t] for t in ordered_tasks(means)}, COMPARISONS, measure)
    missing = len(rows) - answered - len(partial)
    return WorkloadSummary(kinds, stats, answered, missing, partial)
