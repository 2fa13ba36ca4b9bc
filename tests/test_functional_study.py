"""The functional study (issue 22): `xrm-teleop study --n 5 --protocol functional` (slow, the
full protocol: 5 subjects x 21 simulated minutes, a few minutes of wall time).

It asserts what docs/functional-task.md reports. Adaptive switching meets the issue's
criteria. Shared control cuts the load the walls add (``impact_load``, the load above the
subject's free-motion envelope) to 0.8x without losing targets, and lowers the summed load;
the issue's 0.8x on the raw summed load is out of reach for any method that acts at the
walls, because contact ticks carry under a fifth of ``reach``'s summed load: the last test
asserts that bound, so a task change that made the walls matter more shows up here first.
"""

import pytest

from xrm_teleop.analysis import compute_analysis
from xrm_teleop.analysis.reach import ratio
from xrm_teleop.experiment.protocol import load_protocol
from xrm_teleop.experiment.study import find_profiles, run_study
from xrm_teleop.paper import TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reach(tmp_path_factory):
    out = tmp_path_factory.mktemp("functional")
    run_study(load_protocol("functional"), find_profiles(None), out, rerun=False, progress=False)
    return compute_analysis(out).reach


def _per_subject(reach, measure):
    return {t: reach[measure].conditions[t].per_subject
            for t in (TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED)}  # fmt: skip


def test_adaptive_switching_cuts_switches_per_target_without_losing_targets(reach):
    assert ratio(reach, "switches_per_target", TASK_REACH_ADAPTIVE) <= 0.85
    assert ratio(reach, "targets_reached", TASK_REACH_ADAPTIVE) >= 0.9
    per = _per_subject(reach, "switches_per_target")
    assert all(per[TASK_REACH_ADAPTIVE][s] < per[TASK_REACH][s] for s in per[TASK_REACH])


def test_shared_control_cuts_the_impact_load_and_keeps_the_targets(reach):
    assert ratio(reach, "impact_load", TASK_REACH_SHARED) <= 0.8
    assert ratio(reach, "targets_reached", TASK_REACH_SHARED) >= 0.9
    assert ratio(reach, "summed_load", TASK_REACH_SHARED) < 1.0
    per = _per_subject(reach, "impact_load")
    lower = [s for s in per[TASK_REACH] if per[TASK_REACH_SHARED][s] < per[TASK_REACH][s]]
    assert len(lower) >= 4


def test_the_summed_load_criterion_is_out_of_reach_of_any_method_acting_at_the_walls(reach):
    """Removing every contact tick's load from ``reach`` would still leave > 0.8x."""
    conds = reach["summed_load"].conditions
    summed = conds[TASK_REACH].mean
    contact = reach["contact_load"].conditions[TASK_REACH].mean
    assert contact > 0
    assert (summed - contact) / summed > 0.8
    # and shared control did not reach it either (docs/functional-task.md says why)
    assert ratio(reach, "summed_load", TASK_REACH_SHARED) > 0.8
