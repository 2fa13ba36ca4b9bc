"""Check a device against its stage interface, the way Gymnasium's env checker checks an env.

``check_input(source)``, ``check_arm(arm)`` and ``check_renderer(renderer)`` drive an opened
device through the interfaces of ``sim/stages.py`` (``InputSource``, ``ArmStage``,
``TactorRenderer``) and raise ``ContractError`` naming the device, the call and the rule it
broke, e.g. ``GamepadInput.read(0.05) returned x=1.5: x must be in [-1, 1]``. The test suite
runs them over every device it can open headless (the simulated subject, the simulated arm
and the real-arm driver on the bus emulator included), so a new device is held to the same
rules by the same code. They check what any device must do; what a device physically did (a
tactor really off) is for the device's own tests.

``FirstTickCheck`` is the passive checker (Gymnasium's ``PassiveEnvChecker`` is the model):
a session runs it on the first tick of every task, with the same rules, so a real device
reading out of range stops the pilot at tick 0 with the rule it broke, not a study later.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Iterable
from typing import Any, NoReturn

from xrm_teleop.errors import DeviceError
from xrm_teleop.paper import TASK_TRAINING
from xrm_teleop.signals import (
    CW_BIT,
    JOINTS,
    MAGNITUDE_MASK,
    Cue,
    JointCommand,
    Prediction,
    ServoReadings,
    StickSample,
)
from xrm_teleop.sim.stages import ArmStage, InputSource, TactorRenderer

# A cue stream with the values a policy can send by mistake (NaN, above 1, below 0); the last
# one is an ordinary cue, so a device test can check it arrived before closing.
CONTRACT_CUES: tuple[Cue, ...] = tuple(
    Cue((x, 1.0 - x if x == x else 0.0, 0.0, x))
    for x in (0.0, 0.5, 1.0, 0.25, float("nan"), 2.0, -1.0, 0.7)
)
LAST_CUE = CONTRACT_CUES[-1]
_MISSING = object()


class ContractError(AssertionError):
    """A device breaks its stage interface; the message says where and which rule."""


def _fail(message: str) -> NoReturn:
    raise ContractError(message)


def _methods(obj: Any, protocol: str, calls: dict[str, tuple[Any, ...]]) -> None:
    """Each method exists and accepts the arguments the loop will pass it."""
    name = type(obj).__name__
    for method, args in calls.items():
        fn = getattr(obj, method, None)
        if fn is None or not callable(fn):
            _fail(f"{name} has no {method}() method, which {protocol} requires")
        try:
            inspect.signature(fn).bind(*args)
        except TypeError as exc:
            _fail(f"{name}.{method}{args!r} would not bind ({exc}); see {protocol}")
        except ValueError:
            pass  # a builtin without a signature: the calls below will tell


def _call(obj: Any, method: str, *args: Any) -> Any:
    try:
        return getattr(obj, method)(*args)
    except Exception as exc:
        call = f"{type(obj).__name__}.{method}({', '.join(map(repr, args))})"
        raise ContractError(
            f"{call} raised {exc!r}: it must not raise (report a lost device instead)"
        ) from exc


def _check_sample(where: str, s: Any) -> None:
    if not isinstance(s, StickSample):
        _fail(f"{where} returned {type(s).__name__}, not a StickSample")
    if not isinstance(s.ok, bool):
        _fail(f"{where} returned ok={s.ok!r}: ok must be a bool")
    for axis in ("x", "y"):
        v = getattr(s, axis)
        if not isinstance(v, float) or not math.isfinite(v) or not -1.0 <= v <= 1.0:
            _fail(f"{where} returned {axis}={v!r}: {axis} must be a float in [-1, 1]")
    if not isinstance(s.buttons, int) or s.buttons < 0:
        _fail(f"{where} returned buttons={s.buttons!r}: buttons must be an int bit mask >= 0")
    if not isinstance(s.detail, str):
        _fail(f"{where} returned detail={s.detail!r}: detail must be a str")
    if not s.ok and (s.x, s.y) != (0.0, 0.0):
        _fail(f"{where} returned ok=False with x={s.x}, y={s.y}: a lost sample is x = y = 0")
    if not s.ok and not s.detail:
        _fail(f"{where} returned ok=False without a detail saying why")


# Register ranges of what a servo reports (docs/ax12.md): 10-bit positions, 11-bit speed and
# load (bit 10 = CW), one-byte voltage and temperature.
POSITION_MAX = MAGNITUDE_MASK
SIGNED_MAX = MAGNITUDE_MASK | CW_BIT
BYTE_MAX = 0xFF
_READING_RANGES: tuple[tuple[str, int], ...] = (
    ("position", POSITION_MAX),
    ("speed", SIGNED_MAX),
    ("load", SIGNED_MAX),
    ("voltage", BYTE_MAX),
    ("temperature", BYTE_MAX),
    ("goal", POSITION_MAX),
)


def _check_readings(where: str, r: Any) -> None:
    """The ``ServoReadings`` rules: one value per joint, each in its register's range."""
    if not isinstance(r, ServoReadings):
        _fail(f"{where} returned {type(r).__name__}, not a ServoReadings")
    n = len(JOINTS)
    for name, high in _READING_RANGES:
        values = getattr(r, name)
        if not isinstance(values, tuple) or len(values) != n:
            _fail(f"{where} returned {name}={values!r}: one int per joint ({n})")
        for joint, v in zip(JOINTS, values):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= high:
                _fail(f"{where} returned {joint} {name} {v!r}: must be an int in [0, {high}]")
    if not isinstance(r.moving, tuple) or len(r.moving) != n:
        _fail(f"{where} returned moving={r.moving!r}: one bool per joint ({n})")
    if not all(isinstance(m, bool) for m in r.moving):
        _fail(f"{where} returned moving={r.moving!r}: each must be a bool")
    if r.contact is not None and not isinstance(r.contact, bool):
        _fail(f"{where} returned contact={r.contact!r}: a bool, or None when unknown")
    torque = r.torque_nm
    if not isinstance(torque, tuple) or len(torque) != n:
        _fail(f"{where} returned torque_nm={torque!r}: one float per joint ({n})")
    if not all(isinstance(t, float) and not math.isinf(t) for t in torque):
        _fail(f"{where} returned torque_nm={torque!r}: floats, NaN when not measured")


def _check_pose(where: str, q: Any) -> None:
    n = len(JOINTS)
    if not isinstance(q, tuple) or len(q) != n:
        _fail(f"{where}: q={q!r} must be a tuple of {n} joint angles (rad)")
    if not all(isinstance(v, float) and math.isfinite(v) for v in q):
        _fail(f"{where}: q={q!r} must hold finite floats (rad)")


def _check_prediction(where: str, pred: Any) -> None:
    if not isinstance(pred, Prediction):
        _fail(f"{where} returned {type(pred).__name__}, not a Prediction")
    values = (pred.value, pred.cumulant, *pred.per_joint)
    if not all(isinstance(v, float) and math.isfinite(v) for v in values):
        _fail(f"{where} returned value={pred.value!r}, per_joint={pred.per_joint!r}: finite")


def _check_cue(where: str, cue: Any) -> None:
    if not isinstance(cue, Cue) or len(cue.intensity) != len(JOINTS):
        _fail(f"{where} returned {cue!r}: a Cue with one intensity per tactor")
    if not all(isinstance(v, float) and 0.0 <= v <= 1.0 for v in cue.intensity):
        _fail(f"{where} returned intensities {cue.intensity!r}: each in [0, 1]")


def check_input(
    source: Any, times: Iterable[float] = (0.0, 0.05, 0.1), task: str | None = None
) -> None:
    """Raise ContractError unless ``source`` (opened) keeps the InputSource contract.

    With ``task``, begins it first as a session does (a simulated subject reads nothing
    before; a blind task needs no arm view). Reads once per time in ``times``, then closes it
    twice (``close`` is idempotent) and reads once more: a closed input still answers, with
    ok=False or a sample.
    """
    name = type(source).__name__
    _methods(
        source,
        "InputSource",
        {"read": (0.0,), "begin_task": (TASK_TRAINING, "", None), "close": ()},
    )
    if not isinstance(getattr(source, "applies_deadzone", None), bool):
        _fail(f"{name}.applies_deadzone must be True or False (InputDefaults declares it)")
    skin = getattr(source, "felt_tactors", _MISSING)
    if skin is _MISSING:
        _fail(f"{name} has no felt_tactors (None unless the operator is a model)")
    if skin is not None and not isinstance(skin, TactorRenderer):
        _fail(f"{name}.felt_tactors is {type(skin).__name__}, not a TactorRenderer or None")
    if not isinstance(source, InputSource):
        _fail(f"{name} is not an InputSource")
    if task is not None:
        _call(source, "begin_task", task, "", None)
    last = 0.0
    for t in times:
        last = t
        _check_sample(f"{name}.read({t!r})", _call(source, "read", t))
    _call(source, "close")
    _call(source, "close")
    _check_sample(f"{name}.read({last!r}) after close()", _call(source, "read", last))


# Commands an arm must take: both ways, a joint switch, rest, and a speed beyond any servo's
# (the arm clamps it; the loop never sends NaN: the controller zeroes a lost stick).
ARM_COMMANDS: tuple[JointCommand, ...] = (
    JointCommand(0, 0.5),
    JointCommand(0, -0.5),
    JointCommand(1, 0.3, switched=True),
    JointCommand(1, 0.0),
    JointCommand(0, 1.0e3, switched=True),
    JointCommand(0, 0.0),
)


def check_arm(arm: Any, commands: Iterable[JointCommand] = ARM_COMMANDS, *, close: bool = True):
    """Raise ContractError unless ``arm`` (opened) keeps the ArmStage contract.

    Checks ``period_s`` and ``q``, then ``reset_pose``, ``begin_task`` and one ``step`` per
    command, each reading in its registers' ranges; with ``close``, closes it twice
    (idempotent). The simulated XRM and the real-arm driver on the bus emulator both pass.
    """
    name = type(arm).__name__
    calls = {"reset_pose": (), "begin_task": (0,), "step": (JointCommand(0, 0.0),), "close": ()}
    _methods(arm, "ArmStage", calls)
    if not isinstance(arm, ArmStage):
        _fail(f"{name} is not an ArmStage")
    period = getattr(arm, "period_s", None)
    if not isinstance(period, float) or not math.isfinite(period) or period <= 0:
        _fail(f"{name}.period_s={period!r}: the control period, a float > 0 (s)")
    _call(arm, "reset_pose")
    _check_pose(f"{name}.reset_pose()", arm.q)
    _call(arm, "begin_task", 1)
    for command in commands:
        where = f"{name}.step({command!r})"
        _check_readings(where, _call(arm, "step", command))
        _check_pose(where, arm.q)
    if close:
        _call(arm, "close")
        _call(arm, "close")


def tick_problem(
    sample: StickSample, readings: ServoReadings, pred: Prediction, cue: Cue
) -> str | None:
    """What is wrong with one tick's records (the contract's rules), or None."""
    try:
        _check_sample("the input", sample)
        _check_readings("the arm", readings)
        _check_prediction("the learner", pred)
        _check_cue("the policy", cue)
    except ContractError as exc:
        return str(exc)
    return None


class FirstTickCheck:
    """The passive checker: ``on_tick`` for ``run_trial`` that checks tick 0 of a trial.

    A DeviceError on the first tick whose records break the contract (``tick_problem``): the
    trial stops there, its tick kept, naming the device and the rule. Later ticks pass
    untouched (the check costs nothing then).
    """

    def __init__(self, what: str = "") -> None:
        self.what = what  # e.g. the task, for the message

    def __call__(self, k: int, result: Any) -> None:
        if k != 0:
            return
        problem = tick_problem(result.sample, result.readings, result.pred, result.cue)
        if problem is not None:
            where = f" of {self.what}" if self.what else ""
            raise DeviceError(
                f"the first tick{where} breaks the stage contract: {problem}. The trial "
                "stopped with that tick kept; fix or replace the device before running on"
            )


def check_renderer(
    renderer: Any,
    cues: Iterable[Cue] = CONTRACT_CUES,
    *,
    close: bool = True,
    max_render_s: float = 0.5,
) -> None:
    """Raise ContractError unless ``renderer`` (opened) keeps the TactorRenderer contract.

    Renders ``cues`` (by default a stream with NaN and out-of-range values, ending in
    ``LAST_CUE``); none may raise, return a value or take longer than ``max_render_s`` (ten
    50 ms ticks: a renderer that waits on I/O). With ``close`` it then closes the renderer;
    without, the caller checks the device and closes it.
    """
    name = type(renderer).__name__
    _methods(renderer, "TactorRenderer", {"render": (Cue(),), "close": ()})
    if not isinstance(renderer, TactorRenderer):
        _fail(f"{name} is not a TactorRenderer")
    for cue in cues:
        t0 = time.perf_counter()
        result = _call(renderer, "render", cue)
        took = time.perf_counter() - t0
        if result is not None:
            _fail(f"{name}.render({cue!r}) returned {result!r}; it returns nothing")
        if took > max_render_s:
            _fail(
                f"{name}.render({cue!r}) took {took:.2f} s: render must not block the tick "
                f"(limit {max_render_s:g} s)"
            )
    if close:
        _call(renderer, "close")


__all__ = [
    "ARM_COMMANDS",
    "CONTRACT_CUES",
    "LAST_CUE",
    "ContractError",
    "FirstTickCheck",
    "check_arm",
    "check_input",
    "check_renderer",
    "tick_problem",
]
