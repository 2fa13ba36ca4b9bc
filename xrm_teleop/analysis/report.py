"""From a path to a written report: compute (``result.py``), then render.

``write_report`` turns an ``AnalysisResult`` into report.md, summary.csv, trials.csv,
stats.json and PNGs; ``analyze_path`` computes and writes, and is what the ``analyze``,
``demo`` and ``study`` commands call. report.md is built one section per function
(``_section_*``), each returning its lines.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.analysis.figures import (
    aggregate_bins_figure,
    key_finding_figure,
    subject_bins_figure,
)
from xrm_teleop.analysis.metrics import CONTACT_MEASURES, MetricsConfig
from xrm_teleop.analysis.result import (
    SUMMARY_FIELDS,
    AnalysisResult,
    SubjectTaskRow,
    compute_analysis,
)
from xrm_teleop.analysis.settings import (
    COMMON_KEYS,
    CalibrationSummary,
    NoiseStats,
    SubjectSettings,
    settings_record,
)
from xrm_teleop.analysis.stats import KEY_COMPARISON, StatsResult, json_safe
from xrm_teleop.analysis.tasks import ordered_tasks, task_label
from xrm_teleop.errors import DataError

FIGURES: dict[str, str] = {
    "key_finding": "fig-key-finding.png",
    "aggregate_bins": "fig-bins-aggregate.png",
    "subject_bins": "fig-bins-subject.png",
    "reach": "fig-reach.png",  # only with reach tasks
}
NOT_AVAILABLE = "n/a"  # a measure that cannot be computed from what was recorded


def default_out_dir(path: str | Path) -> Path:
    """``<PATH>/analysis`` (beside a trial file when PATH is one)."""
    path = Path(path)
    return (path.parent if path.is_file() else path) / "analysis"


def choose_out_dir(requested: str | Path, force: bool = False) -> Path:
    """``requested`` unless it holds files and not ``force``; then the first free ``NAME-2``,
    ``-3``..."""
    requested = Path(requested)
    if force or not requested.exists() or (requested.is_dir() and not any(requested.iterdir())):
        return requested
    k = 2
    while (candidate := requested.with_name(f"{requested.name}-{k}")).exists():
        k += 1
    return candidate


# ---------------------------------------------------------------------------- formatting


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "—"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if abs(v) >= 1e12:
            return f"{v:.4g}"
        if abs(v) >= 1e4:
            return f"{v:,.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def _p(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.4f}" if v >= 1e-4 else f"{v:.2e}"


def _plain(value: Any) -> str:
    """A metadata value in words, never JSON: a mapping as "key value" pairs, a list
    comma-separated, nested ones in parentheses."""
    if isinstance(value, dict):
        if not value:
            return "—"
        return ", ".join(f"{k} {_nested(v)}" for k, v in sorted(value.items(), key=str))
    if isinstance(value, (list, tuple)):
        return ", ".join(_nested(v) for v in value) if value else "—"
    return _fmt(value)


def _nested(value: Any) -> str:
    text = _plain(value)
    return f"({text})" if isinstance(value, (dict, list, tuple)) and value else text


def key_rows(result: AnalysisResult) -> list[tuple[str, str, str, str]]:
    """(condition, n, mean summed load, sd) in display order."""
    out = []
    for task in ordered_tasks(result.stats.conditions):
        c = result.stats.conditions[task]
        out.append((task_label(task), str(c.n), _fmt(c.mean), _fmt(c.sd)))
    return out


def comparison_line(
    result: AnalysisResult, a: str = KEY_COMPARISON[0], b: str = KEY_COMPARISON[1]
) -> str:
    """One line on the paired test of ``a`` against ``b`` (default: the key comparison)."""
    test = result.stats.comparison(a, b)
    if test is None:
        return f"{a} vs {b}: not compared"
    if test.n < 2:
        return f"{a} vs {b}: n = {test.n}, too few paired subjects for a test"
    return (
        f"{a} vs {b}: n = {test.n}, paired t p = {_p(test.t_p)}, Wilcoxon p = "
        f"{_p(test.wilcoxon_p)} (smallest possible {_p(test.min_possible_wilcoxon_p)}), "
        f"d_z = {_fmt(test.cohen_dz, 3)}"
    )


def key_table(result: AnalysisResult) -> str:
    """The key finding as plain text: mean summed load ± sd per condition, n, and the p values."""
    head = ("condition", "n", "summed load mean", "sd")
    rows = [head, *key_rows(result)]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = []
    for k, r in enumerate(rows):
        lines.append(
            "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines.append(comparison_line(result))
    return "\n".join(lines)


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    def line(cells: list[str]) -> str:
        # A "|" inside a cell (free text from metadata) would start a new column.
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    lines = [line(header), "|" + "|".join("---" for _ in header) + "|"]
    lines += [line(r) for r in rows]
    return "\n".join(lines)


def _figure_link(result: AnalysisResult, name: str, alt: str) -> list[str]:
    """``["", "![alt](file)"]`` when the figure was drawn, else nothing."""
    if name not in result.figures:
        return []
    return ["", f"![{alt}]({result.figures[name].name})"]


# ---------------------------------------------------------------------------- report.md


def _section_header(result: AnalysisResult) -> list[str]:
    n_sessions = len({(m.subject, m.session) for m in result.trials})
    return [
        "# xrm-teleop analysis",
        "",
        f"- Source: `{result.source}`",
        f"- Generated: {datetime.now(UTC).strftime('%Y-%m-%dT%H:%M:%SZ')}",
        f"- {len(result.trials)} trial(s) from {len(result.subjects)} subject(s) in {n_sessions} "
        f"session(s); tasks: {', '.join(result.tasks)}",
        f"- Skipped: {len(result.skipped)} trial file(s)"
        + (" (listed below)" if result.skipped else ""),
        *(
            [
                f"- **Device faults: {len(result.device_faults)} trial(s) ran while a device was "
                "lost or failing** (listed below): their cues or stick did not always get "
                "through; they are in the numbers above"
            ]
            if result.device_faults
            else []
        ),
    ]


def _condition_table(stats: StatsResult, subjects: list[str], digits: int = 4) -> str:
    """Per condition: n, mean, sd and each subject's value (``digits`` significant)."""
    rows = []
    for task in ordered_tasks(stats.conditions):
        c = stats.conditions[task]
        per_subject = [_fmt(c.per_subject.get(subj), digits) for subj in subjects]
        rows.append([task_label(task), str(c.n), _fmt(c.mean, digits), _fmt(c.sd, digits),
                     *per_subject])
    return _md_table(["condition", "n", "mean", "sd", *subjects], rows)


def _section_key_finding(result: AnalysisResult) -> list[str]:
    s = result.stats
    table = _condition_table(s, result.subjects)
    return [
        "## Key finding: summed shoulder load per condition (paper Fig. 3)",
        "",
        "Summed load = sum of `shoulder_load_magnitude` (0-1023) over all ticks of a trial; each "
        "subject counts once (the mean of their trials in that condition).",
        "",
        table,
        *_figure_link(result, "key_finding", "Summed load per condition"),
    ]


COMPARISON_HEADER: list[str] = [
    "comparison",
    "n",
    "mean A",
    "mean B",
    "mean A−B",
    "t",
    "t-test p",
    "d_z",
    "Wilcoxon W",
    "Wilcoxon p",
    "min possible p",
    "rank-biserial r",
]


def _comparison_table(comparisons) -> str:
    return _md_table(
        COMPARISON_HEADER,
        [
            [
                f"{task_label(c.a)} vs {task_label(c.b)}",
                str(c.n),
                _fmt(c.mean_a),
                _fmt(c.mean_b),
                _fmt(c.mean_diff),
                _fmt(c.t, 3),
                _p(c.t_p),
                _fmt(c.cohen_dz, 3),
                _fmt(c.wilcoxon_w),
                _p(c.wilcoxon_p),
                _p(c.min_possible_wilcoxon_p),
                _fmt(c.rank_biserial, 3),
            ]
            for c in comparisons
        ],
    )


def _section_comparisons(result: AnalysisResult) -> list[str]:
    comparisons = result.stats.comparisons
    table = _comparison_table(comparisons)
    notes = [
        f"- {task_label(c.a)} vs {task_label(c.b)}: {note}" for c in comparisons for note in c.notes
    ]
    return [
        "## Statistics",
        "",
        "Paired over subjects (per-subject summed load). Effect sizes: Cohen's d_z = mean "
        "difference / sd of differences; matched-pairs rank-biserial r = (R+ − R−)/(R+ + R−) "
        "over nonzero differences (−1: the first condition was lower for every subject). "
        "Two comparisons, no correction for multiple testing.",
        "",
        table,
        *(["", "Notes on these tests:", "", *notes] if notes else []),
        "",
        "With n subjects (and no zero or tied differences) the smallest two-sided exact "
        "Wilcoxon p is 2/2^n: 0.0625 for n = 5, so five subjects can never give p < 0.05 with "
        "that test; the t-test can, but rests on normality that 5 values cannot check.",
    ]


# (column header, SUMMARY_FIELDS key, significant digits) of the per-subject table.
PER_SUBJECT_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("summed load", "summed_load", 4),
    ("peak", "peak_load", 4),
    ("contacts", "n_contacts", 3),
    ("contact s", "time_in_contact_s", 3),
    ("cues", "n_cues", 3),
    ("cue on s", "cue_on_s", 3),
    ("false alarms", "false_alarms", 3),
    ("median lead s", "median_lead_time_s", 3),
    ("at walls s", "time_at_walls_s", 4),
    ("free s", "time_free_s", 4),
)


def _measure_cell(row: SubjectTaskRow, key: str, digits: int) -> str:
    if key in CONTACT_MEASURES and not row.contact_known:
        return NOT_AVAILABLE  # not zero and not a blank: the arm could not tell
    return _fmt(row.values[key], digits)


def _contact_note(result: AnalysisResult) -> list[str]:
    if not result.contact_unknown:
        return []
    listed = ", ".join(result.contact_unknown)
    return [
        "",
        f"Contact unknown in {len(result.contact_unknown)} trial(s) (the table records no "
        "ground-truth contact, as on a real arm): contacts, contact time, false alarms and lead "
        f"times are {NOT_AVAILABLE} there and left out of the means. Trials: {listed}.",
    ]


def _section_per_subject(result: AnalysisResult) -> list[str]:
    cfg = result.config
    table = _md_table(
        ["subject", "task", "trials", *(head for head, _, _ in PER_SUBJECT_COLUMNS)],
        [
            [
                r.subject,
                r.task,
                str(r.n_trials),
                *(_measure_cell(r, key, digits) for _, key, digits in PER_SUBJECT_COLUMNS),
            ]
            for r in result.rows
        ],
    )
    return [
        "## Per subject and condition",
        "",
        "Means over the subject's trials in that condition (`summary.csv` has every column). "
        f"Lead time: for each contact onset, time since the shoulder tactor last turned on within "
        f"{cfg.lead_window_s:g} s before it (0 = cue came with the contact); median over cued "
        "onsets. False alarm: a tactor onset with no contact within "
        f"{cfg.false_alarm_window_s:g} s "
        "while the arm was not heading towards a wall (an onset on the way to a wall is a warning, "
        "heeded if no contact followed). "
        f"At walls: position bin ≤ {cfg.wall_bins[0]} or ≥ {cfg.wall_bins[1]}.",
        "",
        table,
        *_contact_note(result),
    ]


def _section_bins(result: AnalysisResult) -> list[str]:
    cfg = result.config
    lo, hi = cfg.shown_bins
    lines = [
        "## Position bins (paper Figs. 4 and 5)",
        "",
        f"Bin = shoulder position // {cfg.bin_width} ({cfg.n_bins} bins); bins {lo}-{hi} shown, "
        f"wall bins {cfg.wall_bins[0]} and {cfg.wall_bins[1]} dashed. Aggregate = mean over "
        "subjects (each subject weighs equally).",
        *_figure_link(result, "aggregate_bins", "Visits and load per bin, predictive vs reactive"),
    ]
    if "subject_bins" in result.figures:
        lines += ["", f"Subject {result.subject}, all conditions:"]
        lines += _figure_link(result, "subject_bins", "One subject's visits and load per bin")
    return lines


def _common_settings_table(result: AnalysisResult) -> str:
    rows = []
    for key in COMMON_KEYS:
        groups = result.settings[key]
        if len(groups) == 1:
            rows.append([key, _plain(groups[0].value), "all trials"])
        else:
            rows += [[key, _plain(g.value), ", ".join(g.trials)] for g in groups]
    return _md_table(["setting", "value", "trials"], rows)


def _noise_text(calibration: CalibrationSummary | None) -> str:
    if calibration is None:
        return "—"
    samples = (("load", calibration.load_noise), ("prediction", calibration.prediction_noise))
    parts = [f"{what} {_noise(stats)}" for what, stats in samples if stats is not None]
    return "; ".join(parts) if parts else "not recorded"


def _noise(stats: NoiseStats) -> str:
    return f"{_fmt(stats.mean)} ± {_fmt(stats.sd)} (n = {_fmt(stats.n)})"


def _rule_text(entry: SubjectSettings) -> str:
    if entry.calibration is None:
        return "—"
    rule = entry.calibration.rule or "not recorded"
    # A calibration is recorded even where the protocol kept the paper's thresholds.
    return rule if entry.calibration_applied else f"computed, not applied: {rule}"


def _thresholds_text(thresholds: dict[str, Any] | None) -> str:
    if not thresholds:
        return "—"
    return ", ".join(f"{k} {_fmt(thresholds[k])}" for k in ordered_tasks(thresholds))


def _subject_settings_table(result: AnalysisResult) -> str:
    header = [
        "subject",
        "tasks",
        "thresholds in force",
        "source",
        "training noise, mean ± sd",
        "calibration rule",
        "alpha",
        "gamma",
        "lambda",
        "prediction scale",
    ]
    rows = [
        [
            e.subject,
            ", ".join(e.tasks),
            _thresholds_text(e.thresholds),
            _fmt(e.threshold_source),
            _noise_text(e.calibration),
            _rule_text(e),
            _fmt(e.alpha),
            _fmt(e.gamma),
            _fmt(e.lambda_),
            _plain(e.prediction_scale),
        ]
        for e in result.subject_settings
    ]
    return _md_table(header, rows)


def _section_workload(result: AnalysisResult) -> list[str]:
    w = result.workload
    if w is None:
        return []
    s = w.stats
    table = _condition_table(s, result.subjects, digits=3)
    return [
        f"## Workload ({w.questionnaire})",
        "",
        f"Index = unweighted mean of the subscales (0-100, higher = more load), asked after each "
        f"task: {w.answered} task(s) rated, {w.missing} recorded without ratings (not asked or "
        "skipped; missing, not zero).",
        "",
        table,
        "",
        _comparison_table(s.comparisons),
    ]


def _section_settings(result: AnalysisResult) -> list[str]:
    seeds = [[label, _plain(seed)] for label, seed in result.seeds.items()]
    analysis = ", ".join(f"{k} = {v}" for k, v in asdict(result.config).items())
    return [
        "## Settings used (from the trial metadata)",
        "",
        _common_settings_table(result),
        "",
        "Thresholds, calibration and learner per subject. Source: paper = the published "
        "thresholds, auto = set from the noise of the subject's training trial (load on "
        "free-motion ticks, prediction on free-space ticks). The full calibration records are in "
        "`stats.json` under `settings`.",
        "",
        _subject_settings_table(result),
        "",
        "Seeds:",
        "",
        _md_table(["trial", "seed"], seeds),
        "",
        "Analysis settings: " + analysis,
    ]


def _section_faults(result: AnalysisResult) -> list[str]:
    if not result.device_faults:
        return []
    rows = [[label, "; ".join(faults)] for label, faults in result.device_faults.items()]
    return [
        "## Trials recorded with a device fault",
        "",
        "A device was lost or failing during these trials (or already at their start), so "
        "the tactor cues or the stick did not reach the subject the whole time "
        "(`device_faults` in each trial's metadata, `events.jsonl` for the details).",
        "",
        _md_table(["trial", "faults"], rows),
    ]


def _section_skipped(result: AnalysisResult) -> list[str]:
    if not result.skipped:
        return []
    rows = [[f"`{sk.path}`", sk.reason] for sk in result.skipped]
    return ["## Skipped trials", "", _md_table(["file", "reason"], rows)]


def _section_files(result: AnalysisResult) -> list[str]:
    return [
        "## Files",
        "",
        "- `summary.csv`: one row per subject × task",
        "- `trials.csv`: one row per trial",
        "- `bins.csv`: the bin figures' numbers (visits % and summed load per task and bin)",
        "- `stats.json`: the statistics above, and every setting in full (calibrations included)",
    ]


def _section_reach(result: AnalysisResult) -> list[str]:
    if result.reach is None:
        return []
    from xrm_teleop.analysis.reach import reach_section

    figure = result.figures.get("reach")
    return reach_section(result.reach, figure.name if figure else None)


SECTIONS = (
    _section_header,
    _section_reach,
    _section_key_finding,
    _section_comparisons,
    _section_per_subject,
    _section_bins,
    _section_workload,
    _section_settings,
    _section_faults,
    _section_skipped,
    _section_files,
)


def render_markdown(result: AnalysisResult) -> str:
    """report.md text; figure links are relative to the report's folder."""
    sections = [lines for section in SECTIONS if (lines := section(result))]
    return "\n\n".join("\n".join(lines) for lines in sections) + "\n"


# ---------------------------------------------------------------------------- files


def _csv_value(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return ""
    return v


def write_summary_csv(result: AnalysisResult, path: Path) -> Path:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["subject", "task", "n_trials", "sessions", *SUMMARY_FIELDS])
        for r in result.rows:
            w.writerow(
                [
                    r.subject,
                    r.task,
                    r.n_trials,
                    ";".join(r.sessions),
                    *[_csv_value(r.values[k]) for k in SUMMARY_FIELDS],
                ]
            )
    return path


def write_trials_csv(result: AnalysisResult, path: Path) -> Path:
    fields = [
        "subject",
        "session",
        "task",
        "task_index",
        "path",
        "n_ticks",
        "seed",
        *SUMMARY_FIELDS,
    ]
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for m in result.trials:
            w.writerow(
                [
                    _csv_value(getattr(m, k)) if k != "seed" else json.dumps(m.seed, default=str)
                    for k in fields
                ]
            )
    return path


def write_bins_csv(result: AnalysisResult, path: Path) -> Path:
    """The numbers behind the bin figures: per task and bin, visits (% of ticks) and summed
    load, mean and sd over subjects (each subject the mean of their trials)."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["task", "bin", "n_subjects", "visits_pct_mean", "visits_pct_sd",
                    "summed_load_mean", "summed_load_sd"])  # fmt: skip
        for task in ordered_tasks(result.bins):
            b = result.bins[task]
            n = len(b.subjects)
            nan = np.full(b.mean_fraction.shape, math.nan)  # one subject: no spread, not 0
            sd_fraction, sd_load = (b.sd_fraction, b.sd_load) if n > 1 else (nan, nan)
            columns = (100 * b.mean_fraction, 100 * sd_fraction, b.mean_load, sd_load)
            for k, values in enumerate(zip(*columns, strict=True)):
                w.writerow([task, k, n, *(_csv_value(float(v)) for v in values)])
    return path


def write_stats_json(result: AnalysisResult, path: Path) -> Path:
    """The statistics, what was left out, and the full settings record (report.md shows only
    the numbers a reader needs of it)."""
    data = result.stats.to_dict() | {
        "source": str(result.source),
        "subjects": result.subjects,
        "skipped": [{"path": str(s.path), "reason": s.reason} for s in result.skipped],
        "analysis_settings": asdict(result.config),
        # Metadata is the recorder's JSON and may hold NaN, which strict JSON cannot.
        **json_safe(settings_record(result.settings, result.seeds)),
        "contact_unknown": result.contact_unknown,
        "device_faults": result.device_faults,
        "workload": None if result.workload is None else json_safe(result.workload.stats.to_dict()),
    }
    path.write_text(
        json.dumps(data, indent=2, default=str, allow_nan=False) + "\n", encoding="utf-8"
    )
    return path


def write_report(result: AnalysisResult, out_dir: str | Path, *, figures: bool = True) -> Path:
    """Write report.md, summary.csv, trials.csv, bins.csv, stats.json (and PNGs) into
    ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result.out_dir = out_dir
    result.figures = {}
    for name in FIGURES.values():  # no stale figure from an earlier run (--force) may survive
        (out_dir / name).unlink(missing_ok=True)
    if figures:
        result.figures["key_finding"] = key_finding_figure(
            result.stats, out_dir / FIGURES["key_finding"]
        )
        result.figures["aggregate_bins"] = aggregate_bins_figure(
            result.bins, result.config, out_dir / FIGURES["aggregate_bins"]
        )
        if result.subject is not None:
            result.figures["subject_bins"] = subject_bins_figure(
                result.bins, result.subject, result.config, out_dir / FIGURES["subject_bins"]
            )
    if figures and result.reach is not None:
        from xrm_teleop.analysis.reach import reach_figure

        result.figures["reach"] = reach_figure(result.reach, out_dir / FIGURES["reach"])
    write_summary_csv(result, out_dir / "summary.csv")
    write_trials_csv(result, out_dir / "trials.csv")
    write_bins_csv(result, out_dir / "bins.csv")
    write_stats_json(result, out_dir / "stats.json")
    report = out_dir / "report.md"
    report.write_text(render_markdown(result), encoding="utf-8")
    result.report_path = report
    return report


def analyze_path(
    path: str | Path,
    out_dir: str | Path | None = None,
    *,
    all_sessions: bool = False,
    include_incomplete: bool = False,
    force: bool = False,
    config: MetricsConfig | None = None,
    subject: str | None = None,
    figures: bool = True,
) -> AnalysisResult:
    """Analyse everything under ``path`` and write the report.

    ``out_dir`` defaults to ``<path>/analysis``. An existing non-empty folder is left alone
    and the report goes to the first free ``analysis-2``, ``analysis-3``, ...; with ``force``
    it goes into ``out_dir`` itself, replacing the files of an earlier report there.
    """
    result = compute_analysis(
        path,
        all_sessions=all_sessions,
        include_incomplete=include_incomplete,
        config=config,
        subject=subject,
    )
    target = choose_out_dir(out_dir if out_dir is not None else default_out_dir(path), force)
    if force and target.exists() and not target.is_dir():
        raise DataError(f"{target}: exists and is not a folder; choose another --out")
    write_report(result, target, figures=figures)
    return result


__all__ = [
    "FIGURES",
    "analyze_path",
    "choose_out_dir",
    "comparison_line",
    "default_out_dir",
    "key_rows",
    "key_table",
    "render_markdown",
    "write_report",
]
