"""The simulated XRM and its emulated AX-12s: geometry, load calibration, thresholds."""

import math

import numpy as np
import pytest

from xrm_teleop.signals import JointCommand
from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.loop import make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script
from xrm_teleop.sim.servo import (
    CW_BIT,
    ServoBank,
    ServoConfig,
    compliance_slope_units,
    decode_signed,
    load_to_fraction,
    position_to_rad,
    rad_to_position,
    speed_to_rad_s,
    torque_to_load,
)


@pytest.fixture(scope="module")
def arm():
    a = Arm()
    yield a
    a.close()


def _run(arm, script, ticks, seed=0, servo_config=None):
    rig = make_rig(ScriptedInput(script), arm=arm, servo_config=servo_config, seed=seed)
    rig.reset_pose()
    out = run_trial(rig, ticks)
    assert out.complete
    return rig.recorder.columns()


def test_encodings_round_trip():
    assert rad_to_position(0.0) == 512
    assert rad_to_position(position_to_rad(1023)) == 1023
    assert abs(position_to_rad(512 + 1023) - math.radians(300)) < 1e-9
    assert torque_to_load(-0.75, 1.5) == 512 | CW_BIT  # 50 % CW
    assert torque_to_load(0.75, 1.5) == 512
    assert decode_signed(512 | CW_BIT) == -512
    assert load_to_fraction(1023 | CW_BIT) == -1.0
    assert torque_to_load(3.0, 1.5) == 1023  # saturates at the 10-bit magnitude
    assert speed_to_rad_s(1024 + 100) < 0 < speed_to_rad_s(100)
    # the e-manual's ranges, each acting as its representative value (25 acts as 16)
    values = (0, 3, 4, 7, 8, 15, 16, 25, 31, 32, 63, 64, 127, 128, 254)
    assert [compliance_slope_units(v) for v in values] == [
        2, 2, 4, 4, 8, 8, 16, 16, 16, 32, 32, 64, 64, 128, 128
    ]  # fmt: skip


@pytest.mark.parametrize(
    "direction, contact_bin, free_bins", [(+1, 18, range(16, 18)), (-1, 12, range(13, 16))]
)
def test_slow_sweep_reproduces_the_papers_bins(arm, direction, contact_bin, free_bins):
    """Free travel spans bins 13-17; wall contact begins in bins 12 and 18."""
    cols = _run(arm, lambda t: (0.15 * direction, 0.0), 200)
    bins = cols["shoulder_position"] // 32
    contact = cols["contact"]
    assert contact.any(), "the sweep never reached a wall"
    first = int(np.argmax(contact))
    assert bins[first] == contact_bin
    free_visited = set(bins[:first].tolist())
    assert set(free_bins) <= free_visited
    assert not contact[:first].any()
    assert cols["shoulder_position"][0] == 496  # centred start pose


@pytest.mark.parametrize("torque_nm", [0.3, 0.75, 1.2, -0.9])
def test_static_load_calibration(arm, torque_nm):
    """A known static external torque reads back as tau / tau_max * 1023 within 5 %."""
    cfg = ServoConfig(gear_friction_nm=0.0, load_noise_sd=0.0)
    servos = ServoBank(cfg)
    arm.set_gear_friction(0.0)
    q = arm.reset()
    servos.hold(q)
    # elbow pose not near the wall so no contact interferes
    for _ in range(60):  # 3 s to settle
        st = arm.step(servos, disturbance_nm=(torque_nm, 0.0, 0.0, 0.0))
    r = servos.read(list(st.q), list(st.qd), list(st.torque_nm), 0.05, st.contact)
    assert not st.contact
    expected = abs(torque_nm) / 1.5 * 1023
    assert abs(r.load_magnitude(0) - expected) <= 0.05 * expected
    # the motor resists the disturbance: CW drive against a CCW push and vice versa
    assert bool(r.load[0] & CW_BIT) == (torque_nm > 0)
    arm.set_gear_friction(ServoConfig().gear_friction_nm)


def test_free_motion_stays_below_reactive_threshold_and_pushing_exceeds_training(arm):
    cols = _run(arm, sweep_script(4.0), 1200, seed=1)  # full stick, wall to wall, 60 s
    load = cols["shoulder_load_magnitude"]
    contact = cols["contact"]
    free = ~contact
    assert free.sum() > 300
    assert contact.sum() > 300
    assert (load[free] > 420).mean() < 0.01
    assert (load[contact] > 650).any()
    assert np.median(load[free]) < 150


def test_wall_push_saturates_within_half_a_second_and_flexes_distal_joints(arm):
    cols = _run(arm, lambda t: (1.0, 0.0), 80)
    contact = cols["contact"]
    onset = int(np.argmax(contact))
    load = cols["shoulder_load_magnitude"]
    assert load[onset : onset + 10].max() > 900  # 10 ticks = 0.5 s
    elbow_flex = abs(int(cols["elbow_position"][-1]) - 512)
    assert elbow_flex >= 5, "pushing should back-drive the elbow"


def test_released_stick_holds_position(arm):
    cols = _run(arm, lambda t: (0.6 if t < 0.5 else 0.0, 0.0), 60)
    pos = cols["shoulder_position"]
    after = pos[15:]
    assert pos[10] > 496
    assert after.max() - after.min() <= 2
    # with the stick released the servo is not straining
    assert cols["shoulder_load_magnitude"][-10:].max() < 100


def test_same_seed_same_input_is_bit_identical():
    def once(seed):
        arm = Arm()
        try:
            return _run(arm, sweep_script(3.0), 300, seed=seed)
        finally:
            arm.close()

    a, b, c = once(7), once(7), once(8)
    for name in a:
        if a[name].dtype == object:
            continue
        assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f"), name
    assert not np.array_equal(a["shoulder_load"], c["shoulder_load"])  # the noise is seeded


def test_goal_never_leads_far_and_speed_is_capped():
    servos = ServoBank(ServoConfig())
    q = (0.0, 0.0, 0.0, 0.0)
    servos.hold(q)
    for _ in range(100):
        servos.apply(JointCommand(0, 50.0), q, 0.05, 0.3)
    assert servos.goal_rad[0] == pytest.approx(0.3)
    servos.hold(q)
    servos.apply(JointCommand(0, 50.0), q, 0.05, 10.0)
    assert servos.goal_rad[0] == pytest.approx(59 * 2 * math.pi / 60 * 0.05)


def test_arm_config_validation_names_the_field():
    from xrm_teleop.config import from_mapping
    from xrm_teleop.errors import ConfigError

    with pytest.raises(ConfigError, match="substeps"):
        from_mapping(ArmConfig, {"substeps": 0})
    with pytest.raises(ConfigError, match="period_s"):
        from_mapping(ArmConfig, {"period_s": "fast"})
    with pytest.raises(ConfigError, match="torque_limt"):
        from_mapping(ServoConfig, {"torque_limt": 5})


def test_snapshot_renders_the_arm_in_its_box(tmp_path):
    import matplotlib.image

    from xrm_teleop.sim.wall_sweep import snapshot

    img = matplotlib.image.imread(snapshot(tmp_path / "snap.png"))
    assert img.shape[0] > 100
    assert img.shape[1] > 300
    # not a blank canvas: the box (wood), the servos (dark) and the fingertip pad (red) are drawn
    rgb = img[..., :3]
    assert (rgb.max(axis=2) < 0.25).mean() > 0.001  # dark servo bodies
    assert ((rgb[..., 0] > 0.6) & (rgb[..., 2] < 0.4)).mean() > 0.01  # wood/red


def test_moving_speed_and_compliance_registers_per_joint(arm):
    from xrm_teleop.sim.servo import RAD_S_PER_SPEED_UNIT

    servos = ServoBank(ServoConfig())
    q = (0.0, 0.0, 0.0, 0.0)
    servos.hold(q)
    servos.set_moving_speed(0, 100)  # ~11.1 rpm
    servos.apply(JointCommand(0, 5.0), q, 0.05, 10.0)
    assert servos.goal_rad[0] == pytest.approx(100 * RAD_S_PER_SPEED_UNIT * 0.05)
    servos.set_moving_speed(0, 0)  # 0 = the motor's own maximum
    servos.hold(q)
    servos.apply(JointCommand(0, 50.0), q, 0.05, 10.0)
    assert servos.goal_rad[0] == pytest.approx(59 * 2 * math.pi / 60 * 0.05)
    # defaults: the shoulder at the factory slope 32, the held distal servos at 128
    assert servos.compliance == [(1, 32), (1, 128), (1, 128), (1, 128)]
    servos.hold((0.0, 0.0, 0.0, 0.0))
    servos.hold([0.02] * 4)  # registers through the bank's writes: the law keeps its inputs
    states = [(0.0, 0.0)] * 4
    tau = servos.control_torques(states)
    assert tau[0] > 3.5 * tau[2] > 0
    # a steeper slope on the elbow only: the same small error gives more torque there
    servos.set_compliance(1, slope=8)
    tau = servos.control_torques(states)
    assert tau[1] > 3.5 * tau[0] > 0
    assert tau[3] == pytest.approx(tau[2])
    servos.set_compliance(2, margin=20)  # error inside the margin: no output
    assert servos.control_torques(states)[2] == 0.0
