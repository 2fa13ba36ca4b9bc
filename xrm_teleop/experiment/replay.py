"""Offline replay of a trial: evaluate its logged predictions and re-learn with other settings.

Metrics (``evaluate``, a pure function reused by analysis code):

- The true discounted return of the cumulant, ``G_t = sum_k gamma^k tau_{t+1+k}`` (the quantity
  the TD update targets), computed backwards from the trial's last row. It is truncated at
  the end of the trial, so the last rows underestimate it; RMSE is therefore reported over the
  rows where the missing tail weighs under 1% (``gamma^(T-1-t) < 0.01``), and also over all rows.
  On the "load" scale the return is multiplied by (1 - gamma), like the prediction.
- Lead time: an alarm is a run of ticks with the prediction above the threshold, starting at
  an upward crossing (``trial_table.rising_edges``: a run on from tick 0 starts at 0, for
  crossings and contacts alike). For each wall-contact onset (rising edge of ``contact``),
  the lead is the time from the latest crossing after the previous onset whose alarm was still on at
  most ``window_s`` before the onset; onsets with no such crossing are "missed". A crossing
  is a false alarm when no contact occurs during its alarm or within ``window_s`` after it.

Re-learning (``variants``): every combination of a grid of learner settings is re-learned
from zero weights on the logged servo readings, either online on the trial itself (as in the
training task) or trained on another trial (given, or a sibling training trial found next to
it when it has no learning rows) and then frozen.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.errors import ConfigError, DataError, XrmError
from xrm_teleop.paper import FEEDBACK_PREDICTIVE, PAPER_THRESHOLDS, TASK_PREDICTIVE, TASK_TRAINING
from xrm_teleop.predict.learner import (
    Learner,
    LearnerConfig,
    check_layout,
    config_from_metadata,
    episode_starts,
    read_weights,
    run_table,
)
from xrm_teleop.sim.servo import magnitude
from xrm_teleop.trial_file import (
    FALLBACK_PERIOD_S,
    SUFFIX,
    TrialFile,
    read_trial_file,
    read_trial_metadata,
    session_trials,
    tick_period,
)
from xrm_teleop.trial_table import rising_edges

PAPER_THRESHOLD_SUM = PAPER_THRESHOLDS[FEEDBACK_PREDICTIVE]  # the paper's threshold on w.x
TRUNCATION_TOLERANCE = 0.01  # rows whose missing return tail weighs more are left out of rmse


# --- reading ---


def read_trial(path: str | Path) -> TrialFile:
    """A trial file (``trial_file.read_trial_file``) with a nested ``learner`` table of its
    metadata, if it has one, flattened (the learner's keys at the top)."""
    trial = read_trial_file(path)
    meta = trial.metadata
    if isinstance(meta.get("learner"), dict):
        trial.metadata = {**meta["learner"], **{k: v for k, v in meta.items() if k != "learner"}}
    return trial


def cumulant_of(columns: dict[str, np.ndarray], joint: str = "shoulder") -> np.ndarray:
    """tau_t for ``joint``: its Present Load magnitude, else the logged ``cumulant``."""
    if f"{joint}_load" in columns:
        return magnitude(np.asarray(columns[f"{joint}_load"]).astype(np.int64)).astype(np.float64)
    if "cumulant" in columns:
        return np.asarray(columns["cumulant"], dtype=np.float64)
    raise DataError(f"trial table has neither {joint}_load nor cumulant")


# --- metrics ---


def discounted_return(cumulant: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum_k gamma^k tau_{t+1+k}, truncated at the end (G of the last row is 0)."""
    tau = np.asarray(cumulant, dtype=np.float64)
    out = np.zeros_like(tau)
    g = 0.0
    for t in range(len(tau) - 2, -1, -1):
        g = tau[t + 1] + gamma * g
        out[t] = g
    return out


def evaluate(
    columns: dict[str, np.ndarray],
    predictions: np.ndarray,
    gamma: float,
    threshold: float,
    scale: str = "sum",
    *,
    period_s: float = FALLBACK_PERIOD_S,
    window_s: float = 1.0,
    joint: str = "shoulder",
) -> dict[str, Any]:
    """Compare predictions with the true return and with contact onsets (see module doc).

    ``threshold`` is on the predictions' own scale. Times are in seconds.
    """
    if scale not in ("sum", "load"):
        raise ConfigError(f"scale: {scale!r} is not 'sum' or 'load'")
    pred = np.asarray(predictions, dtype=np.float64)
    ret = discounted_return(cumulant_of(columns, joint), gamma)
    if scale == "load":
        ret = ret * (1.0 - gamma)
    n = len(pred)
    if len(ret) != n:
        raise DataError(f"{n} predictions for a table of {len(ret)} rows")
    tail = math.ceil(math.log(TRUNCATION_TOLERANCE) / math.log(gamma)) if gamma > 0 else 1
    tail = min(n, tail)
    err = pred - ret
    head = err[: n - tail]
    contact = np.asarray(columns.get("contact", np.zeros(n, dtype=bool)), dtype=bool)
    onsets = rising_edges(contact)
    above = pred > threshold
    crossings = rising_edges(above)
    window = max(0, int(round(window_s / period_s)))
    ends = np.empty(len(crossings), dtype=np.int64)  # first tick back at/below threshold
    for k, c in enumerate(crossings):
        below = np.flatnonzero(~above[c:])
        ends[k] = c + below[0] if len(below) else n
    leads, missed, last = [], 0, -1
    for onset in onsets:
        ok = (crossings > last) & (crossings <= onset) & (ends + window >= onset)
        if ok.any():
            leads.append((onset - crossings[ok][-1]) * period_s)
        else:
            missed += 1
        last = onset
    false_alarms = sum(
        1 for c, e in zip(crossings, ends, strict=True) if not contact[c : e + window + 1].any()
    )
    return {
        "rows": n,
        "rmse": float(np.sqrt(np.mean(head**2))) if len(head) else float("nan"),
        "rmse_all": float(np.sqrt(np.mean(err**2))) if n else float("nan"),
        "truncated_rows": tail,
        "contacts": len(onsets),
        "warned": len(leads),
        "missed": missed,
        "lead_mean_s": float(np.mean(leads)) if leads else float("nan"),
        "lead_median_s": float(np.median(leads)) if leads else float("nan"),
        "crossings": len(crossings),
        "false_alarms": false_alarms,
        "threshold": threshold,
        "return": ret,
    }


def fresh_path(path: Path) -> Path:
    """``path``, or ``name-2.png``, ``-3`` ... if it exists: never overwrite earlier output."""
    n = 2
    candidate = path
    while candidate.exists():
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
        n += 1
    return candidate


def default_threshold(scale: str, gamma: float, meta: dict[str, Any]) -> float:
    """The trial's logged predictive threshold if any, else the paper's 900 (sum scale) converted.

    Sessions log ``thresholds`` (one per policy, the predictive one on the trial's own
    prediction scale); older or hand-made tables may carry ``prediction_threshold``.
    """
    if meta.get("prediction_scale", "sum") == scale:
        logged = (meta.get("thresholds") or {}).get(FEEDBACK_PREDICTIVE)
        for value in (logged, meta.get("prediction_threshold"), meta.get("threshold")):
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                return float(value)
    return PAPER_THRESHOLD_SUM if scale == "sum" else PAPER_THRESHOLD_SUM * (1.0 - gamma)


# --- re-learning variants ---


def variants(base: LearnerConfig, grid: dict[str, list[Any]]) -> list[LearnerConfig]:
    """Every combination of the grid's values (field name -> values); empty if none given."""
    given = {k: v for k, v in grid.items() if v}
    if not given:
        return []
    out = []
    for combo in itertools.product(*given.values()):
        cfg = replace(base, **dict(zip(given, combo, strict=True)), per_joint=False)
        cfg.validate()
        out.append(cfg)
    return out


def _online_mask(columns: dict[str, np.ndarray]) -> np.ndarray:
    return ~episode_starts(columns)


def find_training_trial(trial: Path) -> Path | None:
    """A Parquet file next to ``trial`` whose ``learning`` column has any True row."""
    for other in sorted(trial.parent.glob(f"*{SUFFIX}")):
        if other.resolve() == trial.resolve():
            continue
        try:
            learning = read_trial_file(other, ["learning"], required=["learning"])
        except DataError:
            continue
        if learning.columns["learning"].any():
            return other
    return None


def relearn(
    cfg: LearnerConfig,
    columns: dict[str, np.ndarray],
    train: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Predictions on ``columns`` with ``cfg`` from zero weights: learned online on it, or
    learned on ``train`` then frozen."""
    if train is None:
        return run_table(columns, cfg, None, _online_mask(columns))[0]
    _, w = run_table(train, cfg, None, _online_mask(train))
    n = len(next(iter(columns.values())))
    return run_table(columns, cfg, w, np.zeros(n, dtype=bool))[0]


def frozen_predictions(columns: dict[str, np.ndarray], learner: Learner) -> np.ndarray:
    """``learner``'s predictions over a trial's ``columns`` with its weights frozen (no
    update on any row): what the predictive task sees once training has ended."""
    n = len(columns["tick"])
    return run_table(columns, learner.config, learner.weights, learn=np.zeros(n, bool))[0]


# --- one replay: compute first, print and plot apart ---

_LABELS = (
    ("alpha", "a"),
    ("gamma", "g"),
    ("lambda_", "l"),
    ("trace", "trace"),
    ("n_bins", "bins"),
    ("prediction_scale", "scale"),
)


@dataclass
class ReplayRun:
    label: str
    config: LearnerConfig
    prediction: np.ndarray
    metrics: dict[str, Any]


@dataclass
class ReplayResult:
    trial: Path
    columns: dict[str, np.ndarray]
    meta: dict[str, Any]
    period_s: float
    runs: list[ReplayRun] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _fmt(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _find_weights(trial: Path) -> Path | None:
    for folder in (trial.parent, trial.parent.parent):
        if (folder / "weights.npz").exists():
            return folder / "weights.npz"
    return None


def _weights_note(columns: dict[str, np.ndarray], base: LearnerConfig, weights_path: Path) -> str:
    """How far the logged predictions are from the saved weights' (the check is informative)."""
    try:
        weights, wmeta = read_weights(weights_path)
        saved = config_from_metadata(wmeta)
        check_layout(saved, base, str(weights_path))
        recomputed = run_table(columns, base, weights[saved.joints.index(base.joint)])[0]
        diff = float(np.max(np.abs(recomputed - columns["prediction"]))) if len(recomputed) else 0.0
        return f"recomputed from {weights_path.name}: max |diff| vs logged = {diff:.3g}"
    except XrmError as exc:
        return f"weights check skipped: {exc}"


def replay_trial(
    trial: Path,
    grid: dict[str, list[Any]] | None = None,
    *,
    train_path: Path | None = None,
    weights_path: Path | None = None,
    threshold: float | None = None,
    window_s: float = 1.0,
) -> ReplayResult:
    """Evaluate ``trial``'s logged predictions and every re-learned variant of ``grid``."""
    logged = read_trial(trial)
    columns, meta = logged.columns, logged.metadata
    if "prediction" not in columns:
        raise DataError(f"{trial}: no prediction column; is this a trial table?")
    result = ReplayResult(trial, columns, meta, logged.period_s)
    if not meta:
        result.warnings.append(f"{trial}: no trial metadata; assuming paper defaults")
    base = replace(config_from_metadata(meta), per_joint=False)
    result.notes.append(
        f"task {meta.get('task', '?')}, {len(columns['prediction'])} rows at "
        f"{result.period_s * 1e3:.0f} ms;"
        " return truncated at the end of the trial (rmse leaves out rows whose missing tail"
        f" weighs > {TRUNCATION_TOLERANCE:.0%})"
    )
    learned = np.asarray(columns.get("learning", ()), dtype=bool)
    if weights_path is not None and learned.any():  # given, and would go unused: refused
        raise ConfigError(
            f"--weights {weights_path}: {trial.name} learned online (it has learning rows), so "
            "there are no frozen-weight predictions to check; give a test task's trial"
        )
    weights_path = weights_path or _find_weights(trial)
    if not learned.any() and weights_path is not None:
        result.notes.append(_weights_note(columns, base, weights_path))

    configs = variants(base, grid or {})
    if configs and train_path is None and not learned.any():
        train_path = find_training_trial(trial)
    train = read_trial(train_path).columns if (configs and train_path is not None) else None
    if configs:
        how = (
            f"trained on {train_path.name}, then frozen"
            if train_path is not None and train is not None
            else "learned online on TRIAL"
        )
        result.notes.append(f"variants: from zero weights, {how}")
    varied = [
        (name, short)
        for name, short in _LABELS
        if len({getattr(c, name) for c in [base, *configs]}) > 1
    ] or [("alpha", "a")]
    runs = [("logged", base, columns["prediction"])]
    for cfg in configs:
        label = " ".join(f"{short}={_fmt(getattr(cfg, name))}" for name, short in varied)
        runs.append((label, cfg, relearn(cfg, columns, train)))
    for label, cfg, pred in runs:
        thr = (
            threshold
            if threshold is not None
            else default_threshold(cfg.prediction_scale, cfg.gamma, meta)
        )
        metrics = evaluate(
            columns,
            pred,
            cfg.gamma,
            thr,
            cfg.prediction_scale,
            period_s=result.period_s,
            window_s=window_s,
            joint=cfg.joint,
        )
        result.runs.append(ReplayRun(label, cfg, pred, metrics))
    return result


def plot(
    result: ReplayResult,
    path: str | Path,
) -> Path:
    """PNG of load (with contact shaded) and, per run, prediction vs true return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    columns, period_s = result.columns, result.period_s
    results = result.runs
    n = len(columns["prediction"])
    t = np.asarray(columns.get("time_s", np.arange(n) * period_s), dtype=np.float64)
    contact = np.asarray(columns.get("contact", np.zeros(n, dtype=bool)), dtype=bool)
    fig, axes = plt.subplots(
        len(results) + 1, 1, sharex=True, figsize=(10, 2.2 * (len(results) + 1)), squeeze=False
    )
    ax = axes[0, 0]
    ax.plot(t, cumulant_of(columns, results[0].config.joint), color="0.3", lw=0.8, label="load")
    ax.fill_between(t, 0, 1, where=contact, transform=ax.get_xaxis_transform(), alpha=0.2,
                    color="red", label="contact")  # fmt: skip
    ax.set_ylabel("load (raw)")
    ax.legend(loc="upper right", fontsize="small")
    for k, run in enumerate(results, start=1):
        label, pred, m = run.label, run.prediction, run.metrics
        ax = axes[k, 0]
        ax.plot(t, m["return"], color="0.5", lw=0.8, label="true return")
        ax.plot(t, pred, color="tab:green", lw=0.9, label="prediction")
        ax.axhline(m["threshold"], color="tab:orange", ls="--", lw=0.8, label="threshold")
        ax.set_ylabel(label, fontsize="x-small")
        ax.legend(loc="upper right", fontsize="x-small")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def predictive_lead(session_dir: Path) -> dict:
    """Open-loop check on the training trial: with the frozen weights and the predictive
    threshold, how long before each wall contact the cue would have come."""
    trials = session_trials(session_dir)
    training = read_trial_file(trials[TASK_TRAINING])
    predictive = read_trial_metadata(trials[TASK_PREDICTIVE])
    if predictive.feedback_threshold is None:
        raise DataError(f"{trials[TASK_PREDICTIVE]}: no feedback_threshold in its metadata")
    learner = Learner.load(session_dir / "weights.npz")
    frozen = frozen_predictions(training.columns, learner)
    metrics = evaluate(
        training.columns,
        frozen,
        learner.config.gamma,
        predictive.feedback_threshold,
        learner.config.prediction_scale,
        period_s=tick_period(predictive.period_s),
    )
    return {
        "threshold": predictive.feedback_threshold,
        "lead_median_s": metrics["lead_median_s"],
        "contacts": metrics["contacts"],
        "warned": metrics["warned"],
        "calibration": predictive.calibration or {},
    }
