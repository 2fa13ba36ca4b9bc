"""Child process for the fault attacks (tests/test_faults_*.py): a real session, faults
injected at chosen moments. Not a test module (no test_ prefix).

    python tests/fault_child.py session SUBJECTS_DIR --fill-at N [--free-at M] [--seconds S]
        fills the disk holding SUBJECTS_DIR with a ballast file at the N-th control tick of
        the session (counting across tasks) and frees it at the M-th (never, if omitted)
        --kill-at NAME:N SIGKILLs the session itself at the N-th call of NAME: ``replace``
        (os.replace, before the rename), ``renamed`` (just after a rename, before what
        follows it), ``claim`` (a trial claiming its files: a task boundary);
        --kill-at tear:FILE:N SIGKILLs it half-way through its N-th write to a file whose
        name ends with FILE (``weights.npz.tmp``, ``events.jsonl``: a torn write)
    python tests/fault_child.py save WEIGHTS
        writes weights.npz over and over (for SIGKILL during Learner.save)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def fill(ballast: Path) -> None:
    """Write zeros until the disk says ENOSPC; keep the file (the disk stays full)."""
    with open(ballast, "wb", buffering=0) as fh:
        block = b"\0" * 65536
        try:
            while True:
                fh.write(block)
        except OSError:
            pass
        small = b"\0" * 512
        try:
            while True:
                fh.write(small)
        except OSError:
            pass


def kill_at(owner: object, name: str, n: int) -> None:
    """Replace ``owner.name`` by a wrapper that SIGKILLs this process at its n-th call."""
    import os
    import signal

    real = getattr(owner, name)
    calls = [0]

    def wrapper(*args, **kwargs):
        calls[0] += 1
        if calls[0] == n:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(*args, **kwargs)

    setattr(owner, name, wrapper)


def tear_at(suffix: str, n: int) -> None:
    """SIGKILL this process half-way through the n-th write to a file ending in ``suffix``."""
    import os
    import signal

    import xrm_teleop.durable as durable

    real = durable.write_all
    calls = [0]

    def write_all(fd, data):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = ""
        if target.endswith(suffix):
            calls[0] += 1
            if calls[0] == n:
                view = memoryview(data)
                os.write(fd, view[: max(1, len(view) // 2)])
                os.kill(os.getpid(), signal.SIGKILL)
        real(fd, data)

    durable.write_all = write_all


def arm_kill(spec: str) -> None:
    import os

    import xrm_teleop.durable as durable
    from xrm_teleop.experiment.recording import TrialRecorder

    if spec.startswith("tear:"):
        _, suffix, n = spec.split(":")
        tear_at(suffix, int(n))
        return
    name, _, n = spec.partition(":")
    owner, attr = {
        "replace": (os, "replace"),
        "renamed": (durable, "fsync_dir"),
        "claim": (TrialRecorder, "_claim"),
    }[name]
    kill_at(owner, attr, int(n))


def run_session(args: argparse.Namespace) -> int:
    import xrm_teleop.experiment.folders as folders

    folders.MIN_FREE_BYTES = 0  # the disk is tiny on purpose
    from xrm_teleop.experiment.session import Session, SessionOptions

    subjects = Path(args.dir)
    ballast = subjects.parent / "ballast"
    ticks = [0]

    def poll() -> None:
        ticks[0] += 1
        if ticks[0] == args.fill_at:
            fill(ballast)
            print(f"FILLED at {ticks[0]}", flush=True)
        if ticks[0] == args.free_at:
            ballast.unlink()
            print(f"FREED at {ticks[0]}", flush=True)

    session = Session(
        SessionOptions(
            subject="S01",
            input_spec="sim:sim-01",
            subjects_dir=subjects,
            clock="fast",
            non_interactive=True,
            task_seconds=args.seconds,
            rerun=not args.no_rerun,
        )
    )
    session.control.poll = poll
    if args.kill_at:
        arm_kill(args.kill_at)
    result = session.run()
    print(f"COMPLETE {result.complete}", flush=True)
    print(f"TRIALS {[t.task for t in result.trials]}", flush=True)
    print(f"UNWRITTEN {[p.name for p in result.unwritten]}", flush=True)
    for t in result.trials:  # what the end of a session lists (cli.session): on disk only
        if t.disk_rows is not None:
            print(f"LISTED {t.parquet.name} {t.disk_rows} {t.disk_complete}", flush=True)
    return 0 if result.complete else 1


def run_save(args: argparse.Namespace) -> int:
    from xrm_teleop.predict.learner import Learner, LearnerConfig

    learner = Learner(LearnerConfig(per_joint=True))
    print("ready", flush=True)
    while True:
        learner.save(Path(args.dir), subject="S01", padding="x" * 200_000)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("what", choices=["session", "save"])
    parser.add_argument("dir")
    parser.add_argument("--fill-at", type=int, default=-1)
    parser.add_argument("--free-at", type=int, default=-1)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--no-rerun", action="store_true")
    parser.add_argument("--kill-at", default="")
    args = parser.parse_args()
    return run_session(args) if args.what == "session" else run_save(args)


if __name__ == "__main__":
    sys.exit(main())
