"""Issue #20, item 4: a stop (Ctrl-C at the terminal, SIGTERM, SIGHUP) ends a whole study or
power run within seconds: nothing queued starts, the running sessions close incomplete, and
the resume line it prints runs what is not complete into the same folder."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pytest
from pty_helpers import CLI, ENV, REPO, resume_line, wait_until

from xrm_teleop.trial_file import journal_path, read_trial_table


def start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *argv], cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True,
    )  # fmt: skip


def journals(out: Path) -> list[Path]:
    return list(out.glob("**/sessions/*/*.parquet.journal"))


def stop_when_two_run(proc: subprocess.Popen, out: Path, signum: int) -> tuple[str, str, float]:
    """Both workers inside a trial (a journal each), the other jobs queued: the stop."""
    wait_until(lambda: len(journals(out)) >= 2, 180, "two sessions running", proc)
    t0 = time.monotonic()
    if signum == signal.SIGINT:
        os.killpg(proc.pid, signum)  # the terminal's Ctrl-C: the study and its workers
    else:
        proc.send_signal(signum)  # kill / a hang-up: the study alone
    out_text, err = proc.communicate(timeout=120)
    return out_text, err, time.monotonic() - t0


def sessions_of(out: Path) -> list[Path]:
    return sorted(out.glob("**/subjects/*/sessions/*"))


@pytest.mark.parametrize(
    "signum",
    [signal.SIGINT, signal.SIGTERM, pytest.param(signal.SIGHUP, marks=pytest.mark.slow)],
)
def test_a_stopped_study_starts_nothing_queued_and_resumes_where_it_stopped(tmp_path, signum):
    out = tmp_path / "study"
    argv = ["study", "--n", "3", "--workers", "2", "--task-seconds", "60", "--no-rerun",
            "--out", str(out)]  # fmt: skip
    proc = start(argv)
    try:
        text, err, took = stop_when_two_run(proc, out, signum)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    print(f"{signal.Signals(signum).name}: the study ended {took:.1f} s after the stop")
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err
    # the two running sessions closed incomplete (plain tables), the two queued never began
    running = sessions_of(out)
    assert len(running) == 2
    for session in running:  # each stopped in a task: that table incomplete, none a journal
        tables = sorted(session.glob("*.parquet"))
        assert read_trial_table(tables[-1])[1]["complete"] is False
        assert not [t for t in tables if journal_path(t).exists()]
    assert "0 of 3 sessions complete" in err and "not started: sim-03" in err
    assert (out / "resume.txt").read_text().strip().endswith(f"--resume {out.resolve()}")
    if signum != signal.SIGINT:
        return
    # the line it printed, run as it is: the three sessions, complete, in the same folder
    line = resume_line(err)
    again = subprocess.run(
        shlex.split(line) + ["--no-analysis"], cwd=REPO, env=ENV, capture_output=True,
        text=True, timeout=600,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert "3 sessions" in again.stdout
    complete = {
        s.parent.parent.name
        for s in sessions_of(out)
        if all(read_trial_table(t)[1]["complete"] for t in s.glob("*.parquet"))
        and len(list(s.glob("*.parquet"))) == 4
    }
    assert complete == {"sim-01", "sim-02", "sim-03"}


def test_resume_refuses_settings_of_its_own(tmp_path):
    done = subprocess.run(
        [*CLI, "study", "--resume", str(tmp_path), "--n", "3"], cwd=REPO, env=ENV,
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 1 and "drop --n" in done.stderr
    done = subprocess.run(
        [*CLI, "study", "--resume", str(tmp_path)], cwd=REPO, env=ENV, capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 1 and "no plan.json there" in done.stderr, done.stderr


@pytest.mark.parametrize("resume", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_a_stopped_power_run_keeps_the_finished_replicates_and_resumes_the_rest(tmp_path, resume):
    out = tmp_path / "power"
    argv = ["power", "--n", "2", "--replicates", "3", "--task-seconds", "20", "--workers", "2",
            "--out", str(out)]  # fmt: skip
    proc = start(argv)
    try:
        text, err, took = stop_when_two_run(proc, out, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    print(f"power: ended {took:.1f} s after SIGTERM")
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "replicate studies complete" in err
    assert not journals(out)  # every running session closed its table
    assert not (out / "power.csv").exists()
    if not resume:
        return
    again = subprocess.run(
        shlex.split(resume_line(err)), cwd=REPO, env=ENV, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert "3 studies" in again.stdout and (out / "power.csv").exists()
