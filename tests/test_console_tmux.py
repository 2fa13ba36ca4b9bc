"""A person at the console, in a real terminal: tmux runs the session, send-keys types,
capture-pane reads the screen. Skipped where tmux is not installed."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from tmux_helpers import Terminals

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux")


@pytest.fixture
def terminal():
    opened = Terminals()
    yield opened
    opened.close()


def session_command(subjects: Path, subject: str, *extra: str) -> str:
    return (
        f"{sys.executable} -m xrm_teleop session --subject {subject} --input keyboard "
        f"--subjects-dir {subjects} --no-rerun --tactors none " + " ".join(extra)
    )


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


def test_keyboard_session_every_key_does_what_the_help_says(tmp_path, terminal):
    t = terminal(
        session_command(tmp_path, "T01", "--task-seconds", "15", "--tasks", "training,no_feedback")
    )
    screen = t.wait_for("Enter or s to start")
    assert "arrows ←/→ move the active joint: tap = nudge" in screen
    assert "switch joint" in screen
    assert "q stop after this task" in screen
    # --tactors none in a task with feedback: said, not silent
    assert "tactors: none - the subject feels nothing in this feedback task" in screen
    t.keys("Enter")
    t.wait_for("time left")
    for _ in range(12):  # hold left: the terminal repeats the arrow
        t.keys("Left")
        time.sleep(0.05)
    t.keys("m")
    t.keys("p")
    t.wait_for("[PAUSED]")
    t.keys("p")
    t.keys("q")
    t.wait_for("[stopping after this task]")
    screen = t.wait_for("EXIT=", timeout=30)
    assert "EXIT=0" in screen  # stopped on purpose after a complete task
    assert "task training: 300 of 300 ticks, complete" in screen
    assert "To resume, run:" in screen
    assert "time left" not in screen  # the live table is gone: a clean end of screen
    folder = next((tmp_path / "T01" / "sessions").iterdir())
    kinds = [e["kind"] for e in events(folder)]
    for kind in ("mark", "pause", "resume", "quit"):
        assert kind in kinds
    assert not (folder / "02-no_feedback.parquet").exists()
    shoulder = pq.read_table(folder / "01-training.parquet").column("shoulder_position")
    assert max(shoulder.to_pylist()) > shoulder[0].as_py() + 20  # the arrows moved the arm


def test_ctrl_c_leaves_a_clean_screen_and_a_resume_line_that_runs(tmp_path, terminal):
    t = terminal(
        session_command(tmp_path, "T02", "--task-seconds", "30", "--tasks", "training,no_feedback")
    )
    t.wait_for("Enter or s to start")
    t.keys("s")
    t.wait_for("time left")
    time.sleep(1.0)
    t.keys("C-c")
    screen = t.wait_for("EXIT=")
    assert "EXIT=130" in screen  # 128 + SIGINT (README, "Exit codes")
    assert "INCOMPLETE (kept)" in screen
    assert "time left" not in screen  # no stale live table
    assert screen.count("01-training.parquet") == 1, screen  # what was kept, said once
    lines = [line for line in screen.splitlines() if line.strip()]
    resume = lines[lines.index(next(x for x in lines if x.startswith("To resume"))) + 1].strip()
    assert "--tasks training,no_feedback" in resume
    assert "--task-seconds 30" in resume
    # pasted as it is, it starts the session again (here: asks to start the first task)
    again = terminal(resume)
    again.wait_for("Enter or s to start")
    again.keys("q")
    assert "EXIT=0" in again.wait_for("EXIT=")
