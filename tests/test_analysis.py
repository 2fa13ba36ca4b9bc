"""Analysis: metrics on hand-made tables, and a synthetic multi-subject study end to end."""

from __future__ import annotations

import argparse
import atexit
import csv
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats as sps
from trial_fixtures import record_trial

from xrm_teleop.analysis import (
    MetricsConfig,
    analyze_path,
    compute_metrics,
    find_trial_files,
    key_table,
    load_trials,
)
from xrm_teleop.analysis.metrics import false_alarms, heading_outward
from xrm_teleop.cli import analyze as analysis_cli
from xrm_teleop.errors import DataError
from xrm_teleop.predict.thresholds import CalibratedThresholds, CalibrationConfig, SignalStats
from xrm_teleop.sim.servo import encode_signed
from xrm_teleop.trial_table import known_contact, rising_edges

PERIOD_S = 0.05


# ------------------------------------------------------------------ a small trial-table writer


def write_trial(path: Path, columns: dict[str, np.ndarray], complete: bool = True, **meta) -> Path:
    """A trial file of ``columns`` with the metadata a session gives it (``meta`` overrides),
    written by the session's recorder (``trial_fixtures.record_trial``)."""
    return record_trial(path, columns, complete=complete, **meta)


def synthetic_columns(task: str, rng: np.random.Generator, n: int = 1200) -> dict[str, np.ndarray]:
    """Sweeps between walls at raw 416 and 607; reach (and so wall load) depends on the task."""
    reach = {"training": 140, "no_feedback": 150, "reactive": 115, "predictive": 100}[task]
    reach = reach * rng.uniform(0.93, 1.07)
    t = np.arange(n) * PERIOD_S
    cmd = 512 + reach * np.sin(2 * np.pi * t / rng.uniform(5.0, 7.0))
    lo, hi = 416, 607
    over = np.maximum(lo - cmd, 0) + np.maximum(cmd - hi, 0)
    contact = over > 0
    position = np.clip(cmd, lo - 4, hi + 4).round().astype(int)
    load = np.clip(rng.integers(5, 25, n) + 18 * over, 0, 1023).astype(int)
    if task == "training":
        tactor = load > 650
    elif task == "reactive":
        tactor = load > 420
    elif task == "predictive":
        tactor = np.abs(cmd - 512) > 85  # comes on before the wall
    else:
        tactor = np.zeros(n, dtype=bool)
    return {
        "tick": np.arange(n),
        "time_s": t,
        "shoulder_position": position,
        "shoulder_load_magnitude": load,
        "tactor_shoulder": tactor.astype(np.float32),
        "contact": contact,
        "input_ok": np.ones(n, dtype=bool),
    }


_STUDIES: dict[tuple, Path] = {}


def make_study(root: Path, subjects=("S01", "S02", "S03"), seed: int = 1) -> Path:
    """subjects/<ID>/sessions/<ts>/NN-task.parquet: an old and a latest session each, plus one
    aborted trial (complete=false) in S01's latest session. The test tasks are counterbalanced.

    Each study is recorded once per test run (the recorder fsyncs every table) and copied."""
    key = (tuple(subjects), seed)
    if key not in _STUDIES:
        cache = Path(tempfile.mkdtemp(prefix="xrm-study-"))
        atexit.register(shutil.rmtree, cache, True)
        _STUDIES[key] = _record_study(cache, subjects, seed)
    shutil.copytree(_STUDIES[key], root, dirs_exist_ok=True)
    return root


def _record_study(root: Path, subjects: tuple[str, ...], seed: int) -> Path:
    rng = np.random.default_rng(seed)
    orders = [
        ("no_feedback", "reactive", "predictive"),
        ("reactive", "predictive", "no_feedback"),
        ("predictive", "no_feedback", "reactive"),
    ]
    for k, subject in enumerate(subjects):
        for ts in ("20240101T090000Z", "20240301T090000Z"):
            session = root / "subjects" / subject / "sessions" / ts
            for i, task in enumerate(("training", *orders[k % 3]), start=1):
                write_trial(
                    session / f"{i:02d}-{task}.parquet",
                    synthetic_columns(task, rng),
                    subject=subject,
                    task=task,
                    task_index=i,
                    seed=100 * k + i,
                )
    latest = root / "subjects" / subjects[0] / "sessions" / "20240301T090000Z"
    write_trial(
        latest / "05-predictive.parquet",
        synthetic_columns("no_feedback", rng, n=300),
        subject=subjects[0],
        task="predictive",
        task_index=5,
        complete=False,
    )
    return root


# ------------------------------------------------------------------ metrics on a hand-made table


HAND = {
    #             0    1    2    3    4    5    6    7    8    9    10   11
    "shoulder_position": [500, 510, 390, 400, 420, 600, 610, 620, 615, 500, 1023, 0],
    "shoulder_load_magnitude": [10, 10, 500, 700, 20, 30, 450, 800, 30, 10, 5, 5],
    "contact": [0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0],
    "tactor_shoulder": [0, 1, 1, 0, 1, 1, 1, 0, 0, 0, 0.5, 0],
}


def hand_columns() -> dict[str, np.ndarray]:
    cols = {k: np.array(v) for k, v in HAND.items()}
    cols["contact"] = cols["contact"].astype(bool)
    cols["tick"] = np.arange(12)
    cols["time_s"] = np.arange(12) * PERIOD_S
    return cols


def test_hand_made_trial_metrics():
    m = compute_metrics(hand_columns(), PERIOD_S)
    # 10+10+500+700+20+30+450+800+30+10+5+5
    assert m.summed_load == 2570
    assert m.peak_load == 800
    assert m.n_ticks == 12
    assert m.duration_s == pytest.approx(0.6)
    # contact runs: ticks 2-3 and 6-7 -> 2 contacts, 4 ticks * 50 ms
    assert m.n_contacts == 2
    assert m.time_in_contact_s == pytest.approx(0.2)
    # tactor onsets at ticks 1, 4 and 10; on at ticks 1-2, 4-6 and 10: 6 ticks * 50 ms
    assert m.n_cues == 3
    assert m.cue_on_s == pytest.approx(0.3)
    # contact at t=0.10 s: last cue onset t=0.05 -> 0.05; at t=0.30 s: onset t=0.20 -> 0.10
    assert m.lead_times_s == pytest.approx([0.05, 0.10])
    assert m.median_lead_time_s == pytest.approx(0.075)
    assert m.cued_contacts == 2
    # the tick-10 cue (t=0.5 s) has no contact after it
    assert m.false_alarms == 1
    # bins = position // 32: 15 15 12 12 13 18 19 19 19 15 31 0
    expected_visits = np.zeros(32, dtype=int)
    for b, count in {15: 3, 12: 2, 13: 1, 18: 1, 19: 3, 31: 1, 0: 1}.items():
        expected_visits[b] = count
    np.testing.assert_array_equal(m.bin_visits, expected_visits)
    np.testing.assert_allclose(m.bin_fraction, expected_visits / 12)
    expected_load = np.zeros(32)
    for b, load in {15: 30, 12: 1200, 13: 20, 18: 30, 19: 1280, 31: 5, 0: 5}.items():
        expected_load[b] = load
    np.testing.assert_allclose(m.bin_load, expected_load)
    # at walls = bin <= 12 or >= 18: ticks 2, 3, 5, 6, 7, 8, 10, 11
    assert m.time_at_walls_s == pytest.approx(0.4)
    assert m.time_free_s == pytest.approx(0.2)


def test_windows_change_lead_time_and_false_alarms():
    narrow = MetricsConfig(lead_window_s=0.06, false_alarm_window_s=0.04)
    m = compute_metrics(hand_columns(), PERIOD_S, narrow)
    # the second contact's cue came 0.10 s before it: outside a 0.06 s look-back
    assert m.lead_times_s[0] == pytest.approx(0.05)
    assert math.isnan(m.lead_times_s[1])
    assert m.median_lead_time_s == pytest.approx(0.05)
    # no cue is followed by contact within 0.04 s (the nearest is 0.05 s later)
    assert m.false_alarms == 3


def test_cue_on_the_contact_tick_is_zero_lead_and_no_false_alarm():
    cols = {
        "shoulder_position": np.full(6, 600),
        "shoulder_load_magnitude": np.array([0, 0, 500, 500, 0, 0]),
        "contact": np.array([0, 0, 1, 1, 0, 0], dtype=bool),
        "tactor_shoulder": np.array([0, 0, 1, 1, 0, 0], dtype=float),
    }
    m = compute_metrics(cols, PERIOD_S)  # no time_s column: derived from the row index
    assert m.lead_times_s == [0.0]
    assert m.false_alarms == 0


def test_missing_optional_columns_give_nan_not_errors():
    cols = {"shoulder_position": np.array([500, 501]), "shoulder_load_magnitude": np.array([3, 4])}
    m = compute_metrics(cols, PERIOD_S)
    assert m.summed_load == 7
    assert math.isnan(m.time_in_contact_s)
    assert math.isnan(m.median_lead_time_s)
    # no contact and no tactor column: the counts are unknown, not zero
    assert math.isnan(m.n_contacts)
    assert math.isnan(m.n_cues)
    assert math.isnan(m.cue_on_s)
    assert math.isnan(m.false_alarms)
    assert math.isnan(m.cued_contacts)
    assert not m.contact_known


@pytest.mark.parametrize(
    "unknown",
    [np.full(12, None, dtype=object), np.full(12, np.nan)],
    ids=["null", "nan"],
)
def test_unknown_contact_gives_nan_contact_measures_and_keeps_the_rest(unknown):
    cols = hand_columns() | {"contact": unknown}
    m = compute_metrics(cols, PERIOD_S)
    assert not m.contact_known
    assert math.isnan(m.time_in_contact_s)
    assert math.isnan(m.n_contacts)
    assert math.isnan(m.false_alarms)
    assert math.isnan(m.cued_contacts)
    assert math.isnan(m.median_lead_time_s)
    assert m.lead_times_s == []
    # what needs no contact is as with contact known (test_hand_made_trial_metrics)
    assert m.summed_load == 2570
    assert m.n_cues == 3
    assert m.time_at_walls_s == pytest.approx(0.4)


def test_known_contact_is_all_or_nothing():
    np.testing.assert_array_equal(known_contact(np.array([0, 1, 1])), [False, True, True])
    np.testing.assert_array_equal(
        known_contact(np.array([True, False], dtype=object)), [True, False]
    )
    # one null tick makes the whole column unknown: counting the rest would under-count
    assert known_contact(np.array([True, None, False], dtype=object)) is None
    assert known_contact(np.array([1.0, np.nan])) is None
    assert known_contact(None) is None


def test_rising_edges_counts_a_run_at_the_start():
    np.testing.assert_array_equal(rising_edges(np.array([1, 1, 0, 1, 0, 1], dtype=bool)), [0, 3, 5])
    assert rising_edges(np.array([], dtype=bool)).size == 0


def test_metrics_config_validation_names_the_field():
    with pytest.raises(Exception, match="wall_bins"):
        MetricsConfig(wall_bins=(20, 10)).validate()
    with pytest.raises(Exception, match="lead_window_s"):
        MetricsConfig(lead_window_s=0).validate()


# ------------------------------------------------------------------ discovery


def test_find_trial_files_at_every_level(tmp_path):
    root = make_study(tmp_path / "study")
    s01 = root / "subjects" / "S01"
    latest = s01 / "sessions" / "20240301T090000Z"
    trial = latest / "01-training.parquet"
    assert find_trial_files(trial) == [trial]
    assert len(find_trial_files(latest)) == 5
    assert all("20240301" in str(p) for p in find_trial_files(s01))
    assert len(find_trial_files(s01, all_sessions=True)) == 9
    assert len(find_trial_files(root / "subjects")) == 4 + 4 + 5
    assert find_trial_files(root) == find_trial_files(root / "subjects")
    with pytest.raises(DataError, match="no such file"):
        find_trial_files(tmp_path / "nope")


def test_incomplete_and_unreadable_trials_are_skipped_with_reasons(tmp_path):
    root = make_study(tmp_path)
    bad = root / "subjects" / "S02" / "sessions" / "20240301T090000Z" / "09-reactive.parquet"
    bad.write_bytes(b"not parquet")
    loaded = load_trials(root)
    reasons = {s.path.name: s.reason for s in loaded.skipped}
    assert "incomplete" in reasons["05-predictive.parquet"]
    assert "cannot read" in reasons["09-reactive.parquet"]
    assert len(loaded.trials) == 12
    with_incomplete = load_trials(root, include_incomplete=True)
    assert len(with_incomplete.trials) == 13


def test_tolerant_metadata_missing_keys_and_names_from_path(tmp_path):
    path = tmp_path / "subjects" / "P7" / "sessions" / "20250101T000000Z" / "03-reactive.parquet"
    cols = {"shoulder_position": np.array([512, 513]), "shoulder_load_magnitude": np.array([1, 2])}
    n = 2
    table = pa.table(
        {k: pa.array(v) for k, v in cols.items()} | {"time_s": pa.array(np.arange(n) * 0.1)}
    )
    path.parent.mkdir(parents=True)
    pq.write_table(table, path)  # no xrm_teleop metadata at all
    (trial,) = load_trials(path).trials
    assert (trial.subject, trial.task, trial.task_index) == ("P7", "reactive", 3)
    assert trial.meta.complete is None
    assert trial.meta.thresholds is None
    assert trial.period_s == pytest.approx(0.1)


# ------------------------------------------------------------------ end to end


def section(report: str, title: str) -> str:
    """The report section whose heading starts with ``title``, up to the next heading."""
    start = report.index(f"\n## {title}")
    end = report.find("\n## ", start + 1)
    return report[start : end if end >= 0 else None]


def _direct_summed_load(root: Path) -> dict[str, dict[str, float]]:
    """Per subject x task summed load straight from the latest sessions' complete files."""
    out: dict[str, dict[str, float]] = {}
    for subject_dir in sorted((root / "subjects").iterdir()):
        latest = sorted((subject_dir / "sessions").iterdir())[-1]
        for f in sorted(latest.glob("*.parquet")):
            meta = json.loads(pq.read_schema(f).metadata[b"xrm_teleop"])
            if not meta["complete"]:
                continue
            load = pq.read_table(f, columns=["shoulder_load_magnitude"]).column(0).to_numpy()
            out.setdefault(meta["task"], {})[meta["subject"]] = float(load.astype(float).sum())
    return out


def _direct_bins(root: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per task: (visits %, summed load) per 32-unit shoulder bin, mean over subjects, straight
    from the latest sessions' complete tables (as ``_direct_summed_load``)."""
    per_task: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    latest = [sorted((d / "sessions").iterdir())[-1] for d in (root / "subjects").iterdir()]
    for f in sorted(f for session in latest for f in session.glob("*.parquet")):
        meta = json.loads(pq.read_schema(f).metadata[b"xrm_teleop"])
        if not meta["complete"]:
            continue
        cols = pq.read_table(f, columns=["shoulder_position", "shoulder_load_magnitude"])
        bins = cols.column(0).to_numpy().astype(int) // 32
        load = cols.column(1).to_numpy().astype(float)
        visits = 100 * np.bincount(bins, minlength=32)[:32] / len(bins)
        per_task.setdefault(meta["task"], []).append(
            (visits, np.bincount(bins, weights=load, minlength=32)[:32])
        )
    return {
        t: (np.mean([v for v, _ in rows], axis=0), np.mean([x for _, x in rows], axis=0))
        for t, rows in per_task.items()
    }


def test_study_report_end_to_end(tmp_path):
    root = make_study(tmp_path / "study")
    result = analyze_path(root)
    out = root / "analysis"
    assert result.out_dir == out
    assert result.report_path == out / "report.md"
    for name in (
        "report.md",
        "summary.csv",
        "trials.csv",
        "bins.csv",
        "stats.json",
        "fig-key-finding.png",
        "fig-bins-aggregate.png",
        "fig-bins-subject.png",
    ):
        assert (out / name).stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # statistics equal scipy run directly on the same numbers
    direct = _direct_summed_load(root)
    stats_json = json.loads((out / "stats.json").read_text())
    subjects = ["S01", "S02", "S03"]
    for comp in stats_json["comparisons"]:
        a = [direct[comp["a"]][s] for s in subjects]
        b = [direct[comp["b"]][s] for s in subjects]
        t = sps.ttest_rel(a, b)
        w = sps.wilcoxon(a, b)
        d = np.subtract(a, b)
        assert comp["n"] == 3
        assert comp["t"] == pytest.approx(t.statistic)
        assert comp["t_p"] == pytest.approx(t.pvalue)
        assert comp["wilcoxon_w"] == pytest.approx(w.statistic)
        assert comp["wilcoxon_p"] == pytest.approx(w.pvalue)
        assert comp["cohen_dz"] == pytest.approx(d.mean() / d.std(ddof=1))
        assert comp["min_possible_wilcoxon_p"] == pytest.approx(0.25)
    for task, per_subject in direct.items():
        cond = stats_json["conditions"][task]
        assert cond["mean"] == pytest.approx(np.mean(list(per_subject.values())))
        assert cond["sd"] == pytest.approx(np.std(list(per_subject.values()), ddof=1))

    # summary.csv: one row per subject x task, summed load matching the files
    with (out / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12
    for row in rows:
        assert float(row["summed_load"]) == pytest.approx(direct[row["task"]][row["subject"]])
        assert row["n_trials"] == "1"

    # bins.csv: the bin figures' numbers, equal to binning the tables directly
    with (out / "bins.csv").open() as f:
        bin_rows = list(csv.DictReader(f))
    for task, (visits, summed) in _direct_bins(root).items():
        mine = [r for r in bin_rows if r["task"] == task]
        assert [int(r["bin"]) for r in mine] == list(range(32))
        assert {r["n_subjects"] for r in mine} == {"3"}
        np.testing.assert_allclose([float(r["visits_pct_mean"]) for r in mine], visits)
        np.testing.assert_allclose([float(r["summed_load_mean"]) for r in mine], summed)

    # the synthetic design makes predictive lowest and no feedback highest
    means = {k: v["mean"] for k, v in stats_json["conditions"].items()}
    assert means["predictive"] < means["reactive"]
    assert means["reactive"] < means["no_feedback"]

    report = (out / "report.md").read_text()
    assert "05-predictive.parquet" in report  # skipped, said so
    assert "incomplete" in report
    assert "](fig-key-finding.png)" in report
    assert "](fig-bins-aggregate.png)" in report
    assert "0.0625" in report  # the small-n Wilcoxon floor is stated
    # the thresholds in force and their source, as numbers (the whole record is in stats.json)
    settings = section(report, "Settings used")
    assert "reactive 420" in settings
    assert "| paper |" in settings
    assert stats_json["settings"]["thresholds"][0]["value"]["reactive"] == 420
    assert stats_json["settings"]["threshold_source"][0]["value"] == "paper"
    assert stats_json["skipped"][0]["path"].endswith("05-predictive.parquet")

    text = key_table(result)
    assert "Predictive" in text
    assert "predictive vs reactive: n = 3" in text


def test_existing_report_folder_is_never_overwritten_silently(tmp_path):
    root = make_study(tmp_path, subjects=("A", "B"))
    first = analyze_path(root, figures=False)
    second = analyze_path(root, figures=False)
    assert first.out_dir == root / "analysis"
    assert second.out_dir == root / "analysis-2"
    (root / "analysis" / "report.md").write_text("old")
    forced = analyze_path(root, figures=False, force=True)
    assert forced.out_dir == root / "analysis"
    assert (root / "analysis" / "report.md").read_text() != "old"


def test_all_sessions_averages_per_subject(tmp_path):
    root = make_study(tmp_path, subjects=("A", "B"))
    result = analyze_path(root, tmp_path / "out", all_sessions=True, figures=False)
    assert {r.n_trials for r in result.rows} == {2}
    assert len(result.trials) == 16


def test_single_subject_cannot_be_tested_but_reports(tmp_path):
    root = make_study(tmp_path, subjects=("Solo",))
    result = analyze_path(root / "subjects" / "Solo")
    test = result.stats.comparison("predictive", "reactive")
    assert test.n == 1
    assert math.isnan(test.t_p)
    assert math.isnan(test.wilcoxon_p)
    assert any("at least 2" in note for note in test.notes)
    assert "too few paired subjects" in key_table(result)
    data = json.loads((result.out_dir / "stats.json").read_text())  # strict JSON: NaN -> null
    assert data["comparisons"][0]["t_p"] is None


def test_cli_run_prints_key_table(tmp_path, capsys):
    root = make_study(tmp_path, subjects=("A", "B"))
    parser = argparse.ArgumentParser()
    analysis_cli.add_arguments(parser)
    args = parser.parse_args([str(root), "--out", str(tmp_path / "rep"), "--no-figures"])
    assert analysis_cli.run(args) == 0
    printed = capsys.readouterr().out
    assert "Predictive" in printed
    assert "predictive vs reactive" in printed
    assert "skipped" in printed
    assert "05-predictive.parquet" in printed
    assert str(tmp_path / "rep" / "report.md") in printed.replace("\n", "")


def test_no_trials_is_a_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no trial tables"):
        analyze_path(tmp_path / "empty")


def test_cue_on_the_way_to_a_wall_is_a_warning_not_a_false_alarm():
    t = np.arange(8) * 0.05
    position = np.array([496, 520, 540, 550, 540, 520, 500, 480])  # out to 550, back, past centre
    speed = np.array([encode_signed(v) for v in (0, 100, 100, 0, -100, -100, -100, -100)])
    cue = np.array([0, 0, 1, 0, 0, 1, 0, 0], bool)  # one cue heading out, one heading in
    contact = np.zeros(8, bool)
    outward = heading_outward(position, speed)
    # the last tick, at 480, is past the centre and moving on: outward again
    assert outward.tolist() == [False, True, True, False, False, False, False, True]
    assert false_alarms(t, contact, cue, 1.5) == 2  # open-loop count: no contact after either
    assert false_alarms(t, contact, cue, 1.5, outward) == 1  # the inward one alone is false


def test_a_resumed_subjects_tasks_are_analysed_together(tmp_path):
    rng = np.random.default_rng(3)
    first = tmp_path / "subjects" / "S09" / "sessions" / "20240101T090000Z"
    resumed = first.with_name("20240101T100000Z")

    def trial(folder: Path, index: int, task: str, **meta) -> None:
        name = f"{index:02d}-{task}.parquet"
        columns = synthetic_columns(task, rng)
        write_trial(folder / name, columns, subject="S09", task=task, task_index=index, **meta)

    trial(first, 1, "training")  # interrupted after task 2, in task 3
    trial(first, 2, "no_feedback")
    trial(first, 3, "reactive", complete=False)
    trial(resumed, 1, "reactive")  # resumed: --tasks reactive,predictive
    trial(resumed, 2, "predictive")
    loaded = load_trials(tmp_path)
    tasks = sorted(t.task for t in loaded.trials)
    assert tasks == ["no_feedback", "predictive", "reactive", "training"]
    reactive = next(t for t in loaded.trials if t.task == "reactive")
    assert "20240101T100000Z" in str(reactive.path)  # the resumed, complete one


# ------------------------------------------------------------------ settings and unknown contact


def calibration_record(reactive: float) -> dict:
    """A calibration as the session records it (CalibratedThresholds.to_mapping)."""
    return CalibratedThresholds(
        reactive=reactive,
        predictive=reactive * 12.5,
        rule="threshold = mean + 4 * sd of the noise sample; predictive = reactive x 12.5",
        load=SignalStats(n=472, mean=62.110169, sd=45.364395, q=174.0, max=181.0),
        prediction=SignalStats(n=386, mean=2426.44, sd=398.099, q=3190.19, max=3190.19),
        config=CalibrationConfig(),
    ).to_mapping()


def make_calibrated_study(root: Path, sources: dict[str, str]) -> dict[str, dict]:
    """One session per subject: training with the paper's thresholds, then the test tasks
    with ``sources[subject]`` thresholds; every test task records the calibration."""
    rng = np.random.default_rng(5)
    records = {}
    for k, (subject, source) in enumerate(sources.items()):
        cal = calibration_record(243.56775192580662 - 10 * k)
        records[subject] = cal
        session = root / "subjects" / subject / "sessions" / "20240301T090000Z"
        for i, task in enumerate(("training", "no_feedback", "reactive", "predictive"), start=1):
            meta = {}
            if task != "training":
                meta["calibration"] = cal
                if source == "auto":
                    meta["threshold_source"] = "auto"
                    meta["thresholds"] = {
                        "training": 650.0,
                        "reactive": cal["reactive"],
                        "predictive": cal["predictive"],
                    }
            write_trial(
                session / f"{i:02d}-{task}.parquet",
                synthetic_columns(task, rng),
                subject=subject,
                task=task,
                task_index=i,
                **meta,
            )
    return records


def test_calibrated_settings_show_numbers_and_stats_json_keeps_the_record(tmp_path):
    records = make_calibrated_study(tmp_path, {"A": "auto", "B": "auto", "C": "paper"})
    result = analyze_path(tmp_path, figures=False)
    report = result.report_path.read_text()
    settings = section(report, "Settings used")
    assert "{" not in settings
    assert "}" not in settings
    # A's test tasks: the calibrated thresholds in force, their source, noise and rule
    a_row = next(
        line for line in settings.splitlines() if line.startswith("| A | no_feedback, reactive")
    )
    assert "reactive 243.6, predictive 3045, training 650" in a_row
    assert "| auto |" in a_row
    assert "load 62.11 ± 45.36 (n = 472)" in a_row
    assert "threshold = mean + 4 * sd of the noise sample" in a_row
    assert "| 0.1 | 0.92 | 0 |" in a_row
    a_training = next(line for line in settings.splitlines() if line.startswith("| A | training"))
    assert "reactive 420, predictive 900, training 650 | paper |" in a_training
    # C's calibration was recorded but its protocol kept the paper's thresholds
    c_row = next(line for line in settings.splitlines() if line.startswith("| C | no_feedback"))
    assert "reactive 420" in c_row
    assert "computed, not applied: threshold = mean" in c_row
    assert "versions | xrm_teleop 0.1.0 |" in settings

    stats_json = json.loads((result.out_dir / "stats.json").read_text())
    calibrations = stats_json["settings"]["calibration"]
    for subject, record in records.items():
        group = next(g for g in calibrations if g["value"] == record)
        assert len(group["trials"]) == 3
        assert all(label.startswith(f"{subject}/") for label in group["trials"])
    assert calibrations[0]["value"] is None  # the training trials: no calibration yet
    assert stats_json["settings"]["lambda"][0]["value"] == 0.0
    assert stats_json["seeds"]


def test_unknown_contact_is_na_with_a_note_not_zero(tmp_path):
    root = make_study(tmp_path, subjects=("A", "B"))
    # B's latest session was recorded on a real arm: no ground-truth contact
    b_latest = root / "subjects" / "B" / "sessions" / "20240301T090000Z"
    rng = np.random.default_rng(9)
    for f in sorted(b_latest.glob("*.parquet")):
        meta = json.loads(pq.read_schema(f).metadata[b"xrm_teleop"])
        columns = synthetic_columns(meta["task"], rng)
        columns["contact"] = pa.nulls(len(columns["contact"]), pa.bool_())
        f.unlink()  # recorded again, as on the real arm
        write_trial(f, columns, **{k: meta[k] for k in ("subject", "task", "task_index")})
    result = analyze_path(root, figures=False)

    assert len(result.contact_unknown) == 4
    assert all(label.startswith("B/") for label in result.contact_unknown)
    b_rows = [r for r in result.rows if r.subject == "B"]
    assert all(math.isnan(r.values["n_contacts"]) for r in b_rows)
    assert all(math.isnan(r.values["false_alarms"]) for r in b_rows)
    assert all(r.values["n_contacts"] > 0 for r in result.rows if r.subject == "A")
    # the load measures and the tests on them do not need contact
    assert all(r.values["summed_load"] > 0 for r in b_rows)
    assert result.stats.comparison("predictive", "reactive").n == 2

    report = result.report_path.read_text()
    per_subject = section(report, "Per subject")
    assert "Contact unknown in 4 trial(s)" in per_subject
    b_table_rows = [line for line in per_subject.splitlines() if line.startswith("| B |")]
    assert len(b_table_rows) == 4
    for line in b_table_rows:
        cells = [c.strip() for c in line.strip("|").split("|")]
        # contacts, contact s, false alarms, median lead s; cues and cue time are known (the
        # tactor log)
        assert [cells[i] for i in (5, 6, 9, 10)] == ["n/a"] * 4
        assert "n/a" not in (cells[7], cells[8])
        assert cells[7] != "n/a"
    a_table_rows = [line for line in per_subject.splitlines() if line.startswith("| A |")]
    assert all("n/a" not in line for line in a_table_rows)

    with (result.out_dir / "summary.csv").open() as f:
        b_csv = [row for row in csv.DictReader(f) if row["subject"] == "B"]
    assert {row["n_contacts"] for row in b_csv} == {""}  # empty, not 0
    stats_json = json.loads((result.out_dir / "stats.json").read_text())
    assert stats_json["contact_unknown"] == result.contact_unknown
