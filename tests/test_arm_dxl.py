"""DynamixelXRM (``--arm dxl:PORT``) against the bus emulator on a pty: connect and refuse,
the per-tick exchange, the safe range, and every safety path (silent servo, overload,
reported errors, torque off on close, after an interrupted exchange, in a trial)."""

from __future__ import annotations

import math
import time

import pytest
from bus_helpers import ServedBus, patient

from xrm_teleop.ax12 import (
    CCW_ANGLE_LIMIT,
    CW_ANGLE_LIMIT,
    CW_MARGIN,
    CW_SLOPE,
    GOAL_POSITION,
    MIN_VOLTAGE,
    STATUS_RETURN_LEVEL,
    TORQUE_LIMIT,
    le16,
    word,
)
from xrm_teleop.devices.arm import ArmFault, arm_spec, is_real_arm
from xrm_teleop.devices.arm.check import RangeCapture, capture_ranges, check_arm
from xrm_teleop.devices.arm.config import DxlArmConfig, JointServo
from xrm_teleop.devices.arm.timing import estimate_tick_ms
from xrm_teleop.devices.arm.xrm import DynamixelXRM
from xrm_teleop.devices.emulators.dynamixel import AxBusConfig
from xrm_teleop.devices.spec import DeviceSpec
from xrm_teleop.errors import ConfigError, DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.signals import JointCommand
from xrm_teleop.sim.controller import Controller
from xrm_teleop.sim.loop import RealTimeClock, Rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput
from xrm_teleop.sim.servo import ServoConfig


@pytest.fixture
def bus():
    with ServedBus() as b:
        yield b


def open_arm(bus: ServedBus, events: EventLog | None = None, **config) -> DynamixelXRM:
    return DynamixelXRM(patient(bus.port, **config), events or EventLog())


def drive(arm: DynamixelXRM, velocity: float, seconds: float, joint: int = 0):
    """Step the arm in real time with a constant command; the last readings."""
    readings = None
    for _ in range(int(round(seconds / arm.period_s))):
        t0 = time.perf_counter()
        readings = arm.step(JointCommand(joint, velocity))
        time.sleep(max(0.0, arm.period_s - (time.perf_counter() - t0)))
    return readings


def kinds(events: EventLog, kind: str) -> list:
    return [e for e in events.events if e.kind == kind]


# ---- connect -------------------------------------------------------------------------------------
def test_connect_configures_every_servo_and_leaves_torque_off(bus):
    events = EventLog()
    arm = open_arm(bus, events, torque_limit=800, compliance_margin=2, compliance_slope=64,
                   distal_compliance_slope=16)
    try:
        assert bus.torque() == [0, 0, 0, 0]
        for servo in bus.emu.bus:
            assert word(servo.table, TORQUE_LIMIT) == 800
            slope = 64 if servo.joint == 0 else 16  # the shoulder's, then the distal joints'
            assert bytes(servo.table[CW_MARGIN : CW_SLOPE + 2]) == bytes((2, 2, slope, slope))
            assert word(servo.table, GOAL_POSITION) == bus.emu.readings.position[servo.joint]
        assert [s.model for s in arm.servos] == ["AX-12A"] * 4
        assert "4 servos (AX-12A)" in kinds(events, "device_status")[0].message
    finally:
        arm.close()


def test_a_model_mismatch_is_refused_naming_the_joint():
    with ServedBus(AxBusConfig(model="AX-18A")) as bus:
        wrist = JointServo(id=3, model="AX-18A")
        with pytest.raises(DeviceError) as err:
            DynamixelXRM(patient(bus.port, wrist=wrist), EventLog())
        text = str(err.value)
        assert "shoulder servo (ID 1) is model number 18 (AX-18A) but the rig file says AX-12A" in (
            text
        )
        assert "wrist" not in text.split("refused:")[1].split(".")[0]  # the AX-18A wrist is fine
        assert "calibrate --arm dxl:PORT --check" in text
        assert bus.torque() == [0, 0, 0, 0]
        # the port was given back: the right rig file connects
        all18 = {j: JointServo(id=i, model="AX-18A") for i, j in enumerate(
            ("shoulder", "elbow", "wrist", "hand"), start=1)}  # fmt: skip
        DynamixelXRM(patient(bus.port, **all18), EventLog()).close()


def test_silent_ids_wheel_mode_and_status_level_0_are_refused(bus):
    with pytest.raises(DeviceError, match=r"wrist servo \(ID 9\) does not answer"):
        open_arm(bus, wrist=JointServo(id=9))
    bus.emu.servo(2).table[CW_ANGLE_LIMIT : CCW_ANGLE_LIMIT + 2] = bytes(4)
    bus.emu.servo(4).table[STATUS_RETURN_LEVEL] = 0
    with pytest.raises(DeviceError) as err:
        open_arm(bus)
    assert "elbow servo (ID 2) is in wheel mode" in str(err.value)
    assert "hand servo (ID 4)" in str(err.value)  # SRL 0 answers no READ


def test_the_port_must_be_named():
    with pytest.raises(ConfigError, match="needs a port"):
        DynamixelXRM(DxlArmConfig(), EventLog())
    assert arm_spec("dxl:/dev/ttyUSB0") == DeviceSpec("dxl", "/dev/ttyUSB0")
    assert arm_spec(None) == DeviceSpec("sim")
    assert is_real_arm("DXL:/dev/pts/3") and not is_real_arm("SIM")
    with pytest.raises(ConfigError, match="unknown kind 'real'.*known: sim, dxl:PORT"):
        arm_spec("real")
    with pytest.raises(ConfigError, match="'sim' takes no target"):
        arm_spec("sim:/dev/ttyUSB0")


def test_a_start_pose_outside_the_safe_range_is_refused(bus):
    with pytest.raises(ConfigError, match=r"\[arm\] shoulder.safe_range"):
        open_arm(bus, shoulder=JointServo(id=1, safe_range=(600, 700)))


# ---- the tick ------------------------------------------------------------------------------------
def test_a_tick_writes_goals_and_reads_what_the_servos_report(bus):
    arm = open_arm(bus)
    try:
        arm.reset_pose()
        assert bus.torque() == [1, 1, 1, 1]
        readings = drive(arm, 1.0, 0.5)
        emu = bus.emu
        assert readings.position[0] > 496 + 15  # the shoulder moved CCW
        assert readings.contact is None
        assert all(math.isnan(t) for t in readings.torque_nm)
        assert readings.goal[0] == word(emu.servo(1).table, GOAL_POSITION)
        # what the driver read is what a physics step reported (bus.truth holds every step's)
        assert readings.position[0] in [position for position, _ in bus.truth]
        assert 110 <= readings.voltage[0] <= 121  # 12 V less the sag under load, 0.1 V units
        assert readings.temperature == (25, 25, 25, 25)
        assert arm.q[0] > 0
        # one exchange timed per tick; how long it takes is a benchmark's (make bench, "bus")
        assert len(arm.exchange_s) == 10 and min(arm.exchange_s) > 0
    finally:
        arm.close()
    assert bus.torque() == [0, 0, 0, 0]


def test_goals_stay_in_the_safe_range(bus):
    events = EventLog()
    arm = open_arm(bus, events, shoulder=JointServo(id=1, safe_range=(470, 520)))
    try:
        arm.reset_pose()
        readings = drive(arm, 1.0, 1.0)
        assert readings.goal[0] == 520
        assert word(bus.emu.servo(1).table, GOAL_POSITION) <= 520
        assert bus.emu.readings.position[0] <= 522
        held = [e for e in kinds(events, "warning") if "safe range" in e.message]
        assert len(held) == 1
    finally:
        arm.close()


def test_reset_pose_returns_slowly_to_the_start_pose(bus):
    arm = open_arm(bus)
    try:
        arm.reset_pose()
        drive(arm, -1.0, 0.4)
        assert arm.position[0] < 480
        t0 = time.monotonic()
        arm.reset_pose()
        assert abs(arm.position[0] - 496) <= 7
        assert time.monotonic() - t0 > 0.2  # at reset_speed, not in one jump
    finally:
        arm.close()


# ---- safety --------------------------------------------------------------------------------------
def test_a_servo_that_stops_answering_zeroes_the_command_then_stops_the_arm(bus):
    events = EventLog()
    arm = open_arm(bus, events)
    try:
        arm.reset_pose()
        drive(arm, 1.0, 0.3)
        bus.emu.silence(3)
        missed = arm.step(JointCommand(0, 1.0))  # the wrist misses this read
        assert missed.goal[0] > missed.position[0]  # the shoulder was still being driven
        # the next tick the command is zeroed: the shoulder holds where it was, as on release
        assert arm.step(JointCommand(0, 1.0)).goal[0] == missed.position[0]
        with pytest.raises(ArmFault, match=r"wrist servo \(ID 3\) stopped answering"):
            arm.step(JointCommand(0, 1.0))
        assert bus.torque()[:2] + bus.torque()[3:] == [0, 0, 0]  # the others let go
        lost = kinds(events, "device_lost")
        assert lost and lost[0].data["stopped"] is True and lost[0].data["device"] == "arm"
        assert "did not answer" in kinds(events, "warning")[0].message
        with pytest.raises(ArmFault):  # stays stopped
            arm.step(JointCommand(0, 0.0))
    finally:
        arm.close()


def test_one_corrupted_reply_is_survived(bus):
    events = EventLog()
    arm = open_arm(bus, events)
    try:
        arm.reset_pose()
        bus.emu.corrupt(1)
        drive(arm, 0.5, 0.3)
        assert not arm.stopped
        assert len(kinds(events, "device_back")) == 1
        assert bus.emu.stats["corrupted"] == 1
    finally:
        arm.close()


def test_slow_replies_inside_the_timeout_still_work(bus):
    arm = open_arm(bus)
    try:
        arm.reset_pose()
        bus.emu.faults.slow_s[2] = 0.006
        arm.exchange_s.clear()
        drive(arm, 0.5, 0.3)
        assert not arm.stopped
        assert min(arm.exchange_s) >= 0.006
    finally:
        arm.close()


def test_overload_is_reported_by_name_and_stops_the_arm():
    with ServedBus(servo_config=ServoConfig(overload_after_s=0.3)) as bus:
        events = EventLog()
        arm = open_arm(bus, events)
        try:
            arm.reset_pose()
            with pytest.raises(ArmFault, match=r"shoulder servo \(ID 1\) reports overload"):
                drive(arm, -1.0, 8.0)  # into the wall and on (stops at the fault, ~1.5 s)
            error = kinds(events, "device_error")[0]
            assert error.data["errors"] == ["overload"] and error.data["stopped"] is True
            # it was the wall: the shoulder is past first contact (Present Position 387); once its
            # torque is off the folded distal joints may spring it just clear, so not `contact`
            assert bus.emu.readings.position[0] < 395
            assert bus.torque() == [0, 0, 0, 0]
        finally:
            arm.close()


def test_a_voltage_error_is_reported_by_name_and_does_not_stop(bus):
    events = EventLog()
    arm = open_arm(bus, events)
    try:
        arm.reset_pose()
        bus.emu.servo(4).table[MIN_VOLTAGE] = 130  # 12 V is now too low for it
        drive(arm, 0.0, 0.2)
        (error,) = kinds(events, "device_error")
        assert error.message == "hand servo (ID 4) reports input voltage"
        assert not arm.stopped and bus.torque() == [1, 1, 1, 1]
        bus.emu.servo(4).table[MIN_VOLTAGE] = 60
        drive(arm, 0.0, 0.2)
        assert "input voltage cleared" in kinds(events, "device_back")[-1].message
    finally:
        arm.close()


def test_close_turns_torque_off_even_after_an_interrupted_exchange(bus):
    arm = open_arm(bus)
    arm.reset_pose()
    arm.bus.port.is_using = True  # as Ctrl-C inside an SDK call leaves it
    arm.close()
    assert bus.torque() == [0, 0, 0, 0]
    arm.close()  # idempotent
    with pytest.raises(DeviceError):
        arm.step(JointCommand(0, 0.0))


def test_a_trial_on_the_real_arm_keeps_its_rows_when_the_arm_stops(tmp_path):
    from xrm_teleop.experiment.recording import TrialRecorder
    from xrm_teleop.trial_file import read_trial_table

    with ServedBus(servo_config=ServoConfig(overload_after_s=0.3)) as bus:
        events = EventLog()
        arm = open_arm(bus, events)
        try:
            script = ScriptedInput(lambda t: (-1.0, 0.0))
            rig = Rig(input=script, controller=Controller(), arm=arm, events=events)
            rig.recorder = TrialRecorder(
                tmp_path / "01-training", {"task": "training"}, rerun=False
            )
            rig.reset_pose()
            with pytest.raises(ArmFault):
                run_trial(rig, 200, RealTimeClock())
            columns, meta = read_trial_table(tmp_path / "01-training.parquet")
            assert meta["complete"] is False
            assert 10 < len(columns["tick"]) < 200
            assert all(c is None for c in columns["contact"])
            assert bus.torque() == [0, 0, 0, 0]
            assert kinds(events, "task_end")[0].data["complete"] is False
        finally:
            arm.close()


# ---- the dry run, the range capture, the timing model --------------------------------------------
def test_check_prints_every_register_and_touches_nothing(bus):
    before = [bytes(s.table[:36]) for s in bus.emu.bus]
    report = check_arm(patient(bus.port), rounds=5)
    assert report.ok, report.problems
    text = report.text()
    for name in ("Model Number", "Torque Enable", "Present Load", "Punch"):
        assert name in text
    assert "bus exchange per tick" in text and len(report.tick_ms) == 5
    assert "Return Delay Time 500 us" in text  # the factory delay is worth a note
    assert [bytes(s.table[:36]) for s in bus.emu.bus] == before


def test_check_names_what_is_wrong():
    with ServedBus(AxBusConfig(model="AX-18A", ids=(1, 2, 3, 5))) as bus:
        report = check_arm(patient(bus.port), rounds=1)
        assert not report.ok
        text = report.text()
        assert "shoulder servo (ID 1) is model number 18 (AX-18A)" in text
        assert "hand servo (ID 4) does not answer" in text


class ScriptedBus:
    """Positions from a script, for the range capture's arithmetic."""

    def __init__(self, frames):
        self.frames = iter(frames)
        self.current = None
        self.torque_offs = 0
        self.reads = 0

    def torque_off_all(self):
        self.torque_offs += 1
        return 0

    def read(self, ident, address, length):
        from xrm_teleop.devices.arm.bus import Reply

        if ident == 1:
            self.current = next(self.frames, self.current)
        self.reads += 1
        return Reply(True, le16(self.current[ident - 1]))

    def close(self):
        pass


def test_capture_ranges_keeps_the_extremes_inside_a_margin():
    frames = [(496, 512, 512, 512), (300, 600, 512, 400), (700, 450, 512, 650)]
    fake = ScriptedBus(frames)
    capture = capture_ranges(DxlArmConfig(port="x"), 0.2, bus=fake, period_s=0.01)
    assert fake.torque_offs >= 3  # off first (twice) and at the end
    assert capture.low == [300, 450, 512, 400] and capture.high == [700, 600, 512, 650]
    assert capture.safe_ranges()[0] == (310, 690)
    toml = capture.toml()
    assert "[arm.shoulder]\nsafe_range = [310, 690]" in toml
    assert "# wrist: moved less than" in toml
    assert RangeCapture([0], [5], 1, 10).safe_ranges() == [(10, -5)]


def test_the_timing_model_says_why_the_latency_timer_matters():
    fixed = estimate_tick_ms(latency_timer_ms=1.0)
    default = estimate_tick_ms(latency_timer_ms=16.0)
    assert 8 < fixed.total_ms < 15 and fixed.fits(0.05)
    assert default.total_ms > 50 and not default.fits(0.05, share=1.0)
    assert estimate_tick_ms(return_delay_us=0).total_ms == pytest.approx(fixed.total_ms - 2.0)


def test_a_joint_switched_away_from_holds_where_it_is(bus):
    arm = open_arm(bus)
    try:
        arm.reset_pose()
        moving = drive(arm, 1.0, 0.3)
        assert moving.goal[0] > moving.position[0]  # the goal leads the shoulder
        held = arm.step(JointCommand(1, 0.0, switched=True))
        assert held.goal[0] == moving.position[0]  # not left to run to the lead at full speed
    finally:
        arm.close()
