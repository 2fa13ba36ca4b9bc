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
summed) from the fingertip pad's lateral position in the box (bins of ``lateral_bin_m``) and
its lateral motion (still / left / right), computed from Present Position by forward
kinematics. Each tick the active joint's commanded velocity is scaled by
``1 - autonomy * (1 - min_speed_fraction) * ramp``, where ``ramp`` rises from 0 at the
forecast's onset level to 1 at twice that: away from the walls the forecast is at its free
motion level and the operator's command passes untouched. The onset is calibrated from the
warm-up (``calibrate``): the free-motion level of the summed load plus four robust sds, the
paper's "thresholds proportional to the noise level" (its reactive rule, mean + 4 sd).

Both read only what a real XRM reports (Present Position and Load) and the controller's own
command, so they run the same on ``--arm dxl:``. The load forecast learns in the warm-up
tasks only (frozen in the tests, as the paper's predictor); the switching predictions keep
learning in every reach task ("learned as the task goes").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from xrm_teleop.predict.learner import TD0
from xrm_teleop.reach.geometry import ArmGeometry, arm_geometry, joint_angles, tip
from xrm_teleop.reach.targets import ReachConfig
from xrm_teleop.signals import JOINTS, MAGNITUDE_MASK

N = len(JOINTS)
DIR_STILL, DIR_LEFT, DIR_RIGHT = 0, 1, 2
# pad travel per tick (m) below which it counts as still: a fraction of the slowest
# deliberate motion (0.1 rad/s at the hand, 0.02 m lever, 50 ms)
STILL_M = 0.0002


@dataclass
class AssistState:
    """This tick's predictions (for the console, events and tests)."""

    use: tuple[float, ...] = (0.0,) * N  # per joint, discounted future use
    load_forecast: float = 0.0  # expected summed load, load units ((1 - gamma) w.x)
    speed_factor: float = 1.0
    order: tuple[int, ...] = ()  # the switch list of the run in progress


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
    """A TD(0) GVF of the summed load on (pad lateral bin, lateral direction) + bias."""

    def __init__(self, config: ReachConfig, geom: ArmGeometry) -> None:
        self.bin_m = config.lateral_bin_m
        self.half = geom.wall_v + 0.02  # bins span the box and a little past the walls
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
        self, config: ReachConfig, joints: tuple[int, ...], geom: ArmGeometry | None = None
    ) -> None:
        self.config = config
        self.geom = geom or arm_geometry()
        self.fixed_order = tuple(joints)
        self.use = JointUsePredictor(config.switch_gamma, config.switch_alpha)
        self.load = LoadForecast(config, self.geom)
        self.adaptive = False
        self.autonomy = 0.0
        self.onset: float | None = None  # calibrated after the warm-up
        self.state = AssistState()
        self._calib: list[float] = []  # summed load on moving ticks of the warm-up
        self.begin_task(adaptive=False, autonomy=0.0, learn_load=False)

    # -- per task --
    def begin_task(self, *, adaptive: bool, autonomy: float, learn_load: bool) -> None:
        self.adaptive = adaptive
        self.autonomy = autonomy
        self.load.learning = learn_load
        self.use.reset_episode()
        self.load.reset_episode()
        self._run: list[int] | None = None  # the frozen switch list of a run of switches
        self._run_pos = 0
        self._last_moved = -1
        self._other = -1
        self._last_pad: tuple[float, float] | None = None
        self.state = AssistState()

    def calibrate(self) -> float | None:
        """The shared-control onset from the warm-up's moving ticks (None if too few)."""
        data = np.asarray(self._calib, dtype=float)
        if data.size < 20:
            return self.onset
        median = float(np.median(data))
        sd = 1.4826 * float(np.median(np.abs(data - median)))
        self.onset = median + 4.0 * max(sd, 1.0)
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

    def speed_factor(self, joint: int, velocity_rad_s: float) -> float:
        if self.autonomy <= 0.0 or self.onset is None:
            return 1.0
        p = self.state.load_forecast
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
        pad = tip(joint_angles(readings.position), self.geom)
        last = self._last_pad
        self._last_pad = pad
        dv = 0.0 if last is None else pad[1] - last[1]
        direction = DIR_STILL if abs(dv) < STILL_M else (DIR_LEFT if dv > 0 else DIR_RIGHT)
        total = summed_load(readings.load)
        if self.load.learning and moving:
            self._calib.append(float(total))
        forecast = self.load.step(pad[1], direction, float(total))
        self.state = AssistState(use, forecast, self.state.speed_factor, self.state.order)

    def note_speed(self, factor: float) -> None:
        self.state.speed_factor = factor

    # -- saving what was learned --
    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "switch_weights": np.array(self.use.weights),
            "load_weights": np.array(self.load.weights),
            "load_onset": np.array(np.nan if self.onset is None else self.onset),
        }
