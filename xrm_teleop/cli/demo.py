"""``xrm-teleop demo``: the main job on embedded defaults, headless, no hardware.

Runs the paper's whole experiment for the five default simulated subjects (full 5-minute
tasks, thresholds calibrated from each subject's training trial), analyses it, and prints
the key table, the calibrated thresholds beside the paper's, how far ahead of contact the
predictive cue comes against each subject's reaction time, and where everything is.
"""

from __future__ import annotations

import argparse
import glob
import statistics
import time
from pathlib import Path

from xrm_teleop.cli.args import TASK_SECONDS_MAX, output_folder, seconds, seed, workers
from xrm_teleop.experiment.protocol import load_protocol, with_task_seconds
from xrm_teleop.experiment.replay import predictive_lead
from xrm_teleop.experiment.study import find_profiles, fresh_out_dir, run_study
from xrm_teleop.paper import FEEDBACK_PREDICTIVE, FEEDBACK_REACTIVE, PAPER_THRESHOLDS
from xrm_teleop.subject import reaction_median_s


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=output_folder("output folder"),
        help="output folder (default out/demo-<UTC time>; never reused)",
    )
    parser.add_argument(
        "--task-seconds",
        type=seconds(TASK_SECONDS_MAX),
        help="shorter tasks for a quick look (default: the paper's 300 s)",
    )
    parser.add_argument("--seed", type=seed(), default=0)
    parser.add_argument("--workers", type=workers(), help="worker processes (default: all cores)")
    parser.add_argument("--no-rerun", action="store_true", help="skip the .rrd recordings")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from xrm_teleop.analysis import analyze_path, key_table

    console = Console()
    # --task-seconds under one tick is refused before the output folder exists
    protocol = with_task_seconds(load_protocol(None), args.task_seconds)
    profiles = find_profiles(None)
    out = fresh_out_dir(args.out, "demo")
    minutes = protocol.tasks[0].duration_s / 60
    console.print(
        f"[bold]In-silico study[/]: {len(profiles)} simulated subjects x "
        f"{len(protocol.tasks)} tasks of "
        f"{minutes:g} min, thresholds calibrated from training (the paper's method) -> {out}"
    )
    t0 = time.perf_counter()
    results = run_study(
        protocol,
        profiles,
        out,
        seed=args.seed,
        task_seconds=args.task_seconds,
        workers=args.workers,
        rerun=not args.no_rerun,
    )
    wall = time.perf_counter() - t0
    sim_s = sum(r.simulated_s for r in results)
    console.print(
        f"{sim_s / 60:.0f} simulated minutes in {wall:.0f} s ({sim_s / wall:.0f}x real time)"
    )

    analysis = analyze_path(out, out / "analysis")
    console.print(key_table(analysis))

    table = Table(title="Thresholds and predictive lead (per subject)")
    paper = PAPER_THRESHOLDS
    for col in (
        "subject",
        f"reactive (paper {paper[FEEDBACK_REACTIVE]:g})",
        f"predictive (paper {paper[FEEDBACK_PREDICTIVE]:g})",
        "lead before contact",
        "reaction time",
        "lead > RT",
    ):
        table.add_column(col, justify="right")
    leads, rts = [], []
    for r, (_, profile_path) in zip(results, profiles):
        info = predictive_lead(Path(r.folder))
        rt = reaction_median_s(profile_path)
        leads.append(info["lead_median_s"])
        rts.append(rt)
        cal = info["calibration"]
        table.add_row(
            r.job.subject,
            f"{cal.get('reactive', float('nan')):.0f}",
            f"{info['threshold']:.0f}",
            f"{info['lead_median_s']:.2f} s",
            f"{rt:.2f} s",
            "yes" if info["lead_median_s"] > rt else "no",
        )
    console.print(table)
    console.print(
        f"median lead {statistics.median(leads):.2f} s vs median reaction time "
        f"{statistics.median(rts):.2f} s (training approaches, frozen weights)"
    )
    rrds = sorted(glob.glob(str(out / "subjects" / "*" / "sessions" / "*" / "*.rrd")))
    console.print(f"report: {out / 'analysis' / 'report.md'}")
    if rrds:
        console.print(
            f"rerun recordings: {len(rrds)} in {out / 'subjects'} "
            f"(open one: xrm-teleop view {Path(rrds[0]).parent})"
        )
    return 0 if all(r.complete for r in results) else 1
