"""The simulated subject: human parameters, perception limits, closed-loop behaviour.

Profiles and generated subjects: ``test_subject_profile.py``.
"""

import copy
import dataclasses
import gc
import math
import types

import numpy as np
import pytest

from xrm_teleop.assets import SUBJECTS_DIR
from xrm_teleop.devices.tactors import MultiRenderer
from xrm_teleop.errors import ConfigError
from xrm_teleop.paper import BLIND_TASKS
from xrm_teleop.signals import Cue, ServoReadings, StickSample
from xrm_teleop.sim.arm import SHOULDER_CENTRE_RAW, Arm
from xrm_teleop.sim.loop import Rig, make_rig, run_trial
from xrm_teleop.sim.servo import ServoBank, position_to_rad
from xrm_teleop.sim.stages import InputSource, NullRenderer, TactorRenderer
from xrm_teleop.sim.xrm import SimulatedXRM
from xrm_teleop.subject.operator import SimulatedSubject, Thumb
from xrm_teleop.subject.profile import OperatorParams, SubjectProfile, load_profile
from xrm_teleop.subject.senses import PerceptionError, Vision, shoulder_view

PROFILES = [SUBJECTS_DIR / f"sim-0{i}" for i in range(1, 6)]
DT = 0.05
CENTRE = SHOULDER_CENTRE_RAW
LEFT_WALL_RAW, RIGHT_WALL_RAW = 594, 398  # fingertip touches a side wall about here
# The arm's speed per unit stick at the approach deflection 0.6: the controller's dead zone
# (0.1) rescales the stick, and full stick is 1 rad/s.
TRUE_GAIN_RAD_S = (0.6 - 0.1) / 0.9 / 0.6


def buzz(on: bool) -> Cue:
    return Cue((1.0 if on else 0.0, 0.0, 0.0, 0.0))


class LoadThreshold:
    """Test policy: the shoulder tactor is on while the shoulder load exceeds a threshold."""

    def __init__(self, threshold: int) -> None:
        self.threshold = threshold

    def step(self, readings, pred, command) -> Cue:
        return buzz((readings.load[0] & 0x3FF) > self.threshold)


class NearWall:
    """Test policy standing in for an early prediction: on within ``units`` of a wall while
    moving towards it (some 100-300 ms before contact at approach speeds)."""

    def __init__(self, units: int = 25) -> None:
        self.units = units

    def step(self, readings, pred, command) -> Cue:
        pos, v = readings.position[0], command.velocity_rad_s
        on = (v > 0 and pos >= LEFT_WALL_RAW - self.units) or (
            v < 0 and pos <= RIGHT_WALL_RAW + self.units
        )
        return buzz(on)


def closed_loop(subject, task, seconds, policy=None, seed=0):
    """Run one task with the subject's skin among the rig's renderers; return rig, columns."""
    stages = {"tactors": MultiRenderer([NullRenderer(), subject.skin])}
    if policy is not None:
        stages["policy"] = policy
    rig = make_rig(subject, seed=seed, **stages)
    view = None if task in BLIND_TASKS else shoulder_view(rig.arm)
    subject.begin_task(task, f"{task} instructions", view)
    run_trial(rig, int(round(seconds / DT)))
    return rig, rig.recorder.columns()


def onset_ticks(cols) -> np.ndarray:
    on = cols["tactor_shoulder"] > 0
    return np.flatnonzero(on & ~np.concatenate(([False], on[:-1])))


@pytest.fixture(scope="module")
def trained_once():
    """A sim-03 subject after 30 s of training (with vision and the load > 650 tactor)."""
    subject = SimulatedSubject(load_profile(PROFILES[2]), seed=3)
    rig, cols = closed_loop(subject, "training", 30.0, LoadThreshold(650))
    return subject, rig, cols, list(subject.turns)


@pytest.fixture
def trained(trained_once):
    """That trained subject, copied for each test: the tests drive it through more tasks and
    change its settings, and none may see what another did (any order, any subset)."""
    subject, rig, cols, turns = trained_once
    return copy.deepcopy(subject), rig, cols, list(turns)


# ---- human parameters ----------------------------------------------------------------------
@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.name)
def test_reaction_times_have_documented_median_and_right_skew(path):
    profile = load_profile(path)
    subject = SimulatedSubject(profile, seed=11)
    rts = np.array([subject.sample_reaction_time() for _ in range(4000)])
    lo, hi = profile.operator.rt_median_range_s
    assert lo <= np.median(rts) <= hi
    assert rts.mean() > np.median(rts) + 0.01  # skewed: a slow tail
    assert rts.min() >= profile.operator.rt_min_s


def test_motor_noise_grows_with_the_command_and_is_smooth():
    params = OperatorParams(motor_cv=0.06, direction_bias=0.0)
    sds, lag1 = [], []
    for target in (0.0, 0.2, 0.5, 0.9):
        thumb = Thumb(params, np.random.default_rng(5), DT)
        xs = np.array([thumb.step(target) for _ in range(3000)])[100:]  # settled
        sds.append(xs.std())
        if target:
            d = xs - xs.mean()
            lag1.append(float(np.dot(d[1:], d[:-1]) / np.dot(d, d)))
            assert xs.std() / target == pytest.approx(params.motor_cv, rel=0.3)
    assert sds[0] == 0.0  # no command, no noise
    assert sds[1] < sds[2] < sds[3]
    assert min(lag1) > 0.6  # a thumb wanders, it does not jitter at 20 Hz


def test_direction_bias_is_unnoticed_asymmetry():
    params = OperatorParams(motor_cv=0.0, direction_bias=0.05, thumb_tau_s=0.0)
    thumb = Thumb(params, np.random.default_rng(0), DT)
    assert thumb.step(0.5) == pytest.approx(0.525)
    assert thumb.step(-0.5) == pytest.approx(-0.475)
    assert thumb.intended == -0.5  # its efference copy is the intent, not the output


# ---- perception is limited by the interface -------------------------------------------------
FORBIDDEN = (Arm, ServoBank, ServoReadings, SimulatedXRM, Rig)


def reachable_forbidden(root) -> list:
    """Instances of FORBIDDEN reachable from ``root`` (not through classes or modules)."""
    seen, stack, found = set(), [root], []
    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, FORBIDDEN):
            found.append(obj)
            continue
        if isinstance(obj, (type, types.ModuleType)):
            continue  # the class's code, not the subject's state
        if isinstance(obj, types.FunctionType):
            stack.extend(c.cell_contents for c in obj.__closure__ or () if _filled(c))
            stack.extend(obj.__defaults__ or ())
            continue
        stack.extend(gc.get_referents(obj))
    return found


def _filled(cell) -> bool:
    try:
        _ = cell.cell_contents
    except ValueError:  # an empty cell
        return False
    return True


def test_blind_subject_holds_no_path_to_ground_truth(trained):
    subject = trained[0]
    # the walker does find the arm while the subject can see it (so this test can fail) ...
    assert any(isinstance(o, SimulatedXRM) for o in reachable_forbidden(subject))
    rig, _ = closed_loop(subject, "reactive", 3.0, LoadThreshold(420))
    # ... and nothing of the rig once it is blindfolded, mid-task, with a rig running it
    assert reachable_forbidden(subject) == []
    assert reachable_forbidden(subject.skin) == []
    assert rig.input is subject


def test_looking_in_a_blind_task_raises():
    class Peeker(SimulatedSubject):
        def _decide_blind(self, now_s):
            self.look()  # "just a quick look under the blindfold"
            return super()._decide_blind(now_s)

    peeker = Peeker(OperatorParams(), seed=1)
    peeker.begin_task("no_feedback")
    with pytest.raises(PerceptionError, match="blindfolded"):
        peeker.read(0.0)
    subject = SimulatedSubject(OperatorParams(), seed=1)
    for task in BLIND_TASKS:
        with pytest.raises(PerceptionError):
            subject.begin_task(task, arm_view=lambda: 0.0)
        subject.begin_task(task)
        with pytest.raises(PerceptionError):
            subject.look()
    with pytest.raises(PerceptionError):
        subject.begin_task("training")  # training needs sight of the arm: the runner gives it


def test_skin_feels_cues_only(trained):
    subject = trained[0]
    received = []
    original = subject.skin.render

    def spy(cue):
        received.append(cue)
        original(cue)

    subject.skin.render = spy
    try:
        _, cols = closed_loop(subject, "reactive", 3.0, LoadThreshold(420))
    finally:
        del subject.skin.render
    assert len(received) == len(cols["tick"]) + 1  # one per tick, plus "all off" at the end
    assert all(type(c) is Cue for c in received)
    readings = ServoReadings(*(((0,) * 4,) * 7), contact=True, torque_nm=(0.0,) * 4)
    with pytest.raises(PerceptionError, match="Cue"):
        subject.skin.render(readings)


def test_constructor_takes_no_rig_and_reads_before_a_task_are_not_ok():
    subject = SimulatedSubject(SubjectProfile(), seed=0, period_s=DT)
    sample = subject.read(0.0)
    assert not sample.ok
    assert "begin_task" in sample.detail
    with pytest.raises(ConfigError, match="task"):
        subject.begin_task("juggling")


def test_vision_adds_seeded_noise():
    looks = Vision(lambda: 0.3, 0.035, np.random.default_rng(2))
    xs = np.array([looks.look() for _ in range(2000)])
    assert xs.mean() == pytest.approx(0.3, abs=0.005)
    assert xs.std() == pytest.approx(0.035, rel=0.1)


def test_subject_is_an_input_source_whose_skin_is_a_tactor_renderer():
    subject = SimulatedSubject(SubjectProfile(), seed=0, period_s=DT)
    assert isinstance(subject, InputSource)
    assert isinstance(subject.skin, TactorRenderer)
    assert subject.felt_tactors is subject.skin  # the runner adds it to the rig's renderers
    assert subject.applies_deadzone is False  # the controller's dead zone applies
    subject.close()
    subject.close()  # idempotent
    assert subject.closed


def test_training_sight_is_the_runner_view_and_close_drops_it():
    subject = SimulatedSubject(OperatorParams(vision_noise_sd_rad=0.0), seed=0, period_s=DT)
    subject.begin_task("training", arm_view=lambda: 0.25)
    assert subject.look() == 0.25
    subject.close()
    with pytest.raises(PerceptionError):
        subject.look()


def test_shoulder_view_reads_the_angle_from_the_box_centre_line():
    arm = types.SimpleNamespace(q=(position_to_rad(CENTRE) + 0.2, 0.0, 0.0, 0.0))
    view = shoulder_view(arm)
    assert view() == pytest.approx(0.2)
    arm.q = (position_to_rad(CENTRE), 0.0, 0.0, 0.0)
    assert view() == 0.0  # read when called, not when made


def reactions_to_one_cue(intensity: float) -> list:
    """A blind subject's reactions to one cue rendered on tick 5, 2 s of reads."""
    subject = SimulatedSubject(OperatorParams(), seed=2, period_s=DT)
    subject.begin_task("reactive")
    for k in range(40):  # far longer than any reaction time
        subject.read(k * DT)
        subject.skin.render(Cue((intensity if k == 5 else 0.0, 0.0, 0.0, 0.0)))
    return subject.reactions


def test_skin_feels_onsets_above_the_detection_threshold_at_the_end_of_the_tick():
    assert reactions_to_one_cue(0.05) == []  # below detect_intensity (0.10): not felt
    felt = reactions_to_one_cue(0.5)
    assert len(felt) == 1
    assert felt[0].felt_s == pytest.approx(6 * DT)  # rendered after tick 5's physics


# ---- closed-loop behaviour, one short run per task -------------------------------------------
def test_training_sweeps_wall_to_wall_pushing_until_the_buzz(trained):
    subject, _, cols, turns = trained
    pos, contact = cols["shoulder_position"], cols["contact"]
    assert (contact & (pos >= LEFT_WALL_RAW)).any()
    assert (contact & (pos <= RIGHT_WALL_RAW)).any()
    onsets = onset_ticks(cols)
    sides = np.sign(pos[onsets] - CENTRE)
    # the tactor fired at both walls
    assert (sides > 0).sum() >= 3
    assert (sides < 0).sum() >= 3
    assert len(turns) >= 6
    assert all(t.reason == "cue" for t in turns)  # pushed until the buzz
    assert contact[onsets].all()  # ... which only came while pushing into a wall
    # it paused at the centre, never for more than a second
    still = cols["command_velocity"] == 0.0  # stick inside the controller's dead zone
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(int), [0]))))
    starts, lengths = edges[::2], edges[1::2] - edges[::2]
    pauses = lengths >= 4  # not the tick or two a reversal spends crossing the dead zone
    assert pauses.sum() >= 4
    assert lengths[pauses].max() * DT <= 1.0
    assert np.median(np.abs(pos[starts[pauses] + 2] - CENTRE)) < 25  # within ~7 deg of centre
    # and learned the walls (where it saw the arm pushed in) and the arm's speed per stick
    # (pushed in, the arm's distal joints fold and the shoulder sits up to 0.73 rad out:
    # docs/xrm-flex.md)
    for side in (1, -1):
        assert 0.45 <= subject.wall_belief_rad(side) <= 0.75
    assert subject.gain_belief_rad_s == pytest.approx(TRUE_GAIN_RAD_S, rel=0.15)


def test_reactive_reverses_one_reaction_time_after_the_cue(trained):
    subject = trained[0]
    subject.reactions.clear()
    subject.turns.clear()
    subject.params.feedback_strategy = "cue_only"  # go until the cue: every turn is a reaction
    _, cols = closed_loop(subject, "reactive", 30.0, LoadThreshold(420))
    x, pos = cols["stick_x"], cols["shoulder_position"]
    acted = [r for r in subject.reactions if r.acted]
    assert len(acted) >= 8
    assert all(t.reason == "cue" for t in subject.turns)
    for r in acted:
        onset = int(round(r.felt_s / DT)) - 1  # rendered at the end of this tick
        assert cols["tactor_shoulder"][onset] > 0
        assert cols["contact"][onset]
        reversed_at = next(k for k in range(onset, len(x)) if x[k] * r.side < 0.10)
        delay = reversed_at - onset
        assert math.floor(r.rt_s / DT) <= delay <= math.ceil(r.rt_s / DT) + 2
        assert (pos[onset] - CENTRE) * r.side > 0  # the cue came from the wall it reversed from
    # the reactive cue comes only in contact: it hits the wall on every approach
    assert len(onset_ticks(cols)) >= len(acted)


def test_early_cue_turns_it_before_hard_contact(trained):
    subject = trained[0]
    _, reactive = closed_loop(subject, "reactive", 20.0, LoadThreshold(420))
    _, early = closed_loop(subject, "predictive", 20.0, NearWall(25))
    hard = [(c["shoulder_load_magnitude"] > 650).mean() for c in (reactive, early)]
    assert hard[1] < 0.5 * hard[0]
    assert len(onset_ticks(early)) >= 6


def test_no_feedback_turns_on_its_own_belief(trained):
    subject = trained[0]
    subject.turns.clear()
    _, cols = closed_loop(subject, "no_feedback", 30.0)
    assert not (cols["tactor_shoulder"] > 0).any()
    turns = subject.turns
    assert len(turns) >= 8
    assert all(t.reason == "belief" for t in turns)
    p = subject.params
    step = subject.gain_belief_rad_s * 1.5 * p.approach_deflection * DT  # one tick of belief
    for t in turns:
        target = subject.wall_belief_rad(t.side) - p.safety_margin_rad
        assert target <= t.belief_rad * t.side <= target + step
    true_turns = np.array([cols["shoulder_position"][int(round(t.time_s / DT))] for t in turns])
    assert true_turns.std() > 3  # its belief is not the truth: turn points scatter


@pytest.mark.parametrize("bias", [0.15, -0.15])
def test_no_feedback_drifts_to_the_side_of_its_bias(bias):
    params = dataclasses.replace(OperatorParams(), direction_bias=bias, timing_cv=0.0)
    subject = SimulatedSubject(params, seed=4)
    subject.gain_belief_rad_s = TRUE_GAIN_RAD_S  # as if trained well
    subject._walls = {1: [0.5], -1: [-0.5]}
    _, cols = closed_loop(subject, "no_feedback", 30.0)
    pos, contact = cols["shoulder_position"], cols["contact"]
    side = 1 if bias > 0 else -1
    assert (contact & ((pos - CENTRE) * side > 0)).sum() > 20  # keeps hitting the favoured wall
    assert not (contact & ((pos - CENTRE) * side < 0)).any()
    assert (np.mean(pos[len(pos) // 2 :]) - CENTRE) * side > 15  # the control drift


# ---- determinism ----------------------------------------------------------------------------
def stick_stream(seed: int, task: str = "reactive") -> list[StickSample]:
    subject = SimulatedSubject(load_profile(PROFILES[1]), seed=seed)
    subject.begin_task(task)
    out = []
    for k in range(600):
        out.append(subject.read(k * DT))
        subject.skin.render(buzz((k % 47) in (30, 31, 32)))  # the same cues for every run
    return out


def test_same_seed_same_stick_stream():
    a, b = stick_stream(7), stick_stream(7)
    assert a == b
    assert stick_stream(8) != a
    xs = np.array([s.x for s in a])
    assert (xs > 0.3).any()
    assert (xs < -0.3).any()  # it did move both ways on the cues


def test_with_feedback_it_still_turns_on_its_belief_and_also_on_cues(trained):
    subject = trained[0]
    subject.turns.clear()
    _, cols = closed_loop(subject, "reactive", 60.0, LoadThreshold(420))
    reasons = {t.reason for t in subject.turns}
    assert "belief" in reasons  # same strategy as blind, the instruction being the same
    # any contact it is told about it acts on
    assert "cue" in reasons or not cols["contact"].any()
