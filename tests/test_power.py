"""Study power (xrm-teleop power): seeds, subjects, counting, outputs; tiny end-to-end runs."""

import csv
import math
from pathlib import Path

import pytest

from xrm_teleop.config import from_mapping
from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.power import (
    ComparisonOutcome,
    PowerConfig,
    StudyOutcome,
    plan_studies,
    power_rows,
    run_power,
    study_seeds,
    wilson_interval,
    write_outputs,
)
from xrm_teleop.experiment.protocol import load_protocol
from xrm_teleop.paper import TASK_NO_FEEDBACK as NO_FEEDBACK
from xrm_teleop.paper import TASK_PREDICTIVE as PREDICTIVE
from xrm_teleop.paper import TASK_REACTIVE as REACTIVE


def _outcome(n, replicate, t_p, w_p, dz=-1.0, lower=1.0):
    tests = [
        ComparisonOutcome(PREDICTIVE, REACTIVE, n, 1.0, 2.0, t_p, w_p, dz, -1.0, lower),
        ComparisonOutcome(REACTIVE, NO_FEEDBACK, n, 2.0, 3.0, 0.5, 0.5, -0.2, -0.2, 0.5),
    ]
    return StudyOutcome(n, replicate, replicate, replicate, True, 60.0, 1.0, tests)


def test_power_is_the_fraction_of_studies_below_alpha():
    outcomes = [
        _outcome(8, r, p, w)
        for r, (p, w) in enumerate([(0.01, 0.02), (0.04, 0.2), (0.2, 0.01), (math.nan, 0.3)])
    ]
    key = power_rows(outcomes, alpha=0.05)[0]
    assert key["comparison"] == f"{PREDICTIVE} vs {REACTIVE}"
    assert key["studies"] == 4
    assert key["power_t"] == 0.5  # the NaN p (no test possible) counts as not significant
    assert key["power_wilcoxon"] == 0.5
    assert key["power_t_ci_low"] < 0.5 < key["power_t_ci_high"]
    assert key["min_possible_wilcoxon_p"] == pytest.approx(2 / 2**8)
    assert key["all_subjects_lower"] == 1.0


def test_a_stricter_alpha_gives_less_power():
    outcomes = [_outcome(5, r, p, p) for r, p in enumerate([0.001, 0.02, 0.04, 0.3])]
    assert power_rows(outcomes, 0.05)[0]["power_t"] == 0.75
    assert power_rows(outcomes, 0.01)[0]["power_t"] == 0.25


def test_effect_size_quantiles_and_direction():
    outcomes = [
        _outcome(5, r, 0.5, 0.5, dz=dz, lower=lo)
        for r, (dz, lo) in enumerate([(-2.0, 1.0), (-1.0, 0.8), (0.5, 0.4)])
    ]
    row = power_rows(outcomes, 0.05)[0]
    assert row["d_z_median"] == -1.0
    assert row["d_z_p10"] < -1.0 < row["d_z_p90"]
    assert row["all_subjects_lower"] == pytest.approx(1 / 3)
    assert row["fraction_subjects_lower"] == pytest.approx((1.0 + 0.8 + 0.4) / 3)


def test_wilson_interval_matches_the_formula():
    # k = 5 of 10: p = 0.5, z = 1.96: centre 0.5, half-width z*sqrt(0.025 + z^2/400)/(1 + z^2/10)
    lo, hi = wilson_interval(5, 10)
    z = 1.959963984540054
    half = z * math.sqrt(0.25 / 10 + z * z / 400) / (1 + z * z / 10)
    assert lo == pytest.approx(0.5 - half)
    assert hi == pytest.approx(0.5 + half)
    assert wilson_interval(0, 10)[0] == 0.0


def test_every_study_gets_its_own_seeds():
    seeds = {study_seeds(0, n, r) for n in (3, 5) for r in range(20)}
    assert len(seeds) == 40
    assert study_seeds(0, 5, 3) == study_seeds(0, 5, 3)
    assert study_seeds(1, 5, 3) != study_seeds(0, 5, 3)


def test_plan_draws_new_subjects_for_every_study(tmp_path):
    config = PowerConfig(ns=(2, 3), replicates=2, task_seconds=5.0)
    specs = plan_studies(load_protocol(None), config, tmp_path)
    assert [(s.n, s.replicate) for s in specs] == [(2, 0), (2, 1), (3, 0), (3, 1)]
    assert all(len(s.jobs) == s.n for s in specs)
    assert len({s.folder for s in specs}) == 4
    jobs = [(spec, job) for spec in specs for job in spec.jobs]
    # every subject drawn for this study and written in its folder, none a bundled profile
    assert all(job.subject.startswith("sim-gen-") for _, job in jobs)
    assert all(job.profile_path.startswith(spec.folder) for spec, job in jobs)
    texts = [Path(job.profile_path).read_text() for _, job in jobs]
    assert len(set(texts)) == len(texts)  # no subject drawn twice
    assert all(s.jobs[0].task_seconds == 5.0 for s in specs)


@pytest.mark.parametrize(
    "field, value",
    [
        ("ns", []),
        ("ns", [1]),
        ("ns", [3, 3]),
        ("replicates", 0),
        ("alpha", 1.5),
        ("task_seconds", -1.0),
    ],
)
def test_power_config_validation_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        from_mapping(PowerConfig, {field: value})


def test_short_power_run_writes_its_outputs_and_cleans_up(tmp_path):
    config = PowerConfig(ns=(2, 3), replicates=1, task_seconds=10.0, keep_sessions=False)
    result = run_power(load_protocol(None), config, tmp_path, workers=2, progress=False)
    assert result.failures == []
    assert [(o.n, o.replicate) for o in result.outcomes] == [(2, 0), (3, 0)]
    assert all(o.complete for o in result.outcomes)
    assert {(t.a, t.b) for t in result.outcomes[1].tests} == {
        (PREDICTIVE, REACTIVE),
        (REACTIVE, NO_FEEDBACK),
    }
    files = write_outputs(result, tmp_path)
    rows = list(csv.DictReader(files["power.csv"].read_text().splitlines()))
    assert [(r["n"], r["comparison"]) for r in rows] == [
        ("2", f"{PREDICTIVE} vs {REACTIVE}"),
        ("2", f"{REACTIVE} vs {NO_FEEDBACK}"),
        ("3", f"{PREDICTIVE} vs {REACTIVE}"),
        ("3", f"{REACTIVE} vs {NO_FEEDBACK}"),
    ]
    assert files["power.png"].stat().st_size > 10_000
    assert "| 3 | predictive vs reactive |" in files["report.md"].read_text()
    assert not list(tmp_path.glob("n*/rep*/subjects"))  # trial tables removed
    assert list(tmp_path.glob("n03/rep000/profiles/*/profile.toml"))  # who they were, kept


def test_power_command_never_reuses_an_output_folder(tmp_path, capsys):
    from xrm_teleop.cli import main

    out = tmp_path / "pw"
    out.mkdir()
    (out / "keep.txt").write_text("earlier results")
    args = ["power", "--n", "2", "--replicates", "1", "--task-seconds", "8", "--workers", "1",
            "--keep-sessions", "--out"]
    assert main([*args, str(out)]) == 1  # refused, and said why: nothing is overwritten
    assert "--out" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "earlier results"
    fresh = tmp_path / "pw-new"
    assert main([*args, str(fresh)]) == 0
    assert (fresh / "power.csv").exists()
    assert list(fresh.glob("n02/rep000/subjects/*/sessions/*/04-predictive.parquet"))
    assert "Power (fraction of studies" in capsys.readouterr().out


def test_power_command_names_a_bad_option(capsys):
    from xrm_teleop.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["power", "--n", "1,3", "--replicates", "1"])
    assert stop.value.code == 2
    assert "argument --n: '1,3': 1 is too small: must be at least 2" in capsys.readouterr().err


def test_power_task_seconds_under_a_tick_leaves_no_output_folder(tmp_path, capsys):
    from xrm_teleop.cli import main

    out = tmp_path / "X"
    args = ["power", "--n", "2", "--replicates", "1", "--task-seconds", "0.01", "--out", str(out)]
    assert main(args) == 1
    assert "--task-seconds 0.01: must be at least one control tick" in capsys.readouterr().err
    assert not out.exists()  # refused before the folder (or any drawn profile) was made


def test_power_runs_on_a_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    config = PowerConfig(ns=(2,), replicates=1, task_seconds=5.0)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        result = run_power(
            load_protocol(None),
            config,
            tmp_path,
            dask_address=cluster.scheduler_address,
            progress=False,
        )
    assert result.failures == []
    assert [(o.n, o.replicate, o.complete) for o in result.outcomes] == [(2, 0, True)]
    assert result.workers.startswith("dask ")
