"""Per-trial measures (the paper's Figs. 3-5) computed from trial-table columns.

All functions take plain numpy arrays so they can be checked on hand-made tables. Times are in
seconds; loads are raw shoulder Present Load magnitudes (0-1023); positions are raw 0-1023.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from xrm_teleop.analysis.cue_timing import cue_timing, signal_events_by_task
from xrm_teleop.analysis.load import Trial
from xrm_teleop.config import check, check_limits
from xrm_teleop.sim.servo import is_cw, magnitude
from xrm_teleop.trial_table import known_contact, rising_edges

NAN = float("nan")
# TrialMetrics fields that need ground-truth contact: NaN ("n/a" in the report) without it.
CONTACT_MEASURES: tuple[str, ...] = (
    "time_in_contact_s",
    "n_contacts",
    "false_alarms",
    "cued_contacts",
    "median_lead_time_s",
)


@dataclass(frozen=True)
class MetricsConfig:
    """Settings of the measures. Defaults follow the paper (32 bins of 32 raw units, walls
    12/18)."""

    n_bins: int = 32
    bin_width: int = 32  # raw position units per bin: bin = position // bin_width
    # The box borders (paper Fig. 4): a bin <= lo or >= hi is at a wall.
    wall_bins: tuple[int, int] = (12, 18)
    shown_bins: tuple[int, int] = (8, 24)  # bins drawn in the bin figures (inclusive)
    lead_window_s: float = 2.0  # look-back from a contact onset for the cue that announced it
    false_alarm_window_s: float = 1.5  # a cue with no contact within this is a false alarm
    tactor_on_level: float = 0.0  # tactor counts as on when intensity > this

    def validate(self) -> None:
        check(self.n_bins >= 1, "n_bins", "must be at least 1")
        check(self.bin_width >= 1, "bin_width", "must be at least 1")
        lo, hi = self.wall_bins
        check(0 <= lo < hi < self.n_bins, "wall_bins", f"need 0 <= lo < hi < {self.n_bins}")
        s_lo, s_hi = self.shown_bins
        check(0 <= s_lo <= s_hi < self.n_bins, "shown_bins", f"need 0 <= lo <= hi < {self.n_bins}")
        check(self.lead_window_s > 0, "lead_window_s", "must be > 0 s")
        check(self.false_alarm_window_s > 0, "false_alarm_window_s", "must be > 0 s")
        check(0.0 <= self.tactor_on_level < 1.0, "tactor_on_level", "must be in [0, 1)")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


@dataclass
class TrialMetrics:
    """The measures of one trial. NaN where the needed column is missing or unknown: the
    contact measures (contact time and count, lead times, false alarms, cued contacts) need
    ground-truth contact, which a real arm does not have."""

    subject: str
    session: str
    task: str
    task_index: int | None
    path: str
    n_ticks: int
    duration_s: float
    summed_load: float  # sum of shoulder_load_magnitude over all ticks (paper Fig. 3)
    mean_load: float
    peak_load: float
    time_in_contact_s: float
    n_contacts: int | float  # a count; NaN when contact is unknown
    n_cues: int | float  # shoulder tactor onsets; NaN without a tactor column
    cue_on_s: float  # time the shoulder tactor was on; NaN without a tactor column
    false_alarms: int | float  # NaN when contact or the cue is unknown
    lead_times_s: list[float]  # one per contact onset; NaN where no cue preceded it
    median_lead_time_s: float  # over the cued onsets only
    cued_contacts: int | float  # NaN when contact or the cue is unknown
    time_at_walls_s: float
    time_free_s: float
    input_lost_s: float
    bin_visits: np.ndarray = field(repr=False)  # ticks per position bin
    bin_load: np.ndarray = field(repr=False)  # summed load per position bin
    seed: object = None
    contact_known: bool = True  # False: the table has no usable contact column
    # reach tasks only (analysis/reach.py), NaN otherwise; a reach trial's summed_load is the
    # four servos' summed load
    targets_reached: float = NAN
    n_switches: float = NAN
    switches_per_target: float = NAN
    time_per_target_s: float = NAN
    # When the cue comes (analysis/cue_timing.py): median time to contact at the warnings, the
    # subject's preferred lead (a simulated subject's profile; NaN for a person), the user's
    # signals, and (a tuned trial) when the lead settled within 0.2 s of the preference.
    median_cue_lead_s: float = NAN
    preferred_lead_s: float = NAN
    n_feedback_signals: int = 0
    lead_error_s: float = NAN  # |median_cue_lead_s - preferred_lead_s|
    converged_s: float = NAN
    signals_to_converge: float = NAN
    impact_load: float = NAN  # the four servos' load above the free-motion envelope
    contact_load: float = NAN  # the four servos' load on ground-truth contact ticks

    @property
    def bin_fraction(self) -> np.ndarray:
        """Fraction of the trial's ticks spent in each bin (sums to 1)."""
        total = self.bin_visits.sum()
        return self.bin_visits / total if total else np.zeros_like(self.bin_visits, dtype=float)


def position_bins(position: np.ndarray, config: MetricsConfig) -> np.ndarray:
    """Bin index per tick: position // bin_width, clipped to [0, n_bins - 1]."""
    pos = np.asarray(position, dtype=np.int64)
    return np.clip(pos // config.bin_width, 0, config.n_bins - 1)


def bin_profile(
    position: np.ndarray, load: np.ndarray, config: MetricsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(visits per bin in ticks, summed load per bin)."""
    bins = position_bins(position, config)
    visits = np.bincount(bins, minlength=config.n_bins).astype(np.int64)
    summed = np.bincount(bins, weights=np.asarray(load, dtype=float), minlength=config.n_bins)
    return visits, summed


def lead_times(
    time_s: np.ndarray, contact: np.ndarray, cue_on: np.ndarray, window_s: float
) -> list[float]:
    """For each contact onset, seconds since the latest cue onset in [onset - window, onset].

    A cue that starts on the contact tick itself gives 0 s (a reactive cue); NaN when no cue
    onset fell in the window.
    """
    t = np.asarray(time_s, dtype=float)
    cue_t = t[rising_edges(cue_on)]
    out = []
    for i in rising_edges(contact):
        tc = t[i]
        # Small tolerance: times are tick * period in floating point.
        ok = cue_t[(cue_t <= tc + 1e-9) & (cue_t >= tc - window_s - 1e-9)]
        out.append(float(tc - ok.max()) if ok.size else float("nan"))
    return out


def heading_outward(position: np.ndarray, speed_raw: np.ndarray) -> np.ndarray:
    """Per tick: the shoulder moves away from the box centre line, i.e. towards a wall.

    The centre is the start pose (every task starts centred, so tick 0's position); Present
    Speed's bit 10 marks CW motion, in which Present Position falls.
    """
    position = np.asarray(position, dtype=np.int64)
    speed = np.asarray(speed_raw, dtype=np.int64)
    direction = np.where(magnitude(speed) == 0, 0, np.where(is_cw(speed), -1, 1))
    return direction * np.sign(position - position[0]) > 0


def false_alarms(
    time_s: np.ndarray,
    contact: np.ndarray,
    cue_on: np.ndarray,
    window_s: float,
    outward: np.ndarray | None = None,
) -> int:
    """Cue onsets with no contact tick in [onset, onset + window].

    With ``outward`` (see ``heading_outward``), an onset while the arm heads towards a wall is
    a warning, not a false alarm, even when no contact follows: in closed loop the subject's
    reversal is what a good warning produces. Only onsets with nothing ahead count then.
    """
    t = np.asarray(time_s, dtype=float)
    contact_t = t[np.asarray(contact, dtype=bool)]
    count = 0
    for i in rising_edges(cue_on):
        to = t[i]
        hit = (contact_t >= to - 1e-9) & (contact_t <= to + window_s + 1e-9)
        if outward is not None and outward[i]:
            continue
        count += not hit.any()
    return count


@dataclass(frozen=True)
class ContactMeasures:
    """Time in contact and contact count; NaN both when contact is unknown."""

    known: bool
    time_in_contact_s: float
    n_contacts: int | float

    @classmethod
    def of(cls, contact: np.ndarray | None, period_s: float) -> ContactMeasures:
        if contact is None:
            return cls(False, NAN, NAN)
        return cls(
            True, float(np.count_nonzero(contact)) * period_s, int(rising_edges(contact).size)
        )


@dataclass(frozen=True)
class CueMeasures:
    """How the shoulder tactor's onsets relate to contact (see ``lead_times``, ``false_alarms``)."""

    n_cues: int | float
    false_alarms: int | float
    lead_times_s: list[float]
    median_lead_time_s: float
    cued_contacts: int | float

    @classmethod
    def of(
        cls,
        time_s: np.ndarray,
        contact: np.ndarray | None,
        cue_on: np.ndarray | None,
        outward: np.ndarray | None,
        config: MetricsConfig,
    ) -> CueMeasures:
        n_cues = NAN if cue_on is None else int(rising_edges(cue_on).size)
        if contact is None or cue_on is None:
            return cls(n_cues, NAN, [], NAN, NAN)
        leads = lead_times(time_s, contact, cue_on, config.lead_window_s)
        n_false = false_alarms(time_s, contact, cue_on, config.false_alarm_window_s, outward)
        cued = [x for x in leads if not np.isnan(x)]
        median = float(np.median(cued)) if cued else NAN
        return cls(n_cues, n_false, leads, median, len(cued))


def trial_time(columns: Mapping[str, np.ndarray], n: int, period_s: float) -> np.ndarray:
    """Seconds per tick: the time_s column, else tick * period, else row index * period."""
    if "time_s" in columns:
        return np.asarray(columns["time_s"], dtype=float)
    if "tick" in columns:
        return np.asarray(columns["tick"], dtype=float) * period_s
    return np.arange(n) * period_s


def cue_onsets(columns: Mapping[str, np.ndarray], config: MetricsConfig) -> np.ndarray | None:
    """Per tick: the shoulder tactor is on; None without a tactor column."""
    cue = columns.get("tactor_shoulder")
    return None if cue is None else np.asarray(cue, dtype=float) > config.tactor_on_level


def wall_ticks(position: np.ndarray, config: MetricsConfig) -> int:
    """Ticks spent in a wall bin (bin <= lo or >= hi of ``config.wall_bins``)."""
    bins = position_bins(position, config)
    lo, hi = config.wall_bins
    return int(np.count_nonzero((bins <= lo) | (bins >= hi)))


def input_lost_ticks(columns: Mapping[str, np.ndarray]) -> int:
    """Ticks whose input device did not answer (input_ok false); 0 without the column."""
    input_ok = columns.get("input_ok")
    return 0 if input_ok is None else int(np.count_nonzero(~np.asarray(input_ok, dtype=bool)))


def compute_metrics(
    columns: Mapping[str, np.ndarray],
    period_s: float,
    config: MetricsConfig | None = None,
    *,
    subject: str = "",
    session: str = "",
    task: str = "",
    task_index: int | None = None,
    path: str = "",
    seed: object = None,
    preferred_lead_s: float | None = None,
    signal_events: int | None = None,
) -> TrialMetrics:
    """All per-trial measures from trial-table columns (see load.WANTED_COLUMNS).

    ``preferred_lead_s``: the subject's (trial metadata); ``signal_events``: the trial's
    ``feedback_signal`` events in events.jsonl (used when the table has no signal column).
    """
    config = config or MetricsConfig()
    position = np.asarray(columns["shoulder_position"])
    load = np.asarray(columns["shoulder_load_magnitude"], dtype=float)
    n = int(position.size)
    time_s = trial_time(columns, n, period_s)
    contact = known_contact(columns.get("contact"))
    speed = columns.get("shoulder_speed")
    outward = heading_outward(position, speed) if speed is not None and n else None
    touch = ContactMeasures.of(contact, period_s)
    cue_on = cue_onsets(columns, config)
    cues = CueMeasures.of(time_s, contact, cue_on, outward, config)
    at_walls = wall_ticks(position, config)
    visits, summed_bins = bin_profile(position, load, config)
    timing = cue_timing(columns, period_s, preferred_lead_s, signal_events)
    return TrialMetrics(
        subject=subject,
        session=session,
        task=task,
        task_index=task_index,
        path=path,
        n_ticks=n,
        duration_s=n * period_s,
        summed_load=float(load.sum()),
        mean_load=float(load.mean()) if n else NAN,
        peak_load=float(load.max()) if n else NAN,
        time_in_contact_s=touch.time_in_contact_s,
        n_contacts=touch.n_contacts,
        n_cues=cues.n_cues,
        cue_on_s=NAN if cue_on is None else int(np.count_nonzero(cue_on)) * period_s,
        false_alarms=cues.false_alarms,
        lead_times_s=cues.lead_times_s,
        median_lead_time_s=cues.median_lead_time_s,
        cued_contacts=cues.cued_contacts,
        time_at_walls_s=at_walls * period_s,
        time_free_s=(n - at_walls) * period_s,
        input_lost_s=input_lost_ticks(columns) * period_s,
        bin_visits=visits,
        bin_load=summed_bins,
        seed=seed,
        contact_known=touch.known,
        median_cue_lead_s=timing.median_cue_lead_s,
        preferred_lead_s=timing.preferred_lead_s,
        n_feedback_signals=timing.n_feedback_signals,
        lead_error_s=timing.lead_error_s,
        converged_s=timing.converged_s,
        signals_to_converge=timing.signals_to_converge,
    )


def trial_metrics(trial: Trial, config: MetricsConfig | None = None) -> TrialMetrics:
    """compute_metrics for a loaded Trial (and the reach measures of a reach trial)."""
    metrics = _paper_metrics(trial, config)
    if "reach" in trial.meta.raw:
        from xrm_teleop.analysis.reach import reach_measures

        reach = reach_measures(trial.columns, trial.meta.raw, trial.period_s)
        if reach is not None:
            metrics.targets_reached = reach.targets_reached
            metrics.n_switches = reach.n_switches
            metrics.switches_per_target = reach.switches_per_target
            metrics.time_per_target_s = reach.time_per_target_s
            metrics.summed_load = reach.summed_load
            metrics.impact_load = reach.impact_load
            metrics.contact_load = reach.contact_load
    return metrics


def _paper_metrics(trial: Trial, config: MetricsConfig | None) -> TrialMetrics:
    return compute_metrics(
        trial.columns,
        trial.period_s,
        config,
        subject=trial.subject,
        session=trial.session,
        task=trial.task,
        task_index=trial.task_index,
        path=str(trial.path),
        seed=trial.meta.seed,
        preferred_lead_s=_number(trial.meta.raw.get("preferred_lead_s")),
        signal_events=signal_events_by_task(trial.path.parent).get(trial.task),
    )


def _number(value: object) -> float | None:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return None


def _sd_over_subjects(per_subject: np.ndarray) -> np.ndarray:
    """Sample sd per bin over the rows (subjects); zeros for one subject (no spread to show)."""
    if per_subject.shape[0] > 1:
        return per_subject.std(axis=0, ddof=1)
    return np.zeros(per_subject.shape[1])


@dataclass
class BinSummary:
    """Per-bin profiles of one task: per subject (mean over that subject's trials) and aggregate."""

    task: str
    subjects: list[str]
    fraction: np.ndarray  # (n_subjects, n_bins) fraction of visits
    load: np.ndarray  # (n_subjects, n_bins) summed load per bin

    @property
    def mean_fraction(self) -> np.ndarray:
        return self.fraction.mean(axis=0)

    @property
    def sd_fraction(self) -> np.ndarray:
        return _sd_over_subjects(self.fraction)

    @property
    def mean_load(self) -> np.ndarray:
        return self.load.mean(axis=0)

    @property
    def sd_load(self) -> np.ndarray:
        return _sd_over_subjects(self.load)

    def subject_fraction(self, subject: str) -> np.ndarray:
        return self.fraction[self.subjects.index(subject)]

    def subject_load(self, subject: str) -> np.ndarray:
        return self.load[self.subjects.index(subject)]


def bin_summaries(metrics: list[TrialMetrics]) -> dict[str, BinSummary]:
    """BinSummary per task; each subject weighs equally in the aggregate."""
    out: dict[str, BinSummary] = {}
    for task in sorted({m.task for m in metrics}):
        rows = [m for m in metrics if m.task == task]
        subjects = sorted({m.subject for m in rows})
        frac, load = [], []
        for s in subjects:
            mine = [m for m in rows if m.subject == s]
            frac.append(np.mean([m.bin_fraction for m in mine], axis=0))
            load.append(np.mean([m.bin_load for m in mine], axis=0))
        out[task] = BinSummary(task, subjects, np.array(frac), np.array(load))
    return out
