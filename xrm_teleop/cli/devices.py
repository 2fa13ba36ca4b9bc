"""``xrm-teleop devices``: what is plugged in, with the argument to use for each."""

from __future__ import annotations

import argparse

from xrm_teleop.cli.args import seconds
from xrm_teleop.devices.discovery import list_gamepads, list_serial_ports
from xrm_teleop.errors import ConfigError

NO_SERIAL_HELP = """\
Next steps:
  - check the USB cable (a charge-only cable shows no port) and plug the device in again;
  - `ls /dev/serial/by-id` and `dmesg | tail` should show the device appearing;
  - permissions: `ls -l /dev/ttyUSB* /dev/ttyACM*`; add yourself to the `dialout` group
    (`sudo usermod -aG dialout $USER`, then log out and back in) or add a udev rule;
  - a DATAQ unit on an old kernel may need `usbserial`/`ftdi_sio` with `new_id`
    (docs/hardware-facts.md)."""


NO_GAMEPAD_HELP = """\
No gamepads found. Plug one in (it should show in `ls /dev/input/by-id`); without one use
  --input keyboard   (arrows = stick, space = switch joint, m = mark)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``xrm-teleop devices``."""
    parser.add_argument(
        "--no-probe", action="store_true", help="list only; do not open ports or rumble pads"
    )
    parser.add_argument(
        "--timeout",
        type=seconds(10, "a device answers a probe within milliseconds"),
        default=None,
        help="per-port probe reply timeout, s (default 0.5)",
    )


def run(args: argparse.Namespace) -> int:
    """Print gamepads and serial ports with the exact --input/--tactors argument for each."""
    probe = not args.no_probe
    if args.timeout is not None and not probe:
        raise ConfigError("--timeout is the probe's reply timeout: not with --no-probe")
    timeout_s = 0.5 if args.timeout is None else args.timeout
    pads = list_gamepads(rumble_probe=probe)
    print("Gamepads:")
    if not pads:
        print("  " + NO_GAMEPAD_HELP.replace("\n", "\n  "))
    for pad in pads:
        print(
            f"  [{pad.index}] {pad.name}  guid {pad.guid}  axes {pad.axes}  buttons {pad.buttons}  "
            f"rumble {pad.rumble}\n      use: {pad.input_arg}"
        )
    ports = list_serial_ports(probe=probe, timeout_s=timeout_s)
    print("Serial ports:")
    if not ports:
        print("  No serial ports found.")
    for port in ports:
        what = {"di149": "DATAQ DI-149", "sleeve": "TSP/1 tactor sleeve"}.get(port.kind, "unknown")
        print(f"  {port.device}  {port.description}  [{port.hwid}]  -> {what}")
        for note in port.notes:
            print(f"      {note}")
        for arg in port.arguments:
            print(f"      use: {arg}")
    if not any(p.kind != "unknown" for p in ports):
        # Most PCs have a /dev/ttyS0 that is never the device: advise on "nothing recognised",
        # not on "no ports".
        hint = " (probing was off: run without --no-probe)" if not probe else ""
        denied = [p.device for p in ports if p.permission_denied]
        if ports:
            print(
                f"  No DI-149 or sleeve recognised{hint}. A DI-149 can still be named directly: "
                "--input di149:/dev/ttyUSB0"
            )
        if denied:
            print(f"  Permission denied on {', '.join(denied)}: fix that first (see below).")
        print("  " + NO_SERIAL_HELP.replace("\n", "\n  "))
    return 0
