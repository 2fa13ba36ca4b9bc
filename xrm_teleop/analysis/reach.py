"""Measures, statistics, a table and a figure for the reach tasks (docs/functional-task.md).

Per trial, from the trial table and the targets its metadata lists (``reach.targets``), with
the same rule the task ran live (``reach.targets.replay_reached``):

- ``targets_reached``: targets whose hold was completed;
- ``n_switches``: joint switches (ticks with ``switched``);
- ``switches_per_target``: ``n_switches / targets_reached`` (NaN with none reached);
- ``time_per_target_s``: mean seconds from a target showing to its hold completing;
- ``summed_load`` (for a reach trial): the four servos' Present Load magnitudes summed over
  every tick, since the whole arm meets the walls (a paper trial keeps the shoulder's);
- ``impact_load``: the part of each tick's four-servo load above the subject's
  **free-motion envelope**, summed over the trial: sum of max(0, load_t - E). E is the
  median + 4 robust sd of the summed load on the moving ticks of the subject's reach warm-up
  (the trial metadata's ``reach.free_motion_envelope``; the trial's own moving ticks if it
  has none). The paper's reading of its own result: predictive feedback "recorded no
  electrical load significantly above that originating from robot arm motion through free
  space". Free motion costs load on every moving tick (gearbox friction, the held joints
  reacting), so over a 5-minute trial ``summed_load`` measures mostly how much the arm
  moved; ``impact_load`` measures what the walls added. It needs only Present Load, so it
  works on a real arm;
- ``contact_load``: the summed load on ticks with ground-truth wall contact (the
  simulation's check on ``impact_load``; NaN where contact is unknown, as on a real arm).

The comparisons: adaptive switching against the fixed order on switches per target, shared
control against ``reach`` on summed load and on impact load, and both against ``reach`` on
targets reached.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xrm_teleop.analysis.stats import StatsResult, paired_stats
from xrm_teleop.paper import REACH_TASKS, TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED
from xrm_teleop.reach.assist import robust_envelope
from xrm_teleop.reach.targets import replay_reached, targets_from_metadata
from xrm_teleop.signals import JOINTS, MAGNITUDE_MASK
from xrm_teleop.trial_table import known_contact

REACH_FIELDS: tuple[str, ...] = (
    "targets_reached",
    "n_switches",
    "switches_per_target",
    "time_per_target_s",
    "impact_load",
    "contact_load",
)
# (measure, method task, baseline task): what each method is for, and that it costs no targets
REACH_COMPARISONS: tuple[tuple[str, str, str], ...] = (
    ("switches_per_target", TASK_REACH_ADAPTIVE, TASK_REACH),
    ("summed_load", TASK_REACH_SHARED, TASK_REACH),
    ("impact_load", TASK_REACH_SHARED, TASK_REACH),
    ("targets_reached", TASK_REACH_ADAPTIVE, TASK_REACH),
    ("targets_reached", TASK_REACH_SHARED, TASK_REACH),
)
# The criteria (method / baseline ratio of the means over subjects), and the same
# 0.8x bound on the load the walls add (``impact_load``: what shared control acts on)
CRITERIA: tuple[tuple[str, str, str, float], ...] = (
    ("switches_per_target", TASK_REACH_ADAPTIVE, "<=", 0.85),
    ("targets_reached", TASK_REACH_ADAPTIVE, ">=", 0.9),
    ("summed_load", TASK_REACH_SHARED, "<=", 0.8),
    ("impact_load", TASK_REACH_SHARED, "<=", 0.8),
    ("targets_reached", TASK_REACH_SHARED, ">=", 0.9),
)
TABLE_MEASURES = (
    "targets_reached",
    "switches_per_target",
    "summed_load",
    "impact_load",
    "contact_load",
    "time_per_target_s",
)


@dataclass(frozen=True)
class ReachMeasures:
    targets_reached: int
    n_switches: int
    switches_per_target: float
    time_per_target_s: float
    summed_load: float
    impact_load: float
    contact_load: float


def arm_load(columns: Mapping[str, np.ndarray]) -> np.ndarray:
    """Each tick's four servo Present Load magnitudes (bits 0-9) summed, raw units."""
    return np.sum(
        [np.asarray(columns[f"{j}_load"], dtype=np.int64) & MAGNITUDE_MASK for j in JOINTS],
        axis=0,
    )


def arm_summed_load(columns: Mapping[str, np.ndarray]) -> float:
    """The four servos' Present Load magnitudes (bits 0-9) summed over every tick."""
    return float(arm_load(columns).sum())


def free_motion_envelope(columns: Mapping[str, np.ndarray], meta: Mapping) -> float:
    """E of ``impact_load``: the reach warm-up's, from the metadata; else this trial's own."""
    saved = (meta.get("reach") or {}).get("free_motion_envelope")
    if saved is not None and math.isfinite(float(saved)):
        return float(saved)
    load = arm_load(columns)
    moving = np.asarray(columns["command_velocity"], dtype=float) != 0.0
    own = robust_envelope(load[moving])
    return own if own is not None else math.inf


def impact_load(columns: Mapping[str, np.ndarray], envelope: float) -> float:
    """Sum over ticks of the four-servo load above ``envelope`` (raw units)."""
    excess = arm_load(columns).astype(float) - envelope
    return float(excess[excess > 0.0].sum())


def contact_load(columns: Mapping[str, np.ndarray]) -> float:
    """The four-servo load summed over ground-truth contact ticks (NaN when unknown)."""
    touch = known_contact(columns.get("contact"))
    if touch is None:
        return math.nan
    return float(arm_load(columns)[touch].sum())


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
        impact_load=impact_load(columns, free_motion_envelope(columns, meta)),
        contact_load=contact_load(columns),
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
        ("impact_load", "impact load: above free motion (raw)"),
        ("targets_reached", "targets reached"),
    )
    fig = Figure(figsize=(14.0, 3.8), layout="constrained")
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
        "servos' Present Load summed over the trial; impact load, the part of it above the "
        "subject's free-motion envelope (analysis/reach.py); contact load, the summed load on "
        "ground-truth contact ticks (simulation only).",
        "",
        "| condition | n | targets reached | switches per target | summed load | "
        "impact load | contact load | time per target, s |",
        "|---|---|---|---|---|---|---|---|",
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
