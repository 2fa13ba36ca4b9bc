"""An Xvfb of the test's own. ``-displayfd`` lets the server pick a free display number and say
which: choosing one by looking for a free /tmp/.X11-unix socket races other test runs on the
same machine (two servers on one number, one of them dies)."""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import subprocess
from collections.abc import Iterator


@contextlib.contextmanager
def xvfb(size: str = "1280x800x24", timeout_s: float = 30.0) -> Iterator[str | None]:
    """``:N`` of a running Xvfb for the block; None if Xvfb is not installed or did not start."""
    if shutil.which("Xvfb") is None:
        yield None
        return
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_end), "-screen", "0", size, "-nolisten", "tcp"],
        pass_fds=(write_end,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write_end)
    try:
        ready, _, _ = select.select([read_end], [], [], timeout_s)
        number = os.read(read_end, 64).decode().strip() if ready else ""
        yield f":{number}" if number else None
    finally:
        os.close(read_end)
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
