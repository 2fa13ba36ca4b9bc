"""argparse value types that refuse bad numbers with a message, never a traceback later on."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def whole(minimum: int) -> Callable[[str], int]:
    """An integer >= ``minimum`` (``--seed`` >= 0, ``--n`` and ``--workers`` >= 1)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is too small: must be at least {minimum}")
        return value

    parse.__name__ = "whole number"
    return parse


def positive(unit: str) -> Callable[[str], float]:
    """A finite number > 0 of ``unit`` (seconds, volts)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of {unit}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(
                f"{text}: must be a positive, finite number of {unit}"
            )
        return value

    parse.__name__ = unit
    return parse


# Whether a number of seconds spans a control tick is checked against the protocol's period
# where the protocol is known.
seconds = positive("seconds")


def fraction(text: str) -> float:
    """A number from 0 to 1 (a stick deflection)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"{text}: must be from 0 to 1")
    return value


def tcp_port(text: str) -> int | None:
    """A TCP port number, 1-65535; 0 is None: the default port, or a free one if it is taken."""
    value = whole(0)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a TCP port: must be 1-65535")
    return value or None


tcp_port.__name__ = "port"
