"""The arm stage's contract: both arm stages pass ``check_arm``; a session checks its first tick.

``check_arm`` drives the simulated XRM and the real-arm driver (``--arm dxl:PORT``, here on the
AX-12 bus emulator) through the same ``ArmStage`` calls and register ranges. At run time a
session checks the first tick of every task with the same rules (``FirstTickCheck``), so an
arm or input reading out of range stops the pilot at tick 0, with the rule it broke.
"""

from __future__ import annotations

import dataclasses

import pytest
from bus_helpers import ServedBus

from xrm_teleop.devices.arm import ARMS, arm_spec
from xrm_teleop.devices.contract import ContractError, FirstTickCheck, check_arm, tick_problem
from xrm_teleop.devices.spec import Scheme
from xrm_teleop.errors import DataError, DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.signals import Cue, JointCommand, Prediction, ServoReadings, StickSample
from xrm_teleop.sim.xrm import SimulatedXRM
from xrm_teleop.trial_file import read_trial_file


def test_the_simulated_arm_keeps_the_contract():
    check_arm(SimulatedXRM())


def test_the_real_arm_driver_on_the_bus_emulator_keeps_the_contract():
    bus = ServedBus()
    try:
        arm = arm_spec(f"dxl:{bus.port}").open(ARMS, "--arm", EventLog())
        check_arm(arm)
    finally:
        bus.close()
    assert bus.torque() == [0, 0, 0, 0]  # closed: every motor off


class OutOfRange(SimulatedXRM):
    """The simulated arm with one reading corrupted, as a miswired or mis-set servo would."""

    def step(self, command: JointCommand) -> ServoReadings:
        r = super().step(command)
        return dataclasses.replace(r, position=(1500, *r.position[1:]))


class NoPeriod(SimulatedXRM):
    def __init__(self) -> None:
        super().__init__()
        self.period_s = 0  # type: ignore[assignment]


@pytest.mark.parametrize(
    ("arm", "match"),
    [
        (OutOfRange, r"OutOfRange\.step\(.*\) returned shoulder position 1500: must be an int in"),
        (NoPeriod, r"NoPeriod\.period_s=0: the control period"),
    ],
)
def test_check_arm_names_the_broken_rule(arm, match):
    with pytest.raises(ContractError, match=match):
        check_arm(arm())


def _readings(**changes) -> ServoReadings:
    base = ServoReadings(
        position=(512,) * 4,
        speed=(0,) * 4,
        load=(0,) * 4,
        voltage=(120,) * 4,
        temperature=(30,) * 4,
        moving=(False,) * 4,
        goal=(512,) * 4,
        contact=None,
        torque_nm=(float("nan"),) * 4,
    )
    return dataclasses.replace(base, **changes)


def test_tick_problem_names_the_record_and_the_rule():
    ok = (StickSample(), _readings(), Prediction(), Cue())
    assert tick_problem(*ok) is None  # a real arm: contact and torque unknown
    assert "x=1.5" in tick_problem(StickSample(1.5), *ok[1:])
    assert "elbow load 4096" in tick_problem(ok[0], _readings(load=(0, 4096, 0, 0)), *ok[2:])
    assert "value=nan" in tick_problem(*ok[:2], Prediction(float("nan")), ok[3])
    assert "[0, 1]" in tick_problem(*ok[:3], Cue((0.0, 2.0, 0.0, 0.0)))


def test_only_the_first_tick_is_checked():
    class Result:
        sample, readings, pred, cue = StickSample(1.5), _readings(), Prediction(), Cue()

    check = FirstTickCheck("task training")
    check(1, Result())  # later ticks pass untouched
    with pytest.raises(DeviceError, match="first tick of task training.*x=1.5"):
        check(0, Result())


def test_a_session_stops_at_the_first_tick_an_arm_reads_out_of_range(tmp_path, monkeypatch):
    """The passive check in a real session: the pilot stops at tick 0, that tick kept."""

    def corrupt(target, events, **options):
        return OutOfRange()

    monkeypatch.setitem(ARMS, "sim", Scheme(corrupt, "sim", live=False, target="none"))
    options = SessionOptions(
        subject="S01",
        input_spec="sim:sim-01",
        subjects_dir=tmp_path,
        non_interactive=True,
        task_seconds=1.0,
        rerun=False,
        quiet=True,
    )
    with pytest.raises(DataError, match="shoulder position 1500: must be an int in"):
        run_session(options)
    (folder,) = (tmp_path / "S01" / "sessions").iterdir()
    (trial,) = sorted(folder.glob("*.parquet"))
    kept = read_trial_file(trial)
    assert kept.metadata["complete"] is False
    assert len(kept.columns["tick"]) == 1  # the tick that broke the contract, recorded
