"""``xrm-teleop sleeve-emulator``: serve an emulated TSP/1 sleeve on a pty or TCP port, live."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

from xrm_teleop import stops
from xrm_teleop.cli.args import whole
from xrm_teleop.cli.serving import add_serving_arguments, start_serving
from xrm_teleop.devices.emulators.serve import Server
from xrm_teleop.devices.emulators.sleeve import SleeveEmulator
from xrm_teleop.devices.tactors import tsp


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``xrm-teleop sleeve-emulator``."""
    add_serving_arguments(parser)
    parser.add_argument(
        "--wd-ms",
        type=whole(tsp.WD_MS_MIN, tsp.WD_MS_MAX, "ms", "the TSP/1 firmware's watchdog range"),
        default=tsp.WD_MS_DEFAULT,
        help=f"watchdog at boot, ms ({tsp.WD_MS_MIN}-{tsp.WD_MS_MAX})",
    )
    parser.add_argument("--no-live", action="store_true", help="print state changes, no live view")
    parser.add_argument(
        "--corrupt-every",
        type=whole(0, 1_000_000, "frames"),
        default=0,
        metavar="N",
        help="fault: every N-th frame from the host arrives corrupted and is NAKed (1 = all; "
        "shows the host's NAKs / failing status)",
    )


def _status_line(emu: SleeveEmulator, sep: str = "  ") -> str:
    """The four tactor duties with bars, then watchdog/flags and counters."""
    from xrm_teleop.signals import TACTORS

    parts = []
    for name, duty in zip(TACTORS, emu.intensities):
        bar = "#" * round(duty / 255 * 5)
        parts.append(f"{name} {duty:3d} [{bar:<5}]")
    # A STOP is followed by silence, so the watchdog flag comes up WD_MS later (the protocol's
    # flag semantics); for the person watching, that is a clean stop, not a trip.
    if emu.stopped_by_host:
        quiet = " (silent since: watchdog flag up)" if emu.watchdog_tripped else ""
        flags = f"stopped by host{quiet}"
    elif emu.watchdog_tripped:
        flags = "WATCHDOG TRIPPED"
    else:
        flags = "ok"
    corrupting = f"  corrupting 1 in {emu.corrupt_every}" if emu.corrupt_every else ""
    return (
        f"{'  '.join(parts)}{sep}wd={emu.wd_ms} ms {flags}  "
        f"frames={len(emu.frames)} naks={emu.nak_count}{corrupting}"
    )


def run(args: argparse.Namespace) -> int:
    """Serve an emulated sleeve until Ctrl-C."""
    emu = SleeveEmulator(wd_ms=args.wd_ms)
    emu.corrupt(args.corrupt_every)
    with Server(emu, name="sleeve-emulator") as server:
        url = start_serving(server, args)
        print(f"sleeve emulator running: use --tactors sleeve:{url}   (Ctrl-C to stop)",
              flush=True)
        try:
            if args.no_live:
                last = ""
                while True:
                    line = _status_line(emu)
                    if line != last and last is not None:
                        last = line if stops.say(line, sys.stdout) else None  # None: gone
                    time.sleep(0.05)
            else:
                _live_status(emu)
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP: the normal end
            return 0
    return 0


def _live_status(emu: SleeveEmulator) -> None:
    """The four tactors live until a stop; once the terminal is gone (EIO: hung up, under
    nohup) the emulator serves on without them."""
    from rich.live import Live
    from rich.text import Text

    # Text, not a str: the bars' brackets would be read as console markup
    live = Live(Text(_status_line(emu, "\n")), refresh_per_second=20)
    try:
        live.start()
        while True:
            time.sleep(0.05)
            live.update(Text(_status_line(emu, "\n")))
    except OSError:
        while True:
            time.sleep(1.0)
    finally:
        with contextlib.suppress(OSError):
            live.stop()
