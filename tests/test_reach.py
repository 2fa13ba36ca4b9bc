"""The reach tasks (issue 22): targets, the hold rule, adaptive switching, shared control,
the simulated subject reaching, and a session on the bundled ``functional`` protocol."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from xrm_teleop.analysis.reach import (
    contact_load,
    free_motion_envelope,
    impact_load,
    reach_measures,
)
from xrm_teleop.experiment.protocol import load_protocol, with_task_seconds
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.paper import (
    REACH_TASKS,
    TASK_REACH,
    TASK_REACH_ADAPTIVE,
    TASK_REACH_SHARED,
    TASK_REACH_TRAINING,
    TASK_TRAINING,
)
from xrm_teleop.reach.assist import DIR_LEFT, ControlAssist
from xrm_teleop.reach.geometry import arm_geometry, joint_angles, outer_edge, tip, two_joint_ik
from xrm_teleop.reach.targets import (
    START_POSTURE,
    ReachConfig,
    TargetTracker,
    make_targets,
    single_joint_reach,
)
from xrm_teleop.signals import JointCommand, ServoReadings, StickSample
from xrm_teleop.sim.controller import Controller
from xrm_teleop.sim.servo import rad_to_position
from xrm_teleop.trial_file import read_trial_table

GEOM = arm_geometry()


def test_geometry_comes_from_the_urdf_and_two_joint_ik_reaches_the_point():
    assert GEOM.reach == pytest.approx(0.2562)
    assert GEOM.wall_v == pytest.approx(0.135)
    assert tip(START_POSTURE, GEOM) == pytest.approx((0.2562, 0.0))
    point = (0.18, 0.06)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        solutions = two_joint_ik(START_POSTURE, a, b, point, GEOM)
        assert solutions, (a, b)
        for q in solutions:
            assert tip(q, GEOM) == pytest.approx(point, abs=1e-9)
            assert all(q[j] == 0.0 for j in range(4) if j not in (a, b))


def test_targets_are_seeded_need_two_joints_and_some_lie_near_a_wall():
    cfg = ReachConfig(n_targets=40)
    targets = make_targets(cfg)
    assert [t.to_mapping() for t in targets] == [t.to_mapping() for t in make_targets(cfg)]
    other = make_targets(dataclasses.replace(cfg, target_seed=1))
    assert [t.u for t in other] != [t.u for t in targets]
    previous = START_POSTURE
    for t in targets:
        assert min(single_joint_reach(previous, (t.u, t.v), GEOM)) > t.tolerance_m
        assert tip(t.posture, GEOM) == pytest.approx((t.u, t.v), abs=1e-9)
        assert abs(t.v) + GEOM.pad_radius < GEOM.wall_v  # inside the box
        previous = t.posture
    near = [t for t in targets if t.near_wall]
    assert len(near) >= 8
    for t in near:  # the pad would be within wall_gap_m of a side wall
        gap = GEOM.wall_v - abs(t.v) - GEOM.pad_radius
        assert cfg.wall_gap_m[0] - 1e-9 <= gap <= cfg.wall_gap_m[1] + 1e-9


def _positions(q):
    centre = (496, 512, 512, 512)
    return [c + rad_to_position(a) - 512 for c, a in zip(centre, q)]


def test_a_target_is_reached_after_its_hold_and_leaving_restarts_the_hold():
    targets = make_targets(ReachConfig(n_targets=3, hold_s=0.5))
    shown, reached = [], []
    tracker = TargetTracker(
        targets, 0.05, GEOM, on_show=lambda t, k: shown.append((t.index, k)),
        on_reach=lambda t, k: reached.append((t.index, k)),
    )  # fmt: skip
    tracker.start()
    away = _positions(START_POSTURE)
    there = _positions(targets[0].posture)
    assert (
        math.hypot(*np.subtract(tip(joint_angles(there), GEOM), (targets[0].u, targets[0].v)))
        < 0.01
    )
    script = [away] * 3 + [there] * 9 + [away] + [there] * 10
    for k, row in enumerate(script):
        tracker.step(row, k)
    # 9 ticks inside (0.45 s) are not enough; after leaving, 10 more (0.5 s) are
    assert reached == [(0, 22)]
    assert shown == [(0, 0), (1, 23)]
    assert tracker.current is targets[1]


def _readings(q, load=(10, 10, 10, 10)):
    pos = tuple(_positions(q))
    zeros = (0, 0, 0, 0)
    return ServoReadings(pos, zeros, load, (120,) * 4, (25,) * 4, (False,) * 4, pos, False,
                         (0.0,) * 4)  # fmt: skip


def test_adaptive_switching_learns_which_joint_comes_next_and_the_fixed_order_stays():
    cfg = ReachConfig()
    assist = ControlAssist(cfg, (0, 1, 2, 3), GEOM)
    assist.begin_task(adaptive=True, autonomy=0.0, learn_load=False)
    # the operator alternates shoulder and elbow, switching through wrist and hand
    for _ in range(60):
        for joint, ticks in ((0, 10), (1, 10)):
            for _ in range(ticks):
                assist.observe(JointCommand(joint, 0.5), _readings(START_POSTURE))
            for _ in range(5):
                assist.observe(JointCommand(joint, 0.0), _readings(START_POSTURE))
    # on the elbow, still: the first flick goes to the shoulder, not the wrist
    controller = Controller()
    controller.assist = assist
    controller.active = 1
    flick = StickSample(0.0, 1.0)
    rest = StickSample(0.0, 0.0)
    assert controller.step(flick).active_joint == 0
    assert assist.state.order[0] == 0
    # a second flick in the same run goes on down the frozen list, never back
    controller.step(rest)
    second = controller.step(flick).active_joint
    assert second not in (0, 1)
    # the fixed order: elbow -> wrist, as without an assist
    assist.begin_task(adaptive=False, autonomy=0.0, learn_load=False)
    fixed = Controller()
    fixed.assist = assist
    fixed.active = 1
    assert fixed.step(flick).active_joint == 2
    plain = Controller()
    plain.active = 1
    assert plain.step(flick).active_joint == 2


def _near_left_wall(gap_m: float = 0.005):
    """The straight arm turned so the pad is ``gap_m`` from the left wall."""
    v = GEOM.wall_v - GEOM.pad_radius - gap_m
    return (math.asin(v / GEOM.reach), 0.0, 0.0, 0.0)


def test_shared_control_slows_only_commands_towards_a_forecast_impact():
    assist = ControlAssist(ReachConfig(min_speed_fraction=0.2), (0, 1, 2, 3), GEOM)
    assist.onset = 100.0
    # a learned forecast: heavy load ahead when the arm's edge moves left near the left wall
    wall_v, rates = outer_edge(joint_angles(_positions(_near_left_wall())), GEOM)
    assert GEOM.wall_v - 0.01 < wall_v < GEOM.wall_v  # some part is within 1 cm of the wall
    assert rates[0] > rates[1] > rates[2] > 0  # every joint turning CCW moves it left
    w = assist.load.weights
    w[assist.load.index(wall_v, DIR_LEFT)] = 400.0 / (1 - assist.config.load_gamma)
    controller = Controller()
    controller.assist = assist
    assist.begin_task(adaptive=False, autonomy=1.0, learn_load=False)
    assist.observe(JointCommand(0, 0.0), _readings(_near_left_wall()))
    # the shoulder turning CCW moves the pad left, into the wall: slowed to the minimum
    assert assist.commanded_direction(0, 0.5) == DIR_LEFT
    assert controller.step(StickSample(1.0, 0.0)).velocity_rad_s == pytest.approx(0.2)
    assert assist.state.commanded_forecast == pytest.approx(400.0)
    # away from the wall (CW): the operator's full command, at once
    assert controller.step(StickSample(-1.0, 0.0)).velocity_rad_s == pytest.approx(-1.0)
    # a forecast between the onset and twice it slows in proportion
    w[assist.load.index(wall_v, DIR_LEFT)] = 150.0 / (1 - assist.config.load_gamma)
    assert assist.speed_factor(0, 0.5) == pytest.approx(1.0 - 0.8 * 0.5)
    # in the middle of the box nothing is forecast: untouched both ways
    assist.observe(JointCommand(0, 0.0), _readings(START_POSTURE))
    assert assist.speed_factor(0, 0.5) == 1.0 and assist.speed_factor(0, -0.5) == 1.0
    # the arm already meets the wall (its load above the onset): the command passes
    assist.observe(JointCommand(0, 0.2), _readings(_near_left_wall(), (150, 20, 10, 10)))
    assert assist.state.in_contact
    assert controller.step(StickSample(1.0, 0.0)).velocity_rad_s == pytest.approx(1.0)
    # ... as it does when the joint is held still against a command for 0.25 s
    assist.observe(JointCommand(0, 0.0), _readings(_near_left_wall()))
    assert not assist.state.in_contact
    for _ in range(6):
        assist.observe(JointCommand(0, 0.3), _readings(_near_left_wall()))
    assert assist.state.in_contact and assist.speed_factor(0, 0.5) == 1.0
    # autonomy 0 (the reach task): never slowed, even into the wall
    assist.begin_task(adaptive=False, autonomy=0.0, learn_load=False)
    assist.observe(JointCommand(0, 0.0), _readings(_near_left_wall()))
    assert controller.step(StickSample(1.0, 0.0)).velocity_rad_s == pytest.approx(1.0)


def test_the_free_motion_envelope_is_calibrated_on_the_reach_warmup():
    rng = np.random.default_rng(0)
    assist = ControlAssist(ReachConfig(), (0, 1, 2, 3), GEOM)
    # the paper's training pushes on the walls: heavy load on its moving ticks
    assist.begin_task(adaptive=False, autonomy=0.0, learn_load=True)
    for _ in range(200):
        assist.observe(JointCommand(0, 0.5), _readings(START_POSTURE, (400, 30, 10, 10)))
    # the reach warm-up's free motion: ~60 summed, sd ~5
    assist.begin_task(adaptive=False, autonomy=0.0, learn_load=True, reach_warmup=True)
    for _ in range(400):
        load = (int(40 + 5 * rng.standard_normal()), 10, 5, 5)
        assist.observe(JointCommand(1, 0.5), _readings(START_POSTURE, load))
    onset = assist.calibrate()
    assert 70.0 < onset < 90.0  # median 60 + 4 robust sd (~5), not pulled up by the pushes
    # without a reach warm-up, every warm-up's moving ticks
    other = ControlAssist(ReachConfig(), (0, 1, 2, 3), GEOM)
    other.begin_task(adaptive=False, autonomy=0.0, learn_load=True)
    for _ in range(50):
        other.observe(JointCommand(0, 0.5), _readings(START_POSTURE, (400, 30, 10, 10)))
    assert other.calibrate() == pytest.approx(454.0)
    assert ControlAssist(ReachConfig(), (0, 1, 2, 3), GEOM).calibrate() is None


def test_impact_load_counts_only_what_the_walls_add_and_contact_load_the_contact_ticks():
    n = 100
    load = np.full(n, 15, dtype=np.int64)  # per servo: 60 summed in free motion
    load[40:45] = 300  # an impact: 1200 summed for 5 ticks
    columns = {f"{j}_load": load.copy() for j in ("shoulder", "elbow", "wrist", "hand")}
    columns["shoulder_load"] = load | 1024  # the direction bit is not load
    columns["command_velocity"] = np.where(np.arange(n) < 80, 0.5, 0.0)
    columns["contact"] = np.zeros(n, dtype=bool)
    columns["contact"][40:46] = True
    meta = {"reach": {"free_motion_envelope": 100.0}}
    envelope = free_motion_envelope(columns, meta)
    assert envelope == 100.0
    assert impact_load(columns, envelope) == pytest.approx(5 * (1200 - 100))
    assert contact_load(columns) == pytest.approx(5 * 1200 + 60)
    # no envelope saved: the trial's own moving ticks (median 60, sd 0 -> 60 + 4)
    assert free_motion_envelope(columns, {"reach": {}}) == pytest.approx(64.0)
    # a real arm: contact unknown
    columns["contact"] = np.array([None] * n, dtype=object)
    assert math.isnan(contact_load(columns))


def test_the_load_forecast_learns_the_walls_from_pushes_into_them():
    cfg = ReachConfig()
    assist = ControlAssist(cfg, (0, 1, 2, 3), GEOM)
    assist.begin_task(adaptive=False, autonomy=0.0, learn_load=True)
    wall = math.asin((GEOM.wall_v - GEOM.pad_radius) / GEOM.reach)
    for _ in range(30):  # sweep the straight arm left into the wall and back
        for a in np.linspace(0.0, wall, 20):
            assist.observe(JointCommand(0, 0.5), _readings((a, 0, 0, 0)))
        for _ in range(6):
            assist.observe(JointCommand(0, 0.5), _readings((wall, 0, 0, 0), (900, 200, 50, 20)))
        for a in np.linspace(wall, 0.0, 20):
            assist.observe(JointCommand(0, -0.5), _readings((a, 0, 0, 0)))
    near = assist.load.index(outer_edge((wall - 0.02, 0, 0, 0), GEOM)[0], DIR_LEFT)
    middle = assist.load.index(outer_edge((wall / 3, 0, 0, 0), GEOM)[0], DIR_LEFT)
    w, b = assist.load.weights, assist.load.bias
    assert (w[near] + w[b]) > 3 * (w[middle] + w[b])
    assert assist.calibrate() is not None


def _functional(seconds: float):
    return with_task_seconds(load_protocol("functional"), seconds)


def test_the_functional_protocol_is_bundled_with_warmups_first_and_tests_counterbalanced():
    protocol = load_protocol("functional")
    kinds = [t.kind for t in protocol.tasks]
    assert kinds[:2] == [TASK_TRAINING, TASK_REACH_TRAINING]
    assert set(kinds[2:]) == {TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED}
    assert protocol.switch_cue.enabled
    orders = {tuple(t.kind for t in protocol.task_order(f"S0{i}")[2:]) for i in range(1, 4)}
    assert len(orders) == 3  # a Latin square over the three test tasks
    for i in range(1, 4):
        assert [t.kind for t in protocol.task_order(f"S0{i}")[:2]] == kinds[:2]
    assert all(t.sees_arm for t in protocol.tasks)
    assert set(REACH_TASKS) >= set(kinds[1:])


def test_a_simulated_subject_session_reaches_targets_and_records_them(tmp_path):
    options = SessionOptions(
        subject="sim-02",
        input_spec="sim:sim-02",
        subjects_dir=tmp_path,
        seed=3,
        non_interactive=True,
        rerun=False,
        quiet=True,
    )
    result = run_session(options, protocol=_functional(30.0))
    assert result.complete
    events = [json.loads(line) for line in (result.folder / "events.jsonl").open()]
    by_task = {}
    for trial in result.trials:
        columns, meta = read_trial_table(trial.parquet)
        if trial.task not in REACH_TASKS:
            assert "reach" not in meta
            continue
        measures = reach_measures(columns, meta, 0.05)
        live = [e for e in events if e["kind"] == "target_reached" and e["task"] == trial.task]
        assert measures.targets_reached == len(live) >= 2, trial.task  # replay = live
        assert measures.n_switches == int(columns["switched"].sum()) >= 2
        assert np.count_nonzero(np.abs(columns["stick_y"]) > 0.7) > 0  # it flicks to switch
        by_task[trial.task] = (measures, meta["reach"])
    assert by_task[TASK_REACH_SHARED][1]["autonomy"] == 1.0
    assert by_task[TASK_REACH_SHARED][1]["shared_control_onset"] > 0
    assert by_task[TASK_REACH_ADAPTIVE][1]["adaptive_switching"] is True
    assert by_task[TASK_REACH][1]["autonomy"] == 0.0
    shown = [e for e in events if e["kind"] == "target_shown"]
    assert shown and all(len(e["data"]["world"]) == 3 for e in shown)
    # the analysis and xrm-teleop power see the reach comparisons
    from xrm_teleop.analysis import compute_analysis
    from xrm_teleop.experiment.power import planned_comparisons

    analysis = compute_analysis(result.folder)
    reached = analysis.reach["targets_reached"].conditions
    assert reached[TASK_REACH].per_subject["sim-02"] == by_task[TASK_REACH][0].targets_reached
    measures = [m for _, _, _, m in planned_comparisons(analysis)]
    assert {"switches_per_target", "targets_reached"} <= set(measures)


def test_a_recorded_reach_session_re_simulates_bit_for_bit(tmp_path):
    protocol = _functional(10.0)
    base = dict(subject="R1", subjects_dir=tmp_path, seed=4, non_interactive=True, rerun=False,
                quiet=True)  # fmt: skip
    original = run_session(SessionOptions(input_spec="sim:sim-04", **base), protocol=protocol)
    replay = run_session(
        SessionOptions(input_spec=f"recorded:{original.folder}", **base), protocol=protocol
    )
    assert replay.complete
    for a, b in zip(original.trials, replay.trials, strict=True):
        ca, _ = read_trial_table(a.parquet)
        cb, _ = read_trial_table(b.parquet)
        for col in ca:
            if ca[col].dtype != object:
                assert np.array_equal(ca[col], cb[col], equal_nan=ca[col].dtype.kind == "f"), (
                    a.task,
                    col,
                )


def test_a_stopped_functional_session_resumes_its_reach_learners_through_the_resume_line(
    tmp_path,
):
    import shlex
    import subprocess

    from xrm_teleop.experiment.session import Session
    from xrm_teleop.predict.learner import read_arrays, read_weights

    options = SessionOptions(
        subject="sim-03", input_spec="sim:sim-03", subjects_dir=tmp_path, seed=2,
        non_interactive=True, rerun=False, quiet=True, task_seconds=15.0,
        protocol_path="functional",  # as `--protocol functional` gives it
    )  # fmt: skip
    session = Session(options)

    def stop_after_the_warmups(event):  # the experimenter's q during the reach warm-up
        if event.kind == "task_start" and event.data["task"] == TASK_REACH_TRAINING:
            session.control.quit_after_task = True

    session.events.subscribe(stop_after_the_warmups)
    first = session.run()
    assert first.quit and [t.task for t in first.trials] == [TASK_TRAINING, TASK_REACH_TRAINING]
    saved = first.folder / "weights.npz"
    arrays = read_arrays(saved, "reach_")
    extra = read_weights(saved)[1]["extra"]
    assert extra["reach"]["learned_in"] == [TASK_TRAINING, TASK_REACH_TRAINING]
    assert extra["calibration"] is not None  # the paper learner's calibration is kept too
    onset = float(arrays["reach_onset"])
    assert onset > 0 and np.abs(arrays["reach_switch_weights"]).sum() > 0
    line = (first.folder / "resume.txt").read_text().strip().splitlines()[-1].strip()
    argv = shlex.split(line)
    tests = [t.kind for t in load_protocol("functional").task_order("sim-03")[2:]]
    assert argv[argv.index("--tasks") + 1] == ",".join(tests)
    assert argv[argv.index("--weights") + 1] == str(saved.resolve())
    # pasted into a shell, it runs the three reach tests with the trained reach learners
    run = subprocess.run(line, shell=True, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    resumed = sorted((tmp_path / "sim-03" / "sessions").iterdir())[-1]
    assert resumed != first.folder
    events = [json.loads(x) for x in (resumed / "events.jsonl").open()]
    assert any(e["kind"] == "reach_learners" for e in events)
    for trial in sorted(resumed.glob("*.parquet")):
        _, meta = read_trial_table(trial)
        assert meta["reach"]["shared_control_onset"] == pytest.approx(onset)
    after = read_arrays(resumed / "weights.npz", "reach_")
    # the load forecast is frozen in the tests; the switching predictions kept learning
    assert np.array_equal(after["reach_load_weights"], arrays["reach_load_weights"])
    assert not np.array_equal(after["reach_switch_weights"], arrays["reach_switch_weights"])
    learned = read_weights(resumed / "weights.npz")[1]["extra"]["reach"]["learned_in"]
    assert learned == [TASK_TRAINING, TASK_REACH_TRAINING, *tests]
    # weights without the reach warm-up's learners: the resume runs the warm-up again
    from xrm_teleop.predict.learner import Learner

    Learner.load(saved).save(saved, **{k: v for k, v in extra.items() if k != "reach"})
    assert session.remaining_tasks(first) == [TASK_REACH_TRAINING, *tests]


def test_a_reach_trials_review_shows_the_target_the_distance_and_the_speed_factor(tmp_path):
    from test_recording import column_values, rrd_chunks

    options = SessionOptions(
        subject="sim-01", input_spec="sim:sim-01", subjects_dir=tmp_path, seed=1,
        non_interactive=True, quiet=True, tasks=(TASK_REACH_TRAINING, TASK_REACH_SHARED),
    )  # fmt: skip
    result = run_session(options, protocol=_functional(20.0))
    trial = result.trials[-1]
    chunks = rrd_chunks(trial.rrd)
    for entity in ("/reach/target", "/reach/fingertip", "/reach/distance_cm",
                   "/reach/speed_percent"):  # fmt: skip
        assert entity in chunks, entity
    columns, meta = read_trial_table(trial.parquet)
    from xrm_teleop.reach.targets import replay_reached, targets_from_metadata

    positions = np.column_stack([columns[f"{j}_position"] for j in
                                 ("shoulder", "elbow", "wrist", "hand")])  # fmt: skip
    targets = targets_from_metadata(meta)
    ticks = column_values(chunks["/reach/distance_cm"], "tick")
    values = column_values(chunks["/reach/distance_cm"], "scalars")
    assert sorted(ticks) == list(range(len(positions)))
    first = replay_reached(positions[:1], targets, 0.05)
    by_tick = dict(zip(ticks, values, strict=True))
    assert by_tick[0][0] == pytest.approx(first.distance_m * 100)
    assert by_tick[0][1] == pytest.approx(targets[0].tolerance_m * 100)
    speed = [v[0] for v in column_values(chunks["/reach/speed_percent"], "scalars")]
    moving = [v for v in speed if v == v]  # NaN where the stick asked for nothing
    assert moving and all(0.0 < v <= 100.0 + 1e-9 for v in moving)
