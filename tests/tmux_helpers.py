"""A person at a real terminal: tmux runs a command, send-keys types, capture-pane reads the
screen. The command gets a clean environment of its own (a tmux server started by someone else
hands its sessions that server's environment, stale COLUMNS and SDL drivers included)."""

from __future__ import annotations

import os
import shlex
import subprocess
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# a terminal's auto-repeat: the first repeat after this delay, then one every REPEAT_S
REPEAT_DELAY_S = 0.5
REPEAT_S = 0.033


class Terminal:
    """One tmux session running one command; what a person sees and types."""

    def __init__(
        self,
        command: str,
        width: int = 110,
        height: int = 40,
        env: dict[str, str] | None = None,
    ) -> None:
        self.name = f"xrm-{uuid.uuid4().hex[:8]}"
        # a server of its own (-L): the default one is shared with every other tmux user here,
        # and a new session raced its exit ("server exited unexpectedly") on a busy machine
        self.tmux = ["tmux", "-L", self.name]
        settings = {"SDL_AUDIODRIVER": "dummy", "SDL_VIDEODRIVER": "dummy", **(env or {})}
        prefix = "env -u COLUMNS -u LINES " + " ".join(
            f"{k}={shlex.quote(v)}" for k, v in settings.items()
        )
        self._run(
            [
                *self.tmux,
                "new-session",
                "-d",
                "-s",
                self.name,
                "-x",
                str(width),
                "-y",
                str(height),
                f"{prefix} {command}; echo EXIT=$?; sleep 600",
            ]
        )

    @staticmethod
    def _run(argv: list[str]) -> None:
        """tmux, once more if the server was slow to start (busy machines)."""
        for attempt in range(3):
            done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
            if done.returncode == 0:
                return
            time.sleep(0.5 * (attempt + 1))
        raise AssertionError(f"{shlex.join(argv[:4])}: {done.stderr.strip()}")

    def keys(self, *keys: str) -> None:
        subprocess.run([*self.tmux, "send-keys", "-t", self.name, *keys], check=True)

    def type(self, text: str) -> None:
        """Characters typed as they are (no key names)."""
        subprocess.run([*self.tmux, "send-keys", "-t", self.name, "-l", text], check=True)

    def tap(self, key: str, times: int = 1, gap_s: float = 0.6) -> None:
        """Separate presses, ``gap_s`` apart: taps, not a hold."""
        for n in range(times):
            if n:
                time.sleep(gap_s)
            self.keys(key)

    def hold(self, key: str, seconds: float) -> None:
        """A held key as a terminal sends it: one press, the auto-repeat delay, then repeats."""
        self.keys(key)
        time.sleep(REPEAT_DELAY_S)
        end = time.monotonic() + seconds - REPEAT_DELAY_S
        while time.monotonic() < end:
            self.keys(key)
            time.sleep(REPEAT_S)

    def resize(self, width: int, height: int) -> None:
        subprocess.run(
            [*self.tmux, "resize-window", "-t", self.name, "-x", str(width), "-y", str(height)],
            check=True,
        )

    def screen(self, join: bool = True) -> str:
        """The visible screen; ``join`` puts lines the terminal wrapped back together."""
        return subprocess.run(
            [*self.tmux, "capture-pane", "-p", *(["-J"] if join else []), "-t", self.name],
            capture_output=True,
            text=True,
            check=True,
        ).stdout

    def wait_for(self, text: str, timeout: float = 30.0, join: bool = True) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            screen = self.screen(join)
            if text in screen:
                return screen
            time.sleep(0.2)
        raise AssertionError(f"{text!r} never appeared; the screen:\n{self.screen()}")

    def close(self) -> None:
        subprocess.run([*self.tmux, "kill-server"], capture_output=True)
        tmp = Path(os.environ.get("TMUX_TMPDIR", "/tmp")) / f"tmux-{os.getuid()}"
        (tmp / self.name).unlink(missing_ok=True)  # kill-server leaves the socket file


class Terminals:
    """The ``terminal`` fixture: opens terminals, closes them all at the end."""

    def __init__(self) -> None:
        self.opened: list[Terminal] = []

    def __call__(self, command: str, **options) -> Terminal:
        t = Terminal(command, **options)
        self.opened.append(t)
        return t

    def close(self) -> None:
        for t in self.opened:
            t.close()
