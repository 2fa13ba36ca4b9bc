"""The stages of one control tick: each interface once, with the stage that does nothing.

    input -> controller -> arm and servos -> learner -> feedback policy -> tactors -> recorder

The controller is concrete (``controller.py``); the other stages are interfaces, so devices
and models swap behind them: the arm stage is the simulated XRM (``xrm.py``: PyBullet plus
emulated AX-12s) or a real one. Every optional
capability a session uses is declared here, never probed for: an input says whether it
applies its own dead zone, whether it feels the tactors itself (a simulated subject's skin)
and what it does at a task start. ``InputDefaults`` gives the usual answers, so a device
only writes what it has. ``devices.contract`` checks an implementation against these.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from xrm_teleop.signals import Cue, JointCommand, Prediction, ServoReadings, StickSample
from xrm_teleop.trial_table import ColumnBuffer, row_values

# A look at the arm for a subject allowed to see it, read when called: the shoulder angle (rad)
# from the box centre line, or in a reach task the whole scene (``reach.targets.ReachScene``:
# not imported, sim stays below reach).
ArmView = Callable[[], Any]


# ---- input ---------------------------------------------------------------------------------
@runtime_checkable
class InputSource(Protocol):
    """The operator's stick: one sample per control tick.

    ``read(now_s)`` gets the loop's trial time of the tick (s) and never raises: a lost or
    stale device gives ``StickSample(ok=False, detail=...)`` with x = y = 0 on that call.
    ``applies_deadzone``: True when ``read`` already applied the device's own dead zone (the
    session then sets the controller's to 0, or the two compound). ``felt_tactors``: the
    renderer through which the operator feels the cues when it is a model (a simulated
    subject's skin); None for a person, who feels the real actuators. ``begin_task`` is called
    before each task with the task kind, the instructions and, when the subject may see the
    arm, an ``ArmView``. ``close()`` is idempotent.
    """

    @property
    def applies_deadzone(self) -> bool: ...

    @property
    def felt_tactors(self) -> TactorRenderer | None: ...

    def read(self, now_s: float) -> StickSample: ...

    def begin_task(
        self, task: str, instructions: str = "", arm_view: ArmView | None = None
    ) -> None: ...

    def close(self) -> None: ...


class InputDefaults:
    """The optional members as most inputs have them: no dead zone, no skin, no task setup."""

    applies_deadzone: bool = False
    felt_tactors: TactorRenderer | None = None

    def begin_task(
        self, task: str, instructions: str = "", arm_view: ArmView | None = None
    ) -> None:
        pass


# ---- arm and servos ------------------------------------------------------------------------
@runtime_checkable
class ArmStage(Protocol):
    """The arm and its servos: takes the tick's joint command, reports the servos' registers.

    ``period_s`` is the control period; ``q`` the joint angles (rad) at the end of the last
    tick, which is what a subject allowed to see the arm looks at. ``reset_pose`` returns to
    the start pose and holds it; ``begin_task`` starts a task (the simulation reseeds its
    servo noise with ``noise_seed``). ``close`` is idempotent and leaves the motors off.
    """

    period_s: float
    q: tuple[float, ...]

    def reset_pose(self) -> None: ...

    def begin_task(self, noise_seed: int) -> None: ...

    def step(self, command: JointCommand) -> ServoReadings: ...

    def close(self) -> None: ...


# ---- learner -------------------------------------------------------------------------------
@runtime_checkable
class LearnerStage(Protocol):
    """Predicts from this tick's readings (and learns, while ``learning`` is on)."""

    learning: bool

    def step(self, readings: ServoReadings) -> Prediction: ...

    def start_task(self, training: bool) -> None: ...

    def metadata(self) -> dict[str, Any]: ...


class NullLearner:
    """No learner: predicts nothing; the cumulant (shoulder load magnitude) is still reported."""

    learning = False

    def step(self, readings: ServoReadings) -> Prediction:
        return Prediction(cumulant=float(readings.load_magnitude()))

    def start_task(self, training: bool) -> None:
        pass

    def metadata(self) -> dict[str, Any]:
        return {"learner": "none"}


# ---- feedback policy -----------------------------------------------------------------------
@runtime_checkable
class PolicyStage(Protocol):
    def step(self, readings: ServoReadings, pred: Prediction, command: JointCommand) -> Cue: ...


class NullPolicy:
    """No feedback: every tactor off."""

    def step(self, readings: ServoReadings, pred: Prediction, command: JointCommand) -> Cue:
        return Cue()


# ---- tactors -------------------------------------------------------------------------------
@runtime_checkable
class TactorRenderer(Protocol):
    """Turns a Cue into something felt or heard.

    ``render(cue)`` once per tick, right after the policy; it must not block the tick for long
    and must not raise for a device that went away (report it through the EventLog).
    ``close()`` once, leaving every actuator off.
    """

    def render(self, cue: Cue) -> None: ...

    def close(self) -> None: ...


class NullRenderer:
    """Renders nothing; remembers the last cue, how many it got and, if asked, every one."""

    def __init__(self, history: bool = False) -> None:
        self.last: Cue = Cue()
        self.count = 0
        self.history: list[Cue] | None = [] if history else None
        self.closed = False

    def render(self, cue: Cue) -> None:
        self.last = cue
        self.count += 1
        if self.history is not None:
            self.history.append(cue)

    def close(self) -> None:
        self.closed = True


# ---- recorder ------------------------------------------------------------------------------
@runtime_checkable
class Recorder(Protocol):
    """Keeps every tick's row; ``len()`` is the rows logged so far."""

    def log(
        self,
        tick: int,
        time_s: float,
        sample: StickSample,
        command: JointCommand,
        readings: ServoReadings,
        pred: Prediction,
        cue: Cue,
        late: bool,
    ) -> None: ...

    def __len__(self) -> int: ...

    def close(self, complete: bool) -> object:
        """End the trial; ``complete``: every tick ran. What it returns is the recorder's own
        business (``TrialRecorder``: whether the table reached the disk)."""
        ...


class MemoryRecorder:
    """The trial table in memory (column arrays); ``columns()`` returns them."""

    def __init__(self, task: str = "", capacity: int = 6000) -> None:
        self.task = task
        self.buffer = ColumnBuffer(capacity)
        self.complete: bool | None = None

    def log(
        self,
        tick: int,
        time_s: float,
        sample: StickSample,
        command: JointCommand,
        readings: ServoReadings,
        pred: Prediction,
        cue: Cue,
        late: bool,
    ) -> None:
        self.buffer.append(
            row_values(tick, time_s, self.task, sample, command, readings, pred, cue, late)
        )

    def __len__(self) -> int:
        return len(self.buffer)

    def columns(self) -> dict:
        return self.buffer.columns()

    def close(self, complete: bool) -> None:
        self.complete = complete
