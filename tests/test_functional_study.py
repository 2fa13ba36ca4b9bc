"""The functional study (issue 22): `xrm-teleop study --n 5 --protocol functional` (slow, the
full protocol: 5 subjects x 21 simulated minutes, a few minutes of wall time).

Adaptive switching meets the issue's criteria. Shared control lowers the summed load but not
to 0.8x in this model (docs/functional-task.md says why): that criterion is a strict xfail,
so a change that meets it shows up as XPASS and the documentation gets updated with it.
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


def test_adaptive_switching_cuts_switches_per_target_without_losing_targets(reach):
    assert ratio(reach, "switches_per_target", TASK_REACH_ADAPTIVE) <= 0.85
    assert ratio(reach, "targets_reached", TASK_REACH_ADAPTIVE) >= 0.9
    per = {t: reach["switches_per_target"].conditions[t].per_subject
           for t in (TASK_REACH, TASK_REACH_ADAPTIVE)}  # fmt: skip
    assert all(per[TASK_REACH_ADAPTIVE][s] < per[TASK_REACH][s] for s in per[TASK_REACH])


def test_shared_control_lowers_the_load_and_keeps_the_targets(reach):
    assert ratio(reach, "summed_load", TASK_REACH_SHARED) < 1.0
    assert ratio(reach, "targets_reached", TASK_REACH_SHARED) >= 0.9


@pytest.mark.xfail(strict=True, reason="shared control reaches ~0.9x, not 0.8x (docs)")
def test_shared_control_meets_the_issues_load_criterion(reach):
    assert ratio(reach, "summed_load", TASK_REACH_SHARED) <= 0.8
