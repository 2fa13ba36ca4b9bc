"""Whole sessions: files, folders, IDs, and what survives Ctrl-C, SIGTERM and SIGKILL."""

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.experiment.folders import check_writable
from xrm_teleop.experiment.recording import repair_trials
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.trial_file import read_trial_table

TASKS = ["training", "no_feedback", "reactive", "predictive"]


def _options(tmp_path, **kw):
    base = dict(
        subject="S01",
        input_spec="sim:sim-01",
        subjects_dir=tmp_path / "subjects",
        clock="fast",
        non_interactive=True,
        task_seconds=1.0,
        quiet=True,
    )
    base.update(kw)
    return SessionOptions(**base)


def _rrd_entities(path: Path) -> set[str]:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {
            c.to_record_batch().schema.metadata[b"rerun:entity_path"].decode()
            for c in RrdReader(path).stream()
        }


def test_session_writes_every_file_readable_by_pyarrow_and_rerun(tmp_path):
    result = run_session(_options(tmp_path))
    folder = result.folder
    assert result.complete
    assert folder.parent.name == "sessions"
    assert folder.parent.parent.name == "S01"
    names = sorted(p.name for p in folder.iterdir())
    for i, task in enumerate(TASKS, start=1):
        assert f"{i:02d}-{task}.parquet" in names
        assert f"{i:02d}-{task}.rrd" in names
    assert {"session.toml", "weights.npz", "events.jsonl"} <= set(names)
    assert (folder.parent.parent / "profile.toml").exists()
    table = pq.read_table(folder / "04-predictive.parquet")
    assert table.num_rows == 20
    import json

    meta = json.loads(table.schema.metadata[b"xrm_teleop"])
    assert meta["complete"] is True
    assert meta["task"] == "predictive"
    assert meta["alpha"] == 0.1
    assert meta["gamma"] == 0.92
    assert meta["prediction_scale"] in ("sum", "load")
    assert meta["thresholds"]["predictive"] == 900.0
    assert meta["seed"] == 0
    entities = _rrd_entities(folder / "01-training.rrd")
    assert {
        "/servos/load_signed",
        "/learner/prediction",
        "/tactors/intensity",
        "/events",
        "/arm/joints/shoulder",
    } <= entities
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    assert [e["kind"] for e in events].count("task_start") == 4
    import tomllib

    toml = tomllib.loads((folder / "session.toml").read_text())
    assert toml["task_order"] == TASKS
    assert toml["seed"] == 0
    assert "pybullet" in toml["versions"]
    assert toml["protocol"]["learner"]["gamma"] == 0.92


def test_second_session_gets_a_new_folder_and_bad_ids_are_refused(tmp_path):
    a = run_session(_options(tmp_path, tasks=("training",)))
    b = run_session(_options(tmp_path, tasks=("training",)))
    assert a.folder != b.folder
    assert a.folder.exists()
    assert b.folder.exists()
    assert (a.folder / "01-training.parquet").exists()
    for bad in ("../x", "", "a/b", "-x", "x" * 65, "名前"):
        with pytest.raises(ConfigError, match="subject ID"):
            run_session(_options(tmp_path, subject=bad))


def test_unwritable_or_full_destination_is_refused(tmp_path):
    with pytest.raises(DataError, match="MB free"):
        check_writable(tmp_path, need_bytes=1 << 62)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    # a clear DataError naming the folder and what to do, never a raw OSError
    with pytest.raises(DataError, match=r"cannot create the recording folder .*file/sub"):
        run_session(_options(tmp_path, subjects_dir=blocker / "sub"))


def _spawn_session(tmp_path, seconds=30):
    code = (
        "import sys; from xrm_teleop.cli import main; "
        "sys.exit(main(['session', '--subject', 'K1', '--input', 'sim:sim-01', "
        f"'--subjects-dir', {str(tmp_path)!r}, "
        f"'--clock', 'realtime', '--non-interactive', '--task-seconds', '{seconds}']))"
    )
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    return subprocess.Popen(
        [sys.executable, "-c", code],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_rows(tmp_path, min_rows=20, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for f in tmp_path.glob("K1/sessions/*/01-training.parquet"):
            try:  # while the trial runs its rows are in the journal beside the table
                if len(read_trial_table(f)[0]["tick"]) >= min_rows:
                    return f
            except Exception:
                pass
        time.sleep(0.1)
    raise AssertionError("the session never flushed rows")


def test_sigkill_mid_task_leaves_flushed_rows_readable(tmp_path):
    proc = _spawn_session(tmp_path)
    try:
        path = _wait_for_rows(tmp_path, 30)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    columns, meta = read_trial_table(path)
    assert len(columns["tick"]) >= 30
    assert meta["complete"] is False
    ticks = columns["tick"].tolist()
    assert ticks == list(range(len(ticks)))  # every tick up to the flush, none missing
    assert path.with_suffix(".rrd").exists()
    # the next view/analyze/replay consolidates it: then pyarrow alone reads every row
    assert repair_trials(path.parent) == [path]
    table = pq.read_table(path)
    assert table.column("tick").to_pylist() == ticks
    assert not path.with_name(path.name + ".journal").exists()


def test_sigterm_closes_files_incomplete_and_says_how_to_resume(tmp_path):
    proc = _spawn_session(tmp_path)
    try:
        path = _wait_for_rows(tmp_path, 20)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    import json

    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[b"xrm_teleop"])
    assert meta["complete"] is False
    assert meta["rows"] == table.num_rows >= 20
    assert proc.returncode != 0
    assert "To resume" in err
    assert "--tasks training,no_feedback,reactive,predictive" in err
    assert f"--subjects-dir {tmp_path}" in err
    assert "--seed 0" in err
    assert "01-training.parquet" in err  # the interrupted trial is listed as kept
    events = (path.parent / "events.jsonl").read_text()
    assert "interrupted" in events


def _meta(path):
    import json

    return json.loads(pq.read_schema(path).metadata[b"xrm_teleop"])


def test_calibrated_thresholds_travel_with_the_weights_and_explicit_ones_win(tmp_path):
    from xrm_teleop.experiment.protocol import Protocol

    sim = dict(input_spec="sim:sim-03", task_seconds=20.0)
    first = run_session(
        _options(tmp_path, tasks=("training",), **sim), protocol=Protocol(thresholds="auto")
    )
    cal = first.calibration
    assert cal is not None
    assert cal.predictive == pytest.approx(cal.reactive / (1 - 0.92))
    resumed = run_session(
        _options(tmp_path, tasks=("predictive",), weights=first.folder / "weights.npz", **sim),
        protocol=Protocol(thresholds="auto"),
    )
    meta = _meta(resumed.trials[0].parquet)
    assert meta["threshold_source"] == "auto"
    assert meta["feedback_threshold"] == pytest.approx(cal.predictive)
    import dataclasses

    fixed = Protocol(thresholds="auto")
    fixed = dataclasses.replace(
        fixed,
        tasks=[
            dataclasses.replace(t, threshold=1234.0) if t.kind == "predictive" else t
            for t in fixed.tasks
        ],
    )
    res = run_session(_options(tmp_path, tasks=("training", "predictive"), **sim), protocol=fixed)
    assert _meta(res.trials[1].parquet)["feedback_threshold"] == 1234.0


def test_predictive_without_trained_weights_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="--weights"):
        run_session(_options(tmp_path, tasks=("predictive",)))
    assert not (tmp_path / "subjects" / "S01" / "sessions").exists() or not any(
        (tmp_path / "subjects" / "S01" / "sessions").iterdir()
    )


def test_bundled_sim_profile_found_from_any_subjects_dir_and_bad_start_leaves_no_folder(tmp_path):
    res = run_session(
        _options(tmp_path, subject="R1", input_spec="sim:sim-01", tasks=("training",))
    )
    assert res.complete
    assert (tmp_path / "subjects" / "R1" / "profile.toml").exists()
    with pytest.raises(ConfigError):
        run_session(_options(tmp_path, subject="R2", input_spec="sim:no-such-profile"))
    sessions = tmp_path / "subjects" / "R2" / "sessions"
    assert not sessions.exists() or not any(sessions.iterdir())


def test_rig_file_builds_device_configs_and_names_bad_tables(tmp_path):
    from xrm_teleop.devices.rig import load_rig

    rig = tmp_path / "rig.toml"
    rig.write_text("[sleeve]\nurl = 'socket://127.0.0.1:9'\n[gamepad]\ndeadzone = 0.2\n")
    configs = load_rig(rig)
    assert configs["sleeve"].url == "socket://127.0.0.1:9"
    assert configs["gamepad"].deadzone == 0.2
    rig.write_text("[sleve]\nurl = 'x'\n")
    with pytest.raises(ConfigError, match="sleve"):
        load_rig(rig)
    rig.write_text("[gamepad]\ndeadzon = 0.2\n")
    with pytest.raises(ConfigError, match="gamepad.deadzon"):
        load_rig(rig)


def test_recorded_session_re_simulates_bit_for_bit(tmp_path):
    import numpy as np

    from xrm_teleop.experiment.protocol import Protocol
    from xrm_teleop.trial_file import read_trial_table

    original = run_session(
        _options(tmp_path, subject="H1", input_spec="sim:sim-02", task_seconds=8.0, seed=5),
        protocol=Protocol(thresholds="auto"),
    )
    replay = run_session(
        _options(
            tmp_path,
            subject="H1",
            input_spec=f"recorded:{original.folder}",
            task_seconds=8.0,
            seed=5,
        ),
        protocol=Protocol(thresholds="auto"),
    )
    assert replay.complete
    assert [t.task for t in replay.trials] == [t.task for t in original.trials]
    for a, b in zip(original.trials, replay.trials):
        ca, _ = read_trial_table(a.parquet)
        cb, _ = read_trial_table(b.parquet)
        for col in ca:
            if ca[col].dtype == object:
                continue
            assert np.array_equal(ca[col], cb[col], equal_nan=ca[col].dtype.kind == "f"), (
                a.task,
                col,
            )


def test_view_without_a_display_fails_at_start_with_the_fix(tmp_path, monkeypatch):
    from xrm_teleop.errors import DeviceError

    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(DeviceError, match="display"):
        run_session(_options(tmp_path, view=True))
