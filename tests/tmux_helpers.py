"""A person at a real terminal: tmux runs a command, send-keys types, capture-pane reads the
screen. The command gets a clean environment of its own (a tmux server started by someone else
hands its sessions that server's environment, stale COLUMNS and SDL drivers included)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# a terminal's auto-repeat: the first repeat after this delay, then one every REPEAT_S
REPEAT_DELAY_S = 0.5
REPEAT_S = 0.033
# The DI-149 calibration's seven steps: the `di149-emulator --pattern keys` key that puts the
# stick where the step asks, and what the emulator's status line says then.
CALIBRATION_MOVES = {
    1: ("c", "at rest"),
    2: ("l", "held LEFT"),
    3: ("r", "held RIGHT"),
    4: ("u", "held UP"),
    5: ("d", "held DOWN"),
    6: ("s", "slow circle"),
    7: ("c", "at rest"),
}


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
        """A held key as a terminal sends it: one press, the auto-repeat delay, then repeats.

        The repeats go through one control-mode client (``tmux -C``) rather than a process per
        key: on a busy machine starting a process can take longer than the gap a keyboard reader
        allows between repeats, which a real terminal's auto-repeat never does."""
        client = subprocess.Popen(
            [*self.tmux, "-C", "attach-session", "-t", self.name],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        assert client.stdin is not None
        send = f"send-keys -t {self.name} {key}\n"
        try:
            client.stdin.write(send)
            client.stdin.flush()
            time.sleep(REPEAT_DELAY_S)
            end = time.monotonic() + seconds - REPEAT_DELAY_S
            while time.monotonic() < end:
                client.stdin.write(send)
                client.stdin.flush()
                time.sleep(REPEAT_S)
        finally:
            client.stdin.close()  # the client detaches at the end of its input
            try:
                client.wait(10)
            except subprocess.TimeoutExpired:
                client.kill()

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


class TmuxWindows:
    """One private tmux server (its own socket) holding several windows, addressed by name:
    a command in one, an emulator in another, as a person arranges a terminal."""

    def __init__(self, socket: Path, timeout_s: float = 20.0) -> None:
        self.socket = socket
        self.timeout_s = timeout_s

    def __call__(self, *args: str) -> str:
        done = subprocess.run(
            ["tmux", "-S", str(self.socket), *args],
            capture_output=True,
            text=True,
            timeout=self.timeout_s,
        )
        if done.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {done.stderr.strip()}")
        return done.stdout

    def start(
        self,
        window: str,
        command: str,
        env: dict[str, str] | None = None,
        then: str = "sleep 600",
        width: int = 200,
    ) -> None:
        """``command`` in a new window; ``then`` keeps the window open to show how it ended."""
        prefix = ""
        if env is not None:
            prefix = "env -u COLUMNS -u LINES " + " ".join(
                f"{k}={shlex.quote(v)}" for k, v in env.items()
            )
        line = f"{prefix} {command}; {then}".lstrip()
        if not self.socket.exists():
            self("new-session", "-d", "-s", "t", "-x", str(width), "-y", "50", "-n", window, line)
        else:
            self("new-window", "-t", "t", "-n", window, line)

    def screen(self, window: str) -> str:
        """Everything the window has shown (wrapped lines joined), as a person would read it."""
        return self("capture-pane", "-p", "-J", "-S", "-", "-t", f"t:{window}")

    def keys(self, window: str, *keys: str) -> None:
        self("send-keys", "-t", f"t:{window}", *keys)

    def wait_for(
        self, window: str, pattern: str, count: int = 1, timeout_s: float = 60.0
    ) -> re.Match[str]:
        """Until ``pattern`` has appeared ``count`` times in the window; the last match."""
        deadline = time.monotonic() + timeout_s
        while True:
            text = self.screen(window)
            found = list(re.finditer(pattern, text))
            if len(found) >= count:
                return found[count - 1]
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"{pattern!r} x{count} not seen in window {window!r} within {timeout_s} s; "
                    f"it shows:\n{text}"
                )
            time.sleep(0.05)

    def close(self) -> None:
        subprocess.run(["tmux", "-S", str(self.socket), "kill-server"], capture_output=True)
        self.socket.unlink(missing_ok=True)
