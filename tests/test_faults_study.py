"""Issue #20, item 4: a stop (Ctrl-C at the terminal, SIGTERM, SIGHUP, SIGQUIT) ends a whole
study or power run within seconds, also on a Dask cluster and when the terminal hangs up:
nothing queued starts, the running sessions close incomplete, and the resume line it prints
runs what is not complete into the same folder."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pytest
from pty_helpers import CLI, ENV, REPO, Terminal, resume_line, wait_until

from xrm_teleop.trial_file import journal_path, read_trial_table


def start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *argv], cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True,
    )  # fmt: skip


def journals(out: Path) -> list[Path]:
    return list(out.glob("**/sessions/*/*.parquet.journal"))


def stop_when_two_run(argv: list[str], out: Path, signum: int) -> tuple[int, str, float]:
    """``xrm-teleop ARGV``, stopped by ``signum`` once both workers are inside a trial (a
    journal each) and the other jobs queued: (exit status, stderr, seconds to the end)."""
    proc = start(argv)
    try:
        wait_until(lambda: len(journals(out)) >= 2, 180, "two sessions running", proc)
        t0 = time.monotonic()
        if signum in (signal.SIGINT, signal.SIGQUIT):
            os.killpg(proc.pid, signum)  # the terminal's Ctrl-C or Ctrl-\: study and workers
        else:
            proc.send_signal(signum)  # kill / a hang-up: the study alone
        _, err = proc.communicate(timeout=120)
        return proc.returncode, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def sessions_of(out: Path) -> list[Path]:
    return sorted(out.glob("**/subjects/*/sessions/*"))


@pytest.mark.parametrize(
    "signum",
    [
        signal.SIGINT,
        signal.SIGTERM,
        pytest.param(signal.SIGHUP, marks=pytest.mark.slow),
        pytest.param(signal.SIGQUIT, marks=pytest.mark.slow),
    ],
)
def test_a_stopped_study_starts_nothing_queued_and_resumes_where_it_stopped(tmp_path, signum):
    out = tmp_path / "study"
    argv = ["study", "--n", "3", "--workers", "2", "--task-seconds", "60", "--no-rerun",
            "--out", str(out)]  # fmt: skip
    code, err, took = stop_when_two_run(argv, out, signum)
    print(f"{signal.Signals(signum).name}: the study ended {took:.1f} s after the stop")
    assert code == 128 + signum, err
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
    # complete now: neither the stop nor the line that resumed it is left behind
    assert not (out / "resume.txt").exists() and not (out / "stop.json").exists()
    complete = {
        s.parent.parent.name
        for s in sessions_of(out)
        if all(read_trial_table(t)[1]["complete"] for t in s.glob("*.parquet"))
        and len(list(s.glob("*.parquet"))) == 4
    }
    assert complete == {"sim-01", "sim-02", "sim-03"}


def assert_stopped_in_two_running_sessions(out: Path, err: str) -> None:
    """The two running sessions closed incomplete (plain tables, no journal), the third never
    began, and the line that resumes it all in ``out/resume.txt``, with no traceback."""
    assert "Traceback" not in err, err
    running = sessions_of(out)
    assert len(running) == 2
    for session in running:
        tables = sorted(session.glob("*.parquet"))
        assert read_trial_table(tables[-1])[1]["complete"] is False
    assert not journals(out)
    hint = (out / "resume.txt").read_text()
    assert "closed incomplete, their ticks kept: sim-01, sim-02" in hint
    assert "not started: sim-03" in hint and f"--resume {out.resolve()}" in hint
    assert (out / "progress.jsonl").exists()  # what --resume reads


def test_a_study_whose_terminal_hangs_up_stops_within_seconds_and_says_how_to_resume(tmp_path):
    """The ssh connection drops: the kernel hangs up the study's terminal, whose foreground
    process group holds the study, its workers and multiprocessing's resource tracker."""
    out = tmp_path / "study"
    err_path = tmp_path / "stderr.txt"
    argv = ["study", "--n", "3", "--workers", "2", "--task-seconds", "60", "--no-rerun",
            "--out", str(out)]  # fmt: skip
    with err_path.open("w") as err_file:
        term = Terminal([*CLI, *argv], stderr=err_file)
        try:
            wait_until(lambda: len(journals(out)) >= 2, 180, "two sessions running", term.proc)
            t0 = time.monotonic()
            term.hang_up()
            code = term.proc.wait(60)
            took = time.monotonic() - t0
        finally:
            term.close()
    print(f"hang-up: the study ended {took:.1f} s after it")
    # before: the progress bar's EIO replaced the stop (no resume.txt, no progress.jsonl,
    # 18 s), and the SIGHUPed resource tracker filled stderr with KeyError tracebacks
    assert code == 128 + signal.SIGHUP
    assert_stopped_in_two_running_sessions(out, err_path.read_text())


def test_a_study_on_dask_stops_its_running_sessions_within_seconds(tmp_path):
    """A real local Dask cluster in processes of its own, as a lab's would be: no signal
    reaches its workers, and Dask cannot stop a task it has started."""
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "study"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        argv = ["study", "--n", "3", "--dask", cluster.scheduler_address, "--task-seconds",
                "60", "--no-rerun", "--out", str(out)]  # fmt: skip
        code, err, took = stop_when_two_run(argv, out, signal.SIGINT)
        print(f"dask: the study ended {took:.1f} s after Ctrl-C")
        # before: "not started: sim-01, sim-02, sim-03" at once, while both sessions ran on
        # to their end on the cluster after the study had exited
        assert code == 128 + signal.SIGINT, err
        assert_stopped_in_two_running_sessions(out, err)
        tables = sorted(out.glob("**/sessions/*/*.parquet"))
        time.sleep(2.0)  # ten times the jobs' look at stop.json
        assert sorted(out.glob("**/sessions/*/*.parquet")) == tables  # nothing ran on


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
    code, err, took = stop_when_two_run(argv, out, signal.SIGTERM)
    print(f"power: ended {took:.1f} s after SIGTERM")
    assert code == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "replicate studies complete" in err
    assert "closed incomplete, their ticks kept: n=2 replicate" in err  # the two running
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
