"""The paper's protocol numbers and names, defined once (Parker, Edwards & Pilarski).

Two vocabularies, never mixed: a **task kind** is one of the four 5-minute tasks a subject
does (``TASK_*``, ``TASKS``); a **feedback policy** is what the tactors do during it
(``FEEDBACK_*``, ``POLICIES``). They share three names; the no-feedback task runs the
``none`` policy. ``FEEDBACK_OF_TASK`` maps one to the other, and the published thresholds are
per policy. Every module compares against these constants, never a bare string.

The learner's settings (32 bins x 3 directions + bias, alpha 0.1, gamma 0.92) are the
defaults of ``predict.learner.LearnerConfig``; the 50 ms tick is ``sim.arm.ArmConfig.period_s``.
"""

from __future__ import annotations

from typing import Final, Literal

# ---- task kinds: the four tasks, in the paper's order ---------------------------------------
TaskKind = Literal["training", "no_feedback", "reactive", "predictive"]
TASK_TRAINING: Final = "training"
TASK_NO_FEEDBACK: Final = "no_feedback"
TASK_REACTIVE: Final = "reactive"
TASK_PREDICTIVE: Final = "predictive"
TASKS: tuple[TaskKind, ...] = (TASK_TRAINING, TASK_NO_FEEDBACK, TASK_REACTIVE, TASK_PREDICTIVE)

# ---- feedback policies: what the tactors do, one per task (same order) ----------------------
PolicyName = Literal["training", "none", "reactive", "predictive"]
FEEDBACK_TRAINING: Final = "training"  # the "unsafe load" alarm while the subject watches
FEEDBACK_NONE: Final = "none"
FEEDBACK_REACTIVE: Final = "reactive"
FEEDBACK_PREDICTIVE: Final = "predictive"
POLICIES: tuple[PolicyName, ...] = (
    FEEDBACK_TRAINING,
    FEEDBACK_NONE,
    FEEDBACK_REACTIVE,
    FEEDBACK_PREDICTIVE,
)
FEEDBACK_OF_TASK: dict[str, PolicyName] = dict(zip(TASKS, POLICIES, strict=True))

# Blindfold and music after training: the subject cannot see or hear the arm.
BLIND_TASKS: tuple[str, ...] = (TASK_NO_FEEDBACK, TASK_REACTIVE, TASK_PREDICTIVE)
TASK_SECONDS = 300.0

# Published thresholds, per feedback policy. Training and reactive compare the shoulder's
# Present Load magnitude (raw 0-1023, "more than 420 out of 1024"); predictive compares the
# prediction w.x (the discounted sum, "rose above 900"). Strict ">" in all three.
PAPER_THRESHOLDS: dict[str, float] = {
    FEEDBACK_TRAINING: 650.0,
    FEEDBACK_REACTIVE: 420.0,
    FEEDBACK_PREDICTIVE: 900.0,
}
# The policies whose rule compares the shoulder load, and the one comparing the prediction.
LOAD_FEEDBACK: tuple[str, ...] = (FEEDBACK_TRAINING, FEEDBACK_REACTIVE)

# ---- the functional reaching task (issue 22; docs/functional-task.md) -----------------------
# Not the paper's: the paper's conclusion leaves open whether predictions help "in real-life
# functional tasks". A reach task moves the fingertip to seeded targets with the whole arm,
# sighted; the three test kinds differ only in how predictions take part in control.
TASK_REACH_TRAINING: Final = "reach_training"  # warm-up: fixed switching, learning on
TASK_REACH: Final = "reach"  # the fixed switching order, no autonomy (today's control)
TASK_REACH_ADAPTIVE: Final = "reach_adaptive"  # learned predictions reorder the switch list
TASK_REACH_SHARED: Final = "reach_shared"  # the learned load forecast slows the arm
REACH_TASKS: tuple[str, ...] = (
    TASK_REACH_TRAINING,
    TASK_REACH,
    TASK_REACH_ADAPTIVE,
    TASK_REACH_SHARED,
)
REACH_TEST_TASKS: tuple[str, ...] = (TASK_REACH, TASK_REACH_ADAPTIVE, TASK_REACH_SHARED)
# The tasks that come first, in the listed order, whatever the counterbalancing.
WARMUP_TASKS: tuple[str, ...] = (TASK_TRAINING, TASK_REACH_TRAINING)
# Every task kind a protocol may list: the paper's four (their order and indices unchanged:
# seeds derive from them), then the others.
ALL_TASKS: tuple[str, ...] = (*TASKS, *REACH_TASKS)
# A reach task's tactors say only which joint became active (the switch cue): no load policy.
FEEDBACK_OF_TASK.update({task: FEEDBACK_NONE for task in REACH_TASKS})
