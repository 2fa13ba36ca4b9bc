"""Issue #20, items 2 and 3: ports that vanish under their driver (real ptys whose device end
is closed: the EIO, termios.error and SerialException a pulled USB adapter gives), at every
call site of the bus, DI-149 and sleeve drivers; and a whole session over TCP."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest
from bus_helpers import PATIENT_LATENCY_MS, ServedBus, patient

from xrm_teleop.ax12 import GOAL_POSITION, PRESENT_POSITION, TORQUE_ENABLE
from xrm_teleop.devices.arm import ArmFault, BusPortError
from xrm_teleop.devices.arm.bus import DxlBus
from xrm_teleop.devices.arm.xrm import DynamixelXRM
from xrm_teleop.devices.serial_link import PORT_ERRORS, PortError, describe_port_error, open_port
from xrm_teleop.errors import DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.signals import JointCommand
from xrm_teleop.trial_file import journal_path, read_trial_table

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}


@pytest.fixture
def bus():
    with ServedBus() as b:
        yield b


class PulledPty:
    """A raw pty whose device end closes the moment the host has written ``after`` bytes:
    the adapter is pulled in the middle of whatever the driver is doing then."""

    def __init__(self, after: int = 1) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave  # held, as a device that is plugged in
        self.after = after
        self.pulled = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        seen = 0
        while seen < self.after:
            try:
                seen += len(os.read(self.master, 256))
            except OSError:
                break
        os.close(self.master)
        self.pulled.set()

    def close(self) -> None:
        if not self.pulled.is_set():
            with contextlib.suppress(OSError):
                os.close(self.master)
        os.close(self._slave)


# ---- the pieces: pyserial's errors on a vanished pty, worded ----------------------------------
def test_a_vanished_pty_gives_the_errors_every_call_site_catches():
    master, slave = os.openpty()
    tty.setraw(slave)
    port = open_port(os.ttyname(slave), timeout_s=0.01)
    os.close(master)
    errors = []
    for call in (
        lambda: port.write(b"x"),
        port.flush,  # termios.tcdrain: termios.error, not an OSError
        port.reset_input_buffer,  # termios.tcflush
        lambda: port.read(10),
    ):
        try:
            call()
        except PORT_ERRORS as exc:
            errors.append(describe_port_error(exc))
    port.close()
    os.close(slave)
    assert len(errors) == 4, errors  # each one of PORT_ERRORS
    assert errors[:3] == ["Input/output error, EIO"] * 3 and "disconnected" in errors[3], errors


def test_opening_a_pty_that_is_gone_is_a_port_error():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(master)
    os.close(slave)
    with pytest.raises(PortError, match="cannot open"):
        open_port(path)


# ---- item 2: the AX-12 bus ---------------------------------------------------------------------
CALLS = {
    "ping": lambda b: b.ping(1),
    "read": lambda b: b.read(1, PRESENT_POSITION, 6),
    "write": lambda b: b.write(1, TORQUE_ENABLE, b"\x00"),
    "write_no_reply": lambda b: b.write_no_reply(1, TORQUE_ENABLE, b"\x00"),
    "sync_write": lambda b: b.sync_write(GOAL_POSITION, 4, {1: b"\x00\x02\x00\x00"}),
    "torque_off_all": lambda b: b.torque_off_all(),
}


@pytest.mark.parametrize("call", sorted(CALLS))
def test_every_bus_exchange_on_a_pulled_adapter_is_one_bus_port_error(bus, call):
    dxl = DxlBus(bus.port, 1_000_000, PATIENT_LATENCY_MS)
    try:
        assert any(dxl.ping(1)[1].ok for _ in range(5))
        bus.server.disconnect()  # the device end closes: the host's port fails
        with pytest.raises(BusPortError, match="failed during .*EIO.*unplugged"):
            CALLS[call](dxl)
        # and the SDK is not left "busy": the next call fails the same way, not PORT_BUSY
        with pytest.raises(BusPortError):
            dxl.ping(1)
    finally:
        dxl.close()


@pytest.mark.parametrize("where", ["step", "reset_pose"])
def test_the_arm_stops_on_a_pulled_adapter_and_says_to_cut_the_power(bus, where):
    events = EventLog()
    arm = DynamixelXRM(patient(bus.port), events)
    try:
        arm.reset_pose()
        arm.step(JointCommand(0, 0.2))
        bus.server.disconnect()
        with pytest.raises(ArmFault, match="SWITCH THE SERVO POWER OFF"):
            arm.step(JointCommand(0, 0.2)) if where == "step" else arm.reset_pose()
        lost = [e for e in events.events if e.kind == "device_lost"]
        assert len(lost) == 1 and "failed during" in lost[0].message
        assert any("switch the servo power off" in e.message for e in events.events)
    finally:
        arm.close()  # the port is gone: close says so and never raises


def test_a_session_whose_bus_adapter_is_pulled_mid_task_exits_1_with_the_resume_line(
    bus, tmp_path
):
    subjects = tmp_path / "subjects"
    rig = tmp_path / "rig.toml"  # patient with a loaded machine's late replies: the test is
    rig.write_text("[arm]\nlost_after_ticks = 20\nlatency_timer_ms = 100\n")  # the pulled port
    cmd = [
        sys.executable, "-m", "xrm_teleop", "session", "--subject", "S01", "--input",
        "sim:sim-01", "--arm", f"dxl:{bus.port}", "--non-interactive", "--task-seconds", "20",
        "--tasks", "training", "--no-rerun", "--subjects-dir", str(subjects), "--rig", str(rig),
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 60  # a guard against hanging
        while time.monotonic() < deadline and not list(
            subjects.glob("S01/sessions/*/01-training.parquet.journal")
        ):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        time.sleep(1.5)
        bus.server.disconnect()
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "termios" not in err
    assert re.search(r"the bus port \S+ failed during .*: the USB adapter was unplugged", err)
    assert "SWITCH THE SERVO POWER OFF" in err
    (parquet,) = subjects.glob("S01/sessions/*/01-training.parquet")
    columns, meta = read_trial_table(parquet)
    assert meta["complete"] is False and len(columns["tick"]) >= 20
    assert not journal_path(parquet).exists()
    assert meta["device_faults"][0]["device"] == "arm"
    assert "To resume, run:" in err and "--tasks training" in err


# ---- item 2: DI-149 and sleeve ports ----------------------------------------------------------
def test_a_di149_pulled_during_its_setup_is_a_device_error_naming_the_port():
    from xrm_teleop.devices.inputs.di149 import Di149Config, Di149Input

    pulled = PulledPty(after=1)  # gone as the first command goes out
    try:
        with pytest.raises(DeviceError, match=re.escape(pulled.path)):
            Di149Input(Di149Config(port=pulled.path, reply_timeout_s=0.3), EventLog())
    finally:
        pulled.close()


def test_a_sleeve_pulled_during_its_handshake_is_a_device_error_naming_the_port():
    from xrm_teleop.devices.tactors.sleeve import SleeveConfig, SleeveRenderer

    pulled = PulledPty(after=1)  # gone at the first PING
    try:
        with pytest.raises(DeviceError, match=re.escape(pulled.path)):
            SleeveRenderer(SleeveConfig(url=pulled.path, hello_timeout_s=1.0), EventLog())
    finally:
        pulled.close()


def test_probing_a_sleeve_port_that_vanishes_is_none():
    from xrm_teleop.devices.tactors.sleeve import probe_sleeve

    pulled = PulledPty(after=1)
    try:
        assert probe_sleeve(pulled.path, timeout_s=0.5) is None
    finally:
        pulled.close()


def test_a_session_whose_di149_and_sleeve_vanish_mid_task_goes_on_and_flags_the_trials(tmp_path):
    """The stick and the tactors are lost, not the arm: the task goes on (command zero,
    reconnecting), the trials that ran while they were lost say so, and the exit is 1."""
    from xrm_teleop.devices.emulators.di149 import Di149Emulator
    from xrm_teleop.devices.emulators.serve import Server
    from xrm_teleop.devices.emulators.sleeve import SleeveEmulator

    di149 = Server(Di149Emulator(), name="di149")
    sleeve = Server(SleeveEmulator(), name="sleeve")
    stick, tactors = di149.open_pty(), sleeve.open_pty()
    subjects = tmp_path / "subjects"
    cmd = [
        sys.executable, "-m", "xrm_teleop", "session", "--subject", "P01", "--input",
        f"di149:{stick}", "--tactors", f"sleeve:{tactors}", "--non-interactive",
        "--task-seconds", "3", "--tasks", "training,no_feedback", "--no-rerun",
        "--subjects-dir", str(subjects),
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not list(
            subjects.glob("P01/sessions/*/01-training.parquet.journal")
        ):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        time.sleep(1.0)
        di149.disconnect()
        sleeve.disconnect()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        di149.close()
        sleeve.close()
    assert proc.returncode == 1, err  # a fault shaped the record (README, "Exit codes")
    assert "Traceback" not in err
    (folder,) = subjects.glob("P01/sessions/*")
    first = read_trial_table(folder / "01-training.parquet")[1]
    second = read_trial_table(folder / "02-no_feedback.parquet")[1]
    assert first["complete"] is True and second["complete"] is True  # they ran to their end
    assert {f["device"] for f in first["device_faults"]} >= {"di149", "sleeve"}
    carried = [f for f in second["device_faults"] if f.get("carried")]
    assert {f["device"] for f in carried} >= {"di149", "sleeve"}  # still lost at its start
    assert all(f["tick"] == 0 for f in carried)
    assert "is about to start while" in err  # the start of task 2 said so
    # and the analysis flags both trials (before: no fault anywhere in analyze's output)
    done = subprocess.run(
        [sys.executable, "-m", "xrm_teleop", "analyze", str(subjects), "--no-figures"],
        cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("device fault in P01") == 2
    report = (subjects / "analysis" / "report.md").read_text()
    assert "Device faults: 2 trial(s)" in report
    assert "## Trials recorded with a device fault" in report
    assert "sleeve: device_lost from the start" in report


# ---- item 3: TCP ---------------------------------------------------------------------------------
def test_a_whole_session_over_tcp_against_the_bus_emulator_command(tmp_path):
    emulator = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "bus-emulator", "--tcp", "127.0.0.1:0", "--quiet"],
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        banner = emulator.stdout.readline()
        (url,) = re.findall(r"--arm (dxl:socket://127\.0\.0\.1:\d+)", banner)
        subjects = tmp_path / "subjects"
        done = subprocess.run(
            [
                sys.executable, "-m", "xrm_teleop", "session", "--subject", "S01", "--input",
                "sim:sim-01", "--arm", url, "--non-interactive", "--task-seconds", "2",
                "--tasks", "training,no_feedback", "--no-rerun", "--subjects-dir", str(subjects),
            ],  # fmt: skip
            cwd=REPO, env=ENV, capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.communicate(timeout=30)
    assert done.returncode == 0, done.stderr
    assert emulator.returncode == 0  # Ctrl-C is an emulator's normal end
    for name in ("01-training.parquet", "02-no_feedback.parquet"):
        (path,) = subjects.glob(f"S01/sessions/*/{name}")
        columns, meta = read_trial_table(path)
        assert meta["complete"] is True and len(columns["tick"]) == 40
        assert meta["device_faults"] == []  # no servo lost: Nagle delayed every READ
    # Nagle's delayed ACK held back the READ after each broadcast, tick after tick; a loaded
    # test machine may still miss a reply now and then (a late tick), never most of them
    assert done.stderr.count("did not answer") <= 3, done.stderr
