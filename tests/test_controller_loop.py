"""Controller (joint switching, dead zone) and the loop (order, clocks, faults)."""

import time

import pytest

from xrm_teleop.signals import BUTTON_SWITCH, StickSample
from xrm_teleop.sim.controller import Controller, ControllerConfig, scaled_deadzone
from xrm_teleop.sim.loop import RealTimeClock, TrialControl, make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput


def test_scaled_deadzone():
    assert scaled_deadzone(0.05, 0.1) == 0.0
    assert scaled_deadzone(1.0, 0.1) == 1.0
    assert scaled_deadzone(-0.55, 0.1) == pytest.approx(-0.5)


def test_flick_and_button_cycle_joints_once_per_gesture():
    c = Controller()
    seen = []
    for y in (0.0, 0.9, 0.95, 0.5, 0.1, -0.9, 0.0):
        seen.append(c.step(StickSample(0.0, y)).active_joint)
    assert seen == [0, 1, 1, 1, 1, 2, 2]  # one switch per flick, rearm below 0.3
    cmd = c.step(StickSample(0.0, 0.0, BUTTON_SWITCH))
    assert cmd.switched
    assert cmd.active_joint == 3
    assert not c.step(StickSample(0.0, 0.0, BUTTON_SWITCH)).switched  # held, not pressed again
    c.step(StickSample(0.0, 0.0, 0))
    assert c.step(StickSample(0.0, 0.0, BUTTON_SWITCH)).active_joint == 0  # wraps to shoulder


def test_stick_drives_only_active_joint_and_lost_input_stops():
    c = Controller(ControllerConfig(max_speed_rad_s=2.0))
    assert c.step(StickSample(1.0, 0.0)).velocity_rad_s == pytest.approx(2.0)
    stopped = c.step(StickSample(1.0, 0.0, ok=False, detail="unplugged"))
    assert stopped.velocity_rad_s == 0.0


def test_tick_order_and_trial_records_every_tick():
    rig = make_rig(ScriptedInput(lambda t: (1.0 if t < 1 else 0.0, 0.0)))
    out = run_trial(rig, 40)
    cols = rig.recorder.columns()
    assert out.complete
    assert out.ticks == 40
    assert len(cols["tick"]) == 40
    assert list(cols["tick"][:3]) == [0, 1, 2]
    assert cols["time_s"][20] == pytest.approx(1.0)
    # the command logged on a tick is the one the servo goal moved with on that tick
    assert cols["command_velocity"][5] > 0
    assert cols["shoulder_goal"][5] > cols["shoulder_goal"][4]
    assert rig.recorder.complete is True


def test_lost_input_commands_zero_on_the_same_tick():
    samples = [StickSample(1.0, 0.0)] * 10 + [StickSample(ok=False, detail="unplugged")] * 10
    rig = make_rig(ScriptedInput(samples))
    run_trial(rig, 20)
    cols = rig.recorder.columns()
    assert cols["command_velocity"][9] > 0
    assert (cols["command_velocity"][10:] == 0).all()
    assert not cols["input_ok"][10]


def test_realtime_clock_counts_late_ticks_and_drops_none():
    slow_at = {5}

    class SlowInput(ScriptedInput):
        def read(self, now_s):
            if self._tick in slow_at:
                time.sleep(0.08)
            return super().read(now_s)

    rig = make_rig(SlowInput(lambda t: (0.0, 0.0)))
    clock = RealTimeClock()
    out = run_trial(rig, 12, clock=clock)
    assert out.ticks == 12
    assert len(rig.recorder.columns()["tick"]) == 12
    assert out.late_ticks >= 1
    assert rig.recorder.columns()["late_tick"][6]
    assert any(e.kind == "late_tick" for e in rig.events.events)  # the console shows it


def test_exception_mid_trial_keeps_rows_and_marks_incomplete():
    class Boom(ScriptedInput):
        def read(self, now_s):
            if self._tick == 7:
                raise RuntimeError("device exploded")
            return super().read(now_s)

    rig = make_rig(Boom(lambda t: (0.5, 0.0)))
    with pytest.raises(RuntimeError):
        run_trial(rig, 20)
    assert len(rig.recorder.columns()["tick"]) == 7
    assert rig.recorder.complete is False
    assert rig.tactors.last.intensity == (0.0, 0.0, 0.0, 0.0)


def test_abort_stops_and_is_incomplete():
    control = TrialControl()
    rig = make_rig(ScriptedInput(lambda t: (0.0, 0.0)))
    out = run_trial(
        rig, 50, control=control, on_tick=lambda k, r: setattr(control, "abort", k == 9)
    )
    assert out.ticks == 10
    assert not out.complete


def test_a_pause_turns_the_tactors_off_until_the_next_tick():
    from xrm_teleop.signals import Cue

    class Buzz:  # a policy that keeps the shoulder tactor on
        def step(self, readings, pred, command):
            return Cue((1.0, 0.0, 0.0, 0.0))

    class Felt:
        def __init__(self):
            self.cues = []

        def render(self, cue):
            self.cues.append(cue.intensity[0])

        def close(self):
            pass

    felt = Felt()
    rig = make_rig(ScriptedInput(lambda t: (0.0, 0.0)), policy=Buzz(), tactors=felt)
    control = TrialControl()
    polls = iter(range(1000))

    def poll():
        n = next(polls)
        control.paused = 3 <= n < 6  # paused for three polls after tick 2

    control.poll = poll
    run_trial(rig, 6, control=control)
    # on for ticks 0-2, off once when the pause begins (not once per poll), on again after
    assert felt.cues == [1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0]  # the last: off at the end
