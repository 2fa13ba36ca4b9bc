"""Measures, statistics, a table and a figure for the reach tasks (docs/functional-task.md).

Per trial, from the trial table and the targets its metadata lists (``reach.targets``), with
the same rule the task ran live (``reach.targets.replay_reached``):

- ``targets_reached``: targets whose hold was completed;
- ``n_switches``: joint switches (ticks with ``switched``);
- ``switches_per_target``: ``n_switches / targets_reached`` (NaN with none reached);
- ``time_per_target_s``: mean seconds from a target showing to its hold completing;
- ``summed_load`` (for a reach trial): the four servos' Present Load magnitudes summed over
  every tick, since the whole arm meets the walls (a paper trial keeps the shoulder's).

The comparisons: adaptive switching against the fixed order on switches per target, shared
control against ``reach`` on summed load, and both against ``reach`` on targets reached.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xrm_teleop.analysis.stats import StatsResult, paired_stats
from xrm_teleop.paper import REACH_TASKS, TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED
from xrm_teleop.reach.targets import replay_reached, targets_from_metadata
from xrm_teleop.signals import JOINTS, MAGNITUDE_MASK

REACH_FIELDS: tuple[str, ...] = (
    "targets_reached",
    "n_switches",
    "switches_per_target",
    "time_per_target_s",
)
# (measure, method task, baseline task): what each method is for, and that it costs no targets
REACH_COMPARISONS: tuple[tuple[str, str, str], ...] = (
    ("switches_per_target", TASK_REACH_ADAPTIVE, TASK_REACH),
    ("summed_load", TASK_REACH_SHARED, TASK_REACH),
    ("targets_reached", TASK_REACH_ADAPTIVE, TASK_REACH),
    ("targets_reached", TASK_REACH_SHARED, TASK_REACH),
)
# The criteria (method / baseline ratio of the means over subjects)
CRITERIA: tuple[tuple[str, str, str, float], ...] = (
    ("switches_per_target", TASK_REACH_ADAPTIVE, "<=", 0.85),
    ("targets_reached", TASK_REACH_ADAPTIVE, ">=", 0.9),
    ("summed_load", TASK_REACH_SHARED, "<=", 0.8),
    ("targets_reached", TASK_REACH_SHARED, ">=", 0.9),
)
TABLE_MEASURES = ("targets_reached", "switches_per_target", "summed_load", "time_per_target_s")


@dataclass(frozen=True)
class ReachMeasures:
    targets_reached: int
    n_switches: int
    switches_per_target: float
    time_per_target_s: float
    summed_load: float


def arm_summed_load(columns: Mapping[str, np.ndarray]) -> float:
    """The four servos' Present Load magnitudes (bits 0-9) summed over every tick."""
    return float(
        sum(
            (np.asarray(columns[f"{j}_load"], dtype=np.int64) & MAGNITUDE_MASK).sum()
            for j in JOINTS
        )
    )


def reach_measures(
    columns: Mapping[str, np.ndarray], meta: Mapping, period_s: float
) -> ReachMeasures | None:
    """A reach trial's measures (None for a trial that is not one)."""
    targets = targets_from_metadata(dict(meta))
    if not targets:
        return None
    positions = np.column_stack([np.asarray(columns[f"{j}_position"]) for j in JOINTS])
    tracker = replay_reached(positions, targets, period_s)
    reached = tracker.reached
    switched = int(np.count_nonzero(np.asarray(columns.get("switched", []), dtype=bool)))
    times = [
        (r + 1 - s) * period_s
        for s, r in zip(tracker.shown_tick, tracker.reached_tick, strict=False)
    ]
    return ReachMeasures(
        targets_reached=reached,
        n_switches=switched,
        switches_per_target=switched / reached if reached else math.nan,
        time_per_target_s=float(np.mean(times)) if times else math.nan,
        summed_load=arm_summed_load(columns),
    )


def per_subject(rows, measure: str) -> dict[str, dict[str, float]]:
    """{task: {subject: value}} of the reach tasks, from summary rows."""
    out: dict[str, dict[str, float]] = {}
    for r in rows:
        if r.task in REACH_TASKS:
            out.setdefault(r.task, {})[r.subject] = r.values[measure]
    return out


def reach_stats(rows) -> dict[str, StatsResult]:
    """Per measure: condition summaries and the paired tests of ``REACH_COMPARISONS``."""
    out = {}
    for measure in dict.fromkeys(m for m, _, _ in REACH_COMPARISONS).keys() | set(TABLE_MEASURES):
        pairs = tuple((a, b) for m, a, b in REACH_COMPARISONS if m == measure)
        out[measure] = paired_stats(per_subject(rows, measure), pairs, measure)
    return out


def ratio(stats: dict[str, StatsResult], measure: str, task: str) -> float:
    """Mean of ``measure`` in ``task`` over its mean in ``reach`` (NaN if either is missing)."""
    conds = stats[measure].conditions
    if task not in conds or TASK_REACH not in conds or not conds[TASK_REACH].mean:
        return math.nan
    return conds[task].mean / conds[TASK_REACH].mean


def criteria_rows(stats: dict[str, StatsResult]) -> list[tuple[str, str, str, float, float, bool]]:
    """(measure, task, op, bound, ratio, met) for each of the issue's criteria."""
    out = []
    for measure, task, op, bound in CRITERIA:
        r = ratio(stats, measure, task)
        met = (r <= bound) if op == "<=" else (r >= bound)
        out.append((measure, task, op, bound, r, bool(met and r == r)))
    return out


def reach_figure(stats: dict[str, StatsResult], path: Path) -> Path:
    """Switches per target, summed load and targets reached per condition, one line a subject."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    tasks = [t for t in (TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED)]
    panels = (
        ("switches_per_target", "switches per target"),
        ("summed_load", "summed load, four servos (raw)"),
        ("targets_reached", "targets reached"),
    )
    fig = Figure(figsize=(11.0, 3.8), layout="constrained")
    axes = fig.subplots(1, len(panels))
    for ax, (measure, label) in zip(axes, panels, strict=True):
        conds = stats[measure].conditions
        present = [t for t in tasks if t in conds]
        subjects = sorted({s for t in present for s in conds[t].per_subject})
        xs = np.arange(len(present))
        for subject in subjects:
            ys = [conds[t].per_subject.get(subject, np.nan) for t in present]
            ax.plot(xs, ys, marker="o", color="#bbbbbb", linewidth=1, zorder=1)
            ax.annotate(subject, (xs[-1], ys[-1]), fontsize=7, color="#777777",
                        xytext=(4, 0), textcoords="offset points", va="center")  # fmt: skip
        means = [conds[t].mean for t in present]
        sds = [conds[t].sd for t in present]
        ax.errorbar(xs, means, yerr=sds, fmt="s-", color="#1b4f72", capsize=4, zorder=2,
                    label="mean ± sd")  # fmt: skip
        ax.set_xticks(xs, [t.replace("reach_", "reach\n") for t in present])
        ax.set_title(label)
        ax.set_xlim(-0.4, len(present) - 0.4 + 0.5)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle("Reach tasks per subject (grey) and mean ± sd (blue)")
    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def _fmt(v: float, digits: int = 3) -> str:
    if v is None or v != v:
        return "n/a"
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    return f"{v:.{digits}g}"


def reach_section(stats: dict[str, StatsResult], figure: str | None) -> list[str]:
    """The report's section on the reach tasks (empty when there are none)."""
    conds = stats["targets_reached"].conditions
    tasks = [t for t in (TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED) if t in conds]
    if not tasks:
        return []
    lines = [
        "## Reach tasks: adaptive switching and shared control (docs/functional-task.md)",
        "",
        "Each subject counts once (the mean of their trials). Summed load here is the four "
        "servos' Present Load summed over the trial.",
        "",
        "| condition | n | targets reached | switches per target | summed load | "
        "time per target, s |",
        "|---|---|---|---|---|---|",
    ]
    for t in tasks:
        cells = []
        for m in TABLE_MEASURES:
            c = stats[m].conditions.get(t)
            cells.append("n/a" if c is None else f"{_fmt(c.mean)} ({_fmt(c.sd)})")
        lines.append(f"| {t} | {conds[t].n} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mean (sd) over subjects.",
        "",
        "| criterion | ratio to reach | met |",
        "|---|---|---|",
    ]
    for measure, task, op, bound, r, met in criteria_rows(stats):
        lines.append(
            f"| {task}: {measure} {op} {bound}x reach | {_fmt(r)} | {'yes' if met else 'NO'} |"
        )
    lines += [
        "",
        "| comparison (paired over subjects) | measure | n | mean A | mean B | t-test p "
        "| Wilcoxon p |",
        "|---|---|---|---|---|---|---|",
    ]
    for measure, a, b in REACH_COMPARISONS:
        test = stats[measure].comparison(a, b)
        if test is None:
            continue
        lines.append(
            f"| {a} vs {b} | {measure} | {test.n} | {_fmt(test.mean_a)} | {_fmt(test.mean_b)} | "
            f"{_fmt(test.t_p)} | {_fmt(test.wilcoxon_p)} |"
        )
    if figure:
        lines += ["", f"![Reach tasks per subject]({figure})"]
    return lines
