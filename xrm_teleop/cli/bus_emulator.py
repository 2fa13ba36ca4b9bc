"""``xrm-teleop bus-emulator``: the simulated XRM as a Dynamixel Protocol 1.0 bus on a pty or TCP.

Any Protocol 1.0 software (dynamixel-sdk, pypot, pyax12, other labs' control programs, this
project's ``--arm dxl:PORT``) drives the simulated arm through it; the physics runs here, in
real time, on its own thread, and the wire is served on another. What the emulator does and
does not emulate: docs/ax12.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from xrm_teleop import stops
from xrm_teleop.assets import protocol_option_help
from xrm_teleop.cli.args import listed, number, positive, protocol_spec, seed, text, whole
from xrm_teleop.cli.serving import add_serving_arguments, start_serving
from xrm_teleop.errors import ConfigError

SERVO_ID = whole(0, 253, "", "Dynamixel Protocol 1.0 IDs (254 is the broadcast)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_serving_arguments(parser)
    parser.add_argument(
        "--model", choices=("AX-12A", "AX-18A"), help="servo model (default: the protocol's)"
    )
    parser.add_argument(
        "--ids",
        type=listed(SERVO_ID, "servo IDs"),
        default=[1, 2, 3, 4],
        help="servo IDs of shoulder,elbow,wrist,hand (default 1,2,3,4)",
    )
    parser.add_argument(
        "--return-delay",
        type=whole(0, 254, "2 us units", "the Return Delay Time register"),
        default=250,
        help="Return Delay Time register, 2 us units (factory 250 = 500 us)",
    )
    parser.add_argument(
        "--protocol",
        type=protocol_spec,
        help="whose [arm] and [servo] to simulate: " + protocol_option_help(),
    )
    parser.add_argument("--seed", type=seed(), default=0, help="servo sensor-noise seed")
    line = parser.add_argument_group("the line (docs/ax12.md, \"Timing\")")
    line.add_argument(
        "--baud",
        type=positive("bps", 4_000_000, "the fastest USB-serial bridges"),
        metavar="BPS",
        help="over TCP: the rate the host says it uses, checked against each servo's Baud Rate "
        "register (a pty reports the host's own setting)",
    )
    line.add_argument(
        "--wire",
        action="store_true",
        help="replies wait for their bytes' time on the wire at the servos' baud rate",
    )
    line.add_argument(
        "--latency-timer",
        type=positive("ms", 255, "the FTDI latency timer's range"),
        metavar="MS",
        help="and for a USB adapter with this latency timer (FTDI factory 16, tuned 1)",
    )
    faults = parser.add_argument_group("faults on demand")
    faults.add_argument(
        "--silent",
        type=text("ID[@S]", "3@10"),
        action="append",
        default=[],
        metavar="ID[@S]",
        help="servo ID stops answering (after S seconds); repeatable",
    )
    faults.add_argument(
        "--slow",
        type=text("ID:MS", "2:5"),
        action="append",
        default=[],
        metavar="ID:MS",
        help="servo ID replies MS later (0-1000 ms); repeatable",
    )
    faults.add_argument(
        "--corrupt-every",
        type=whole(0, 1_000_000, "replies"),
        default=0,
        metavar="N",
        help="one byte of every N-th reply",
    )
    faults.add_argument(
        "--overload-after",
        type=number(0, 3600, "s", "0 = never"),
        metavar="S",
        help="seconds at the torque cap (pushed into a wall) before a servo raises overload "
        "(default: the protocol's [servo] overload_after_s, 3; 0 = never)",
    )
    parser.add_argument("--quiet", action="store_true", help="no status line")


def _ids(ids: list[int]) -> tuple[int, int, int, int]:
    shown = ",".join(map(str, ids))
    if len(ids) != 4:
        raise ConfigError(f"--ids {shown}: one ID per joint (shoulder,elbow,wrist,hand)")
    if len(set(ids)) != 4:
        raise ConfigError(f"--ids {shown}: each joint's servo needs its own ID")
    return tuple(ids)  # type: ignore[return-value]


SILENT_FORM = "ID or ID@SECONDS, e.g. 3@10"
SLOW_FORM = "ID:MILLISECONDS, e.g. 2:5"


def _fault_id(item: str, ident: str, option: str, ids: tuple[int, ...], form: str) -> int:
    try:
        servo = int(ident) if ident.isascii() else -1
    except ValueError:
        servo = -1
    if servo not in ids:
        raise ConfigError(
            f"{option} {item!r}: {form}, where ID is a servo on this bus "
            f"(--ids {','.join(map(str, ids))})"
        )
    return servo


def _fault_number(item: str, text: str, option: str, hi: float, unit: str, form: str) -> float:
    try:
        value = float(text) if text.isascii() else math.nan
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 <= value <= hi):
        raise ConfigError(f"{option} {item!r}: {form}, with 0 <= {unit} <= {hi:g}")
    return value


def faults_from(args: argparse.Namespace, ids: tuple[int, ...] = (1, 2, 3, 4)):
    """The fault flags, each naming a servo of ``ids`` and a finite time (a fault on a servo
    that is not on the bus, or at a NaN time, would never happen: refused, not ignored)."""
    from xrm_teleop.config import check_limits
    from xrm_teleop.devices.emulators.dynamixel import BusFaults

    faults = BusFaults(corrupt_every=args.corrupt_every)
    for item in args.silent:
        ident, at, after = item.partition("@")
        servo = _fault_id(item, ident, "--silent", ids, SILENT_FORM)
        faults.silent[servo] = (
            _fault_number(item, after, "--silent", 86_400, "SECONDS", SILENT_FORM) if at else 0.0
        )
    for item in args.slow:
        ident, _, ms = item.partition(":")
        servo = _fault_id(item, ident, "--slow", ids, SLOW_FORM)
        ms_value = _fault_number(item, ms, "--slow", 1000, "MILLISECONDS", SLOW_FORM)
        faults.slow_s[servo] = ms_value / 1e3
    faults.validate()
    check_limits(faults)
    return faults


def run(args: argparse.Namespace) -> int:
    """Serve the bus until Ctrl-C, printing the --arm argument to use and a status line."""
    import dataclasses

    from xrm_teleop.devices.emulators.dynamixel import AxBusConfig, AxBusEmulator
    from xrm_teleop.devices.emulators.serve import Server
    from xrm_teleop.experiment.protocol import load_protocol

    protocol = load_protocol(args.protocol)
    servo = protocol.servo
    if args.model:
        servo = dataclasses.replace(servo, model=args.model)
    if args.overload_after is not None:
        servo = dataclasses.replace(servo, overload_after_s=args.overload_after)
    servo.validate()
    ids = _ids(args.ids)
    faults = faults_from(args, ids)
    config = AxBusConfig(
        ids=ids,
        model=servo.model,
        return_delay=args.return_delay,
        wire=args.wire,
        latency_timer_ms=args.latency_timer or 0.0,
    )
    core = AxBusEmulator(
        config, faults, arm_config=protocol.arm, servo_config=servo, seed=args.seed
    )
    try:
        with Server(core, name="bus-emulator", line_speed=core.set_line_baud) as server:
            url = start_serving(server, args)
            if args.tcp:
                core.set_line_baud(args.baud)
            elif args.baud:
                raise ConfigError("--baud is for --tcp: on a pty the host sets the rate itself")
            core.start()
            # a pty for any program (dynamixel-sdk opens it); TCP for ours (pyserial URL) or
            # a program that speaks Protocol 1.0 over a socket
            use = f"--arm dxl:{url}" + ("" if url.startswith("/") else " (Protocol 1.0 over TCP)")
            timing = "wire time" if args.wire else "no wire time"
            timing += f", latency timer {args.latency_timer:g} ms" if args.latency_timer else ""
            print(
                f"AX bus emulator ({servo.model} x4, IDs {','.join(map(str, ids))}, {timing}) "
                "running: use "
                f"{use}   (Ctrl-C to stop)",
                flush=True,
            )
            quiet = args.quiet
            try:
                while True:
                    time.sleep(1.0)
                    if not quiet:
                        try:
                            _status(core)
                        except OSError:  # the terminal is gone (nohup): serve on, silently
                            quiet = True
            except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP: the normal end
                pass
    finally:
        core.close()
        if not args.quiet:
            stops.say("")  # the status line ends; nothing, if the terminal is gone
    return 0


def _status(core) -> None:
    from xrm_teleop.ax12 import TORQUE_ENABLE, error_names

    r = core.readings
    torque = "".join(str(s.table[TORQUE_ENABLE]) for s in core.bus)
    loads = " ".join(f"{r.load_magnitude(j):4d}" for j in range(len(r.load)))
    temps = " ".join(f"{t:3d}" for t in r.temperature)
    alarms = ", ".join(
        f"ID {s.ident}: {' and '.join(error_names(s.conditions))}" for s in core.bus if s.conditions
    )
    line = (
        f"t {core.bus_time_s:7.1f} s | pos {' '.join(f'{p:4d}' for p in r.position)} | "
        f"load {loads} | {temps} C | torque {torque} | "
        f"contact {'YES' if r.contact else 'no '} | {core.stats['packets']} packets, "
        f"{core.stats['checksum_errors']} bad, {core.stats['unheard']} at another baud"
        + (f" | ALARM {alarms}" if alarms else "")
    )
    end = "\r" if sys.stderr.isatty() else "\n"
    print(line, end=end, file=sys.stderr, flush=True)
