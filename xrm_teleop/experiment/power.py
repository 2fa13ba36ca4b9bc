"""Study power: how often a study of n simulated subjects finds the paper's effects.

For each n, ``replicates`` independent in-silico studies are run, each with its own seeds and
its own n subjects drawn within the bundled profiles' parameter ranges
(``study.generated_profiles``). Each study is the ordinary study (``study_jobs`` ->
``run_job`` -> ``analysis.compute_analysis``) and its paired tests are the analysis's
(``analysis.stats``: t-test, Wilcoxon, Cohen's d_z, rank-biserial r). This module only counts:
the fraction of studies with p < alpha per comparison and test (the power, with a Wilson
interval for the finite number of studies) and the spread of the effect sizes.

One worker job is one whole study (its n sessions in turn, then its analysis), so a study's
trial tables can be deleted as soon as its numbers are out (``keep_sessions``): 12 subjects x
4 tasks x ~450 kB per study would otherwise pile up to gigabytes over a power run.

A stop signal ends a power run as it ends a study (``study.StudyStopped``): nothing queued
starts, the running sessions close incomplete; each finished replicate's numbers are in
``<out>/progress.jsonl`` as it comes, and ``xrm-teleop power --resume OUT`` runs the others.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import math
import platform
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from xrm_teleop import stops
from xrm_teleop.analysis.stats import COMPARISONS
from xrm_teleop.config import check, check_limits, from_mapping, to_mapping
from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.protocol import Protocol
from xrm_teleop.experiment.study import (
    RESUME_FILE,
    STOP_FILE,
    Job,
    JobNotStarted,
    StopFile,
    StudyStopped,
    find_profiles,
    finished_value,
    generated_profiles,
    local_cpus,
    make_executor,
    read_plan,
    read_progress,
    record_progress,
    run_job,
    stop_futures,
    study_jobs,
    write_csv,
    write_plan,
)

if TYPE_CHECKING:
    from xrm_teleop.analysis import AnalysisResult


@dataclass
class PowerConfig:
    """What a power run simulates. ``task_seconds`` None = the protocol's 5-minute tasks."""

    ns: tuple[int, ...] = (3, 5, 8, 12)  # subjects per study
    replicates: int = 20  # independent studies per n
    seed: int = 0  # every study's seeds derive from (seed, n, replicate)
    task_seconds: float | None = None
    alpha: float = 0.05  # two-sided significance level
    keep_sessions: bool = False  # keep each study's trial tables (GBs for a long run)

    def validate(self) -> None:
        check(len(self.ns) > 0, "ns", "give at least one study size")
        check(all(2 <= n <= 200 for n in self.ns), "ns", "each n must be 2-200 subjects")
        check(len(set(self.ns)) == len(self.ns), "ns", "each n once")
        check(1 <= self.replicates <= 10_000, "replicates", "must be 1-10000 studies per n")
        check(0.0 < self.alpha < 1.0, "alpha", "must be between 0 and 1")
        check(
            self.task_seconds is None or self.task_seconds > 0,
            "task_seconds",
            "must be > 0 s (or unset for the protocol's durations)",
        )
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


@dataclass(frozen=True)
class StudySpec:
    """One replicate study, ready for a worker process (picklable)."""

    n: int
    replicate: int
    subject_seed: int  # draws the n subjects' profiles
    session_seed: int  # subject i's session seed is this + i (study_jobs)
    folder: str
    jobs: tuple[Job, ...]
    keep_sessions: bool = False


@dataclass
class ComparisonOutcome:
    """One comparison's paired tests in one study (numbers from analysis.stats.PairedTest)."""

    a: str
    b: str
    n_pairs: int
    mean_a: float  # mean over subjects of the summed shoulder load per trial (raw load units)
    mean_b: float
    t_p: float
    wilcoxon_p: float
    cohen_dz: float
    rank_biserial: float
    fraction_a_lower: float  # subjects whose summed load was lower in a than in b
    measure: str = "summed_load"  # the reach comparisons test other measures too

    @property
    def label(self) -> str:
        """How power.csv names it: ``a vs b``, with the measure when it is not summed load."""
        base = f"{self.a} vs {self.b}"
        return base if self.measure == "summed_load" else f"{base} ({self.measure})"


@dataclass
class StudyOutcome:
    """What one replicate study found, and what it cost."""

    n: int
    replicate: int
    subject_seed: int
    session_seed: int
    complete: bool  # every session finished all its tasks
    simulated_s: float
    wall_s: float
    tests: list[ComparisonOutcome] = field(default_factory=list)

    def test(self, a: str, b: str, measure: str = "summed_load") -> ComparisonOutcome | None:
        return next((t for t in self.tests if (t.a, t.b, t.measure) == (a, b, measure)), None)

    def by_label(self, label: str) -> ComparisonOutcome | None:
        return next((t for t in self.tests if t.label == label), None)

    @property
    def name(self) -> str:
        return f"n={self.n} replicate {self.replicate}"

    @classmethod
    def from_mapping(cls, data: dict[str, Any]) -> StudyOutcome:
        """Back from its ``progress.jsonl`` line (``asdict``)."""
        tests = [ComparisonOutcome(**t) for t in data["tests"]]
        return cls(**{**data, "tests": tests})


def planned_comparisons(analysis: AnalysisResult) -> list[tuple[Any, str, str, str]]:
    """(stats, a, b, measure) of every comparison a study's analysis can test: the paper's
    (summed shoulder load) and, with reach tasks, the reach comparisons (analysis/reach.py)."""
    out = [(analysis.stats, a, b, "summed_load") for a, b in COMPARISONS]
    if analysis.reach is not None:
        from xrm_teleop.analysis.reach import REACH_COMPARISONS

        out += [(analysis.reach[m], a, b, m) for m, a, b in REACH_COMPARISONS]
    return out


def study_seeds(seed: int, n: int, replicate: int) -> tuple[int, int]:
    """(subject_seed, session_seed) of replicate ``replicate`` at size ``n``: independent
    streams for every (seed, n, replicate), so no two studies share subjects or noise."""
    words = np.random.SeedSequence([seed, n, replicate]).generate_state(2)
    return int(words[0]), int(words[1])


def plan_studies(
    protocol: Protocol,
    config: PowerConfig,
    out: Path,
    base: list[tuple[str, Path]] | None = None,
    existing_ok: bool = False,
) -> list[StudySpec]:
    """Every replicate study: its seeds, its drawn subjects (written under its folder) and jobs.

    ``base`` (default: the bundled sim-01..05) only spans the parameter ranges; every subject
    of a replicate is drawn, none is a bundled profile. ``existing_ok``: resuming, the
    profiles already drawn into ``out`` are kept (they are the same ones).
    """
    from xrm_teleop.subject import load_profile

    config.validate()
    base = base if base is not None else find_profiles(None)
    loaded = [load_profile(path) for _, path in base]  # once, not once per replicate
    out = Path(out).resolve()  # workers (a Dask cluster's too) may run in another folder
    specs = []
    for n in config.ns:
        for r in range(config.replicates):
            subject_seed, session_seed = study_seeds(config.seed, n, r)
            folder = out / f"n{n:02d}" / f"rep{r:03d}"
            drawn = generated_profiles(loaded, n, subject_seed, folder / "profiles", existing_ok)
            jobs = study_jobs(
                protocol,
                drawn,
                folder,
                session_seed,
                config.task_seconds,
                rerun=False,
                label=f"n{n}-rep{r}",
            )
            specs.append(
                StudySpec(
                    n, r, subject_seed, session_seed, str(folder), tuple(jobs), config.keep_sessions
                )
            )
    return specs


def study_outcome(
    spec: StudySpec, analysis: AnalysisResult, complete: bool, simulated_s: float, wall_s: float
) -> StudyOutcome:
    """The comparisons' numbers from an AnalysisResult of one replicate study."""
    tests = []
    for stats, a, b, measure in planned_comparisons(analysis):
        conditions = stats.conditions
        paired = stats.comparison(a, b)
        if paired is None or a not in conditions or b not in conditions:
            continue
        va, vb = conditions[a].per_subject, conditions[b].per_subject
        lower = [va[s] < vb[s] for s in paired.subjects]
        tests.append(
            ComparisonOutcome(
                a=a,
                b=b,
                n_pairs=paired.n,
                mean_a=paired.mean_a,
                mean_b=paired.mean_b,
                t_p=paired.t_p,
                wilcoxon_p=paired.wilcoxon_p,
                cohen_dz=paired.cohen_dz,
                rank_biserial=paired.rank_biserial,
                fraction_a_lower=float(np.mean(lower)) if lower else math.nan,
                measure=measure,
            )
        )
    return StudyOutcome(
        spec.n,
        spec.replicate,
        spec.subject_seed,
        spec.session_seed,
        complete,
        simulated_s,
        wall_s,
        tests,
    )


def run_study_spec(spec: StudySpec) -> StudyOutcome:
    """Worker entry point: one replicate study, its sessions in turn, then its analysis."""
    from xrm_teleop.analysis import compute_analysis

    t0 = time.perf_counter()
    results = [run_job(job) for job in spec.jobs]  # a stop: JobNotStarted from the next one
    first = spec.jobs[0] if spec.jobs else None
    stop_check = StopFile(first.stop_file) if first is not None and first.stop_file else None
    if stops.stop_requested() is not None or (stop_check is not None and stop_check()):
        raise JobNotStarted(f"n={spec.n} replicate {spec.replicate}: stopped")
    simulated_s = sum(r.simulated_s for r in results)
    analysis = compute_analysis(spec.folder)
    outcome = study_outcome(
        spec, analysis, all(r.complete for r in results), simulated_s, time.perf_counter() - t0
    )
    if not spec.keep_sessions:
        shutil.rmtree(Path(spec.folder) / "subjects", ignore_errors=True)
    return outcome


@dataclass
class PowerResult:
    config: PowerConfig
    outcomes: list[StudyOutcome]
    failures: list[str]
    wall_s: float
    workers: str  # "2 local processes" or "dask tcp://..."

    @property
    def simulated_s(self) -> float:
        return sum(o.simulated_s for o in self.outcomes)

    @functools.cached_property
    def rows(self) -> list[dict[str, Any]]:
        """power.csv's rows (``power_rows``), worked out once for the files and the console."""
        return power_rows(self.outcomes, self.config.alpha)


def run_power(
    protocol: Protocol,
    config: PowerConfig,
    out: Path,
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    resume: bool = False,
) -> PowerResult:
    """Plan and run every replicate study on local processes or Dask, with a progress bar.

    A study that fails is listed in ``failures``; the others still count (a long run is not
    thrown away for one broken worker). ``resume``: the replicates finished in ``out``
    (``progress.jsonl``) are kept and only the others run. A stop raises ``StudyStopped``.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    specs = plan_studies(protocol, config, out, existing_ok=resume)
    # Largest studies first: the long jobs start early and the short ones fill the gaps.
    specs.sort(key=lambda s: (-s.n, s.replicate))
    if not resume:
        plan = {"command": "power", "config": asdict(config), "protocol": to_mapping(protocol)}
        write_plan(out, plan)
    planned = {(s.n, s.replicate) for s in specs}
    done: dict[tuple[int, int], StudyOutcome] = {}
    for entry in read_progress(out):
        with contextlib.suppress(KeyError, TypeError, ValueError):
            outcome = StudyOutcome.from_mapping(entry)
            if (outcome.n, outcome.replicate) in planned:
                done[(outcome.n, outcome.replicate)] = outcome
    stop_file = StopFile(Path(out).absolute() / STOP_FILE)
    stop_file.clear()  # a resumed run starts unstopped, and says how to resume only if stopped
    (Path(out) / RESUME_FILE).unlink(missing_ok=True)
    todo = [
        replace(
            s, jobs=tuple(replace(j, stop_file=str(stop_file.path)) for j in s.jobs)
        )
        for s in specs
        if (s.n, s.replicate) not in done
    ]
    outcomes: list[StudyOutcome] = list(done.values())
    failures: list[str] = []
    t0 = time.perf_counter()
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with (
        make_executor(workers, dask_address) as ex,
        Progress(*columns, disable=not progress) as bar,
    ):
        sessions = bar.add_task("simulated sessions", total=sum(s.n for s in specs))
        studies = bar.add_task("replicate studies", total=len(specs))
        bar.advance(sessions, sum(o.n for o in outcomes))
        bar.advance(studies, len(outcomes))
        futures = {ex.submit(run_study_spec, spec): spec for spec in todo}
        try:
            for fut in cf.as_completed(futures):
                spec = futures[fut]
                try:
                    outcome = fut.result()
                except Exception as exc:  # one failed study must not hide the others' results
                    failures.append(f"n={spec.n} replicate {spec.replicate}: {exc!r}")
                else:
                    outcomes.append(outcome)
                    record_progress(out, asdict(outcome))
                bar.advance(sessions, spec.n)
                bar.advance(studies)
        except KeyboardInterrupt as stop:
            stop_file.write(stops.stop_signal_of(stop))
            raise _stopped(ex, futures, outcomes, specs, stop, out) from None
    where = f"dask {dask_address}" if dask_address else f"{workers or local_cpus()} local processes"
    outcomes.sort(key=lambda o: (o.n, o.replicate))
    return PowerResult(config, outcomes, failures, time.perf_counter() - t0, where)


def spec_name(spec: StudySpec) -> str:
    return f"n={spec.n} replicate {spec.replicate}"


def session_folders(spec: StudySpec) -> list[Path]:
    """The sessions a replicate has begun on disk (a stopped one's were closed incomplete)."""
    return list(Path(spec.folder).glob("subjects/*/sessions/*"))


def _stopped(ex, futures, outcomes, specs, stop, out) -> StudyStopped:
    """After a stop: the replicates finished (recorded for --resume) and those that are not."""
    stop_futures(ex, futures)
    have = {(o.n, o.replicate) for o in outcomes}
    for fut in futures:
        outcome = finished_value(fut)
        if outcome is not None and (outcome.n, outcome.replicate) not in have:
            outcomes.append(outcome)
            record_progress(out, asdict(outcome))
            have.add((outcome.n, outcome.replicate))
    unfinished = [s for s in specs if (s.n, s.replicate) not in have]
    began = {(s.n, s.replicate) for s in unfinished if any(session_folders(s))}
    return StudyStopped(
        stops.stop_signal_of(stop),
        [o.name for o in sorted(outcomes, key=lambda o: (o.n, o.replicate))],
        [spec_name(s) for s in unfinished if (s.n, s.replicate) in began],
        [spec_name(s) for s in unfinished if (s.n, s.replicate) not in began],
        command="power",
        out=Path(out),
    )


def resume_power(
    out: Path, *, workers: int | None = None, dask_address: str | None = None
) -> PowerResult:
    """``power --resume OUT``: the run's own settings, only the replicates not finished."""
    plan = read_plan(out, "power")
    try:
        config = PowerConfig(**{**plan["config"], "ns": tuple(plan["config"]["ns"])})
        protocol = from_mapping(Protocol, plan["protocol"], "plan.json: protocol")
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"--resume {out}: plan.json is not a power run's plan ({exc})") from None
    config.validate()
    return run_power(protocol, config, out, workers=workers, dask_address=dask_address, resume=True)


# ---- counting -------------------------------------------------------------------------------
def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (a power estimated from n studies)."""
    if n == 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def _quantiles(values: list[float]) -> tuple[float, float, float]:
    """(10th, 50th, 90th percentile) over the finite values; NaN when there are none."""
    arr = np.array([v for v in values if math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return (math.nan, math.nan, math.nan)
    lo, mid, hi = np.percentile(arr, [10, 50, 90])
    return (float(lo), float(mid), float(hi))


def power_rows(outcomes: list[StudyOutcome], alpha: float) -> list[dict[str, Any]]:
    """power.csv: one row per (n, comparison) with both tests' power and the effect sizes.

    A test that could not run (NaN p) counts as not significant: a planned study that cannot
    test has no power.
    """
    from xrm_teleop.analysis.stats import min_exact_wilcoxon_p

    rows = []
    labels = comparison_labels(outcomes)
    for n in sorted({o.n for o in outcomes}):
        mine = [o for o in outcomes if o.n == n]
        for label in labels:
            tests = [t for o in mine if (t := o.by_label(label)) is not None]
            if not tests:
                continue
            row: dict[str, Any] = {"n": n, "comparison": label, "studies": len(tests)}
            for name, ps in (
                ("t", [t.t_p for t in tests]),
                ("wilcoxon", [t.wilcoxon_p for t in tests]),
            ):
                hits = sum(1 for p in ps if math.isfinite(p) and p < alpha)
                lo, hi = wilson_interval(hits, len(ps))
                row[f"power_{name}"] = hits / len(ps)
                row[f"power_{name}_ci_low"] = lo
                row[f"power_{name}_ci_high"] = hi
                row[f"median_p_{name}"] = _quantiles(ps)[1]
            row["min_possible_wilcoxon_p"] = min_exact_wilcoxon_p(n)
            for name, values in (
                ("d_z", [t.cohen_dz for t in tests]),
                ("rank_biserial", [t.rank_biserial for t in tests]),
            ):
                q10, q50, q90 = _quantiles(values)
                row[f"{name}_median"] = q50
                row[f"{name}_p10"] = q10
                row[f"{name}_p90"] = q90
            row["all_subjects_lower"] = float(np.mean([t.fraction_a_lower == 1.0 for t in tests]))
            row["fraction_subjects_lower"] = float(np.mean([t.fraction_a_lower for t in tests]))
            rows.append(row)
    return rows


def comparison_labels(outcomes: list[StudyOutcome]) -> list[str]:
    """Every comparison the studies tested, in the order they were planned."""
    return list(dict.fromkeys(t.label for o in outcomes for t in o.tests))


def replicate_rows(outcomes: list[StudyOutcome]) -> list[dict[str, Any]]:
    """replicates.csv: one row per study x comparison, every number the study produced."""
    rows = []
    for o in outcomes:
        for t in o.tests:
            row = {
                "n": o.n,
                "replicate": o.replicate,
                "subject_seed": o.subject_seed,
                "session_seed": o.session_seed,
                "complete": o.complete,
                "comparison": t.label,
            }
            row.update({k: v for k, v in asdict(t).items() if k not in ("a", "b", "measure")})
            row["wall_s"] = o.wall_s
            rows.append(row)
    return rows


# ---- output ---------------------------------------------------------------------------------
def plot_power(
    rows: list[dict[str, Any]], outcomes: list[StudyOutcome], path: Path, alpha: float
) -> Path:
    """Power against n per comparison and test (Wilson 95 % bars), and d_z per n."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.4))
    FigureCanvasAgg(fig)
    ax, ax_d = fig.subplots(1, 2)
    styles = {"t": ("-", "o", "paired t"), "wilcoxon": ("--", "s", "Wilcoxon")}
    palette = ("#1b7837", "#762a83", "#2166ac", "#b2182b", "#e08214", "#4d4d4d")
    labels = comparison_labels(outcomes) or [f"{a} vs {b}" for a, b in COMPARISONS]
    colors = dict(zip(labels, palette * 2))
    series = [(c, t) for c in colors for t in styles]
    for k, (comparison, test) in enumerate(series):
        line, marker, label = styles[test]
        mine = [r for r in rows if r["comparison"] == comparison]
        # a small sideways offset per series: equal powers would otherwise hide each other
        ns = np.array([r["n"] for r in mine], dtype=float) + (k - 1.5) * 0.08
        y = np.array([r[f"power_{test}"] for r in mine])
        low = np.array([r[f"power_{test}_ci_low"] for r in mine])
        high = np.array([r[f"power_{test}_ci_high"] for r in mine])
        ax.errorbar(
            ns,
            y,
            yerr=np.array([y - low, high - y]),
            color=colors[comparison],
            linestyle=line,
            marker=marker,
            capsize=3,
            label=f"{comparison.replace('_', ' ')}, {label}",
        )
    ax.set_xticks(sorted({r["n"] for r in rows}))
    ax.axhline(0.8, color="#999999", linewidth=0.8, linestyle=":")
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("subjects per study (n)")
    ax.set_ylabel(f"power (fraction of studies with p < {alpha:g})")
    ax.set_title("Power against study size")
    ax.legend(fontsize=8, loc="lower right")
    ns_all = sorted({o.n for o in outcomes})
    width = 0.7 / max(1, len(colors))
    for k, label in enumerate(colors):
        data = [
            [
                t.cohen_dz
                for o in outcomes
                if o.n == n and (t := o.by_label(label)) is not None and math.isfinite(t.cohen_dz)
            ]
            for n in ns_all
        ]
        pos = np.arange(len(ns_all)) + (k - (len(colors) - 1) / 2) * width
        box = ax_d.boxplot(
            data, positions=pos, widths=width * 0.85, patch_artist=True, manage_ticks=False
        )
        for patch in box["boxes"]:
            patch.set_facecolor(colors[label])
            patch.set_alpha(0.6)
    ax_d.set_xticks(np.arange(len(ns_all)), [str(n) for n in ns_all])
    from matplotlib.patches import Patch

    ax_d.legend(
        handles=[Patch(color=c, alpha=0.6, label=k.replace("_", " ")) for k, c in colors.items()],
        fontsize=8,
    )
    ax_d.axhline(0.0, color="#999999", linewidth=0.8)
    ax_d.set_xlabel("subjects per study (n)")
    ax_d.set_ylabel("Cohen's d_z (negative: first condition lower)")
    ax_d.set_title("Effect size per study")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _fmt(v: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:.{digits}f}"


def power_table_md(rows: list[dict[str, Any]]) -> str:
    """The power table in Markdown: one line per n and comparison."""
    lines = [
        "| n | comparison | studies | power, t-test (95 % CI) | power, Wilcoxon (95 % CI) | "
        "smallest Wilcoxon p | d_z median (10-90 %) | all subjects lower |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['comparison'].replace('_', ' ')} | {r['studies']} | "
            f"{_fmt(r['power_t'])} ({_fmt(r['power_t_ci_low'])}-{_fmt(r['power_t_ci_high'])}) | "
            f"{_fmt(r['power_wilcoxon'])} ({_fmt(r['power_wilcoxon_ci_low'])}-"
            f"{_fmt(r['power_wilcoxon_ci_high'])}) | {r['min_possible_wilcoxon_p']:.3g} | "
            f"{_fmt(r['d_z_median'])} ({_fmt(r['d_z_p10'])} to {_fmt(r['d_z_p90'])}) | "
            f"{_fmt(r['all_subjects_lower'])} |"
        )
    return "\n".join(lines)


def write_report(result: PowerResult, rows: list[dict[str, Any]], out: Path, figure: Path) -> Path:
    cfg = result.config
    task = f"{cfg.task_seconds:g} s" if cfg.task_seconds else "the protocol's"
    failures = "\n".join(f"- {f}" for f in result.failures) or "- none"
    cpus = local_cpus()
    text = f"""# Study power (xrm-teleop power)

How often an in-silico study of n subjects finds the paper's effects. For each n,
{cfg.replicates} independent studies: new seeds (from seed {cfg.seed}, n and the replicate) and
n new subjects each, drawn uniformly within the bundled profiles' parameter ranges. Power =
fraction of studies with two-sided p < {cfg.alpha:g}; the interval is Wilson's 95 % interval
for that many studies. Tests and effect sizes are the analysis's own (paired over subjects,
summed shoulder load per trial).

- studies: {len(result.outcomes)} ({cfg.replicates} per n for n = {", ".join(map(str, cfg.ns))}), \
{sum(o.n for o in result.outcomes)} simulated sessions, task durations: {task}
- run time: {result.wall_s:.0f} s wall on {result.workers} ({platform.machine()}, \
{cpus} CPUs, Python {platform.python_version()}), {result.simulated_s / 3600:.1f} simulated hours
- incomplete studies: {sum(not o.complete for o in result.outcomes)}

Failed studies:

{failures}

{power_table_md(rows)}

![Power against n]({figure.name})

Notes: the exact Wilcoxon signed-rank test cannot give p below 2 / 2^n, so below n = 6 its
power is 0 whatever the effect. "All subjects lower": fraction of studies in which every
subject had less load in the first condition. The subjects are simulated and span only the
five bundled profiles' ranges: the power is this model's, a planning guide for a human
study, not a measurement of one. Per-study numbers: `replicates.csv`.
"""
    path = out / "report.md"
    path.write_text(text, encoding="utf-8")
    return path


def write_outputs(result: PowerResult, out: Path) -> dict[str, Path]:
    """power.csv, replicates.csv, power.png and report.md in ``out``."""
    rows = result.rows
    files = {
        "power.csv": write_csv(out / "power.csv", rows),
        "replicates.csv": write_csv(out / "replicates.csv", replicate_rows(result.outcomes)),
        "power.png": plot_power(rows, result.outcomes, out / "power.png", result.config.alpha),
    }
    files["report.md"] = write_report(result, rows, out, files["power.png"])
    return files
