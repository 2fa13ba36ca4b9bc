"""A child process in a terminal of its own, for the stop tests: typed keys reach it through a
real tty (Ctrl-C is the tty's SIGINT to its process group), and closing the terminal is a real
hang-up (the kernel's SIGHUP, then EIO on every write)."""

from __future__ import annotations

import fcntl
import os
import re
import select
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
CLI = [sys.executable, "-m", "xrm_teleop"]
_CONTROL = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][0-9A-Za-z]|\r(?!\n)")


class Terminal:
    """A pty that is the controlling terminal of one child (its session leader)."""

    def __init__(
        self, cmd: list[str], cols: int = 120, rows: int = 40, stderr=None, **popen
    ) -> None:
        """``stderr``: a file instead of the terminal (what a command says after a hang-up)."""
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, bytes([rows, 0, cols, 0, 0, 0, 0, 0]))
        self.master: int | None = master
        self.proc = subprocess.Popen(
            cmd,
            stdin=slave,
            stdout=slave,
            stderr=slave if stderr is None else stderr,
            start_new_session=True,
            preexec_fn=lambda: fcntl.ioctl(0, termios.TIOCSCTTY, 0),
            cwd=REPO,
            env=ENV,
            **popen,
        )
        os.close(slave)
        self.output = bytearray()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        # never blocked inside read(): a close() from another thread would not release the
        # master while a read holds it, and the terminal would never hang up
        while (master := self.master) is not None:
            try:
                ready, _, _ = select.select([master], [], [], 0.05)
                chunk = os.read(master, 4096) if ready else None
            except (OSError, ValueError):
                return
            if chunk == b"":
                return
            if chunk:
                self.output += chunk

    def send(self, keys: bytes) -> None:
        assert self.master is not None
        os.write(self.master, keys)

    def text(self) -> str:
        """What the terminal showed, without colours and cursor moves."""
        raw = self.output.decode("utf-8", "replace")
        return _CONTROL.sub("", raw).replace("\r\n", "\n")

    def wait_for(self, text: str, timeout_s: float = 60.0, count: int = 1, after: str = "") -> str:
        """Until ``text`` has appeared ``count`` times (after the first ``after``, if given);
        a guard against hanging, not a timing assertion."""

        def seen() -> bool:
            screen = self.text()
            if after:
                if after not in screen:
                    return False
                screen = screen.split(after, 1)[1]
            return screen.count(text) >= count

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if seen():
                return self.text()
            if self.proc.poll() is not None:
                time.sleep(0.2)  # what it printed last
                if seen():
                    return self.text()
                raise AssertionError(
                    f"exited ({self.proc.returncode}) before {text!r}:\n{self.text()[-3000:]}"
                )
            time.sleep(0.05)
        raise AssertionError(f"{text!r} never appeared:\n{self.text()[-3000:]}")

    def wait(self, timeout_s: float = 60.0) -> int:
        code = self.proc.wait(timeout_s)
        self._reader.join(2.0)  # the last output
        return code

    def hang_up(self) -> None:
        """Close the terminal: the kernel hangs it up (SIGHUP to the child, EIO after)."""
        master, self.master = self.master, None
        if master is not None:
            self._reader.join(2.0)
            os.close(master)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.hang_up()


def wait_until(predicate, timeout_s: float, what: str, proc=None) -> None:
    """Poll ``predicate`` (a guard against hanging, not a timing assertion)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the child exited ({proc.returncode}) before {what}")
        time.sleep(0.05)
    raise AssertionError(f"never saw {what} within {timeout_s:g} s")


def resume_line(text: str) -> str:
    """The command after the last 'To resume, run:' (or '...:' variants) in ``text``."""
    tail = text.rsplit("To resume", 1)[1]
    return tail.split("\n", 1)[1].strip().splitlines()[0].strip()
