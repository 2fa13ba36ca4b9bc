"""DI-149 thumb-joystick calibration: rest centre, per-half-axis range, direction, dead zone.

The SparkFun stick rests off mid-scale and its pots stop changing over the last millimetres
of travel (docs/hardware-facts.md, "Thumb joystick"), so each half-axis is normalised on its
own: ``x = (v - centre) / (max - centre)`` above the centre and ``(v - centre) / (centre -
min)`` below, clipped to [-1, 1]. The "push left" / "push up" steps fix the sign so that +x is
the stick pushed left (CCW) and +y the stick pushed away from the operator, whatever the wiring.

The procedure (:func:`calibrate`, :data:`STEPS`) is one a person can follow: rest, LEFT,
RIGHT, UP, DOWN, a slow sweep round the edge, and letting go again. Each step starts when the
person presses Enter, samples for a few seconds with a live readout of both axes (volts and
normalised position), and is checked; a step that fails says why and is asked again.

Saved as TOML per subject (``subjects/<ID>/calibration-di149.toml``) or per rig name
(``~/.config/xrm_teleop/calibration-di149-<RIG_NAME>.toml``, or ``--calibration-dir``); the
di149 input loads it automatically. The procedure works on volts from any source and talks to
the person through a :class:`CalibrationIO`, so this module knows nothing of the driver or
the terminal; ``xrm-teleop calibrate`` (cli/calibrate.py) joins them.
"""

from __future__ import annotations

import math
import os
import shutil
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Protocol

from xrm_teleop.config import check, check_name, load_toml, to_mapping
from xrm_teleop.errors import DataError, DeviceError

FILE_NAME = "calibration-di149.toml"


@dataclass
class AxisCalibration:
    """One stick axis in volts: rest centre and the extremes reached each side of it."""

    centre_v: float = 1.65
    min_v: float = 0.0
    max_v: float = 3.3

    def validate(self) -> None:
        check(self.min_v < self.centre_v, "min_v", "must be below centre_v")
        check(self.max_v > self.centre_v, "max_v", "must be above centre_v")

    def normalise(self, v: float) -> float:
        """Volts -> [-1, 1], each half-axis scaled separately."""
        if v >= self.centre_v:
            r = (v - self.centre_v) / (self.max_v - self.centre_v)
        else:
            r = (v - self.centre_v) / (self.centre_v - self.min_v)
        return -1.0 if r < -1.0 else 1.0 if r > 1.0 else r


@dataclass
class Di149Calibration:
    """A saved calibration; ``deadzone`` None = use the input's configured deadzone."""

    x: AxisCalibration = field(default_factory=AxisCalibration)
    y: AxisCalibration = field(default_factory=AxisCalibration)
    invert_x: bool = False  # True when pushing left lowered the normalised HORZ reading
    invert_y: bool = False
    deadzone: float | None = None
    rest_noise: float = 0.0  # largest normalised rest deviation seen while calibrating
    return_offset: float = 0.0  # normalised distance from the centre the stick came back to
    created: str = ""
    subject: str = ""
    rig: str = ""  # the rig name it was saved under (calibrate --rig-name)
    device_serial: str = ""

    def validate(self) -> None:
        self.x.validate()
        self.y.validate()
        if self.deadzone is not None:
            check(0.0 <= self.deadzone < 1.0, "deadzone", "must be in [0, 1)")

    @classmethod
    def default(cls, supply_v: float = 3.3) -> Di149Calibration:
        """No calibration: centre = supply/2, full sweep 0..supply, no inversion."""
        axis = AxisCalibration(supply_v / 2.0, 0.0, supply_v)
        return cls(x=axis, y=AxisCalibration(supply_v / 2.0, 0.0, supply_v))

    def apply(self, x_v: float, y_v: float) -> tuple[float, float]:
        """Stick volts -> normalised (x, y) with this calibration's direction."""
        x = self.x.normalise(x_v)
        y = self.y.normalise(y_v)
        return (-x if self.invert_x else x), (-y if self.invert_y else y)


# --------------------------------------------------------------------------- files


def config_home() -> Path:
    """~/.config/xrm_teleop (honours XDG_CONFIG_HOME)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "xrm_teleop"


def calibration_path(
    subject: str | None = None,
    rig_name: str | None = None,
    subjects_dir: str | Path | None = None,
    calibration_dir: str | Path | None = None,
) -> Path:
    """Where a calibration for this subject or rig name lives (subject wins). Either name must
    be a safe one (``config.check_name``): ``../../x`` would write outside the folder."""
    if subject:
        return Path(subjects_dir or "subjects") / check_name(subject, "subject ID") / FILE_NAME
    if rig_name:
        check_name(rig_name, "rig name")
    base = Path(calibration_dir) if calibration_dir else config_home()
    return base / (f"calibration-di149-{rig_name}.toml" if rig_name else FILE_NAME)


def find_calibration(
    subject: str | None = None,
    rig_name: str | None = None,
    subjects_dir: str | Path | None = None,
    calibration_dir: str | Path | None = None,
) -> Path | None:
    """The first existing calibration file: the subject's, then the rig's, then the default."""
    candidates = []
    if subject:
        candidates.append(calibration_path(subject, None, subjects_dir, calibration_dir))
    if rig_name:
        candidates.append(calibration_path(None, rig_name, subjects_dir, calibration_dir))
    candidates.append(calibration_path(None, None, subjects_dir, calibration_dir))
    return next((p for p in candidates if p.is_file()), None)


def load_calibration(path: str | Path) -> Di149Calibration:
    """Read a calibration TOML (ConfigError naming the file and field if invalid)."""
    return load_toml(Di149Calibration, path)


def save_calibration(calibration: Di149Calibration, path: str | Path) -> Path:
    """Write ``calibration`` as TOML, creating the folder; atomically (a kill mid-write leaves
    the old file or the new one). An earlier calibration there is kept beside it as
    ``<name>.<its UTC time>.toml``: a subject's sessions may have used it."""
    import tomli_w

    from xrm_teleop.durable import atomic_write

    path = Path(path)
    blob = tomli_w.dumps(to_mapping(calibration)).encode("utf-8")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(path.stat().st_mtime))
            kept = path.with_name(f"{path.stem}.{stamp}{path.suffix}")
            if not kept.exists():
                shutil.copy2(path, kept)
        atomic_write(path, blob)
    except OSError as exc:
        raise DataError(f"cannot write calibration {path}: {exc.strerror or exc}") from None
    return path


# --------------------------------------------------------------------------- procedure

HOLD_S = 3.0  # each held pose: enough scans to average, short enough for a thumb to hold
SWEEP_S = 6.0  # two or three slow laps round the gate
SETTLE_S = 0.5  # after Enter: the hand leaves the keyboard and the stick settles
POLL_S = 0.01  # the DI-149 streams 100 scans/s
READOUT_S = 0.1  # live line refresh while sampling
MAX_ATTEMPTS = 5  # per step; then the run stops with the last reason (wiring, not the person)

# Acceptance rules, as fractions (why each is what it is):
FRESH_FRACTION = 0.5  # a step needs fresh samples at half the polls at least: a stalling stream
REST_SPREAD = 0.05  # of supply_v: a released stick wobbles a few mV; more means it was touched
REST_OFF_CENTRE = 0.3  # of supply_v: a rest further than this from mid-scale is a held stick
MIN_TRAVEL = 0.5  # of the half-axis (rest to rail): a full push gets far past half-way
MAX_CROSS = 0.5  # of the other half-axis: more is a diagonal push, not a straight one
HOLD_STILL = 0.1  # of the push's travel: samples this close to the held value count as held
HOLD_FRACTION = 0.8  # of the step's samples must be held: the pose was kept, not touched once
SWEEP_REACH = 0.8  # of each held push: the sweep went round the edge, not through the middle
MAX_RETURN = 0.25  # normalised: a stick that comes back further than this was not let go of
RETURN_MARGIN = 1.5  # the dead zone covers this multiple of the measured return-to-centre error
NOISE_MARGIN = 3.0  # ... and this multiple of the rest wobble
MAX_DEADZONE = 0.3


class CalibrationIO(Protocol):
    """How the procedure talks to the person (cli/calibrate.py: ``TerminalIO``)."""

    def wait(self, text: str, readout: Callable[[], str]) -> None:
        """Show ``text`` and return when the person is ready (presses Enter); meanwhile keep
        showing ``readout()``, the live line of the stick's position."""
        ...

    def live(self, line: str) -> None:
        """Replace the live readout line (called about every READOUT_S while sampling)."""
        ...

    def say(self, text: str) -> None:
        """A line of its own: a step's result, or why it is being repeated."""
        ...


@dataclass(frozen=True, slots=True)
class Step:
    """One step of the procedure: what the person is asked to do, and which axis it pushes."""

    key: str  # rest, left, right, up, down, sweep, release
    label: str  # how messages name it
    instruction: str  # what to do; {s} is the step's sampling time
    axis: int | None = None  # 0 = x (HORZ), 1 = y (VERT) for a held push
    opposite: str = ""  # the push on the same axis, the other way


# Rest, then the four directions one by one: each half-axis's end of travel is measured where
# the person is asked to hold it, and left/up give the direction (+x = left, +y = up) whatever
# the wiring. The sweep finds ends the straight pushes missed; the final release measures how
# far the spring brings the stick back, which is what the dead zone has to cover.
STEPS: tuple[Step, ...] = (
    Step(
        "rest",
        "rest",
        "Let go of the stick completely, then press Enter and keep your hands off it for {s:g} s.",
    ),
    Step(
        "left",
        "LEFT",
        "Push the stick fully LEFT and hold it there; press Enter and keep it there for {s:g} s.",
        0,
        "right",
    ),
    Step(
        "right",
        "RIGHT",
        "Push the stick fully RIGHT and hold it there; press Enter and keep it there for {s:g} s.",
        0,
        "left",
    ),
    Step(
        "up",
        "UP",
        "Push the stick fully UP (away from you) and hold it there; press Enter and keep it "
        "there for {s:g} s.",
        1,
        "down",
    ),
    Step(
        "down",
        "DOWN",
        "Push the stick fully DOWN (towards you) and hold it there; press Enter and keep it "
        "there for {s:g} s.",
        1,
        "up",
    ),
    Step(
        "sweep",
        "sweep",
        "Press Enter, then move the stick slowly round the edge of its range, pressing it "
        "outwards, for {s:g} s.",
    ),
    Step(
        "release",
        "release",
        "Let go of the stick again, then press Enter and keep your hands off it for {s:g} s.",
    ),
)
AXIS_NAMES = ("HORZ", "VERT")


class StepFailed(Exception):
    """A step's samples were not what it asked for; the message says why and what to do."""


@dataclass
class _Push:
    median_v: float
    travel_v: float  # signed: median minus the rest centre


class _Procedure:
    """The steps of :func:`calibrate`, with the calibration refined as each step passes."""

    def __init__(
        self,
        sample: Callable[[], tuple[float, float] | None],
        io: CalibrationIO,
        *,
        hold_s: float,
        sweep_s: float,
        settle_s: float,
        supply_v: float,
        max_attempts: int,
        sleep: Callable[[float], None],
        clock: Callable[[], float],
        poll_s: float,
    ) -> None:
        self.sample = sample
        self.io = io
        self.hold_s = hold_s
        self.sweep_s = sweep_s
        self.settle_s = settle_s
        self.supply_v = supply_v
        self.max_attempts = max_attempts
        self.sleep = sleep
        self.clock = clock
        self.poll_s = poll_s
        # Provisional until the last step: the live readout normalises with what is known.
        self.cal = Di149Calibration.default(supply_v)
        self.rest: list[tuple[float, float]] = []
        self.pushes: dict[str, _Push] = {}
        self.return_offset = 0.0

    # -- running

    def run(self) -> Di149Calibration:
        for number, step in enumerate(STEPS, 1):
            self._run_step(number, step)
        return self.cal

    def _run_step(self, number: int, step: Step) -> None:
        seconds = self.sweep_s if step.key == "sweep" else self.hold_s
        text = f"Step {number}/{len(STEPS)}: {step.instruction.format(s=seconds)}"
        for attempt in range(1, self.max_attempts + 1):
            self.io.wait(text, lambda: self.readout(self.sample()))
            samples, polls = self._collect(step, seconds)
            try:
                result = self._accept(step, samples, polls, seconds)
            except StepFailed as exc:
                if attempt == self.max_attempts:
                    raise DeviceError(
                        f"calibration stopped: step {number} ({step.label}) failed "
                        f"{attempt} times, last because {exc}. Nothing was saved."
                    ) from None
                self.io.say(f"  Not accepted: {exc}. Step {number} again.")
                continue
            self.io.say(f"  ok: {result}")
            return

    def _collect(self, step: Step, seconds: float) -> tuple[list[tuple[float, float]], int]:
        start = self.clock()
        while (left := start + self.settle_s - self.clock()) > 0:
            self.io.live(self.readout(self.sample(), f"starting in {left:.1f} s"))
            self.sleep(min(READOUT_S, left))
        out: list[tuple[float, float]] = []
        polls = 0
        end = self.clock() + seconds
        next_live = 0.0
        while (now := self.clock()) < end:
            s = self.sample()
            polls += 1
            if s is not None:
                out.append(s)
            if now >= next_live:
                next_live = now + READOUT_S
                self.io.live(self.readout(s, self._progress(step, out, end - now)))
            self.sleep(self.poll_s)
        return out, polls

    # -- the live line

    def readout(self, s: tuple[float, float] | None, extra: str = "") -> str:
        """``HORZ 1.652 V x +0.00   VERT 1.701 V y -0.01``, normalised with what is known."""
        tail = f"   {extra}" if extra else ""
        if s is None:
            return "no fresh sample from the DI-149 (is it streaming? is the cable in?)" + tail
        x, y = self.cal.apply(*s)
        return f"HORZ {s[0]:5.3f} V  x {x:+.2f}   VERT {s[1]:5.3f} V  y {y:+.2f}{tail}"

    def _progress(self, step: Step, samples: list[tuple[float, float]], left_s: float) -> str:
        if step.key != "sweep":
            return f"{'hold' if step.axis is not None else 'hands off'} {left_s:.1f} s"
        reach = self._reach(samples)
        parts = " ".join(f"{k.upper()} {v:.0%}" for k, v in reach.items())
        return f"reached {parts}   {left_s:.1f} s"

    # -- acceptance

    def _accept(
        self, step: Step, samples: list[tuple[float, float]], polls: int, seconds: float
    ) -> str:
        if len(samples) < 3 or len(samples) < FRESH_FRACTION * polls:
            raise StepFailed(
                f"the DI-149 sent fresh samples for only {len(samples)} of {polls} polls in "
                f"{seconds:g} s (check the cable; `xrm-teleop devices` lists the unit)"
            )
        if step.key in ("rest", "release"):
            return self._accept_rest(step, samples)
        if step.key == "sweep":
            return self._accept_sweep(samples, seconds)
        return self._accept_push(step, samples, seconds)

    def _accept_rest(self, step: Step, samples: list[tuple[float, float]]) -> str:
        spread = [max(v[a] for v in samples) - min(v[a] for v in samples) for a in (0, 1)]
        worst = max((0, 1), key=lambda a: spread[a])
        if spread[worst] > REST_SPREAD * self.supply_v:
            raise StepFailed(
                f"the stick moved while it should rest ({AXIS_NAMES[worst]} varied by "
                f"{spread[worst]:.2f} V); let go of it completely and keep the desk still"
            )
        centre = [statistics.fmean(v[a] for v in samples) for a in (0, 1)]
        if step.key == "release":
            x, y = self.cal.apply(*centre)
            offset = math.hypot(x, y)
            if offset > MAX_RETURN:
                raise StepFailed(
                    f"the stick came back to x {x:+.2f}, y {y:+.2f} instead of 0; let go of it "
                    "completely (a stick whose spring does not bring it back needs replacing)"
                )
            self.return_offset = offset
            return f"the stick comes back to within {offset:.1%} of its travel from the centre"
        for a in (0, 1):
            if abs(centre[a] - self.supply_v / 2) > REST_OFF_CENTRE * self.supply_v:
                raise StepFailed(
                    f"{AXIS_NAMES[a]} rests at {centre[a]:.2f} V, far from mid-scale "
                    f"({self.supply_v / 2:.2f} V); let go of the stick (if it really rests "
                    "there, check the joystick's supply and [di149] supply_v)"
                )
        self.rest = samples
        self.cal.x = AxisCalibration(centre[0], 0.0, self.supply_v)
        self.cal.y = AxisCalibration(centre[1], 0.0, self.supply_v)
        return (
            f"rest HORZ {centre[0]:.3f} V, VERT {centre[1]:.3f} V "
            f"(wobble {1000 * max(spread):.0f} mV)"
        )

    def _axis(self, a: int) -> AxisCalibration:
        return self.cal.x if a == 0 else self.cal.y

    def _half_range(self, a: int, travel_v: float) -> float:
        """Rest to the rail on the side ``travel_v`` points to (the most a push can move)."""
        centre = self._axis(a).centre_v
        return self.supply_v - centre if travel_v >= 0 else centre

    def _expected_side(self, step: Step, a: int, travel_v: float) -> float:
        """The travel's sign, or for a push that hardly moved, the side opposite its pair's."""
        pair = self.pushes.get(step.opposite)
        if pair is not None and abs(travel_v) < MIN_TRAVEL * self._half_range(a, travel_v):
            return -pair.travel_v
        return travel_v

    def _accept_push(self, step: Step, samples: list[tuple[float, float]], seconds: float) -> str:
        a = step.axis
        assert a is not None
        b = 1 - a
        main, other = AXIS_NAMES[a], AXIS_NAMES[b]
        values = [v[a] for v in samples]
        median_v = statistics.median(values)
        travel = median_v - self._axis(a).centre_v
        cross = statistics.median(v[b] for v in samples) - self._axis(b).centre_v
        half = self._half_range(a, self._expected_side(step, a, travel))
        cross_half = self._half_range(b, cross)
        if abs(travel) < MIN_TRAVEL * half:
            if abs(cross) >= MIN_TRAVEL * cross_half:
                raise StepFailed(
                    f"pushing {step.label} moved {other} instead of {main}; push it "
                    f"{step.label} (if you did, the channels are swapped: exchange x_channel "
                    "and y_channel in the rig file's [di149] table)"
                )
            raise StepFailed(
                f"the stick was not pushed fully {step.label}: {main} moved {abs(travel):.2f} V "
                f"of about {half:.2f} V; push it to the end of its travel and hold it there (a "
                f"readout that never nears 0 V or {self.supply_v:g} V means a wrong "
                "counts_full_scale: docs/di149-first-contact.md, step 5)"
            )
        if abs(cross) > MAX_CROSS * cross_half:
            raise StepFailed(
                f"the stick was pushed diagonally ({other} moved {abs(cross):.2f} V too); push "
                f"it straight {step.label}"
            )
        held = sum(abs(v - median_v) <= HOLD_STILL * abs(travel) for v in values) / len(values)
        if held < HOLD_FRACTION:
            raise StepFailed(
                f"the stick was not held still at {step.label}: it was there for only "
                f"{held:.0%} of the {seconds:g} s; hold it at the end of its travel until the "
                "step ends"
            )
        pair = self.pushes.get(step.opposite)
        if pair is not None and (pair.travel_v > 0) == (travel > 0):
            raise StepFailed(
                f"{step.label} moved {main} the same way as {step.opposite.upper()} did; push it "
                f"{step.label}"
            )
        self.pushes[step.key] = _Push(median_v, travel)
        axis = self._axis(a)
        if travel > 0:
            axis.max_v = max(values)
        else:
            axis.min_v = min(values)
        if step.key == "left":
            self.cal.invert_x = travel < 0  # pushing left lowered HORZ: this wiring is inverted
        elif step.key == "up":
            self.cal.invert_y = travel < 0
        way = "rises" if travel > 0 else "falls"
        return f"{step.label}: {main} {way} to {median_v:.3f} V"

    def _reach(self, samples: list[tuple[float, float]]) -> dict[str, float]:
        """How far the samples got towards each held push, as a fraction of its travel."""
        reach = {}
        for key, push in self.pushes.items():
            a = next(s.axis for s in STEPS if s.key == key)
            assert a is not None
            centre = self._axis(a).centre_v
            best = max(((v[a] - centre) / push.travel_v for v in samples), default=0.0)
            reach[key] = max(0.0, best)
        return reach

    def _accept_sweep(self, samples: list[tuple[float, float]], seconds: float) -> str:
        reach = self._reach(samples)
        short = [k.upper() for k, v in reach.items() if v < SWEEP_REACH]
        if short:
            got = ", ".join(f"{k.upper()} {v:.0%}" for k, v in reach.items())
            raise StepFailed(
                f"the sweep did not reach the edge towards {' and '.join(short)} (reached {got} "
                f"of the held pushes); move the stick slowly round the whole edge, pressing it "
                f"outwards, for the whole {seconds:g} s"
            )
        for a in (0, 1):
            axis = self._axis(a)
            axis.min_v = min(axis.min_v, *(v[a] for v in samples))
            axis.max_v = max(axis.max_v, *(v[a] for v in samples))
        x, y = self.cal.x, self.cal.y
        return (
            f"range HORZ {x.min_v:.3f}-{x.max_v:.3f} V, VERT {y.min_v:.3f}-{y.max_v:.3f} V"
        )


def calibrate(
    sample: Callable[[], tuple[float, float] | None],
    *,
    io: CalibrationIO,
    hold_s: float = HOLD_S,
    sweep_s: float = SWEEP_S,
    settle_s: float = SETTLE_S,
    supply_v: float = 3.3,
    min_deadzone: float = 0.08,
    max_attempts: int = MAX_ATTEMPTS,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    poll_s: float = POLL_S,
) -> Di149Calibration:
    """Walk a person through :data:`STEPS` and return the calibration.

    ``sample()`` returns the newest (x_v, y_v) in volts (HORZ, VERT), or None when nothing
    fresh arrived. Each step starts when ``io.wait`` returns (the person pressed Enter), waits
    ``settle_s``, then samples for ``hold_s`` (``sweep_s`` for the sweep) with a live readout.
    A step whose samples are not what it asked for is explained (``io.say``) and repeated; after
    ``max_attempts`` failures of one step, DeviceError with the reason.
    """
    if hold_s <= 0 or sweep_s <= 0 or settle_s < 0:
        raise ValueError("hold_s and sweep_s must be > 0, settle_s >= 0")
    run = _Procedure(
        sample,
        io,
        hold_s=hold_s,
        sweep_s=sweep_s,
        settle_s=settle_s,
        supply_v=supply_v,
        max_attempts=max_attempts,
        sleep=sleep,
        clock=clock,
        poll_s=poll_s,
    )
    cal = run.run()
    noise = max(math.hypot(*cal.apply(*v)) for v in run.rest)
    cal.rest_noise = round(noise, 4)
    cal.return_offset = round(run.return_offset, 4)
    # The dead zone keeps a released stick at zero: it covers the rest wobble and where the
    # spring brings the stick back, never less than min_deadzone, never more than MAX_DEADZONE.
    wanted = max(min_deadzone, NOISE_MARGIN * noise, RETURN_MARGIN * run.return_offset)
    cal.deadzone = round(min(MAX_DEADZONE, wanted), 4)
    cal.created = datetime.now(UTC).isoformat(timespec="seconds")
    cal.validate()
    return cal
