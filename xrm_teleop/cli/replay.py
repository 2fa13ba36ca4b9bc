"""``xrm-teleop replay TRIAL``: evaluate logged predictions offline, re-learn with other settings.

Each of ``--alpha/--gamma/--lambda/--bins/--scale/--trace`` takes a comma list; every
combination is re-learned (see ``experiment.replay``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from xrm_teleop.cli.args import seconds
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.experiment.recording import repair_trials
from xrm_teleop.experiment.replay import ReplayResult, fresh_path, plot, replay_trial

# option -> (LearnerConfig field, type of each value)
GRID_OPTIONS: dict[str, tuple[str, type]] = {
    "alpha": ("alpha", float),
    "gamma": ("gamma", float),
    "lambda": ("lambda_", float),
    "bins": ("n_bins", int),
    "scale": ("prediction_scale", str),
    "trace": ("trace", str),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trial", type=Path, help="trial table (.parquet)")
    parser.add_argument("--alpha", help="re-learn with these step sizes (comma list)")
    parser.add_argument("--gamma", help="... discounts (comma list)")
    parser.add_argument("--lambda", dest="lambda_", help="... trace decays (comma list)")
    parser.add_argument("--bins", help="... position bin counts (comma list)")
    parser.add_argument("--scale", help="... prediction scales: sum, load (comma list)")
    parser.add_argument("--trace", help="... trace types: accumulating, replacing, true_online")
    parser.add_argument(
        "--train",
        type=Path,
        help="trial to re-learn from, then freeze (default: a sibling trial with learning"
        " rows if TRIAL has none, else TRIAL itself online)",
    )
    parser.add_argument("--weights", type=Path, help="weights.npz to check test-task predictions")
    parser.add_argument(
        "--threshold",
        type=float,
        help="feedback threshold on each row's prediction scale (default: logged, else 900"
        " on the sum scale, 900*(1-gamma) on the load scale)",
    )
    parser.add_argument("--window", type=seconds, default=1.0, help="false-alarm window, s")
    parser.add_argument("--plot", type=Path, help="PNG path (default: TRIAL.replay.png)")
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")


def _comma_list(text: str | None, kind: type, option: str) -> list[Any]:
    if text is None:
        return []
    try:
        return [kind(v.strip()) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--{option}: {text!r} is not a comma list of {kind.__name__}") from None


def grid_from_args(args: argparse.Namespace) -> dict[str, list[Any]]:
    """The re-learning grid (LearnerConfig field -> values) the command line asks for."""
    grid = {}
    for option, (name, kind) in GRID_OPTIONS.items():
        text = getattr(args, "lambda_" if option == "lambda" else option)
        grid[name] = _comma_list(text, kind, option)
    return grid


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


PLOT_SUFFIXES = (".png", ".svg", ".pdf")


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
    repair_trials(Path(args.trial).parent)  # tables of a killed session, readable by all
    result = replay_trial(
        args.trial,
        grid_from_args(args),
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
