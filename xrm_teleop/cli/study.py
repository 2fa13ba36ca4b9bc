"""``xrm-teleop study``: the protocol for N simulated subjects in parallel, or a parameter grid."""

from __future__ import annotations

import argparse
import contextlib
import shlex
import time
from pathlib import Path

from xrm_teleop.assets import protocol_option_help
from xrm_teleop.cli.args import (
    TASK_SECONDS_MAX,
    input_path,
    name,
    output_folder,
    protocol_spec,
    seconds,
    seed,
    text,
    whole,
    workers,
)
from xrm_teleop.experiment.protocol import load_protocol, with_task_seconds
from xrm_teleop.experiment.study import (
    GRID_AXES,
    apply_point,
    check_dask_address,
    find_profiles,
    fresh_out_dir,
    grid_points,
    label_of,
    parse_grid,
    run_grid,
    run_study,
    with_generated_profiles,
    write_csv,
)


# ---- `xrm-teleop study` -------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--subjects",
        type=text("subject list", "sim-01,sim-02"),
        help="comma list of profile names or profile.toml paths (default sim-01..sim-05)",
    )
    parser.add_argument(
        "--n",
        type=whole(1, 1000, "subjects", "a simulated study of up to a thousand subjects"),
        help="N subjects: the first N bundled profiles, and beyond five, "
        "new ones drawn (seeded) within the bundled profiles' parameter ranges",
    )
    parser.add_argument(
        "--protocol",
        type=protocol_spec,
        help=protocol_option_help(),
    )
    parser.add_argument(
        "--task-seconds", type=seconds(TASK_SECONDS_MAX), help="override every task's duration (s)"
    )
    parser.add_argument(
        "--out",
        type=output_folder("output folder"),
        help="output folder (default out/study-<UTC time>; never reused)",
    )
    parser.add_argument("--seed", type=seed(), default=0)
    parser.add_argument(
        "--workers", type=workers(), help="local worker processes (default: all cores)"
    )
    parser.add_argument(
        "--dask",
        dest="dask_address",
        type=text("Dask address", "tcp://127.0.0.1:8786"),
        help="run on a Dask cluster at this address",
    )
    parser.add_argument(
        "--grid",
        type=text("grid axis", "alpha=0.05,0.1"),
        action="append",
        default=[],
        help=f"grid axis NAME=V1,V2 (repeatable); NAME in {', '.join(GRID_AXES)}",
    )
    parser.add_argument("--no-rerun", action="store_true", help="skip .rrd recordings")
    parser.add_argument(
        "--live",
        metavar="SUBJECT",
        type=name("subject ID"),
        help="watch this subject's session in rerun while it runs (a viewer window with a "
        "display, else a web viewer on 127.0.0.1 whose URL is printed)",
    )
    parser.add_argument("--no-analysis", action="store_true")
    parser.add_argument(
        "--resume",
        type=input_path("the folder of an interrupted study"),
        metavar="OUT",
        help="run what an interrupted study in OUT did not complete (same seeds, same folder), "
        "then its analysis; its other settings come from OUT/plan.json",
    )


def run(args: argparse.Namespace) -> int:
    from xrm_teleop.errors import ConfigError
    from xrm_teleop.experiment.study import StudyStopped
    from xrm_teleop.experiment.viewer import live_viewer

    if args.resume:
        check_resume_alone(args)
    if args.live and (args.grid or args.no_rerun):
        raise ConfigError(
            "--live watches one subject's rerun recording: not with --grid/--no-rerun"
        )
    try:
        with live_viewer("auto" if args.live else None) as live:
            return _resume(args) if args.resume else _run(args, live)
    except StudyStopped as stop:
        return stopped(stop)


RESUME_OWN = ("subjects", "n", "protocol", "task_seconds", "out", "grid", "live")


def check_resume_alone(args: argparse.Namespace, own: tuple[str, ...] = RESUME_OWN) -> None:
    """--resume takes the run's settings from its folder: other settings are refused, not
    silently ignored (--workers and --dask say where it runs, and may be given)."""
    from xrm_teleop.errors import ConfigError

    given = [name for name in own if getattr(args, name, None) not in (None, [], False)]
    if getattr(args, "seed", 0) not in (0, None):
        given.append("seed")
    if getattr(args, "no_rerun", False):
        given.append("no_rerun")
    if given:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        raise ConfigError(
            f"--resume takes every setting from the folder's plan.json: drop {flags} "
            "(only --workers and --dask may be given)"
        )


def stopped(stop) -> int:
    """A stopped study or power run: what is done, and the line that resumes it (stderr and
    ``<out>/resume.txt``); the exit status of the signal."""
    from xrm_teleop import stops
    from xrm_teleop.durable import atomic_write
    from xrm_teleop.experiment.session import command_prefix
    from xrm_teleop.experiment.study import RESUME_FILE

    what = "replicate studies" if stop.command == "power" else "sessions"
    hint = stop.summary(what)
    if stop.out is not None:
        line = shlex.join([*command_prefix(), stop.command, "--resume", str(stop.out.resolve())])
        hint += f"\nTo resume (runs what is not complete, into the same folder):\n  {line}"
        with contextlib.suppress(OSError):
            atomic_write(stop.out / RESUME_FILE, (hint + "\n").encode())
    stops.say(hint)
    return stops.signal_exit(stop.signum)


def check_live_subject(live: str, profiles, n: int | None, seed: int) -> None:
    """``--live SUBJECT`` names one of the study's subjects (checked before --out exists)."""
    from xrm_teleop.errors import ConfigError
    from xrm_teleop.subject import load_profile, sample_profiles

    names = [name for name, _ in profiles[: n or len(profiles)]]
    if n and n > len(profiles):
        base = [load_profile(path) for _, path in profiles]
        names += [p.id for p in sample_profiles(n - len(profiles), seed, base)]
    if live not in names:
        raise ConfigError(
            f"--live {live}: not one of this study's subjects ({', '.join(names[:8])}"
            + (", ..." if len(names) > 8 else "")
            + ")"
        )


def _run(args: argparse.Namespace, live) -> int:
    from xrm_teleop.errors import ConfigError

    protocol = load_protocol(args.protocol)
    names = args.subjects.split(",") if args.subjects else None
    profiles = find_profiles(names)
    # every argument checked before the output folder exists
    protocol = with_task_seconds(protocol, args.task_seconds)
    grid = parse_grid(args.grid) if args.grid else None
    for point in grid_points(grid) if grid else ():
        try:  # a bad grid value is named now, not in a worker
            apply_point(protocol, point)
        except ConfigError as exc:
            raise ConfigError(f"--grid {label_of(point)}: {exc}") from None
    if args.dask_address:
        if args.workers:
            raise ConfigError("--workers is the number of local processes: not with --dask")
        check_dask_address(args.dask_address)
    if args.grid and args.no_analysis:
        raise ConfigError("--no-analysis: a grid's table is its analysis (grid.csv)")
    if args.live:
        check_live_subject(args.live, profiles, args.n, args.seed)
    out = fresh_out_dir(args.out, "grid" if args.grid else "study")
    if args.n:
        profiles = with_generated_profiles(profiles, args.n, args.seed, out / "profiles")
    t0 = time.perf_counter()
    if grid is not None:
        run_grid(
            protocol,
            grid,
            profiles,
            out,
            seed=args.seed,
            task_seconds=args.task_seconds,
            workers=args.workers,
            dask_address=args.dask_address,
        )
        return _grid_table(out, grid, len(profiles))
    results = run_study(
        protocol,
        profiles,
        out,
        seed=args.seed,
        task_seconds=args.task_seconds,
        workers=args.workers,
        dask_address=args.dask_address,
        rerun=not args.no_rerun,
        live_subject=args.live,
        live_url=live.url if live else "",
    )
    return _study_report(out, results, time.perf_counter() - t0, args.no_analysis)


def _resume(args: argparse.Namespace) -> int:
    """``--resume OUT``: the jobs that did not complete, then what the first run would have
    done after them (the analysis, or the grid table)."""
    from xrm_teleop.experiment.study import resume_study

    out = Path(args.resume)
    if args.dask_address:
        check_dask_address(args.dask_address)
    t0 = time.perf_counter()
    plan, results = resume_study(out, workers=args.workers, dask_address=args.dask_address)
    if plan.get("grid"):
        return _grid_table(out, plan["grid"], len({r.job.subject for r in results}))
    return _study_report(out, results, time.perf_counter() - t0, args.no_analysis)


def _grid_table(out: Path, grid: dict, n_subjects: int) -> int:
    from rich.console import Console
    from rich.table import Table

    from xrm_teleop.experiment.study import grid_rows

    rows = grid_rows(out, grid)
    console = Console()
    table = Table(title=f"Parameter grid ({n_subjects} subjects per point)")
    for key in rows[0]:
        table.add_column(key, justify="right")
    for row in rows:
        table.add_row(*(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()))
    console.print(table)
    write_csv(out / "grid.csv", rows)
    console.print(f"grid table: {out / 'grid.csv'}")
    return 0


def _study_report(out: Path, results, wall: float, no_analysis: bool) -> int:
    from rich.console import Console

    console = Console()
    sim_s = sum(r.simulated_s for r in results)
    console.print(
        f"{len(results)} sessions, {sim_s / 60:.0f} simulated minutes in {wall:.1f} s "
        f"({sim_s / max(wall, 1e-9):.0f} simulated s per wall s); data in {out / 'subjects'}"
    )
    if not no_analysis:
        from xrm_teleop.analysis import analyze_path, key_table

        analysis = analyze_path(out, out / "analysis")
        console.print(key_table(analysis))
        console.print(f"report: {out / 'analysis' / 'report.md'}")
    return 0 if all(r.complete for r in results) else 1
