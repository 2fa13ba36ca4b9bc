"""The simulated arm goes on where a real AX-12 would stop itself, and says so (docs/ax12.md,
"Heat"): once per joint and kind, naming the model behind the claim."""

from __future__ import annotations

from xrm_teleop.events import EventLog
from xrm_teleop.sim.arm import Arm
from xrm_teleop.sim.controller import Controller
from xrm_teleop.sim.loop import Rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput
from xrm_teleop.sim.servo import ServoBank, ServoConfig
from xrm_teleop.sim.xrm import SimulatedXRM


def pushed_into_the_wall(config: ServoConfig, ticks: int = 200) -> list:
    events = EventLog()
    xrm = SimulatedXRM(Arm(), ServoBank(config, seed=0), events)
    rig = Rig(
        input=ScriptedInput(lambda t: (1.0, 0.0)),  # full stick: the shoulder into the wall
        controller=Controller(),
        arm=xrm,
        events=events,
    )
    try:
        rig.reset_pose()
        assert run_trial(rig, ticks).complete  # the simulated arm goes on
    finally:
        xrm.close()
    return [e for e in events.events if e.kind == "warning" and e.data.get("would_stop")]


def test_a_hot_shoulder_is_reported_once_with_the_model_named():
    # a short time constant makes 10 s of pushing heat the shoulder past its 70 C limit
    warned = pushed_into_the_wall(ServoConfig(thermal_time_constant_s=5.0, overload_after_s=0.0))
    joints = [e.data["joint"] for e in warned]
    assert joints.count("shoulder") == 1 and len(set(joints)) == len(joints)  # once, not per tick
    message = warned[joints.index("shoulder")].message
    assert "past its 70 C Temperature Limit" in message
    assert "derived, not measured: docs/ax12.md" in message  # a model's claim, said as one
    assert "the task would stop" in message


def test_a_stalled_shoulder_is_reported_as_overload_after_the_set_time():
    warned = pushed_into_the_wall(ServoConfig(overload_after_s=1.0))
    assert [e.data["joint"] for e in warned] == ["shoulder"]
    assert "1 s at its torque cap" in warned[0].message


def test_without_heating_or_overload_nothing_is_said():
    assert pushed_into_the_wall(ServoConfig(overload_after_s=0.0), ticks=100) == []
