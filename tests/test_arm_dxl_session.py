"""Whole runs with ``--arm dxl:<bus emulator pty>``: a session's tables match ``--arm sim``'s,
a wall-to-wall sweep finds the same contact bins, and the safety paths (a servo that stops
answering, an overload) turn the torque off and keep the data; the stop signals are in
test_faults_stop.py."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from bus_helpers import ServedBus, patient, patient_rig

from xrm_teleop.analysis.load import read_trial
from xrm_teleop.analysis.metrics import trial_metrics
from xrm_teleop.cli import main
from xrm_teleop.devices.arm.xrm import DynamixelXRM
from xrm_teleop.errors import ConfigError
from xrm_teleop.events import EventLog
from xrm_teleop.experiment.rig_builder import choose_clock
from xrm_teleop.experiment.session import Session, SessionOptions, run_session
from xrm_teleop.sim.servo import ServoConfig
from xrm_teleop.sim.wall_sweep import run_sweep, summary_table
from xrm_teleop.trial_file import read_trial_table

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def bus():
    with ServedBus() as b:
        yield b


def options(tmp_path: Path, name: str, **kw) -> SessionOptions:
    """A quiet session; its rig file's [arm] waits for replies as ``bus_helpers.patient``."""
    kw.setdefault("rig_path", patient_rig(tmp_path))
    return SessionOptions(
        subject="sim-02",
        input_spec="sim:sim-02",
        subjects_dir=tmp_path / name,
        seed=3,
        non_interactive=True,
        quiet=True,
        **kw,
    )


def arrow_columns(path: Path) -> list[tuple[str, str]]:
    return [(f.name, str(f.type)) for f in pq.read_schema(path)]


def test_a_session_on_the_bus_writes_the_simulated_arms_columns(bus, tmp_path):
    sim = run_session(options(tmp_path, "sim", task_seconds=0.5, rerun=False))
    real = run_session(options(tmp_path, "dxl", task_seconds=0.5, arm_spec=f"dxl:{bus.port}"))
    assert real.complete and [t.task for t in real.trials] == [t.task for t in sim.trials]
    for a, b in zip(sim.trials, real.trials):
        assert arrow_columns(a.parquet) == arrow_columns(b.parquet)
        columns, meta = read_trial_table(b.parquet)
        assert len(columns["tick"]) == 10 and meta["complete"] is True
        assert meta["arm"] == f"dxl:{bus.port}"
        assert all(c is None for c in columns["contact"])  # unknown on a real arm
        assert b.rrd.stat().st_size > 0  # the .rrd took the nulls
        metrics = trial_metrics(read_trial(b.parquet))
        assert metrics.contact_known is False and np.isnan(metrics.time_in_contact_s)
        assert np.isfinite(metrics.summed_load)
    assert bus.torque() == [0, 0, 0, 0]  # closed: torque off
    toml = (real.folder / "session.toml").read_text()
    assert f'arm = "dxl:{bus.port}"' in toml


def test_a_wall_to_wall_sweep_on_the_bus_touches_the_same_bins(bus):
    sim = run_sweep(4.0, 4.0, 1.0, seed=0)  # one cycle: 2 s each way, both walls
    sim_bins = set(np.unique(sim["shoulder_position"][sim["contact"]] // 32).tolist())
    arm = DynamixelXRM(patient(bus.port), EventLog())
    try:
        start = len(bus.truth)
        cols = run_sweep(4.0, 4.0, 1.0, seed=0, arm_stage=arm)
    finally:
        arm.close()
    truth = bus.truth[start:]
    bus_bins = {p // 32 for p, contact in truth if contact}
    # both walls, and the arm flexing on into the outer bins, as the simulation has them
    assert sim_bins == bus_bins == {11, 12, 18, 19}
    # the table of the real arm cannot know contact; its loads say where the walls are
    loaded = set(np.unique(cols["shoulder_position"][cols["shoulder_load_magnitude"] > 650] // 32))
    assert loaded <= bus_bins and loaded
    text = summary_table(cols)
    assert "contact unknown" in text and "load > 650" in text


def test_a_servo_that_stops_answering_ends_the_session_with_the_data_kept(bus, tmp_path):
    opts = options(tmp_path, "lost", task_seconds=6.0, tasks=("training",))
    opts.arm_spec = f"dxl:{bus.port}"
    session = Session(opts)

    def on_event(event) -> None:
        if event.kind == "task_start":
            threading.Timer(1.0, bus.emu.silence, (3,)).start()

    session.events.subscribe(on_event)
    result = session.run()
    assert result.interrupted and not result.complete
    (trial,) = result.trials
    columns, meta = read_trial_table(trial.parquet)
    assert meta["complete"] is False and 10 < len(columns["tick"]) < 120
    assert bus.torque()[:2] + bus.torque()[3:] == [0, 0, 0]
    faults = meta["device_faults"]
    assert faults and faults[0]["device"] == "arm" and faults[0]["kind"] == "device_lost"
    assert "wrist servo (ID 3) stopped answering" in faults[0]["message"]
    events = (result.folder / "events.jsonl").read_text()
    assert "device_lost" in events and "session stopped" in events
    resume = session.resume_command(result, ["training"])
    assert f"--arm dxl:{bus.port}" in resume


def test_the_dry_run_from_the_command_line(bus, capsys, tmp_path):
    arm = ["--arm", f"dxl:{bus.port}", "--rig", str(patient_rig(tmp_path))]
    assert main(["session", "--subject", "S01", *arm, "--check"]) == 0
    out = capsys.readouterr().out
    assert "Present Position" in out and "ok: torque was not touched" in out
    assert bus.torque() == [0, 0, 0, 0]
    assert main(["sweep", *arm, "--check"]) == 0
    assert main(["calibrate", *arm, "--check"]) == 0
    assert main(["sweep", "--check"]) == 1
    assert "--check looks at a real arm" in capsys.readouterr().err
    assert main(["calibrate", "--check"]) == 1
    assert "--check looks at a real arm" in capsys.readouterr().err
    assert main(["sweep", "--baud", "57600"]) == 1
    assert "--baud is the bus rate of a real arm" in capsys.readouterr().err


def test_a_session_on_the_bus_runs_no_physics_of_its_own(bus, tmp_path, monkeypatch):
    from xrm_teleop.devices.arm import ARMS
    from xrm_teleop.devices.spec import Scheme

    def no_physics(*args, **kwargs):
        raise AssertionError("the session built a simulated arm next to the bus")

    monkeypatch.setitem(ARMS, "sim", Scheme(no_physics, "sim", live=False, target="none"))
    opts = options(tmp_path, "bus-only", task_seconds=0.5, tasks=("training",), rerun=False)
    opts.arm_spec = f"dxl:{bus.port}"
    result = run_session(opts)
    assert result.complete and result.trials[0].ticks == 10


def test_a_real_arm_runs_in_real_time_only():
    assert choose_clock(None, "sim:sim-01", "none", "dxl:/dev/pts/9").realtime
    assert not choose_clock(None, "sim:sim-01", "none", "sim").realtime
    with pytest.raises(ConfigError, match="a real arm moves in real time"):
        choose_clock("fast", "sim:sim-01", "none", "dxl:/dev/pts/9")


def test_view_is_refused_with_a_real_arm(bus, tmp_path):
    opts = options(tmp_path, "view", task_seconds=1.0, arm_spec=f"dxl:{bus.port}", view=True)
    with pytest.raises(ConfigError, match="--view shows the simulated arm"):
        run_session(opts)
    assert bus.torque() == [0, 0, 0, 0]


def test_an_overload_in_a_session_stops_it_with_the_data_kept(tmp_path):

    with ServedBus(servo_config=ServoConfig(overload_after_s=0.2)) as bus:
        opts = options(tmp_path, "overload", task_seconds=30.0, tasks=("training",))
        opts.arm_spec = f"dxl:{bus.port}"
        result = run_session(opts)
        assert result.interrupted and not result.complete
        (trial,) = result.trials
        columns, meta = read_trial_table(trial.parquet)
        assert meta["complete"] is False and 0 < len(columns["tick"]) < 600
        (fault,) = meta["device_faults"]
        assert fault["kind"] == "device_error" and "reports overload" in fault["message"]
        assert bus.torque() == [0, 0, 0, 0]
        assert any(contact for _, contact in bus.truth)  # it was pushed into a wall
