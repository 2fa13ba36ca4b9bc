"""The real-time loop: tick start jitter with ``loop.RealTimeClock`` and null devices.

20 Hz (the paper's 50 ms period, ``ArmConfig().substeps``: 5 ms physics steps) and 200 Hz
(5 ms, 1 substep), driven by a scripted sweep with the trivial learner/policy stages,
``NullRenderer`` tactors and an in-memory table. Jitter is ``clock.jitter_s``: how late each
tick started against its absolute deadline. Targets: p99 <= 1 ms; no late ticks (> 5 ms) at
20 Hz. These runs take their full wall time (60 s + 10 s by default).
"""

from __future__ import annotations

import numpy as np

from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.loop import RealTimeClock, make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script
from xrm_teleop.sim.stages import NullRenderer

from .common import Figure, info, target

SECTION = "real-time loop"
P99_TARGET_MS = 1.0


def run_rate(period_s: float, substeps: int, seconds: float) -> tuple[np.ndarray, int, int]:
    """Jitter (s) of every tick, late ticks and ticks of one real-time trial."""
    arm = Arm(ArmConfig(period_s=period_s, substeps=substeps))
    try:
        rig = make_rig(ScriptedInput(sweep_script(4.0)), arm=arm, seed=1, tactors=NullRenderer())
        clock = RealTimeClock()
        n = int(round(seconds / period_s))
        outcome = run_trial(rig, n, clock=clock)
        return np.asarray(clock.jitter_s, dtype=np.float64), outcome.late_ticks, outcome.ticks
    finally:
        arm.close()


def _figures(
    label: str, jitter: np.ndarray, late: int, ticks: int, late_target: bool
) -> list[Figure]:
    ms = jitter * 1e3
    p50, p99, worst = (float(np.percentile(ms, q)) for q in (50, 99, 100))
    s = SECTION
    late_fig = (
        target(s, f"{label}: late ticks (> 5 ms)", late, "ticks", 0, note=f"of {ticks}")
        if late_target
        else info(s, f"{label}: late ticks (> 5 ms)", late, "ticks", f"of {ticks}")
    )
    return [
        info(s, f"{label}: tick jitter p50", p50, "ms"),
        target(s, f"{label}: tick jitter p99", p99, "ms", P99_TARGET_MS),
        info(s, f"{label}: tick jitter max", worst, "ms"),
        late_fig,
    ]


def run(seconds_20hz: float = 60.0, seconds_200hz: float = 10.0) -> list[Figure]:
    out: list[Figure] = []
    jitter, late, ticks = run_rate(0.05, ArmConfig().substeps, seconds_20hz)
    out += _figures(f"20 Hz x {seconds_20hz:g} s", jitter, late, ticks, late_target=True)
    jitter, late, ticks = run_rate(0.005, 1, seconds_200hz)
    out += _figures(f"200 Hz x {seconds_200hz:g} s", jitter, late, ticks, late_target=False)
    return out
