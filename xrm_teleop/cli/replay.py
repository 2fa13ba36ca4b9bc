"""``xrm-teleop replay TRIAL``: evaluate logged predictions offline, re-learn with other settings.

Each of ``--alpha/--gamma/--lambda/--bins/--scale/--trace`` takes a comma list; every
combination is re-learned (see ``experiment.replay``).
"""

from __future__ import annotations

import argparse
import typing
from pathlib import Path
from typing import Any

from xrm_teleop.cli.args import input_file, listed, number, one_of, output_file, seconds, whole
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.experiment.recording import repair_trials
from xrm_teleop.experiment.replay import ReplayResult, fresh_path, plot, replay_trial
from xrm_teleop.predict.learner import Scale, TraceType
from xrm_teleop.reading import MAX_TABLE_BYTES, MAX_WEIGHTS_BYTES

# option -> the LearnerConfig field it varies
GRID_OPTIONS: dict[str, str] = {
    "alpha": "alpha",
    "gamma": "gamma",
    "lambda": "lambda_",
    "bins": "n_bins",
    "scale": "prediction_scale",
    "trace": "trace",
}
PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "trial",
        type=input_file("trial table", MAX_TABLE_BYTES, (".parquet",)),
        help="trial table (.parquet)",
    )
    parser.add_argument(
        "--alpha",
        type=listed(number(0, 1, "", "beyond 1 the TD update diverges"), "step sizes"),
        help="re-learn with these step sizes (comma list)",
    )
    parser.add_argument(
        "--gamma",
        type=listed(number(0, 0.999, "", "a horizon of at most 1000 ticks"), "discounts"),
        help="... discounts (comma list)",
    )
    parser.add_argument(
        "--lambda",
        dest="lambda_",
        type=listed(number(0, 1), "trace decays"),
        help="... trace decays (comma list)",
    )
    parser.add_argument(
        "--bins",
        type=listed(whole(1, 1024, "bins"), "bin counts"),
        help="... position bin counts (comma list)",
    )
    parser.add_argument(
        "--scale",
        type=listed(one_of(typing.get_args(Scale)), "prediction scales"),
        help="... prediction scales: sum, load (comma list)",
    )
    parser.add_argument(
        "--trace",
        type=listed(one_of(typing.get_args(TraceType)), "trace types"),
        help="... trace types: accumulating, replacing, true_online",
    )
    parser.add_argument(
        "--train",
        type=input_file("trial table", MAX_TABLE_BYTES, (".parquet",)),
        help="trial the variants re-learn from, then freeze (default: a sibling trial with "
        "learning rows if TRIAL has none, else TRIAL itself online); needs a variant option",
    )
    parser.add_argument(
        "--weights",
        type=input_file("weights", MAX_WEIGHTS_BYTES, (".npz",)),
        help="weights.npz to check a test task's logged predictions against (TRIAL without "
        "learning rows)",
    )
    parser.add_argument(
        "--threshold",
        type=number(0, 1e7, "", "above any load (1023) and any prediction with gamma <= 0.999"),
        help="feedback threshold on each row's prediction scale (default: logged, else 900"
        " on the sum scale, 900*(1-gamma) on the load scale)",
    )
    parser.add_argument(
        "--window", type=seconds(60), default=1.0, help="false-alarm window, s"
    )
    parser.add_argument(
        "--plot",
        type=output_file("plot", PLOT_SUFFIXES),
        help="PNG path (default: TRIAL.replay.png)",
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")


def grid_from_args(args: argparse.Namespace) -> dict[str, list[Any]]:
    """The re-learning grid (LearnerConfig field -> values) the command line asks for."""
    return {
        field: list(getattr(args, "lambda_" if option == "lambda" else option) or [])
        for option, field in GRID_OPTIONS.items()
    }


def print_result(result: ReplayResult) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if not console.is_terminal:  # piped to a file: don't squeeze the table into 80 columns
        console = Console(width=140)
    for warning in result.warnings:
        console.print(f"[yellow]{warning}", markup=True, highlight=False)
    table = Table(title=f"replay {result.trial.name}")
    table.add_column("run", no_wrap=True)
    for col in ("scale", "thresh", "rmse", "rmse all", "contacts", "warned", "lead s", "false"):
        table.add_column(col, justify="right")
    for run in result.runs:
        m = run.metrics
        table.add_row(
            run.label,
            run.config.prediction_scale,
            f"{m['threshold']:.1f}",
            f"{m['rmse']:.1f}",
            f"{m['rmse_all']:.1f}",
            str(m["contacts"]),
            str(m["warned"]),
            f"{m['lead_mean_s']:.2f}",
            str(m["false_alarms"]),
        )
    console.print(table)
    for note in result.notes:
        console.print(f"  {note}", markup=False)


def check_plot_path(plot_path: Path | None, no_plot: bool) -> None:
    """Refuse a --plot that cannot be written as asked, before any work is done."""
    if plot_path is None:
        return
    if no_plot:
        raise ConfigError("--plot and --no-plot contradict each other: give one of them")
    if plot_path.is_dir():
        raise ConfigError(f"--plot {plot_path}: is a folder; give a file such as replay.png")
    if plot_path.suffix.lower() not in PLOT_SUFFIXES:
        raise ConfigError(f"--plot {plot_path}: use a {', '.join(PLOT_SUFFIXES)} file name")
    if plot_path.exists():
        raise ConfigError(f"--plot {plot_path}: already exists and is never overwritten")


def run(args: argparse.Namespace) -> int:
    """Evaluate TRIAL's logged predictions and any re-learned variants; print and plot."""
    check_plot_path(args.plot, args.no_plot)
    grid = grid_from_args(args)
    if args.train and not any(grid.values()):
        raise ConfigError(
            "--train is the trial the variants re-learn from: give --alpha, --gamma, --lambda,"
            " --bins, --scale or --trace too"
        )
    repair_trials(Path(args.trial).parent)  # tables of a killed session, readable by all
    result = replay_trial(
        args.trial,
        grid,
        train_path=args.train,
        weights_path=args.weights,
        threshold=args.threshold,
        window_s=args.window,
    )
    print_result(result)
    if not args.no_plot:
        out = args.plot or fresh_path(args.trial.with_suffix(".replay.png"))
        try:
            plot(result, out)
        except OSError as exc:
            raise DataError(f"--plot {out}: cannot write it ({exc.strerror or exc})") from None
        print(f"  plot: {out}")
    return 0
