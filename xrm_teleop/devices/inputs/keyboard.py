"""The keyboard as a stick: arrows move it, space/tab switch joints.

Left arrow = x +``speed`` (the stick pushed left, CCW), right = x -``speed``, up = y +1,
down = y -1. An arrow gives the same motion in both modes:

- a **tap** nudges the active joint: the stick is at ``speed`` for ``tap_s`` of the loop's
  time (2 ticks by default: about 10 raw position units of the shoulder), however late the
  loop runs, so N taps are N equal nudges;
- a **held** key moves the joint continuously at ``speed`` x the controller's full speed
  (0.5 rad/s by default) for as long as it is held, judged on wall time.

``speed`` (``[keyboard] speed`` in a rig file) is shown with the keys on the console. The keys
give exact values, so the keyboard counts as applying its own dead zone: the controller's is
off and ``speed`` is exactly the fraction of full speed.

Two modes:

- ``terminal`` (default): keys typed in the terminal the session runs in, over ssh or tmux,
  no display needed. The terminal is read once for everyone (``devices/terminal_keys.py``):
  arrows, space and tab drive the stick, every other key (p, a, m, q, Enter) reaches the
  experimenter console. A terminal reports presses and auto-repeats, never releases: a press
  within ``repeat_hold_s`` of the previous one is the terminal repeating a held key, and the key
  counts as held until ``repeat_hold_s`` after its last repeat. A press after a longer gap is a
  tap. Holding a key therefore gives a nudge, a pause while the terminal waits to start
  repeating (typically 0.25-0.6 s), then continuous motion, and stops ``repeat_hold_s`` after
  the key is let go. Only one arrow is held at a time (terminals repeat only the last key).
- ``window``: a small pygame window that must have focus; KEYDOWN/KEYUP track which keys are
  held, so several can be held at once, and m marks an event. It needs a real display: without
  one SDL would open an invisible "offscreen" window whose keys nobody can press, so it is
  refused. Focus loss releases every key, so a stuck key cannot keep the arm moving.

A key pressed and released between two reads still gives its nudge (or its switch).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

from xrm_teleop.config import check, check_limits
from xrm_teleop.devices.inputs import config_option, lost_sample
from xrm_teleop.devices.terminal_keys import (
    ARROWS,
    DOWN,
    LEFT,
    RIGHT,
    SWITCH,
    UP,
    TerminalKeys,
    terminal_keys,
)
from xrm_teleop.errors import ConfigError, DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.feedback_signals import CONSOLE_KEYS, SIGNAL_BUTTONS
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.signals import BUTTON_MARK, BUTTON_SWITCH, StickSample
from xrm_teleop.sim.stages import InputDefaults

MARK = "mark"
# SDL's fallbacks when there is no display: a window there is invisible and gets no keys.
HIDDEN_DRIVERS = ("offscreen", "dummy")


@dataclass
class KeyboardConfig:
    """Keyboard input settings (``[keyboard]`` in a rig file)."""

    mode: Literal["terminal", "window"] = "terminal"
    window_size: tuple[int, int] = (360, 80)
    # the stick deflection an arrow gives, a fraction of full stick: a held arrow moves the
    # joint at speed x controller.max_speed_rad_s (1.0 rad/s by default)
    speed: float = 0.5
    tap_s: float = 0.1  # one tap moves the joint for this long, in loop time (s)
    # terminal mode: presses closer than this are the terminal's auto-repeat of a held key, and
    # a held key counts as let go this long after its last repeat (s)
    repeat_hold_s: float = 0.12

    def validate(self) -> None:
        check(all(n > 0 for n in self.window_size), "window_size", "must be positive")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


def key_help(config: KeyboardConfig, max_speed_rad_s: float) -> str:
    """The arrows' line for the console: what a tap and a hold do, and where the speed is set."""
    rate = config.speed * max_speed_rad_s
    return (
        f"arrows ←/→ move the active joint: tap = nudge {rate * config.tap_s:.2f} rad, "
        f"hold = {rate:.2f} rad/s ([keyboard] speed = {config.speed:g}) · "
        "space or tab switch joint"
    )


class _Motion:
    """Which arrows move the stick: nudges run in loop time; held keys are the caller's."""

    def __init__(self, config: KeyboardConfig) -> None:
        self.config = config
        self._until: dict[str, float] = {}  # loop time each arrow's nudges run to

    def nudge(self, key: str, now_s: float) -> None:
        """One tap: ``tap_s`` more motion, after whatever nudge of this key is still running."""
        self._until[key] = max(self._until.get(key, -math.inf), now_s) + self.config.tap_s

    def forget(self, key: str) -> None:
        self._until.pop(key, None)

    def moving(self, now_s: float) -> set[str]:
        # the slack makes tap_s / period ticks exact whatever the float rounding
        return {k for k, until in self._until.items() if now_s < until - 1e-9}

    def sample(self, moving: set[str], buttons: int, now_s: float) -> StickSample:
        speed = self.config.speed
        x = (speed if LEFT in moving else 0.0) - (speed if RIGHT in moving else 0.0)
        y = (1.0 if UP in moving else 0.0) - (1.0 if DOWN in moving else 0.0)
        return StickSample(x, y, buttons, now_s, True, "")


class KeyboardWindowInput(InputDefaults):
    """Keyboard through a small pygame window (KEYDOWN/KEYUP)."""

    # the keys give exact values: nothing for the controller's dead zone to remove, and
    # ``speed`` stays the exact fraction of full speed
    applies_deadzone: bool = True

    def __init__(
        self, config: KeyboardConfig, events: EventLog, allow_hidden_window: bool = False
    ) -> None:
        config.validate()
        self.config = config
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self._pg = pygame
        try:
            with native_output_to_log("SDL"):
                pygame.display.init()
            driver = pygame.display.get_driver()
            if driver in HIDDEN_DRIVERS and not allow_hidden_window:
                pygame.display.quit()
                raise DeviceError(
                    f"keyboard:window needs a display, and there is none here (SDL would open "
                    f"an invisible {driver!r} window); use --input keyboard (keys in this "
                    "terminal) or run on a desktop with DISPLAY set"
                )
            self._surface = pygame.display.set_mode(config.window_size)
        except pygame.error as exc:
            raise DeviceError(
                f"keyboard: cannot open a window ({exc}); run from a desktop session or use "
                "--input keyboard (keys in this terminal)"
            ) from None
        pygame.display.set_caption("xrm-teleop: arrows move, space/tab switch joint, m mark")
        self._keymap = {
            pygame.K_LEFT: LEFT,
            pygame.K_RIGHT: RIGHT,
            pygame.K_UP: UP,
            pygame.K_DOWN: DOWN,
            pygame.K_SPACE: SWITCH,
            pygame.K_TAB: SWITCH,
            pygame.K_m: MARK,
            # the feedback signals, on the console's keys (feedback_signals.CONSOLE_KEYS)
            **{pygame.key.key_code(key): signal for key, signal in CONSOLE_KEYS.items()},
        }
        self._types = [pygame.KEYDOWN, pygame.KEYUP, pygame.QUIT, pygame.WINDOWFOCUSLOST]
        self._held: set[str] = set()
        self._tapped: set[str] = set()  # switch/mark pressed since the last read
        self._keys: dict[int, str] = {}
        self._motion = _Motion(config)
        self._closed = False
        self.events = events
        self._draw()

    def _draw(self) -> None:
        with contextlib.suppress(Exception):
            self._surface.fill((30, 30, 30))
            self._pg.display.flip()

    def read(self, now_s: float) -> StickSample:
        """Held (or tapped since the last read) keys as a stick sample."""
        if self._closed:
            return lost_sample(now_s, "keyboard window closed")
        pg = self._pg
        try:
            for ev in pg.event.get(eventtype=self._types):
                if ev.type == pg.KEYDOWN and ev.key in self._keymap:
                    name = self._keymap[ev.key]
                    self._keys[ev.key] = name
                    self._held.add(name)
                    if name in ARROWS:
                        self._motion.nudge(name, now_s)  # a press shorter than a tap still nudges
                    else:
                        self._tapped.add(name)
                elif ev.type == pg.KEYUP and ev.key in self._keymap:
                    self._keys.pop(ev.key, None)
                    self._held = set(self._keys.values())
                elif ev.type == pg.WINDOWFOCUSLOST:
                    self._keys.clear()
                    self._held.clear()
                    for key in ARROWS:
                        self._motion.forget(key)
                elif ev.type == pg.QUIT:
                    self.events.emit("device_lost", "keyboard window closed", device="keyboard")
                    self._closed = True
                    return lost_sample(now_s, "keyboard window closed")
            pg.event.clear(eventtype=[pg.MOUSEMOTION, pg.TEXTINPUT, pg.TEXTEDITING])
        except pg.error as exc:
            return lost_sample(now_s, f"keyboard: {exc}")
        pressed = self._held | self._tapped
        buttons = BUTTON_SWITCH if SWITCH in pressed else 0
        buttons |= BUTTON_MARK if MARK in pressed else 0
        for name in pressed:
            buttons |= SIGNAL_BUTTONS.get(name, 0)  # the window's e / l / y / n
        self._tapped.clear()
        moving = (self._held & set(ARROWS)) | self._motion.moving(now_s)
        return self._motion.sample(moving, buttons, now_s)

    def key_help(self, max_speed_rad_s: float) -> str:
        return key_help(self.config, max_speed_rad_s)

    def close(self) -> None:
        self._closed = True


class KeyboardTerminalInput(InputDefaults):
    """Keyboard read from the terminal through the shared key reader (see the module doc)."""

    applies_deadzone: bool = True  # as the window's: exact values, ``speed`` exact

    def __init__(
        self,
        config: KeyboardConfig,
        events: EventLog,
        keys: TerminalKeys | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        config.validate()
        self.config = config
        self.events = events
        self._keys = keys if keys is not None else terminal_keys()
        self._clock = clock
        if not self._keys.enabled:
            raise DeviceError(
                "keyboard needs an interactive terminal on stdin; run the session in a terminal "
                "(ssh and tmux are fine), or use --input keyboard:window on a desktop"
            )
        self._keys.__enter__()
        self._last: dict[str, float] = {}  # wall time of each arrow's last press or repeat
        self._repeating: set[str] = set()  # arrows the terminal is auto-repeating (held)
        self._motion = _Motion(config)
        self._switch = False
        self._closed = False

    def _press(self, key: str, pressed_s: float, now_s: float) -> None:
        if key == SWITCH:
            self._switch = True
            return
        for other in ARROWS:
            if other != key:  # the terminal repeats only the newest key
                self._last.pop(other, None)
                self._repeating.discard(other)
                self._motion.forget(other)
        last = self._last.get(key)
        if last is not None and pressed_s - last <= self.config.repeat_hold_s:
            self._repeating.add(key)  # the terminal repeating a held key
        else:
            self._repeating.discard(key)
            self._motion.nudge(key, now_s)  # a tap (or the first press of a hold)
        self._last[key] = pressed_s

    def read(self, now_s: float) -> StickSample:
        """Arrows held (on wall time) or nudging (on loop time); switch if pressed since."""
        if self._closed:
            return lost_sample(now_s, "keyboard closed")
        try:
            for key, pressed_s in self._keys.take_stick():
                self._press(key, pressed_s, now_s)
        except OSError as exc:
            return lost_sample(now_s, f"keyboard: {exc}")
        wall = self._clock()
        for key in list(self._repeating):
            if wall - self._last[key] > self.config.repeat_hold_s:
                self._repeating.discard(key)  # the repeats stopped: let go
        buttons = BUTTON_SWITCH if self._switch else 0
        self._switch = False
        return self._motion.sample(self._repeating | self._motion.moving(now_s), buttons, now_s)

    def key_help(self, max_speed_rad_s: float) -> str:
        return key_help(self.config, max_speed_rad_s)

    def close(self) -> None:
        """Give the terminal back (restored when the console lets go too)."""
        if self._closed:
            return
        self._closed = True
        self._keys.__exit__(None, None, None)


def open_keyboard(
    target: str | None, events: EventLog, **options: Any
) -> KeyboardWindowInput | KeyboardTerminalInput:
    """Factory for ``INPUTS["keyboard"]``: target ``terminal`` (default) or ``window``.

    Options: ``keyboard`` (a KeyboardConfig or its ``[keyboard]`` TOML table); for tests,
    ``fd`` and ``clock`` (a pty instead of stdin) and ``allow_hidden_window`` (posted events
    through SDL's dummy driver). The target overrides ``mode``. Other options are ignored.
    """
    config = config_option(options, "keyboard", KeyboardConfig)
    if target:
        if target not in ("window", "terminal"):
            raise ConfigError(
                f"--input keyboard:{target}: use keyboard:window or keyboard:terminal"
            )
        config = replace(config, mode=target)  # type: ignore[arg-type]
    if config.mode == "terminal":
        clock = options.pop("clock", time.monotonic)
        fd = options.pop("fd", None)
        keys = TerminalKeys(fd, clock) if fd is not None else None
        return KeyboardTerminalInput(config, events, keys=keys, clock=clock)
    return KeyboardWindowInput(config, events, bool(options.pop("allow_hidden_window", False)))
