"""The simulated subject's thumb and decisions: ``SimulatedSubject`` and what it records.

``SimulatedSubject`` is an input source (``read(now_s) -> StickSample``) whose skin feels
the tactors; it perceives only through ``senses``. Each tick it takes in the cues felt so
far (acting on each one sampled reaction time later), decides a target deflection for its
task, moves the ``Thumb`` towards it and updates its belief of where the arm is from the
efference copy (what it meant to do). ``Reaction`` and ``Turn`` record what it did and why,
for tests and analysis; they are not perception.

Sides are +1 (left wall) and -1 (right wall); angles are rad from the box centre line.
Behaviour per task: docs/simulated-subject.md.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from xrm_teleop.errors import ConfigError
from xrm_teleop.paper import ALL_TASKS, REACH_TASKS, TASK_NO_FEEDBACK, TASK_TRAINING
from xrm_teleop.signals import StickSample
from xrm_teleop.sim.stages import ArmView, InputDefaults
from xrm_teleop.subject.profile import OperatorParams, SubjectProfile
from xrm_teleop.subject.senses import (
    TIME_SLACK_S,
    Afferents,
    PerceptionError,
    Skin,
    Vision,
    vision_for_task,
)


# ---- what the subject remembers of itself (for tests and analysis) ---------------------------
@dataclass(frozen=True)
class Reaction:
    """One felt cue onset and the subject's response to it."""

    felt_s: float
    rt_s: float
    acted_s: float  # when the response (reversal) began, or when it was dismissed
    side: int  # the wall the subject attributed the cue to
    acted: bool  # False: dismissed (it was already heading away from that wall)


@dataclass(frozen=True)
class Turn:
    """One reversal of the stick: when, why, and what the subject believed."""

    time_s: float
    side: int  # the wall it turned away from
    reason: str  # "cue", "belief", "no_cue", "timeout"
    belief_rad: float  # believed position at the turn (training: seen position)


@dataclass
class _Pending:
    """A felt cue waiting for its reaction time to elapse."""

    felt_s: float
    rt_s: float
    side: int


@dataclass
class _GainWindow:
    """One window of watched motion for learning the arm's speed per unit stick."""

    seen_start_rad: float
    intended_integral: float = 0.0  # the integral of the intended deflection, stick * s
    ticks: int = 0
    free: bool = True  # False once the arm was near a wall or a buzz was on


# ---- the thumb on the stick ----------------------------------------------------------------
class Thumb:
    """Turns an intended deflection into the produced stick x, one control tick at a time.

    A first-order lag (``thumb_tau_s``) moves the thumb towards the intent; the produced
    deflection then carries an unnoticed direction bias and signal-dependent noise whose sd
    is ``motor_cv`` times the deflection (Harris & Wolpert 1998), low-pass filtered with
    correlation time ``motor_noise_tau_s`` so it wanders rather than jitters.
    """

    def __init__(self, params: OperatorParams, rng: np.random.Generator, period_s: float) -> None:
        self.params = params
        self._rng = rng
        tau = params.thumb_tau_s
        self._alpha = 1.0 - math.exp(-period_s / tau) if tau else 1.0
        self._a = math.exp(-period_s / params.motor_noise_tau_s)
        self._b = math.sqrt(1.0 - self._a * self._a)
        self.intended = 0.0  # where the thumb means to be now (its efference copy)
        self._noise = 0.0  # unit-variance AR(1)

    def reset(self) -> None:
        """Thumb back at the stick's centre (the noise process keeps running)."""
        self.intended = 0.0

    def step(self, target: float) -> float:
        """One tick towards ``target``; returns the produced stick x in [-1, 1]."""
        p = self.params
        self.intended += (target - self.intended) * self._alpha
        u = self.intended
        self._noise = self._a * self._noise + self._b * float(self._rng.standard_normal())
        x = u * (1.0 + (p.direction_bias if u > 0 else -p.direction_bias))
        x += p.motor_cv * abs(u) * self._noise
        return max(-1.0, min(1.0, x))


# ---- the subject ---------------------------------------------------------------------------
class SimulatedSubject(InputDefaults):
    """A seeded model of one human operator.

    The constructor takes only a profile, a seed and the control period: the subject never
    holds the rig, arm, servos or readings, so it cannot read the true load or contact.
    """

    # its thumb model pushes a stick like a person's: the controller's dead zone applies
    applies_deadzone: bool = False
    # Windows of 0.4 s: long enough that look noise is small against the travel.
    _WINDOW_TICKS = 8

    def __init__(
        self, profile: SubjectProfile | OperatorParams, seed: int = 0, period_s: float = 0.05
    ) -> None:
        if isinstance(profile, OperatorParams):
            profile = SubjectProfile(operator=profile)
        profile.validate()
        if not period_s > 0:
            raise ConfigError(f"period_s: must be > 0, got {period_s}")
        self.profile = profile
        self.params = profile.operator
        self.seed = seed
        self.period_s = float(period_s)
        # Separate streams, so e.g. a cue arriving earlier never shifts the motor noise.
        (
            self._rng_rt,
            self._rng_motor,
            self._rng_timing,
            self._rng_drift,
            self._rng_vision,
            self._rng_choice,
        ) = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6))
        p = self.params
        self._aff = Afferents(self.period_s, p.detect_intensity)
        self.skin = Skin(self._aff)
        # learned in training (from vision), kept across tasks
        self.gain_belief_rad_s = p.gain_prior_rad_s
        self._walls: dict[int, list[float]] = {+1: [], -1: []}
        self._gain_num = 0.0
        self._gain_den = 0.0
        self._thumb = Thumb(p, self._rng_motor, self.period_s)
        self._thumb_y = Thumb(p, self._rng_motor, self.period_s)  # flicks (reach tasks only)
        self._reach = None  # a ReachOperator during a reach task
        self.task: str | None = None
        self.instructions = ""
        self._vision: Vision | None = None
        self.reactions: list[Reaction] = []
        self.turns: list[Turn] = []
        self.closed = False

    # -- the runner's side -------------------------------------------------------------------
    @property
    def felt_tactors(self) -> Skin:
        """The subject feels the cues through its skin: add it to the rig's renderers."""
        return self.skin

    def begin_task(
        self, task: str, instructions: str = "", arm_view: ArmView | None = None
    ) -> None:
        """Start a task with the arm at the centred pose. Only training may see the arm.

        ``arm_view`` reads the true shoulder angle; the subject looks at it through its own
        noisy Vision (this profile's noise, a stream from this subject's seed).
        """
        if task not in ALL_TASKS:
            raise ConfigError(f"task: {task!r} is not one of {', '.join(ALL_TASKS)}")
        self._reach = None
        if task in REACH_TASKS:
            if arm_view is None:
                raise PerceptionError(f"{task}: the subject watches the arm; pass a reach view")
            from xrm_teleop.subject.reach import ReachOperator

            vision = None
            self._reach = ReachOperator(self, arm_view)  # type: ignore[arg-type]
        else:
            # None for blind tasks: no path back to the arm
            vision = vision_for_task(
                task, arm_view, self.params.vision_noise_sd_rad, self._rng_vision
            )
        self.task = task
        self.instructions = instructions
        self._vision = vision
        self._start_at_centre()

    def _start_at_centre(self) -> None:
        """Forget the last task's cues and stroke; believe the arm is at the centre."""
        self._aff.clear()
        self._pending: deque[_Pending] = deque()
        self._thumb.reset()
        self._thumb_y.reset()
        self._belief = 0.0  # the centred start pose: the one thing it knows when blind
        self._belief_at_turn = math.inf  # no reversal yet: a first buzz is about the wall ahead
        self._dir = 1 if self._rng_choice.random() < 0.5 else -1
        self._phase = "to_wall"
        self._phase_start = 0.0
        self._pause_until = 0.0
        self._stroke_factor = self._draw_stroke_factor()
        self._window: _GainWindow | None = None
        self._started = False

    # -- perception --------------------------------------------------------------------------
    def look(self) -> float:
        """The seen shoulder angle (rad); PerceptionError when the subject cannot see."""
        if self._vision is None:
            raise PerceptionError(
                f"{self.task or 'no task'}: the subject is blindfolded and cannot look at the arm"
            )
        return self._vision.look()

    def sample_reaction_time(self) -> float:
        """One reaction time to a vibrotactile cue (s), ex-Gaussian, floored at rt_min_s."""
        p = self.params
        rng = self._rng_rt
        rt = p.rt_mu_s + p.rt_sigma_s * rng.standard_normal()
        if p.rt_tau_s > 0:
            rt += rng.exponential(p.rt_tau_s)
        return float(max(p.rt_min_s, rt))

    # -- beliefs -----------------------------------------------------------------------------
    def wall_belief_rad(self, side: int) -> float:
        """Believed distance of the ``side`` wall (+1 left, -1 right) from the centre line."""
        seen = self._walls[side]
        return float(abs(np.mean(seen))) if seen else self.params.wall_prior_rad

    @property
    def belief_rad(self) -> float:
        """Where the subject believes the arm is (dead reckoning; seen position in training)."""
        return self._belief

    # -- the input interface -----------------------------------------------------------------
    def read(self, now_s: float) -> StickSample:
        if self.task is None:
            return StickSample(
                time_s=now_s, ok=False, detail="simulated subject: call begin_task() first"
            )
        self._aff.now_s = now_s
        if not self._started:
            self._started = True
            self._phase_start = now_s
        if self._reach is not None:
            x_target, y_target = self._reach.step(now_s)
            x = self._thumb.step(x_target)
            y = self._thumb_y.step(y_target)
            return StickSample(x, y, 0, now_s)
        training = self.task == TASK_TRAINING
        seen = self.look() if training else None
        if seen is not None:
            self._belief = seen
            self._learn_gain(seen)
        self._take_in_cues(now_s)
        # sighted exactly in training: look() either sees the arm or raises
        target = self._decide_blind(now_s) if seen is None else self._decide_training(now_s, seen)
        x = self._thumb.step(target)
        self._follow_own_command(self._thumb.intended)
        return StickSample(x, 0.0, 0, now_s)

    def close(self) -> None:
        self.closed = True
        self._vision = None

    # -- taking in cues ----------------------------------------------------------------------
    def _take_in_cues(self, now_s: float) -> None:
        """Cue onsets felt since the last tick: the response is sampled now, acted on later."""
        for felt_s in self._aff.felt_by(now_s):
            side = self._wall_of_cue()
            self._pending.append(_Pending(felt_s, self.sample_reaction_time(), side))

    def _wall_of_cue(self) -> int:
        """The wall a buzz felt now is taken to come from."""
        b = self._belief
        if self.task == TASK_TRAINING:
            # Seen near the centre line, the buzz is about the wall it is heading for.
            return (1 if b > 0 else -1) if abs(b) > 0.1 * self.wall_belief_rad(1) else self._dir
        # Blind, a buzz while pushing towards a wall is about that wall, whatever the
        # (drifting) belief says; one starting before the subject thinks it has moved off
        # the wall it just reversed from is about that wall.
        moved = abs(self._belief - self._belief_at_turn)
        return self._dir if moved >= self.params.cue_refractory_rad else -self._dir

    def _due_cue(self, now_s: float) -> _Pending | None:
        """The first pending cue whose reaction time has elapsed; stale ones are dismissed."""
        pending = self._pending
        while pending and pending[0].felt_s + pending[0].rt_s <= now_s + TIME_SLACK_S:
            cue = pending.popleft()
            approaching = self._phase == "to_wall" and cue.side == self._dir
            self.reactions.append(Reaction(cue.felt_s, cue.rt_s, now_s, cue.side, approaching))
            if approaching:
                return cue
        return None

    # -- the efference copy ------------------------------------------------------------------
    def _follow_own_command(self, intended: float) -> None:
        """Integrate what it meant to do with its believed gain (it never sees the output)."""
        dt = self.period_s
        if self.task == TASK_TRAINING:
            if self._window is not None:
                self._window.intended_integral += intended * dt
            return
        p = self.params
        self._belief += self.gain_belief_rad_s * self._stroke_factor * intended * dt
        if p.belief_drift_rad_per_sqrt_s > 0:
            self._belief += (
                p.belief_drift_rad_per_sqrt_s * math.sqrt(dt) * self._rng_drift.standard_normal()
            )

    # -- decisions ---------------------------------------------------------------------------
    def _turn(self, now_s: float, reason: str) -> None:
        self.turns.append(Turn(now_s, self._dir, reason, self._belief))
        self._belief_at_turn = self._belief
        self._dir = -self._dir
        self._phase_start = now_s
        self._stroke_factor = self._draw_stroke_factor()

    def _draw_stroke_factor(self) -> float:
        # Scalar timing: each self-timed stroke runs long or short by a Weber fraction.
        f = 1.0 + self.params.timing_cv * self._rng_timing.standard_normal()
        return min(1.5, max(0.5, f))

    def _decide_blind(self, now_s: float) -> float:
        """Dead reckoning: turn on a due cue, at the believed wall, or (cue_only) past it."""
        p = self.params
        side = self._dir
        wall = self.wall_belief_rad(side)
        cue = self._due_cue(now_s)
        if cue is not None:
            # The buzz marks the wall, and pushing on past it moves nothing: "I'm at the wall".
            self._belief = side * wall
            self._turn(now_s, "cue")
        elif self.task == TASK_NO_FEEDBACK or p.feedback_strategy == "belief_and_cue":
            if self._belief * side >= wall - p.safety_margin_rad:
                self._turn(now_s, "belief")
        elif self._belief * side >= wall + p.cue_search_rad:
            self._turn(now_s, "no_cue")
        return self._dir * p.approach_deflection

    def _decide_training(self, now_s: float, seen: float) -> float:
        """Wall to wall, watching the arm: push until the buzz, back to the centre, pause."""
        if self._phase == "to_wall":
            return self._push_into_wall(now_s, seen)
        if self._phase == "to_centre":
            return self._return_to_centre(now_s, seen)
        return self._pause_at_centre(now_s)

    def _push_into_wall(self, now_s: float, seen: float) -> float:
        p = self.params
        u = p.approach_deflection
        cue = self._due_cue(now_s)
        travel_s = self.wall_belief_rad(self._dir) / (self.gain_belief_rad_s * u)
        timed_out = now_s - self._phase_start > 2.0 * travel_s + p.push_timeout_s
        if cue is not None or timed_out:
            # Pushing at the wall: where it sees the arm now is where the wall is.
            self._walls[self._dir].append(seen)
            self._turn(now_s, "cue" if cue is not None else "timeout")
            self._phase = "to_centre"
        return self._dir * u

    def _return_to_centre(self, now_s: float, seen: float) -> float:
        p = self.params
        u = p.approach_deflection
        self._due_cue(now_s)  # a lingering buzz while leaving the wall: dismissed
        travel_s = 2.0 * self.wall_belief_rad(-self._dir) / (self.gain_belief_rad_s * u)
        if seen * self._dir >= 0.0 or now_s - self._phase_start > travel_s + 2.0:
            self._phase = "pause"
            pause = p.centre_pause_s * (0.7 + 0.3 * self._rng_timing.random())
            self._pause_until = now_s + pause
            return 0.0
        return self._dir * u

    def _pause_at_centre(self, now_s: float) -> float:
        self._due_cue(now_s)
        if now_s + TIME_SLACK_S >= self._pause_until:
            self._phase = "to_wall"
            self._phase_start = now_s
            return self._dir * self.params.approach_deflection
        return 0.0

    # -- learning the arm's speed from vision (training) -------------------------------------
    def _learn_gain(self, seen: float) -> None:
        """Least squares of seen travel on the intended-stick integral, window by window."""
        window = self._window
        if window is not None:
            window.ticks += 1
            if not self._in_free_motion_zone(seen) or self._aff.on:
                window.free = False  # near a wall or buzzing: not free motion
            if window.ticks < self._WINDOW_TICKS:
                return
            self._fit_window(window, seen)
        self._window = _GainWindow(seen, free=self._in_free_motion_zone(seen))

    def _in_free_motion_zone(self, seen: float) -> bool:
        return abs(seen) < 0.6 * self.wall_belief_rad(1 if seen > 0 else -1)

    def _fit_window(self, window: _GainWindow, seen: float) -> None:
        integral = window.intended_integral
        if window.free and abs(integral) > 0.05:
            self._gain_num += (seen - window.seen_start_rad) * integral
            self._gain_den += integral * integral
            if self._gain_den > 0.5:  # a few windows before trusting it
                self.gain_belief_rad_s = self._gain_num / self._gain_den
