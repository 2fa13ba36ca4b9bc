"""Predictions in control: adaptive switching and shared control for the reach tasks.

**Adaptive switching** (after Edwards et al. 2014, 2016; BLINC's brachIOplexus): one GVF per
joint predicts that joint's discounted future use (cumulant 1 on ticks it is the active joint
and moving), from the active joint, the joint moved before it and whether the active joint
is moving. When the operator starts a run of switches, the list is ordered by those
predictions, highest first, and frozen until a joint moves: the first flick goes to the joint
predicted to be wanted next, the second to the runner-up, and so on. With adaptation off the
list is the controller's fixed order (shoulder -> elbow -> wrist -> hand).

**Shared control** (the paper's future work: "shared control and sliding-scale autonomy"): a
GVF forecasts the whole arm's load (cumulant: the four servos' Present Load magnitudes
summed) from the arm's **lateral extent**: the sideways position of whichever part (a servo
body or the fingertip pad) reaches furthest out, in bins of ``lateral_bin_m``, times that
edge's lateral motion (still / left / right), all from Present Position by forward
kinematics (``geometry.outer_edge``); plus a bias. It is the paper's state (position bin x
direction) moved from the shoulder angle to the arm's side that can meet a wall. The paper's
own learner cannot serve: in a reach the shoulder angle alone does not say where the walls
are, and a forecast on the fingertip alone misses the servo bodies that hit them
(docs/functional-task.md has both measurements). Each tick the forecast is read for the
motion the operator *commands*: the active joint's velocity carried to the edge's lateral
velocity. Only a command towards a forecast impact is slowed; a command away from a wall, or
along it, reads the low forecast of that motion and passes untouched, so the operator keeps
full control everywhere except on the way into a wall; and once the arm meets the wall (its
summed load above the onset, or the active joint held still against the command) the
command passes too: the impact is no longer ahead, and slowing then only kept the operator
pressed against the wall longer (measured: a 20 s slow slide along a wall at ~150 load). The
command is scaled by
``1 - autonomy * (1 - min_speed_fraction) * ramp``, where ``ramp`` rises from 0 at the onset
to 1 at twice the onset. The onset is the **free-motion envelope** of the summed load,
calibrated from the reach warm-up (``calibrate``): the median plus four robust sds of its
moving ticks, the paper's "thresholds proportional to the noise level" (its reactive rule,
mean + 4 sd). A forecast above it says "load beyond what free motion produces is coming";
the analysis measures impact load against the same envelope.

Both read only what a real XRM reports (Present Position and Load) and the controller's own
command, so they run the same on ``--arm dxl:``. The load forecast learns in the warm-up
tasks only (frozen in the tests, as the paper's predictor); the switching predictions keep
learning in every reach task ("learned as the task goes").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from xrm_teleop.errors import DataError
from xrm_teleop.predict.learner import TD0
from xrm_teleop.reach.geometry import ArmGeometry, arm_geometry, joint_angles, outer_edge
from xrm_teleop.reach.targets import ReachConfig
from xrm_teleop.signals import JOINTS, MAGNITUDE_MASK
from xrm_teleop.sim.servo import RAD_PER_UNIT

N = len(JOINTS)
ARRAY_PREFIX = "reach_"  # the assist's arrays in a session's weights.npz
DIR_STILL, DIR_LEFT, DIR_RIGHT = 0, 1, 2
# Blocked: over this many ticks (0.25 s) the active joint moved less than this share of the
# travel commanded, judged once the command adds up to this many position units (0.02 rad,
# four times the position resolution).
BLOCK_TICKS = 5
BLOCK_FRACTION = 0.25
BLOCK_MIN_UNITS = 4.0
# lateral travel of the arm's outer edge per tick (m) below which it counts as still: a
# fraction of the slowest deliberate motion (0.1 rad/s at the hand, 0.02 m lever, 50 ms)
STILL_M = 0.0002


@dataclass
class AssistState:
    """This tick's predictions (for the console, events and tests)."""

    use: tuple[float, ...] = (0.0,) * N  # per joint, discounted future use
    load_forecast: float = 0.0  # expected summed load, load units ((1 - gamma) w.x)
    speed_factor: float = 1.0
    commanded_forecast: float = 0.0  # the forecast for the commanded motion (load units)
    order: tuple[int, ...] = ()  # the switch list of the run in progress
    # the arm meets something now: the active joint held still against its command, or the
    # summed load above the free-motion envelope (shared control then stands back)
    in_contact: bool = False


class JointUsePredictor:
    """One TD(0) GVF per joint on (active joint, last other joint moved, moving) + bias."""

    def __init__(self, gamma: float, alpha: float) -> None:
        self.n_features = N * N * 2 + 1
        self.bias = self.n_features - 1
        self.weights = [[0.0] * self.n_features for _ in range(N)]
        self._kernels = [TD0(w, alpha, gamma, self.bias) for w in self.weights]
        self._factor = 1.0 - gamma
        self._prev = -1
        self.learning = True

    def reset_episode(self) -> None:
        self._prev = -1

    @staticmethod
    def index(active: int, other: int, moving: bool) -> int:
        return (active * N + other) * 2 + int(moving)

    def step(self, active: int, other: int, moving: bool) -> tuple[float, ...]:
        idx = self.index(active, other, moving)
        if self.learning and self._prev >= 0:
            for j, kern in enumerate(self._kernels):
                kern.update(self._prev, idx, 1.0 if (moving and active == j) else 0.0)
        self._prev = idx
        return self.predict(idx)

    def predict(self, idx: int) -> tuple[float, ...]:
        b = self.bias
        return tuple((w[idx] + w[b]) * self._factor for w in self.weights)


class LoadForecast:
    """A TD(0) GVF of the summed load on (outer edge's lateral bin, its direction) + bias."""

    def __init__(self, config: ReachConfig, geom: ArmGeometry) -> None:
        self.bin_m = config.lateral_bin_m
        self.half = geom.wall_v + 0.03  # bins span the box and a little past the walls
        self.n_bins = int(math.ceil(2 * self.half / self.bin_m))
        self.n_features = self.n_bins * 3 + 1
        self.bias = self.n_features - 1
        self.weights = [0.0] * self.n_features
        self._kernel = TD0(self.weights, config.load_alpha, config.load_gamma, self.bias)
        self._factor = 1.0 - config.load_gamma
        self._prev = -1
        self.learning = False

    def reset_episode(self) -> None:
        self._prev = -1

    def index(self, v: float, direction: int) -> int:
        b = int((v + self.half) / self.bin_m)
        b = min(self.n_bins - 1, max(0, b))
        return b * 3 + direction

    def step(self, v: float, direction: int, summed_load: float) -> float:
        idx = self.index(v, direction)
        if self.learning and self._prev >= 0:
            self._kernel.update(self._prev, idx, summed_load)
        self._prev = idx
        w = self.weights
        return (w[idx] + w[self.bias]) * self._factor

    def value(self, v: float, direction: int) -> float:
        """The forecast (load units) with the outer edge at ``v`` moving in ``direction``."""
        w = self.weights
        return (w[self.index(v, direction)] + w[self.bias]) * self._factor


def robust_envelope(samples) -> float | None:
    """Median + 4 robust sd (1.4826 MAD, at least 1) of ``samples``; None below 20 of them."""
    data = np.asarray(samples, dtype=float)
    if data.size < 20:
        return None
    median = float(np.median(data))
    sd = 1.4826 * float(np.median(np.abs(data - median)))
    return median + 4.0 * max(sd, 1.0)


def _direction(dv: float) -> int:
    """Still, left (+v) or right (-v) for a lateral step ``dv`` (m) in one tick."""
    return DIR_STILL if abs(dv) < STILL_M else (DIR_LEFT if dv > 0 else DIR_RIGHT)


def summed_load(load_raw) -> int:
    """The four servos' Present Load magnitudes summed (raw units)."""
    return sum(x & MAGNITUDE_MASK for x in load_raw)


class ControlAssist:
    """The controller's helper in a reach task: the switch order and the speed factor.

    One per session (it keeps what it learned across tasks). ``begin_task`` sets this task's
    mode; the controller asks ``next_joint`` on a switch and ``speed_factor`` for each
    command; ``observe`` takes each finished tick's command and readings.
    """

    def __init__(
        self,
        config: ReachConfig,
        joints: tuple[int, ...],
        geom: ArmGeometry | None = None,
        period_s: float = 0.05,
    ) -> None:
        self.config = config
        self.geom = geom or arm_geometry()
        self.period_s = period_s
        self.fixed_order = tuple(joints)
        self.use = JointUsePredictor(config.switch_gamma, config.switch_alpha)
        self.load = LoadForecast(config, self.geom)
        self.adaptive = False
        self.autonomy = 0.0
        self.onset: float | None = None  # calibrated after the warm-ups
        self.state = AssistState()
        # summed load on the moving ticks of the warm-ups: the reach warm-up's, and all
        self._calib_reach: list[float] = []
        self._calib_all: list[float] = []
        self.begin_task(adaptive=False, autonomy=0.0, learn_load=False)

    # -- per task --
    def begin_task(
        self, *, adaptive: bool, autonomy: float, learn_load: bool, reach_warmup: bool = False
    ) -> None:
        """This task's mode. ``learn_load``: the load forecast learns (the warm-ups);
        ``reach_warmup``: its moving ticks calibrate the free-motion envelope."""
        self.adaptive = adaptive
        self.autonomy = autonomy
        self.load.learning = learn_load
        self._reach_warmup = reach_warmup and learn_load
        self.use.reset_episode()
        self.load.reset_episode()
        self._run: list[int] | None = None  # the frozen switch list of a run of switches
        self._run_pos = 0
        self._last_moved = -1
        self._other = -1
        # the arm's outer edge at the last reading: (lateral position m, m/rad per joint)
        self._edge: tuple[float, tuple[float, ...]] | None = None
        self._recent: list[tuple[int, float, int]] = []  # (joint, rad/s, Present Position)
        self.state = AssistState()

    def calibrate(self) -> float | None:
        """The free-motion envelope (the shared-control onset) from the warm-ups' moving
        ticks: the reach warm-up's when it has enough, else every warm-up's (the paper's
        training pushes on the walls by design, so its moving ticks are a worse sample of
        free motion). Keeps an earlier value when there are too few (None if none)."""
        onset = robust_envelope(self._calib_reach) or robust_envelope(self._calib_all)
        if onset is not None:
            self.onset = onset
        return self.onset

    # -- the controller's side --
    def order(self, active: int) -> tuple[int, ...]:
        """The joints a run of switches from ``active`` visits, in order."""
        fixed = self.fixed_order
        i = fixed.index(active) if active in fixed else -1
        cycle = tuple(fixed[(i + k) % len(fixed)] for k in range(1, len(fixed) + 1))
        if not self.adaptive:
            return cycle
        others = [j for j in cycle if j != active]
        use = self.state.use
        others.sort(key=lambda j: -use[j])  # stable: ties keep the fixed order
        return (*others, active)

    def next_joint(self, active: int) -> int:
        if self._run is None:
            self._run = list(self.order(active))
            self._run_pos = 0
            self.state.order = tuple(self._run)
        joint = self._run[self._run_pos % len(self._run)]
        self._run_pos += 1
        return joint

    def commanded_direction(self, joint: int, velocity_rad_s: float) -> int:
        """The outer edge's lateral direction (still / left / right) if ``joint`` turns at
        ``velocity_rad_s`` from the last posture read, for one tick."""
        if self._edge is None:
            return DIR_STILL
        dv = self._edge[1][joint] * velocity_rad_s * self.period_s
        return _direction(dv)

    def _blocked(self, joint: int, velocity_rad_s: float, position_raw: int) -> bool:
        """The last ``BLOCK_TICKS`` commanded ``joint`` the same way and it moved less than
        ``BLOCK_FRACTION`` of the commanded travel: something holds it (a wall)."""
        recent = self._recent
        recent.append((joint, velocity_rad_s, int(position_raw)))
        if len(recent) > BLOCK_TICKS + 1:
            recent.pop(0)
        if len(recent) <= BLOCK_TICKS or velocity_rad_s == 0.0:
            return False
        sign = math.copysign(1.0, velocity_rad_s)
        if any(j != joint or v * sign <= 0.0 for j, v, _ in recent[1:]):
            return False
        commanded = sum(abs(v) for _, v, _ in recent[1:]) * self.period_s / RAD_PER_UNIT
        if commanded < BLOCK_MIN_UNITS:
            return False  # too slow a command to tell in whole position units
        moved = (recent[-1][2] - recent[0][2]) * sign
        return moved < BLOCK_FRACTION * commanded

    def speed_factor(self, joint: int, velocity_rad_s: float) -> float:
        if self.autonomy <= 0.0 or self.onset is None or self._edge is None:
            return 1.0
        if self.state.in_contact:
            # the forecast impact is here already: slowing now would not soften it, only
            # hold the operator against the wall longer (sliding along it, or pinned there)
            return 1.0
        direction = self.commanded_direction(joint, velocity_rad_s)
        p = self.load.value(self._edge[0], direction)
        self.state.commanded_forecast = p
        ramp = min(1.0, max(0.0, (p - self.onset) / self.onset))
        return 1.0 - self.autonomy * (1.0 - self.config.min_speed_fraction) * ramp

    # -- after each tick --
    def observe(self, command, readings) -> None:
        active = command.active_joint
        moving = command.velocity_rad_s != 0.0
        if moving:
            self._run = None  # a joint moved: the next switch starts a new run
            if active != self._last_moved:
                if self._last_moved >= 0:
                    self._other = self._last_moved
                self._last_moved = active
        other = self._other if self._other >= 0 and self._other != active else active
        use = self.use.step(active, other, moving)
        edge = outer_edge(joint_angles(readings.position), self.geom)
        last = self._edge
        self._edge = edge
        direction = DIR_STILL if last is None else _direction(edge[0] - last[0])
        total = summed_load(readings.load)
        if self.load.learning and moving:
            self._calib_all.append(float(total))
            if self._reach_warmup:
                self._calib_reach.append(float(total))
        forecast = self.load.step(edge[0], direction, float(total))
        st = self.state
        self.state = AssistState(
            use=use,
            load_forecast=forecast,
            speed_factor=st.speed_factor,
            commanded_forecast=st.commanded_forecast,
            order=st.order,
            in_contact=self._blocked(active, command.velocity_rad_s, readings.position[active])
            or (self.onset is not None and total > self.onset),
        )

    def note_speed(self, factor: float) -> None:
        self.state.speed_factor = factor

    # -- saving and restoring what was learned (in the session's weights.npz) --
    def to_arrays(self) -> dict[str, np.ndarray]:
        """What the assist learned, as named arrays (``ARRAY_PREFIX`` + name)."""
        return {
            f"{ARRAY_PREFIX}switch_weights": np.array(self.use.weights, dtype=np.float64),
            f"{ARRAY_PREFIX}load_weights": np.array(self.load.weights, dtype=np.float64),
            f"{ARRAY_PREFIX}onset": np.array(np.nan if self.onset is None else self.onset),
        }

    def layout(self) -> dict[str, object]:
        """What the saved arrays' indices mean; a file must match it to be loaded."""
        return {
            "switch_features": self.use.n_features,
            "load_features": self.load.n_features,
            "lateral_bin_m": self.load.bin_m,
            "load_feature": "outer edge lateral bin*3 + direction (0 still, 1 left, 2 right)",
        }

    def load_arrays(self, arrays: dict[str, np.ndarray], where: str) -> None:
        """Restore ``to_arrays``' output; DataError naming ``where`` if it does not fit."""
        try:
            switch = np.asarray(arrays[f"{ARRAY_PREFIX}switch_weights"], dtype=np.float64)
            load = np.asarray(arrays[f"{ARRAY_PREFIX}load_weights"], dtype=np.float64)
            onset = float(arrays[f"{ARRAY_PREFIX}onset"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{where}: the reach learners' arrays are incomplete ({exc})") from None
        want = (N, self.use.n_features), (self.load.n_features,)
        if switch.shape != want[0] or load.shape != want[1]:
            raise DataError(
                f"{where}: reach learners of shape {switch.shape} and {load.shape}, but these "
                f"settings need {want[0]} and {want[1]} (another [reach] lateral_bin_m or "
                "URDF?): run the warm-ups again"
            )
        if not (np.isfinite(switch).all() and np.isfinite(load).all()):
            raise DataError(f"{where}: the reach learners' weights are not finite")
        # in place: the TD kernels hold these lists
        for row, values in zip(self.use.weights, switch.tolist(), strict=True):
            row[:] = values
        self.load.weights[:] = load.tolist()
        self.onset = onset if math.isfinite(onset) and onset > 0.0 else None
