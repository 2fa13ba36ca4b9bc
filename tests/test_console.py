"""The experimenter console: live bars, keys, and what it prints around each task."""

import io
from pathlib import Path

from rich.console import Console

from xrm_teleop.experiment.console import ExperimenterConsole, bar
from xrm_teleop.experiment.session import SessionOptions, run_session


def test_bar_marks_the_threshold_and_turns_red_above_it():
    below, above = bar(300, 1023, 420, width=20), bar(600, 1023, 420, width=20)
    assert "|" in below.plain
    assert "|" in above.plain
    assert str(below.style) == "green"
    assert str(above.style) == "red"


def test_console_shows_task_countdown_bars_and_keys_act(tmp_path, monkeypatch):
    out = io.StringIO()
    console = ExperimenterConsole(
        interactive=False, console=Console(file=out, width=100, force_terminal=False)
    )
    opts = SessionOptions(
        subject="C1",
        input_spec="sim:sim-02",
        subjects_dir=Path(tmp_path),
        clock="fast",
        non_interactive=True,
        task_seconds=1.0,
        quiet=True,
        tasks=("training", "reactive"),
    )
    run_session(opts, console=console)
    text = out.getvalue()
    for needle in (
        "task 1: training",
        "task 2: reactive",
        "time left",
        "load",
        "prediction",
        "tactors",
        "active joint",
        "Blindfold",
        "task reactive: 20 of 20 ticks, complete",
    ):
        assert needle in text, needle

    # keys, fed through the same poll the loop calls every tick
    class Keys:
        def __init__(self, keys):
            self.keys = list(keys)

        def take_chars(self):
            return self.keys.pop(0) if self.keys else ""

    console.interactive = True
    console.keys = Keys(["p", "p", "m", "a"])
    session = console.session
    session.control.abort = False
    events = []
    session.events.subscribe(lambda e: events.append(e.kind))
    for _ in range(4):
        console.poll()
    assert events == ["pause", "resume", "mark", "abort"]
    assert session.control.abort


def test_with_stderr_in_a_file_each_task_leaves_its_table_and_a_clean_summary_line(tmp_path):
    import re
    import subprocess
    import sys

    err = tmp_path / "err.txt"
    with open(err, "w") as fh:
        done = subprocess.run(
            [sys.executable, "-m", "xrm_teleop", "session", "--subject", "R1", "--input",
             "sim:sim-02", "--subjects-dir", str(tmp_path), "--task-seconds", "1", "--tasks",
             "training,reactive", "--no-rerun"],
            stderr=fh, stdout=subprocess.DEVNULL, timeout=300,
        )
    assert done.returncode == 0
    text = err.read_text()
    # the summary starts its own line (it followed 61 spaces of the last table line)
    assert re.search(r"^task training: 20 of 20 ticks, complete$", text, re.MULTILINE), text
    assert re.search(r"^task reactive: 20 of 20 ticks, complete$", text, re.MULTILINE), text
    assert text.count("time left") == 2  # each task's last table, once, as the record
    assert not re.search(r" {20,}\S", text), text  # no padding run into the next text
    assert "\x1b[" not in text  # and no cursor movements in a file


def test_the_resume_line_keeps_the_live_view(tmp_path):
    from xrm_teleop.experiment.rerun_log import LiveTarget
    from xrm_teleop.experiment.session import Session, SessionResult

    url = "rerun+http://127.0.0.1:9876/proxy"
    for mode, flags in (("web", ["--live", "web"]), ("auto", ["--live"])):
        opts = SessionOptions(subject="C2", input_spec="sim:sim-02", subjects_dir=tmp_path,
                              live=LiveTarget(url, mode=mode))
        line = Session(opts).resume_command(SessionResult(tmp_path / "x"), ["reactive"])
        words = line.split()
        at = words.index("--live")
        assert words[at : at + len(flags)] == flags
        if mode == "auto":  # bare --live: the next word is another option
            assert at + 1 == len(words) or words[at + 1].startswith("--")
