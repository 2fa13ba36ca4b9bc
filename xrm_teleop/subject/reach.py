"""The simulated subject in a reach task: which joint to move, how far, and when to switch.

Sighted, like a person reaching for a marked point. Each tick it looks at the arm (every joint
angle with the profile's ``vision_noise_sd_rad``, an independent error per look; a still
joint's estimate is the mean of its looks since it stopped). Its plan is the least effort
one: of the postures that put the fingertip on the target by moving one joint, or two
(``reach.geometry.two_joint_ik``), keeping every part of the arm clear of the walls all the
way, the one with the smallest summed joint rotation. It moves the active joint first when
the plan uses it, otherwise the proximal one. A move is one stroke at its preferred
deflection, dead-reckoned from the efference copy with its learned gain and a scalar-timing
error (a primary submovement); when its looks show the joint has fallen behind what it
meant to do (the arm met a wall, or was slowed), it stops one reaction time later. Then it
looks again and plans the next submovement. To switch joints it flicks the stick's y and
waits for the switch cue: the buzz on the newly active joint's tactor, felt one reaction
time later; it flicks again until the joint it wants is active. When it sees the fingertip
well inside the target it holds still; if the target has not changed a reaction time after
the hold should have ended, it looks again and corrects.

Every number comes from the profile (docs/simulated-subject.md) or from the task and the arm
(tolerance, hold, the controller's switch threshold); see docs/functional-task.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from xrm_teleop.reach.geometry import (
    JOINT_LIMIT_RAD,
    ArmGeometry,
    arm_geometry,
    joint_frames,
    tip,
    two_joint_ik,
    wall_clearance,
    wrap,
)
from xrm_teleop.reach.targets import ReachView, Target
from xrm_teleop.subject.senses import TIME_SLACK_S

if TYPE_CHECKING:
    from xrm_teleop.subject.operator import SimulatedSubject

N = 4
# A flick holds the stick's y at full deflection for this long: through the thumb's
# first-order lag (thumb_tau_s, 0.05-0.08 s) it passes the controller's 0.7 threshold after
# ~0.1 s. Derived from the thumb model and the controller, not a new human parameter.
FLICK_S = 0.15
# With no switch cue felt this long after a flick, the flick did not register: flick again.
NO_CUE_S = 1.0
# The subject aims at the target's centre: it is satisfied when it sees the fingertip within
# this fraction of the drawn tolerance (people aim for the middle of a target, so endpoints
# scatter about its centre, not its edge).
ACCEPT_FRACTION = 0.5
# Clearance (m) it keeps from the walls when choosing a posture and the path to it: one
# look-noise sd at the fingertip (vision_noise_sd_rad x the 0.25 m reach), computed per
# profile below.
LOOKS_FOR_STALL = 3


@dataclass
class Plan:
    joint: int
    goal_rad: float
    cost: float
    joints: tuple[int, ...] = field(default_factory=tuple)


class ReachOperator:
    """The reach-task decisions of one ``SimulatedSubject`` (its params, streams and thumb)."""

    def __init__(self, subject: SimulatedSubject, view: ReachView, start_joint: int = 0):
        self.s = subject
        self.p = subject.params
        self.view = view
        self.geom: ArmGeometry = arm_geometry()
        self.dt = subject.period_s
        self.active = start_joint  # what it knows: told at the start, then by switch cues
        self.phase = "wait_target"
        self.react_at = math.inf
        self.target: Target | None = None
        self.known_index = -1
        self._mean = [0.0] * N
        self._n = [0] * N
        self._recent: list[list[float]] = [[] for _ in range(N)]
        self.plan: Plan | None = None
        self.flick_until = 0.0
        self.awaiting_until = 0.0
        self.flicked_at = -math.inf
        self.cue_due: tuple[float, int] | None = None
        self._cue_perceived = False
        self.belief = 0.0  # efference-copy angle of the joint being moved
        self.move_start_belief = 0.0
        self.move_start_seen = 0.0
        self.move_sign = 0
        self.stroke_factor = 1.0
        self.stop_at = math.inf
        self.settle_until = 0.0
        self.hold_until = math.inf
        self.clearance_m = max(0.005, self.p.vision_noise_sd_rad * self.geom.reach)
        self.switch_flicks = 0  # flicks made (for tests)
        self.whole_arm = False  # after a stall: it watches every part of the arm
        # moves (joint, direction) that stalled twice running for the target on show without
        # bringing the pad closer: not tried again for it; and the last stall seen
        self.stalled: set[tuple[int, int]] = set()
        self._last_stall: tuple[int, int, float] | None = None  # joint, direction, error m
        self.plans: list[Plan] = []

    # -- perception --
    def _look(self, now_s: float) -> None:
        scene = self.view()
        rng = self.s._rng_vision
        sd = self.p.vision_noise_sd_rad
        seen = [a + sd * float(rng.standard_normal()) for a in scene.q]
        for j in range(N):
            self._n[j] += 1
            self._mean[j] += (seen[j] - self._mean[j]) / self._n[j]
            recent = self._recent[j]
            recent.append(seen[j])
            if len(recent) > LOOKS_FOR_STALL:
                recent.pop(0)
        target = scene.target
        index = -1 if target is None else target.index
        if index != self.known_index:
            self.known_index = index
            self.target = target
            self.phase = "wait_target"
            self.react_at = now_s + self.s.sample_reaction_time()
            self.hold_until = math.inf
            self.whole_arm = False
            self.stalled = set()
            self._last_stall = None

    def _forget_looks(self, joint: int) -> None:
        """The joint moved: its earlier looks say nothing about where it is now."""
        self._n[joint] = 0
        self._mean[joint] = 0.0
        self._recent[joint].clear()

    def estimate(self) -> tuple[float, ...]:
        return tuple(self._mean)

    def _take_cues(self, now_s: float) -> bool:
        """Switch cues felt and perceived by now: True when one just named the active joint."""
        for felt_s, tactor in self.s._aff.felt_tactors_by(now_s):
            if felt_s >= self.flicked_at:  # a buzz after its own flick names the new joint
                self.cue_due = (felt_s + self.s.sample_reaction_time(), tactor)
        due = self.cue_due
        if due is not None and now_s + TIME_SLACK_S >= due[0]:
            self.cue_due = None
            self.active = due[1]  # where it felt the buzz: that joint is active now
            return True
        return False

    # -- the tick --
    def step(self, now_s: float) -> tuple[float, float]:
        """Intended stick (x, y) targets for this tick."""
        self._look(now_s)
        self._cue_perceived = self._take_cues(now_s)
        phase = self.phase
        if self.target is None:
            return 0.0, 0.0  # every target done: hands off
        if phase == "wait_target":
            if now_s + TIME_SLACK_S >= self.react_at:
                self.phase = "plan"
            return 0.0, 0.0
        if phase == "plan":
            return self._plan(now_s)
        if phase == "switch":
            return self._switch(now_s)
        if phase == "move":
            return self._move(now_s)
        if phase == "settle":
            if now_s + TIME_SLACK_S >= self.settle_until:
                self.phase = "plan"
            return 0.0, 0.0
        # hold
        if now_s + TIME_SLACK_S >= self.hold_until:
            # the target stayed: look again (fresh looks of every joint: a held joint may have
            # been pushed aside by a wall since it was last seen moving), then correct
            for j in range(N):
                self._forget_looks(j)
            self.phase = "settle"
            self.settle_until = now_s + LOOKS_FOR_STALL * self.dt
            self.hold_until = math.inf
        return 0.0, 0.0

    # -- planning --
    def _plan(self, now_s: float) -> tuple[float, float]:
        q = self.estimate()
        target = self.target
        assert target is not None  # step() plans only towards a target it has
        pad = tip(q, self.geom)
        error = math.hypot(pad[0] - target.u, pad[1] - target.v)
        if error <= ACCEPT_FRACTION * target.tolerance_m:
            self.phase = "hold"
            self.hold_until = now_s + target.hold_s + self.s.sample_reaction_time()
            return 0.0, 0.0
        plan = self.choose_plan(q, (target.u, target.v))
        self.stalled = set()  # a blocked push is left out of one plan: then it may try again
        self.plan = plan
        self.plans.append(plan)
        if plan.joint == self.active:
            self._start_move(q)
            return self._move(now_s)
        self.phase = "switch"
        self.cue_due = None
        return self._flick(now_s)

    def choose_plan(self, q, point: tuple[float, float]) -> Plan:
        """The least-rotation one- or two-joint plan that keeps the arm clear of the walls."""
        best: Plan | None = None
        accept = ACCEPT_FRACTION * self.target.tolerance_m if self.target else 0.01
        frames = joint_frames(q, self.geom)
        pad = frames[-1]
        for j in range(N):
            ju, jv, _ = frames[j]
            reach = math.hypot(pad[0] - ju, pad[1] - jv)
            dist = math.hypot(point[0] - ju, point[1] - jv)
            if abs(reach - dist) > 0.8 * accept or reach < 1e-6:
                continue
            delta = wrap(
                math.atan2(point[1] - jv, point[0] - ju) - math.atan2(pad[1] - jv, pad[0] - ju)
            )
            goal = q[j] + delta
            if not self._stalled_before(q, j, goal) and self._path_clear(q, [(j, goal)]):
                plan = Plan(j, goal, abs(delta), (j,))
                if best is None or plan.cost < best.cost:
                    best = plan
        for a in range(N):
            for b in range(a + 1, N):
                for sol in two_joint_ik(q, a, b, point, self.geom):
                    if not all(abs(x) <= JOINT_LIMIT_RAD for x in sol[1:]):
                        continue
                    da, db = wrap(sol[a] - q[a]), wrap(sol[b] - q[b])
                    cost = abs(da) + abs(db)
                    if best is not None and cost >= best.cost:
                        continue
                    order = [a, b] if self.active != b else [b, a]
                    if self.active not in (a, b):
                        order = [a, b]  # proximal first
                    for first, second in (order, order[::-1]):
                        moves = [(first, q[first] + (da if first == a else db))]
                        moves.append((second, q[second] + (db if second == b else da)))
                        if self._stalled_before(q, *moves[0]):
                            continue
                        if self._path_clear(q, moves):
                            best = Plan(first, moves[0][1], cost, (first, second))
                            break
        if best is None:
            # nothing clean: the joint whose own arc passes nearest the target
            best = self._nearest_single(q, point)
        return best

    def _nearest_single(self, q, point) -> Plan:
        """No clean plan: the joint whose arc passes nearest the target, as far as its limits
        let it go; if every such move is blocked by a limit, straighten the most bent joint
        (a fresh start from a less folded arm)."""
        frames = joint_frames(q, self.geom)
        pad = frames[-1]
        choices = []
        for j in range(N):
            ju, jv, _ = frames[j]
            reach = math.hypot(pad[0] - ju, pad[1] - jv)
            dist = math.hypot(point[0] - ju, point[1] - jv)
            delta = wrap(
                math.atan2(point[1] - jv, point[0] - ju) - math.atan2(pad[1] - jv, pad[0] - ju)
            )
            goal = min(JOINT_LIMIT_RAD, max(-JOINT_LIMIT_RAD, q[j] + delta))
            if abs(goal - q[j]) <= self.p.vision_noise_sd_rad:  # no move it could see happen
                continue
            if not self._stalled_before(q, j, goal):
                choices.append((abs(reach - dist), abs(goal - q[j]), j, goal))
        if choices:
            _, cost, j, goal = min(choices)
            return Plan(j, goal, cost, (j,))
        bent = [i for i in range(1, N) if not self._stalled_before(q, i, 0.0)]
        if not bent:
            self.stalled = set()  # everything stalled: start afresh
            bent = list(range(1, N))
        j = max(bent, key=lambda i: abs(q[i]))
        return Plan(j, 0.0, abs(q[j]), (j,))

    def _stalled_before(self, q, joint: int, goal: float) -> bool:
        """This move stalled twice running for the target on show, the second time no nearer
        the target: people do not push the same way into an obstacle again and again."""
        return (joint, 1 if goal > q[joint] else -1) in self.stalled

    def _note_stall(self, joint: int, sign: int) -> None:
        target = self.target
        if target is None:
            return
        q = list(self.estimate())
        recent = self._recent[joint]
        if recent:  # the moving joint: where its last looks put it, not their whole-move mean
            q[joint] = sum(recent) / len(recent)
        u, v = tip(q, self.geom)
        error = math.hypot(u - target.u, v - target.v)
        last = self._last_stall
        # the same push again, no nearer by half the tolerance (the accuracy it aims for)
        nearer = last is not None and error <= last[2] - ACCEPT_FRACTION * target.tolerance_m
        if last is not None and last[:2] == (joint, sign) and not nearer:
            self.stalled.add((joint, sign))
        self._last_stall = (joint, sign, error)

    def _path_clear(self, q, moves) -> bool:
        """Every posture along the one-joint-at-a-time moves keeps its clearance (less where
        the goal itself lies closer to a wall: a target near a wall is approached anyway)."""
        end = list(q)
        for joint, goal in moves:
            end[joint] = goal
        needed = min(self.clearance_m, 0.5 * max(0.0, self._pad_clearance(end)))
        posture = list(q)
        for joint, goal in moves:
            if abs(goal) > JOINT_LIMIT_RAD:
                return False
            start = posture[joint]
            for f in np.linspace(0.0, 1.0, 6)[1:]:
                posture[joint] = start + f * (goal - start)
                if self._pad_clearance(posture) < needed:
                    return False
        return True

    def _pad_clearance(self, q) -> float:
        """Gap (m) between the fingertip pad and the nearer side wall. Only the pad: gaze stays
        on the target and the fingertip during a reach, not on the links behind it
        (Johansson et al. 2001), so the subject does not foresee an elbow meeting a wall
        until the arm has stalled on one (then ``whole_arm``, for the rest of this target)."""
        if self.whole_arm:
            return wall_clearance(q, self.geom)
        _, v = tip(q, self.geom)
        return self.geom.wall_v - abs(v) - self.geom.pad_radius

    # -- switching --
    def _flick(self, now_s: float) -> tuple[float, float]:
        self.flicked_at = now_s
        self.flick_until = now_s + FLICK_S
        self.awaiting_until = self.flick_until + NO_CUE_S
        self.switch_flicks += 1
        return 0.0, 1.0

    def _switch(self, now_s: float) -> tuple[float, float]:
        if self._cue_perceived:
            if self.plan is not None and self.active == self.plan.joint:
                self._start_move(self.estimate())
                return self._move(now_s)
            return self._flick(now_s)  # not the one it wants: on to the next
        if now_s < self.flick_until:
            return 0.0, 1.0
        if self.cue_due is None and now_s + TIME_SLACK_S >= self.awaiting_until:
            return self._flick(now_s)  # no cue came: the flick did not register
        return 0.0, 0.0

    # -- moving one joint --
    def _start_move(self, q) -> None:
        plan = self.plan
        assert plan is not None  # a move follows the plan it was chosen by
        j = plan.joint
        self.phase = "move"
        self.belief = q[j]
        self.move_start_belief = q[j]
        self.move_start_seen = q[j]
        self.move_sign = 1 if plan.goal_rad > q[j] else -1
        f = 1.0 + self.p.timing_cv * float(self.s._rng_timing.standard_normal())
        self.stroke_factor = min(1.5, max(0.5, f))
        self.stop_at = math.inf
        self._forget_looks(j)

    def _move(self, now_s: float) -> tuple[float, float]:
        plan = self.plan
        assert plan is not None  # a move follows the plan it was chosen by
        j = plan.joint
        # efference copy: the thumb's own (lagged) intent, the believed gain, the stroke's
        # timing error (the same dead reckoning as the blind tasks)
        self.belief += (
            self.s.gain_belief_rad_s * self.stroke_factor * self.s._thumb.intended * self.dt
        )
        recent = self._recent[j]
        if self.stop_at == math.inf and len(recent) == LOOKS_FOR_STALL:
            seen = sum(recent) / len(recent)
            believed = (self.belief - self.move_start_belief) * self.move_sign
            progressed = (seen - self.move_start_seen) * self.move_sign
            margin = 3.0 * self.p.vision_noise_sd_rad / math.sqrt(LOOKS_FOR_STALL)
            if believed - progressed > margin:
                # it sees the joint lagging what it meant to do: stop, a reaction time later;
                # from now on, for this target, it looks at the whole arm, not the pad only
                self.stop_at = now_s + self.s.sample_reaction_time()
                self.whole_arm = True
                self._note_stall(j, self.move_sign)
        done = (plan.goal_rad - self.belief) * self.move_sign <= 0.0
        if done or now_s + TIME_SLACK_S >= self.stop_at:
            self.phase = "settle"
            self.settle_until = now_s + LOOKS_FOR_STALL * self.dt
            self._forget_looks(j)
            return 0.0, 0.0
        return self.move_sign * self.p.approach_deflection, 0.0
