"""A person at the console in a tuned task (tmux): the feedback keys, their count, the record.

Skipped where tmux is not installed (as ``test_console_tmux.py``, whose Terminal it uses).
"""

from __future__ import annotations

import json

import numpy as np
from test_console_tmux import pytestmark, session_command, terminal  # noqa: F401

from xrm_teleop.feedback_signals import CONSOLE_KEYS_TEXT, SIGNAL_CODES, TOO_EARLY, TOO_LATE
from xrm_teleop.trial_file import read_trial_file


def test_a_person_sends_both_signals_from_the_keyboard_and_sees_them_counted(
    tmp_path, terminal  # noqa: F811
):
    t = terminal(
        session_command(
            tmp_path,
            "T07",
            "--protocol",
            "tuned-feedback",
            "--tasks",
            "training,tuned",
            "--task-seconds",
            "20",
        )
    )
    t.wait_for("Enter or s to start")
    t.keys("Enter")  # training: nothing to judge, no feedback keys shown
    t.wait_for("task 2: tuned", timeout=60)
    # the keys are on screen before the task starts (it waits for the Enter below); the header
    # and the keys are drawn one after the other, so a busy machine can show one without the
    # other for a moment
    screen = t.wait_for(CONSOLE_KEYS_TEXT)
    assert "task 2: tuned" in screen
    t.keys("Enter")
    t.wait_for("signals")
    t.keys("e")
    t.wait_for("signals 1: too early 1, too late 0")
    t.keys("e")
    t.keys("l")
    screen = t.wait_for("signals 3: too early 2, too late 1, approve 0, disapprove 0")
    assert f"feedback: {CONSOLE_KEYS_TEXT}" in screen  # and during it
    screen = t.wait_for("EXIT=", timeout=60)
    assert "EXIT=0" in screen
    summary = " ".join(screen.split())  # rich wraps the end line at its own width
    assert "feedback signals: too early 2, too late 1, approve 0, disapprove 0" in summary
    folder = next((tmp_path / "T07" / "sessions").iterdir())
    signal = read_trial_file(folder / "02-tuned.parquet").columns["feedback_signal"]
    taken = signal[signal > 0].tolist()
    assert taken == [SIGNAL_CODES[TOO_EARLY]] * 2 + [SIGNAL_CODES[TOO_LATE]]
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    sent = [e for e in events if e["kind"] == "feedback_signal"]
    assert [(e["data"]["signal"], e["data"]["source"], e["task"]) for e in sent] == [
        (TOO_EARLY, "console", "tuned"),
        (TOO_EARLY, "console", "tuned"),
        (TOO_LATE, "console", "tuned"),
    ]
    assert np.all(np.diff(np.flatnonzero(signal)) >= 0)
