"""The in-silico study reproduces the paper's findings (slow: the full 100-minute study, ~40 s).

Run with `make test-all`. p < 0.05 is not asserted: with five subjects the exact Wilcoxon test
cannot go below 0.0625, and the paired t-test's p moves from study to study (docs/studies.md,
"How many subjects a study needs").
"""

import statistics

import pytest

from xrm_teleop.analysis import compute_analysis
from xrm_teleop.cli.demo import predictive_lead, reaction_median_s
from xrm_teleop.experiment.protocol import load_protocol
from xrm_teleop.experiment.study import find_profiles, run_study

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    profiles = find_profiles(None)
    results = run_study(load_protocol(None), profiles, out, rerun=False, progress=False)
    return out, profiles, results, compute_analysis(out)


def test_summed_load_none_above_reactive_above_predictive(study):
    _, _, _, analysis = study
    c = analysis.stats.conditions
    assert c["no_feedback"].mean > c["reactive"].mean
    assert c["reactive"].mean > c["predictive"].mean
    per = {task: c[task].per_subject for task in ("reactive", "predictive")}
    assert all(per["predictive"][s] < per["reactive"][s] for s in per["reactive"])


def test_predictive_keeps_the_arm_out_of_the_wall_bins(study):
    _, _, _, analysis = study
    visits = analysis.bins["predictive"]
    walls = (11, 12, 18, 19, 20)
    frac = lambda summary, bins: sum(summary.mean_fraction[b] for b in bins)  # noqa: E731
    assert frac(visits, walls) < 0.10  # "few or no visits" (measured: 1.3 %; reactive 38 %)
    assert frac(visits, range(13, 18)) > 0.9
    assert frac(analysis.bins["reactive"], walls) > 3 * frac(visits, walls)


def test_reactive_loads_the_outer_wall_bins_and_predictive_hardly_visits_them(study):
    """Fig. 4: the arm deflects into bins 11 and 19 under reactive feedback (docs/xrm-flex.md)."""
    _, _, _, analysis = study
    reactive, predictive = analysis.bins["reactive"], analysis.bins["predictive"]
    for b in (11, 19):
        assert reactive.mean_fraction[b] > 0.01  # measured 3.6 % and 4.5 %
        assert reactive.mean_load[b] > 50_000  # measured 99 and 122 x 10^3
        assert predictive.mean_load[b] < 0.1 * reactive.mean_load[b]


def test_predictive_cue_leads_contact_by_more_than_the_reaction_time(study):
    _, profiles, results, _ = study
    from pathlib import Path

    leads = [predictive_lead(Path(r.folder))["lead_median_s"] for r in results]
    rts = [reaction_median_s(path) for _, path in profiles]
    assert statistics.median(leads) > statistics.median(rts)
