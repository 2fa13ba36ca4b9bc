"""``xrm-teleop session``: one subject, the protocol's tasks, at the experimenter console."""

from __future__ import annotations

import sys
from pathlib import Path

from xrm_teleop import stops
from xrm_teleop.assets import protocol_option_help
from xrm_teleop.cli.args import (
    TASK_SECONDS_MAX,
    input_file,
    input_spec,
    listed,
    name,
    one_of,
    output_folder,
    protocol_spec,
    seconds,
    seed,
    tactor_spec,
    whole,
)
from xrm_teleop.cli.arm_option import add_arm_arguments, run_check, wants_check
from xrm_teleop.experiment.rerun_log import LiveTarget
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.paper import ALL_TASKS
from xrm_teleop.reading import MAX_TOML_BYTES, MAX_WEIGHTS_BYTES  # noqa: F401


# ---- `xrm-teleop session` ---------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument(
        "--subject",
        required=True,
        type=name("subject ID"),
        help="pseudonymous subject ID (letters, digits, - and _)",
    )
    parser.add_argument(
        "--input",
        dest="input_spec",
        type=input_spec(),
        default="keyboard",
        help="keyboard (keys in this terminal) | keyboard:window | gamepad | di149[:PORT] | "
        "recorded:TRIAL.parquet | sim[:PROFILE] (default keyboard)",
    )
    parser.add_argument(
        "--tactors",
        dest="tactor_spec",
        type=tactor_spec,
        default="none",
        help="comma list of audio, rumble, sleeve[:PORT], none",
    )
    parser.add_argument(
        "--protocol",
        dest="protocol_path",
        type=protocol_spec,
        help=protocol_option_help(),
    )
    parser.add_argument(
        "--subjects-dir", type=output_folder("subjects folder"), default=Path("subjects")
    )
    parser.add_argument("--seed", type=seed(), default=0)
    parser.add_argument(
        "--clock",
        choices=("realtime", "fast"),
        help="default: real time with a person or hardware in the loop, else fast",
    )
    parser.add_argument(
        "--non-interactive", action="store_true", help="start tasks one after another, no keys"
    )
    parser.add_argument(
        "--task-seconds",
        type=seconds(TASK_SECONDS_MAX),
        help="override every task's duration (s)",
    )
    parser.add_argument(
        "--tasks",
        type=listed(one_of(ALL_TASKS), "task kinds"),
        help=f"run only these task kinds, comma separated (e.g. to resume): {', '.join(ALL_TASKS)}",
    )
    parser.add_argument(
        "--weights",
        type=input_file("weights", MAX_WEIGHTS_BYTES, (".npz",)),
        help="trained weights.npz to start from (e.g. to resume)",
    )
    parser.add_argument(
        "--view",
        action="store_true",
        help="live PyBullet view for the experimenter (needs a display)",
    )
    parser.add_argument(
        "--no-rerun", action="store_true", help="skip the .rrd recordings (Parquet only)"
    )
    parser.add_argument(
        "--live",
        nargs="?",
        const="auto",
        choices=("auto", "native", "web"),
        help="watch each trial in rerun while it is recorded: a viewer window with a display, "
        "else (or with `web`) a web viewer on 127.0.0.1 whose URL is printed",
    )
    parser.add_argument(
        "--rig",
        type=input_file("rig", MAX_TOML_BYTES),
        help="device settings TOML: [gamepad] [di149] [keyboard] [sleeve] [audio] [rumble] [arm]",
    )
    parser.add_argument(
        "--order-index",
        type=whole(0, 100_000),
        help="subject's place in the counterbalancing (default: from the ID)",
    )
    add_arm_arguments(parser)  # --arm sim|dxl:PORT, --baud, --check


def run(args) -> int:
    from xrm_teleop.errors import ConfigError
    from xrm_teleop.experiment.viewer import live_viewer

    if args.live and args.no_rerun:
        raise ConfigError("--live streams the rerun recording: drop --no-rerun")
    with live_viewer(args.live) as live:
        return _run(args, live)


def session_options(args, live: LiveTarget | None = None) -> SessionOptions:
    """The session these options ask for (a resume line parses back to the same one)."""
    return SessionOptions(
        subject=args.subject,
        input_spec=args.input_spec,
        tactor_spec=args.tactor_spec,
        protocol_path=args.protocol_path,
        subjects_dir=args.subjects_dir,
        seed=args.seed,
        clock=args.clock,
        non_interactive=args.non_interactive,
        task_seconds=args.task_seconds,
        tasks=tuple(args.tasks or ()),
        weights=args.weights,
        view=args.view,
        rerun=not args.no_rerun,
        rig_path=args.rig,
        order_index=args.order_index,
        live=live,
        arm_spec=args.arm,
        arm_baud=args.baud,
    )


def _run(args, live) -> int:
    from xrm_teleop.experiment.console import ExperimenterConsole

    if wants_check(args):  # --arm dxl:PORT --check: the dry run, nothing recorded
        return run_check(args, args.rig)
    options = session_options(args, live)
    console = ExperimenterConsole(interactive=not args.non_interactive)
    result = run_session(options, console=console)
    lines = [  # only what is on disk (the disk may have refused a table to the end)
        f"{t.parquet}  {t.disk_rows} ticks{'' if t.disk_complete else '  INCOMPLETE'}"
        + (f"  ({t.faults} device fault(s))" if t.faults else "")
        for t in result.trials
        if t.disk_rows is not None
    ]
    stops.say("\n".join([*lines, f"session folder: {result.folder}"]), sys.stdout)
    return result.exit_code  # README, "Exit codes"
