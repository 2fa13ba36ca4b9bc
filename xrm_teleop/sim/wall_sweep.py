"""``xrm-teleop sweep``: drive the arm wall to wall with a scripted stick.

A quick look at the servos: per position bin, how often the shoulder was there, its load (raw
AX-12 units) and how often it touched the box. The arm is the simulated one, or any
``ArmStage`` given (``--arm dxl:PORT``: a real XRM or the bus emulator, in real time), whose
contact is unknown: its table says so and shows how often the load passed the training alarm.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from xrm_teleop.paper import FEEDBACK_REACTIVE, FEEDBACK_TRAINING, PAPER_THRESHOLDS
from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.controller import Controller
from xrm_teleop.sim.loop import RealTimeClock, Rig, make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script
from xrm_teleop.sim.servo import magnitude
from xrm_teleop.sim.stages import ArmStage, MemoryRecorder
from xrm_teleop.trial_table import known_contact


def run_sweep(
    seconds: float,
    sweep_period: float,
    stick: float,
    seed: int,
    gui: bool = False,
    arm_stage: ArmStage | None = None,
) -> dict:
    """The sweep's trial table (columns). ``arm_stage``: sweep that arm instead of a fresh
    simulated one, from its start pose and in real time; the caller closes it."""
    recorder = MemoryRecorder()
    if arm_stage is not None:
        rig = Rig(
            input=ScriptedInput(sweep_script(sweep_period, stick)),
            controller=Controller(),
            arm=arm_stage,
            recorder=recorder,
        )
        rig.reset_pose()
        run_trial(rig, int(round(seconds / arm_stage.period_s)), clock=RealTimeClock())
        return recorder.columns()
    arm = Arm(ArmConfig(), gui=gui)
    try:
        script = ScriptedInput(sweep_script(sweep_period, stick))
        rig = make_rig(script, arm=arm, seed=seed, recorder=recorder)
        n = int(round(seconds / arm.config.period_s))
        run_trial(rig, n, clock=RealTimeClock() if gui else None)
        return recorder.columns()
    finally:
        arm.close()


def summary_table(cols: dict) -> str:
    """Per shoulder bin: visits, contact (or, on a real arm, loads past the alarm), load."""
    from rich.console import Console
    from rich.table import Table

    bins = cols["shoulder_position"] // 32
    load = cols["shoulder_load_magnitude"]
    elbow = magnitude(cols["elbow_load"])
    contact = known_contact(cols["contact"])  # None on a real arm: it cannot see the walls
    reactive, alarm = PAPER_THRESHOLDS[FEEDBACK_REACTIVE], PAPER_THRESHOLDS[FEEDBACK_TRAINING]
    servo = "Shoulder AX-12A" if contact is not None else "Shoulder servo"
    table = Table(title=f"{servo} by position bin (raw units)")
    second = "contact %" if contact is not None else f"load > {alarm:g} %"
    for name in ("bin", "visits %", second, "load mean", "load max", "elbow load max"):
        table.add_column(name, justify="right")
    for b in range(int(bins.min()), int(bins.max()) + 1):
        m = bins == b
        if not m.any():
            continue
        share = contact[m].mean() if contact is not None else (load[m] > alarm).mean()
        table.add_row(
            str(b),
            f"{100 * m.mean():.1f}",
            f"{100 * share:.0f}",
            f"{load[m].mean():.0f}",
            f"{load[m].max()}",
            f"{elbow[m].max()}",
        )
    out = io.StringIO()
    console = Console(file=out, width=100)
    console.print(table)
    temperature = f"temperature {cols['shoulder_temperature'][-1]} C"
    if contact is None:
        console.print(
            f"ticks {len(load)}; load median {np.median(load):.0f}, > {alarm:g} on "
            f"{100 * (load > alarm).mean():.1f} % of ticks; {temperature}; contact unknown "
            "(no ground truth on this arm)"
        )
        return out.getvalue()
    free = ~contact
    median = np.median(load[free]) if free.any() else 0
    over_reactive = 100 * (load[free] > reactive).mean() if free.any() else 0
    over_alarm = 100 * (load[contact] > alarm).mean() if contact.any() else 0
    console.print(
        f"ticks {len(load)}; free motion: load median {median:.0f}, "
        f"> {reactive:g} on {over_reactive:.2f} % of ticks; "
        f"in contact: load > {alarm:g} on {over_alarm:.0f} % "
        f"of {int(contact.sum())} ticks; {temperature}"
    )
    return out.getvalue()


def snapshot(path: Path, pose_raw: tuple[int, ...] = (560, 530, 490, 512)) -> Path:
    """Oblique and top views of the arm in its box, rendered off-screen (TinyRenderer)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from xrm_teleop.sim.bullet import pybullet as p

    arm = Arm(ArmConfig())
    try:
        arm.reset(pose_raw)
        views = {
            "oblique": ([0.55, -0.35, 0.75], [0.15, 0, 0.28], [0, 0, 1]),
            "top": ([0.15, 0.0, 0.95], [0.15, 0, 0.3], [1, 0, 0]),
        }
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
        for ax, (title, (eye, target, up)) in zip(axes, views.items()):
            view = p.computeViewMatrix(eye, target, up)
            proj = p.computeProjectionMatrixFOV(50, 4 / 3, 0.01, 5)
            w, h, rgb, _, _ = p.getCameraImage(
                640, 480, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=arm.client
            )
            ax.imshow(np.reshape(rgb, (h, w, 4))[:, :, :3])
            ax.set_title(f"{title} (shoulder at Present Position {pose_raw[0]})")
            ax.axis("off")
        path = Path(path)
        fig.savefig(path, dpi=80, bbox_inches="tight")
        plt.close(fig)
        return path
    finally:
        arm.close()
