"""Workload after each task: asked by keys, stored per task, missing (not zero) when not asked,
and tabulated per condition by analyze."""

from __future__ import annotations

import csv
import io
import math
import tomllib
from pathlib import Path

import pytest
from rich.console import Console

from xrm_teleop.analysis import analyze_path
from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.console import ExperimenterConsole
from xrm_teleop.experiment.protocol import Protocol, protocol_from_mapping
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.questionnaire import (
    NASA_TLX,
    PROS_TLX,
    QuestionnaireConfig,
    WorkloadAnswers,
    parse_score,
)


class TypedKeys:
    """Keys as a terminal delivers them: a few characters per read."""

    def __init__(self, text: str) -> None:
        self.chunks = [text[i : i + 2] for i in range(0, len(text), 2)]

    def take_chars(self) -> str:
        return self.chunks.pop(0) if self.chunks else ""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def answering_console(text: str) -> tuple[ExperimenterConsole, io.StringIO]:
    out = io.StringIO()
    console = ExperimenterConsole(
        interactive=False, console=Console(file=out, width=100, force_terminal=False)
    )
    console.keys = TypedKeys(text)
    return console, out


def test_ratings_are_echoed_edited_refused_when_not_a_rating_and_skippable():
    # mental 55; physical "7", backspace, 30; temporal "abc" (refused, letters echoed), 150
    # (refused) then 40; performance skipped with Enter; effort 10; frustration: Esc skips
    console, out = answering_console("55\r7\x7f30\rabc\r150\r40\r\r10\r\x1b")
    task = Protocol().tasks[2]
    answers = console.ask_workload("S01", task, "nasa-tlx")
    assert answers.scores == {
        "mental": 55.0,
        "physical": 30.0,
        "temporal": 40.0,
        "performance": None,
        "effort": 10.0,
        "frustration": None,
    }
    assert answers.answered == "console"
    assert answers.index == pytest.approx((55 + 30 + 40 + 10) / 4)
    shown = out.getvalue()
    assert "1/6 Mental demand" in shown
    assert "> abc\n  'abc' is not a rating: type a number from 0 to 100" in shown  # as typed
    assert "'150' is not a rating" in shown
    assert "> (skipped)" in shown  # Enter alone, said so
    assert "(skipped the rest)" in shown
    assert "4 of 6 subscales answered: this task's index is partial" in shown
    assert answers.partial and answers.rated == 4
    row = answers.row(NASA_TLX)
    assert (row["subscales_rated"], row["partial"]) == ("4/6", "yes")


def test_nothing_answered_is_recorded_as_skipped_with_no_index():
    console, _ = answering_console("\x1b")
    answers = console.ask_workload("S01", Protocol().tasks[0], "pros-tlx")
    assert answers.answered == "skipped"
    assert set(answers.scores) == {item.name for item in PROS_TLX}
    assert all(v is None for v in answers.scores.values())
    assert math.isnan(answers.index)


def test_scores_parse_strictly():
    assert parse_score(" 35 ") == 35.0
    assert parse_score("") is None
    for bad in ("-1", "101", "x"):
        with pytest.raises(ValueError):
            parse_score(bad)


def test_the_protocol_names_a_bad_questionnaire():
    with pytest.raises(ConfigError, match="questionnaire.kind"):
        protocol_from_mapping({"questionnaire": {"kind": "sus"}}).validate()
    assert len(QuestionnaireConfig("nasa-tlx").items) == 6
    assert len(QuestionnaireConfig("pros-tlx").items) == 8
    assert Protocol().questionnaire.kind == "none"  # the paper asked none


def _protocol(kind: str) -> Protocol:
    p = protocol_from_mapping({"questionnaire": {"kind": kind}})
    p.validate()
    return p


def _rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "workload.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_person_is_asked_after_every_task_and_it_is_kept_twice(tmp_path):
    # keyboard input in a test: the "person" is a scripted console on a real session
    console, _ = answering_console("20\r30\r40\r50\r60\r70\r" * 2)
    console.interactive = True
    opts = SessionOptions(
        subject="W01",
        input_spec="sim:sim-03",
        subjects_dir=tmp_path,
        clock="fast",
        task_seconds=1.0,
        rerun=False,
        quiet=True,
        tasks=("training", "no_feedback"),
        non_interactive=True,
    )
    result = run_session(opts, protocol=_protocol("nasa-tlx"), console=console)
    rows = _rows(result.folder)
    # a simulated subject at the controls is never asked, even with a console
    assert [r["answered"] for r in rows] == ["simulated subject", "simulated subject"]
    assert all(r[item.name] == "" for r in rows for item in NASA_TLX)
    assert all(r["index"] == "" for r in rows)


def test_answers_reach_workload_csv_and_session_toml(tmp_path):
    from xrm_teleop.experiment import session as session_module

    console, _ = answering_console("")  # no keys during the tasks
    typed = iter(["20\r30\r40\r50\r60\r70\r", "\x1b"])  # after task 1, after task 2
    real_ask = console.ask_workload

    def ask(*args):
        console.keys = TypedKeys(next(typed))  # the person answers once the task is over
        return real_ask(*args)

    console.ask_workload = ask
    opts = SessionOptions(
        subject="W02",
        input_spec="sim:sim-03",
        subjects_dir=tmp_path,
        clock="fast",
        task_seconds=1.0,
        rerun=False,
        quiet=True,
        tasks=("training", "no_feedback"),
    )
    console.interactive = True
    console.wait_for_start = lambda task: True
    session = session_module.Session(opts, protocol=_protocol("nasa-tlx"), console=console)
    session.simulated_subject = False  # as for a person: asked at the console
    result = session.run()
    rows = _rows(result.folder)
    assert [(r["subject"], r["task"], r["answered"]) for r in rows] == [
        ("W02", "training", "console"),
        ("W02", "no_feedback", "skipped"),
    ]
    assert rows[0]["mental"] == "20"
    assert rows[0]["frustration"] == "70"
    assert (rows[0]["subscales_rated"], rows[0]["partial"]) == ("6/6", "no")
    assert (rows[1]["subscales_rated"], rows[1]["partial"]) == ("0/6", "no")
    assert float(rows[0]["index"]) == pytest.approx(45.0)
    assert rows[0]["utc"]
    toml = tomllib.loads((result.folder / "session.toml").read_text())
    assert toml["workload"]["training"]["scores"]["effort"] == 60.0
    assert toml["workload"]["no_feedback"]["answered"] == "skipped"


def _write_workload(
    session: Path, subject: str, ratings: dict[str, float | None], rated: int = len(NASA_TLX)
) -> None:
    from xrm_teleop.questionnaire import append_answers

    for task, value in ratings.items():
        scores = {item.name: value if n < rated else None for n, item in enumerate(NASA_TLX)}
        why = "console" if value is not None else "non-interactive"
        append_answers(session, WorkloadAnswers(subject, task, "nasa-tlx", why, scores))


def test_analyze_tabulates_workload_per_condition_with_paired_tests(tmp_path):
    for k, subject in enumerate(("A01", "A02", "A03", "A04")):
        result = run_session(
            SessionOptions(
                subject=subject,
                input_spec="sim:sim-02",
                subjects_dir=tmp_path / "subjects",
                clock="fast",
                task_seconds=2.0,
                rerun=False,
                quiet=True,
                non_interactive=True,
                seed=k,
            )
        )
        _write_workload(
            result.folder,
            subject,
            {
                "no_feedback": 70.0 + k,
                "reactive": 50.0 - k,
                "predictive": 30.0 + 2 * k,
                "training": None,
            },
        )
    # a fifth subject rated one subscale of six after reactive: a partial index, flagged
    result = run_session(
        SessionOptions(
            subject="A05",
            input_spec="sim:sim-02",
            subjects_dir=tmp_path / "subjects",
            clock="fast",
            task_seconds=2.0,
            rerun=False,
            quiet=True,
            non_interactive=True,
        )
    )
    _write_workload(result.folder, "A05", {"reactive": 95.0}, rated=1)
    analysis = analyze_path(tmp_path, figures=False)
    w = analysis.workload
    assert w is not None
    assert w.answered == 12
    assert w.missing == 4  # the training rows: missing, not zero
    assert w.partial == ["A05 reactive: 1/6 subscales"]
    assert set(w.stats.conditions) == {"no_feedback", "reactive", "predictive"}
    assert w.stats.conditions["reactive"].mean == pytest.approx(48.5)
    test = w.stats.comparison("predictive", "reactive")
    assert test.n == 4
    assert test.t_p < 0.05
    report = analysis.report_path.read_text()
    assert "## Workload (nasa-tlx)" in report
    assert "12 task(s) rated, 4 recorded without ratings" in report
    assert "**1 partial index(es)**" in report and "A05 reactive: 1/6 subscales" in report
    import json

    stats = json.loads((analysis.out_dir / "stats.json").read_text())
    assert stats["workload"]["measure"].startswith("nasa-tlx index")
