"""What a person at the controls meets: the keys do what the help says, the resume line pastes,
typos are answered with the valid names, marks from any source are events, and the
thresholds are calibrated by default."""

from __future__ import annotations

import io
import json
import shlex
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from rich.console import Console

from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.console import ExperimenterConsole
from xrm_teleop.experiment.protocol import Protocol
from xrm_teleop.experiment.session import Session, SessionOptions, run_session
from xrm_teleop.signals import BUTTON_MARK
from xrm_teleop.sim.loop import make_rig, run_trial


class Keys:
    """Key presses fed to the console, one per poll (as a terminal would deliver them)."""

    def __init__(self, script: dict[int, str]) -> None:
        self.script = script
        self.polls = 0

    def take_chars(self) -> str:
        self.polls += 1
        return self.script.get(self.polls, "")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def keyed_console(script: dict[int, str]) -> ExperimenterConsole:
    console = ExperimenterConsole(
        interactive=False, console=Console(file=io.StringIO(), width=100, force_terminal=False)
    )
    console.interactive = True  # pytest's stdin is not a terminal: the keys come from the script
    console.keys = Keys(script)
    return console


def options(tmp_path: Path, **kw) -> SessionOptions:
    base = dict(
        subject="P01",
        input_spec="sim:sim-02",
        subjects_dir=tmp_path,
        clock="fast",
        non_interactive=True,
        task_seconds=2.0,
        rerun=False,
        quiet=True,
    )
    base.update(kw)
    return SessionOptions(**base)


def events_of(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


def test_q_mid_task_finishes_the_task_then_stops_the_session(tmp_path):
    console = keyed_console({5: "q"})  # pressed during the first task
    result = run_session(options(tmp_path), console=console)
    assert [t.task for t in result.trials] == ["training"]
    assert result.trials[0].complete  # the task ran to its end: "quit after this task"
    assert result.trials[0].ticks == 40
    assert result.quit
    assert not result.complete
    assert not result.interrupted
    kinds = [e["kind"] for e in events_of(result.folder)]
    assert "quit" in kinds
    assert sorted(p.name for p in result.folder.glob("*.parquet")) == ["01-training.parquet"]


def test_q_at_the_start_prompt_records_no_trial(tmp_path):
    console = keyed_console({})
    console.wait_for_start = lambda task: task.kind != "no_feedback"  # q before task 2
    result = run_session(options(tmp_path, non_interactive=False), console=console)
    assert [t.task for t in result.trials] == ["training"]
    assert not (result.folder / "02-no_feedback.parquet").exists()
    assert result.quit
    assert not result.complete


def test_an_empty_trial_is_never_complete():
    rig = make_rig(_Still())
    outcome = run_trial(rig, 0)
    assert outcome.ticks == 0
    assert not outcome.complete
    assert rig.recorder.complete is False


class _Still:
    applies_deadzone = False
    felt_tactors = None

    def __init__(self, buttons_at: set[int] | None = None) -> None:
        self.buttons_at = buttons_at or set()
        self.k = 0

    def read(self, now_s):
        from xrm_teleop.signals import StickSample

        buttons = BUTTON_MARK if self.k in self.buttons_at else 0
        self.k += 1
        return StickSample(0.0, 0.0, buttons, now_s)

    def begin_task(self, task, instructions="", arm_view=None):
        pass

    def close(self):
        pass


def test_a_mark_button_held_for_several_ticks_is_one_mark_event():
    rig = make_rig(_Still(buttons_at={3, 4, 5, 9}))
    run_trial(rig, 12)
    marks = [e for e in rig.events.events if e.kind == "mark"]
    assert [e.tick for e in marks] == [3, 9]
    assert marks[0].data["source"] == "input"


def test_task_seconds_shorter_than_a_tick_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="at least one control tick"):
        run_session(options(tmp_path, task_seconds=0.001))
    assert not (tmp_path / "P01" / "sessions").exists()


def test_a_tasks_typo_lists_the_valid_task_names(tmp_path):
    with pytest.raises(ConfigError, match="its tasks: training, no_feedback, reactive, predictive"):
        run_session(options(tmp_path, tasks=("trainig",)))


def test_an_unknown_input_lists_every_kind_including_sim(tmp_path):
    with pytest.raises(ConfigError, match=r"known: gamepad.*di149.*sim\[:PROFILE\]"):
        run_session(options(tmp_path, input_spec="joystik"))


def test_sessions_calibrate_thresholds_by_default(tmp_path):
    result = run_session(options(tmp_path, task_seconds=20.0, tasks=("training", "predictive")))
    meta = json.loads(pq.read_schema(result.trials[1].parquet).metadata[b"xrm_teleop"])
    assert Protocol().thresholds == "auto"
    assert meta["threshold_source"] == "auto"
    assert meta["feedback_threshold"] == pytest.approx(result.calibration.predictive)


def test_a_fixed_predictive_threshold_below_free_space_predictions_is_announced(tmp_path):
    protocol = Protocol(thresholds="paper")
    result = run_session(
        options(tmp_path, task_seconds=20.0, tasks=("training", "predictive")), protocol=protocol
    )
    warnings = [e for e in events_of(result.folder) if e["kind"] == "warning"]
    said = [w for w in warnings if "below the median free-space prediction" in w["message"]]
    assert len(said) == 1
    assert said[0]["task"] == "training"  # said before the predictive task starts
    assert said[0]["data"]["threshold"] == 900.0
    assert said[0]["data"]["calibrated"] == pytest.approx(result.calibration.predictive)


def test_too_short_a_training_falls_back_to_the_paper_thresholds_with_a_warning(tmp_path):
    result = run_session(options(tmp_path, task_seconds=1.0, tasks=("training", "reactive")))
    meta = json.loads(pq.read_schema(result.trials[1].parquet).metadata[b"xrm_teleop"])
    assert meta["threshold_source"] == "paper"
    assert meta["feedback_threshold"] == 420.0
    messages = [e["message"] for e in events_of(result.folder) if e["kind"] == "warning"]
    assert any("the paper's thresholds are used" in m for m in messages)


def test_the_resume_line_is_one_pasteable_command_with_every_option(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/nowhere/xrm-teleop"])  # not on PATH, does not exist
    rig_file = tmp_path / "my rig.toml"  # a space: the line must quote it
    rig_file.write_text("")
    protocol = tmp_path / "latin.toml"  # --order-index places a subject in a counterbalancing
    protocol.write_text('counterbalance = "latin"\n')
    opts = options(
        tmp_path,
        rig_path=rig_file,
        protocol_path=str(protocol),
        rerun=False,
        order_index=2,
        seed=5,
        tasks=("training", "no_feedback"),
    )
    session = Session(opts)
    result = session.run()
    result.trials.pop()  # as if no_feedback had not been run
    result.interrupted = True
    hint = session.resume_hint(result)
    line = hint.splitlines()[-1].strip()
    argv = shlex.split(line)
    assert argv[:3] == [sys.executable, "-m", "xrm_teleop"]
    again = parsed_options(argv[3:])
    assert again.tasks == ("no_feedback",)
    assert again.weights == (result.folder / "weights.npz").resolve()
    assert again.rig_path == rig_file.resolve()
    assert same_session(again, opts)
    # pasted into a shell, it runs and finishes the session's remaining task
    run = subprocess.run(line, shell=True, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    resumed = sorted((tmp_path / "P01" / "sessions").iterdir())[-1]
    assert [p.name for p in resumed.glob("*.parquet")] == ["01-no_feedback.parquet"]


# Options a resume line does not carry, and why; every other option of `session` must survive
# the round trip (test_the_resume_line_round_trips_every_option).
NOT_CARRIED = {
    "help": "not an option of the session",
    "live": "a viewer for this command, ended with it; a resume starts none unasked",
    "check": "a dry run of the arm, not a session",
}
# What a resume changes on purpose: the tasks left, the weights trained so far. What no
# option of the command line sets (the library's own): not compared.
RESUMED = ("tasks", "weights")
LIBRARY_ONLY = ("quiet", "profile", "live")


def parsed_options(argv: list[str]) -> SessionOptions:
    """``xrm-teleop ARGV`` as the command line turns it into a session."""
    from xrm_teleop.cli import build_parser
    from xrm_teleop.cli.session import session_options

    return session_options(build_parser("session").parse_args(argv))


def same_session(a: SessionOptions, b: SessionOptions) -> bool:
    """Equal in every field but the resumed ones, paths compared resolved."""
    import dataclasses

    def norm(name: str, v):
        if name in ("subjects_dir", "rig_path", "protocol_path") and v is not None:
            path = Path(v)  # a bundled protocol's name stays a name
            return str(path.resolve()) if path.suffix or path.parent != Path(".") else str(v)
        return v

    return all(
        norm(f.name, getattr(a, f.name)) == norm(f.name, getattr(b, f.name))
        for f in dataclasses.fields(SessionOptions)
        if f.name not in RESUMED + LIBRARY_ONLY
    )


def test_the_resume_line_round_trips_every_option(tmp_path, monkeypatch):
    """Every option of `session` set away from its default, the resume line parsed back by
    the command line itself: the same session, but for the tasks left and the weights."""
    from xrm_teleop.cli import build_parser
    from xrm_teleop.experiment.session import SessionResult

    monkeypatch.setattr(sys, "argv", ["/nowhere/xrm-teleop"])
    rig_file, protocol = tmp_path / "my rig.toml", tmp_path / "a protocol.toml"
    rig_file.write_text("")
    protocol.write_text('name = "mine"\ncounterbalance = "latin"\n')
    weights = tmp_path / "w.npz"
    weights.write_bytes(b"")  # the command line refuses weights that are not there
    given = {
        "--subject": "P02",
        "--input": "SIM:sim-02",
        "--tactors": "none,audio",
        "--protocol": str(protocol),
        "--subjects-dir": str(tmp_path / "subjects"),
        "--seed": "5",
        "--clock": "realtime",
        "--non-interactive": None,
        "--task-seconds": "2.5",
        "--tasks": "training,no_feedback,reactive",
        "--weights": str(weights),
        "--view": None,
        "--no-rerun": None,
        "--rig": str(rig_file),
        "--order-index": "2",
        "--arm": "dxl:/dev/ttyUSB9",
        "--baud": "57600",
    }
    argv = ["session"] + [t for k, v in given.items() for t in (k, v) if t is not None]
    session_parser = build_parser("session")._subparsers._group_actions[0].choices["session"]
    dests = {a.dest for a in session_parser._actions}
    covered = {a.dest for a in session_parser._actions if set(a.option_strings) & set(given)}
    assert dests - covered == set(NOT_CARRIED), "a new option: set it above or say why not"
    options = parsed_options(argv)
    session = Session(options)
    folder = tmp_path / "subjects" / "P02" / "sessions" / "x"
    line = session.resume_command(SessionResult(folder), ["no_feedback", "reactive"])
    again = parsed_options(shlex.split(line)[3:])  # after `python -m xrm_teleop`
    assert again.tasks == ("no_feedback", "reactive")
    assert again.weights == weights.resolve()  # no training left to run: its weights go on
    assert same_session(again, options)
    for name, value in (("input_spec", "SIM:sim-02"), ("seed", 5), ("view", True)):
        assert getattr(again, name) == value  # and not a default that happens to match


def test_commands_print_no_native_library_chatter():
    run = subprocess.run(
        [sys.executable, "-m", "xrm_teleop", "sweep", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0
    assert run.stdout.startswith("usage: xrm-teleop sweep")
    assert "pybullet build time" not in run.stdout + run.stderr
    verbose = subprocess.run(
        [sys.executable, "-m", "xrm_teleop", "-v", "sweep", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "pybullet build time" in verbose.stderr  # kept for -v, in the debug log
