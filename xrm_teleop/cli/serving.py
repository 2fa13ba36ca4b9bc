"""Where an emulator command serves its device: a pty (default) or a loopback TCP port."""

from __future__ import annotations

import argparse

from xrm_teleop.cli.args import text
from xrm_teleop.devices.emulators.serve import Server, parse_tcp


def add_serving_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--pty", action="store_true", help="serve a pty and print its path (default)"
    )
    where.add_argument(
        "--tcp",
        metavar="[HOST:]PORT",
        type=tcp_address,
        help="serve TCP instead (host 127.0.0.1 unless given; use it as socket://HOST:PORT)",
    )


def tcp_address(value: str) -> tuple[str, int]:
    """``--tcp [HOST:]PORT``, checked when parsed (a bad host was a traceback at bind)."""
    from xrm_teleop.errors import ConfigError

    try:
        return parse_tcp(text("TCP address")(value))
    except ConfigError as exc:
        message = str(exc).removeprefix("--tcp: ").removeprefix("--tcp ")
        raise argparse.ArgumentTypeError(message) from None


tcp_address.__name__ = "TCP address"
tcp_address.example = "127.0.0.1:5757"  # type: ignore[attr-defined]
tcp_address.describe = "[HOST:]PORT, HOST an IP address, e.g. `127.0.0.1:5757`"  # type: ignore[attr-defined]


def start_serving(server: Server, args: argparse.Namespace) -> str:
    """Open the pty or the TCP port the arguments ask for; the URL a host opens."""
    if args.tcp:
        server.listen_tcp(*args.tcp)
    else:
        server.open_pty()
    return server.url
