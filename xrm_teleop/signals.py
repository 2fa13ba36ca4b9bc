"""The small frozen records that flow down one control tick.

input -> StickSample -> controller -> JointCommand -> arm/servos -> ServoReadings
      -> learner -> Prediction -> policy -> Cue -> tactors -> recorder

Each stage reads only what is upstream of it. Conventions used everywhere:
- Joint order is ``JOINTS``; per-joint fields are tuples in that order.
- Positive joint angle/velocity is counter-clockwise (CCW) about the joint axis, as
  on an AX-12, whose Present Position rises CCW.
- Raw AX-12 register values are ints with the register's own encoding (see ax12.py).
"""

from __future__ import annotations

from dataclasses import dataclass

JOINTS: tuple[str, ...] = ("shoulder", "elbow", "wrist", "hand")
TACTORS: tuple[str, ...] = JOINTS  # one tactor over each joint, same order
SHOULDER = 0

# The XRM's start pose, Present Position raw per joint. The box centre line sits at shoulder
# 496, not 512: the paper's free travel is bins 13-17 of 32, which centre on 496 (urdf/generate.py
# places the box there). Both arms (simulated and real) start here.
SHOULDER_CENTRE_RAW = 496
START_POSE_RAW: tuple[int, int, int, int] = (SHOULDER_CENTRE_RAW, 512, 512, 512)

# Stick buttons (bitmask in StickSample.buttons).
BUTTON_SWITCH = 1 << 0  # advance the active joint
BUTTON_MARK = 1 << 1  # experimenter/subject event mark

# Present Speed / Present Load bit layout (AX-12 control table addr 38, 40): bits 0-9 are
# the magnitude, bit 10 set = clockwise. Conversions to physical units live in ax12.py.
MAGNITUDE_MASK = 0x3FF
CW_BIT = 0x400

# Motion direction codes used by features and the trial table.
DIRECTION_NONE, DIRECTION_CCW, DIRECTION_CW = 0, 1, 2


@dataclass(frozen=True, slots=True)
class StickSample:
    """One operator input sample: x, y in [-1, 1] (x drives the active joint, +x = CCW).

    ``ok`` is False when the device is lost or its data is stale; the controller then
    commands zero velocity on that tick. ``detail`` says why (shown and recorded).
    """

    x: float = 0.0
    y: float = 0.0
    buttons: int = 0
    time_s: float = 0.0
    ok: bool = True
    detail: str = ""


@dataclass(frozen=True, slots=True)
class JointCommand:
    """What the controller asks of the arm this tick."""

    active_joint: int
    velocity_rad_s: float  # signed, for the active joint only
    switched: bool = False  # the active joint changed on this tick


@dataclass(frozen=True, slots=True)
class ServoReadings:
    """What the four emulated AX-12s report this tick, in raw register units.

    position: Present Position 0-1023 (300 deg, 512 = centre)
    speed:    Present Speed 0-2047 (bits 0-9 magnitude ~0.111 rpm/unit, bit 10 = CW)
    load:     Present Load 0-2047 (bits 0-9 magnitude ~0.1 % of max torque, bit 10 = CW)
    voltage:  Present Voltage, 0.1 V units
    temperature: Present Temperature, deg C
    moving:   Moving flag
    goal:     Goal Position the servo is actually holding (after clamping)

    Ground truth from physics, never shown to a (simulated) subject:
    contact:  any arm link touches the box; None when unknown (a real arm)
    torque_nm: motor torque applied, N*m, signed CCW positive; NaN when not measured
    """

    position: tuple[int, ...]
    speed: tuple[int, ...]
    load: tuple[int, ...]
    voltage: tuple[int, ...]
    temperature: tuple[int, ...]
    moving: tuple[bool, ...]
    goal: tuple[int, ...]
    contact: bool | None
    torque_nm: tuple[float, ...]

    def load_magnitude(self, joint: int = SHOULDER) -> int:
        """Present Load magnitude (bits 0-9), 0-1023."""
        return self.load[joint] & MAGNITUDE_MASK


@dataclass(frozen=True, slots=True)
class Prediction:
    """The learner's output for this tick (see learner.py for the update order).

    value: p_t = w.x_t of the primary GVF (learner.joint's load, the shoulder's by default) on
        the configured scale.
    cumulant: tau_t, the signal being predicted (shoulder load magnitude, 0-1023).
    feature_index: the active one-hot index of x_t (bias excluded); -1 when no learner.
    per_joint: one prediction per joint when a GVF set is on, else empty.
    joint: the index (in ``JOINTS``) of the joint whose load ``value`` predicts.
    """

    value: float = 0.0
    cumulant: float = 0.0
    feature_index: int = -1
    feature_bin: int = -1
    feature_direction: int = DIRECTION_NONE
    learning: bool = False
    per_joint: tuple[float, ...] = ()
    joint: int = SHOULDER


@dataclass(frozen=True, slots=True)
class Cue:
    """Tactor intensities 0-1, one per tactor in ``TACTORS`` order."""

    intensity: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    @property
    def any_on(self) -> bool:
        return any(i > 0.0 for i in self.intensity)


NO_CUE = Cue()
