"""Gamepad rumble tactors: ``Joystick.rumble(low, high, duration_ms)``.

A pad has two motors, so the four tactors fold onto them: by default shoulder/elbow drive the
low-frequency (heavy) motor and wrist/hand the high-frequency one, each motor taking the max
of its tactors. Each rumble call lasts ``duration_ms`` and replaces the previous effect, so we
re-send before it expires (every ``refresh_ms``) and whenever the strengths change; all-off
calls ``stop_rumble()``. Many pads (and many Linux set-ups) cannot rumble: pygame then
returns False and we warn once (docs/hardware-facts.md, "pygame"). The renderer rumbles one
given pad, or the live pad of the gamepad input (``source``), which owns the real joystick.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from xrm_teleop import stops
from xrm_teleop.config import check, check_limits
from xrm_teleop.devices.inputs.gamepad import Joystick
from xrm_teleop.errors import DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.signals import TACTORS, Cue

N = len(TACTORS)
Motor = Literal["low", "high", "both", "off"]


@dataclass
class RumbleConfig:
    """Tactor -> motor mapping and timing."""

    motors: tuple[Motor, Motor, Motor, Motor] = ("low", "low", "high", "high")
    duration_ms: int = 250  # length of each rumble effect
    refresh_ms: int = 100  # re-send this often while on (must be < duration_ms)
    gain: float = 1.0

    def validate(self) -> None:
        check(len(self.motors) == N, "motors", f"needs {N} entries, one per tactor {TACTORS}")
        check(self.duration_ms > 0, "duration_ms", "must be > 0")
        check(
            0 < self.refresh_ms < self.duration_ms,
            "refresh_ms",
            "must be > 0 and < duration_ms so the effect never lapses",
        )
        check(0.0 < self.gain <= 1.0, "gain", "must be in (0, 1]")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


class PadSource(Protocol):
    """Whatever owns the live pad (a ``GamepadInput``): ``joystick`` is None while unplugged."""

    @property
    def joystick(self) -> Joystick | None: ...


class RumbleRenderer:
    """Renders the cue on a gamepad's two rumble motors.

    Give it either ``pad``, one joystick (pygame's, or a stand-in with ``rumble`` and
    ``stop_rumble``), or ``source``, the gamepad input the operator holds: the pad is then
    looked up on every render, so rumble follows a replugged pad.
    """

    def __init__(
        self,
        pad: Joystick | None = None,
        events: EventLog | None = None,
        config: RumbleConfig | None = None,
        *,
        source: PadSource | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if (pad is None) == (source is None):
            raise ValueError("RumbleRenderer: give either pad= or source=, not both or neither")
        self.config = config or RumbleConfig()
        self.config.validate()
        if pad is not None:
            for method in ("rumble", "stop_rumble"):
                if not callable(getattr(pad, method, None)):
                    raise DeviceError(
                        f"rumble: {pad!r} has no {method}(); pass a pygame Joystick "
                        "(pygame 2.0.1 or later)"
                    )
        self._pad = pad
        self._source = source
        self._events = events
        self._clock = clock
        self._sent: tuple[float, float] = (0.0, 0.0)
        self._sent_s = -1e9
        self._warned = False
        self._last_pad: Any = None
        self.supported: bool | None = None  # unknown until the first rumble() call
        self._stop_action = stops.register("rumble: off", self._still)

    @property
    def joystick(self) -> Joystick | None:
        """The pad to rumble now (None while a shared gamepad is unplugged)."""
        return self._source.joystick if self._source is not None else self._pad

    def motor_levels(self, cue: Cue) -> tuple[float, float]:
        """(low, high) strengths 0-1 for ``cue``."""
        low = high = 0.0
        for motor, x in zip(self.config.motors, cue.intensity):
            level = min(1.0, max(0.0, float(x))) if x == x else 0.0
            if motor in ("low", "both"):
                low = max(low, level)
            if motor in ("high", "both"):
                high = max(high, level)
        return low * self.config.gain, high * self.config.gain

    def render(self, cue: Cue) -> None:
        levels = self.motor_levels(cue)
        now = self._clock()
        pad = self.joystick
        if pad is None:
            self._sent = (0.0, 0.0)  # resend once the pad is back
            return
        if pad is not self._last_pad:
            self._last_pad, self._sent = pad, (0.0, 0.0)
        if levels == (0.0, 0.0):
            if self._sent != (0.0, 0.0):
                pad.stop_rumble()
                self._sent = levels
            return
        due = (now - self._sent_s) * 1000.0 >= self.config.refresh_ms
        if levels != self._sent or due:
            ok = pad.rumble(levels[0], levels[1], self.config.duration_ms)
            self._sent, self._sent_s = levels, now
            if ok is False:
                self.supported = False
                self._warn_unsupported()
            elif self.supported is None:
                self.supported = True

    def _warn_unsupported(self) -> None:
        if self._warned or self._events is None:
            return
        self._warned = True
        name = "gamepad"
        pad = self.joystick
        with contextlib.suppress(Exception):
            name = pad.get_name() if pad is not None else name
        self._events.emit(
            "warning",
            f"rumble: {name!r} does not rumble (SDL reports no support); its tactor cues are "
            "not felt. Try another pad, or SDL_JOYSTICK_HIDAPI=0 on Linux.",
            device="rumble",
        )

    def _still(self) -> None:
        """The motors off (also the stop registry's action)."""
        with contextlib.suppress(Exception):
            if self.joystick is not None:
                self.joystick.stop_rumble()

    def close(self) -> None:
        self._still()
        self._sent = (0.0, 0.0)
        self._stop_action.cancel()


def open_first_joystick() -> Joystick:
    """The first pygame joystick, initialised; DeviceError naming the fix if there is none."""
    import os

    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    with native_output_to_log("SDL"):
        pygame.joystick.init()
    if pygame.joystick.get_count() == 0:
        raise DeviceError(
            "rumble: no gamepad found. Plug one in (check with `xrm-teleop devices`), or "
            "leave 'rumble' out of --tactors."
        )
    joystick = pygame.joystick.Joystick(0)
    joystick.init()
    return joystick
