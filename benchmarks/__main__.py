"""`make bench`: run every benchmark section and print one table (figure, anchor, ratio).

    python -m benchmarks            # the full set (~5 minutes; the 20 Hz loop alone is 60 s)
    python -m benchmarks --quick    # one repeat each, 10 s + 3 s + 5 s real-time runs (~1.5 min)
    python -m benchmarks --only trial,learner

Each section runs in its own child process, so peak RSS figures do not mix and one section's
heap does not slow the next. Figures are medians of several runs; ratios compare figures
measured in the same run. Results also go to ``out/bench/results.json`` (with the machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .common import REPO, ChildFailed, Figure, info, machine, run_child

SECTIONS = (
    "trial", "stages", "memory", "learner", "flush", "realtime", "view", "live", "bus", "study"
)


def plan(args: argparse.Namespace) -> list[tuple[str, str, str, dict]]:
    """(section, module, function, kwargs) to run, in order."""
    quick = args.quick
    r = args.repeats
    return [
        ("trial", "bench_trial", "run", {"repeats": r or (1 if quick else 3)}),
        ("stages", "stages", "run", {"repeats": r or (1 if quick else 2)}),
        ("memory", "bench_trial", "one_trial", {}),
        ("learner", "bench_learner", "run", {"repeats": r or (3 if quick else 7)}),
        ("flush", "bench_flush", "run", {"repeats": r or (1 if quick else 3)}),
        (
            "realtime",
            "bench_realtime",
            "run",
            {"seconds_20hz": 10.0 if quick else 60.0, "seconds_200hz": 3.0 if quick else 10.0},
        ),
        # the 20 Hz loop without and with the PyBullet window (session --view), interleaved
        ("view", "bench_realtime", "run_view", {"seconds": 10.0 if quick else 30.0}),
        # the loop with the full recorder, without and with a live rerun view (2 x 30 s)
        ("live", "bench_live", "run", {"seconds": 10.0 if quick else 30.0}),
        ("bus", "bench_bus", "run", {"seconds": 5.0 if quick else 20.0}),
        ("study", "bench_study", "run", {"repeats": r or (1 if quick else 2)}),
    ]


def _fmt_value(f: Figure) -> str:
    v = f.value
    if f.unit == "B":
        return f"{v:,.0f}"
    if f.unit == "ticks":
        return f"{v:.0f}"
    if abs(v) >= 100:
        return f"{v:,.0f}"
    if abs(v) >= 10:
        return f"{v:.1f}"
    return f"{v:.3g}" if abs(v) >= 0.01 else f"{v:.2g}"


def print_table(figures: list[Figure], meta: dict, seconds: float) -> None:
    from rich.console import Console
    from rich.table import Table

    # never squeeze the table below 150 columns (logs, CI, narrow terminals)
    console = Console(width=max(150, Console().width))
    title = (
        f"xrm_teleop benchmarks: {meta['cpus']} CPUs ({meta['cpu_model']}), Python "
        f"{meta['python']}, pybullet {meta['pybullet']}, load {meta['load_average_at_start'][0]}"
    )
    table = Table(title=title, show_edge=False, pad_edge=False)
    table.add_column("figure", no_wrap=True)
    table.add_column("value", justify="right", no_wrap=True)
    table.add_column("unit", no_wrap=True)
    table.add_column("anchor")
    table.add_column("ratio", justify="right", no_wrap=True)
    table.add_column("verdict", no_wrap=True)
    table.add_column("note", style="dim")
    previous = None
    for f in figures:
        if f.section != previous:
            if previous is not None:
                table.add_section()
            table.add_row(f"[bold]{f.section}[/]")
            previous = f.section
        verdict = {"ok": "[green]ok[/]", "over": "[bold red]over[/]"}.get(f.verdict, f.verdict)
        ratio = "" if f.ratio is None else f"{f.ratio:.3g}"
        table.add_row(f.name, _fmt_value(f), f.unit, f.anchor, ratio, verdict, f.note)
    console.print(table)
    console.print(
        f"{len(figures)} figures in {seconds:.0f} s; values are medians, ratio = value / anchor. "
        "The headless target comparison is the first row: trial / 'bare, same motion'."
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--quick", action="store_true", help="one repeat, short real-time runs")
    parser.add_argument("--repeats", type=int, default=0, help="repeats per timed figure")
    parser.add_argument("--only", default="", help=f"comma list of sections: {', '.join(SECTIONS)}")
    parser.add_argument(
        "--json", type=Path, default=REPO / "out" / "bench" / "results.json", help="results file"
    )
    args = parser.parse_args(argv)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    unknown = only - set(SECTIONS)
    if unknown:
        parser.error(
            f"unknown section(s) {', '.join(sorted(unknown))}; choose from {', '.join(SECTIONS)}"
        )

    meta = machine()
    t_start = time.perf_counter()
    figures: list[Figure] = []
    failed = []
    loads: dict[str, float] = {}  # 1-min load average around each section
    for section, module, func, kwargs in plan(args):
        if only and section not in only:
            continue
        print(f"[bench] {section} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            result = run_child(module, func, kwargs)
        except (ChildFailed, OSError) as exc:
            failed.append(section)
            print(f"[bench] {section} FAILED: {exc}", file=sys.stderr)
            continue
        figures += result["figures"]
        loads[section] = max(result["load_before"], result["load_after"])
        if section == "trial":
            figures.append(
                info(
                    "memory",
                    "trial benchmark process: peak RSS",
                    result["peak_rss_mb"],
                    "MB",
                    "several trials, one after another",
                )
            )
        print(f"[bench] {section} done in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    seconds = time.perf_counter() - t_start
    if loads:
        figures.append(
            info(
                "machine",
                "load average (1 min), highest around a section",
                max(loads.values()),
                "",
                ", ".join(f"{k} {v:.2f}" for k, v in loads.items()) + f" ({meta['cpus']} CPUs)",
            )
        )
    order = {
        s: i
        for i, s in enumerate(
            (
                "headless trial",
                "stage shares",
                "recording",
                "learner",
                "real-time loop",
                "live view",
                "bus exchange",
                "study",
                "memory",
            )
        )
    }
    figures.sort(key=lambda f: order.get(f.section, 99))  # stable: keeps each section's order
    print_table(figures, meta, seconds)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "machine": meta,
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "quick": args.quick,
                "seconds": round(seconds, 1),
                "failed_sections": failed,
                "figures": [f.to_dict() for f in figures],
            },
            indent=2,
        )
    )
    print(f"results: {args.json}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
