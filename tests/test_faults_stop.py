"""Issue #20: every stop a person or a machine makes ends safe. Real signals to real child
processes (SIGHUP from a terminal that hangs up, SIGINT to a process group, SIGTERM), the
emergency-stop registry that makes them safe (``xrm_teleop.stops``), and the exit codes
(README, "Exit codes"). docs/reliability.md lists each attack with its measured outcome."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bus_helpers import ServedBus
from pty_helpers import ENV, REPO, Terminal, wait_until

from xrm_teleop.trial_file import journal_path, read_trial_table


def rows_so_far(subjects: Path, pattern: str = "*/sessions/*/01-training.parquet") -> int:
    for path in subjects.glob(pattern):
        try:
            return len(read_trial_table(path)[0]["tick"])
        except Exception:
            return 0
    return 0


def session_cmd(subjects: Path, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "xrm_teleop", "session", "--subject", "S01",
        "--input", "sim:sim-01", "--no-rerun", "--subjects-dir", str(subjects), *extra,
    ]  # fmt: skip


@pytest.fixture
def bus():
    b = ServedBus()
    yield b
    b.close()


@pytest.fixture
def patient_rig(tmp_path) -> Path:
    """A rig whose arm tolerates the missed replies of a heavily loaded test machine: these
    tests are about the stop, not about a silent servo (test_arm_dxl_session.py)."""
    path = tmp_path / "rig.toml"
    path.write_text("[arm]\nlost_after_ticks = 20\nlatency_timer_ms = 100\n")
    return path


# ---- item 1: SIGHUP ---------------------------------------------------------------------------
def test_a_terminal_that_hangs_up_turns_the_real_arm_off_and_leaves_a_resume_file(
    bus, tmp_path, patient_rig
):
    """The ssh connection drops mid-task: the kernel hangs up the session's terminal."""
    subjects = tmp_path / "subjects"
    cmd = session_cmd(
        subjects, "--arm", f"dxl:{bus.port}", "--non-interactive", "--task-seconds", "8",
        "--tasks", "training", "--rig", str(patient_rig),
    )  # fmt: skip
    term = Terminal(cmd)
    try:
        wait_until(lambda: bus.torque() == [1, 1, 1, 1], 60, "torque on", term.proc)
        wait_until(lambda: rows_so_far(subjects) >= 10, 30, "a flushed second", term.proc)
        term.hang_up()
        code = term.proc.wait(30)
    finally:
        term.close()
    assert code == 128 + signal.SIGHUP  # 129: stopped by SIGHUP (README, "Exit codes")
    assert bus.torque() == [0, 0, 0, 0]
    (folder,) = subjects.glob("S01/sessions/*")
    parquet = folder / "01-training.parquet"
    columns, meta = read_trial_table(parquet)
    assert meta["complete"] is False and len(columns["tick"]) >= 10
    assert "journal" not in meta and not journal_path(parquet).exists()  # closed, not killed
    # the terminal is gone: the resume line is in the session folder, and it runs
    hint = (folder / "resume.txt").read_text()
    assert "01-training.parquet" in hint and "To resume, run:" in hint
    line = hint.split("To resume, run:\n", 1)[1].strip().splitlines()[0]
    assert f"--arm dxl:{bus.port}" in line and "--tasks training" in line
    again = subprocess.run(
        shlex.split(line), cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120
    )
    assert again.returncode == 0, again.stderr
    assert bus.torque() == [0, 0, 0, 0]
    resumed = sorted(subjects.glob("S01/sessions/*"))[-1]
    assert read_trial_table(resumed / "01-training.parquet")[1]["complete"] is True
    events = (folder / "events.jsonl").read_text()
    assert "stopped by SIGHUP" in events


STOP_SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT]


@pytest.mark.parametrize("signum", STOP_SIGNALS)
def test_every_stop_signal_turns_the_real_arm_off_at_once_and_keeps_the_trial(
    bus, tmp_path, signum, patient_rig
):
    """Ctrl-C and Ctrl-\\ reach the whole process group; SIGTERM and SIGHUP come from
    kill/systemd. Before, Ctrl-\\ (SIGQUIT) killed the session with a core dump: all four
    servos kept torque on and the trial stayed a journal."""
    subjects = tmp_path / "subjects"
    cmd = session_cmd(
        subjects, "--arm", f"dxl:{bus.port}", "--non-interactive", "--task-seconds", "20",
        "--tasks", "training", "--rig", str(patient_rig),
    )  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        wait_until(lambda: bus.torque() == [1, 1, 1, 1], 60, "torque on", proc)
        wait_until(lambda: rows_so_far(subjects) >= 20, 30, "a flushed second", proc)
        if signum in (signal.SIGINT, signal.SIGQUIT):
            os.killpg(proc.pid, signum)  # as the terminal's Ctrl-C / Ctrl-\ does
        else:
            proc.send_signal(signum)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, err
    assert bus.torque() == [0, 0, 0, 0]
    (parquet,) = subjects.glob("S01/sessions/*/01-training.parquet")
    columns, meta = read_trial_table(parquet)
    assert meta["complete"] is False and len(columns["tick"]) >= 20
    assert not journal_path(parquet).exists()
    assert "To resume, run:" in err and f"--arm dxl:{bus.port}" in err
    assert "Traceback" not in err


def process_state(pid: int) -> str:
    """R, S, T (stopped) ... from /proc; "" once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return ""


def test_ctrl_z_in_a_shell_switches_the_real_arm_off_and_fg_ends_the_trial(bus, tmp_path,
                                                                            patient_rig):
    """Ctrl-Z typed at an interactive shell's job: before, the session was suspended with all
    four servos' torque on for as long as it stayed stopped, nobody at the controls, and `fg`
    went on with the trial as if nothing had happened."""
    subjects = tmp_path / "subjects"
    cmd = session_cmd(subjects, "--arm", f"dxl:{bus.port}", "--non-interactive",
                      "--task-seconds", "30", "--tasks", "training", "--rig", str(patient_rig))
    shell = Terminal(["bash", "--norc", "--noprofile", "-i"], env={**ENV, "PS1": "$ "})
    try:
        shell.send((shlex.join(cmd) + "\n").encode())
        wait_until(lambda: bus.torque() == [1, 1, 1, 1], 60, "torque on", shell.proc)
        wait_until(lambda: rows_so_far(subjects) >= 20, 30, "a flushed second", shell.proc)
        (pid,) = [
            int(p) for p in Path(f"/proc/{shell.proc.pid}/task/{shell.proc.pid}/children")
            .read_text().split()
        ]  # fmt: skip
        shell.send(b"\x1a")  # the terminal's SIGTSTP to the job
        wait_until(lambda: process_state(pid) == "T", 30, "the job stopped", shell.proc)
        time.sleep(1.0)
        assert bus.torque() == [0, 0, 0, 0]  # while it is stopped: nothing powered
        shell.send(b"fg\n")
        wait_until(lambda: process_state(pid) == "", 60, "the job's end", shell.proc)
        shell.send(b"echo exit=$?\n")
        shell.wait_for("exit=1", after="echo exit=")
    finally:
        shell.close()
    assert "exit=148" in shell.text().split("echo exit=")[-1]  # 128 + SIGTSTP (README)
    assert bus.torque() == [0, 0, 0, 0]
    (parquet,) = subjects.glob("S01/sessions/*/01-training.parquet")
    columns, meta = read_trial_table(parquet)
    assert meta["complete"] is False and len(columns["tick"]) >= 20
    assert not journal_path(parquet).exists()
    assert "To resume, run:" in shell.text() and "Traceback" not in shell.text()


# ---- the registry ---------------------------------------------------------------------------
REGISTRY_CHILD = r"""
import os, sys, time, threading
from pathlib import Path
from xrm_teleop import stops
out = Path(sys.argv[1])
mode = sys.argv[2]

def mark(name):
    def action():
        with open(out / name, "a") as fh:
            fh.write("x")
    return action

def blocks():
    threading.Event().wait()  # a write to a stuck port

def fails():
    raise OSError(5, "Input/output error")

regs = {}
order = ["a", "blocks", "fails", "b"] if mode != "reversed" else ["b", "fails", "blocks", "a"]
for name in order:
    action = {"blocks": blocks, "fails": fails}.get(name) or mark(name)
    regs[name] = stops.register(name, action)
if mode == "atexit":
    sys.exit(0)  # never unregistered: the exit runs them
with stops.installed():
    try:
        print("ready", flush=True)
        time.sleep(60)
    except KeyboardInterrupt as exc:
        (out / "interrupted").write_text(str(stops.stop_signal_of(exc)))
        time.sleep(1.0)  # a cleanup that a second signal must not cut short
        (out / "cleanup-done").write_text("1")
        for reg in regs.values():
            reg.cancel()
        sys.exit(stops.signal_exit(stops.stop_signal_of(exc)))
"""


def registry_child(tmp_path: Path, mode: str = "normal") -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", REGISTRY_CHILD, str(tmp_path), mode],
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    if mode != "atexit":
        assert proc.stdout.readline().strip() == "ready"
    return proc


@pytest.mark.parametrize("mode", ["normal", "reversed"])
@pytest.mark.parametrize("signum", STOP_SIGNALS)
def test_the_registry_runs_every_action_once_per_signal_whatever_the_others_do(
    tmp_path, signum, mode
):
    proc = registry_child(tmp_path, mode)
    os.killpg(proc.pid, signum)
    time.sleep(0.3)
    proc.send_signal(signum)  # a second Ctrl-C while the cleanup runs
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + signum, err
    assert (tmp_path / "interrupted").read_text() == str(int(signum))
    assert (tmp_path / "cleanup-done").exists()  # the second signal did not cut it short
    # both plain actions ran at each signal, whatever the blocking and the failing one did
    assert (tmp_path / "a").read_text() == "xx" and (tmp_path / "b").read_text() == "xx"
    assert "blocks: still running" in err and "fails: OSError" in err


def test_the_registry_runs_what_is_still_registered_at_exit(tmp_path):
    proc = registry_child(tmp_path, "atexit")
    proc.communicate(timeout=30)
    assert (tmp_path / "a").read_text() == "x" and (tmp_path / "b").read_text() == "x"


def test_nohup_keeps_sighup_ignored(tmp_path):
    code = (
        "import signal, sys\n"
        "signal.signal(signal.SIGHUP, signal.SIG_IGN)\n"  # what nohup does before exec
        "from xrm_teleop import stops\n"
        "with stops.installed():\n"
        "    print(signal.getsignal(signal.SIGHUP) == signal.SIG_IGN,\n"
        "          signal.getsignal(signal.SIGTERM) == stops._handler)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.stdout.split() == ["True", "True"]


def test_no_device_touches_signal_or_atexit():
    """The registry is the only place: a device that installs its own handler would again
    depend on who installed last (issue #25)."""
    offenders = []
    for path in (REPO / "xrm_teleop").rglob("*.py"):
        if path.name == "stops.py":
            continue
        text = path.read_text()
        for needle in ("signal.signal(", "atexit.register(", "signal.getsignal("):
            if needle in text:
                offenders.append(f"{path.relative_to(REPO)}: {needle}")
    assert offenders == []


# ---- the output goes away: a closed pipe (`| tee log` killed, `| head`) -------------------
def test_a_session_whose_output_pipe_closes_goes_on_to_its_end(tmp_path):
    """`xrm-teleop session ... 2>&1 | tee log` and the tee dies: every write to the pipe
    fails with EPIPE. Before, rich turned the first one into SystemExit(1) at the end of
    the training: exit 1, no weights.npz, no resume line or file, the other tasks never ran."""
    subjects = tmp_path / "subjects"
    cmd = session_cmd(subjects, "--non-interactive", "--clock", "realtime", "--task-seconds",
                      "3", "--tasks", "training,no_feedback")  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    try:
        wait_until(lambda: rows_so_far(subjects) >= 10, 60, "a flushed second", proc)
        assert proc.stdout is not None
        proc.stdout.close()  # the reader goes away
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0  # the session's own end: the output is not the record
    (folder,) = subjects.glob("S01/sessions/*")
    for name in ("01-training.parquet", "02-no_feedback.parquet"):
        assert read_trial_table(folder / name)[1]["complete"] is True
    assert (folder / "weights.npz").exists()


def test_a_study_whose_output_pipe_closes_finishes_and_writes_its_analysis(tmp_path):
    """`xrm-teleop study ... | head`: before, the progress bar's first write after the reader
    had gone was SystemExit(1): exit 1 after the sessions, and no analysis."""
    out = tmp_path / "study"
    proc = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "study", "--n", "2", "--workers", "2",
         "--task-seconds", "6", "--no-rerun", "--out", str(out)],
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True,
    )  # fmt: skip
    try:
        wait_until(lambda: list(out.glob("**/*.parquet.journal")), 180, "a session", proc)
        assert proc.stdout is not None and proc.stderr is not None
        proc.stdout.close()
        proc.stderr.close()
        code = proc.wait(300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert code == 0
    assert (out / "analysis" / "report.md").exists()


# ---- item 12: the live view dies mid-session ------------------------------------------------
def test_a_live_view_that_dies_mid_session_is_a_warning_and_the_session_goes_on(tmp_path):
    from xrm_teleop.errors import DeviceError
    from xrm_teleop.experiment.viewer import rerun_binary

    try:
        rerun_binary()
    except DeviceError:
        pytest.skip("needs the rerun viewer binary")
    subjects = tmp_path / "subjects"
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "session", "--subject", "S01", "--input",
         "sim:sim-03", "--non-interactive", "--subjects-dir", str(subjects), "--task-seconds",
         "4", "--tasks", "training,no_feedback", "--clock", "realtime", "--live", "web"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        seen = ""
        while "live view: http" not in seen:
            line = proc.stderr.readline()
            assert line, f"no live view started: {seen}"
            seen += line
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        (viewer,) = [int(pid) for pid in children]
        wait_until(
            lambda: rows_so_far(subjects, "*/sessions/*/01-training.parquet") >= 10,
            60, "the first trial under way", proc,
        )  # fmt: skip
        os.kill(viewer, signal.SIGKILL)  # the viewer dies (closed, crashed, OOM-killed)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err  # the review tool is not the record: not a fault
    assert "live view: the rerun viewer" in err and "stopped answering" in err
    (folder,) = subjects.glob("S01/sessions/*")
    warnings = [
        e for e in map(json.loads, (folder / "events.jsonl").read_text().splitlines())
        if e["kind"] == "warning" and "stopped answering" in e["message"]
    ]  # fmt: skip
    assert len(warnings) == 1 and warnings[0]["task"] == "training"
    for name in ("01-training.parquet", "02-no_feedback.parquet"):
        assert read_trial_table(folder / name)[1]["complete"] is True


# ---- item 1: SIGHUP in every command that holds a device ------------------------------------
@pytest.mark.parametrize(
    "argv, banner",
    [
        (["bus-emulator"], "AX bus emulator"),
        (["bus-emulator", "--tcp", "127.0.0.1:0"], "AX bus emulator"),
        (["sleeve-emulator"], "sleeve emulator running"),
        (["di149-emulator"], "DI-149 emulator running"),
    ],
    ids=["bus-pty", "bus-tcp", "sleeve", "di149"],
)
def test_an_emulator_whose_terminal_hangs_up_ends_cleanly(argv, banner):
    """Its status line is on the terminal that goes away: the end is still its normal one."""
    term = Terminal([sys.executable, "-m", "xrm_teleop", *argv])
    try:
        term.wait_for(banner)
        time.sleep(1.2)  # a status line or two
        term.hang_up()
        code = term.proc.wait(30)
    finally:
        term.close()
    assert code == 0  # an emulator's normal end (README, "Exit codes"); a traceback gives 1


@pytest.mark.parametrize("command", ["sweep", "calibrate"])
def test_sweep_and_calibrate_on_the_real_arm_end_with_torque_off_on_a_hang_up(
    bus, command, patient_rig
):
    argv = {
        "sweep": ["sweep", "--arm", f"dxl:{bus.port}", "--seconds", "60"],
        "calibrate": ["calibrate", "--arm", f"dxl:{bus.port}", "--range-seconds", "60"],
    }[command] + ["--rig", str(patient_rig)]
    term = Terminal([sys.executable, "-m", "xrm_teleop", *argv])
    try:
        if command == "sweep":
            wait_until(lambda: bus.torque() == [1, 1, 1, 1], 60, "torque on", term.proc)
        else:
            term.wait_for("move each joint by hand")
        time.sleep(2.5)
        term.hang_up()
        code = term.proc.wait(30)
    finally:
        term.close()
    assert code == 128 + signal.SIGHUP
    assert bus.torque() == [0, 0, 0, 0]
