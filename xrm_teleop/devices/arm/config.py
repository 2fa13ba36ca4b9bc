"""The rig file's ``[arm]`` table: the real XRM's bus, servos and safety settings.

A rig file holds only what differs from these defaults, e.g.::

    [arm]
    port = "/dev/serial/by-id/usb-FTDI_..."   # --arm dxl:PORT wins over this
    baud = 1000000
    torque_limit = 1023

    [arm.shoulder]
    id = 1
    model = "AX-12A"
    safe_range = [250, 750]                    # Goal Position is clamped to this

Safe ranges are the joints' own travel limits (cables, the arm hitting itself), not the box
walls: pushing into a wall is part of the task, and the goal must be able to lead the arm into
it. ``xrm-teleop calibrate --arm dxl:PORT`` measures them with the torque off
(docs/xrm-first-contact.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from xrm_teleop.ax12 import (
    ERROR_NAMES,
    MODEL_NUMBERS,
)
from xrm_teleop.config import check, check_limits
from xrm_teleop.signals import JOINTS

# Rates an AX servo runs at (2,000,000 / (n + 1), within ~1 %) that dynamixel-sdk's
# PortHandler.setBaudRate also accepts (its fixed list, port_handler.getCFlagBaud).
SDK_BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 500000, 1000000)


@dataclass
class JointServo:
    """One joint's servo: its bus ID, its model and the Goal Position range it may be sent."""

    id: int = 1
    model: str = "AX-12A"
    # raw Goal Position units; default +-90 deg about the centre, inside the 0-1023 travel
    safe_range: tuple[int, int] = (200, 824)

    def validate(self) -> None:
        check(0 <= self.id <= 252, "id", f"{self.id} is not a servo ID (0-252)")
        check(
            self.model in MODEL_NUMBERS,
            "model",
            f"{self.model!r} is not one of {', '.join(MODEL_NUMBERS)}",
        )
        lo, hi = self.safe_range
        check(
            0 <= lo < hi <= 1023,
            "safe_range",
            f"[{lo}, {hi}] must be two raw positions 0-1023, low first",
        )


def _joint(ident: int) -> JointServo:
    return JointServo(id=ident)


@dataclass
class DxlArmConfig:
    """The real XRM on a Dynamixel Protocol 1.0 bus (rig table ``[arm]``)."""

    port: str = ""  # a device path or pty (or a pyserial URL: devices/arm/bus.py)
    baud: int = 1_000_000
    shoulder: JointServo = field(default_factory=lambda: _joint(1))
    elbow: JointServo = field(default_factory=lambda: _joint(2))
    wrist: JointServo = field(default_factory=lambda: _joint(3))
    hand: JointServo = field(default_factory=lambda: _joint(4))
    # 1023 = the servo's whole torque, as in the simulation: the paper's thresholds (650 /
    # 420) are in Present Load units up to 1023; a lower limit caps the load they are read on.
    torque_limit: int = 1023
    compliance_margin: int = 1  # AX factory value, as in the simulation
    compliance_slope: int = 32  # the shoulder's, the AX factory value
    # The elbow, wrist and hand at the most compliant step, as the simulation has them
    # (docs/xrm-flex.md): they yield at the wall, so the shoulder travels on into bins 11/19.
    distal_compliance_slope: int = 128
    # Moving Speed units (~0.111 rpm each) the arm is never sent faster than; 300 is ~3.5 rad/s,
    # 3.5x the controller's full stick (1 rad/s).
    max_speed: int = 300
    reset_speed: int = 60  # Moving Speed while returning to the start pose (~0.7 rad/s)
    reset_timeout_s: float = 6.0
    # Present Position per joint the arm returns to before each task; none = the XRM's start
    # pose (signals.START_POSE_RAW, the shoulder on the box centre line), as the simulation's.
    start_pose: tuple[int, int, int, int] | None = None
    # The host's USB-serial latency timer (ms), for a port whose timer Linux does not report
    # (/sys/bus/usb-serial/devices/ttyUSBn/latency_timer is read when it exists). dynamixel-sdk
    # waits 2 x this + 2 ms (+ the packet's wire time) for each reply; 16 is the FTDI default.
    latency_timer_ms: float = 16.0
    slow_every_ticks: int = 20  # voltage and temperature are read every this many ticks
    lost_after_ticks: int = 3  # a servo silent this many ticks in a row is lost: torque off
    # Status errors that stop the arm (torque off, task incomplete); the others are reported.
    # The servo's own default Shutdown (36) stops it on overheating and overload too.
    stop_on: tuple[str, ...] = ("overload", "overheating")

    def validate(self) -> None:
        check(
            self.baud in SDK_BAUD_RATES,
            "baud",
            f"{self.baud} is not a rate both an AX servo and dynamixel-sdk can use "
            f"({', '.join(map(str, SDK_BAUD_RATES))})",
        )
        ids = [j.id for j in self.joints]
        check(len(set(ids)) == len(ids), "shoulder/elbow/wrist/hand.id", f"IDs repeat: {ids}")
        check(0 <= self.torque_limit <= 1023, "torque_limit", "must be 0-1023")
        check(0 <= self.compliance_margin <= 255, "compliance_margin", "must be 0-255")
        check(1 <= self.compliance_slope <= 254, "compliance_slope", "must be 1-254")
        check(1 <= self.distal_compliance_slope <= 254, "distal_compliance_slope",
              "must be 1-254")
        check(1 <= self.max_speed <= 1023, "max_speed", "must be 1-1023 Moving Speed units")
        check(1 <= self.reset_speed <= 1023, "reset_speed", "must be 1-1023 Moving Speed units")
        check(self.reset_timeout_s > 0, "reset_timeout_s", "must be > 0")
        check(
            self.start_pose is None or all(0 <= v <= 1023 for v in self.start_pose),
            "start_pose",
            "raw positions 0-1023",
        )
        check(0 < self.latency_timer_ms <= 255, "latency_timer_ms", "must be 1-255 ms")
        check(self.slow_every_ticks >= 1, "slow_every_ticks", "must be >= 1")
        check(self.lost_after_ticks >= 1, "lost_after_ticks", "must be >= 1")
        unknown = sorted(set(self.stop_on) - set(ERROR_NAMES.values()))
        check(
            not unknown,
            "stop_on",
            f"{unknown} are not status errors ({', '.join(ERROR_NAMES.values())})",
        )
        if self.start_pose is not None:
            check_start_pose(self, self.start_pose)
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)

    @property
    def joints(self) -> tuple[JointServo, JointServo, JointServo, JointServo]:
        """The joints' servos in ``signals.JOINTS`` order."""
        return (self.shoulder, self.elbow, self.wrist, self.hand)


def check_start_pose(config: DxlArmConfig, pose: tuple[int, ...]) -> None:
    """ConfigError unless every joint's safe range holds its start pose."""
    for name, joint, value in zip(JOINTS, config.joints, pose):
        lo, hi = joint.safe_range
        check(
            lo <= value <= hi,
            f"{name}.safe_range",
            f"[{lo}, {hi}] does not hold the start pose {value} (start_pose)",
        )


def servo_label(joint: int, ident: int) -> str:
    """How messages name a servo: joint ``joint`` (``signals.JOINTS`` order) with its ID."""
    return f"{JOINTS[joint]} servo (ID {ident})"
