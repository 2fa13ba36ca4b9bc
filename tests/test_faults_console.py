"""Issue #20, items 6-8: stops at the experimenter console, typed in a real terminal (a pty
that is the session's controlling terminal: Ctrl-C is the tty's own SIGINT). What is kept,
what is listed, the resume line (run, each time), and the exit code of q / a / Ctrl-C."""

from __future__ import annotations

import csv
import os
import shlex
import tomllib
from pathlib import Path

from pty_helpers import CLI, Terminal, resume_line

from xrm_teleop.predict.learner import Learner
from xrm_teleop.trial_file import read_trial_table

CTRL_C, ESC = b"\x03", b"\x1b"
START = "Enter or s to start"


def person(subjects: Path, *extra: str) -> list[str]:
    """A session with a person at the keyboard (the terminal's own keys)."""
    return [*CLI, "session", "--subject", "P01", "--input", "keyboard", "--no-rerun",
            "--subjects-dir", str(subjects), "--tactors", "none", *extra]  # fmt: skip


def the_session(subjects: Path, subject: str = "P01") -> Path:
    return sorted((subjects / subject / "sessions").iterdir())[-1]


def listed(text: str) -> str:
    """What the end of the session says it kept (the 'Kept in' line and the table lines)."""
    kept = text.rsplit("Kept in", 1)[1].split("To resume", 1)[0]
    return kept + text.rsplit("To resume", 1)[1]


def run_to_the_end(cmd: list[str], tasks: int, questionnaire: bool = False) -> Terminal:
    """Start every task with s (and skip each questionnaire with Esc) until it exits."""
    t = Terminal(cmd)
    for n in range(1, tasks + 1):
        t.wait_for(START, count=n)
        t.send(b"s")
        if questionnaire:
            t.wait_for("1/6 Mental demand", count=n)
            t.send(ESC)
    return t


# ---- item 7 -------------------------------------------------------------------------------------
def test_ctrl_c_at_the_first_start_prompt_writes_and_lists_nothing(tmp_path):
    subjects = tmp_path / "subjects"
    t = Terminal(person(subjects, "--task-seconds", "1", "--tasks", "training,no_feedback"))
    try:
        t.wait_for(START)
        t.send(CTRL_C)
        assert t.wait() == 130
    finally:
        t.close()
    folder = the_session(subjects)
    assert not (folder / "weights.npz").exists()  # before: untrained weights were written
    assert not list(folder.glob("*.parquet"))
    text = t.text()
    assert "nothing yet" in text and ".parquet" not in listed(text).split("To resume")[0]
    assert "Traceback" not in text
    again = run_to_the_end(shlex.split(resume_line(text)), tasks=2)
    try:
        assert again.wait() == 0
    finally:
        again.close()


def test_ctrl_c_at_a_later_start_prompt_lists_only_the_trials_on_disk(tmp_path):
    subjects = tmp_path / "subjects"
    t = Terminal(
        person(subjects, "--task-seconds", "1", "--tasks", "training,no_feedback,reactive")
    )
    try:
        t.wait_for(START)
        t.send(b"s")
        t.wait_for(START, count=2)  # task 2's prompt: nothing of it recorded yet
        t.send(CTRL_C)
        assert t.wait() == 130
    finally:
        t.close()
    folder = the_session(subjects)
    assert sorted(p.name for p in folder.glob("*.parquet")) == ["01-training.parquet"]
    text = t.text()
    kept = listed(text)
    assert "01-training.parquet (20 ticks)" in kept
    assert "02-" not in kept.split("To resume")[0]  # before: "02-... 100 ticks INCOMPLETE"
    line = resume_line(text)
    assert "--tasks no_feedback,reactive" in line and "--weights" in line
    again = run_to_the_end(shlex.split(line), tasks=2)
    try:
        assert again.wait() == 0
    finally:
        again.close()


# ---- item 6 -------------------------------------------------------------------------------------
def test_ctrl_c_in_the_questionnaire_keeps_the_training_and_the_answers_typed(tmp_path):
    protocol = tmp_path / "tlx.toml"
    protocol.write_text('[questionnaire]\nkind = "nasa-tlx"\n')
    subjects = tmp_path / "subjects"
    cmd = person(subjects, "--task-seconds", "2", "--protocol", str(protocol))
    t = Terminal(cmd)
    try:
        t.wait_for(START)
        t.send(b"s")
        t.wait_for("1/6 Mental demand")
        t.send(b"40\r")
        t.wait_for("2/6 Physical demand")
        t.send(b"5")
        t.send(CTRL_C)
        assert t.wait() == 130
    finally:
        t.close()
    folder = the_session(subjects)
    # the training is kept: weights with their calibration, saved before the questionnaire
    learner = Learner.load(folder / "weights.npz")
    assert learner.saved_metadata["extra"]["calibration"]["reactive"] > 0
    assert read_trial_table(folder / "01-training.parquet")[1]["complete"] is True
    # the answer typed so far is kept, marked interrupted (the half-typed 5 is not an answer)
    with open(folder / "workload.csv", newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    assert (row["task"], row["answered"], row["mental"], row["physical"]) == (
        "training", "interrupted", "40", ""
    )
    record = tomllib.loads((folder / "session.toml").read_text())
    assert record["workload"]["training"]["answered"] == "interrupted"
    # the resume line runs: the three test tasks on the trained weights (before: refused,
    # "predictive feedback needs trained weights")
    line = resume_line(t.text())
    assert "--weights" in line and "training" not in line.split("--tasks ", 1)[1].split()[0]
    again = run_to_the_end(shlex.split(line), tasks=3, questionnaire=True)
    try:
        assert again.wait() == 0, again.text()[-2000:]
    finally:
        again.close()
    resumed = the_session(subjects)
    assert resumed != folder
    tables = sorted(p.name for p in resumed.glob("*.parquet"))
    assert len(tables) == 3 and any("predictive" in name for name in tables)


# ---- item 8: the exit codes of q / a / Ctrl-C ---------------------------------------------------
def test_q_exits_0_even_after_an_aborted_task(tmp_path):
    subjects = tmp_path / "subjects"
    t = Terminal(person(subjects, "--task-seconds", "30", "--tasks", "training,no_feedback"))
    try:
        t.wait_for(START)
        t.send(b"s")
        t.wait_for("time left")
        t.send(b"a")  # abort task 1: kept, incomplete; the next task comes
        t.wait_for(START, count=2)
        t.send(b"q")
        assert t.wait() == 0  # before: 1
    finally:
        t.close()
    text = t.text()
    assert "INCOMPLETE (kept)" in text
    assert "--tasks training,no_feedback" in resume_line(text)  # the aborted one again


def test_an_aborted_task_then_the_rest_run_exits_0(tmp_path):
    subjects = tmp_path / "subjects"
    t = Terminal(person(subjects, "--task-seconds", "30", "--tasks", "training,no_feedback"))
    try:
        t.wait_for(START)
        t.send(b"s")
        t.wait_for("time left")
        t.send(b"a")
        t.wait_for(START, count=2)
        t.send(b"s")
        t.wait_for("time left", after="task 2: no_feedback")
        t.send(b"a")
        assert t.wait() == 0
    finally:
        t.close()
    assert "To resume" in t.text()  # both aborted trials can be run again


def test_ctrl_c_during_a_task_exits_130_and_a_usage_error_2(tmp_path):
    subjects = tmp_path / "subjects"
    t = Terminal(person(subjects, "--task-seconds", "30", "--tasks", "training"))
    try:
        t.wait_for(START)
        t.send(b"s")
        t.wait_for("time left")
        t.send(CTRL_C)
        assert t.wait() == 130
    finally:
        t.close()
    assert read_trial_table(the_session(subjects) / "01-training.parquet")[1]["complete"] is False
    usage = Terminal([*CLI, "session", "--subject", "P01", "--no-such-option"])
    try:
        assert usage.wait() == 2
    finally:
        usage.close()


def test_refusals_exit_2_for_the_command_line_and_1_for_a_file(tmp_path):
    """README, "Exit codes": an option's bad value is the command line's (2), like an unknown
    option; a bad value in a file is found after it (1). Neither writes anything."""
    import subprocess

    from pty_helpers import ENV, REPO

    rig = tmp_path / "rig.toml"
    rig.write_text("[di149]\nstale_s = 1e9\n")
    subjects = tmp_path / "subjects"
    base = [*CLI, "session", "--subject", "P01", "--subjects-dir", str(subjects)]
    for extra, code in (
        (["--task-seconds", "inf"], 2),
        (["--rig", str(tmp_path / "fifo.toml")], 2),
        (["--rig", str(rig)], 1),
    ):
        if "fifo" in extra[-1]:
            os.mkfifo(extra[-1])
        done = subprocess.run(
            [*base, *extra], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=60
        )
        assert done.returncode == code, (extra, done.stderr)
        assert "Traceback" not in done.stderr and not subjects.exists()
