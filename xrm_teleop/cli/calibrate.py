"""``xrm-teleop calibrate``: calibrate a DI-149 thumb joystick (centre, extremes, dead zone).

A person follows the prompts: each step waits for Enter, shows the stick live (volts and
normalised position of both axes), and is repeated with the reason when it fails. With no
hardware, ``xrm-teleop di149-emulator --pattern keys`` in a second terminal is a stick moved
by keys (l/r/u/d, c centre, s slow circle) that can follow the same prompts.

With ``--arm dxl:PORT`` it looks at the real arm instead (``cli/arm_option.py``): ``--check``
prints its registers, otherwise the joints' travel is measured by hand with the torque off.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from xrm_teleop.cli.args import input_file, input_spec, name, number, output_folder, seconds
from xrm_teleop.cli.arm_option import add_arm_arguments, run_arm_calibration
from xrm_teleop.devices.inputs.di149_calibration import (
    HOLD_S,
    STEPS,
    SWEEP_S,
    calibrate,
    calibration_path,
    save_calibration,
)
from xrm_teleop.errors import ConfigError
from xrm_teleop.reading import MAX_TOML_BYTES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``xrm-teleop calibrate``."""
    parser.add_argument(
        "--input",
        type=input_spec("di149:/dev/ttyACM0"),
        help="di149[:PORT] (default: find by vendor id)",
    )
    who = parser.add_mutually_exclusive_group()
    who.add_argument(
        "--subject",
        type=name("subject ID"),
        help="save as subjects/<ID>/calibration-di149.toml",
    )
    who.add_argument(
        "--rig-name",
        metavar="NAME",
        type=name("rig name"),
        help="save as <calibration-dir>/calibration-di149-<NAME>.toml (one per bench)",
    )
    parser.add_argument(
        "--subjects-dir",
        type=output_folder("subjects folder"),
        help="folder of subject folders, with --subject (default subjects)",
    )
    parser.add_argument(
        "--calibration-dir",
        type=output_folder("calibration folder"),
        default=None,
        help="rig calibration folder (default ~/.config/xrm_teleop)",
    )
    parser.add_argument(
        "--rig",
        type=input_file("rig", MAX_TOML_BYTES),
        default=None,
        metavar="FILE",
        help="rig TOML whose [di149] table sets the device facts (the file session --rig takes)",
    )
    parser.add_argument(
        "--seconds",
        type=seconds(60, "a thumb holds a push a few seconds"),
        help=f"how long each rest or held push is sampled, s (default {HOLD_S:g})",
    )
    parser.add_argument(
        "--sweep-seconds",
        type=seconds(120),
        help=f"how long the sweep round the edge lasts, s (default {SWEEP_S:g})",
    )
    parser.add_argument(
        "--min-deadzone",
        type=number(0, 0.95, "of full deflection", "a dead zone of the whole travel stops the arm"),
        help=f"smallest deadzone saved (default {MIN_DEADZONE:g})",
    )
    add_arm_arguments(parser)  # --arm dxl:PORT [--check]: the real arm instead of the stick
    parser.add_argument(
        "--range-seconds",
        type=seconds(600),
        help=f"--arm dxl: time to move the joints, s (default {RANGE_S:g})",
    )


MIN_DEADZONE = 0.08
RANGE_S = 30.0
# options of the stick's calibration, and of the arm's: each refused with the other
STICK_OPTIONS = (
    "input", "subject", "rig_name", "subjects_dir", "calibration_dir", "seconds",
    "sweep_seconds", "min_deadzone",
)  # fmt: skip
ARM_OPTIONS = ("range_seconds",)


def _option(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_options(args: argparse.Namespace, arm: bool) -> None:
    """Refuse an option this calibration would not use (it is never silently ignored)."""
    unused = ARM_OPTIONS if not arm else STICK_OPTIONS
    for dest in unused:
        if getattr(args, dest) is not None:
            what = "the stick's (DI-149) calibration" if arm else "the arm's (--arm dxl:PORT)"
            raise ConfigError(f"{_option(dest)} is an option of {what}: not used here")
    if args.subjects_dir is not None and not args.subject:
        raise ConfigError("--subjects-dir is where --subject's folder is: give --subject too")
    if args.calibration_dir is not None and args.subject:
        raise ConfigError(
            "--calibration-dir holds rig calibrations; --subject saves in the subject's folder"
        )


class TerminalIO:
    """The procedure's prompts on a terminal (a ``di149_calibration.CalibrationIO``).

    ``wait`` prints the step, then refreshes the live readout on one line until the person
    presses Enter. Enter pressed early (before the prompt) is discarded, so a double press
    cannot skip a step. Without a terminal on stdout the live line is not drawn (a log file
    would get ten lines a second); the prompts and results still are.
    """

    def __init__(
        self, stdin: TextIO | None = None, stdout: TextIO | None = None, refresh_s: float = 0.1
    ) -> None:
        self.stdin = stdin or sys.stdin
        self.stdout = stdout or sys.stdout
        self.refresh_s = refresh_s
        self.ansi = self.stdout.isatty()
        self._live_shown = False
        self._pending = b""  # read past the last Enter (several lines piped in at once)

    @property
    def _fd(self) -> int:
        return self.stdin.fileno()

    def wait(self, text: str, readout: Callable[[], str]) -> None:
        self._end_live()
        self._write(f"\n{text}\n")
        self._discard_typed_ahead()
        while b"\n" not in self._pending:
            self.live(f"{readout()}   [Enter when ready]")
            ready, _, _ = select.select([self._fd], [], [], self.refresh_s)
            if ready:
                # os.read, not readline: a buffered reader would hide lines from select
                data = os.read(self._fd, 1024)
                if not data:
                    raise ConfigError(
                        "calibrate: stdin closed before the step started; run it in a terminal "
                        "and press Enter at each step (Ctrl-C stops without saving)"
                    )
                self._pending += data
        self._pending = self._pending.split(b"\n", 1)[1]
        # The terminal echoed the Enter: the cursor is on a fresh line.
        self._live_shown = False

    def live(self, line: str) -> None:
        if self.ansi:
            self._write(f"\r\x1b[K{line}")
            self._live_shown = True

    def say(self, text: str) -> None:
        self._end_live()
        self._write(f"{text}\n")

    def _end_live(self) -> None:
        if self._live_shown:
            self._write("\r\x1b[K")
            self._live_shown = False

    def _write(self, text: str) -> None:
        self.stdout.write(text)
        self.stdout.flush()

    def _discard_typed_ahead(self) -> None:
        with contextlib.suppress(Exception):
            if os.isatty(self._fd):
                import termios

                self._pending = b""
                termios.tcflush(self._fd, termios.TCIFLUSH)


def run(args: argparse.Namespace) -> int:
    """Calibrate the DI-149 stick and save the TOML; 0 on success."""
    from dataclasses import replace

    from xrm_teleop.devices.arm import is_real_arm
    from xrm_teleop.devices.inputs.di149 import Di149Config, Di149Input
    from xrm_teleop.devices.rig import load_rig
    from xrm_teleop.devices.spec import DeviceSpec
    from xrm_teleop.events import EventLog

    arm = is_real_arm(args.arm) or args.check or args.baud
    check_options(args, bool(arm))
    if arm:  # the arm, not the stick
        if args.range_seconds is None:
            args.range_seconds = RANGE_S
        return run_arm_calibration(args, args.rig)
    spec = DeviceSpec.parse(args.input or "di149", "--input")
    target = spec.target
    if spec.kind != "di149":
        raise ConfigError(f"--input {args.input!r}: calibrate supports di149[:PORT] only")
    config = load_rig(args.rig).get("di149", Di149Config())
    if target:
        config = replace(config, port=target)
    path = calibration_path(
        args.subject, args.rig_name, args.subjects_dir or "subjects", args.calibration_dir
    )
    check_calibration_destination(path, args)
    device = Di149Input(config, EventLog())
    print(
        f"Calibrating the DI-149 on {device.port}, to be saved as {path}.\n"
        f"{len(STEPS)} steps: rest, LEFT, RIGHT, UP, DOWN, a sweep round the edge, rest again. "
        "Each starts when you press Enter; Ctrl-C stops without saving.",
        flush=True,
    )
    try:

        def sample() -> tuple[float, float] | None:
            scan = device.latest_scan()
            if scan is None or time.monotonic() - scan.received_s > config.stale_s:
                return None
            return scan.x_v, scan.y_v

        cal = calibrate(
            sample,
            io=TerminalIO(),
            hold_s=HOLD_S if args.seconds is None else args.seconds,
            sweep_s=SWEEP_S if args.sweep_seconds is None else args.sweep_seconds,
            supply_v=config.supply_v,
            min_deadzone=MIN_DEADZONE if args.min_deadzone is None else args.min_deadzone,
        )
    finally:
        device.close()
    cal.subject = args.subject or ""
    cal.rig = args.rig_name or ""
    cal.device_serial = device.info.get("serial", "")
    save_calibration(cal, path)
    print(
        f"\nsaved {path}\n"
        f"  x: rest {cal.x.centre_v:.3f} V, range {cal.x.min_v:.3f}-{cal.x.max_v:.3f} V, "
        f"invert {cal.invert_x}\n"
        f"  y: rest {cal.y.centre_v:.3f} V, range {cal.y.min_v:.3f}-{cal.y.max_v:.3f} V, "
        f"invert {cal.invert_y}\n"
        f"  deadzone {cal.deadzone} (rest wobble {cal.rest_noise}, returns within "
        f"{cal.return_offset})"
    )
    return 0


def check_calibration_destination(path: Path, args: argparse.Namespace) -> None:
    """Before any device opens: the subject's ID as a session checks it (and not a case
    variant of an existing subject), and a folder the file can be written in (not made yet:
    a calibration stopped half-way leaves nothing)."""
    from xrm_teleop.experiment.folders import check_subject_case, check_writable

    if args.subject:
        check_subject_case(Path(args.subjects_dir or "subjects"), args.subject)
    check_writable(path.parent, need_bytes=1 << 20, create=False)
