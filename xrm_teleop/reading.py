"""Reading a file someone named: a regular file of a sane size, or one clear error, never a hang.

A FIFO given as ``--rig`` blocks ``open()`` until something writes to it; ``/dev/zero`` given as
``--protocol`` reads until memory runs out. Every settings or data file the package reads on a
person's say-so goes through ``check_regular`` (before a library that opens it itself, such as
pyarrow or numpy) or ``read_capped`` (the bytes, opened without blocking, read no further than
the cap).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from xrm_teleop.errors import ConfigError, XrmError

# A rig, protocol, profile or calibration file is a few kB; 1 MiB leaves room for comments.
MAX_TOML_BYTES = 1 << 20
# weights.npz: 4 GVFs x (65536 bins x 3 + 1) float64 = 6.3 MB at the largest layout.
MAX_WEIGHTS_BYTES = 16 << 20
# A 4-hour trial table is ~150 MB; a week-long recording would not be one trial.
MAX_TABLE_BYTES = 4 << 30

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _size(n: int) -> str:
    return f"{n / (1 << 20):.1f} MiB" if n >= 1 << 20 else f"{n} bytes"


def check_regular(
    path: str | Path,
    what: str,
    max_bytes: int,
    error: type[XrmError] = ConfigError,
    missing_hint: str = "",
) -> os.stat_result:
    """The file's stat if ``path`` is an existing regular file of at most ``max_bytes``; else
    ``error`` naming the path and what it is (``stat`` never blocks, even on a FIFO)."""
    path = Path(path)
    if not str(path):
        raise error(f"an empty path is not a {what}")
    try:
        st = os.stat(path)
    except FileNotFoundError:
        hint = f" ({missing_hint})" if missing_hint else ""
        raise error(f"{path}: file not found{hint}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: is {_kind(st.st_mode)}, not a {what} file")
    if st.st_size > max_bytes:
        raise error(
            f"{path}: is {_size(st.st_size)}, more than any {what} file ({_size(max_bytes)})"
        )
    return st


def read_capped(
    path: str | Path,
    what: str,
    max_bytes: int,
    error: type[XrmError] = ConfigError,
    missing_hint: str = "",
) -> bytes:
    """The bytes of regular file ``path`` (at most ``max_bytes``), or ``error`` naming it.

    Opened with O_NONBLOCK, so a FIFO put in the file's place after the check cannot block,
    and read no further than the cap, so a file that grows (or lies about its size, as /proc
    files do) cannot fill memory."""
    check_regular(path, what, max_bytes, error, missing_hint)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: is {_kind(st.st_mode)}, not a {what} file")
        chunks, total = [], 0
        while total <= max_bytes:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise error(f"{path}: cannot read it ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if total > max_bytes:
        raise error(f"{path}: is more than any {what} file ({_size(max_bytes)})")
    return b"".join(chunks)


def check_table(path: str | Path) -> None:
    """DataError unless ``path`` is a regular file a trial table could be (pyarrow opens it
    itself, and would block on a FIFO)."""
    from xrm_teleop.errors import DataError

    check_regular(path, "trial table", MAX_TABLE_BYTES, DataError)
