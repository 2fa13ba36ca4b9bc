"""Tuned feedback: a predictive cue whose threshold and discount adapt to the user's signals.

The paper's Future Work: "the feedback threshold or level of temporal abstraction gamma could
be tuned on the basis of reward-like signals of approval or disapproval delivered by the
user". ``TunedPolicy`` is the predictive policy of the ``tuned`` task: the shoulder tactor is
on while the forecast of the GVF in force (one of the learner's Horde over gamma,
``Prediction.per_gamma``, load scale) is above a threshold in load units, and an update rule
moves the threshold, and the GVF, from the signals (``feedback_signals``: too early, too late,
approve, disapprove) as they arrive, one a tick (the table's ``feedback_signal`` row).

Two rules (``TuningConfig.rule``; ``"model"`` the default), compared in
``docs/tuned-feedback.md``:

- ``"sa"``: stochastic approximation on the threshold (Robbins & Monro 1951) with Kesten's
  (1958) step schedule: each directed signal moves log(threshold) by one step (too early:
  up, the cue comes later; too late: down), and the step shrinks each time the direction of
  the signals reverses. Gamma stays at the start value.
- ``"model"``: a TAMER-style model of the user's feedback over (gamma, threshold) (Knox &
  Stone 2009, 2013): every cue onset is an action, credited with the signal that follows it
  within ``credit_window_s`` (silence counts as acceptance, as in policy shaping, Cederborg
  et al. 2015). Per gamma it keeps a posterior over the threshold the user would accept
  (a grid in log threshold; a too-early signal is evidence that it lies higher, too late
  lower, acceptance near) and a Beta model of how often that gamma's cue draws a complaint
  near its accepted threshold; the cue uses the posterior median of the gamma whose sampled
  complaint rate is lowest (Thompson sampling), every ``model_min_cues`` cues at most. A
  gamma not yet tried starts from the forecast it gave at the cues so far, so a change of
  gamma keeps the cue where it was (no relearning: all GVFs learned together).
- ``"none"``: no adaptation (the start threshold and gamma throughout: the fixed cue read
  through the interpolated Horde), the control for the other two.

Both rules share the device-side reading of a signal: any complaint while the cue has been
on for most of the last few seconds (``stuck_duty`` of ``duty_window_s``) means the cue
cannot come as a fresh warning (the subject takes a cue already on after a reversal for the
wall just left, and drives on), so it is taken as asking for a higher threshold. ``state``
and ``table_values`` give, per tick, what the trial table records
(``trial_table.TUNING_COLUMNS``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from xrm_teleop.config import check, check_limits
from xrm_teleop.errors import ConfigError
from xrm_teleop.events import EventLog
from xrm_teleop.feedback_signals import (
    APPROVE,
    DIRECTION,
    NO_SIGNAL,
    SIGNAL_CODES,
    FeedbackSignal,
    signal_of,
)
from xrm_teleop.signals import (
    CW_BIT,
    MAGNITUDE_MASK,
    SHOULDER,
    Cue,
    JointCommand,
    Prediction,
    ServoReadings,
)

RULES: tuple[str, ...] = ("sa", "model", "none")


@dataclass
class TuningConfig:
    """How the tuned task adapts its cue (``[tuning]`` in a protocol).

    The cue starts where the fixed predictive task's is: the calibrated (or fixed) predictive
    threshold on the load scale at the learner's gamma. Thresholds stay within
    [``min_factor``, ``max_factor``] x that start.
    """

    # "model": the rule that settled fastest over starts near and far from the user's
    # preference without raising load (docs/tuned-feedback.md, "The rules compared")
    rule: Literal["sa", "model", "none"] = "model"
    start_gamma: float | None = None  # None: learner.gamma (the paper's 0.92)
    # x the predictive threshold at the start (1: where the fixed cue is; the rule
    # comparison also starts the cue deliberately early, 0.5, and late, 2)
    start_factor: float = 1.0
    min_factor: float = 0.25
    max_factor: float = 4.0
    # sa: first step of log(threshold) per signal; Kesten: step / (1 + direction reversals),
    # one reversal forgiven after ``sa_grow_after`` signals in a row the same way (a start
    # far off, or a stretch of misleading signals, must not freeze the step)
    sa_step: float = 0.15
    sa_min_step: float = 0.01
    sa_grow_after: int = 3
    # a cue on for more than ``stuck_duty`` of the last ``duty_window_s`` is no warning (it
    # cannot come as a fresh one): any complaint then asks for a higher threshold
    stuck_duty: float = 0.6
    duty_window_s: float = 5.0
    # model: the credit window after a cue onset, the grid, the noise of the user's judgement
    credit_window_s: float = 2.5
    grid_step: float = 0.05  # log(threshold) between grid points
    judgement_sd: float = 0.1  # log units: how sharply the user's judgement turns
    acceptance_width: float = 0.1  # log units: the band the user does not complain about
    model_min_cues: int = 6  # cues between gamma decisions
    seed: int = 0  # Thompson sampling's stream (the session passes its task seed)

    def validate(self) -> None:
        check(self.rule in RULES, "rule", f"must be one of {', '.join(RULES)}")
        if self.start_gamma is not None:
            check(0.0 <= self.start_gamma < 1.0, "start_gamma", "must be in [0, 1)")
        check(0.05 <= self.start_factor <= 20.0, "start_factor", "must be 0.05-20")
        check(0.0 < self.min_factor <= 1.0, "min_factor", "must be in (0, 1]")
        check(1.0 <= self.max_factor <= 100.0, "max_factor", "must be in [1, 100]")
        check(0.0 < self.sa_step <= 2.0, "sa_step", "must be in (0, 2] (log units)")
        check(0.0 < self.sa_min_step <= self.sa_step, "sa_min_step", "must be in (0, sa_step]")
        check(1 <= self.sa_grow_after <= 1000, "sa_grow_after", "must be 1-1000 signals")
        check(0.0 < self.stuck_duty <= 1.0, "stuck_duty", "must be in (0, 1]")
        check(0.0 < self.duty_window_s <= 60.0, "duty_window_s", "must be in (0, 60] s")
        check(0.0 < self.credit_window_s <= 30.0, "credit_window_s", "must be in (0, 30] s")
        check(0.005 <= self.grid_step <= 0.5, "grid_step", "must be 0.005-0.5 (log units)")
        check(0.0 < self.judgement_sd <= 2.0, "judgement_sd", "must be in (0, 2] (log units)")
        check(0.0 <= self.acceptance_width <= 2.0, "acceptance_width", "must be 0-2 (log units)")
        check(1 <= self.model_min_cues <= 1000, "model_min_cues", "must be 1-1000")
        check(self.seed >= 0, "seed", "must be >= 0")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


@dataclass(frozen=True)
class TuningState:
    """The tuned cue's settings on one tick, and the signal taken in then."""

    gamma: float
    threshold: float  # load units
    forecast: float  # load units
    signal: int = NO_SIGNAL


# ---- the rules -----------------------------------------------------------------------------
class _Rule:
    """An update rule: the arm (gamma index, log threshold) in force, and its updates."""

    def __init__(
        self, cfg: TuningConfig, n_gamma: int, gamma_index: int, log_ref: float, log_start: float
    ) -> None:
        self.cfg = cfg
        self.n_gamma = n_gamma
        self.gamma_index = gamma_index
        # bounds about the predictive threshold (log_ref), wherever the cue starts
        self.log_lo = log_ref + math.log(cfg.min_factor)
        self.log_hi = log_ref + math.log(cfg.max_factor)
        self.log_threshold = self.clamp(log_start)

    def clamp(self, x: float) -> float:
        return min(self.log_hi, max(self.log_lo, x))

    def on_cue(self, forecasts: tuple[float, ...]) -> None:
        """A cue onset under the current arm; ``forecasts`` of every GVF at that tick."""

    def on_signal(self, direction: int, reward: float, credited: _Onset | None) -> None:
        """A signal: direction +1 later / -1 earlier / 0 none; reward; the onset it is about."""

    def on_silence(self, onset: _Onset) -> None:
        """A cue onset whose credit window passed with no signal."""


class _Fixed(_Rule):
    pass


class _KestenSA(_Rule):
    """Robbins-Monro on log(threshold), Kesten's schedule: the step shrinks on reversals."""

    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.reversals = 0
        self._last = 0
        self._run = 0  # signals in a row the same way

    @property
    def step(self) -> float:
        return max(self.cfg.sa_min_step, self.cfg.sa_step / (1 + self.reversals))

    def on_signal(self, direction: int, reward: float, credited: _Onset | None) -> None:
        if direction == 0:
            return
        if self._last and direction != self._last:
            self.reversals += 1
            self._run = 1
        else:
            self._run += 1
            if self._run >= self.cfg.sa_grow_after and self.reversals:
                self.reversals -= 1  # a run the same way: the step grows back one notch
                self._run = 0
        self._last = direction
        self.log_threshold = self.clamp(self.log_threshold + direction * self.step)


@dataclass
class _Onset:
    """A cue onset: when, under which arm, and every GVF's forecast then."""

    tick: int
    gamma_index: int
    log_threshold: float
    forecasts: tuple[float, ...]
    answered: bool = False


class _FeedbackModel(_Rule):
    """TAMER-style: per gamma a grid posterior over the accepted log threshold, and a Beta
    model of its complaint rate near it; Thompson sampling picks the gamma."""

    def __init__(self, *args) -> None:
        super().__init__(*args)
        cfg = self.cfg
        n = int(round((self.log_hi - self.log_lo) / cfg.grid_step)) + 1
        self.grid = np.linspace(self.log_lo, self.log_hi, n)
        self.log_post = np.zeros((self.n_gamma, n))  # log posterior (flat prior until seen)
        self.seen = np.zeros(self.n_gamma, dtype=bool)
        self.seen[self.gamma_index] = True
        # a broad prior about where the cue starts (sd 1 in log units: x2.7 either way)
        self.log_post[self.gamma_index] = -0.5 * ((self.grid - self.log_threshold) / 1.0) ** 2
        self.complaints = np.zeros(self.n_gamma)
        self.accepts = np.zeros(self.n_gamma)
        self.cues_since_choice = 0
        self._rng = np.random.default_rng(cfg.seed)
        self._offsets: list[list[float]] = [[] for _ in range(self.n_gamma)]

    # the user's judgement of an arm at log threshold x, for a preferred boundary mu
    def _likelihood(self, direction: int, x: float) -> np.ndarray:
        cfg = self.cfg
        z_early = (self.grid - x - cfg.acceptance_width) / cfg.judgement_sd
        z_late = (x - self.grid - cfg.acceptance_width) / cfg.judgement_sd
        p_early = 1.0 / (1.0 + np.exp(-z_early))
        p_late = 1.0 / (1.0 + np.exp(-z_late))
        if direction > 0:
            p = p_early
        elif direction < 0:
            p = p_late
        else:
            p = 1.0 - p_early - p_late
        return np.log(np.clip(p, 1e-6, 1.0))

    def _observe(self, onset: _Onset, direction: int) -> None:
        i = onset.gamma_index
        self.log_post[i] += self._likelihood(direction, onset.log_threshold)
        self.log_post[i] -= self.log_post[i].max()
        # how often this gamma draws a complaint near where the user accepts it
        near = abs(onset.log_threshold - self._median(i)) <= 2 * self.cfg.acceptance_width
        if near:
            if direction != 0:
                self.complaints[i] += 1
            else:
                self.accepts[i] += 1

    def _median(self, i: int) -> float:
        p = np.exp(self.log_post[i] - self.log_post[i].max())
        c = np.cumsum(p)
        return float(self.grid[int(np.searchsorted(c, 0.5 * c[-1]))])

    def on_cue(self, forecasts: tuple[float, ...]) -> None:
        # every GVF's forecast at the cue: where the others would have to be set to cue here
        for i, f in enumerate(forecasts):
            if f > 0 and i != self.gamma_index:
                self._offsets[i].append(math.log(f) - self.log_threshold)
        self.cues_since_choice += 1

    def on_signal(self, direction: int, reward: float, credited: _Onset | None) -> None:
        if credited is None:  # "too late" with no cue at all on this approach: the arm in force
            credited = _Onset(-1, self.gamma_index, self.log_threshold, ())
        self._observe(credited, direction if direction else (0 if reward > 0 else -1))
        self._choose()

    def on_silence(self, onset: _Onset) -> None:
        self._observe(onset, 0)
        self._choose()

    def _choose(self) -> None:
        if self.cues_since_choice >= self.cfg.model_min_cues:
            self.cues_since_choice = 0
            draws = self._rng.beta(1.0 + self.complaints, 1.0 + self.accepts)
            best = int(np.argmin(draws))
            if best != self.gamma_index and not self.seen[best]:
                self._seed_posterior(best)
            self.gamma_index = best
        self.log_threshold = self.clamp(self._median(self.gamma_index))

    def _seed_posterior(self, i: int) -> None:
        """Start gamma i where its forecast was at this gamma's cues (the same onsets)."""
        shift = float(np.median(self._offsets[i])) if self._offsets[i] else 0.0
        centre = self._median(self.gamma_index) + shift
        self.log_post[i] = -0.5 * ((self.grid - centre) / 0.3) ** 2
        self.seen[i] = True


_RULE_CLASSES = {"sa": _KestenSA, "model": _FeedbackModel, "none": _Fixed}


# ---- the policy ----------------------------------------------------------------------------
class TunedPolicy:
    """The tuned task's feedback policy (``PolicyStage``): shoulder tactor only.

    ``gammas``: the learner's Horde (``LearnerConfig.gammas``); ``start_threshold``: the
    predictive threshold in load units. Signals arrive as ``feedback_signal`` events on
    ``events`` (any source) and are taken in on the next ``step``.
    """

    def __init__(
        self,
        config: TuningConfig,
        gammas: tuple[float, ...],
        start_threshold: float,
        start_gamma: float,
        events: EventLog | None = None,
        period_s: float = 0.05,
    ) -> None:
        config.validate()
        if not gammas:
            raise ConfigError(
                "tuned task: the learner has no GVFs at other discounts; set [learner] gammas "
                "(e.g. [0.85, 0.9, 0.92, 0.94, 0.96]) in the protocol"
            )
        if not (math.isfinite(start_threshold) and start_threshold > 0):
            raise ConfigError(f"tuned task: start threshold {start_threshold!r} must be > 0")
        self.config = config
        self.gammas = tuple(gammas)
        gamma = config.start_gamma if config.start_gamma is not None else start_gamma
        index = int(np.argmin([abs(g - gamma) for g in self.gammas]))
        self.start_threshold = float(start_threshold) * config.start_factor
        self.rule = _RULE_CLASSES[config.rule](
            config,
            len(self.gammas),
            index,
            math.log(start_threshold),
            math.log(self.start_threshold),
        )
        self.period_s = float(period_s)
        self._events = events
        self._inbox: deque[FeedbackSignal] = deque()
        if events is not None:
            events.subscribe(self._on_event)
        self.n_signals = 0
        self.reset()

    # -- wiring --
    def _on_event(self, event) -> None:
        found = signal_of(event)
        if found is not None:
            self._inbox.append(found)

    def close(self) -> None:
        if self._events is not None:
            self._events.unsubscribe(self._on_event)

    def reset(self) -> None:
        self._tick = 0
        self._on = False
        self._onsets: deque[_Onset] = deque()
        self._direction = 0  # of the shoulder's motion: +1 CCW, -1 CW, 0 still
        self._approach_start = 0
        self._on_since = -1  # tick the cue last came on, -1 while off
        self._recent: deque[bool] = deque(
            maxlen=max(1, round(self.config.duty_window_s / self.period_s))
        )
        self._recent_on = 0
        self.state = TuningState(self.gamma, self.threshold, math.nan)

    @property
    def gamma(self) -> float:
        return self.gammas[self.rule.gamma_index]

    @property
    def threshold(self) -> float:
        return math.exp(self.rule.log_threshold)

    # -- per tick --
    def step(self, readings: ServoReadings, pred: Prediction, command: JointCommand) -> Cue:
        k = self._tick
        self._tick = k + 1
        self._follow_motion(readings, k)
        code = self._take_signals(k)
        self._expire_onsets(k)
        forecasts = pred.per_gamma
        if not forecasts:
            raise ConfigError("tuned task: the learner gives no per-gamma forecasts")
        forecast = forecasts[self.rule.gamma_index]
        on = forecast > self.threshold
        if on and not self._on:
            self._onsets.append(
                _Onset(k, self.rule.gamma_index, self.rule.log_threshold, forecasts)
            )
            self.rule.on_cue(forecasts)
            self._on_since = k
        elif not on:
            self._on_since = -1
        self._on = on
        recent = self._recent
        if len(recent) == recent.maxlen:
            self._recent_on -= recent[0]
        recent.append(on)
        self._recent_on += on
        self.state = TuningState(self.gamma, self.threshold, forecast, code)
        return Cue((1.0 if on else 0.0, 0.0, 0.0, 0.0))

    def table_values(self) -> tuple:
        """This tick's ``TUNING_COLUMNS`` values (after ``step``)."""
        s = self.state
        return (s.signal, s.gamma, s.threshold, s.forecast)

    def _follow_motion(self, readings: ServoReadings, k: int) -> None:
        speed = readings.speed[SHOULDER]
        direction = 0 if (speed & MAGNITUDE_MASK) == 0 else (-1 if speed & CW_BIT else 1)
        if direction and direction != self._direction:
            self._direction = direction
            self._approach_start = k

    def _take_signals(self, k: int) -> int:
        """One signal a tick (two in one tick wait for the next): each has its table row."""
        if not self._inbox:
            return NO_SIGNAL
        sig = self._inbox.popleft()
        self.n_signals += 1
        self._apply(sig.signal, k)
        return SIGNAL_CODES[sig.signal]

    def _apply(self, signal: str, k: int) -> None:
        direction = DIRECTION[signal]
        credited = self._latest_onset(k)
        if signal != APPROVE and self.duty >= self.config.stuck_duty:
            direction = +1  # on nearly all the time: it must go off to warn again
        reward = 1.0 if signal == APPROVE else -1.0
        self.rule.on_signal(direction, reward, credited)

    @property
    def duty(self) -> float:
        """The fraction of the last ``duty_window_s`` the cue was on (of the task so far)."""
        return self._recent_on / (self._recent.maxlen or 1)

    def _latest_onset(self, k: int) -> _Onset | None:
        window = self.config.credit_window_s / self.period_s
        for onset in reversed(self._onsets):
            if k - onset.tick <= window and not onset.answered:
                onset.answered = True
                return onset
        return None

    def _expire_onsets(self, k: int) -> None:
        window = self.config.credit_window_s / self.period_s
        while self._onsets and k - self._onsets[0].tick > window:
            onset = self._onsets.popleft()
            if not onset.answered:
                self.rule.on_silence(onset)
