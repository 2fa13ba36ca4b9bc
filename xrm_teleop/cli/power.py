"""``xrm-teleop power``: how many subjects a study needs (power against n, by simulation)."""

from __future__ import annotations

import argparse
from pathlib import Path

from xrm_teleop.assets import protocol_option_help
from xrm_teleop.cli.args import (
    TASK_SECONDS_MAX,
    input_path,
    listed,
    number,
    output_folder,
    protocol_spec,
    seconds,
    seed,
    text,
    whole,
    workers,
)
from xrm_teleop.errors import ConfigError

_sizes = listed(whole(2, 200, "subjects"), "study sizes (e.g. 3,5,8,12)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--n",
        dest="ns",
        type=_sizes,
        default=(3, 5, 8, 12),
        help="subjects per study, comma list (default 3,5,8,12)",
    )
    parser.add_argument(
        "--replicates",
        type=whole(1, 10_000, "studies"),
        default=20,
        help="independent studies per n (default 20)",
    )
    parser.add_argument(
        "--task-seconds",
        type=seconds(TASK_SECONDS_MAX),
        help="shorter tasks for a quick look (default: 300 s)",
    )
    parser.add_argument(
        "--alpha",
        type=number(0, 1, lo_open=True, hi_open=True),
        default=0.05,
        help="significance level",
    )
    parser.add_argument("--seed", type=seed(), default=0, help="every study's seeds derive from it")
    parser.add_argument(
        "--protocol",
        type=protocol_spec,
        help=protocol_option_help("the study's, as in the demo"),
    )
    parser.add_argument(
        "--out",
        type=output_folder("output folder"),
        help="output folder (default out/power-<UTC time>; never reused)",
    )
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
        "--resume",
        type=input_path("the folder of an interrupted power run"),
        metavar="OUT",
        help="run the replicate studies an interrupted power run in OUT did not finish; its "
        "other settings come from OUT/plan.json",
    )
    parser.add_argument(
        "--keep-sessions",
        action="store_true",
        help="keep every study's trial tables (about 1.8 MB per simulated session)",
    )


POWER_OWN = ("protocol", "task_seconds", "out", "keep_sessions")


def run(args: argparse.Namespace) -> int:
    from xrm_teleop.cli.study import check_resume_alone, stopped
    from xrm_teleop.experiment.study import StudyStopped

    try:
        if args.resume:
            check_resume_alone(args, POWER_OWN)
            if (args.ns, args.replicates, args.alpha) != ((3, 5, 8, 12), 20, 0.05):
                raise ConfigError(
                    "--resume takes every setting from the folder's plan.json: drop "
                    "--n/--replicates/--alpha (only --workers and --dask may be given)"
                )
            from xrm_teleop.experiment.power import resume_power

            result = resume_power(
                args.resume, workers=args.workers, dask_address=args.dask_address
            )
            return report(result, args.resume)
        return _run(args)
    except StudyStopped as stop:
        return stopped(stop)


def _run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from xrm_teleop.experiment.power import PowerConfig, run_power
    from xrm_teleop.experiment.protocol import load_protocol, with_task_seconds
    from xrm_teleop.experiment.study import check_dask_address, fresh_out_dir

    config = PowerConfig(
        ns=tuple(args.ns),
        replicates=args.replicates,
        seed=args.seed,
        task_seconds=args.task_seconds,
        alpha=args.alpha,
        keep_sessions=args.keep_sessions,
    )
    try:
        config.validate()
    except ConfigError as exc:
        raise ConfigError(f"--{str(exc).replace('_', '-')}") from None
    # a --task-seconds under one tick passes config.validate (> 0): refused before --out exists
    protocol = with_task_seconds(load_protocol(args.protocol), config.task_seconds)
    if args.dask_address:
        if args.workers:
            raise ConfigError("--workers is the number of local processes: not with --dask")
        check_dask_address(args.dask_address)  # before --out exists
    out = fresh_out_dir(args.out, "power")
    console = Console()
    console.print(
        f"[bold]Study power[/]: {config.replicates} studies for each n in "
        f"{', '.join(map(str, config.ns))} ({config.replicates * sum(config.ns)} simulated "
        f"sessions) -> {out}"
    )
    result = run_power(protocol, config, out, workers=args.workers, dask_address=args.dask_address)
    return report(result, out)


def report(result, out: Path) -> int:
    """The power table and the files, after a whole (or resumed) run."""
    from rich.console import Console
    from rich.table import Table

    from xrm_teleop.experiment.power import write_outputs

    config = result.config
    console = Console()
    if not result.outcomes:
        console.print("[red]no study finished[/]:\n  " + "\n  ".join(result.failures))
        return 1
    files = write_outputs(result, out)
    table = Table(title=f"Power (fraction of studies with p < {config.alpha:g})")
    for col in ("n", "comparison", "t-test", "Wilcoxon", "d_z median", "all lower"):
        table.add_column(col, justify="right")
    for r in result.rows:
        table.add_row(
            str(r["n"]),
            r["comparison"].replace("_", " "),
            f"{r['power_t']:.2f}",
            f"{r['power_wilcoxon']:.2f}",
            f"{r['d_z_median']:.2f}",
            f"{r['all_subjects_lower']:.2f}",
        )
    console.print(table)
    console.print(
        f"{len(result.outcomes)} studies, {result.simulated_s / 3600:.1f} simulated hours in "
        f"{result.wall_s:.0f} s on {result.workers}"
    )
    for name, path in files.items():
        console.print(f"{name}: {path}")
    for failure in result.failures:
        console.print(f"[red]failed[/]: {failure}")
    incomplete = any(not o.complete for o in result.outcomes)
    return 1 if result.failures or incomplete else 0
