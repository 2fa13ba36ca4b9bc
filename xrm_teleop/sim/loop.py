"""The control loop: one tick, top to bottom, and the trial that repeats it.

    input -> controller -> arm and servos -> learner -> feedback policy -> tactors -> recorder

The stages' interfaces and their do-nothing versions are in ``stages.py``. The loop owns
time. ``FastClock`` runs as fast as the CPU allows (headless studies);
``RealTimeClock`` paces a steady period for a person at the controls, counting late ticks
and never dropping one. Tests inject either.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from math import isfinite

from xrm_teleop.errors import LearnerDiverged
from xrm_teleop.events import EventLog
from xrm_teleop.feedback_signals import emit_signal, pressed_signals
from xrm_teleop.signals import (
    BUTTON_MARK,
    TACTORS,
    Cue,
    JointCommand,
    Prediction,
    ServoReadings,
    StickSample,
)
from xrm_teleop.sim.arm import Arm
from xrm_teleop.sim.controller import Controller
from xrm_teleop.sim.servo import ServoBank, ServoConfig
from xrm_teleop.sim.stages import (
    ArmStage,
    InputSource,
    LearnerStage,
    MemoryRecorder,
    NullLearner,
    NullPolicy,
    NullRenderer,
    PolicyStage,
    Recorder,
    TactorRenderer,
)
from xrm_teleop.sim.xrm import SimulatedXRM


# ---- clocks ----------------------------------------------------------------------------------
class FastClock:
    """Logical time only: tick k happens at k * period, immediately."""

    realtime = False

    def start(self) -> None:
        pass

    def wait(self, tick: int, period_s: float) -> bool:
        return False

    def rebase(self, tick: int, period_s: float) -> None:
        pass


@dataclass
class RealTimeClock:
    """Sleeps to each tick's deadline; a tick starting > ``late_after_s`` past it is late.

    Deadlines are absolute (start + k * period) so lateness never accumulates into drift.
    ``jitter_s`` keeps each tick's start error for the benchmark and the console.
    """

    late_after_s: float = 0.005
    spin_s: float = 0.0015  # busy-wait the last stretch: sleep() overshoots by ~0.1-1 ms
    jitter_s: list[float] = field(default_factory=list)
    realtime: bool = True

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.jitter_s.clear()

    def rebase(self, tick: int, period_s: float) -> None:
        """Make ``tick`` due now (after a pause)."""
        self.t0 = time.perf_counter() - tick * period_s

    def wait(self, tick: int, period_s: float) -> bool:
        deadline = self.t0 + tick * period_s
        remaining = deadline - time.perf_counter()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.perf_counter() < deadline:
            pass
        error = time.perf_counter() - deadline
        self.jitter_s.append(error)
        return error > self.late_after_s


# ---- the rig and one tick ------------------------------------------------------------------
@dataclass
class Rig:
    """Everything one tick touches, upstream to downstream."""

    input: InputSource
    controller: Controller
    arm: ArmStage
    learner: LearnerStage = field(default_factory=NullLearner)
    policy: PolicyStage = field(default_factory=NullPolicy)
    tactors: TactorRenderer = field(default_factory=NullRenderer)
    recorder: Recorder = field(default_factory=MemoryRecorder)
    events: EventLog = field(default_factory=EventLog)

    def __post_init__(self) -> None:
        self.controller.reset()

    def reset_pose(self) -> None:
        """Arm to the centred start pose, servos holding it, controller on its start joint."""
        self.arm.reset_pose()
        self.controller.reset()


@dataclass
class TickResult:
    sample: StickSample
    command: JointCommand
    readings: ServoReadings
    pred: Prediction
    cue: Cue


NON_FINITE_INPUT = "non-finite sample"


def _lost(sample: StickSample) -> StickSample:
    """A NaN or inf stick sample is a lost one: zero command, ``input_ok`` false, an event."""
    return StickSample(0.0, 0.0, sample.buttons, sample.time_s, False, NON_FINITE_INPUT)


def _diverged(pred: Prediction, k: int) -> LearnerDiverged:
    """The error that stops a trial whose prediction is no longer a finite number."""
    per_joint = f" (per joint: {', '.join(map(repr, pred.per_joint))})" if pred.per_joint else ""
    return LearnerDiverged(
        f"the learner's prediction became {pred.value!r}{per_joint} at tick {k}: its weights "
        "diverged. The task was stopped and its recorded ticks kept; lower learner.alpha (or "
        "check the other learner settings) and run the training task again"
    )


def tick(rig: Rig, k: int, now_s: float, late: bool = False) -> TickResult:
    """One control tick. Reads top to bottom; each stage sees only what is upstream."""
    sample = rig.input.read(now_s)
    if sample.ok and not (isfinite(sample.x) and isfinite(sample.y)):
        sample = _lost(sample)
    command = rig.controller.step(sample)
    readings = rig.arm.step(command)
    pred = rig.learner.step(readings)
    if not isfinite(pred.value) or (pred.per_joint and not all(map(isfinite, pred.per_joint))):
        raise _diverged(pred, k)  # a NaN forecast would silently never cue: stop instead
    cue = rig.policy.step(readings, pred, command)
    rig.tactors.render(cue)
    rig.recorder.log(k, now_s, sample, command, readings, pred, cue, late)
    return TickResult(sample, command, readings, pred, cue)


@dataclass
class TrialControl:
    """Flags the console or a signal handler sets; the loop checks them every tick."""

    abort: bool = False  # end this trial now (kept, incomplete)
    paused: bool = False
    quit_after_task: bool = False  # the session stops when this trial ends
    reason: str = ""
    poll: Callable[[], None] | None = None  # called every tick and while paused (console keys)


@dataclass
class TrialOutcome:
    ticks: int
    complete: bool
    late_ticks: int
    reason: str = ""


class _TickEvents:
    """Events the loop derives from each tick: tactor on/off edges, joint switches, late ticks."""

    def __init__(self, events: EventLog) -> None:
        self.events = events
        self.late_ticks = 0
        self._marking = False
        self._buttons = 0
        self._bad_input = False
        self._on = [False] * len(TACTORS)
        self._intensity: tuple[float, ...] | None = None

    def after(self, k: int, result: TickResult, late: bool) -> None:
        events = self.events
        if late:
            self.late_ticks += 1
            if self.late_ticks == 1 or self.late_ticks % 100 == 0:  # reported, not flooded
                events.emit(
                    "late_tick",
                    f"tick {k} started late ({self.late_ticks} late so far)",
                    late_ticks=self.late_ticks,
                )
        intensity = result.cue.intensity
        if intensity != self._intensity:  # on/off can only flip when a level changes
            self._intensity = intensity
            for i, level in enumerate(intensity):
                on = level > 0.0
                if on != self._on[i]:
                    events.emit(
                        "tactor_on" if on else "tactor_off",
                        f"{TACTORS[i]} tactor {'on' if on else 'off'}",
                        tactor=TACTORS[i],
                        intensity=level,
                    )
                    self._on[i] = on
        if result.command.switched:
            events.emit(
                "joint_switch",
                f"active joint -> {result.command.active_joint}",
                joint=result.command.active_joint,
            )
        bad_input = not result.sample.ok and result.sample.detail == NON_FINITE_INPUT
        if bad_input != self._bad_input:
            self._bad_input = bad_input
            if bad_input:
                events.emit(
                    "warning",
                    "the input gave a non-finite stick sample (NaN or inf): treated as lost, "
                    "command zero",
                    reason="non_finite_input",
                )
            else:
                events.emit("input_valid", "the input's samples are finite again")
        marking = bool(result.sample.buttons & BUTTON_MARK)
        if marking and not self._marking:  # a gamepad button, the window's m, a DI-149 input
            events.emit("mark", "mark from the input device", source="input")
        self._marking = marking
        buttons = result.sample.buttons
        if buttons != self._buttons:  # a gamepad button, a DI-149 input, the simulated subject
            for signal in pressed_signals(buttons, self._buttons):
                emit_signal(events, signal, "input")
            self._buttons = buttons


def run_trial(
    rig: Rig,
    n_ticks: int,
    clock: FastClock | RealTimeClock | None = None,
    control: TrialControl | None = None,
    on_tick: Callable[[int, TickResult], None] | None = None,
) -> TrialOutcome:
    """Run ``n_ticks`` ticks. Tactors go off and the recorder closes whatever happens.

    The recorder is closed with complete=True only if every tick ran; an exception,
    Ctrl-C or an abort closes it incomplete with everything logged so far kept.
    """
    clock = clock or FastClock()
    control = control or TrialControl()
    period = rig.arm.period_s
    events = rig.events
    derived = _TickEvents(events)
    k = 0
    complete = False
    was_paused = False
    clock.start()
    try:
        while k < n_ticks:
            if control.poll is not None:
                control.poll()
            if control.abort:
                break
            if control.paused:
                # no ticks while paused: the arm holds, the table's time does not advance, and
                # the tactors are off (the next tick after the pause sets them again)
                if not was_paused:
                    rig.tactors.render(Cue())
                time.sleep(min(period, 0.05))
                was_paused = True
                continue
            if was_paused:  # tick k is due now, not when the pause began: not a late tick
                clock.rebase(k, period)
                was_paused = False
            late = clock.wait(k, period)
            now_s = k * period
            events.tick, events.time_s = k, now_s
            result = tick(rig, k, now_s, late)
            derived.after(k, result, late)
            if on_tick is not None:
                on_tick(k, result)
            k += 1
        complete = k == n_ticks > 0  # an empty trial is never complete
    finally:
        try:
            rig.tactors.render(Cue())
            # emitted before the recorder closes so the recording holds it too
            events.emit(
                "task_end",
                f"trial ends after {k} ticks{'' if complete else ' (incomplete)'}",
                ticks=k,
                complete=complete,
                late_ticks=derived.late_ticks,
            )
        finally:
            rig.recorder.close(complete)
    return TrialOutcome(k, complete, derived.late_ticks, control.reason)


def make_rig(
    input_source: InputSource,
    arm: Arm | None = None,
    servo_config: ServoConfig | None = None,
    controller: Controller | None = None,
    seed: int = 0,
    **stages,
) -> Rig:
    """A rig on the simulated XRM (``arm``: its physics) with the trivial stages unless given."""
    xrm = SimulatedXRM(arm or Arm(), ServoBank(servo_config or ServoConfig(), seed=seed))
    return Rig(input=input_source, controller=controller or Controller(), arm=xrm, **stages)
