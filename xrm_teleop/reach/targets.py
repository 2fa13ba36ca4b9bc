"""The reaching task: a seeded sequence of fingertip targets, and when each one is reached.

A target is a point for the fingertip pad centre in the box frame (``reach.geometry``) with a
tolerance radius; it is **reached** once the pad centre, computed from the servos' Present
Positions, has stayed within the tolerance for ``hold_s``. The next target then shows from
the next tick. The same rule runs live (``TargetTracker.step``) and in the analysis
(``replay_reached``), so the measures never depend on anything the table does not hold.

Every target needs at least two joints from the posture that reached the one before it (the
canonical posture: shoulder and elbow only, ``two_joint_ik``), and a share of them lies close
to a side wall, where an overshoot meets the wall.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from xrm_teleop.config import check
from xrm_teleop.reach.geometry import (
    JOINT_LIMIT_RAD,
    ArmGeometry,
    arm_geometry,
    joint_angles,
    tip,
    tips,
    two_joint_ik,
    wall_clearance,
)

START_POSTURE = (0.0, 0.0, 0.0, 0.0)  # the centred start pose, arm straight


@dataclass
class ReachConfig:
    """``[reach]`` in a protocol: the targets of every reach task (m, s)."""

    target_seed: int = 0  # one sequence for every subject and every reach task
    n_targets: int = 120  # more than anyone reaches in a 5-minute task
    tolerance_m: float = 0.02  # radius around the target the pad centre must stay within
    hold_s: float = 0.5
    near_wall_fraction: float = 0.4  # targets whose pad would be this close to a side wall:
    wall_gap_m: tuple[float, float] = (0.0, 0.008)  # pad surface to wall, m
    min_radius_m: float = 0.12  # target distance from the shoulder axis
    max_radius_m: float = 0.23  # < reach - tolerance: the shoulder alone never gets there
    min_step_m: float = 0.06  # consecutive targets at least this far apart
    u_range_m: tuple[float, float] = (0.10, 0.24)  # along the box centre line
    max_elbow_rad: float = 1.8  # the canonical posture folds the elbow at most this far
    max_shoulder_rad: float = 1.0
    # shared control ([reach] too: one place for the reach tasks' settings)
    autonomy: float = 1.0  # 0 = the subject's speed untouched; 1 = the full slowdown
    min_speed_fraction: float = 0.15  # slowest the assist makes the arm (of the command)
    # adaptive switching
    switch_gamma: float = 0.95  # horizon of the joint-use predictions (20 ticks = 1 s)
    switch_alpha: float = 0.1
    load_gamma: float = 0.8  # horizon of the reach load forecast (5 ticks = 0.25 s)
    load_alpha: float = 0.1
    lateral_bin_m: float = 0.01  # the load forecast's bins of the pad's v coordinate

    def validate(self) -> None:
        check(self.target_seed >= 0, "target_seed", "must be >= 0")
        check(1 <= self.n_targets <= 10_000, "n_targets", "must be 1-10000")
        check(0.002 <= self.tolerance_m <= 0.1, "tolerance_m", "must be 0.002-0.1 m")
        check(0.0 <= self.hold_s <= 10.0, "hold_s", "must be 0-10 s")
        check(0.0 <= self.near_wall_fraction <= 1.0, "near_wall_fraction", "must be 0-1")
        lo, hi = self.wall_gap_m
        check(0.0 <= lo <= hi <= 0.1, "wall_gap_m", "need 0 <= low <= high <= 0.1 m")
        check(
            0.0 < self.min_radius_m < self.max_radius_m,
            "max_radius_m",
            "need 0 < min_radius_m < max_radius_m",
        )
        check(self.min_step_m >= 0.0, "min_step_m", "must be >= 0 m")
        u_lo, u_hi = self.u_range_m
        check(0.0 <= u_lo < u_hi <= 0.3, "u_range_m", "need 0 <= low < high <= 0.3 m")
        check(0.1 <= self.max_elbow_rad <= JOINT_LIMIT_RAD, "max_elbow_rad", "must be 0.1-2.6 rad")
        check(0.1 <= self.max_shoulder_rad <= JOINT_LIMIT_RAD, "max_shoulder_rad", "0.1-2.6 rad")
        check(0.0 <= self.autonomy <= 1.0, "autonomy", "must be 0-1")
        check(0.0 < self.min_speed_fraction <= 1.0, "min_speed_fraction", "must be in (0, 1]")
        for name in ("switch_gamma", "load_gamma"):
            check(0.0 <= getattr(self, name) < 1.0, name, "must be in [0, 1)")
        for name in ("switch_alpha", "load_alpha"):
            check(0.0 < getattr(self, name) <= 1.0, name, "must be in (0, 1]")
        check(0.001 <= self.lateral_bin_m <= 0.1, "lateral_bin_m", "must be 0.001-0.1 m")


@dataclass(frozen=True)
class Target:
    """One fingertip target (box frame, m)."""

    index: int
    u: float
    v: float
    tolerance_m: float
    hold_s: float
    near_wall: bool
    posture: tuple[float, ...]  # the canonical shoulder-and-elbow posture that reaches it

    def to_mapping(self) -> dict:
        return {
            "index": self.index,
            "u": round(self.u, 5),
            "v": round(self.v, 5),
            "tolerance_m": self.tolerance_m,
            "hold_s": self.hold_s,
            "near_wall": self.near_wall,
        }


def single_joint_reach(q, target: tuple[float, float], geom: ArmGeometry, steps: int = 361):
    """The closest the pad gets to ``target`` moving one joint of ``q`` alone, per joint (m)."""
    out = []
    angles = np.linspace(-JOINT_LIMIT_RAD, JOINT_LIMIT_RAD, steps)
    for j in range(len(q)):
        postures = np.tile(np.asarray(q, dtype=float), (steps, 1))
        postures[:, j] = angles
        pads = tips(postures, geom)
        out.append(float(np.hypot(pads[:, 0] - target[0], pads[:, 1] - target[1]).min()))
    return out


def canonical_posture(
    prev, point, geom: ArmGeometry, config: ReachConfig | None = None
) -> tuple[float, ...] | None:
    """Shoulder-and-elbow posture reaching ``point`` from ``prev``, clear of the walls; the
    smaller joint change of the two bends (None if neither fits)."""
    config = config or ReachConfig()
    base = (prev[0], prev[1], 0.0, 0.0)
    fits = [
        s
        for s in two_joint_ik(base, 0, 1, point, geom)
        if wall_clearance(s, geom) > 0.005
        and abs(s[1]) <= config.max_elbow_rad
        and abs(s[0]) <= config.max_shoulder_rad
    ]
    if not fits:
        return None
    return min(fits, key=lambda s: abs(s[0] - prev[0]) + abs(s[1] - prev[1]))


def make_targets(config: ReachConfig, geom: ArmGeometry | None = None) -> list[Target]:
    """The seeded target sequence (the same for a given config, on every machine)."""
    config.validate()
    geom = geom or arm_geometry()
    rng = np.random.default_rng(np.random.SeedSequence([config.target_seed, 22]))
    tol = config.tolerance_m
    lo_gap, hi_gap = config.wall_gap_m
    out: list[Target] = []
    prev_posture = START_POSTURE
    prev_point = tip(START_POSTURE, geom)
    u_lo, u_hi = config.u_range_m
    tries = 0
    near = bool(rng.random() < config.near_wall_fraction)
    while len(out) < config.n_targets:
        tries += 1
        if tries > 2000:
            raise ValueError("reach: cannot place the targets with these settings")
        if near:
            side = 1.0 if rng.random() < 0.5 else -1.0
            gap = lo_gap + (hi_gap - lo_gap) * rng.random()
            v = side * (geom.wall_v - geom.pad_radius - gap)
        else:
            v = (geom.wall_v - geom.pad_radius - hi_gap - 0.02) * (2.0 * rng.random() - 1.0)
        u = u_lo + (u_hi - u_lo) * rng.random()
        r = math.hypot(u, v)
        if not config.min_radius_m <= r <= config.max_radius_m:
            continue
        if math.hypot(u - prev_point[0], v - prev_point[1]) < config.min_step_m:
            continue
        posture = canonical_posture(prev_posture, (u, v), geom, config)
        if posture is None:
            continue
        # at least two joints: no single joint of the last posture brings the pad there
        if min(single_joint_reach(prev_posture, (u, v), geom)) <= tol:
            continue
        out.append(Target(len(out), u, v, tol, config.hold_s, near, posture))
        prev_posture, prev_point = posture, (u, v)
        near = bool(rng.random() < config.near_wall_fraction)  # the kind of the next one
        tries = 0
    return out


@dataclass
class TargetTracker:
    """Which target is showing and when it is reached, tick by tick (Present Positions in).

    ``on_show(target, tick)`` and ``on_reach(target, tick)`` are told as it happens (the
    session emits events and draws the target from them).
    """

    targets: list[Target]
    period_s: float
    geom: ArmGeometry = field(default_factory=arm_geometry)
    on_show: Callable[[Target, int], None] | None = None
    on_reach: Callable[[Target, int], None] | None = None

    def __post_init__(self) -> None:
        self.index = 0
        self.inside_ticks = 0
        self.shown_tick: list[int] = []
        self.reached_tick: list[int] = []
        self.distance_m = math.nan
        self._hold_ticks = [
            max(1, math.ceil(t.hold_s / self.period_s - 1e-9)) for t in self.targets
        ]
        self._tick = 0

    @property
    def current(self) -> Target | None:
        return self.targets[self.index] if self.index < len(self.targets) else None

    def start(self) -> None:
        """Show the first target (tick 0)."""
        self._show(0)

    def _show(self, tick: int) -> None:
        target = self.current
        self.inside_ticks = 0
        if target is not None:
            self.shown_tick.append(tick)
            if self.on_show is not None:
                self.on_show(target, tick)

    def step(self, position_raw, tick: int) -> bool:
        """This tick's Present Positions; True when the showing target was reached now."""
        target = self.current
        if target is None:
            return False
        u, v = tip(joint_angles(position_raw), self.geom)
        self.distance_m = math.hypot(u - target.u, v - target.v)
        if self.distance_m <= target.tolerance_m:
            self.inside_ticks += 1
        else:
            self.inside_ticks = 0
        if self.inside_ticks < self._hold_ticks[target.index]:
            return False
        self.reached_tick.append(tick)
        if self.on_reach is not None:
            self.on_reach(target, tick)
        self.index += 1
        self._show(tick + 1)
        return True

    @property
    def reached(self) -> int:
        return len(self.reached_tick)


def replay_reached(
    positions: np.ndarray, targets: list[Target], period_s: float, geom: ArmGeometry | None = None
) -> TargetTracker:
    """The tracker run over a trial's Present Positions (n, 4): what the live task saw."""
    tracker = TargetTracker(targets, period_s, geom or arm_geometry())
    tracker.start()
    for k, row in enumerate(np.asarray(positions).tolist()):
        tracker.step(row, k)
    return tracker


def targets_from_metadata(meta: dict) -> list[Target]:
    """The targets a reach trial's metadata lists (``reach.targets``)."""
    rows = (meta.get("reach") or {}).get("targets") or []
    return [
        Target(
            int(r["index"]),
            float(r["u"]),
            float(r["v"]),
            float(r["tolerance_m"]),
            float(r["hold_s"]),
            bool(r.get("near_wall", False)),
            (),
        )
        for r in rows
    ]


@dataclass(frozen=True)
class ReachScene:
    """What a sighted subject sees in a reach task: the arm's joint angles (box frame, rad,
    before its own vision noise) and the target on show (None once all are done)."""

    q: tuple[float, ...]
    target: Target | None


ReachView = Callable[[], ReachScene]
