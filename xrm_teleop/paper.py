"""The paper's protocol numbers, defined once (Parker, Edwards & Pilarski).

Every module that needs a task name, a feedback policy or a published threshold reads it
from here. The learner's settings (32 bins x 3 directions + bias, alpha 0.1, gamma 0.92)
are the defaults of ``predict.learner.LearnerConfig``; the 50 ms tick is
``sim.arm.ArmConfig.period_s``.
"""

from __future__ import annotations

from typing import Literal, get_args

# The four 5-minute tasks, in the paper's order, and the feedback policy each runs (same order).
TaskKind = Literal["training", "no_feedback", "reactive", "predictive"]
PolicyName = Literal["training", "none", "reactive", "predictive"]
TASKS: tuple[str, ...] = get_args(TaskKind)
POLICIES: tuple[str, ...] = get_args(PolicyName)
FEEDBACK_OF_TASK: dict[str, str] = dict(zip(TASKS, POLICIES, strict=True))
# Blindfold and music after training: the subject cannot see or hear the arm.
BLIND_TASKS: tuple[str, ...] = TASKS[1:]
TASK_SECONDS = 300.0

# Published thresholds. Training and reactive compare the shoulder's Present Load magnitude
# (raw 0-1023, "more than 420 out of 1024"); predictive compares the prediction w.x (the
# discounted sum, "rose above 900"). Strict ">" in all three.
PAPER_THRESHOLDS: dict[str, float] = {"training": 650.0, "reactive": 420.0, "predictive": 900.0}
