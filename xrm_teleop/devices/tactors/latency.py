"""Actuator latency for simulation: what the subject feels, given what the host commanded.

Model, per tactor, integrated exactly over each control tick (the command is held for the
tick; ``step`` returns the felt intensity at the end of the tick):

- Dead time (``delay_s``): an ERM switched on from rest spins too slowly to be felt for a
  while; the felt intensity stays 0 for ``delay_s`` of drive. The dead time applies only from
  rest: a motor that is still vibrating speeds up at once, and after the vibration has faded
  the rotor coasts to rest in another ``delay_s`` (the dead time comes back at 1 s per s).
- Rise and fall: then the felt intensity slews toward the command, 0 -> 1 in ``rise_s`` and
  1 -> 0 in ``fall_s``. Switch-off has no dead time: the vibration starts fading at once.

So with the paper's 50 ms tick, "erm" feels 0 on the tick the cue starts, 0.5 one tick later
and 1.0 after two: whatever the subject's detection threshold (> 0), a cue through an ERM is
felt at least one tick after an ideal tactor (any tick no longer than the dead time), and
"erm-slow" two. "ideal" (the default) is no model at all.

Preset numbers and where they come from (a step to rated voltage, felt = vibration amplitude):

- "erm": delay 50 ms, rise 100 ms, fall 100 ms: full vibration 150 ms after switch-on.
  Precision Microdrives' step-response test of a small coin/pancake ERM (305-000, rated
  voltage) reaches its maximum amplitude after about 180 ms
  (precisionmicrodrives.com/new-testing-for-the-precision-haptic-erms); their datasheets list
  a lag time, a rise time and a stop time for each motor. docs/session.md quotes
  50-180 ms to full vibration for coin ERMs; 150 ms sits in that range, and the 50 ms
  dead time is the low-speed part of the spin-up, where amplitude (~ speed squared) is below
  touch threshold. Spin-down without active braking is about as long as spin-up.
- "erm-slow": delay 100 ms, rise 150 ms, fall 150 ms: 250 ms to full, a larger or
  under-driven ERM (e.g. a 3 V motor PWM'd at low duty): the slow end of the range and beyond,
  for sensitivity sweeps.
- "lra": no dead time, rise and fall 15 ms: LRAs driven at resonance by a driver IC
  (DRV2605-class) reach full amplitude in a few cycles of their ~175 Hz drive, docs/session.md's
  10-20 ms.

These are modelling choices grounded in those figures, not measurements of our sleeve:
measure your motors (an accelerometer on the tactor) and write them into ``[actuator]``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from xrm_teleop.config import check
from xrm_teleop.signals import TACTORS, Cue

N = len(TACTORS)
_EPS = 1e-9  # below this a felt intensity is 0 (float dust from the integration)


@dataclass
class LatencyConfig:
    """Per-tactor actuator dynamics (seconds). See PRESETS for "erm", "erm-slow" and "lra"."""

    rise_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # felt 0 -> full
    fall_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # felt full -> 0
    delay_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # dead time from rest
    period_s: float = 0.05  # control tick; tie it to ArmConfig.period_s (with_period)

    def validate(self) -> None:
        check(self.period_s > 0, "period_s", "must be > 0")
        for name in ("rise_s", "fall_s", "delay_s"):
            values = getattr(self, name)
            check(len(values) == N, name, f"needs {N} values, one per tactor {TACTORS}")
            check(all(v >= 0 for v in values), name, "must be >= 0 s")

    @property
    def is_ideal(self) -> bool:
        """All zero: an ideal tactor, no model needed."""
        return not any((*self.rise_s, *self.fall_s, *self.delay_s))


def with_period(config: LatencyConfig, period_s: float) -> LatencyConfig:
    """A copy of ``config`` for a control tick of ``period_s`` (e.g. ``ArmConfig.period_s``)."""
    out = dataclasses.replace(config, period_s=float(period_s))
    out.validate()
    return out


def _uniform(rise: float, fall: float, delay: float = 0.0) -> LatencyConfig:
    d = delay
    return LatencyConfig((rise, rise, rise, rise), (fall, fall, fall, fall), (d, d, d, d))


# Sources and reasoning for each number: the module docstring.
PRESETS: dict[str, LatencyConfig] = {
    "erm": _uniform(rise=0.100, fall=0.100, delay=0.050),
    "erm-slow": _uniform(rise=0.150, fall=0.150, delay=0.100),
    "lra": _uniform(rise=0.015, fall=0.015, delay=0.0),
}


@dataclass
class ActuatorModel:
    """Maps the commanded Cue stream to the felt Cue stream, one call per tick."""

    config: LatencyConfig = field(default_factory=LatencyConfig)

    def __post_init__(self) -> None:
        self.config.validate()
        # Slew rates in intensity per second (inf = instantaneous).
        self._up = [1.0 / r if r > 0 else float("inf") for r in self.config.rise_s]
        self._down = [1.0 / f if f > 0 else float("inf") for f in self.config.fall_s]
        self.reset()

    def reset(self) -> None:
        """All tactors at rest."""
        self._felt = [0.0] * N
        self._dead = list(self.config.delay_s)  # dead time left before vibration is felt, s

    def step(self, cue: Cue) -> Cue:
        """Hold ``cue`` for one tick; the felt cue at the end of it."""
        return Cue(tuple(self._step_one(k, float(cue.intensity[k])) for k in range(N)))

    def _step_one(self, k: int, command: float) -> float:
        t = self.config.period_s
        felt, dead, delay = self._felt[k], self._dead[k], self.config.delay_s[k]
        command = command if command > 0.0 else 0.0  # NaN and negatives: off
        if command > felt:
            if felt <= 0.0 and dead > 0.0:  # still spinning up from rest
                used = min(dead, t)
                dead -= used
                t -= used
            if t > 0.0:
                felt = min(command, felt + t * self._up[k])
        elif command < felt:
            to_target = (felt - command) / self._down[k]
            if command > 0.0 or to_target >= t:
                felt = max(command, felt - t * self._down[k])
            else:  # faded out within the tick, then coasting toward rest
                felt = 0.0
                dead = min(delay, dead + (t - to_target))
        elif felt <= 0.0:  # off and at rest or coasting to it
            dead = min(delay, dead + t)
        if felt < _EPS:
            felt = 0.0
        if dead < _EPS:
            dead = 0.0
        self._felt[k], self._dead[k] = felt, dead
        return felt


def latency_model(
    spec: str | LatencyConfig | None, period_s: float | None = None
) -> ActuatorModel | None:
    """ "ideal"/None -> None (no model); a PRESETS name; or an explicit LatencyConfig.

    ``period_s`` sets the control tick (pass ``ArmConfig.period_s``); without it a preset uses
    the default 50 ms and a LatencyConfig keeps its own ``period_s``.
    """
    if spec is None or spec == "ideal":
        return None
    if isinstance(spec, LatencyConfig):
        config = spec if period_s is None else with_period(spec, period_s)
        config.validate()
        return None if config.is_ideal else ActuatorModel(config)
    if spec not in PRESETS:
        from xrm_teleop.errors import ConfigError

        raise ConfigError(f"latency: unknown model {spec!r} (known: ideal, {', '.join(PRESETS)})")
    preset = PRESETS[spec]  # copied: a model must not share (and so mutate) the preset
    return ActuatorModel(with_period(preset, preset.period_s if period_s is None else period_s))


class LaggedRenderer:
    """Wraps any renderer so it receives the felt (lagged) cue instead of the command."""

    def __init__(self, inner, model: ActuatorModel) -> None:
        self.inner = inner
        self.model = model

    def render(self, cue: Cue) -> None:
        self.inner.render(self.model.step(cue))

    def close(self) -> None:
        self.inner.close()
