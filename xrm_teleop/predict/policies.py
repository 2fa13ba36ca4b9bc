"""Feedback policies: which tactor buzzes, and how hard, given this tick's readings and prediction.

The paper's four policies are data (``PRESETS``), each a rule per tactor:

- training:   shoulder tactor while shoulder load > 650 (the "unsafe load" alarm of task 1)
- none:       nothing (blindfold, music, feedback off)
- reactive:   shoulder tactor while shoulder load > 420
- predictive: shoulder tactor while the shoulder-load prediction > 900

Comparison: the paper says "a threshold of more than 420" and "rose above 900", so the
default is strict ``>``: a signal exactly at the threshold does NOT fire. ``comparison=">="``
is available per rule. Load is the Present Load magnitude (``readings.load_magnitude(j)``, the
direction bit ignored); a prediction is ``pred.per_joint[j]`` when the learner runs one GVF
per joint, else ``pred.value`` for the joint it predicts (``pred.joint``: ``learner.joint``,
the shoulder by default); any other joint's prediction is missing and never fires. A rule
that leaves its threshold out gets the paper's for its signal (load 420, prediction 900).

Per rule, optional (off by default, as in the paper): hysteresis (once on, stay on while the
signal is above ``threshold - hysteresis``) and a minimum on-time; and a graded mode whose
intensity grows linearly from 0 at the threshold to ``intensity`` at ``threshold + span``.

A joint-switch cue (off by default: the paper's subjects drove the shoulder only and the
no-feedback task must stay silent) buzzes the newly active joint's tactor for ``duration_s``
at ``intensity`` on the tick ``command.switched`` is True and the ticks after it; the policy
counts ticks of ``period_s``.

Thresholds can instead be calibrated from the training trial (``predict/thresholds.py``), the
paper's own method: "thresholds were then set proportional to this noise level";
``preset_config`` puts the chosen threshold into a preset.

The policy emits only warnings (a rule asking for a prediction the learner does not make);
tactor_on/tactor_off events are the loop's job (loop.py), from the Cue it returns.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal, cast

from xrm_teleop.config import check
from xrm_teleop.errors import ConfigError
from xrm_teleop.events import EventLog
from xrm_teleop.paper import (
    FEEDBACK_NONE,
    FEEDBACK_PREDICTIVE,
    FEEDBACK_REACTIVE,
    FEEDBACK_TRAINING,
    PAPER_THRESHOLDS,
    PolicyName,
)
from xrm_teleop.signals import (
    JOINTS,
    TACTORS,
    Cue,
    JointCommand,
    Prediction,
    ServoReadings,
)

N = len(TACTORS)


@dataclass
class TactorRule:
    """When one tactor is on: ``signal`` of ``joint`` compared with ``threshold``."""

    signal: Literal["off", "load", "prediction"] = "off"
    joint: str = "shoulder"  # whose load magnitude / prediction
    # load units 0-1023, or the prediction's scale; left out (NaN): the paper's threshold for
    # the signal, 420 for a load (reactive) and 900 for a prediction (predictive)
    threshold: float = field(
        default=math.nan, metadata={"default": "the paper's: 420 (load), 900 (prediction)"}
    )
    comparison: Literal[">", ">="] = ">"  # the paper: "more than", "rose above"
    mode: Literal["onoff", "graded"] = "onoff"
    intensity: float = 1.0  # on level (onoff) or level at saturation (graded)
    span: float = 200.0  # graded: signal units above threshold where intensity saturates
    hysteresis: float = 0.0  # once on, stays on while the signal is above threshold - this
    min_on_s: float = 0.0  # once on, stays on at least this long

    def __post_init__(self) -> None:
        if math.isnan(self.threshold):
            paper = FEEDBACK_PREDICTIVE if self.signal == "prediction" else FEEDBACK_REACTIVE
            self.threshold = PAPER_THRESHOLDS[paper]

    def validate(self) -> None:
        check(self.joint in JOINTS, "joint", f"must be one of {', '.join(JOINTS)}")
        check(math.isfinite(self.threshold), "threshold", "must be a finite number")
        check(0.0 < self.intensity <= 1.0, "intensity", "must be in (0, 1]")
        check(self.span > 0.0, "span", "must be > 0 (signal units)")
        check(self.hysteresis >= 0.0, "hysteresis", "must be >= 0")
        check(self.min_on_s >= 0.0, "min_on_s", "must be >= 0 s")


@dataclass
class SwitchCue:
    """A short buzz on the newly active joint's tactor when the operator switches joints."""

    enabled: bool = False
    duration_s: float = 0.15
    intensity: float = 0.6

    def validate(self) -> None:
        check(self.duration_s > 0.0, "duration_s", "must be > 0 s")
        check(0.0 < self.intensity <= 1.0, "intensity", "must be in (0, 1]")


def _off() -> TactorRule:
    return TactorRule()


def _preset(rule: TactorRule) -> dict[str, TactorRule]:
    return {"shoulder": rule, "elbow": _off(), "wrist": _off(), "hand": _off()}


PRESETS: dict[str, dict[str, TactorRule]] = {
    FEEDBACK_TRAINING: _preset(TactorRule("load", "shoulder", PAPER_THRESHOLDS[FEEDBACK_TRAINING])),
    FEEDBACK_NONE: _preset(_off()),
    FEEDBACK_REACTIVE: _preset(TactorRule("load", "shoulder", PAPER_THRESHOLDS[FEEDBACK_REACTIVE])),
    FEEDBACK_PREDICTIVE: _preset(
        TactorRule("prediction", "shoulder", PAPER_THRESHOLDS[FEEDBACK_PREDICTIVE])
    ),
}


@dataclass
class PolicyConfig:
    """A preset plus per-tactor overrides (``tactors.<name>`` replaces that tactor's rule)."""

    preset: PolicyName = FEEDBACK_REACTIVE
    tactors: dict[str, TactorRule] = field(default_factory=dict)
    switch_cue: SwitchCue = field(default_factory=SwitchCue)
    period_s: float = 0.05  # control period: the policy counts ticks

    def validate(self) -> None:
        for name, rule in self.tactors.items():
            check(
                name in TACTORS, f"tactors.{name}", f"unknown tactor (known: {', '.join(TACTORS)})"
            )
            try:
                rule.validate()
            except Exception as exc:
                raise type(exc)(f"tactors.{name}.{exc}") from None
        self.switch_cue.validate()
        check(self.period_s > 0.0, "period_s", "must be > 0 s")

    def rules(self) -> tuple[TactorRule, ...]:
        """The four effective rules in TACTORS order."""
        base = PRESETS[self.preset]
        return tuple(self.tactors.get(t, base[t]) for t in TACTORS)


class FeedbackPolicy:
    """Stateful per-tick policy: ``step(readings, pred, command) -> Cue``."""

    def __init__(self, config: PolicyConfig | None = None, events: EventLog | None = None) -> None:
        self.config = config or PolicyConfig()
        self.config.validate()
        self._rules = self.config.rules()
        self._joint = tuple(JOINTS.index(r.joint) for r in self._rules)
        p = self.config.period_s
        # Tick counts; the 1e-9 keeps 0.15/0.05 from rounding up to 4.
        self._min_on_ticks = tuple(math.ceil(r.min_on_s / p - 1e-9) for r in self._rules)
        sc = self.config.switch_cue
        self._switch_ticks = max(1, math.ceil(sc.duration_s / p - 1e-9))
        self._events = events
        self.reset()

    def reset(self) -> None:
        """Forget state (call between trials)."""
        self._on = [False] * N
        self._on_ticks = [0] * N
        self._buzz_left = 0
        self._buzz_tactor = -1
        self._warned_missing = False

    def signal(self, k: int, readings: ServoReadings, pred: Prediction) -> float:
        """Tactor k's signal this tick (NaN when it has none)."""
        rule, j = self._rules[k], self._joint[k]
        if rule.signal == "load":
            return float(readings.load_magnitude(j))
        if rule.signal == "prediction":
            if j < len(pred.per_joint):  # one GVF per joint, in JOINTS order
                return float(pred.per_joint[j])
            if j == pred.joint:  # the primary GVF's joint (learner.joint: not always the shoulder)
                return float(pred.value)
            self._warn_missing(k)
            return math.nan
        return math.nan

    def step(self, readings: ServoReadings, pred: Prediction, command: JointCommand) -> Cue:
        out = [0.0] * N
        for k, rule in enumerate(self._rules):
            if rule.signal == "off":
                continue
            s = self.signal(k, readings, pred)
            above = _fires(s, rule.threshold, rule.comparison)
            if self._on[k] and not above:
                hold = rule.hysteresis > 0.0 and _fires(
                    s, rule.threshold - rule.hysteresis, rule.comparison
                )
                hold = hold or self._on_ticks[k] < self._min_on_ticks[k]
                above = hold
            if above:
                self._on_ticks[k] = self._on_ticks[k] + 1 if self._on[k] else 1
                self._on[k] = True
                if rule.mode == "graded":
                    frac = (s - rule.threshold) / rule.span if s == s else 0.0
                    out[k] = rule.intensity * min(1.0, max(0.0, frac))
                else:
                    out[k] = rule.intensity
            else:
                self._on[k] = False
                self._on_ticks[k] = 0
        if command.switched and self.config.switch_cue.enabled:
            self._buzz_left = self._switch_ticks
            self._buzz_tactor = command.active_joint
        if self._buzz_left > 0:
            k = self._buzz_tactor
            if 0 <= k < N:
                out[k] = max(out[k], self.config.switch_cue.intensity)
            self._buzz_left -= 1
        return Cue(tuple(out))

    def _warn_missing(self, k: int) -> None:
        if not self._warned_missing and self._events is not None:
            self._warned_missing = True
            self._events.emit(
                "warning",
                f"policy: tactor {TACTORS[k]} wants the {self._rules[k].joint} prediction but "
                "the learner predicts another joint's load only; enable its GVF set "
                "(learner.per_joint) or change the rule",
            )


def _fires(signal: float, threshold: float, comparison: str) -> bool:
    # NaN compares False either way: a missing signal never fires.
    return signal > threshold if comparison == ">" else signal >= threshold


def make_policy(
    name_or_config: str | PolicyConfig, events: EventLog | None = None
) -> FeedbackPolicy:
    """A policy from a preset name or a config."""
    if isinstance(name_or_config, str):
        if name_or_config not in PRESETS:
            raise ConfigError(
                f"policy: unknown preset {name_or_config!r} (known: {', '.join(PRESETS)})"
            )
        return FeedbackPolicy(PolicyConfig(preset=cast(PolicyName, name_or_config)), events)
    return FeedbackPolicy(name_or_config, events)


def preset_config(
    preset: PolicyName,
    threshold: float | None = None,
    *,
    tactor_rules: dict[str, TactorRule] | None = None,
    switch_cue: SwitchCue | None = None,
    period_s: float = 0.05,
) -> PolicyConfig:
    """A preset's config with ``threshold`` in place of the paper's value in its active rules
    (None keeps the paper's), then ``tactor_rules`` replacing whole per-tactor rules.

    A session builds every task's policy this way from its ``Thresholds``.
    """
    tactors: dict[str, TactorRule] = {}
    if threshold is not None:
        for name, rule in PRESETS[preset].items():
            if rule.signal != "off":
                tactors[name] = dataclasses.replace(rule, threshold=float(threshold))
    tactors.update(tactor_rules or {})
    return PolicyConfig(
        preset=preset, tactors=tactors, switch_cue=switch_cue or SwitchCue(), period_s=period_s
    )
