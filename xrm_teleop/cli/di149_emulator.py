"""``xrm-teleop di149-emulator``: serve an emulated DI-149 on a pty or TCP port.

``--pattern keys`` makes this terminal the stick: single keys hold it LEFT/RIGHT/UP/DOWN (l r
u d), centre it (c), send it slowly round its edge (s) or press its button (b), with a status
line saying what it is doing. Run ``xrm-teleop calibrate --input di149:<the printed port>`` in
another terminal and follow its prompts here.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import time

from xrm_teleop.cli.args import positive, seconds
from xrm_teleop.cli.serving import add_serving_arguments, start_serving
from xrm_teleop.devices.emulators.di149 import (
    KEY_HELP,
    Di149Emulator,
    KeyStick,
    StickModel,
    circle_signal,
)
from xrm_teleop.devices.emulators.serve import Server
from xrm_teleop.devices.terminal_keys import ARROWS, TerminalKeys, terminal_keys
from xrm_teleop.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``xrm-teleop di149-emulator``."""
    add_serving_arguments(parser)
    parser.add_argument(
        "--pattern",
        choices=("circle", "rest", "keys"),
        default="circle",
        help="stick movement: circle, rest, or keys (this terminal moves it: l r u d c s b q)",
    )
    parser.add_argument(
        "--period", type=seconds(600), help="circle period, s (default 4; --pattern circle, keys)"
    )
    parser.add_argument(
        "--supply",
        type=positive("volts", 10, "inside the DI-149's +-10 V input range"),
        default=3.3,
        help="joystick supply, V",
    )


def run(args: argparse.Namespace) -> int:
    """Run an emulated DI-149 until Ctrl-C (or q with --pattern keys)."""
    stick: KeyStick | None = None
    if args.period is not None and args.pattern == "rest":
        raise ConfigError("--period is the circle's: the stick does not move with --pattern rest")
    period = 4.0 if args.period is None else args.period
    if args.pattern == "keys":
        if not _stdin_is_a_terminal():
            raise ConfigError(
                "--pattern keys reads single keys from this terminal, but stdin is not one: "
                "run it in a terminal, or use --pattern circle or rest"
            )
        s = args.supply
        model = StickModel(
            supply_v=s,
            rest_x_v=0.491 * s,
            rest_y_v=0.518 * s,
            low_v=0.025 * s,
            high_v=0.975 * s,
            circle_period_s=period,
        )
        stick = KeyStick(model)
        signal = stick.signal
    elif args.pattern == "circle":
        signal = circle_signal(period, args.supply)
    else:
        signal = None
    emu = Di149Emulator(signal=signal)
    for ch in (0, 1):
        emu.set_volts(ch, args.supply / 2)
    with Server(emu, name="di149-emulator") as server:
        url = start_serving(server, args)
        print(f"DI-149 emulator running: use --input di149:{url}   (Ctrl-C to stop)",
              flush=True)
        try:
            if stick is not None:
                _drive_by_keys(stick)
            else:
                while True:
                    time.sleep(0.5)
        except KeyboardInterrupt:
            pass
    return 0


def _stdin_is_a_terminal() -> bool:
    try:
        return os.isatty(sys.stdin.fileno())
    except (OSError, ValueError):  # closed, or replaced by an object without a descriptor
        return False


def _drive_by_keys(stick: KeyStick, keys: TerminalKeys | None = None) -> None:
    """Read single keys (``terminal_keys``: cbreak, so no Enter needed and Ctrl-C still
    works) until q."""
    keys = keys or terminal_keys()
    note = ""
    try:
        with keys:
            print(KEY_HELP, flush=True)
            while True:
                sys.stdout.write(f"\r\x1b[K{stick.status()}{note}")
                sys.stdout.flush()
                select.select([keys.fd], [], [], 0.1)  # a key, or time to redraw the status
                for name, _ in keys.take_stick():
                    if name in ARROWS:  # not this stick's keys; space and tab pass unnoticed
                        note = f"   (unknown key {name})"
                for ch in keys.take_chars():
                    if ch in "qQ":
                        return
                    known = stick.press(ch)
                    if not ch.isspace():
                        note = "" if known else f"   (unknown key {ch!r})"
    finally:
        sys.stdout.write("\n")
        sys.stdout.flush()
