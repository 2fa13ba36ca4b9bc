"""A tuned task in a whole session: the bundled protocol, its table, its .rrd, its analysis."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_recording import rrd_chunks

from xrm_teleop.analysis import compute_analysis
from xrm_teleop.assets import bundled_protocols
from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.protocol import Protocol, TaskSpec, load_protocol
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.feedback_signals import SIGNAL_CODES, TOO_EARLY, TOO_LATE
from xrm_teleop.paper import TASK_PREDICTIVE, TASK_TRAINING, TASK_TUNED, TASKS
from xrm_teleop.predict.horde import horde_path
from xrm_teleop.predict.tuning import TuningConfig
from xrm_teleop.trial_file import read_trial_file
from xrm_teleop.trial_table import COLUMN_NAMES, TUNING_COLUMNS

TUNED_NAMES = tuple(c[0] for c in TUNING_COLUMNS)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    subjects = tmp_path_factory.mktemp("tuned")
    result = run_session(
        SessionOptions(
            subject="sim-03",
            input_spec="sim:sim-03",
            subjects_dir=subjects,
            seed=1,
            non_interactive=True,
            task_seconds=45.0,
            quiet=True,
            protocol_path="tuned-feedback",
        )
    )
    return result


def test_the_bundled_protocol_is_found_by_name_and_is_what_the_issue_asks():
    assert "tuned-feedback" in bundled_protocols()
    p = load_protocol("tuned-feedback")
    assert [t.kind for t in p.tasks] == [TASK_TRAINING, TASK_PREDICTIVE, TASK_TUNED]
    assert p.counterbalance == "latin" and p.learner.gamma in p.learner.gammas
    # the rule that settled fastest over near and far starts (docs/tuned-feedback.md)
    assert p.tuning.rule == "model" == TuningConfig().rule
    orders = {tuple(t.kind for t in p.task_order(f"S0{i}")) for i in (1, 2)}
    assert orders == {
        (TASK_TRAINING, TASK_PREDICTIVE, TASK_TUNED),
        (TASK_TRAINING, TASK_TUNED, TASK_PREDICTIVE),
    }


def test_the_paper_protocol_is_untouched():
    assert [t.kind for t in Protocol().tasks] == list(TASKS)
    assert TASK_TUNED not in TASKS


def test_a_tuned_task_needs_training_before_it():
    with pytest.raises(ConfigError, match="tuned feedback needs a training task"):
        Protocol(tasks=[TaskSpec(TASK_TUNED), TaskSpec(TASK_TRAINING)]).validate()


def test_only_the_tuned_trial_has_the_tuning_columns(session):
    by_task = {t.task: read_trial_file(t.parquet) for t in session.trials}
    assert set(by_task) == {TASK_TRAINING, TASK_PREDICTIVE, TASK_TUNED}
    for task, trial in by_task.items():
        names = tuple(trial.columns)
        if task == TASK_TUNED:
            assert names == (*COLUMN_NAMES, *TUNED_NAMES)
        else:
            assert names == COLUMN_NAMES
    tuned = by_task[TASK_TUNED]
    signal = tuned.columns["feedback_signal"]
    codes = {SIGNAL_CODES[TOO_EARLY], SIGNAL_CODES[TOO_LATE]}
    assert np.count_nonzero(signal) > 0 and set(np.unique(signal[signal > 0])) <= codes
    gammas = load_protocol("tuned-feedback").learner.gammas
    assert set(np.unique(tuned.columns["tuned_gamma"])) <= set(gammas)
    on = tuned.columns["tactor_shoulder"] > 0
    assert np.array_equal(on, tuned.columns["tuned_forecast"] > tuned.columns["tuned_threshold"])
    meta = tuned.metadata
    assert meta["feedback"] == "tuned" and meta["tuning"]["rule"] == "model"
    assert meta["preferred_lead_s"] == 0.68
    start = meta["tuning"]["start_threshold"]
    assert start == pytest.approx(by_task[TASK_PREDICTIVE].metadata["feedback_threshold"])


def test_each_signal_the_policy_took_is_an_event(session):
    folder = session.folder
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    tuned = next(t for t in session.trials if t.task == TASK_TUNED)
    signal = read_trial_file(tuned.parquet).columns["feedback_signal"]
    mine = [e for e in events if e["kind"] == "feedback_signal" and e["task"] == TASK_TUNED]
    # an event on the last tick is taken in on the tick after it, which never comes
    assert np.count_nonzero(signal) in (len(mine), len(mine) - 1)
    assert all(e["data"]["source"] == "input" for e in mine)


def test_the_horde_is_saved_beside_the_weights(session):
    assert horde_path(session.folder / "weights.npz").is_file()


def test_the_rrd_of_the_tuned_trial_shows_the_tuned_cue(session):
    tuned = next(t for t in session.trials if t.task == TASK_TUNED)
    chunks = rrd_chunks(tuned.rrd)
    for entity in ("/tuning/forecast", "/tuning/threshold", "/tuning/gamma", "/tuning/signal"):
        assert entity in chunks, entity
    predictive = next(t for t in session.trials if t.task == TASK_PREDICTIVE)
    assert not any(e.startswith("/tuning") for e in rrd_chunks(predictive.rrd))


def test_analysis_reports_leads_preferences_and_signals(session):
    result = compute_analysis(session.folder)
    rows = {r.task: r.values for r in result.rows}
    for task in (TASK_PREDICTIVE, TASK_TUNED):
        assert 0.0 < rows[task]["median_cue_lead_s"] < 3.0
        assert rows[task]["preferred_lead_s"] == 0.68
        lead_error = abs(rows[task]["median_cue_lead_s"] - 0.68)
        assert rows[task]["lead_error_s"] == pytest.approx(lead_error)
    assert rows[TASK_TUNED]["n_feedback_signals"] > 0
    assert rows[TASK_PREDICTIVE]["n_feedback_signals"] == 0


def test_resuming_the_tuned_task_loads_the_horde(session, tmp_path):
    result = run_session(
        SessionOptions(
            subject="sim-03",
            input_spec="sim:sim-03",
            subjects_dir=tmp_path,
            seed=1,
            non_interactive=True,
            task_seconds=5.0,
            rerun=False,
            quiet=True,
            protocol_path="tuned-feedback",
            tasks=(TASK_TUNED,),
            weights=session.folder / "weights.npz",
        )
    )
    assert [t.task for t in result.trials] == [TASK_TUNED]


def test_without_gammas_the_tuned_task_says_what_to_set(tmp_path):
    proto = load_protocol("tuned-feedback")
    proto = dataclasses.replace(proto, learner=dataclasses.replace(proto.learner, gammas=()))
    with pytest.raises(ConfigError, match="learner.gammas: a tuned task reads"):
        run_session(
            SessionOptions(
                subject="sim-03",
                input_spec="sim:sim-03",
                subjects_dir=tmp_path,
                non_interactive=True,
                task_seconds=2.0,
                rerun=False,
                quiet=True,
            ),
            protocol=proto,
        )
