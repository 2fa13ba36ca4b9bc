"""This checkout against another one, back to back: the 5-minute trial of ``make bench``.

    python -m benchmarks.paired --base ../physics-base            # 15 alternating pairs
    python -m benchmarks.paired --base ../physics-base --pairs 31 --ticks 6000
    python -m benchmarks.paired --base ../physics-base --instructions --ticks 1200

Each run is a fresh interpreter in the checkout's own ``.venv`` timing one full-stage trial
(``bench_trial.timed_trial``: learner, predictive policy, null tactors, Parquet + .rrd), and
runs alternate base / this so that a change of machine load hits both alike. Printed: each
side's median and range of wall and CPU seconds, and the median and range of the per-pair
ratios (base / this: above 1 means this checkout is faster). ``--instructions`` instead
counts the instructions of the trial under valgrind's callgrind (a deterministic second
measure), per tick as the difference between a ``--ticks`` trial and a quarter-length one (so
imports and set-up cancel out). It counts the trial with the in-memory table instead of the
Parquet + .rrd recorder: the .rrd writer sends a batch every few seconds of wall time, so under
valgrind (~50x slower) a trial sends many more batches, and more again on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

CHILD = """
import json, sys, tempfile
from pathlib import Path
from benchmarks.bench_trial import timed_trial
from xrm_teleop.sim.arm import Arm
ticks, recorder = int(sys.argv[1]), sys.argv[2]
with tempfile.TemporaryDirectory() as tmp:
    arm = Arm()
    if ticks:
        sw, _ = timed_trial(arm, Path(tmp), "paired", recorder, ticks)
        print(json.dumps({"wall": sw.wall, "cpu": sw.cpu}))
    arm.close()
"""


def _python(tree: Path) -> str:
    exe = tree / ".venv" / "bin" / "python"
    if not exe.exists():
        raise SystemExit(f"{tree}: no .venv (run `make test` there once)")
    return str(exe)


def _env(tree: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.setdefault("SDL_VIDEODRIVER", "dummy")
    env.setdefault("SDL_AUDIODRIVER", "dummy")
    return env


def timed(tree: Path, ticks: int) -> dict:
    proc = subprocess.run(
        [_python(tree), "-c", CHILD, str(ticks), "trial"],
        cwd=tree,
        env=_env(tree),
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: trial failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def instructions(tree: Path, ticks: int) -> int:
    with tempfile.TemporaryDirectory(prefix="xrm-paired-") as tmp:
        proc = subprocess.run(
            [
                "valgrind",
                "--tool=callgrind",
                f"--callgrind-out-file={tmp}/cg.out",
                _python(tree),
                "-c",
                CHILD,
                str(ticks),
                "memory",  # the .rrd writer batches by wall time: slower runs, more batches
            ],
            cwd=tree,
            env=_env(tree),
            capture_output=True,
            text=True,
            check=False,
        )
    found = re.search(r"Collected : (\d+)", proc.stderr)
    if proc.returncode != 0 or not found:
        raise SystemExit(f"{tree}: callgrind run failed:\n{proc.stderr[-2000:]}")
    return int(found.group(1))


def _summary(values: list[float]) -> str:
    return f"median {statistics.median(values):.3f} (range {min(values):.3f}-{max(values):.3f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.paired", description=__doc__)
    parser.add_argument("--base", type=Path, required=True, help="the other checkout")
    parser.add_argument("--pairs", type=int, default=15)
    parser.add_argument("--ticks", type=int, default=6000, help="trial length (6000 = 5 min)")
    parser.add_argument("--instructions", action="store_true", help="callgrind counts instead")
    args = parser.parse_args(argv)
    base, this = args.base.resolve(), HERE
    load = os.getloadavg()
    print(f"base {base}, this {this}, {args.ticks} ticks, load {load[0]:.2f}", flush=True)
    if args.instructions:
        counts = {}
        short = args.ticks // 4
        for name, tree in (("base", base), ("this", this)):
            counts[name] = (instructions(tree, args.ticks) - instructions(tree, short)) / (
                args.ticks - short
            )
            print(f"{name}: {counts[name]:,.0f} instructions per tick", flush=True)
        print(f"ratio base / this: {counts['base'] / counts['this']:.3f}")
        return 0
    rows: dict[str, list[dict]] = {"base": [], "this": []}
    for i in range(args.pairs):
        # alternate which side goes first, so neither always follows the other
        order = (("base", base), ("this", this)) if i % 2 == 0 else (("this", this), ("base", base))
        for name, tree in order:
            rows[name].append(timed(tree, args.ticks))
        b, t = rows["base"][-1], rows["this"][-1]
        print(
            f"pair {i + 1:2d}: base {b['wall']:.3f} s (cpu {b['cpu']:.3f}), this "
            f"{t['wall']:.3f} s (cpu {t['cpu']:.3f}), ratio {b['wall'] / t['wall']:.3f}, "
            f"load {os.getloadavg()[0]:.2f}",
            flush=True,
        )
    for clock in ("wall", "cpu"):
        ratios = [b[clock] / t[clock] for b, t in zip(rows["base"], rows["this"])]
        print(
            f"{clock}: base {_summary([r[clock] for r in rows['base']])} s; this "
            f"{_summary([r[clock] for r in rows['this']])} s; base / this {_summary(ratios)}"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
