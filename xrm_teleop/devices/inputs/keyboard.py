"""The keyboard as a stick: arrows move it, space/tab switch joints.

Left arrow = x +1 (the stick pushed left, CCW), right = x -1, up = y +1, down = y -1.
Two modes:

- ``terminal`` (default): keys typed in the terminal the session runs in, over ssh or tmux,
  no display needed. The terminal is read once for everyone (``devices/terminal_keys.py``):
  arrows, space and tab drive the stick, every other key (p, a, m, q, Enter) reaches the
  experimenter console. A terminal reports presses and auto-repeats, never releases, so a
  key counts as held for ``repeat_hold_s`` (~150 ms) after its last repeat, and for
  ``first_hold_s`` after the first press (covering the usual ~0.5 s before auto-repeat
  starts). Only one arrow is held at a time (terminals repeat only the last key).
- ``window``: a small pygame window that must have focus; KEYDOWN/KEYUP track which keys are
  held, so several can be held at once, and m marks an event. It needs a real display: without
  one SDL would open an invisible "offscreen" window whose keys nobody can press, so it is
  refused. Focus loss releases every key, so a stuck key cannot keep the arm moving.

A key pressed and released between two reads still shows in the next read.
"""

from __future__ import annotations

import contextlib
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
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.signals import BUTTON_MARK, BUTTON_SWITCH, StickSample
from xrm_teleop.sim.stages import InputDefaults

MARK = "mark"
# SDL's fallbacks when there is no display: a window there is invisible and gets no keys.
HIDDEN_DRIVERS = ("offscreen", "dummy")


@dataclass
class KeyboardConfig:
    """Keyboard input settings."""

    mode: Literal["terminal", "window"] = "terminal"
    window_size: tuple[int, int] = (360, 80)
    repeat_hold_s: float = 0.15
    first_hold_s: float = 0.55

    def validate(self) -> None:
        check(all(n > 0 for n in self.window_size), "window_size", "must be positive")
        check(self.repeat_hold_s > 0, "repeat_hold_s", "must be > 0")
        check(self.first_hold_s >= self.repeat_hold_s, "first_hold_s", "must be >= repeat_hold_s")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


def _sample(held: set[str], now_s: float) -> StickSample:
    x = (1.0 if LEFT in held else 0.0) - (1.0 if RIGHT in held else 0.0)
    y = (1.0 if UP in held else 0.0) - (1.0 if DOWN in held else 0.0)
    buttons = (BUTTON_SWITCH if SWITCH in held else 0) | (BUTTON_MARK if MARK in held else 0)
    return StickSample(x, y, buttons, now_s, True, "")


class KeyboardWindowInput(InputDefaults):
    """Keyboard through a small pygame window (KEYDOWN/KEYUP)."""

    applies_deadzone: bool = False  # keys give exactly -1, 0 or +1: nothing to remove

    def __init__(
        self, config: KeyboardConfig, events: EventLog, allow_hidden_window: bool = False
    ) -> None:
        config.validate()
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
        }
        self._types = [pygame.KEYDOWN, pygame.KEYUP, pygame.QUIT, pygame.WINDOWFOCUSLOST]
        self._held: set[str] = set()
        self._tapped: set[str] = set()  # pressed since the last read (released or not)
        self._keys: dict[int, str] = {}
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
                    self._tapped.add(name)
                elif ev.type == pg.KEYUP and ev.key in self._keymap:
                    self._keys.pop(ev.key, None)
                    self._held = set(self._keys.values())
                elif ev.type == pg.WINDOWFOCUSLOST:
                    self._keys.clear()
                    self._held.clear()
                elif ev.type == pg.QUIT:
                    self.events.emit("device_lost", "keyboard window closed", device="keyboard")
                    self._closed = True
                    return lost_sample(now_s, "keyboard window closed")
            pg.event.clear(eventtype=[pg.MOUSEMOTION, pg.TEXTINPUT, pg.TEXTEDITING])
        except pg.error as exc:
            return lost_sample(now_s, f"keyboard: {exc}")
        sample = _sample(self._held | self._tapped, now_s)
        self._tapped.clear()
        return sample

    def close(self) -> None:
        self._closed = True


class KeyboardTerminalInput(InputDefaults):
    """Keyboard read from the terminal through the shared key reader (see the module doc)."""

    applies_deadzone: bool = False  # keys give exactly -1, 0 or +1: nothing to remove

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
        self._first: dict[str, float] = {}  # first press time while held
        self._last: dict[str, float] = {}  # last press/repeat time
        self._tapped: set[str] = set()
        self._closed = False

    def _press(self, key: str, now: float) -> None:
        if key in ARROWS:
            for other in ARROWS:
                if other != key:  # the terminal repeats only the newest key
                    self._first.pop(other, None)
                    self._last.pop(other, None)
        if key not in self._last or not self._is_held(key, now):
            self._first[key] = now
        self._last[key] = now
        self._tapped.add(key)

    def _is_held(self, key: str, now: float) -> bool:
        last = self._last.get(key)
        if last is None:
            return False
        repeated = last > self._first.get(key, last)
        hold = self.config.repeat_hold_s if repeated else self.config.first_hold_s
        return now - last <= hold

    def read(self, now_s: float) -> StickSample:
        """Keys held (per the repeat rule) or pressed since the last read."""
        if self._closed:
            return lost_sample(now_s, "keyboard closed")
        try:
            for key, pressed_s in self._keys.take_stick():
                self._press(key, pressed_s)
        except OSError as exc:
            return lost_sample(now_s, f"keyboard: {exc}")
        now = self._clock()
        held = {k for k in list(self._last) if self._is_held(k, now)}
        for k in list(self._last):
            if k not in held:
                self._last.pop(k, None)
                self._first.pop(k, None)
        sample = _sample(held | self._tapped, now_s)
        self._tapped.clear()
        return sample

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
