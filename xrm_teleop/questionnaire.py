"""Workload after each task: NASA-TLX (raw) or PROS-TLX, asked at the console, kept per task.

NASA-TLX: six subscales rated 0-100 (Hart & Staveland 1988, "Development of NASA-TLX (Task
Load Index): results of empirical and theoretical research", Advances in Psychology 52); the
raw TLX is their unweighted mean (Hart 2006, "NASA-Task Load Index (NASA-TLX); 20 years
later", Proc. HFES 50). Performance runs from 0 = perfect to 100 = failure, so every subscale
reads "higher = more load".

PROS-TLX: the Prosthesis Task Load Index (Parr, Galpin, Uiga, Marshall, Wright, Franklin &
Wood 2023, PLOS ONE 18(5): e0285382, doi:10.1371/journal.pone.0285382), whose eight
subscales prosthesis users confirmed: mental, physical and visual demands, conscious
processing, frustration, situational stress, time pressure and device uncertainty. Rated
0-100 here like NASA-TLX; the index reported is their unweighted mean. The questions below
are short paraphrases for the console: use the published wording for a real study.

A subject who is not asked (a simulated subject, or ``--non-interactive``) gets a row with
every score missing, never zero: ``workload.csv`` holds one row per task with subject, task,
UTC time, how it was answered, the index, how many subscales it averages
(``subscales_rated``, e.g. ``4/6``), whether that is fewer than all (``partial = yes``: the
analysis reports such an index but leaves it out of the per-condition table) and each
subscale.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from xrm_teleop.config import check

QuestionnaireKind = Literal["none", "nasa-tlx", "pros-tlx"]
FILE_NAME = "workload.csv"


@dataclass(frozen=True)
class Item:
    name: str  # column name
    label: str
    question: str
    low: str  # what 0 means
    high: str  # what 100 means


NASA_TLX: tuple[Item, ...] = (
    Item(
        "mental", "Mental demand", "How mentally demanding was the task?", "very low", "very high"
    ),
    Item(
        "physical",
        "Physical demand",
        "How physically demanding was the task?",
        "very low",
        "very high",
    ),
    Item(
        "temporal",
        "Temporal demand",
        "How hurried or rushed was the pace of the task?",
        "very low",
        "very high",
    ),
    Item(
        "performance",
        "Performance",
        "How successful were you in accomplishing what you were asked to do?",
        "perfect",
        "failure",
    ),
    Item(
        "effort",
        "Effort",
        "How hard did you have to work to accomplish your level of performance?",
        "very low",
        "very high",
    ),
    Item(
        "frustration",
        "Frustration",
        "How insecure, discouraged, irritated, stressed and annoyed were you?",
        "very low",
        "very high",
    ),
)

PROS_TLX: tuple[Item, ...] = (
    Item(
        "mental",
        "Mental demands",
        "How mentally demanding was using the arm?",
        "very low",
        "very high",
    ),
    Item(
        "physical",
        "Physical demands",
        "How physically demanding was using the arm?",
        "very low",
        "very high",
    ),
    Item(
        "visual",
        "Visual demands",
        "How much did you need to watch or picture the arm?",
        "very low",
        "very high",
    ),
    Item(
        "conscious",
        "Conscious processing",
        "How much did you have to think about each movement of the arm?",
        "very low",
        "very high",
    ),
    Item(
        "frustration", "Frustration", "How frustrated or annoyed were you?", "very low", "very high"
    ),
    Item(
        "stress",
        "Situational stress",
        "How stressed or anxious did the situation make you?",
        "very low",
        "very high",
    ),
    Item("time", "Time pressure", "How rushed did you feel?", "very low", "very high"),
    Item(
        "uncertainty",
        "Device uncertainty",
        "How unsure were you about what the arm would do?",
        "very low",
        "very high",
    ),
)

ITEMS: dict[str, tuple[Item, ...]] = {"none": (), "nasa-tlx": NASA_TLX, "pros-tlx": PROS_TLX}


@dataclass
class QuestionnaireConfig:
    """``[questionnaire]`` in the protocol: which workload questionnaire follows each task."""

    kind: QuestionnaireKind = "none"

    def validate(self) -> None:
        check(self.kind in ITEMS, "kind", f"must be one of {', '.join(ITEMS)}")

    @property
    def items(self) -> tuple[Item, ...]:
        return ITEMS[self.kind]


@dataclass
class WorkloadAnswers:
    """One task's ratings; ``scores[name]`` is None for an item not answered."""

    subject: str
    task: str
    kind: str
    answered: str  # "console", or why not: "simulated subject", "non-interactive", "skipped"
    scores: dict[str, float | None] = field(default_factory=dict)
    utc: str = field(default_factory=lambda: datetime.now(UTC).isoformat(timespec="seconds"))

    @property
    def index(self) -> float:
        """The raw (unweighted) mean of the answered subscales; NaN if none was answered."""
        given = [v for v in self.scores.values() if v is not None]
        return sum(given) / len(given) if given else math.nan

    @property
    def rated(self) -> int:
        """How many subscales have a rating."""
        return sum(v is not None for v in self.scores.values())

    @property
    def partial(self) -> bool:
        """Some subscales rated, not all: the index is the mean of fewer subscales than the
        questionnaire has, so it is not comparable with a whole one."""
        return 0 < self.rated < len(self.scores)

    def row(self, items: tuple[Item, ...]) -> dict[str, str]:
        index = self.index
        row = {
            "subject": self.subject,
            "task": self.task,
            "utc": self.utc,
            "questionnaire": self.kind,
            "answered": self.answered,
            "index": "" if math.isnan(index) else f"{index:.4g}",
            "subscales_rated": f"{self.rated}/{len(items)}",
            "partial": "yes" if self.partial else "no",
        }
        for item in items:
            value = self.scores.get(item.name)
            row[item.name] = "" if value is None else f"{value:g}"
        return row


def not_asked(subject: str, task: str, kind: str, why: str) -> WorkloadAnswers:
    return WorkloadAnswers(subject, task, kind, why, {item.name: None for item in ITEMS[kind]})


def append_answers(folder: Path, answers: WorkloadAnswers) -> Path:
    """Add one row to ``<session>/workload.csv`` (header once); flushed before returning."""
    items = ITEMS[answers.kind]
    path = folder / FILE_NAME
    row = answers.row(items)
    new = not path.exists()
    with open(path, "a", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)
    return path


def read_answers(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def parse_score(text: str) -> float | None:
    """A typed rating: "" -> None (skipped); 0-100 -> its value; anything else ValueError."""
    text = text.strip()
    if not text:
        return None
    value = float(text)  # ValueError for "abc"
    if not (0.0 <= value <= 100.0):  # also nan
        raise ValueError(f"{text} is not in 0-100")
    return value
