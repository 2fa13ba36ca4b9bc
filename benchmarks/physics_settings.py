"""Engine settings chosen by measurement: cost and fidelity of each variant, on the same runs.

    python -m benchmarks.physics_settings                 # every variant, ~4 minutes
    python -m benchmarks.physics_settings --study         # + the seeded demo study per variant
    python -m benchmarks.physics_settings --only pybullet-defaults,chosen --study
    python -m benchmarks.physics_settings --try "substeps=8,solver_iterations=5"
    python -m benchmarks.physics_settings --instructions  # + callgrind instruction counts

A variant is ``ArmConfig`` with some fields changed: ``pybullet-defaults`` is what the arm ran
before the settings were measured (PyBullet 3.2.7's own engine settings, 12 substeps),
``chosen`` is today's ``ArmConfig()``, and every other variant moves one setting of ``chosen``
(back to PyBullet's default, or one step cheaper). Each variant gets a fresh ``Arm`` and runs:

- static load calibration: a known external torque on the held shoulder (0.3, 0.75, 1.2,
  -0.9 N*m, no noise, no friction), Present Load after 3 s;
- contact bins: a slow sweep (stick 0.15) into each wall, the shoulder's Present Position at
  first contact (bins 12 and 18);
- the flexing arm: 3 s at full stick into each wall (``tests/test_flex.py``): the shoulder's
  final position (bins 11 and 19), the elbow's and wrist's fold, the load while travelling;
- wall penetration at full speed: the deepest contact of any substep of those pushes and of
  the wall-to-wall sweep (``getContactPoints`` before every substep's law);
- free-motion load noise: the full-stick wall-to-wall sweep of 60 s (seed 1): shoulder load
  on the ticks without contact;
- cost: CPU time of that sweep without the probes (median of ``--repeats`` runs interleaved
  over the variants), per tick and of ``stepSimulation`` alone; with ``--instructions`` also
  the instructions executed inside ``stepSimulation`` (valgrind/callgrind: deterministic);
- with ``--study``: the seeded demo (five subjects x four 5-minute tasks, seed 0), its
  Fig. 3 (summed load per condition, per-subject order) and Fig. 4 (wall-bin visits and load).

Each figure is compared with ``pybullet-defaults`` against the tolerance printed beside it;
a variant "holds" when every figure is within. Results also go to
``out/bench/physics-settings.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from xrm_teleop.signals import JOINTS
from xrm_teleop.sim.arm import Arm, ArmConfig, EngineSettings
from xrm_teleop.sim.bullet import pybullet as p
from xrm_teleop.sim.loop import make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script
from xrm_teleop.sim.servo import ServoBank, ServoConfig, decode_signed

REPO = Path(__file__).resolve().parent.parent
BIN = 32  # Present Position units per learner bin
SWEEP_TICKS = 1200  # 60 s, full stick wall to wall (tests/test_arm_servo.py)
PUSH_TICKS = 60  # 3 s at full stick from the centre (tests/test_flex.py)
SLOW_TICKS = 200  # stick 0.15 into a wall
CALIBRATION_NM = (0.3, 0.75, 1.2, -0.9)
BASE = "pybullet-defaults"
# PyBullet 3.2.7's own settings (each checked: set explicitly, a bit-identical run)
PYBULLET_DEFAULTS = EngineSettings(
    solver_iterations=50,
    residual_threshold=1e-7,
    split_impulse=True,
    contact_erp=0.08,
    global_cfm=0.0,
    contact_breaking_threshold_m=0.02,
    cone_friction=True,
    deterministic_overlapping_pairs=False,
    collision_margin_m=None,
)
SLOPES = (2, 4, 8, 16, 32, 64, 128)  # the Compliance Slope steps (e-manual)
CHATTER_SPEED_RAW = 50  # Present Speed units (~0.6 rad/s): held joints still move this fast


# ---- variants ----------------------------------------------------------------------------
def _with(config: ArmConfig, **changes) -> ArmConfig:
    """``config`` with ArmConfig fields and EngineSettings fields (by name) changed."""
    arm_fields = {f.name for f in dataclasses.fields(ArmConfig)}
    engine = dataclasses.replace(
        config.engine, **{k: v for k, v in changes.items() if k not in arm_fields}
    )
    return dataclasses.replace(
        config, engine=engine, **{k: v for k, v in changes.items() if k in arm_fields}
    )


def variants() -> dict[str, ArmConfig]:
    """Every variant measured, by name."""
    chosen = ArmConfig()
    d = PYBULLET_DEFAULTS
    base = dataclasses.replace(chosen, substeps=12, engine=d)
    c = chosen.engine
    out = {BASE: base, "chosen": chosen}
    # each setting of ``chosen`` back at PyBullet's default, where it differs
    for f in dataclasses.fields(EngineSettings):
        if getattr(c, f.name) != getattr(d, f.name):
            out[f"{f.name}={getattr(d, f.name)}"] = _with(chosen, **{f.name: getattr(d, f.name)})
    if chosen.substeps != 12:
        out["substeps=12"] = _with(chosen, substeps=12)
    # one step cheaper (or different) than ``chosen``, setting by setting
    cheaper = {
        "solver_iterations": [max(1, c.solver_iterations // 2), max(1, c.solver_iterations // 4)],
        "substeps": [chosen.substeps - 2, chosen.substeps - 4],
        "residual_threshold": [1e-4, 1e-3],
        "split_impulse": [not c.split_impulse],
        "contact_erp": [0.2, 0.02],
        "global_cfm": [1e-4],
        "contact_breaking_threshold_m": [0.005],
        "cone_friction": [not c.cone_friction],
        "deterministic_overlapping_pairs": [not c.deterministic_overlapping_pairs],
        "collision_margin_m": [0.0, 0.004],
    }
    for name, values in cheaper.items():
        for v in values:
            label = f"{name}={v}"
            current = chosen.substeps if name == "substeps" else getattr(c, name)
            if v == current or label in out or (name == "substeps" and v < 1):
                continue
            out[label] = _with(chosen, **{name: v})
    return out


def parse_try(spec: str) -> ArmConfig:
    """``"substeps=8,solver_iterations=5"`` -> ArmConfig() with those fields changed."""
    types = {f.name: f.type for f in dataclasses.fields(EngineSettings)}
    changes = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        key, _, raw = item.partition("=")
        if key == "substeps":
            changes[key] = int(raw)
        elif key in types:
            kind = str(types[key])
            if "bool" in kind:
                changes[key] = raw.lower() in ("1", "true", "yes")
            elif "int" in kind:
                changes[key] = int(raw)
            else:
                changes[key] = None if raw.lower() == "none" else float(raw)
        else:
            raise SystemExit(f"--try: unknown setting {key!r} (substeps or {', '.join(types)})")
    config = _with(ArmConfig(), **changes)
    config.validate()
    return config


# ---- probes ------------------------------------------------------------------------------
class PenetrationProbe:
    """Deepest contact (m) between arm and box, checked before every substep's AX-12 law."""

    def __init__(self, arm: Arm, servos: ServoBank) -> None:
        self.deepest = 0.0
        law = servos.control_torques
        body, box, c = arm.body, arm.box, arm.client

        def probed(*args):
            for point in p.getContactPoints(body, box, physicsClientId=c):
                if -point[8] > self.deepest:
                    self.deepest = -point[8]
            return law(*args)

        servos.control_torques = probed  # the arm looks the law up on the bank every tick


def _trial(arm: Arm, script, ticks: int, seed: int = 0, probe: bool = False, servo_config=None):
    rig = make_rig(ScriptedInput(script), arm=arm, seed=seed, servo_config=servo_config)
    rig.reset_pose()
    probe_ = PenetrationProbe(arm, rig.arm.servos) if probe else None
    if not run_trial(rig, ticks).complete:
        raise RuntimeError("a fidelity run did not complete")
    return rig.recorder.columns(), (probe_.deepest if probe_ else 0.0)


# ---- fidelity ----------------------------------------------------------------------------
def static_load(arm: Arm) -> list[int]:
    """Signed Present Load (raw) of the shoulder holding against each known torque."""
    loads = []
    for torque in CALIBRATION_NM:
        servos = ServoBank(ServoConfig(gear_friction_nm=0.0, load_noise_sd=0.0))
        arm.set_gear_friction(0.0)
        servos.hold(arm.reset())
        for _ in range(60):  # 3 s to settle
            st = arm.step(servos, disturbance_nm=(torque, 0.0, 0.0, 0.0))
        r = servos.read(st.q, st.qd, st.torque_nm, 0.05, st.contact)
        loads.append(decode_signed(r.load[0]))
    arm.set_gear_friction(ServoConfig().gear_friction_nm)
    return loads


def stiffest_stable_slope(arm: Arm) -> int:
    """The smallest Compliance Slope (all four servos) that holds still after a short move.

    The law is explicit (torque from the state at the start of each substep), so a stiff
    enough slope makes a joint chatter between the torque caps; a longer substep lowers the
    stiffness at which that starts.
    """
    for slope in SLOPES:
        config = ServoConfig(compliance_slope=slope, distal_compliance_slope=slope)
        rig = make_rig(
            ScriptedInput(lambda t: (0.5 if t < 0.4 else 0.0, 0.0)), arm=arm, servo_config=config
        )
        rig.reset_pose()
        run_trial(rig, 40)
        cols = rig.recorder.columns()
        settled = max(int((cols[f"{j}_speed"][30:] & 1023).max()) for j in JOINTS)
        if settled < CHATTER_SPEED_RAW:
            return slope
    return 0


def fidelity(config: ArmConfig) -> dict:
    """Every fidelity figure of one variant (fresh arm)."""
    arm = Arm(config)
    try:
        out: dict = {"static_load": static_load(arm)}
        expected = [-round(t / 1.5 * 1023) for t in CALIBRATION_NM]  # the motor resists
        out["static_load_error_pct"] = max(
            abs(got - want) / abs(want) * 100 for got, want in zip(out["static_load"], expected)
        )
        deepest = 0.0
        for side, name in ((+1, "left"), (-1, "right")):
            cols, _ = _trial(arm, lambda t, s=side: (0.15 * s, 0.0), SLOW_TICKS)
            first = int(np.argmax(cols["contact"]))
            out[f"contact_{name}"] = int(cols["shoulder_position"][first]) if first else -1
            cols, depth = _trial(arm, lambda t, s=side: (float(s), 0.0), PUSH_TICKS, probe=True)
            deepest = max(deepest, depth)
            pos = cols["shoulder_position"].astype(int)
            onset = int(np.argmax(cols["contact"]))
            far = int(np.argmax(side * pos >= side * pos[-1]))
            load = cols["shoulder_load_magnitude"].astype(int)
            out[f"flex_{name}_final"] = int(pos[-1])
            out[f"flex_{name}_elbow"] = int(cols["elbow_position"][-1]) - 512
            out[f"flex_{name}_wrist"] = int(cols["wrist_position"][-1]) - 512
            out[f"flex_{name}_ticks_to_depth"] = far - onset
            out[f"flex_{name}_travel_load_min"] = int(load[onset + 4 : far + 1].min())
        out["push_penetration_mm"] = deepest * 1e3
        cols, depth = _trial(arm, sweep_script(4.0), SWEEP_TICKS, seed=1, probe=True)
        out["sweep_penetration_mm"] = depth * 1e3
        load = cols["shoulder_load_magnitude"].astype(float)
        free = ~cols["contact"]
        out["free_load_mean"] = float(load[free].mean())
        out["free_load_sd"] = float(load[free].std())
        out["free_load_median"] = float(np.median(load[free]))
        out["free_load_over_420_pct"] = float((load[free] > 420).mean() * 100)
        out["contact_ticks_pct"] = float(cols["contact"].mean() * 100)
        out["stiffest_stable_slope"] = stiffest_stable_slope(arm)
        return out
    finally:
        arm.close()


# ---- cost --------------------------------------------------------------------------------
def cost_once(config: ArmConfig, ticks: int = SWEEP_TICKS) -> tuple[float, float]:
    """CPU seconds of the sweep trial and of its ``stepSimulation`` calls alone."""
    arm = Arm(config)
    step, clock = p.stepSimulation, time.thread_time
    spent = [0.0]

    def timed_step(client):
        t = clock()
        step(client)
        spent[0] += clock() - t

    try:
        rig = make_rig(ScriptedInput(sweep_script(4.0)), arm=arm, seed=1)
        rig.reset_pose()
        t0 = clock()
        run_trial(rig, ticks)
        total = clock() - t0
        rig = make_rig(ScriptedInput(sweep_script(4.0)), arm=arm, seed=1)
        rig.reset_pose()
        p.stepSimulation = timed_step  # the second run times the physics alone
        try:
            run_trial(rig, ticks)
        finally:
            p.stepSimulation = step
        return total, spent[0]
    finally:
        arm.close()


def instructions(config: ArmConfig, ticks: int = 160) -> int | None:
    """Instructions executed inside ``stepSimulation`` over ``ticks`` sweep ticks (callgrind)."""
    if shutil.which("valgrind") is None:
        return None
    data = json.dumps(dataclasses.asdict(config))
    with tempfile.TemporaryDirectory(prefix="xrm-cg-") as tmp:
        cmd = [
            "valgrind",
            "--tool=callgrind",
            f"--callgrind-out-file={tmp}/cg.out",
            "--toggle-collect=pybullet_stepSimulation",
            sys.executable,
            "-m",
            "benchmarks.physics_settings",
            "--child-sweep",
            data,
            "--ticks",
            str(ticks),
        ]
        env = dict(os.environ, PYTHONPATH=str(REPO))
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
        found = re.search(r"Collected : (\d+)", proc.stderr)
        return int(found.group(1)) if found else None


def _config_from_json(data: str) -> ArmConfig:
    raw = json.loads(data)
    engine = EngineSettings(**raw.pop("engine"))
    raw["start_pose"] = tuple(raw["start_pose"])
    return ArmConfig(**raw, engine=engine)


# ---- the seeded demo study ---------------------------------------------------------------
def study(config: ArmConfig) -> dict:
    """The demo's study (five bundled subjects, seed 0) on this arm: Fig. 3 and Fig. 4."""
    from xrm_teleop.analysis import compute_analysis
    from xrm_teleop.experiment.protocol import load_protocol
    from xrm_teleop.experiment.study import find_profiles, run_study

    out = Path(tempfile.mkdtemp(prefix="xrm-physics-study-"))
    try:
        protocol = dataclasses.replace(load_protocol(None), arm=config)
        t0 = time.perf_counter()
        results = run_study(protocol, find_profiles(None), out, rerun=False, progress=False)
        wall = time.perf_counter() - t0
        if not all(r.complete for r in results):
            raise RuntimeError("a study session did not complete")
        analysis = compute_analysis(out)
        c = analysis.stats.conditions
        bins = analysis.bins

        def frac(task: str, which) -> float:
            return sum(bins[task].mean_fraction[b] for b in which) * 100

        walls = (11, 12, 18, 19, 20)
        per = {t: c[t].per_subject for t in ("no_feedback", "reactive", "predictive")}
        return {
            "study_wall_s": wall,
            "summed_none_k": c["no_feedback"].mean / 1e3,
            "summed_reactive_k": c["reactive"].mean / 1e3,
            "summed_predictive_k": c["predictive"].mean / 1e3,
            "predictive_below_reactive": sum(
                per["predictive"][s] < per["reactive"][s] for s in per["reactive"]
            ),
            "reactive_below_none": sum(
                per["reactive"][s] < per["no_feedback"][s] for s in per["reactive"]
            ),
            "subjects": len(per["reactive"]),
            "wall_bins_reactive_pct": frac("reactive", walls),
            "wall_bins_predictive_pct": frac("predictive", walls),
            "bins13_17_predictive_pct": frac("predictive", range(13, 18)),
            "bin11_reactive_pct": bins["reactive"].mean_fraction[11] * 100,
            "bin19_reactive_pct": bins["reactive"].mean_fraction[19] * 100,
            "bin11_reactive_load_k": bins["reactive"].mean_load[11] / 1e3,
            "bin19_reactive_load_k": bins["reactive"].mean_load[19] / 1e3,
            "bins11_19_predictive_load_k": (
                bins["predictive"].mean_load[11] + bins["predictive"].mean_load[19]
            )
            / 1e3,
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


# ---- tolerances --------------------------------------------------------------------------
def _within(units: float):
    return lambda got, base: abs(got - base) <= units


def _at_most_more(amount: float):
    return lambda got, base: got <= base + amount


def _relative(frac: float):
    return lambda got, base: abs(got - base) <= frac * abs(base)


def _all_within(units: float):
    return lambda got, base: all(abs(g - b) <= units for g, b in zip(got, base))


def _same_bin(got, base):
    return got // BIN == base // BIN and abs(got - base) <= 3


def _paper(test):
    return lambda got, base: test(got)


def _above_and_within(floor: float, units: float):
    return lambda got, base: got > floor and abs(got - base) <= units


def _above_and_relative(floor: float, frac: float):
    return lambda got, base: got > floor and abs(got - base) <= frac * abs(base)


# figure -> (label, tolerance text, check(got, base))
TOLERANCES: dict[str, tuple[str, str, object]] = {
    "static_load": ("static load, raw (0.3/0.75/1.2/-0.9 N*m)", "each +-2", _all_within(2)),
    "static_load_error_pct": ("  worst error vs the torque, %", "<= 5", _paper(lambda v: v <= 5)),
    "contact_left": ("first contact, left (bin 18)", "same bin, +-3", _same_bin),
    "contact_right": ("first contact, right (bin 12)", "same bin, +-3", _same_bin),
    "flex_left_final": ("flexed shoulder, left (bin 19)", "same bin, +-3", _same_bin),
    "flex_right_final": ("flexed shoulder, right (bin 11)", "same bin, +-3", _same_bin),
    "flex_left_elbow": ("  elbow fold, left, units", "+-3", _within(3)),
    "flex_right_elbow": ("  elbow fold, right, units", "+-3", _within(3)),
    "flex_left_wrist": ("  wrist fold, left, units", "+-2", _within(2)),
    "flex_right_wrist": ("  wrist fold, right, units", "+-2", _within(2)),
    "flex_left_ticks_to_depth": ("  ticks to full depth, left", "+-2", _within(2)),
    "flex_right_ticks_to_depth": ("  ticks to full depth, right", "+-2", _within(2)),
    "flex_left_travel_load_min": ("  load while travelling, left", "+-30", _within(30)),
    "flex_right_travel_load_min": ("  load while travelling, right", "+-30", _within(30)),
    "push_penetration_mm": ("penetration, full-stick push, mm", "<= +0.5", _at_most_more(0.5)),
    "sweep_penetration_mm": ("penetration, full-stick sweep, mm", "<= +0.5", _at_most_more(0.5)),
    "free_load_mean": ("free-motion load mean", "+-2", _within(2)),
    "free_load_sd": ("free-motion load sd", "+-2", _within(2)),
    "free_load_median": ("free-motion load median", "+-2", _within(2)),
    "free_load_over_420_pct": ("  free-motion load > 420, %", "< 1", _paper(lambda v: v < 1)),
    "contact_ticks_pct": ("sweep ticks in contact, %", "+-1", _within(1)),
    "stiffest_stable_slope": ("stiffest Compliance Slope without chatter", "same", _within(0)),
    "summed_none_k": ("Fig. 3 summed load, none, x10^3", "+-5 %", _relative(0.05)),
    "summed_reactive_k": ("Fig. 3 summed load, reactive, x10^3", "+-5 %", _relative(0.05)),
    "summed_predictive_k": ("Fig. 3 summed load, predictive, x10^3", "+-5 %", _relative(0.05)),
    "predictive_below_reactive": ("  subjects predictive < reactive", "all", _within(0)),
    "reactive_below_none": ("  subjects reactive < none", "all", _within(0)),
    "wall_bins_reactive_pct": ("Fig. 4 wall bins, reactive, % ticks", "+-3", _within(3)),
    "wall_bins_predictive_pct": ("Fig. 4 wall bins, predictive, %", "+-1", _within(1)),
    "bins13_17_predictive_pct": ("  bins 13-17, predictive, %", "> 90", _paper(lambda v: v > 90)),
    "bin11_reactive_pct": ("  bin 11, reactive, % ticks", "> 1, +-1", _above_and_within(1, 1)),
    "bin19_reactive_pct": ("  bin 19, reactive, % ticks", "> 1, +-1", _above_and_within(1, 1)),
    "bin11_reactive_load_k": (
        "  bin 11 load, reactive, k",
        "> 50, +-20 %",
        _above_and_relative(50, 0.2),
    ),
    "bin19_reactive_load_k": (
        "  bin 19 load, reactive, k",
        "> 50, +-20 %",
        _above_and_relative(50, 0.2),
    ),
    "bins11_19_predictive_load_k": ("  bins 11+19 load, predictive, k", "< 10 % reactive", None),
}


def judge(name: str, got, base, row: dict) -> bool:
    _, _, test = TOLERANCES[name]
    if name == "bins11_19_predictive_load_k":
        reactive = row.get("bin11_reactive_load_k", 0) + row.get("bin19_reactive_load_k", 0)
        return got < 0.1 * reactive
    return bool(test(got, base))


# ---- the table ---------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, list):
        return "/".join(str(x) for x in v)
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 100 else f"{v:,.0f}"
    return str(v)


def describe(config: ArmConfig) -> str:
    e = config.engine
    margin = "as loaded" if e.collision_margin_m is None else f"{e.collision_margin_m:g} m"
    return (
        f"substeps {config.substeps}, iterations {e.solver_iterations}, residual "
        f"{e.residual_threshold:g}, split impulse {int(e.split_impulse)}, contact ERP "
        f"{e.contact_erp:g}, CFM {e.global_cfm:g}, breaking {e.contact_breaking_threshold_m:g} m, "
        f"cone friction {int(e.cone_friction)}, deterministic pairs "
        f"{int(e.deterministic_overlapping_pairs)}, margin {margin}"
    )


def print_table(rows: dict[str, dict], configs: dict[str, ArmConfig]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(160, Console().width))
    names = list(rows)
    base = rows[BASE]
    table = Table(title="Engine settings: cost and fidelity vs pybullet-defaults", show_edge=False)
    table.add_column("figure", no_wrap=True)
    table.add_column("tolerance", no_wrap=True)
    for n in names:
        table.add_column(n, justify="right")
    cost_rows = [
        ("tick_us", "sweep tick, CPU us (median)"),
        ("physics_us", "  stepSimulation, CPU us per tick"),
        ("cost_ratio", "  tick vs pybullet-defaults"),
        ("physics_ratio", "  physics vs pybullet-defaults"),
        ("physics_minstr_per_tick", "  stepSimulation, M instructions/tick"),
        ("study_wall_s", "study wall, s (2 workers)"),
    ]
    for key, label in cost_rows:
        if any(key in rows[n] for n in names):
            table.add_row(label, "", *(_fmt(rows[n].get(key, "")) for n in names))
    table.add_section()
    verdict = dict.fromkeys(names, True)
    for key, (label, tol, _) in TOLERANCES.items():
        if key not in base:
            continue
        cells = []
        for n in names:
            if key not in rows[n]:
                cells.append("")
                continue
            ok = judge(key, rows[n][key], base[key], rows[n])
            verdict[n] &= ok
            cells.append(_fmt(rows[n][key]) + ("" if ok else " [bold red]x[/]"))
        table.add_row(label, tol, *cells)
    table.add_section()
    table.add_row(
        "holds (every figure within)",
        "",
        *("[green]yes[/]" if verdict[n] else "[bold red]no[/]" for n in names),
    )
    console.print(table)
    for n in names:
        console.print(f"[bold]{n}[/]: {describe(configs[n])}")


# the columns of ``--markdown`` (one row per variant): the figures that moved anywhere
MARKDOWN = (
    ("cost_ratio", "tick CPU vs before"),
    ("physics_ratio", "physics CPU vs before"),
    ("physics_minstr_per_tick", "physics M instr/tick"),
    ("contact_left", "contact L/R"),
    ("flex_left_final", "flexed L/R"),
    ("flex_left_wrist", "wrist fold L"),
    ("flex_left_ticks_to_depth", "ticks to depth"),
    ("flex_left_travel_load_min", "travel load"),
    ("push_penetration_mm", "push mm"),
    ("sweep_penetration_mm", "sweep mm"),
    ("free_load_sd", "free load mean/sd"),
    ("contact_ticks_pct", "contact %"),
    ("stiffest_stable_slope", "stiffest slope"),
    ("summed_reactive_k", "Fig. 3 none/reactive/predictive k"),
    ("wall_bins_reactive_pct", "Fig. 4 wall bins R/P %"),
    ("bin11_reactive_pct", "bins 11/19 reactive %"),
)
PAIRED = {  # figures shown together in one cell
    "contact_left": ("contact_left", "contact_right"),
    "flex_left_final": ("flex_left_final", "flex_right_final"),
    "free_load_sd": ("free_load_mean", "free_load_sd"),
    "summed_reactive_k": ("summed_none_k", "summed_reactive_k", "summed_predictive_k"),
    "wall_bins_reactive_pct": ("wall_bins_reactive_pct", "wall_bins_predictive_pct"),
    "bin11_reactive_pct": ("bin11_reactive_pct", "bin19_reactive_pct"),
}


def print_markdown(rows: dict[str, dict]) -> None:
    """The table for docs/simulation-facts.md: a variant per row, failed figures in bold."""
    base = rows[BASE]
    columns = [(k, label) for k, label in MARKDOWN if any(k in r for r in rows.values())]
    print("| variant | " + " | ".join(label for _, label in columns) + " | holds |")
    print("|---" * (len(columns) + 2) + "|")
    for name, row in rows.items():
        cells, holds = [], True
        for key in TOLERANCES:
            if key in row and key in base:
                holds &= judge(key, row[key], base[key], row)
        for key, _ in columns:
            parts = []
            for k in PAIRED.get(key, (key,)):
                if k not in row:
                    continue
                text = _fmt(row[k])
                if k in TOLERANCES and k in base and not judge(k, row[k], base[k], row):
                    text = f"**{text}**"
                parts.append(text)
            cells.append("/".join(parts))
        print(f"| {name} | " + " | ".join(cells) + f" | {'yes' if holds else 'no'} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.physics_settings", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--only", default="", help="comma list of variant names")
    parser.add_argument(
        "--try", dest="tries", action="append", default=[], help='extra variant, "k=v,k=v"'
    )
    parser.add_argument("--study", action="store_true", help="also run the demo study per variant")
    parser.add_argument("--instructions", action="store_true", help="callgrind instruction counts")
    parser.add_argument("--instruction-ticks", type=int, default=160, help="sweep ticks counted")
    parser.add_argument("--repeats", type=int, default=5, help="cost runs per variant")
    parser.add_argument("--no-fidelity", action="store_true", help="cost only")
    parser.add_argument("--markdown", action="store_true", help="also print a markdown table")
    parser.add_argument("--from-json", type=Path, help="print the tables of an earlier run")
    default_json = REPO / "out" / "bench" / "physics-settings.json"
    parser.add_argument("--json", type=Path, default=default_json)
    parser.add_argument("--child-sweep", default="", help=argparse.SUPPRESS)
    parser.add_argument("--ticks", type=int, default=SWEEP_TICKS, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child_sweep:  # one sweep for callgrind to count
        arm = Arm(_config_from_json(args.child_sweep))
        rig = make_rig(ScriptedInput(sweep_script(4.0)), arm=arm, seed=1)
        rig.reset_pose()
        run_trial(rig, args.ticks)
        return 0

    if args.from_json:  # tables only, from a results file
        rows = json.loads(args.from_json.read_text())["rows"]
        print_markdown(rows)
        return 0
    configs = variants()
    for spec in args.tries:
        configs[f"try:{spec}"] = parse_try(spec)
    if args.only:
        wanted = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = [w for w in wanted if w not in configs]
        if unknown:
            parser.error(f"unknown variant(s) {unknown}; known: {', '.join(configs)}")
        tried = [k for k in configs if k.startswith("try:")]
        keep = [BASE] + [w for w in wanted if w != BASE] + tried
        configs = {k: configs[k] for k in dict.fromkeys(keep)}
    rows: dict[str, dict] = {n: {} for n in configs}
    load = os.getloadavg()[0]
    print(f"[physics] {len(configs)} variants, load {load:.2f}", file=sys.stderr, flush=True)
    ticks_cpu: dict[str, list[float]] = {n: [] for n in configs}
    phys_cpu: dict[str, list[float]] = {n: [] for n in configs}
    for r in range(args.repeats):  # interleaved, so a change of machine load hits every variant
        for n, config in configs.items():
            total, physics = cost_once(config)
            ticks_cpu[n].append(total)
            phys_cpu[n].append(physics)
        print(f"[physics] cost repeat {r + 1}/{args.repeats}", file=sys.stderr, flush=True)
    for n in configs:
        rows[n]["tick_us"] = statistics.median(ticks_cpu[n]) / SWEEP_TICKS * 1e6
        rows[n]["physics_us"] = statistics.median(phys_cpu[n]) / SWEEP_TICKS * 1e6
        rows[n]["cost_ratio"] = statistics.median(
            [a / b for a, b in zip(ticks_cpu[n], ticks_cpu[BASE])]
        )
        rows[n]["physics_ratio"] = statistics.median(
            [a / b for a, b in zip(phys_cpu[n], phys_cpu[BASE])]
        )
    for n, config in configs.items():
        if args.instructions:
            count = instructions(config, args.instruction_ticks)
            if count is not None:
                rows[n]["physics_minstr_per_tick"] = count / args.instruction_ticks / 1e6
        if not args.no_fidelity:
            rows[n].update(fidelity(config))
        if args.study:
            rows[n].update(study(config))
        print(f"[physics] {n} measured", file=sys.stderr, flush=True)
    print_table(rows, configs)
    if args.markdown:
        print_markdown(rows)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "load_average_at_start": load,
                "variants": {n: describe(c) for n, c in configs.items()},
                "rows": rows,
            },
            indent=1,
        )
    )
    print(f"results: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
