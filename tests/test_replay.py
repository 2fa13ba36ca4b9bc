"""Tests for offline evaluation and re-learning (experiment/replay.py, cli/replay.py)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from trial_fixtures import session_metadata

from xrm_teleop.cli.replay import add_arguments, run
from xrm_teleop.errors import DataError
from xrm_teleop.experiment.recording import TrialRecorder
from xrm_teleop.experiment.replay import (
    discounted_return,
    evaluate,
    frozen_predictions,
    read_trial,
    relearn,
    replay_trial,
)
from xrm_teleop.predict.learner import Learner, LearnerConfig
from xrm_teleop.signals import Cue, JointCommand, ServoReadings, StickSample


def sweep(n: int, seed: int) -> list[ServoReadings]:
    """Shoulder sweeping between walls at 380 and 650; pressing a wall raises load."""
    rng = np.random.default_rng(seed)
    out, p, v = [], 512.0, 6.0
    for _ in range(n):
        p += v
        pressed = p < 380 or p > 650
        p = float(np.clip(p, 370, 660))
        if pressed and rng.random() < 0.15:
            v = -v
        speed = int(abs(v) * 10) | (0x400 if v < 0 else 0)
        load = int((600 if pressed else 30) + rng.integers(0, 40))
        out.append(
            ServoReadings(
                position=(int(p), 512, 512, 512),
                speed=(speed, 0, 0, 0),
                load=(load, 0, 0, 0),
                voltage=(120,) * 4,
                temperature=(30,) * 4,
                moving=(True,) * 4,
                goal=(int(p), 512, 512, 512),
                contact=pressed,
                torque_nm=(0.0,) * 4,
            )
        )
    return out


def write_trial(path, learner: Learner, task: str, training: bool, n: int, seed: int):
    """The trial ``learner`` would record on a sweep, written by the session's recorder."""
    learner.start_task(training)
    meta = session_metadata(task, learner=learner)
    recorder = TrialRecorder(path, meta, rerun=False, min_free_bytes=None)
    for t, r in enumerate(sweep(n, seed)):
        pred = learner.step(r)
        recorder.log(t, t * 0.05, StickSample(), JointCommand(0, 0.0), r, pred, Cue(), False)
    cols = {name: np.array(values) for name, values in recorder.columns().items()}
    recorder.close(True)
    return cols


def replay_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_discounted_return_matches_its_definition():
    rng = np.random.default_rng(0)
    tau = rng.integers(0, 1024, 60).astype(float)
    g = discounted_return(tau, 0.9)
    for t in range(60):
        expected = sum(0.9**k * tau[t + 1 + k] for k in range(60 - t - 1))
        assert g[t] == pytest.approx(expected, rel=1e-12)
    assert g[-1] == 0.0


def test_evaluate_lead_time_misses_and_false_alarms():
    n = 200
    contact = np.zeros(n, dtype=bool)
    contact[50:60] = True
    contact[150:156] = True
    load = np.where(contact, 700, 20).astype(np.int16)
    cols = {"contact": contact, "shoulder_load": load}
    pred = np.zeros(n)
    pred[40:61] = 1000.0  # warns 10 ticks (0.5 s) before the first contact
    pred[100:106] = 1000.0  # no contact within 1 s: a false alarm
    m = evaluate(cols, pred, 0.92, 900.0, "sum", period_s=0.05, window_s=1.0)
    assert m["contacts"] == 2
    assert m["warned"] == 1
    assert m["missed"] == 1
    assert m["lead_mean_s"] == pytest.approx(0.5)
    assert m["crossings"] == 2
    assert m["false_alarms"] == 1
    exact = evaluate(cols, m["return"], 0.92, 900.0, "sum")
    assert exact["rmse"] == 0.0
    assert exact["rmse_all"] == 0.0
    scaled = evaluate(cols, m["return"] * 0.08, 0.92, 72.0, "load")
    assert scaled["rmse"] == pytest.approx(0.0, abs=1e-9)
    # an alarm held on from 2 s before contact until it is a warning with a 2 s lead
    held = np.zeros(n)
    held[110:152] = 1000.0
    m = evaluate(cols, held, 0.92, 900.0, "sum", period_s=0.05, window_s=1.0)
    assert m["warned"] == 1
    assert m["lead_mean_s"] == pytest.approx(2.0)
    assert m["false_alarms"] == 0


def test_rmse_leaves_out_the_truncated_tail():
    n = 300
    cols = {"shoulder_load": np.full(n, 100, dtype=np.int16)}
    true_value = np.full(n, 100 / (1 - 0.92))  # the untruncated return of a constant load
    m = evaluate(cols, true_value, 0.92, 900.0, "sum")
    assert m["truncated_rows"] == 56  # 0.92**56 < 0.01 <= 0.92**55
    assert m["rmse"] < 0.01 * true_value[0] < m["rmse_all"]


def test_relearn_with_logged_settings_reproduces_the_training_trial(tmp_path):
    cols = write_trial(tmp_path / "training.parquet", Learner(), "training", True, 1200, 1)
    logged = read_trial(tmp_path / "training.parquet")
    read, meta = logged.columns, logged.metadata
    assert meta["gamma"] == 0.92
    assert meta["task"] == "training"
    np.testing.assert_allclose(relearn(LearnerConfig(), read), cols["prediction"], atol=1e-9)


def test_frozen_predictions_are_what_a_task_without_learning_logs(tmp_path):
    learner = Learner()
    write_trial(tmp_path / "training.parquet", learner, "training", True, 1200, 1)
    trained = learner.weights.copy()
    cols = write_trial(tmp_path / "predictive.parquet", learner, "predictive", False, 600, 2)
    read = read_trial(tmp_path / "predictive.parquet").columns
    np.testing.assert_allclose(frozen_predictions(read, learner), cols["prediction"], atol=1e-9)
    assert np.array_equal(learner.weights, trained)  # nothing learned on the way


def test_replay_prints_a_table_and_writes_a_png(tmp_path, capsys):
    trial = tmp_path / "training.parquet"
    write_trial(trial, Learner(), "training", True, 1500, 2)
    png = tmp_path / "out" / "replay.png"
    assert (
        run(replay_args(str(trial), "--alpha", "0.1,0.3", "--scale", "load", "--plot", str(png)))
        == 0
    )
    out = capsys.readouterr().out
    assert "logged" in out
    assert "a=0.3" in out
    assert "a=0.1" in out
    assert "learned online" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replay_of_a_test_task_checks_weights_and_trains_variants_on_the_training_trial(
    tmp_path, capsys
):
    lr = Learner()
    write_trial(tmp_path / "01_training.parquet", lr, "training", True, 1500, 3)
    lr.save(tmp_path / "weights.npz")
    trial = tmp_path / "04_predictive.parquet"
    write_trial(trial, lr, "predictive", False, 800, 4)
    assert run(replay_args(str(trial), "--gamma", "0.9")) == 0
    out = capsys.readouterr().out
    assert "max |diff| vs logged = 0" in out
    assert "trained on 01_training.parquet" in out
    assert trial.with_suffix(".replay.png").exists()


def test_replay_missing_file_is_refused_naming_it(tmp_path, capsys):
    with pytest.raises(SystemExit):
        replay_args(str(tmp_path / "nope.parquet"), "--no-plot")
    assert "nope.parquet: file not found" in capsys.readouterr().err
    with pytest.raises(DataError, match="not found"):  # the library says so too
        replay_trial(tmp_path / "nope.parquet")


def test_default_threshold_is_the_sessions_logged_predictive_one():
    from xrm_teleop.experiment.replay import default_threshold

    meta = {
        "prediction_scale": "sum",
        "thresholds": {"training": 650.0, "reactive": 204.0, "predictive": 2548.0},
        "feedback_threshold": 204.0,
    }
    assert default_threshold("sum", 0.92, meta) == 2548.0
    assert default_threshold("load", 0.92, meta) == pytest.approx(
        900 * 0.08
    )  # other scale: paper's, converted
    assert default_threshold("sum", 0.92, {}) == 900.0


def test_a_contact_and_an_alarm_on_from_tick_0_are_onsets_as_in_analysis():
    """One definition of an onset (trial_table.rising_edges): a run on at tick 0 starts there."""
    from xrm_teleop.trial_table import rising_edges

    n = 40
    contact = np.zeros(n, dtype=bool)
    contact[:5] = True  # touching from the first tick
    contact[20:25] = True
    cols = {"contact": contact, "shoulder_load": np.where(contact, 700, 20).astype(np.int16)}
    pred = np.zeros(n)
    pred[:3] = 1000.0  # the alarm on from the first tick
    m = evaluate(cols, pred, 0.92, 900.0, "sum", period_s=0.05, window_s=0.1)
    assert m["contacts"] == len(rising_edges(contact)) == 2
    assert m["crossings"] == len(rising_edges(pred > 900.0)) == 1
    assert (m["warned"], m["missed"]) == (1, 1)  # the first with a lead of 0 s
    assert m["lead_mean_s"] == 0.0
