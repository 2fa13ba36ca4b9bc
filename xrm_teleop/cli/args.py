"""argparse value types that refuse bad values with a message naming the option, never a
traceback, a hang or a half-made folder later on.

Every option that takes a value uses one of these (``tests/test_hostile_options.py`` drives
each with hostile values: nan, inf, huge, negative, empty, unicode, FIFOs, /dev/zero). A type
that bounds a number carries its range as ``.limit`` (``xrm_teleop.limits.Limit``), which
``docs/config/commands.md`` prints; a type that names a file or folder says which in
``.path_role`` ("input", "output folder" or "output file").
"""

from __future__ import annotations

import argparse
import math
import os
import re
import stat
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from xrm_teleop.config import SAFE_NAME
from xrm_teleop.errors import XrmError
from xrm_teleop.limits import Limit, fmt


def _named(parse: Callable[[str], Any], name: str, **attrs: Any) -> Callable[[str], Any]:
    parse.__name__ = name  # argparse says "invalid <name> value" when a type raises ValueError
    for key, value in attrs.items():
        setattr(parse, key, value)
    return parse


def _ascii(text: str, what: str) -> str:
    # float("１") is 1.0 and int("٣") is 3: a number on the command line is ASCII or a mistake
    if not text.isascii():
        raise argparse.ArgumentTypeError(f"{text!r} is not {what} (use ASCII digits)")
    return text.strip()


def whole(minimum: int, maximum: int, unit: str = "", why: str = "") -> Callable[[str], int]:
    """An integer from ``minimum`` to ``maximum`` (``--seed``, ``--n``, ``--workers`` ...)."""
    limit = Limit(minimum, maximum, unit, why)

    def parse(text: str) -> int:
        try:
            value = int(_ascii(text, "a whole number"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is too small: must be at least {minimum}")
        if value > maximum:
            raise argparse.ArgumentTypeError(
                f"{value} is too large: must be at most {fmt(maximum)}"
                + (f" ({why})" if why else "")
            )
        return value

    return _named(parse, "whole number", limit=limit)


def number(
    lo: float,
    hi: float,
    unit: str = "",
    why: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Callable[[str], float]:
    """A finite number in the range (``lo_open``/``hi_open``: that end excluded)."""
    limit = Limit(lo, hi, unit, why, lo_open, hi_open)
    of_unit = f" of {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(_ascii(text, "a number"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number{of_unit}") from None
        if not (math.isfinite(value) and limit.admits(value)):
            raise argparse.ArgumentTypeError(f"{text}: {must}" + (f" ({why})" if why else ""))
        return value

    if lo == 0 and lo_open and not hi_open:
        must = f"must be a positive, finite number{of_unit}, at most {fmt(hi)}"
    elif not (lo_open or hi_open):
        must = f"must be from {fmt(lo)} to {fmt(hi)}" + (f" {unit}" if unit else "")
    else:
        must = f"must be a finite number{of_unit}, {limit.range_text()}"

    return _named(parse, unit or "number", limit=limit)


def positive(unit: str, maximum: float, why: str = "") -> Callable[[str], float]:
    """A finite number > 0 and at most ``maximum`` of ``unit`` (seconds, volts)."""
    return number(0, maximum, unit, why, lo_open=True)


def seconds(maximum: float, why: str = "") -> Callable[[str], float]:
    """A duration > 0 s and at most ``maximum`` s. Whether it spans a control tick is checked
    against the protocol's period where the protocol is known."""
    return positive("seconds", maximum, why)


# The longest task or run a study needs: 4 h, as TaskSpec.duration_s (docs/config/).
TASK_SECONDS_MAX = 4 * 3600
SEED_MAX = 2**63 - 1
WORKERS_MAX = 512  # local processes; a bigger run belongs on a cluster (--dask)


def seed() -> Callable[[str], int]:
    return whole(0, SEED_MAX, "", "a 64-bit seed")


def workers() -> Callable[[str], int]:
    return whole(1, WORKERS_MAX, "processes", "local worker processes; use --dask beyond")


fraction = _named(number(0.0, 1.0), "fraction", limit=Limit(0.0, 1.0))


def tcp_port(text: str) -> int | None:
    """A TCP port number, 1-65535; 0 is None: the default port, or a free one if it is taken."""
    value = whole(0, 65535)(text)
    return value or None


_named(tcp_port, "port", limit=Limit(0, 65535, "", "0 = the default port"))


def listed(item: Callable[[str], Any], what: str) -> Callable[[str], list[Any]]:
    """A comma list of ``item`` values (``--alpha 0.05,0.1``); each checked, none empty."""

    def parse(text: str) -> list[Any]:
        parts = [p.strip() for p in text.split(",")]
        if not text.strip() or any(not p for p in parts):
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a comma list of {what} (e.g. 1,2 with no empty items)"
            )
        values = []
        for p in parts:
            try:
                values.append(item(p))
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
        return values

    return _named(
        parse,
        f"list of {what}",
        limit=getattr(item, "limit", None),
        choices=getattr(item, "choices", None),
    )


def one_of(choices: Sequence[str]) -> Callable[[str], str]:
    """One of ``choices`` (for list items; a plain option uses argparse's ``choices``)."""

    def parse(text: str) -> str:
        if text not in choices:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not one of {', '.join(choices)}"
            )
        return text

    return _named(parse, "choice", choices=tuple(choices))


# ---- text -------------------------------------------------------------------------------------
def name(what: str) -> Callable[[str], str]:
    """A subject ID or rig name: 1-64 letters, digits, '-' or '_', starting with a letter or
    digit (the rule of ``experiment.folders.check_subject_id``: it becomes a file name)."""

    def parse(text: str) -> str:
        if not SAFE_NAME.fullmatch(text):
            raise argparse.ArgumentTypeError(
                f"{text!r} is not allowed as a {what}: use 1-64 letters, digits, '-' or '_', "
                "starting with a letter or digit"
            )
        return text

    return _named(parse, what, describe=f"a {what}: 1-64 letters, digits, - or _")


def text(what: str, example: str = "", max_chars: int = 1000) -> Callable[[str], str]:
    """Free text (a device spec, an address): not empty, no control characters, not padded
    with spaces, at most ``max_chars``; what it must say is checked where it is used.
    ``example`` is a valid value (the hostile-option test attacks the numbers in it)."""

    def parse(value: str) -> str:
        if not value.strip():
            raise argparse.ArgumentTypeError(f"an empty {what} is not allowed")
        if value != value.strip():
            raise argparse.ArgumentTypeError(f"{value!r}: a {what} has no spaces around it")
        if any(not ch.isprintable() for ch in value):
            raise argparse.ArgumentTypeError(f"{value!r}: control characters in a {what}")
        if len(value) > max_chars:
            raise argparse.ArgumentTypeError(
                f"a {what} of {len(value)} characters: at most {max_chars}"
            )
        return value

    return _named(parse, what, example=example, describe=f"{what}, e.g. `{example}`")


def device(what: str, example: str, check: Callable[[str], object]) -> Callable[[str], str]:
    """A device spec (``kind[:target]``): ``check`` (the option's own parser: its kinds and
    whether they take a target) runs as the command line is read, so ``--input nan`` is a
    usage error naming the option, not a failure after the command has started. The spec is
    returned as given; where the target leads (a port, a file) is checked when it opens."""
    as_text = text(what, example)

    def parse(value: str) -> str:
        value = as_text(value)
        try:
            check(value)
        except XrmError as exc:  # argparse names the option: "--input 'x': ..." -> "'x': ..."
            raise argparse.ArgumentTypeError(re.sub(r"^--[a-z-]+:? ", "", str(exc))) from None
        return value

    return _named(parse, what, example=example, describe=f"{what}, e.g. `{example}`")


def _input_kind(value: str) -> None:
    from xrm_teleop.devices.inputs import input_scheme

    input_scheme(value)


def _tactor_kinds(value: str) -> None:
    from xrm_teleop.devices.tactors import parse_spec

    parse_spec(value)


def _arm_kind(value: str) -> None:
    from xrm_teleop.devices.arm import arm_spec

    arm_spec(value)


def input_spec(example: str = "sim:sim-01") -> Callable[[str], str]:
    """``--input``: one of ``devices.inputs.INPUTS``' kinds."""
    return device("input spec", example, _input_kind)


tactor_spec = device("tactor spec", "audio,sleeve:/dev/ttyACM0", _tactor_kinds)
arm_spec = device("arm spec", "dxl:/dev/ttyUSB0", _arm_kind)


def ip_address(value: str) -> str:
    """An IP address to listen on (``--bind``): v4, v6 or ``localhost``; never a name that
    needs a DNS look-up (which can hang) or an empty string (which means every interface)."""
    import ipaddress

    value = text("address", max_chars=100)(value)
    if value != "localhost":
        try:
            ipaddress.ip_address(value.strip("[]"))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{value!r} is not an IP address (e.g. 127.0.0.1, 0.0.0.0, ::1)"
            ) from None
    return value.strip("[]")


ip_address.__name__ = "address"
ip_address.example = "127.0.0.1"  # type: ignore[attr-defined]
ip_address.describe = "an IP address, e.g. `127.0.0.1` (no host names)"  # type: ignore[attr-defined]


# ---- files and folders ------------------------------------------------------------------------
def _path_text(value: str, what: str) -> Path:
    if not value.strip():
        raise argparse.ArgumentTypeError(f"an empty path is not a {what}")
    if any(not ch.isprintable() for ch in value):
        raise argparse.ArgumentTypeError(f"{value!r}: control characters in a path")
    return Path(value)


def input_file(what: str, max_bytes: int, suffixes: Sequence[str] = ()) -> Callable[[str], Path]:
    """An existing regular file of at most ``max_bytes`` (never a FIFO, device or folder,
    which would hang or fill memory when read)."""
    from xrm_teleop.reading import check_regular

    def parse(value: str) -> Path:
        path = _path_text(value, what)
        try:
            check_regular(path, what, max_bytes)
        except XrmError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{path}: not a {what} file (expected a {' or '.join(suffixes)} file)"
            )
        return path

    size = f"{max_bytes >> 30} GiB" if max_bytes >= 1 << 30 else f"{max_bytes >> 20} MiB"
    kinds = f" {' or '.join(suffixes)}" if suffixes else ""
    return _named(
        parse,
        what,
        path_role="input",
        describe=f"an existing regular{kinds} file of at most {size} (never a FIFO or device)",
    )


def input_path(what: str, suffixes: Sequence[str] = ()) -> Callable[[str], Path]:
    """An existing folder, or a regular file (``view``/``analyze`` PATH): never a FIFO or
    device. A file's size is checked by whatever reads it."""

    def parse(value: str) -> Path:
        path = _path_text(value, what)
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise argparse.ArgumentTypeError(f"{path}: not found") from None
        except OSError as exc:
            raise argparse.ArgumentTypeError(f"{path}: {exc.strerror or exc}") from None
        if stat.S_ISDIR(st.st_mode):
            return path
        if not stat.S_ISREG(st.st_mode):
            raise argparse.ArgumentTypeError(f"{path}: is not a regular file or a folder")
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{path}: give a folder or a {' or '.join(suffixes)} file"
            )
        return path

    kinds = f" {' or '.join(suffixes)}" if suffixes else ""
    return _named(
        parse, what, path_role="input", describe=f"an existing folder or regular{kinds} file"
    )


def _existing_parent(path: Path) -> Path:
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def _check_writable_folder(path: Path, folder: Path) -> None:
    """A real write (a file made and removed at once): os.access() says yes to root in /proc."""
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: cannot be made ({folder} is not a folder)")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"{path}: cannot be written ({folder}: {exc.strerror or exc})"
        ) from None


def output_folder(what: str) -> Callable[[str], Path]:
    """A folder to write into: new, or an existing folder (whether it may already hold
    anything is the command's rule). Never a file, FIFO or device; it, or the nearest existing
    folder it would be made in, must be writable (nothing is made here)."""

    def parse(value: str) -> Path:
        path = _path_text(value, what)
        if os.path.lexists(path) and not path.is_dir():
            raise argparse.ArgumentTypeError(f"{path}: exists and is not a folder")
        _check_writable_folder(path, path if path.is_dir() else _existing_parent(path))
        return path

    return _named(
        parse,
        what,
        path_role="output folder",
        describe="a folder it can write in, new or existing (never a file, FIFO or device)",
    )


def output_file(what: str, suffixes: Sequence[str]) -> Callable[[str], Path]:
    """A new file to write (``--plot``, ``--snapshot``): the suffix one of ``suffixes``,
    nothing there yet (a file is never overwritten), and a folder it can be written in (its
    own, or the nearest existing one its folder would be made in)."""

    def parse(value: str) -> Path:
        path = _path_text(value, what)
        if os.path.lexists(path):
            kind = "a folder" if path.is_dir() else "a file"
            raise argparse.ArgumentTypeError(
                f"{path}: {kind} is already there and is never overwritten"
            )
        if path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{path}: use a {', '.join(suffixes)} file name"
            )
        _check_writable_folder(path, _existing_parent(path))
        return path

    return _named(
        parse,
        what,
        path_role="output file",
        describe=f"a new {' or '.join(suffixes)} file (never overwritten) it can write",
    )


def protocol_spec(value: str) -> str | Path:
    """``--protocol``: a bundled protocol's name (returned as that name, for resume lines), or
    a protocol TOML file (an existing regular file of at most 1 MiB, returned as a Path)."""
    from xrm_teleop.assets import bundled_protocols
    from xrm_teleop.reading import MAX_TOML_BYTES

    value = text("protocol")(value)
    bundled = bundled_protocols()
    is_name = "/" not in value and not value.endswith(".toml")
    if is_name and value in bundled:
        return value
    if is_name and not os.path.lexists(value):
        raise argparse.ArgumentTypeError(
            f"{value!r}: no bundled protocol of that name and no such file (bundled: "
            f"{', '.join(bundled)}; or give the path of a protocol TOML file)"
        )
    return input_file("protocol", MAX_TOML_BYTES)(value)


_named(
    protocol_spec,
    "protocol",
    path_role="input",
    example="paper",
    describe="a bundled protocol's name, or a regular TOML file of at most 1 MiB",
)
