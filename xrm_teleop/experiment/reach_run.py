"""A session's reach tasks: the targets on show, the control assist, what is recorded of them.

One ``ReachRun`` per session whose protocol has reach tasks (``Protocol.has_reach``). It
keeps the ``ControlAssist`` (what it learned carries across tasks), and per reach task it
shows the seeded targets (``target_shown`` / ``target_reached`` events, which the .rrd and
``events.jsonl`` keep; the PyBullet window draws the target), gives the subject its view
(the arm's joint angles and the target) and puts the task's targets and assist settings in
the trial's metadata, from which the analysis recomputes every measure.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.errors import DataError
from xrm_teleop.events import EventLog
from xrm_teleop.experiment.protocol import Protocol, TaskSpec
from xrm_teleop.paper import (
    TASK_REACH_ADAPTIVE,
    TASK_REACH_SHARED,
    TASK_REACH_TRAINING,
    WARMUP_TASKS,
)
from xrm_teleop.predict.learner import read_arrays, read_weights
from xrm_teleop.reach.assist import ARRAY_PREFIX, ControlAssist
from xrm_teleop.reach.geometry import arm_geometry
from xrm_teleop.reach.targets import ReachScene, Target, TargetTracker, make_targets
from xrm_teleop.sim.arm import SHOULDER_CENTRE_RAW
from xrm_teleop.sim.loop import Rig
from xrm_teleop.sim.servo import position_to_rad

_CENTRE_RAD = position_to_rad(SHOULDER_CENTRE_RAW)


def reach_warmed_up(weights: Path | None) -> bool:
    """``weights`` (a weights.npz) holds reach learners trained in the reach warm-up."""
    if weights is None or not Path(weights).is_file():
        return False
    try:
        if not read_arrays(weights, ARRAY_PREFIX):
            return False
        saved = read_weights(weights)[1].get("extra", {}).get("reach") or {}
    except DataError:
        return False
    return TASK_REACH_TRAINING in saved.get("learned_in", [])


class ReachRun:
    """The reach side of one session (see the module doc)."""

    def __init__(self, protocol: Protocol, events: EventLog) -> None:
        self.protocol = protocol
        self.config = protocol.reach
        self.events = events
        self.geom = arm_geometry(protocol.arm.urdf_path)
        self.targets: list[Target] = make_targets(self.config, self.geom)
        self.assist = ControlAssist(
            self.config, protocol.controller.joints, self.geom, protocol.arm.period_s
        )
        self.tracker: TargetTracker | None = None
        self.task: TaskSpec | None = None
        self._marker: tuple[Any, int] | None = None  # (pybullet client, body) of the drawn target
        self._calibrated = False
        self.learned_in: list[str] = []  # the tasks the assist's learners have learned in

    # -- what was learned, kept in the session's weights.npz --
    def state_arrays(self) -> dict[str, np.ndarray]:
        return self.assist.to_arrays()

    def state_metadata(self) -> dict[str, Any]:
        return {"layout": self.assist.layout(), "learned_in": list(self.learned_in)}

    def load_state(self, path: Path) -> bool:
        """Start from the reach learners saved in ``path`` (a weights.npz); False (and a
        warning) when it has none: they then start untrained."""
        arrays = read_arrays(path, ARRAY_PREFIX)
        if not arrays:
            self.events.emit(
                "warning",
                f"{path} holds no reach learners (saved before the reach warm-up, or by a "
                "paper-protocol session): the switching predictions and the load forecast "
                "start untrained",
            )
            return False
        self.assist.load_arrays(arrays, str(path))
        saved = read_weights(path)[1].get("extra", {}).get("reach") or {}
        self.learned_in = [str(k) for k in saved.get("learned_in", [])]
        onset = self.assist.onset
        self.events.emit(
            "reach_learners",
            f"reach learners loaded from {path} (learned in "
            f"{', '.join(self.learned_in) or 'unknown tasks'}; shared-control onset "
            + (f"{onset:.0f})" if onset is not None else "not calibrated yet)"),
            learned_in=self.learned_in,
            shared_control_onset=onset,
        )
        return True

    @property
    def warmed_up(self) -> bool:
        """The reach warm-up has trained the learners (here or in the session resumed)."""
        return TASK_REACH_TRAINING in self.learned_in

    # -- per task --
    def begin_task(self, rig: Rig, task: TaskSpec) -> None:
        """Before ``task`` starts: the assist's mode, the controller's hook, the targets."""
        self.task = task
        if task.kind not in WARMUP_TASKS:
            self._calibrate()  # the warm-ups are over: the onset from what they recorded
        learn_load = task.kind in WARMUP_TASKS
        self.assist.begin_task(
            adaptive=task.kind == TASK_REACH_ADAPTIVE,
            autonomy=self.config.autonomy if task.kind == TASK_REACH_SHARED else 0.0,
            learn_load=learn_load,
            reach_warmup=task.kind == TASK_REACH_TRAINING,
        )
        rig.controller.assist = self.assist if task.is_reach else None
        self.tracker = None
        if task.is_reach:
            period = self.protocol.arm.period_s
            self.tracker = TargetTracker(
                self.targets, period, self.geom, on_show=self._shown, on_reach=self._reached
            )

    def _calibrate(self) -> None:
        if not self._calibrated:
            self._calibrated = True
            onset = self.assist.calibrate()
            self.events.emit(
                "calibration",
                "shared control: slows commands towards a wall whose load forecast exceeds "
                "the free-motion envelope of the summed load, "
                + (f"{onset:.0f}" if onset is not None else "(none: no warm-up data)"),
                shared_control_onset=onset,
                free_motion_envelope=onset,
            )

    def start(self, rig: Rig) -> None:
        """Tick 0 of a reach task: the first target shows."""
        if self.tracker is not None:
            self._rig = rig
            self.tracker.start()

    def view(self, rig: Rig):
        """What the simulated subject sees: the arm's angles (box frame) and the target."""

        def scene() -> ReachScene:
            q = rig.arm.q
            tracker = self.tracker
            return ReachScene(
                (q[0] - _CENTRE_RAD, *q[1:]), tracker.current if tracker is not None else None
            )

        return scene

    def metadata(self, task: TaskSpec) -> dict[str, Any]:
        a = self.assist
        return {
            "targets": [t.to_mapping() for t in self.targets],
            "target_seed": self.config.target_seed,
            "adaptive_switching": task.kind == TASK_REACH_ADAPTIVE,
            "autonomy": self.config.autonomy if task.kind == TASK_REACH_SHARED else 0.0,
            "min_speed_fraction": self.config.min_speed_fraction,
            "shared_control_onset": a.onset,
            # the summed load free motion stays under (the impact-load measure's yardstick)
            "free_motion_envelope": a.onset,
            "fixed_order": list(a.fixed_order),
            # the controller's stick-to-speed map, so the review can show shared control's
            # speed factor (command_velocity over what the stick alone asked for)
            "max_speed_rad_s": self.protocol.controller.max_speed_rad_s,
            "invert_x": self.protocol.controller.invert_x,
        }

    # -- per tick --
    def after_tick(self, k: int, result) -> None:
        self.assist.observe(result.command, result.readings)
        if self.tracker is not None:
            self.tracker.step(result.readings.position, k)

    def end_task(self) -> None:
        task, self.task = self.task, None
        if task is not None and (task.is_reach or task.kind in WARMUP_TASKS):
            self.learned_in.append(task.kind)  # the load forecast or the switching learned
            if task.kind in WARMUP_TASKS:
                self.assist.calibrate()  # saved with the weights: a resumed session has it
        self._remove_marker()
        self.tracker = None

    # -- what the task shows --
    def _shown(self, target: Target, tick: int) -> None:
        x, y, z = self.geom.to_world(target.u, target.v)
        self.events.emit(
            "target_shown",
            f"target {target.index + 1} at u {target.u * 100:.1f} cm, v {target.v * 100:+.1f} cm"
            + (" (near a wall)" if target.near_wall else ""),
            index=target.index,
            u=target.u,
            v=target.v,
            world=[x, y, z],
            tolerance_m=target.tolerance_m,
            hold_s=target.hold_s,
            near_wall=target.near_wall,
        )
        self._draw(target)

    def _reached(self, target: Target, tick: int) -> None:
        shown = self.tracker.shown_tick[-1] if self.tracker and self.tracker.shown_tick else 0
        seconds = (tick + 1 - shown) * self.protocol.arm.period_s
        self.events.emit(
            "target_reached",
            f"target {target.index + 1} reached after {seconds:.1f} s",
            index=target.index,
            seconds=seconds,
        )

    def _draw(self, target: Target) -> None:
        """The target as a green disc in the PyBullet window (``--view``); nothing headless."""
        physics = getattr(getattr(self, "_rig", None), "arm", None)
        physics = getattr(physics, "physics", None)
        if physics is None or not getattr(physics, "gui", False):
            return
        from xrm_teleop.sim.bullet import pybullet as p

        client = physics.client
        pos = self.geom.to_world(target.u, target.v)
        if self._marker is None:
            shape = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=target.tolerance_m,
                length=0.004,
                rgbaColor=[0.1, 0.75, 0.2, 0.7],
                physicsClientId=client,
            )
            body = p.createMultiBody(
                baseMass=0,
                baseVisualShapeIndex=shape,
                basePosition=pos,
                physicsClientId=client,
            )
            self._marker = (client, body)
        else:
            p.resetBasePositionAndOrientation(
                self._marker[1], pos, (0, 0, 0, 1), physicsClientId=self._marker[0]
            )

    def _remove_marker(self) -> None:
        if self._marker is not None:
            from xrm_teleop.sim.bullet import pybullet as p

            client, body = self._marker
            self._marker = None
            with contextlib.suppress(Exception):
                p.removeBody(body, physicsClientId=client)
