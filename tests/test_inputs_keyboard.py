"""Keyboard input: pygame window mode (posted key events) and terminal mode (a pty)."""

from __future__ import annotations

import math
import os

import pygame
import pytest

from xrm_teleop.devices.inputs import open_input
from xrm_teleop.devices.terminal_keys import TerminalKeys, split_keys
from xrm_teleop.errors import ConfigError, DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.signals import BUTTON_MARK, BUTTON_SWITCH


def key(kind: int, k: int) -> None:
    pygame.event.post(pygame.event.Event(kind, key=k, mod=0, unicode="", scancode=0))


@pytest.fixture
def window():
    inp = open_input("keyboard:window", EventLog(), allow_hidden_window=True)
    pygame.event.clear()
    yield inp
    inp.close()
    pygame.event.clear()


def test_window_arrows_drive_the_stick_at_the_keyboard_speed(window):
    speed = window.config.speed
    key(pygame.KEYDOWN, pygame.K_LEFT)
    s = window.read(0.0)
    assert (s.x, s.y, s.ok) == (speed, 0.0, True)
    key(pygame.KEYDOWN, pygame.K_UP)
    assert (window.read(0.05).x, window.read(0.1).y) == (speed, 1.0)
    key(pygame.KEYUP, pygame.K_LEFT)
    key(pygame.KEYUP, pygame.K_UP)
    key(pygame.KEYDOWN, pygame.K_RIGHT)
    key(pygame.KEYDOWN, pygame.K_DOWN)
    s = window.read(0.5)
    assert (s.x, s.y) == (-speed, -1.0)
    key(pygame.KEYUP, pygame.K_RIGHT)
    key(pygame.KEYUP, pygame.K_DOWN)
    s = window.read(0.6)  # held past its tap: stops when let go
    assert (s.x, s.y) == (0.0, 0.0)


def test_window_a_press_shorter_than_a_tap_is_still_a_whole_nudge(window):
    key(pygame.KEYDOWN, pygame.K_LEFT)
    key(pygame.KEYUP, pygame.K_LEFT)
    xs = [window.read(k * 0.05).x for k in range(5)]
    assert xs == [window.config.speed] * 2 + [0.0] * 3  # tap_s 0.1 s = 2 ticks


def test_window_tap_between_reads_still_switches_once(window):
    key(pygame.KEYDOWN, pygame.K_SPACE)
    key(pygame.KEYUP, pygame.K_SPACE)
    assert window.read(0.0).buttons == BUTTON_SWITCH
    assert window.read(0.05).buttons == 0
    key(pygame.KEYDOWN, pygame.K_TAB)
    key(pygame.KEYDOWN, pygame.K_m)
    assert window.read(0.1).buttons == BUTTON_SWITCH | BUTTON_MARK


def test_window_focus_loss_releases_keys(window):
    key(pygame.KEYDOWN, pygame.K_LEFT)
    assert window.read(0.0).x == window.config.speed
    pygame.event.post(pygame.event.Event(pygame.WINDOWFOCUSLOST))
    assert window.read(0.05).x == 0.0


def test_window_closed_is_a_lost_device(window):
    events = window.events
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    s = window.read(0.0)
    assert (s.ok, s.x) == (False, 0.0)
    assert [e.kind for e in events.events] == ["device_lost"]


def test_split_keys_sorts_stick_keys_from_console_keys_across_split_sequences():
    stick, chars, rest = split_keys(b"\x1b[D p\x1b")
    assert stick == ["left", "switch"]
    assert chars == "p"
    assert rest == b"\x1b"
    stick, chars, rest = split_keys(rest + b"[Am\x1bOB\tq\r\x1b[15~a")
    assert stick == ["up", "down", "switch"]
    assert chars == "mq\ra"  # F5's whole sequence is dropped: not a key of ours
    assert rest == b""


def test_window_mode_is_refused_without_a_display():
    with pytest.raises(DeviceError, match="keyboard:window needs a display"):
        open_input("keyboard:window", EventLog())


def test_the_default_keyboard_is_the_terminal(tmp_path):
    with open(tmp_path / "f", "w") as f, pytest.raises(DeviceError, match="interactive terminal"):
        open_input("keyboard", EventLog(), fd=f.fileno())


def test_one_reader_feeds_the_stick_and_the_console():
    master, slave = os.openpty()
    clock = Clock()
    keys = TerminalKeys(slave, clock)
    try:
        inp = open_input("keyboard", EventLog(), fd=slave, clock=clock)
        inp._keys = keys  # the console's reader and the input's are one object
        keys.__enter__()
        os.write(master, b"p\x1b[Dq")
        assert keys.take_chars() == "pq"  # the console polled first: nothing is lost
        assert inp.read(0.0).x == inp.config.speed  # and the stick still got its arrow
        os.write(master, b"\x1b")  # a lone Esc waits a moment in case a sequence follows
        assert keys.take_chars() == ""
        clock.t += 0.1
        assert keys.take_chars() == "\x1b"
        inp.close()
        keys.__exit__()
    finally:
        os.close(master)
        os.close(slave)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def terminal():
    master, slave = os.openpty()
    clock = Clock()
    inp = open_input("keyboard:terminal", EventLog(), fd=slave, clock=clock)
    yield inp, master, clock
    inp.close()
    os.close(master)
    os.close(slave)


LEFT_KEY = b"\x1b[D"


def drive(inp, clock, master, presses: dict[int, int], ticks: int, tick_wall_s: float = 0.05):
    """Run ``ticks`` reads 50 ms of loop time apart, ``tick_wall_s`` of wall time apart, typing
    ``presses[k]`` left arrows just before read k; the stick x of every read."""
    xs = []
    for k in range(ticks):
        if presses.get(k):
            os.write(master, LEFT_KEY * presses[k])
        xs.append(inp.read(k * 0.05).x)
        clock.t += tick_wall_s
    return xs


def test_terminal_a_tap_is_a_nudge_of_tap_s_in_loop_time(terminal):
    inp, master, clock = terminal
    speed = inp.config.speed
    # typed 0.5 s apart: three separate taps, each exactly two ticks (tap_s 0.1 s) of motion
    xs = drive(inp, clock, master, {0: 1, 10: 1, 20: 1}, 30)
    assert xs == ([speed] * 2 + [0.0] * 8) * 3


def test_terminal_a_late_loop_catching_up_does_not_stretch_a_tap(terminal):
    inp, master, clock = terminal
    # a catch-up burst: 10 ticks run inside 1 ms of wall time; the tap still moves 2 ticks
    xs = drive(inp, clock, master, {0: 1}, 10, tick_wall_s=0.0001)
    assert xs == [inp.config.speed] * 2 + [0.0] * 8


def test_terminal_a_tap_read_late_adds_its_whole_nudge(terminal):
    inp, master, clock = terminal
    os.write(master, LEFT_KEY)
    xs = [inp.read(0.0).x]
    clock.t += 0.3  # the loop stalled; meanwhile a second tap came
    os.write(master, LEFT_KEY)
    xs += [inp.read(0.05 * k).x for k in range(1, 6)]
    assert xs == [inp.config.speed] * 4 + [0.0] * 2  # two nudges of two ticks, end to end


def test_terminal_key_repeat_moves_continuously_then_releases(terminal):
    inp, master, clock = terminal
    speed, hold = inp.config.speed, inp.config.repeat_hold_s
    os.write(master, LEFT_KEY)  # pressed: a nudge
    assert [inp.read(0.0).x, inp.read(0.05).x, inp.read(0.1).x] == [speed, speed, 0.0]
    clock.t += 0.5  # the terminal's auto-repeat delay
    for k in range(20):  # then it repeats every 40-60 ms
        os.write(master, LEFT_KEY)
        assert inp.read(0.6 + 0.05 * k).x == speed
        released = clock.t  # when the last repeat was read
        clock.t += 0.04 if k % 5 else 0.06
    clock.t = released + hold * 0.9
    assert inp.read(2.0).x == speed  # the repeats may just be late
    clock.t = released + hold * 1.1
    assert inp.read(2.05).x == 0.0  # they stopped: the key was let go


def test_terminal_newest_arrow_wins_and_space_switches(terminal):
    inp, master, clock = terminal
    os.write(master, b"\x1b[C")
    assert inp.read(0.0).x == -inp.config.speed
    os.write(master, b"\x1b[A")  # a new arrow: the terminal stops repeating the old one
    s = inp.read(0.05)
    assert (s.x, s.y) == (0.0, 1.0)
    clock.t += 1.0
    assert inp.read(1.0).y == 0.0
    os.write(master, b" ")
    assert inp.read(1.05).buttons == BUTTON_SWITCH
    assert inp.read(1.1).buttons == 0


def test_the_speed_and_tap_are_settings_and_shown_with_the_keys():
    from xrm_teleop.devices.inputs.keyboard import KeyboardConfig, key_help

    config = KeyboardConfig(speed=0.25, tap_s=0.2)
    assert key_help(config, 1.0) == (
        "arrows ←/→ move the active joint: tap = nudge 0.05 rad, hold = 0.25 rad/s "
        "([keyboard] speed = 0.25) · space or tab switch joint"
    )
    for bad in ({"speed": 0.0}, {"speed": 1.5}, {"speed": math.nan}, {"tap_s": 0.0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            KeyboardConfig(**bad).validate()


def test_terminal_needs_a_tty(tmp_path):
    with open(tmp_path / "f", "w") as f, pytest.raises(DeviceError, match="terminal"):
        open_input("keyboard:terminal", EventLog(), fd=f.fileno())


def test_bad_keyboard_mode():
    with pytest.raises(ConfigError, match="keyboard:window"):
        open_input("keyboard:joystick", EventLog())
