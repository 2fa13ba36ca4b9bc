"""The ``xrm-teleop`` command line: one module per command; the library below knows no argparse."""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import logging
import os
import signal
import sys

from xrm_teleop import stops
from xrm_teleop.errors import XrmError

DESCRIPTION = (
    "Simulated XRM teleoperation with haptic feedback from learned predictions "
    "(Parker, Edwards & Pilarski): pilot sessions, in-silico studies and trial review. "
    "`xrm-teleop COMMAND -h` explains a command."
)

# command -> (module of this package with add_arguments/run, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "run the main job on embedded defaults (headless, no hardware)"),
    "sweep": (
        "sweep",
        "scripted wall-to-wall sweep of the simulated arm; a table of servo readings",
    ),
    "session": ("session", "run a whole session (the protocol's tasks) for one subject"),
    "study": ("study", "the protocol for N simulated subjects in parallel, or a parameter grid"),
    "power": ("power", "power against the number of subjects, from replicate simulated studies"),
    "devices": (
        "devices",
        "list gamepads and serial devices (DI-149, TSP/1 sleeve) with the argument to use",
    ),
    "calibrate": ("calibrate", "calibrate a DI-149 thumb joystick (centre, extremes, dead zone)"),
    "di149-emulator": ("di149_emulator", "serve an emulated DI-149 on a pty or TCP port"),
    "sleeve-emulator": (
        "sleeve_emulator",
        "serve an emulated TSP/1 tactor sleeve on a pty or TCP port",
    ),
    "bus-emulator": (
        "bus_emulator",
        "serve the simulated XRM as a Dynamixel Protocol 1.0 bus (AX-12A) on a pty or TCP port",
    ),
    "view": ("view", "open a trial, session or subject in the rerun viewer"),
    "replay": ("replay", "offline evaluation and re-learning of the predictor on a logged trial"),
    "analyze": ("analyze", "metrics, statistics, figures and report for recorded sessions"),
}


def _headless_defaults() -> None:
    # pygame reads these at import; set them before any subcommand touches pygame.
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")


class _StderrHandler(logging.Handler):
    """Writes to whatever sys.stderr is when a record comes (a console may have redirected it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(self.format(record) + "\n")
        except Exception:
            self.handleError(record)


def _configure_output(verbose: bool) -> None:
    """Normal runs show the experimenter's messages only; -v adds every library's chatter."""
    # rerun's Rust side logs INFO lines with colour codes unless told otherwise
    os.environ.setdefault("RUST_LOG", "debug" if verbose else "warn")
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter(
        "%(levelname)s %(name)s: %(message)s" if verbose else "xrm-teleop: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.WARNING)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``only``, just that subcommand's module is imported (fast start)."""
    parser = argparse.ArgumentParser(prog="xrm-teleop", description=DESCRIPTION)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.set_defaults(_module=module_name)
        if only is None or only == name:
            importlib.import_module(f"{__name__}.{module_name}").add_arguments(sp)
    return parser


def _settle_output() -> None:
    """Flush stdout and stderr; after a hang-up (writes fail with EIO) point them at
    /dev/null, so the interpreter's own last flush cannot turn the exit code into 120."""
    for stream, fd in ((sys.stdout, 1), (sys.stderr, 2)):
        try:
            stream.flush()
        except (OSError, ValueError):
            with contextlib.suppress(OSError):
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, fd)
                os.close(null)


def _terminal_gone() -> bool:
    """True when one of stdin/out/err was a terminal that has hung up (termios says EIO)."""
    import termios

    for fd in (0, 1, 2):
        try:
            termios.tcgetattr(fd)
        except termios.error as exc:
            if exc.args and exc.args[0] == errno.EIO:
                return True
        except (OSError, ValueError):
            continue
    return False


def _stopped(command: str, exc: BaseException) -> int:
    signum = stops.stop_signal_of(exc)
    stops.say(f"xrm-teleop {command}: stopped by {stops.signal_name(signum)}")
    return stops.signal_exit(signum)


def main(argv: list[str] | None = None) -> int:
    """Run one command; the exit codes are ``stops``' (README, "Exit codes")."""
    _headless_defaults()
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    command = chosen if chosen in SUBCOMMANDS else "COMMAND"
    # the command owns the stop signals, for its whole run (xrm_teleop/stops.py); a failed
    # write to the terminal or a pipe drops that output and ends nothing
    with stops.installed():
        try:
            with stops.tolerant_output():
                return _main(argv, command)
        except KeyboardInterrupt as exc:  # a stop that came while an error was being reported
            return _stopped(command, exc)
        finally:
            _settle_output()


def _main(argv: list[str], command: str) -> int:
    try:
        # before the parser: building it imports the command's modules, which may talk
        _configure_output("-v" in argv or "--verbose" in argv)
        parser = build_parser(command if command in SUBCOMMANDS else None)
        args = parser.parse_args(argv)
        if not getattr(args, "command", None):
            parser.print_help()
            return stops.USAGE
        module = importlib.import_module(f"{__name__}.{args._module}")
        return int(module.run(args) or 0)
    except XrmError as exc:
        stops.say(f"xrm-teleop {command}: {exc}")
        return stops.FAULT
    except KeyboardInterrupt as exc:
        return _stopped(command, exc)
    except OSError as exc:
        if exc.errno in (errno.EIO, errno.ENXIO) and _terminal_gone():
            # a write to the terminal failed as it hung up, a moment before its SIGHUP
            return stops.signal_exit(signal.SIGHUP)
        raise


if __name__ == "__main__":
    sys.exit(main())
