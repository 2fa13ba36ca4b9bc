"""Runs ``xrm_teleop.cli.main(argv)`` in a forked child, one command line per request.

``tests/test_hostile_options.py`` starts this once: the package is imported here, in a fresh
single-threaded process (forking pytest itself would copy whatever locks its other threads
hold), and each command line then runs in a child forked from it in a few milliseconds. The
child is in its own process group, so a command that hangs (or starts workers) is killed whole.

Protocol: one JSON object per line on stdin, ``{"argv": [...], "cwd": "...", "timeout": s}``;
one per line on stdout, ``{"code": int|null, "stderr": "...", "seconds": s, "hung": bool}``.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import sys
import time


def _child(argv: list[str], cwd: str, err_fd: int) -> None:
    os.setpgid(0, 0)
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(null, 0)  # a prompt reads end-of-file at once; nothing waits on a person
    os.dup2(null, 1)
    os.dup2(err_fd, 2)
    sys.stdin = open(0, closefd=False)  # noqa: SIM115
    sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
    sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
    code = 1
    try:
        os.chdir(cwd)
        from xrm_teleop.cli import main

        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - the test looks for this very traceback
        import traceback

        traceback.print_exc()
        code = 70
    finally:
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(code if isinstance(code, int) else 1)


def run_one(argv: list[str], cwd: str, timeout: float) -> dict:
    read_fd, write_fd = os.pipe()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        _child(argv, cwd, write_fd)
    os.close(write_fd)
    chunks: list[bytes] = []
    hung = False
    deadline = t0 + timeout
    open_pipe = True
    status = None
    while True:
        if open_pipe:
            ready, _, _ = select.select([read_fd], [], [], 0.05)
            if ready:
                data = os.read(read_fd, 65536)
                if data:
                    chunks.append(data)
                else:
                    open_pipe = False
        done, status = os.waitpid(pid, os.WNOHANG)
        if done and not open_pipe:
            break
        if done and open_pipe:  # exited; a grandchild may still hold the pipe
            ready, _, _ = select.select([read_fd], [], [], 0.2)
            if ready and (data := os.read(read_fd, 65536)):
                chunks.append(data)
                continue
            break
        if time.monotonic() > deadline:
            hung = True
            break
        if not open_pipe:
            time.sleep(0.01)
    seconds = time.monotonic() - t0
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)  # anything left of it: workers, a hung child
    if status is None or hung:
        _, status = os.waitpid(pid, 0)
    os.close(read_fd)
    code = os.waitstatus_to_exitcode(status) if not hung else None
    return {
        "code": code,
        "stderr": b"".join(chunks).decode("utf-8", "replace"),
        "seconds": seconds,
        "hung": hung,
    }


def main() -> None:
    # what the commands import, once: each fork then starts warm
    import numpy  # noqa: F401
    import pyarrow.parquet  # noqa: F401

    from xrm_teleop.cli import build_parser

    build_parser()
    import xrm_teleop.experiment.session  # noqa: F401
    import xrm_teleop.experiment.study  # noqa: F401

    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        reply = run_one(request["argv"], request["cwd"], request.get("timeout", 30.0))
        print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    main()
