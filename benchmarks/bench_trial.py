"""Headless trial speed: a 5-minute trial with every stage on vs bare PyBullet stepping.

The trial is 6,000 ticks at ``ArmConfig().substeps``, driven by ``ScriptedInput(sweep_script(4.0))``
through ``loop.make_rig`` / ``loop.run_trial`` with the real stages: ``Learner()``,
``make_policy("predictive")``, ``NullRenderer()`` and a ``TrialRecorder`` (Parquet + rerun
``.rrd``) writing into a temporary folder. Anchors, all measured in the same run:

- "bare, same motion" (the target comparison, ratio <= 1.3): ``stepSimulation`` only on the
  same URDFs and substeps, the shoulder driven by PyBullet's own velocity motor (set once
  per tick) through the same wall-to-wall sweep. Its other joints are held rigid by that
  motor, so only the fingertip touches the wall (1 contact point, where the compliant held
  joints of the real trial let the wrist touch too: 2-3 points); its physics is cheaper;
- "bare, at rest": ``stepSimulation`` only, nothing moving (the cheapest possible physics);
- "physics replay": the torques the trial applied, recorded substep by substep and replayed
  open-loop (``setJointMotorControlArray`` + ``stepSimulation``): bit-identical physics to
  the trial, so trial / replay is the cost of everything but physics and torque writes.

Recording overhead compares the same trial with a ``TrialRecorder``, an in-memory table
(``MemoryRecorder``) and no recorder at all.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from xrm_teleop.experiment.recording import TrialRecorder
from xrm_teleop.predict.learner import Learner
from xrm_teleop.predict.policies import make_policy
from xrm_teleop.sim.arm import Arm
from xrm_teleop.sim.bullet import pybullet as p
from xrm_teleop.sim.loop import MemoryRecorder, make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script
from xrm_teleop.sim.servo import ServoConfig
from xrm_teleop.sim.stages import NullRenderer

from .common import Figure, info, median, peak_rss_mb, rss_mb, spread, target

SECTION = "headless trial"
TICKS = 6000  # 5 minutes at 20 Hz
SWEEP_S = 4.0
RATIO_TARGET = 1.3
RECORDING_TARGET_PCT = 10.0


class Stopwatch:
    """Wall and process-CPU seconds of a block (CPU time is steadier on a shared machine)."""

    def __enter__(self) -> Stopwatch:
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self._w
        self.cpu = time.process_time() - self._c


class NoRecorder:
    """The recorder stage switched off entirely (no table at all)."""

    def log(self, *args: object) -> None:
        pass

    def close(self, complete: bool) -> None:
        pass


# ---- anchors ---------------------------------------------------------------------------------
def bare_at_rest(arm: Arm, ticks: int = TICKS) -> Stopwatch:
    """Time of ``ticks * substeps`` bare ``stepSimulation`` calls, arm at rest."""
    arm.reset()
    c, n = arm.client, arm.config.substeps
    step = p.stepSimulation
    with Stopwatch() as sw:
        for _ in range(ticks * n):
            step(c)
    return sw


def bare_same_motion(arm: Arm, ticks: int = TICKS) -> Stopwatch:
    """Time of bare stepping with the shoulder swept by PyBullet's velocity motor."""
    arm.reset()
    c, n, body, ids = arm.client, arm.config.substeps, arm.body, arm.joint_ids
    script = sweep_script(SWEEP_S)
    period = arm.config.period_s
    step, motors, mode = p.stepSimulation, p.setJointMotorControlArray, p.VELOCITY_CONTROL
    forces = [1.5] * 4  # AX-12A stall torque, N*m
    with Stopwatch() as sw:
        for k in range(ticks):
            v = script(k * period)[0] * 1.0  # full stick = 1.0 rad/s, as the controller
            motors(body, ids, mode, targetVelocities=[v, 0, 0, 0], forces=forces, physicsClientId=c)
            for _ in range(n):
                step(c)
    return sw


def record_torques(ticks: int = TICKS) -> tuple[list[list[float]], tuple[float, ...]]:
    """Every substep's motor torques of one full-stage trial (fresh arm), and its final q."""
    with tempfile.TemporaryDirectory(prefix="xrm-bench-") as tmp:
        arm = Arm()
        try:
            rig = full_rig(arm, Path(tmp), "full")
            law = rig.arm.servos.control_torques
            torques: list[list[float]] = []
            keep = torques.append

            def recording_law(states):  # instance attribute: Arm.step looks it up per tick
                tau = law(states)
                keep(tau)
                return tau

            rig.arm.servos.control_torques = recording_law
            run_trial(rig, ticks)
            return torques, rig.arm.q
        finally:
            arm.close()


def physics_replay(torques: list[list[float]], ticks: int = TICKS) -> tuple[Stopwatch, tuple]:
    """Time to replay recorded torques open-loop on a fresh arm; also its final q."""
    arm = Arm()
    try:
        arm.reset()
        arm.set_gear_friction(ServoConfig().gear_friction_nm)
        c, body, ids = arm.client, arm.body, arm.joint_ids
        step, motors, mode = p.stepSimulation, p.setJointMotorControlArray, p.TORQUE_CONTROL
        unused = [0.0] * len(ids)  # the same positional call form as Arm.step
        with Stopwatch() as sw:
            for tau in torques:
                motors(body, ids, mode, unused, unused, tau, unused, unused, c)
                step(c)
        q = tuple(s[0] for s in p.getJointStates(body, ids, physicsClientId=c))
        return sw, q
    finally:
        arm.close()


# ---- the trial -------------------------------------------------------------------------------
def full_rig(arm: Arm, folder: Path, name: str, recorder: str = "trial"):
    """A rig with every stage on; ``recorder`` is "trial" (Parquet + .rrd), "memory", "none"."""
    if recorder == "trial":
        rec = TrialRecorder(folder / name, {"task": "bench"})
    elif recorder == "memory":
        rec = MemoryRecorder("bench")
    else:
        rec = NoRecorder()
    rig = make_rig(
        ScriptedInput(sweep_script(SWEEP_S)),
        arm=arm,
        seed=1,
        learner=Learner(),
        policy=make_policy("predictive"),
        tactors=NullRenderer(),
        recorder=rec,
    )
    rig.reset_pose()
    return rig


def timed_trial(arm: Arm, folder: Path, name: str, recorder: str, ticks: int = TICKS):
    """Time of one trial (run_trial, recorder close included) and its rig."""
    rig = full_rig(arm, folder, name, recorder)
    with Stopwatch() as sw:
        outcome = run_trial(rig, ticks)
    if not outcome.complete:
        raise RuntimeError(f"benchmark trial stopped after {outcome.ticks} ticks")
    return sw, rig


def run(repeats: int = 3, ticks: int = TICKS) -> list[Figure]:
    """All headless-trial figures, medians of ``repeats`` interleaved runs."""
    sim_s = ticks * 0.05
    keys = ("rest", "motion", "none", "memory", "full", "replay")
    t: dict[str, list[float]] = {k: [] for k in keys}  # wall seconds
    cpu: dict[str, list[float]] = {k: [] for k in keys}  # process CPU seconds
    sizes: dict[str, list[int]] = {"parquet": [], "rrd": []}
    replay_matches = True
    folder = Path(tempfile.mkdtemp(prefix="xrm-bench-trial-"))
    arm = Arm()

    def measure(key: str, i: int) -> None:
        nonlocal replay_matches
        if key == "rest":
            sw = bare_at_rest(arm, ticks)
        elif key == "motion":
            sw = bare_same_motion(arm, ticks)
        elif key == "replay":
            torques, q_trial = record_torques(ticks)
            sw, q_replay = physics_replay(torques, ticks)
            replay_matches &= q_trial == q_replay
        else:
            sw, rig = timed_trial(arm, folder, f"{key}{i}", {"full": "trial"}.get(key, key), ticks)
            if key == "full":
                sizes["parquet"].append(rig.recorder.parquet_path.stat().st_size)
                sizes["rrd"].append(rig.recorder.rrd_path.stat().st_size)
        t[key].append(sw.wall)
        cpu[key].append(sw.cpu)

    try:
        for i in range(repeats):
            # rotate the order each repeat so a change in machine load hits every figure
            for key in keys[i % len(keys) :] + keys[: i % len(keys)]:
                measure(key, i)
    finally:
        arm.close()
        shutil.rmtree(folder, ignore_errors=True)

    m = {k: median(v) for k, v in t.items()}

    def ratio(a: str, b: str, clock: dict = t) -> float:  # median of same-repeat ratios
        return median([x / y for x, y in zip(clock[a], clock[b])])

    def pct(a: str, b: str, clock: dict = t) -> float:
        return (ratio(a, b, clock) - 1.0) * 100.0

    r_motion = ratio("full", "motion")
    overhead = pct("full", "none")
    table_only = pct("memory", "none")
    s = SECTION
    return [
        Figure(
            s,
            "5-min trial (6,000 ticks), all stages on",
            m["full"],
            "s",
            anchor=f"bare, same motion (target <= {RATIO_TARGET:g}x)",
            ratio=r_motion,
            verdict="ok" if r_motion <= RATIO_TARGET else "over",
            note=f"the target ratio; CPU-time ratio {ratio('full', 'motion', cpu):.3g}; "
            f"{spread(t['full'])}",
        ),
        Figure(
            s,
            "  same trial vs bare, at rest",
            m["full"],
            "s",
            anchor=f"bare, at rest {m['rest']:.3g} s",
            ratio=ratio("full", "rest"),
            note=f"CPU-time ratio {ratio('full', 'rest', cpu):.3g}",
        ),
        Figure(
            s,
            "  same trial vs physics replay",
            m["full"],
            "s",
            anchor=f"physics replay {m['replay']:.3g} s",
            ratio=ratio("full", "replay"),
            note=("identical physics (q matches)" if replay_matches else "replay DIVERGED")
            + f"; CPU-time ratio {ratio('full', 'replay', cpu):.3g}",
        ),
        info(s, "bare, same motion (velocity-motor sweep)", m["motion"], "s", spread(t["motion"])),
        info(s, "bare, at rest", m["rest"], "s", spread(t["rest"])),
        info(s, "physics replay (trial torques, open loop)", m["replay"], "s", spread(t["replay"])),
        info(
            s, "real-time factor, all stages on", sim_s / m["full"], "x", "simulated s per wall s"
        ),
        info(s, "ticks per wall second, all stages on", ticks / m["full"], "ticks/s"),
        target(
            "recording",
            "recording overhead (Parquet + .rrd vs none)",
            overhead,
            "%",
            RECORDING_TARGET_PCT,
            note=f"CPU time: {pct('full', 'none', cpu):.1f} %; "
            f"{m['full']:.3g} s vs {m['none']:.3g} s",
        ),
        info(
            "recording",
            "  in-memory table only (MemoryRecorder)",
            table_only,
            "%",
            f"CPU time: {pct('memory', 'none', cpu):.1f} %",
        ),
        info(
            "recording",
            "Parquet bytes per 5-min trial",
            median(sizes["parquet"]),
            "B",
            "zstd; fast-clock trial",
        ),
        info(
            "recording",
            ".rrd bytes per 5-min trial",
            median(sizes["rrd"]),
            "B",
            "fast clock: one rerun batch per 5 s of wall time",
        ),
    ]


def one_trial(ticks: int = TICKS) -> list[Figure]:
    """One full-stage trial, alone in its process: the parent records this process's peak RSS."""
    folder = Path(tempfile.mkdtemp(prefix="xrm-bench-rss-"))
    arm = Arm()
    try:
        before = rss_mb()
        sw, _ = timed_trial(arm, folder, "rss", "trial", ticks)
        return [
            info("memory", "one trial: RSS before it starts", before, "MB"),
            info(
                "memory",
                "one trial: peak RSS (VmHWM)",
                peak_rss_mb(),
                "MB",
                f"trial {sw.wall:.3g} s",
            ),
        ]
    finally:
        arm.close()
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    for fig in run(repeats=1):
        print(f"{fig.name:<56} {fig.value:10.3f} {fig.unit:<6} {fig.anchor} {fig.ratio or ''}")
