"""The benchmark's instrumented tick and physics replay compute exactly what the package does.

`make bench` times stages through copies of ``loop.tick`` / ``Arm.step`` (benchmarks/stages.py)
and compares the trial with a replay of its torques (benchmarks/bench_trial.py); these copies
must not drift from the real code. No timings are asserted.
"""

from __future__ import annotations

import numpy as np

from benchmarks import bench_trial, stages
from benchmarks.common import target
from xrm_teleop.predict.learner import Learner
from xrm_teleop.predict.policies import make_policy
from xrm_teleop.sim import loop
from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.loop import MemoryRecorder, make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script

TICKS = 200  # 10 s: the 4 s sweep reaches both walls


def _trial(instrumented: bool) -> tuple[dict, stages.Timers]:
    timers = stages.Timers()
    with Arm() as arm:
        rig = make_rig(
            ScriptedInput(sweep_script(4.0)),
            arm=arm,
            seed=3,
            learner=Learner(),
            policy=make_policy("reactive"),
            recorder=MemoryRecorder("t"),
        )
        if instrumented:
            with stages.patched_tick(timers):
                run_trial(rig, TICKS)
        else:
            run_trial(rig, TICKS)
        return {k: v.copy() for k, v in rig.recorder.columns().items()}, timers


def test_instrumented_tick_is_bit_identical_to_loop_tick():
    plain, _ = _trial(False)
    timed, timers = _trial(True)
    assert plain.keys() == timed.keys()
    for name in plain:
        np.testing.assert_array_equal(plain[name], timed[name], err_msg=name)
    assert plain["contact"].any()  # the comparison covered wall contact
    assert set(timers.ns) == set(stages.STAGES)
    assert timers.ns["physics (stepSimulation)"] > 0


def test_patched_tick_restores_loop_tick():
    original = loop.tick
    try:
        with stages.patched_tick(stages.Timers()):
            assert loop.tick is not original
            raise RuntimeError("boom")
    except RuntimeError:
        pass
    assert loop.tick is original


def test_physics_replay_reproduces_the_trial_trajectory():
    torques, q_trial = bench_trial.record_torques(TICKS)
    assert len(torques) == TICKS * ArmConfig().substeps
    _, q_replay = bench_trial.physics_replay(torques, TICKS)
    assert q_replay == q_trial


def test_target_verdicts():
    assert target("s", "n", 2.0, "us", 3.0).verdict == "ok"
    over = target("s", "n", 4.5, "us", 3.0)
    assert over.verdict == "over"
    assert over.ratio == 1.5
