"""What a simulated subject may perceive: each sense is an object with a narrow interface.

- ``Skin`` is a tactor renderer that takes ``Cue`` objects only; it hands the subject the
  times cue onsets were felt (``Afferents``), nothing else of the rig.
- ``Vision`` is a noisy look at the shoulder angle. ``vision_for_task`` gives one only in a
  sighted task (training) and refuses sight in a blind one, so a blindfolded subject holds
  no path back to the arm.
- ``shoulder_view`` is the runner's side: the ``ArmView`` of a rig that Vision looks at.

Angles are rad from the box centre line (shoulder Present Position
``sim.arm.SHOULDER_CENTRE_RAW``), + = CCW = the operator's left (stick +x).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from xrm_teleop.errors import ConfigError, XrmError
from xrm_teleop.paper import BLIND_TASKS
from xrm_teleop.signals import Cue
from xrm_teleop.sim.arm import SHOULDER_CENTRE_RAW
from xrm_teleop.sim.servo import position_to_rad
from xrm_teleop.sim.stages import ArmStage, ArmView

_CENTRE_RAD = position_to_rad(SHOULDER_CENTRE_RAW)
# Read times are sums of control periods: a time "due now" may land a hair after now_s.
TIME_SLACK_S = 1e-9


class PerceptionError(XrmError):
    """The simulated subject tried to perceive something its task does not let it perceive."""


# ---- sight ------------------------------------------------------------------------------------
class Vision:
    """A noisy look at the arm's shoulder angle (rad from the box centre line).

    Built from a callable returning the true angle (the runner's ``ArmView``); each
    ``look()`` adds independent Gaussian error of ``noise_sd_rad``.
    """

    def __init__(self, source: ArmView, noise_sd_rad: float, rng: np.random.Generator) -> None:
        if noise_sd_rad < 0:
            raise ConfigError(f"vision noise_sd_rad: must be >= 0, got {noise_sd_rad}")
        self._source = source
        self.noise_sd_rad = float(noise_sd_rad)
        self._rng = rng

    def look(self) -> float:
        return float(self._source()) + self.noise_sd_rad * float(self._rng.standard_normal())


def vision_for_task(
    task: str, arm_view: ArmView | None, noise_sd_rad: float, rng: np.random.Generator
) -> Vision | None:
    """The subject's sight in ``task``: Vision of ``arm_view`` when sighted, None when blind.

    Raises PerceptionError for a view offered in a blind task (the paper's subjects wore a
    blindfold and listened to music) and for a sighted task without one.
    """
    if task in BLIND_TASKS:
        if arm_view is not None:
            raise PerceptionError(
                f"{task}: the subject is blindfolded in this task; pass arm_view=None"
            )
        return None
    if arm_view is None:
        raise PerceptionError(f"{task}: the subject watches the arm; pass an arm_view")
    return Vision(arm_view, noise_sd_rad, rng)


def shoulder_view(arm: ArmStage) -> ArmView:
    """For the runner: a Vision source reading the arm's shoulder angle from the centre line."""
    return lambda: arm.q[0] - _CENTRE_RAD


# ---- touch ------------------------------------------------------------------------------------
@dataclass
class Afferents:
    """What the skin hands the subject: cue onsets stamped with the time they were felt."""

    period_s: float
    detect_intensity: float
    now_s: float = 0.0  # the subject's latest read time (its own sense of time)
    on: bool = False
    onsets: deque[float] = field(default_factory=deque)  # felt times, s
    # per tactor: (felt time, tactor index) of each tactor's own onsets; where on the arm a
    # buzz is felt is what tells a subject which joint a switch cue names
    tactor_onsets: deque[tuple[float, int]] = field(default_factory=deque)
    tactors_on: list[bool] = field(default_factory=lambda: [False] * 4)

    def clear(self) -> None:
        """Forget onsets and the current buzz (a new task starts with the tactors off)."""
        self.onsets.clear()
        self.on = False
        self.tactor_onsets.clear()
        self.tactors_on = [False] * len(self.tactors_on)

    def felt_tactors_by(self, now_s: float) -> Iterator[tuple[float, int]]:
        """Take the per-tactor onsets felt by ``now_s``, oldest first."""
        while self.tactor_onsets and self.tactor_onsets[0][0] <= now_s + TIME_SLACK_S:
            yield self.tactor_onsets.popleft()

    def felt_by(self, now_s: float) -> Iterator[float]:
        """Take the onsets felt by ``now_s``, oldest first."""
        while self.onsets and self.onsets[0] <= now_s + TIME_SLACK_S:
            yield self.onsets.popleft()


class Skin:
    """The subject's skin: a tactor renderer. It accepts Cue objects only."""

    def __init__(self, afferents: Afferents) -> None:
        self._aff = afferents
        self.closed = False

    def render(self, cue: Cue) -> None:
        if not isinstance(cue, Cue):
            raise PerceptionError(
                f"the subject's skin feels tactor Cues only, not {type(cue).__name__}: "
                "pass it to the rig as a tactor renderer"
            )
        aff = self._aff
        on = max(cue.intensity) > aff.detect_intensity
        if on and not aff.on:
            # Rendered after this tick's physics: it is felt at the end of the tick.
            aff.onsets.append(aff.now_s + aff.period_s)
        aff.on = on
        for k, level in enumerate(cue.intensity):
            felt = level > aff.detect_intensity
            if felt and not aff.tactors_on[k]:
                aff.tactor_onsets.append((aff.now_s + aff.period_s, k))
            aff.tactors_on[k] = felt

    def close(self) -> None:
        self.closed = True
