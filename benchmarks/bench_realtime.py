"""The real-time loop: tick start jitter with ``loop.RealTimeClock`` and null devices.

20 Hz (the paper's 50 ms period, ``ArmConfig().substeps``: 5 ms physics steps) and 200 Hz
(5 ms, 1 substep), driven by a scripted sweep with the trivial learner/policy stages,
``NullRenderer`` tactors and an in-memory table. Jitter is ``clock.jitter_s``: how late each
tick started against its absolute deadline. Targets: p99 <= 1 ms; no late ticks (> 5 ms) at
20 Hz. These runs take their full wall time (60 s + 10 s by default).

Section "view" (``run_view``): the same 20 Hz loop with the PyBullet window (``session
--view``, ``Arm(gui=True)``) off and on, interleaved in one run, under the display there is or
an Xvfb of its own (software GL, as on a machine without a GPU). Target: late ticks with the
window <= 1 % (before the window had its own process: 67-84 %).
"""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.gui_view import check_gui_display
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


# ---- the PyBullet window (session --view) ---------------------------------------------------
VIEW_SECTION = "view"
VIEW_LATE_TARGET_PCT = 1.0


@contextlib.contextmanager
def a_display() -> Iterator[str | None]:
    """DISPLAY as it is, or an Xvfb of our own for the block; None if there is neither.

    ``-displayfd``: the server picks a free display number and says which (picking one by a
    free /tmp/.X11-unix socket races other runs on the same machine)."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    if shutil.which("Xvfb") is None:
        yield None
        return
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_end), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        pass_fds=(write_end,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write_end)
    try:
        ready, _, _ = select.select([read_end], [], [], 30.0)
        number = os.read(read_end, 64).decode().strip() if ready else ""
        if not number:
            yield None
            return
        os.environ["DISPLAY"] = f":{number}"
        check_gui_display()
        yield f":{number}"
    finally:
        os.environ.pop("DISPLAY", None)
        os.close(read_end)
        proc.terminate()
        proc.wait(10)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_view_trial(gui: bool, seconds: float) -> dict:
    """One 20 Hz real-time trial, the window off or on; jitter, late ticks, the window's CPU."""
    arm = Arm(ArmConfig(), gui=gui)
    try:
        rig = make_rig(ScriptedInput(sweep_script(4.0)), arm=arm, seed=1, tactors=NullRenderer())
        clock = RealTimeClock()
        pid = arm.view.proc.pid if arm.view is not None else None
        cpu0, t0 = (_cpu_s(pid) if pid else 0.0), time.monotonic()
        outcome = run_trial(rig, int(round(seconds / 0.05)), clock=clock)
        wall = time.monotonic() - t0
        cpu = (_cpu_s(pid) - cpu0) / wall if pid else 0.0
        return {"jitter": np.asarray(clock.jitter_s), "late": outcome.late_ticks,
                "ticks": outcome.ticks, "window_cpu": cpu}
    finally:
        arm.close()


def run_view(seconds: float = 30.0, rounds: int = 3) -> list[Figure]:
    """``rounds`` x (window off, on) trials of ``seconds / rounds`` each, interleaved."""
    s = VIEW_SECTION
    with a_display() as display:
        if display is None:
            return [info(s, "skipped: no DISPLAY and no Xvfb", 0, "", "apt-get install xvfb")]
        each = seconds / rounds
        runs: dict[bool, list[dict]] = {False: [], True: []}
        for _ in range(rounds):
            for gui in (False, True):
                runs[gui].append(run_view_trial(gui, each))
    out: list[Figure] = []
    for gui, label in ((False, "window off"), (True, "--view window on")):
        jitter_ms = np.concatenate([r["jitter"] for r in runs[gui]]) * 1e3
        late = sum(r["late"] for r in runs[gui])
        ticks = sum(r["ticks"] for r in runs[gui])
        name = f"20 Hz, {rounds} x {each:g} s, {label}"
        out += [
            info(s, f"{name}: tick jitter p99", float(np.percentile(jitter_ms, 99)), "ms"),
            info(s, f"{name}: tick jitter max", float(jitter_ms.max()), "ms"),
            target(s, f"{name}: late ticks (> 5 ms)", 100.0 * late / ticks, "%",
                   VIEW_LATE_TARGET_PCT, note=f"{late} of {ticks}"),
        ]
    cpu = float(np.median([r["window_cpu"] for r in runs[True]])) * 100
    out.append(info(s, "the window's process: CPU", cpu, "% of a core", f"on {display}"))
    return out
