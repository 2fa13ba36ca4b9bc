"""Between-condition statistics on per-subject summed load (paired over subjects).

Small n is the normal case here (the paper had five subjects), so every result carries its n
and notes saying what the numbers can and cannot show; tests that are impossible (n < 2, all
differences equal) are reported as such, never as a crash or a misleading p.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from xrm_teleop.paper import TASK_NO_FEEDBACK, TASK_PREDICTIVE, TASK_REACTIVE

# (a, b): is a different from b? Effect signs are a - b (negative = a has less load).
# The paper's key finding is the first: predictive feedback lowers load below reactive.
KEY_COMPARISON: tuple[str, str] = (TASK_PREDICTIVE, TASK_REACTIVE)
COMPARISONS: tuple[tuple[str, str], ...] = (KEY_COMPARISON, (TASK_REACTIVE, TASK_NO_FEEDBACK))


@dataclass
class ConditionSummary:
    """Summed load of one task across subjects (each subject = mean of its trials)."""

    task: str
    n: int
    mean: float
    sd: float  # sample sd (ddof=1); NaN when n < 2
    per_subject: dict[str, float]


@dataclass
class PairedTest:
    """Paired comparison of per-subject values of task ``a`` against task ``b``."""

    a: str
    b: str
    n: int
    subjects: list[str]
    mean_a: float
    mean_b: float
    mean_diff: float  # mean of (a - b)
    sd_diff: float
    t: float
    t_p: float
    cohen_dz: float  # mean_diff / sd_diff
    wilcoxon_w: float
    wilcoxon_p: float
    rank_biserial: float  # (R+ - R-) / (R+ + R-) over nonzero differences; -1 = a always lower
    wilcoxon_n_nonzero: int
    min_possible_wilcoxon_p: float  # two-sided exact floor 2 / 2**n_nonzero
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return json_safe(asdict(self))


def json_safe(v: Any) -> Any:
    """``v`` for strict JSON: NaN and inf become None, numpy scalars Python numbers; dicts,
    lists and tuples are converted all the way down (metadata records nest)."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return json_safe(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def condition_summary(task: str, per_subject: dict[str, float]) -> ConditionSummary:
    values = np.array(list(per_subject.values()), dtype=float)
    n = int(values.size)
    return ConditionSummary(
        task=task,
        n=n,
        mean=float(values.mean()) if n else math.nan,
        sd=float(values.std(ddof=1)) if n > 1 else math.nan,
        per_subject=dict(per_subject),
    )


def rank_biserial(diff: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation of differences (zeros dropped, ties averaged)."""
    d = np.asarray(diff, dtype=float)
    d = d[d != 0]
    if d.size == 0:
        return math.nan
    ranks = stats.rankdata(np.abs(d))
    r_plus, r_minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    return float((r_plus - r_minus) / (r_plus + r_minus))


def min_exact_wilcoxon_p(n_nonzero: int) -> float:
    """Smallest two-sided p an exact Wilcoxon signed-rank test can give with n pairs."""
    return min(1.0, 2.0 / 2.0**n_nonzero) if n_nonzero > 0 else 1.0


def paired_test(
    a: str, b: str, values_a: dict[str, float], values_b: dict[str, float]
) -> PairedTest:
    """Paired t-test and Wilcoxon signed-rank over the subjects present in both tasks."""
    subjects = sorted(set(values_a) & set(values_b))
    xa = np.array([values_a[s] for s in subjects], dtype=float)
    xb = np.array([values_b[s] for s in subjects], dtype=float)
    d = xa - xb
    n = len(subjects)
    nan = math.nan
    notes: list[str] = []
    dropped = sorted(set(values_a) ^ set(values_b))
    if dropped:
        notes.append(f"unpaired subjects left out: {', '.join(dropped)}")
    res = PairedTest(
        a=a,
        b=b,
        n=n,
        subjects=subjects,
        mean_a=float(xa.mean()) if n else nan,
        mean_b=float(xb.mean()) if n else nan,
        mean_diff=float(d.mean()) if n else nan,
        sd_diff=float(d.std(ddof=1)) if n > 1 else nan,
        t=nan,
        t_p=nan,
        cohen_dz=nan,
        wilcoxon_w=nan,
        wilcoxon_p=nan,
        rank_biserial=rank_biserial(d),
        wilcoxon_n_nonzero=int(np.count_nonzero(d)),
        min_possible_wilcoxon_p=min_exact_wilcoxon_p(int(np.count_nonzero(d))),
        notes=notes,
    )
    if n < 2:
        notes.append(f"n = {n} paired subject(s): a paired test needs at least 2; no test run")
        return res
    _run_t_test(res, xa, xb)
    _run_wilcoxon(res, xa, xb)
    _add_small_sample_notes(res)
    return res


def _run_t_test(res: PairedTest, xa: np.ndarray, xb: np.ndarray) -> None:
    """Paired t and Cohen's d_z into ``res``; undefined (a note) when every difference is equal."""
    if not res.sd_diff > 0:
        res.notes.append("all differences are equal (sd = 0): t and Cohen's d_z are undefined")
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        t = stats.ttest_rel(xa, xb)
    res.t, res.t_p = float(t.statistic), float(t.pvalue)
    res.cohen_dz = res.mean_diff / res.sd_diff


def _run_wilcoxon(res: PairedTest, xa: np.ndarray, xb: np.ndarray) -> None:
    """Wilcoxon signed-rank W and p into ``res``; undefined (a note) when no pair differs."""
    if res.wilcoxon_n_nonzero == 0:
        res.notes.append("all differences are zero: Wilcoxon test undefined")
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        w: Any = stats.wilcoxon(xa, xb)  # scipy's stubs do not name the result's fields
    res.wilcoxon_w, res.wilcoxon_p = float(w.statistic), float(w.pvalue)


def _add_small_sample_notes(res: PairedTest) -> None:
    """Say what small n can and cannot show, beside the numbers."""
    floor = res.min_possible_wilcoxon_p
    if floor > 0.05:
        res.notes.append(
            f"with {res.wilcoxon_n_nonzero} nonzero pair(s) the smallest possible two-sided exact "
            f"Wilcoxon p is {floor:.4g}, so it cannot reach p < 0.05 whatever the data"
        )
    if res.n < 10:
        res.notes.append(f"small sample (n = {res.n}): p values and effect sizes are imprecise")


SUMMED_LOAD = (
    "summed shoulder load per trial (sum of shoulder_load_magnitude), per subject mean over "
    "that subject's trials"
)


@dataclass
class StatsResult:
    conditions: dict[str, ConditionSummary]
    comparisons: list[PairedTest]
    measure: str = SUMMED_LOAD

    def comparison(self, a: str, b: str) -> PairedTest | None:
        return next((c for c in self.comparisons if (c.a, c.b) == (a, b)), None)

    def to_dict(self) -> dict[str, Any]:
        return {
            "measure": self.measure,
            "conditions": {k: json_safe(asdict(v)) for k, v in self.conditions.items()},
            "comparisons": [c.to_dict() for c in self.comparisons],
        }


def paired_stats(
    per_subject: dict[str, dict[str, float]],
    comparisons: tuple[tuple[str, str], ...] = COMPARISONS,
    measure: str = SUMMED_LOAD,
) -> StatsResult:
    """Condition summaries and paired tests from {task: {subject: value of ``measure``}}."""
    conditions = {task: condition_summary(task, v) for task, v in per_subject.items()}
    tests = [
        paired_test(a, b, per_subject.get(a, {}), per_subject.get(b, {})) for a, b in comparisons
    ]
    return StatsResult(conditions, tests, measure)


def summed_load_stats(
    per_subject: dict[str, dict[str, float]],
    comparisons: tuple[tuple[str, str], ...] = COMPARISONS,
) -> StatsResult:
    """Condition summaries and paired tests from {task: {subject: summed load}}."""
    return paired_stats(per_subject, comparisons, SUMMED_LOAD)
