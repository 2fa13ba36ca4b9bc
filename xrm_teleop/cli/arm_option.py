"""``--arm sim|dxl:PORT``, ``--baud``, ``--check``: the arm options of session, sweep, calibrate."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from xrm_teleop.cli.args import arm_spec, whole
from xrm_teleop.devices.arm.config import SDK_BAUD_RATES as BAUD_RATES
from xrm_teleop.errors import ConfigError


def baud(value: str) -> int:
    """A bus rate both an AX servo and dynamixel-sdk can use."""
    rate = whole(min(BAUD_RATES), max(BAUD_RATES), "baud")(value)
    if rate not in BAUD_RATES:
        raise argparse.ArgumentTypeError(
            f"{rate} is not a rate both an AX servo and dynamixel-sdk can use "
            f"({', '.join(map(str, BAUD_RATES))})"
        )
    return rate


baud.choices = BAUD_RATES  # type: ignore[attr-defined]


def add_arm_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--arm",
        type=arm_spec,
        default="sim",
        metavar="sim|dxl:PORT",
        help="sim: the simulated XRM (default); dxl:PORT: a real XRM on a Dynamixel Protocol 1.0 "
        "bus (servo IDs, models and safety from the rig file's [arm]; "
        "`xrm-teleop bus-emulator` serves an emulated one)",
    )
    parser.add_argument(
        "--baud",
        type=baud,
        default=None,
        help="bus rate for --arm dxl (default: the rig file's [arm] baud, else 1,000,000)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="with --arm dxl:PORT: ping every servo and print its registers without enabling "
        "torque, then exit",
    )


def arm_config(args: argparse.Namespace, rig_path: Path | None):
    """The rig file's ``[arm]`` with the command line's port and baud."""
    from xrm_teleop.devices.arm import arm_spec, is_real_arm
    from xrm_teleop.devices.arm.config import DxlArmConfig
    from xrm_teleop.devices.rig import load_rig

    spec = arm_spec(args.arm)
    if not is_real_arm(spec):
        raise ConfigError(f"--arm {args.arm}: --check and the arm range need --arm dxl:PORT")
    config = load_rig(rig_path).get("arm", DxlArmConfig())
    port, baud = spec.target or config.port, args.baud or config.baud
    config = dataclasses.replace(config, port=port, baud=baud)
    config.validate()
    if not config.port:
        raise ConfigError("--arm dxl needs a port: dxl:/dev/ttyUSB0, or [arm] port in --rig")
    return config


def wants_check(args: argparse.Namespace) -> bool:
    """True when ``--check`` was given; ``--check`` and ``--baud`` are refused without a real
    arm rather than ignored."""
    from xrm_teleop.devices.arm import is_real_arm

    if not is_real_arm(args.arm):
        if args.check:
            raise ConfigError("--check looks at a real arm: use it with --arm dxl:PORT")
        if args.baud:
            raise ConfigError("--baud is the bus rate of a real arm: use it with --arm dxl:PORT")
    return bool(args.check)


def run_check(args: argparse.Namespace, rig_path: Path | None) -> int:
    """``--arm dxl:PORT --check``: print the registers; 0 when nothing needs fixing."""
    from xrm_teleop.devices.arm.check import check_arm

    report = check_arm(arm_config(args, rig_path))
    print(report.text())
    return 0 if report.ok else 1


def run_arm_calibration(args: argparse.Namespace, rig_path: Path | None) -> int:
    """``calibrate --arm dxl:PORT``: ``--check``, or the joints' travel measured by hand."""
    import sys
    import time

    from xrm_teleop.devices.arm.check import capture_ranges
    from xrm_teleop.signals import JOINTS

    if wants_check(args):
        return run_check(args, rig_path)
    from xrm_teleop.devices.arm.bus import open_bus

    config = arm_config(args, rig_path)
    # the port first: a wrong one is said at once, not after the person was told to get ready
    bus, _ = open_bus(config.port, config.baud, config.latency_timer_ms)
    try:
        print(
            f"Torque goes OFF on every joint. For the next {args.range_seconds:g} s move each "
            "joint by hand through its whole free travel (stop short of cables and hard stops).",
            flush=True,
        )
        time.sleep(2.0)
        live = sys.stdout.isatty()

        def show(positions: list[int]) -> None:
            nonlocal live
            if live:
                cells = "  ".join(f"{j} {p:4d}" for j, p in zip(JOINTS, positions))
                try:
                    print(f"\r{cells}", end="", flush=True)
                except OSError:  # the terminal hung up: its SIGHUP ends the capture
                    live = False

        capture = capture_ranges(config, args.range_seconds, bus=bus, on_sample=show)
    finally:
        bus.close()
    if live:
        print()
    print(f"{capture.samples} samples; seen (raw Present Position):")
    for j, lo, hi in zip(JOINTS, capture.low, capture.high):
        print(f"  {j:<9} {lo:4d} .. {hi:4d}")
    print(f"Paste into the rig file (each range brought in by {capture.margin} units):\n")
    print(capture.toml())
    return 0
