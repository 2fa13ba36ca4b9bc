"""``xrm-teleop view``: open a trial, session or subject in the rerun viewer."""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

from xrm_teleop.cli.args import input_path, ip_address, tcp_port
from xrm_teleop.errors import ConfigError, DataError, DeviceError
from xrm_teleop.experiment.viewer import (
    DEFAULT_BIND,
    DEFAULT_GRPC_PORT,
    DEFAULT_WEB_PORT,
    LOOPBACK,
    LOOPBACK_REACHABLE,
    ViewerProcess,
    find_recordings,
    forward_command,
    has_display,
    pick_ports,
    rerun_binary,
    run_forwarder,
    viewer_command,
    web_url,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "path",
        type=input_path("recording", (".rrd",)),
        help="a trial .rrd, a session folder, or a subject folder",
    )
    parser.add_argument(
        "--web",
        action="store_true",
        help=f"serve the web viewer (http://{DEFAULT_BIND}:{DEFAULT_WEB_PORT}) instead of a window",
    )
    parser.add_argument(
        "--print",
        dest="print_only",
        action="store_true",
        help="list the recordings that would be opened (and the command), then exit",
    )
    parser.add_argument(
        "--bind",
        type=ip_address,
        default=DEFAULT_BIND,
        help=f"address the viewer's servers listen on (default {DEFAULT_BIND}: this machine only)",
    )
    parser.add_argument(
        "--web-port",
        type=tcp_port,
        help=f"web viewer HTTP port (default {DEFAULT_WEB_PORT}, or a free one if it is taken)",
    )
    parser.add_argument(
        "--grpc-port",
        type=tcp_port,
        help=f"viewer gRPC server port (default {DEFAULT_GRPC_PORT}, or a free one if taken)",
    )


def repair(path: Path, files: list[Path]) -> None:
    """Trials a killed run left: tables consolidated, each .rrd without a footer closed."""
    from xrm_teleop.experiment.recording import repair_trials
    from xrm_teleop.experiment.rerun_log import repair_rrd

    try:
        for table in repair_trials(path, repair_rrds=False):
            print(f"repaired {table} (a killed trial)", file=sys.stderr)
    except (DataError, OSError) as exc:  # the viewer shows the .rrd files whatever the tables
        print(f"xrm-teleop view: {exc}", file=sys.stderr)
    try:
        binary = rerun_binary()
    except DeviceError:
        return
    for f in files:
        try:
            if repair_rrd(f, binary):
                print(f"closed {f} (its writer was killed; whole chunks kept)", file=sys.stderr)
        except (DataError, OSError, subprocess.SubprocessError) as exc:
            print(f"xrm-teleop view: {f}: not repaired ({exc}); opened as it is", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    if args.web_port and not args.web:
        raise ConfigError("--web-port is the web viewer's: give --web too")
    files = find_recordings(args.path)
    if args.print_only:
        for f in files:
            print(f)
        cmd = viewer_command(
            files,
            web=args.web,
            bind=args.bind,
            web_port=args.web_port or DEFAULT_WEB_PORT,
            grpc_port=args.grpc_port or DEFAULT_GRPC_PORT,
        )
        print(f"# {len(files)} recording(s); would run: {shlex.join(cmd)}", file=sys.stderr)
        if args.web:
            fwd = forward_command(files, args.bind, args.grpc_port or DEFAULT_GRPC_PORT, "rerun")
            print(f"# then stream them into it: {shlex.join(fwd)}", file=sys.stderr)
        return 0
    if not args.web and not has_display():
        web_port = args.web_port or DEFAULT_WEB_PORT
        grpc_port = args.grpc_port or DEFAULT_GRPC_PORT
        raise DeviceError(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset), so the viewer window cannot "
            f"open; run `xrm-teleop view {shlex.quote(str(args.path))} --web` to serve the web "
            f"viewer on http://{args.bind}:{web_port} (tunnel it with "
            f"`ssh -L {web_port}:localhost:{web_port} -L {grpc_port}:localhost:"
            f"{grpc_port}` from a remote machine), or --print to list the recordings"
        )
    repair(Path(args.path), files)
    if args.web and args.bind not in LOOPBACK_REACHABLE:
        # the recordings are streamed into the server over 127.0.0.1 (see viewer.py)
        raise DeviceError(
            f"--web --bind {args.bind}: the web server must listen on 127.0.0.1 (default) or "
            "on every interface (--bind 0.0.0.0)"
        )
    if args.bind not in LOOPBACK:
        print(
            f"xrm-teleop view: warning: listening on {args.bind}, reachable from other machines",
            file=sys.stderr,
        )
    binary = rerun_binary()
    grpc_port, web_port = pick_ports(args.bind, args.grpc_port, args.web_port, args.web)
    cmd = viewer_command(
        files,
        web=args.web,
        bind=args.bind,
        web_port=web_port or DEFAULT_WEB_PORT,
        grpc_port=grpc_port,
        binary=binary,
    )
    ports = (grpc_port, web_port) if web_port else (grpc_port,)
    print(f"opening {len(files)} recording(s) in the rerun viewer", file=sys.stderr)
    with ViewerProcess(cmd, args.bind, ports) as viewer:
        try:
            viewer.start()
            if web_port:
                run_forwarder(files, args.bind, grpc_port, binary)
                print(f"web viewer: {web_url(args.bind, web_port, grpc_port)}", file=sys.stderr)
                print("(Ctrl-C to stop the server)", file=sys.stderr, flush=True)
            code = viewer.wait()
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP (xrm_teleop/stops.py)
            return 0  # the ways to stop a viewer; leaving the block stops it and its server
        if code != 0:
            raise DeviceError(f"the rerun viewer exited with code {code}: {viewer.log_tail()}")
    return 0
