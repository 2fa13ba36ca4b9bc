"""Each stage's share of the tick, from an instrumented copy of ``loop.tick`` (benchmark only).

``instrumented_tick`` is ``loop.tick`` with ``time.perf_counter_ns`` around every stage call,
and ``_arm_step`` is ``Arm.step`` with the physics (``stepSimulation``) timed apart from the
servo emulation around it (joint-state reads, the AX-12 law, the torque writes, the contact
query); the register read (``ServoBank.apply`` + ``ServoBank.read``) is timed as its own row.
Both copies must compute exactly what the package does: ``tests/test_bench_stages.py``
checks a trial through them is bit-identical to one through ``loop.tick``.

``run_trial`` drives the trial (its bookkeeping — events, clock — is the "loop" row), with
``loop.tick`` swapped for the instrumented copy only inside ``patched_tick``.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from pathlib import Path

from xrm_teleop.sim import loop
from xrm_teleop.sim.arm import Arm, ArmState
from xrm_teleop.sim.bullet import pybullet as p
from xrm_teleop.sim.servo import ServoBank

from .common import Figure, info, median

SECTION = "stage shares"
# Rows in tick order; "servo:" rows add up to the servo emulation.
STAGES = (
    "input",
    "controller",
    "servo: goal + register read",
    "servo: joint-state reads",
    "servo: AX-12 law",
    "servo: torque writes",
    "servo: contact query",
    "physics (stepSimulation)",
    "learner",
    "policy",
    "tactors",
    "recording",
)


class Timers:
    """Nanoseconds per stage, accumulated over a trial; physics also split by wall contact."""

    def __init__(self) -> None:
        self.ns = dict.fromkeys(STAGES, 0)
        # [ns, ticks, contact points] of physics on ticks ending in contact / free
        self.physics_contact = [0, 0, 0]
        self.physics_free = [0, 0, 0]


def _arm_step(arm: Arm, servos: ServoBank, timers: Timers) -> ArmState:
    """Arm.step (no disturbance) with its pieces timed into ``timers``."""
    acc = timers.ns
    ns = time.perf_counter_ns
    c, body, ids = arm.client, arm.body, arm.joint_ids
    get_states, set_motors, step_sim = (
        p.getJointStates,
        p.setJointMotorControlArray,
        p.stepSimulation,
    )
    torque_mode = p.TORQUE_CONTROL
    unused = arm._unused  # the placeholder lists Arm.step passes (same call, same cost)
    control = servos.control_torques
    reads = law = writes = physics = 0
    t0 = ns()
    states = arm._states if arm._states is not None else get_states(body, ids, c)
    reads += ns() - t0
    s0 = s1 = s2 = s3 = 0.0
    for _ in range(arm.config.substeps):
        t1 = ns()
        tau = control(states)
        t2 = ns()
        set_motors(body, ids, torque_mode, unused, unused, tau, unused, unused, c)
        t3 = ns()
        step_sim(c)
        t4 = ns()
        states = get_states(body, ids, c)
        t5 = ns()
        s0 += tau[0]
        s1 += tau[1]
        s2 += tau[2]
        s3 += tau[3]
        law += t2 - t1
        writes += t3 - t2
        physics += t4 - t3
        reads += t5 - t4
    arm._states = states
    n = arm.config.substeps
    t1 = ns()
    points = p.getContactPoints(body, arm.box, physicsClientId=c)
    contact = bool(points)
    t2 = ns()
    bucket = timers.physics_contact if contact else timers.physics_free
    bucket[0] += physics
    bucket[1] += 1
    bucket[2] += len(points)
    acc["servo: joint-state reads"] += reads
    acc["servo: AX-12 law"] += law
    acc["servo: torque writes"] += writes
    acc["servo: contact query"] += t2 - t1
    acc["physics (stepSimulation)"] += physics
    return ArmState(
        q=tuple(s[0] for s in states),
        qd=tuple(s[1] for s in states),
        torque_nm=(s0 / n, s1 / n, s2 / n, s3 / n),
        contact=contact,
    )


def instrumented_tick(
    rig: loop.Rig, k: int, now_s: float, late: bool, timers: Timers
) -> loop.TickResult:
    """loop.tick, stage by stage, with each stage's time added to ``timers``."""
    ns = time.perf_counter_ns
    acc = timers.ns
    xrm = rig.arm  # the simulated XRM's step, opened up into its three parts
    dt = xrm.period_s
    t0 = ns()
    sample = rig.input.read(now_s)
    t1 = ns()
    command = rig.controller.step(sample)
    t2 = ns()
    xrm.servos.apply(command, xrm.q, dt, xrm.physics.config.max_goal_lead_rad)
    t3 = ns()
    state = _arm_step(xrm.physics, xrm.servos, timers)
    t4 = ns()
    xrm.q = state.q
    readings = xrm.servos.read(state.q, state.qd, state.torque_nm, dt, state.contact)
    t5 = ns()
    pred = rig.learner.step(readings)
    t6 = ns()
    cue = rig.policy.step(readings, pred, command)
    t7 = ns()
    rig.tactors.render(cue)
    t8 = ns()
    rig.recorder.log(k, now_s, sample, command, readings, pred, cue, late)
    t9 = ns()
    acc["input"] += t1 - t0
    acc["controller"] += t2 - t1
    acc["servo: goal + register read"] += (t3 - t2) + (t5 - t4)
    acc["learner"] += t6 - t5
    acc["policy"] += t7 - t6
    acc["tactors"] += t8 - t7
    acc["recording"] += t9 - t8
    return loop.TickResult(sample, command, readings, pred, cue)


class _TimedClose:
    """Wraps the recorder so its final write (in run_trial's finally) counts as recording."""

    def __init__(self, recorder, timers: Timers) -> None:
        self._recorder, self._timers = recorder, timers
        self.log = recorder.log

    def close(self, complete: bool) -> None:
        t0 = time.perf_counter_ns()
        try:
            self._recorder.close(complete)
        finally:
            self._timers.ns["recording"] += time.perf_counter_ns() - t0

    def __getattr__(self, name: str):
        return getattr(self._recorder, name)


@contextlib.contextmanager
def patched_tick(timers: Timers):
    """``loop.tick`` -> the instrumented copy, for this block only."""
    original = loop.tick

    def tick(rig, k, now_s, late=False):
        return instrumented_tick(rig, k, now_s, late, timers)

    loop.tick = tick
    try:
        yield
    finally:
        loop.tick = original


def instrumented_trial(arm: Arm, folder: Path, name: str, ticks: int) -> tuple[Timers, float]:
    """One full-stage trial through the instrumented tick: (timers, wall seconds)."""
    from .bench_trial import full_rig

    timers = Timers()
    rig = full_rig(arm, folder, name, "trial")
    rig.recorder = _TimedClose(rig.recorder, timers)
    with patched_tick(timers):
        t0 = time.perf_counter()
        loop.run_trial(rig, ticks)
        wall = time.perf_counter() - t0
    return timers, wall


def bare_contact_points(arm: Arm, ticks: int = 400) -> float:
    """Mean contact points on touching ticks of the "bare, same motion" sweep (untimed)."""
    from xrm_teleop.sim.scripted import sweep_script

    arm.reset()
    c, body, ids = arm.client, arm.body, arm.joint_ids
    script = sweep_script(4.0)
    touching = points = 0
    for k in range(ticks):
        v = script(k * arm.config.period_s)[0]
        p.setJointMotorControlArray(
            body,
            ids,
            p.VELOCITY_CONTROL,
            targetVelocities=[v, 0, 0, 0],
            forces=[1.5] * 4,
            physicsClientId=c,
        )
        for _ in range(arm.config.substeps):
            p.stepSimulation(c)
        n = len(p.getContactPoints(body, arm.box, physicsClientId=c))
        touching += n > 0
        points += n
    return points / touching if touching else 0.0


def run(repeats: int = 2, ticks: int = 6000) -> list[Figure]:
    """us per tick and share of the tick for every stage (medians of ``repeats`` trials)."""
    folder = Path(tempfile.mkdtemp(prefix="xrm-bench-stages-"))
    arm = Arm()
    per: dict[str, list[float]] = {s: [] for s in (*STAGES, "loop", "servo emulation")}
    walls = []
    phys = {"contact": [], "free": [], "share": [], "points": []}
    try:
        for i in range(repeats):
            timers, wall = instrumented_trial(arm, folder, f"stages{i}", ticks)
            walls.append(wall)
            total_ns = wall * 1e9
            for name, v in timers.ns.items():
                per[name].append(v / ticks / 1e3)
            servo = sum(v for n, v in timers.ns.items() if n.startswith("servo:"))
            per["servo emulation"].append(servo / ticks / 1e3)
            per["loop"].append((total_ns - sum(timers.ns.values())) / ticks / 1e3)
            n_sub = arm.config.substeps
            for key, (ns_, n, _pts) in (
                ("contact", timers.physics_contact),
                ("free", timers.physics_free),
            ):
                if n:
                    phys[key].append(ns_ / (n * n_sub) / 1e3)
            c_ticks = timers.physics_contact[1]
            phys["share"].append(c_ticks / ticks * 100)
            if c_ticks:
                phys["points"].append(timers.physics_contact[2] / c_ticks)
        bare_points = bare_contact_points(arm)
    finally:
        arm.close()
        shutil.rmtree(folder, ignore_errors=True)
    tick_us = median(walls) / ticks * 1e6
    us = {name: median(v) for name, v in per.items()}
    top_level = (
        "input",
        "controller",
        "servo emulation",
        "physics (stepSimulation)",
        "learner",
        "policy",
        "tactors",
        "recording",
        "loop",
    )
    slowest = max(top_level, key=lambda n: us[n])
    slowest_py = max((n for n in top_level if not n.startswith("physics")), key=lambda n: us[n])
    figures = [
        info(
            SECTION,
            "instrumented tick (all stages)",
            tick_us,
            "us/tick",
            f"slowest: {slowest}; slowest Python: {slowest_py}",
        ),
    ]
    # STAGES in tick order, with the servo total ahead of its parts and the loop's own share last
    first_servo = next(i for i, n in enumerate(STAGES) if n.startswith("servo:"))
    order = (*STAGES[:first_servo], "servo emulation", *STAGES[first_servo:], "loop")
    for name in order:
        label = f"  {name[len('servo: ') :]}" if name.startswith("servo:") else name
        mark = (
            "slowest stage"
            if name == slowest
            else ("slowest Python stage" if name == slowest_py else "")
        )
        figures.append(
            Figure(
                SECTION,
                label,
                us[name],
                "us/tick",
                anchor="share of the tick",
                ratio=us[name] / tick_us,
                note=mark,
            )
        )
    if phys["contact"] and phys["free"]:
        at = next(i for i, f in enumerate(figures) if f.name.startswith("physics")) + 1
        figures[at:at] = [
            info(
                SECTION,
                "  physics per substep, arm touching the box",
                median(phys["contact"]),
                "us",
                f"{median(phys['share']):.0f} % of ticks",
            ),
            info(SECTION, "  physics per substep, free", median(phys["free"]), "us"),
            Figure(
                SECTION,
                "  contact points while touching (trial)",
                median(phys["points"]),
                "",
                anchor=f"bare, same motion {bare_points:.2g}",
                ratio=median(phys["points"]) / bare_points if bare_points else None,
                note="compliant held joints let the wrist touch too",
            ),
        ]
    rec = us["recording"]
    figures.append(
        Figure(
            "recording",
            "recording share, in-trial (instrumented)",
            rec / (tick_us - rec) * 100,
            "%",
            anchor="rest of the tick",
            note="log + close; steadier than trial vs trial",
        )
    )
    return figures
