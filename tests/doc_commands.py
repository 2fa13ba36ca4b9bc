"""The fenced shell blocks of README.md and docs/*.md, and an ``xrm-teleop`` that runs them
shortly: the same command, with tasks of a few seconds and emulators where it names hardware.

``blocks()`` finds every fenced block (no language, sh, bash, shell or console) holding an
``xrm-teleop`` line. ``python tests/doc_commands.py ARGS`` is the wrapper the block's shell
finds first on PATH: it rewrites ARGS (``short``) and runs the real command. Where a command
needs what this machine cannot stand in for (a gamepad), the wrapper runs it anyway and, if it
ends with exactly that refusal, says ``DOC-SKIP: <why>`` and exits 0, so the block goes on;
the test lists every such skip.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
SHELL_LANGUAGES = ("", "sh", "bash", "shell", "console")
TASK_S = "2"  # every task of a documented session, study or power run
# what the wrapper answers for what this machine cannot provide (regex on the refusal)
NOT_HERE = {
    "a gamepad": r"(?i)no gamepad|gamepad.*(not found|connected|no joystick)|joystick",
}
LOOK = "a look at devices this machine does not have"


@dataclass(frozen=True)
class Block:
    """One fenced shell block: where it is and its lines."""

    file: Path
    line: int  # of the opening fence, 1-based
    lines: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.file.relative_to(ROOT)}:{self.line}"

    def commands(self) -> list[list[str]]:
        """The ``xrm-teleop`` lines as argv (comments dropped)."""
        return [shlex.split(line, comments=True) for line in self.lines if is_command(line)]

    def script(self) -> str:
        """The block as a bash script: stops at the first line that fails, but for a look at
        this machine's devices (``ls /dev/...``), which has nothing to show here."""
        body = []
        for line in self.lines:
            line = line[2:] if line.startswith("$ ") else line
            if re.match(r"\s*ls\b.*/dev/", line):
                line = f"{line.split('#')[0].rstrip()} || echo 'DOC-SKIP: {LOOK}'"
            body.append(line)
        return "set -e\n" + "\n".join(body) + "\n"


def is_command(line: str) -> bool:
    line = line.strip()
    return (line[2:] if line.startswith("$ ") else line).startswith("xrm-teleop ")


def logical_lines(lines) -> tuple[str, ...]:
    """Lines as the shell reads them: one ending in a backslash goes on with the next."""
    out: list[str] = []
    pending = ""
    for line in lines:
        if line.endswith("\\"):
            pending += line[:-1]
            continue
        out.append(pending + line)
        pending = ""
    if pending:
        out.append(pending)
    return tuple(out)


def blocks() -> list[Block]:
    out = []
    for path in DOCS:
        lines = path.read_text(encoding="utf-8").splitlines()
        i = 0
        while i < len(lines):
            fence = re.match(r"^(\s*)```(\w*)\s*$", lines[i])
            if not fence:
                i += 1
                continue
            indent, language = len(fence.group(1)), fence.group(2)
            end = next(
                (j for j in range(i + 1, len(lines)) if lines[j].strip() == "```"), len(lines)
            )
            body = logical_lines(line[indent:] for line in lines[i + 1 : end])
            if language in SHELL_LANGUAGES and any(is_command(line) for line in body):
                out.append(Block(path, i + 1, body))
            i = end + 1
    return out


# ---- the wrapper: the documented command, shortly, against the emulators -------------------
def _set(argv: list[str], option: str, value: str) -> list[str]:
    """``option value`` in argv, replacing the value given (``--x v`` or ``--x=v``)."""
    out, skip = [], False
    for n, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word == option and n + 1 < len(argv):
            skip = True
            continue
        if word.startswith(option + "="):
            continue
        out.append(word)
    return [*out, option, value]


def short(argv: list[str], hardware: dict[str, str]) -> list[str]:
    """The documented command with short durations and the emulators' ports."""
    argv = [_port(word, hardware) for word in argv]
    command = argv[0] if argv else ""
    flags = set(argv)
    if command in ("session", "study", "power"):
        argv = _set(argv, "--task-seconds", TASK_S)
    if command == "power":
        argv = _set(argv, "--replicates", "2")
    if command == "sweep":
        argv = _set(argv, "--seconds", "2")
    if command == "calibrate" and "--arm" not in flags:  # the DI-149's seven steps, short
        argv = _set(_set(argv, "--seconds", "0.5"), "--sweep-seconds", "1.6")
    if command == "calibrate" and "--arm" in flags and "--check" not in flags:
        argv = _set(argv, "--range-seconds", "1")
    return argv


DASK_DOCUMENTED = "tcp://127.0.0.1:8786"  # the scheduler address the docs use


def _port(word: str, hardware: dict[str, str]) -> str:
    """A device the docs name (a placeholder or a typical port) -> its emulator here; the
    documented Dask scheduler -> the one the test started."""
    if word == DASK_DOCUMENTED and "dask" in hardware:
        return hardware["dask"]
    for kind in ("di149", "sleeve", "dxl"):
        for written in ("PORT", "/dev/ttyUSB0", "/dev/ttyACM0"):
            if word == f"{kind}:{written}" and kind in hardware:
                return f"{kind}:{hardware[kind]}"
    return word


def main(argv: list[str]) -> int:
    hardware = json.loads(os.environ.get("XRM_DOC_HARDWARE", "{}"))
    real = os.environ["XRM_DOC_REAL"]
    run = [real, *short(argv, hardware)]
    print("DOC-RUN: " + shlex.join(run[1:]), flush=True)
    if any(w == "gamepad" or w.startswith("gamepad:") for w in run):
        done = subprocess.run(run, stderr=subprocess.PIPE, text=True)
        sys.stderr.write(done.stderr)
        if done.returncode != 0 and re.search(NOT_HERE["a gamepad"], done.stderr):
            print("DOC-SKIP: a gamepad", flush=True)
            return 0
        return done.returncode
    if run[1:2] == ["view"] and "--print" not in run:
        return look_then_stop(run)
    return subprocess.run(run).returncode


def look_then_stop(run: list[str], look_s: float = 3.0, timeout_s: float = 60.0) -> int:
    """``view`` serves until Ctrl-C: as a person does, wait for the viewer to be up (its
    "web viewer:" / "opening" line), look for a moment, then Ctrl-C; view's normal end is 0."""
    proc = subprocess.Popen(run, stdout=subprocess.PIPE, text=True)
    up = threading.Event()

    def echo() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            if line.startswith(("web viewer:", "opening")):
                up.set()

    threading.Thread(target=echo, daemon=True).start()
    if up.wait(timeout_s):
        time.sleep(look_s)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        return 124


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
