"""The ``analyze`` subcommand: ``xrm-teleop analyze PATH [--out DIR] ...``."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

from xrm_teleop.analysis.metrics import MetricsConfig
from xrm_teleop.analysis.report import analyze_path, comparison_line, key_rows
from xrm_teleop.analysis.result import AnalysisResult
from xrm_teleop.analysis.stats import KEY_COMPARISON
from xrm_teleop.cli.args import input_path, name, output_folder, seconds
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.experiment.recording import repair_trials


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``analyze``."""
    parser.add_argument(
        "path",
        type=input_path("trial table or folder", (".parquet",)),
        help="a trial file (.parquet), a session folder, a subject folder, or a folder holding "
        "subject folders (e.g. subjects/ or a study output folder)",
    )
    parser.add_argument(
        "--out",
        type=output_folder("output folder"),
        default=None,
        help="output folder (default: PATH/analysis; never silently overwritten)",
    )
    parser.add_argument(
        "--force", action="store_true", help="write into --out even if it already holds a report"
    )
    parser.add_argument(
        "--all-sessions",
        action="store_true",
        help="use every session of each subject (default: the latest only)",
    )
    parser.add_argument(
        "--include-incomplete",
        action="store_true",
        help="also analyse trials marked complete=false",
    )
    parser.add_argument(
        "--subject",
        type=name("subject ID"),
        default=None,
        help="subject shown in the single-subject figure",
    )
    parser.add_argument(
        "--lead-window-s",
        type=seconds(60, "a cue this long before a contact is not its warning"),
        default=MetricsConfig.lead_window_s,
        help="look-back for the cue before a contact onset, s (default %(default)s)",
    )
    parser.add_argument(
        "--false-alarm-window-s",
        type=seconds(60),
        default=MetricsConfig.false_alarm_window_s,
        help="a cue not followed by contact within this is a false alarm, s (default %(default)s)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def print_result(result: AnalysisResult, console: Console | None = None) -> None:
    """The key table, skipped trials and where the report is, for a terminal."""
    console = console or Console()
    table = Table(title="Summed shoulder load per condition (per-subject means)")
    table.add_column("condition")
    table.add_column("n", justify="right")
    table.add_column("mean", justify="right")
    table.add_column("sd", justify="right")
    for row in key_rows(result):
        table.add_row(*row)
    console.print(table)
    console.print(comparison_line(result))
    test = result.stats.comparison(*KEY_COMPARISON)
    if test is not None and test.n >= 1 and test.min_possible_wilcoxon_p > 0.05:
        console.print(
            f"[yellow]note:[/] with n = {test.wilcoxon_n_nonzero} the Wilcoxon test "
            f"cannot give p below {test.min_possible_wilcoxon_p:.4g}"
        )
    for label, faults in result.device_faults.items():
        console.print(f"[red]device fault[/] in {label}: {'; '.join(faults)}")
    for s in result.skipped:
        console.print(f"[yellow]skipped[/] {s.path}: {s.reason}")
    if result.report_path is not None:
        console.print(f"report: {result.report_path}")


def report_repairs(repaired: list[Path]) -> None:
    """One line per trial table a killed run left as a journal, now plain Parquet."""
    for path in repaired:
        print(f"repaired {path} (a killed trial: every flushed tick kept, incomplete)")


def run(args: argparse.Namespace) -> int:
    """Run ``analyze``; data problems raise XrmError (DataError) with what to do next."""
    if args.subject and args.no_figures:
        raise ConfigError("--subject picks the single-subject figure: not with --no-figures")
    config = MetricsConfig(
        lead_window_s=args.lead_window_s, false_alarm_window_s=args.false_alarm_window_s
    )
    config.validate()
    report_repairs(repair_trials(args.path))
    try:
        result = analyze_path(
            args.path,
            args.out,
            all_sessions=args.all_sessions,
            include_incomplete=args.include_incomplete,
            force=args.force,
            config=config,
            subject=args.subject,
            figures=not args.no_figures,
        )
    except OSError as exc:  # the report's folder or files could not be written
        where = exc.filename or args.out or args.path
        raise DataError(f"--out {where}: cannot write the report ({exc.strerror or exc})") from None
    print_result(result)
    return 0
