"""Check a device against its stage interface, the way Gymnasium's env checker checks an env.

``check_input(source)`` and ``check_renderer(renderer)`` drive an opened device through the
interfaces of ``sim/stages.py`` (``InputSource``, ``TactorRenderer``) and raise
``ContractError`` naming the device, the call and the rule it broke, e.g.
``GamepadInput.read(0.05) returned x=1.5: x must be in [-1, 1]``. The test suite runs both
over every device it can open headless, so a new device is held to the same rules by the
same code. They check what any device must do; what a device physically did (a tactor
really off) is for the device's own tests.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Iterable
from typing import Any, NoReturn

from xrm_teleop.paper import TASK_TRAINING
from xrm_teleop.signals import Cue, StickSample
from xrm_teleop.sim.stages import InputSource, TactorRenderer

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


def check_input(source: Any, times: Iterable[float] = (0.0, 0.05, 0.1)) -> None:
    """Raise ContractError unless ``source`` (opened) keeps the InputSource contract.

    Reads once per time in ``times``, then closes it twice (``close`` is idempotent) and
    reads once more: a closed input still answers, with ok=False or a sample.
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
    last = 0.0
    for t in times:
        last = t
        _check_sample(f"{name}.read({t!r})", _call(source, "read", t))
    _call(source, "close")
    _call(source, "close")
    _check_sample(f"{name}.read({last!r}) after close()", _call(source, "read", last))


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
    "CONTRACT_CUES",
    "LAST_CUE",
    "ContractError",
    "check_input",
    "check_renderer",
]
