"""The experiment protocol: the paper's four tasks, as data, loaded from TOML.

Default (Parker, Edwards & Pilarski): training (5 min, learning on, shoulder tactor at
load > 650), no feedback (5 min, blind), reactive (5 min, load > 420), predictive (5 min,
prediction > 900, learner frozen). A protocol file overrides any field; see
``xrm_teleop/data/paper-protocol.toml`` for the full default written out. Other protocols ship
in ``xrm_teleop/data/protocols/NAME.toml``; ``--protocol NAME`` finds them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from xrm_teleop.assets import bundled_protocols
from xrm_teleop.config import check, check_finite, check_limits, from_mapping, load_toml
from xrm_teleop.devices.tactors.latency import LatencyConfig
from xrm_teleop.errors import ConfigError
from xrm_teleop.paper import (
    ALL_TASKS,
    FEEDBACK_OF_TASK,
    PAPER_THRESHOLDS,
    POLICIES,
    REACH_TASKS,
    TASK_NO_FEEDBACK,
    TASK_PREDICTIVE,
    TASK_REACH,
    TASK_REACH_ADAPTIVE,
    TASK_REACH_SHARED,
    TASK_REACH_TRAINING,
    TASK_REACTIVE,
    TASK_SECONDS,
    TASK_TRAINING,
    TASK_TUNED,
    TASKS,
    WARMUP_TASKS,
    PolicyName,
)
from xrm_teleop.predict.learner import LearnerConfig
from xrm_teleop.predict.policies import SwitchCue, TactorRule
from xrm_teleop.predict.thresholds import CalibrationConfig
from xrm_teleop.predict.tuning import TuningConfig
from xrm_teleop.questionnaire import QuestionnaireConfig
from xrm_teleop.reach.targets import ReachConfig
from xrm_teleop.signals import TACTORS
from xrm_teleop.sim.arm import ArmConfig
from xrm_teleop.sim.controller import ControllerConfig
from xrm_teleop.sim.servo import ServoConfig

INSTRUCTIONS = {
    TASK_TRAINING: (
        "Training. The subject can see the arm. Ask them to move the arm from one side of the "
        "box to the other with the joystick, pausing briefly (at most 1 s) at the centre. At "
        "each wall, push the arm against the wall until it is fully flexed; the shoulder tactor "
        "vibrates when the load passes the safe limit: then move away from the wall."
    ),
    TASK_NO_FEEDBACK: (
        "No feedback. Blindfold the subject and play music through earphones, loud enough that "
        "they cannot hear the arm tap the walls. Tell them: approach the left and right walls "
        "in an alternating fashion without making contact. There is no vibration in this task."
    ),
    TASK_REACTIVE: (
        "Reactive feedback. Blindfold and music as before. Same instruction: approach the left "
        "and right walls alternately without making contact. The shoulder tactor vibrates when "
        "the arm's shoulder load is high, i.e. when the arm has hit a wall."
    ),
    TASK_PREDICTIVE: (
        "Predictive feedback. Blindfold and music as before. Same instruction: approach the left "
        "and right walls alternately without making contact. The shoulder tactor vibrates when "
        "the learned prediction says a high load is coming."
    ),
    TASK_TUNED: (
        "Tuned feedback. Blindfold and music as before. Same instruction: approach the left "
        "and right walls alternately without making contact. The shoulder tactor warns before "
        "the wall, and the warning adapts to the subject: ask them to press TOO EARLY when a "
        "warning came earlier than they want it (or with no wall ahead), and TOO LATE when it "
        "came too late to stop comfortably or not at all (keys on the console, or the "
        "gamepad's or DI-149's buttons); approve and disapprove are there for a plain yes/no."
    ),
}
_REACH_COMMON = (
    " The subject can see the arm. A target (a green disc) shows in the box: move the arm so "
    "the fingertip pad sits inside it and hold it still for {hold}; the next target then "
    "shows. Move one joint at a time; flick the stick up (or press its switch button, or "
    "space/tab at the keyboard) to switch to the next joint: the tactor over the newly "
    "active joint buzzes briefly. Some targets are close to a wall: try not to hit it. "
)
INSTRUCTIONS.update(
    {
        TASK_REACH_TRAINING: "Reaching warm-up." + _REACH_COMMON
        + "The switch order is fixed: shoulder, elbow, wrist, hand, then shoulder again.",
        TASK_REACH: "Reaching." + _REACH_COMMON
        + "The switch order is fixed: shoulder, elbow, wrist, hand, then shoulder again.",
        TASK_REACH_ADAPTIVE: "Reaching, adaptive switching." + _REACH_COMMON
        + "The switch order changes: the first flick goes to the joint the system predicts "
        "you want next. Feel which tactor buzzes to know which joint is active.",
        TASK_REACH_SHARED: "Reaching, shared control." + _REACH_COMMON
        + "The switch order is fixed. Near the walls the arm slows down by itself when it "
        "predicts an impact; away from them it moves as you command.",
    }
)


@dataclass
class TaskSpec:
    """One task of the protocol."""

    kind: str  # one of paper.ALL_TASKS (the paper's four, then the reach tasks)
    duration_s: float = TASK_SECONDS
    threshold: float | None = None  # None: the paper's value for this kind (or auto, see below)
    learning: bool | None = None  # None: on in training only (or always, if learner.continual)
    vision: bool | None = None  # the subject sees the arm; None: in training only
    instructions: str = ""  # empty: the paper's instructions for this kind

    def validate(self) -> None:
        check(self.kind in ALL_TASKS, "kind", f"must be one of {', '.join(ALL_TASKS)}")
        check(0.0 < self.duration_s <= 4 * 3600, "duration_s", "must be in (0, 14400] s")
        if self.threshold is not None:
            check(self.threshold >= 0, "threshold", "must be >= 0")

    @property
    def name(self) -> str:
        return self.kind

    @property
    def feedback(self) -> PolicyName:
        """The feedback policy this task runs (``none`` for the no-feedback task)."""
        return FEEDBACK_OF_TASK[self.kind]

    @property
    def sees_arm(self) -> bool:
        if self.vision is not None:
            return self.vision
        return self.kind == TASK_TRAINING or self.kind in REACH_TASKS

    @property
    def is_reach(self) -> bool:
        return self.kind in REACH_TASKS

    def instruction_text(self, hold_s: float) -> str:
        """The instructions, with a reach task's hold time filled in."""
        if self.instructions:
            return self.instructions
        return INSTRUCTIONS[self.kind].replace("{hold}", f"{hold_s:g} s")

    @property
    def text(self) -> str:
        return self.instruction_text(ReachConfig().hold_s)


def _paper_tasks() -> list[TaskSpec]:
    return [TaskSpec(kind) for kind in TASKS]


@dataclass
class Protocol:
    """The whole experiment: tasks, their order, thresholds and every stage's settings."""

    name: str = "parker-edwards-pilarski"
    tasks: list[TaskSpec] = field(default_factory=_paper_tasks)
    # Order of the test tasks across subjects: "none" keeps the listed order (the paper's);
    # "latin" rotates them (subject k gets rotation k mod n); "permute" cycles all n!
    # orders. A subject's position is a stable hash of its ID (see ``task_order``).
    counterbalance: Literal["none", "latin", "permute"] = "none"
    # "auto" (default): the paper's own method, thresholds proportional to the noise level
    # measured in the training trial (predict/thresholds.py); 900 on w.x does not carry over
    # to this learner's scale (docs/findings.md, "Thresholds"). "paper": 650 / 420 / 900.
    thresholds: Literal["paper", "auto"] = "auto"
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    switch_cue: SwitchCue = field(default_factory=SwitchCue)
    actuator: LatencyConfig = field(default_factory=LatencyConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    # Per feedback policy, tactor rules replacing the preset's (graded mode, hysteresis,
    # minimum on-time, other joints' load or prediction): [tactor_rules.predictive.elbow] ...
    tactor_rules: dict[str, dict[str, TactorRule]] = field(default_factory=dict)
    # Workload after each task ([questionnaire] kind = "nasa-tlx" | "pros-tlx" | "none").
    questionnaire: QuestionnaireConfig = field(default_factory=QuestionnaireConfig)
    # The reach tasks' targets, adaptive switching and shared control (docs/functional-task.md).
    reach: ReachConfig = field(default_factory=ReachConfig)
    # How a tuned task adapts its cue from the user's signals (predict/tuning.py).
    tuning: TuningConfig = field(default_factory=TuningConfig)

    def validate(self) -> None:
        # a protocol changed in code (--task-seconds, a grid point) is checked like a file's
        check_finite(self)
        check(len(self.tasks) > 0, "tasks", "at least one task")
        for i, task in enumerate(self.tasks):
            try:
                task.validate()
            except ConfigError as exc:
                raise ConfigError(f"tasks[{i}].{exc}") from None
        kinds = [t.kind for t in self.tasks]
        check(len(set(kinds)) == len(kinds), "tasks", "each task kind at most once")
        for needs_training in (TASK_PREDICTIVE, TASK_TUNED):
            if needs_training in kinds:
                check(
                    TASK_TRAINING in kinds
                    and kinds.index(TASK_TRAINING) < kinds.index(needs_training),
                    "tasks",
                    f"{needs_training} feedback needs a training task before it",
                )
        if TASK_TUNED in kinds:
            start = self.tuning.start_gamma
            start = self.learner.gamma if start is None else start
            check(
                start in self.learner.gammas,
                "learner.gammas",
                f"a tuned task reads the learner's GVFs at several gammas and starts at "
                f"{start:g} (tuning.start_gamma, else learner.gamma): list it, e.g. "
                f"gammas = [0.85, 0.9, {start:g}, 0.94, 0.96]",
            )
        for policy, rules in self.tactor_rules.items():
            check(
                policy in POLICIES,
                f"tactor_rules.{policy}",
                f"unknown policy (known: {', '.join(POLICIES)})",
            )
            for tactor, rule in rules.items():
                check(
                    tactor in TACTORS,
                    f"tactor_rules.{policy}.{tactor}",
                    f"unknown tactor (known: {', '.join(TACTORS)})",
                )
                try:
                    rule.validate()
                except ConfigError as exc:
                    raise ConfigError(f"tactor_rules.{policy}.{tactor}.{exc}") from None
        if any(k in (TASK_REACH_ADAPTIVE, TASK_REACH_SHARED) for k in kinds):
            check(
                TASK_REACH_TRAINING in kinds or TASK_TRAINING in kinds,
                "tasks",
                "adaptive switching and shared control need a warm-up task (reach_training or "
                "training) to learn their predictions first",
            )
        for name in (
            "reach",
            "tuning",
            "questionnaire",
            "calibration",
            "switch_cue",
            "actuator",
            "learner",
            "arm",
            "servo",
            "controller",
        ):
            try:
                getattr(self, name).validate()
            except ConfigError as exc:
                raise ConfigError(f"{name}.{exc}") from None
        for i, task in enumerate(self.tasks):
            check(
                task.duration_s >= self.arm.period_s,
                f"tasks[{i}].duration_s",
                f"{task.duration_s:g} s is shorter than one control tick ({self.arm.period_s:g} s)",
            )
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)

    def task_order(self, subject_id: str, index: int | None = None) -> list[TaskSpec]:
        """Tasks in the order this subject does them (training first, tests counterbalanced).

        ``index`` is the subject's place in the design (0, 1, 2, ...). By default it is read
        from the ID's trailing number (S01 -> 0, S02 -> 1, ...), so subjects numbered in turn
        get the orders in turn and the design stays balanced; an ID without a number falls
        back to a stable hash of the ID.
        """
        fixed = [t for t in self.tasks if t.kind in WARMUP_TASKS]
        tests = [t for t in self.tasks if t.kind not in WARMUP_TASKS]
        if self.counterbalance == "none" or len(tests) < 2:
            return fixed + tests
        if index is None:
            digits = re.search(r"(\d+)$", subject_id)
            index = (
                int(digits.group(1)) - 1
                if digits
                else int(hashlib.sha256(subject_id.encode()).hexdigest(), 16)
            )
        k = max(0, index)
        if self.counterbalance == "latin":
            r = k % len(tests)
            return fixed + tests[r:] + tests[:r]
        orders = list(itertools.permutations(tests))
        return fixed + list(orders[k % len(orders)])

    @property
    def has_reach(self) -> bool:
        return any(t.kind in REACH_TASKS for t in self.tasks)

    def fixed_threshold(self, task: TaskSpec) -> float | None:
        """The task's own threshold if it sets one, else the paper's (None: the task has none)."""
        if task.threshold is not None:
            return task.threshold
        return PAPER_THRESHOLDS.get(task.feedback)

    def learning_in(self, task: TaskSpec) -> bool:
        if task.learning is not None:
            return task.learning
        return task.kind == TASK_TRAINING or self.learner.continual


def with_task_seconds(protocol: Protocol, seconds: float | None) -> Protocol:
    """``protocol`` with every task lasting ``seconds`` (``--task-seconds``; None: as it is).

    Refused with a ConfigError naming ``--task-seconds`` unless it is finite, at least one
    control tick and at most 4 h: the commands call this before they create any folder, so a
    bad value never leaves an empty output folder behind (nor fails in each worker).
    """
    if seconds is None:
        return protocol
    period = protocol.arm.period_s
    if not (isinstance(seconds, int | float) and math.isfinite(seconds)) or seconds < period:
        raise ConfigError(
            f"--task-seconds {seconds:g}: must be at least one control tick ({period:g} s)"
        )
    if seconds > 4 * 3600:
        raise ConfigError(f"--task-seconds {seconds:g}: must be at most 14400 s (4 h)")
    tasks = [dataclasses.replace(t, duration_s=seconds) for t in protocol.tasks]
    return dataclasses.replace(protocol, tasks=tasks)


def protocol_file(spec: str | Path) -> Path:
    """The TOML file ``spec`` names: a bundled protocol's name, else a path to a file."""
    text = str(spec)
    bundled = bundled_protocols()
    if is_protocol_name(spec):
        if text in bundled:
            return bundled[text]
        if not Path(text).exists():
            raise ConfigError(
                f"--protocol {text!r}: no bundled protocol of that name and no such file "
                f"(bundled: {', '.join(bundled)}; or give the path of a protocol TOML file)"
            )
    return Path(text)


def is_protocol_name(spec: str | Path) -> bool:
    """True for a bare name (``functional``), False for anything that reads as a path."""
    text = str(spec)
    return not isinstance(spec, Path) and "/" not in text and not text.endswith(".toml")


def protocol_argument(spec: str | Path) -> str:
    """What a resume line passes as --protocol: the bundled name, or the file's absolute path."""
    if is_protocol_name(spec) and str(spec) in bundled_protocols():
        return str(spec)
    return str(Path(spec).resolve())


def load_protocol(path: str | Path | None) -> Protocol:
    """The paper's protocol, a bundled one by name, or the one in a file (errors name the file
    and the field)."""
    if path is None:
        proto = Protocol()
        proto.validate()
        return proto
    return load_toml(Protocol, protocol_file(path))


def protocol_from_mapping(data: dict) -> Protocol:
    return from_mapping(Protocol, data)
