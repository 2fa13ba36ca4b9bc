"""``xrm-teleop sweep``: drive the arm wall to wall with a scripted stick (simulated or real)."""

from __future__ import annotations

import argparse

from xrm_teleop.cli.args import (
    TASK_SECONDS_MAX,
    fraction,
    input_file,
    output_file,
    seconds,
    seed,
)
from xrm_teleop.cli.arm_option import (
    add_arm_arguments,
    run_check,
    wants_check,
)
from xrm_teleop.reading import MAX_TOML_BYTES
from xrm_teleop.sim.wall_sweep import run_sweep, snapshot, summary_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--seconds",
        type=seconds(TASK_SECONDS_MAX),
        default=30.0,
        help="simulated seconds (default 30)",
    )
    parser.add_argument(
        "--sweep-period", type=seconds(600), default=4.0, help="s per left-right cycle"
    )
    parser.add_argument("--stick", type=fraction, default=1.0, help="stick deflection 0-1")
    parser.add_argument(
        "--snapshot",
        type=output_file("snapshot", (".png",)),
        help="also save a PNG of the simulated arm in its box (no display needed)",
    )
    parser.add_argument("--seed", type=seed(), default=None, help="sensor-noise seed (default 0)")
    parser.add_argument(
        "--gui", action="store_true", help="PyBullet GUI (needs a display); runs in real time"
    )
    parser.add_argument(
        "--rig",
        type=input_file("rig", MAX_TOML_BYTES),
        metavar="FILE",
        help="rig TOML; its [arm] table serves --arm dxl",
    )
    add_arm_arguments(parser)  # --arm sim|dxl:PORT, --baud, --check


def run(args: argparse.Namespace) -> int:
    from xrm_teleop.devices.arm import is_real_arm
    from xrm_teleop.errors import ConfigError

    real = is_real_arm(args.arm)
    if wants_check(args):
        return run_check(args, args.rig)
    # an option the run would not use is refused, not ignored
    if real and args.seed is not None:
        raise ConfigError("--seed seeds the simulated arm's sensor noise: not with --arm dxl")
    if real and args.snapshot:
        raise ConfigError("--snapshot draws the simulated arm: not with --arm dxl")
    if not real and args.rig:
        raise ConfigError("--rig is read for its [arm] table, which serves --arm dxl:PORT only")
    if real:
        cols = _sweep_real_arm(args)
    else:
        cols = run_sweep(args.seconds, args.sweep_period, args.stick, args.seed or 0, args.gui)
    print(summary_table(cols))
    if args.snapshot:
        try:
            print(f"snapshot: {snapshot(args.snapshot)}")
        except OSError as exc:
            from xrm_teleop.errors import DataError

            raise DataError(
                f"--snapshot {args.snapshot}: cannot write it ({exc.strerror or exc})"
            ) from None
    return 0


def _sweep_real_arm(args: argparse.Namespace) -> dict:
    """``--arm dxl:PORT``: the sweep on the real arm, torque off at the end whatever happens."""
    from xrm_teleop.devices.arm import ARMS, arm_spec
    from xrm_teleop.devices.rig import load_rig
    from xrm_teleop.errors import ConfigError
    from xrm_teleop.events import EventLog

    if args.gui:
        raise ConfigError(f"--gui shows the simulated arm; --arm {args.arm} is a real one")
    rig_arm = load_rig(args.rig).get("arm")
    arm = arm_spec(args.arm).open(ARMS, "--arm", EventLog(), rig_arm=rig_arm, baud=args.baud)
    try:  # a stop signal is a KeyboardInterrupt here (xrm_teleop/stops.py): torque off first
        return run_sweep(args.seconds, args.sweep_period, args.stick, 0, arm_stage=arm)
    finally:
        arm.close()
