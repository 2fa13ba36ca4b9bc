"""Joint-switching controller: the stick's x drives the active joint, a y flick switches.

As on the paper's XRM and BLINC's sequential switching: one joint moves at a time, at a
speed proportional to the stick deflection outside a scaled dead zone; flicking the stick's
y-axis (or pressing the switch button) moves the active joint shoulder -> elbow -> wrist ->
hand -> shoulder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from xrm_teleop.config import check
from xrm_teleop.signals import BUTTON_SWITCH, JOINTS, JointCommand, StickSample
from xrm_teleop.sim.servo import MODELS


@dataclass
class ControllerConfig:
    deadzone: float = 0.10  # fraction of full deflection ignored around the centre
    # Full deflection -> 1.0 rad/s (9.5 rpm, Moving Speed ~86): a wall-to-wall sweep of the
    # 57 deg workspace takes about a second, as a thumb-stick operator does. The servo caps
    # it at its no-load speed whatever this says.
    max_speed_rad_s: float = 1.0
    invert_x: bool = False
    switch_threshold: float = 0.7  # |y| beyond this is a flick ...
    switch_rearm: float = 0.3  # ... and |y| must fall below this before the next one
    switch_on_flick: bool = True
    joints: tuple[int, ...] = (0, 1, 2, 3)  # the joints the switch cycles through
    start_joint: int = 0

    def validate(self) -> None:
        check(0.0 <= self.deadzone < 1.0, "deadzone", "must be in [0, 1)")
        top = max(m.no_load_speed_rad_s for m in MODELS.values())
        check(
            0.0 < self.max_speed_rad_s <= top, "max_speed_rad_s", f"must be in (0, {top:.2f}] rad/s"
        )
        check(
            0.0 < self.switch_rearm < self.switch_threshold <= 1.0,
            "switch_threshold",
            "need 0 < switch_rearm < switch_threshold <= 1",
        )
        check(
            len(self.joints) > 0 and all(0 <= j < len(JOINTS) for j in self.joints),
            "joints",
            f"indices into {list(JOINTS)}",
        )
        check(self.start_joint in self.joints, "start_joint", "must be one of joints")


class ControlAssist(Protocol):
    """What a reach task adds to control (``reach.assist``): which joint a switch goes to,
    and a factor on the commanded speed. None on the controller: the paper's control."""

    def next_joint(self, active: int) -> int: ...

    def speed_factor(self, joint: int, velocity_rad_s: float) -> float: ...

    def note_speed(self, factor: float) -> None: ...


def scaled_deadzone(value: float, deadzone: float) -> float:
    """0 inside the dead zone, then rescaled so the output still spans [-1, 1]."""
    mag = abs(value)
    if mag <= deadzone:
        return 0.0
    out = min(1.0, (mag - deadzone) / (1.0 - deadzone))
    return out if value > 0 else -out


class Controller:
    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self.config.validate()
        self.assist: ControlAssist | None = None  # set for a reach task only
        self.reset()

    def reset(self) -> None:
        self.active = self.config.start_joint
        self._armed = True  # ready for a y flick
        self._button_was_down = False

    def step(self, sample: StickSample) -> JointCommand:
        cfg = self.config
        if not sample.ok:
            # lost or stale input: stop now, and forget half-made gestures
            self._armed = False
            return JointCommand(self.active, 0.0, False)
        switched = False
        button = bool(sample.buttons & BUTTON_SWITCH)
        if button and not self._button_was_down:
            switched = True
        self._button_was_down = button
        if cfg.switch_on_flick:
            if self._armed and abs(sample.y) >= cfg.switch_threshold:
                switched = True
                self._armed = False
            elif abs(sample.y) <= cfg.switch_rearm:
                self._armed = True
        assist = self.assist
        if switched:
            if assist is not None:
                self.active = assist.next_joint(self.active)
            else:
                order = cfg.joints
                i = order.index(self.active) if self.active in order else -1
                self.active = order[(i + 1) % len(order)]
            return JointCommand(self.active, 0.0, True)  # no motion on the switching tick
        x = -sample.x if cfg.invert_x else sample.x
        velocity = scaled_deadzone(x, cfg.deadzone) * cfg.max_speed_rad_s
        if assist is not None and velocity != 0.0:
            factor = assist.speed_factor(self.active, velocity)
            assist.note_speed(factor)
            velocity *= factor
        return JointCommand(self.active, velocity, False)
