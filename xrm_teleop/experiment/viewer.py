"""The rerun viewer as a child process: ``xrm-teleop view PATH`` and the live view of a session.

PATH is a trial ``.rrd`` (or its ``.parquet``: the ``.rrd`` beside it), a session folder or a
subject folder (every ``.rrd`` below it, one recording each). The native viewer needs a
display; ``--web`` serves the web viewer instead. Any server the viewer starts listens on
127.0.0.1 only (rerun's own default is every interface) unless ``--bind`` says otherwise.

The viewer lives exactly as long as the command that started it (``ViewerProcess``):

- it runs the ``rerun`` binary itself, not the ``rerun`` console script, which is a Python
  wrapper that does not pass SIGTERM on (killing the wrapper orphaned the real viewer);
- in its own process group, so a Ctrl-C at the terminal reaches only us and we stop it in
  order, and with ``PR_SET_PDEATHSIG`` so that even a SIGKILL of the command takes it down;
- at a lower priority (nice 10): a native viewer rendering in software takes more than a
  core, which on a 2-core machine would otherwise make the session's ticks late;
- SIGTERM and SIGHUP, like Ctrl-C, raise ``KeyboardInterrupt`` in the command (the stop
  registry's handler, ``xrm_teleop.stops``), so the ``with`` block that stops it always runs;
- a port already taken is never shared: rerun would otherwise hand the files to whatever
  listens there and exit, and the URL printed would show an old recording. A default port
  that is taken is replaced by a free one (printed); a port given explicitly is an error.

``rerun --serve-web FILE.rrd`` keeps one core busy for as long as it runs (rerun 0.41: its
receiver loop polls the finished file source; measured 100 % of a core). The web server is
therefore started empty (idle) and the files are streamed into it by a short-lived second
``rerun FILES`` process, which hands files to a viewer already listening on its port.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from xrm_teleop.errors import DataError, DeviceError

DEFAULT_BIND = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876
# The gRPC server keeps everything it was sent for browsers that connect late; beyond this it
# drops the oldest data (static data, e.g. the URDF scene, is never dropped). A 5-minute trial
# is about 3 MB, so this holds dozens of sessions.
SERVER_MEMORY_LIMIT = "512MiB"
LOOPBACK = ("127.0.0.1", "localhost", "::1")
VIEWER_NICE = 10  # the viewer's scheduling priority, below the loop's
# Addresses a server must listen on for a process on this machine to reach it at 127.0.0.1.
LOOPBACK_REACHABLE = ("127.0.0.1", "localhost", "0.0.0.0", "::")


def find_recordings(path: Path) -> list[Path]:
    """The .rrd files PATH stands for, sorted; DataError if there are none."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    if path.is_file():
        if path.suffix == ".parquet":
            rrd = path.with_suffix(".rrd")
            if rrd.is_file():
                return [rrd]
            raise DataError(
                f"{path}: no rerun recording beside it ({rrd.name}); the trial was recorded "
                "with rerun off"
            )
        if path.suffix != ".rrd":
            raise DataError(f"{path}: not a rerun recording (.rrd)")
        return [path]
    found = sorted(p for p in path.rglob("*.rrd") if p.is_file())
    if not found:
        raise DataError(
            f"{path}: no .rrd recordings in this folder or below it; give a trial .rrd, "
            "a session folder or a subject folder"
        )
    return found


def rerun_binary() -> str:
    """The ``rerun`` viewer executable shipped in the rerun-sdk wheel (the binary itself)."""
    try:
        import rerun_cli

        shipped = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if shipped.is_file() and os.access(shipped, os.X_OK):
            return str(shipped)
    except ImportError:
        pass
    # a system-wide install; it may be the Python wrapper, which is still better than nothing
    found = shutil.which("rerun")
    if found:
        return found
    raise DeviceError(
        "the rerun viewer (`rerun`) was not found in this environment or on PATH; "
        "install it with `pip install rerun-sdk==0.41.*` into this environment"
    )


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(
    files: list[Path],
    *,
    web: bool = False,
    bind: str = DEFAULT_BIND,
    web_port: int = DEFAULT_WEB_PORT,
    grpc_port: int = DEFAULT_GRPC_PORT,
    binary: str = "rerun",
) -> list[str]:
    """The viewer's command line; the bind address and both ports are always explicit.

    With ``web`` this is the (empty) web server; ``forward_command`` then streams ``files``
    into it. Without, the native viewer opens ``files`` itself.
    """
    cmd = [binary, "--bind", bind, "--port", str(grpc_port)]
    if web:
        # --serve-web hosts the viewer without trying to open a browser (headless machines)
        return cmd + [
            "--serve-web",
            "--web-viewer-port",
            str(web_port),
            "--server-memory-limit",
            SERVER_MEMORY_LIMIT,
        ]
    return cmd + [str(f) for f in files]


def forward_command(files: list[Path], bind: str, grpc_port: int, binary: str) -> list[str]:
    """``rerun FILES`` aimed at a viewer already on ``grpc_port``: it streams them and exits."""
    return viewer_command(files, bind=bind, grpc_port=grpc_port, binary=binary)


def web_url(bind: str, web_port: int, grpc_port: int) -> str:
    """The page to open: the web viewer, pointed at the gRPC server that holds the files."""
    host = "localhost" if bind in ("127.0.0.1", "0.0.0.0", "::") else bind
    proxy = quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    return f"http://{host}:{web_port}?url={proxy}"


def grpc_url(grpc_port: int) -> str:
    """Where an SDK on this machine sends data to a viewer listening on ``grpc_port``."""
    return f"rerun+http://127.0.0.1:{grpc_port}/proxy"


# ---- ports ----------------------------------------------------------------------------------
def port_is_free(bind: str, port: int) -> bool:
    """True if nothing listens on ``bind:port`` (a listener on every interface counts)."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # SO_REUSEADDR ignores sockets lingering in TIME_WAIT, never a live listener
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
        except OSError:
            return False
    return True


def free_port(bind: str, avoid: AbstractSet[int] = frozenset()) -> int:
    """A port the OS says is free on ``bind`` right now."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    for _ in range(20):
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((bind, 0))
            port = s.getsockname()[1]
        if port not in avoid:
            return port
    raise DeviceError(f"no free TCP port on {bind}")


def choose_port(bind: str, wanted: int | None, default: int, what: str, taken: set[int]) -> int:
    """``wanted`` if free (DeviceError if not); without it ``default``, or a free port."""
    if wanted is not None:
        if wanted in taken or not port_is_free(bind, wanted):
            raise DeviceError(
                f"{what} port {wanted} on {bind} is already in use (another rerun viewer? "
                f"`ss -ltnp 'sport = :{wanted}'` shows who holds it); stop it or choose "
                "another port"
            )
        return wanted
    if default not in taken and port_is_free(bind, default):
        return default
    return free_port(bind, taken)


def pick_ports(
    bind: str, grpc_port: int | None, web_port: int | None, web: bool, out=None
) -> tuple[int, int | None]:
    """The viewer's gRPC port and (with ``web``) web port; says so when a default was taken."""
    out = out or sys.stderr
    grpc = choose_port(bind, grpc_port, DEFAULT_GRPC_PORT, "viewer gRPC", set())
    if grpc != (grpc_port or DEFAULT_GRPC_PORT):
        print(f"port {DEFAULT_GRPC_PORT} is in use; the viewer's gRPC server uses {grpc}", file=out)
    return grpc, pick_web_port(bind, web_port, grpc, out) if web else None


def pick_web_port(bind: str, web_port: int | None, grpc: int, out=None) -> int:
    """The web viewer's port (not ``grpc``); says so when the default was taken."""
    page = choose_port(bind, web_port, DEFAULT_WEB_PORT, "web viewer", {grpc})
    if page != (web_port or DEFAULT_WEB_PORT):
        out = out or sys.stderr
        print(f"port {DEFAULT_WEB_PORT} is in use; the web viewer uses {page}", file=out)
    return page


def _listening_inodes(port: int) -> set[str]:
    """Socket inodes listening on TCP ``port`` on any address (Linux /proc/net)."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            # fields: sl local_address rem_address st ... inode; st 0A = LISTEN
            if len(fields) > 9 and fields[3] == "0A" and int(fields[1].split(":")[1], 16) == port:
                inodes.add(fields[9])
    return inodes


def _process_sockets(pid: int) -> set[str] | None:
    """Socket inodes ``pid`` holds open; None where /proc cannot tell (not Linux)."""
    fd_dir = Path(f"/proc/{pid}/fd")
    if not fd_dir.is_dir():
        return None
    inodes = set()
    try:
        entries = list(fd_dir.iterdir())
    except OSError:
        return None
    for fd in entries:
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def listens_on(pid: int, bind: str, port: int) -> bool:
    """True once process ``pid`` itself listens on ``port`` (not some other process)."""
    sockets = _process_sockets(pid)
    if sockets is not None:
        return bool(sockets & _listening_inodes(port))
    # no /proc: a connection that succeeds is the best available evidence
    host = "127.0.0.1" if bind in ("0.0.0.0", "localhost") else ("::1" if bind == "::" else bind)
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


# ---- the child process ----------------------------------------------------------------------
_PR_SET_PDEATHSIG = 1
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _child_setup() -> None:
    """Runs in the child between fork and exec: SIGTERM it when this process dies, and lower
    its priority so that a viewer rendering in software never takes the CPU from the 20 Hz
    loop (the live view may lag; the tick may not).

    Only system calls happen here (prctl through an already-loaded libc, nice), so it is
    safe even though the parent may run threads (rerun's, PyBullet's).
    """
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    os.nice(VIEWER_NICE)


_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


@dataclass
class ViewerProcess:
    """One ``rerun`` child: started, checked to own its ports, stopped with us.

    ``ports`` are the TCP ports the child must listen on before it counts as started. Its
    output goes to ``log_path`` (a temporary file by default): rerun's banner and INFO lines
    would otherwise land in the middle of the experimenter console.
    """

    cmd: list[str]
    bind: str = DEFAULT_BIND
    ports: tuple[int, ...] = ()
    log_path: Path | None = None
    proc: subprocess.Popen | None = None
    _own_log: bool = False

    def start(self, timeout_s: float = 30.0) -> ViewerProcess:
        if self.log_path is None:
            fd, name = tempfile.mkstemp(prefix="xrm-rerun-", suffix=".log")
            os.close(fd)
            self.log_path, self._own_log = Path(name), True
        env = dict(os.environ)
        env.setdefault("RERUN_APP_ONLY", "true")  # no analytics opt-in banner
        env.setdefault("RUST_LOG", "warn")
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                self.cmd,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                process_group=0,
                preexec_fn=_child_setup if _LIBC is not None else None,
            )
        try:
            self._wait_listening(timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_listening(self, timeout_s: float) -> None:
        proc = self.proc
        assert proc is not None
        deadline = time.monotonic() + timeout_s
        pending = list(self.ports)
        while pending:
            if proc.poll() is not None:
                raise DeviceError(
                    f"the rerun viewer exited (code {proc.returncode}) before listening on "
                    f"port {pending[0]}: {self.log_tail()}"
                )
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"the rerun viewer did not listen on port {pending[0]} within "
                    f"{timeout_s:g} s: {self.log_tail()}"
                )
            if listens_on(proc.pid, self.bind, pending[0]):
                pending.pop(0)
            else:
                time.sleep(0.05)

    def log_tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(errors="replace") if self.log_path else ""
        except OSError:
            text = ""
        text = _ANSI.sub("", text)  # rerun colours its log lines
        tail = [line.strip() for line in text.splitlines() if line.strip()][-lines:]
        return " | ".join(tail) or "(no output)"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self) -> int:
        assert self.proc is not None
        return self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode

    def __enter__(self) -> ViewerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._own_log and self.log_path is not None:
            self.log_path.unlink(missing_ok=True)


def run_forwarder(files: list[Path], bind: str, grpc_port: int, binary: str) -> None:
    """Stream ``files`` into the viewer listening on ``grpc_port``; DeviceError on failure."""
    with ViewerProcess(forward_command(files, bind, grpc_port, binary), bind) as forwarder:
        forwarder.start()
        # it exits once everything is sent; a few MB take well under a second
        deadline = time.monotonic() + 120.0
        while forwarder.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        if forwarder.alive():
            raise DeviceError("streaming the recordings took over 2 minutes; stopped it")
        code = forwarder.proc.returncode if forwarder.proc is not None else None
        if code != 0:
            raise DeviceError(
                f"streaming the recordings to the viewer failed (code {code}): "
                f"{forwarder.log_tail()}"
            )


# ---- the live view of a session -------------------------------------------------------------
LIVE_MODES = ("auto", "native", "web")


def start_viewer(
    mode: str,
    *,
    bind: str = DEFAULT_BIND,
    grpc_port: int | None = None,
    web_port: int | None = None,
    out=None,
) -> tuple[ViewerProcess, str]:
    """An empty viewer ready for a live stream: the process and the page or window it shows.

    ``mode`` "native" needs a display; "web" serves the web viewer on ``bind``; "auto" is
    native with a display, else web, and falls back to web if the native viewer cannot start
    (no Vulkan adapter, for instance). Messages go to ``out`` (stderr by default).
    """
    out = out or sys.stderr
    if mode not in LIVE_MODES:
        raise DeviceError(f"live view {mode!r}: choose one of {', '.join(LIVE_MODES)}")
    binary = rerun_binary()
    if mode == "native" and not has_display():
        raise DeviceError(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset), so the live viewer window "
            "cannot open; use `--live web` to serve the web viewer instead"
        )
    if mode == "native" or (mode == "auto" and has_display()):
        grpc, _ = pick_ports(bind, grpc_port, None, False, out)
        # --expect-data-soon: the viewer fades in instead of flashing its welcome screen
        cmd = viewer_command([], bind=bind, grpc_port=grpc, binary=binary) + ["--expect-data-soon"]
        viewer = ViewerProcess(cmd, bind, (grpc,))
        try:
            viewer.start()
            return viewer, "the rerun viewer window"
        except DeviceError as exc:
            if mode == "native":
                raise
            print(
                f"the native rerun viewer did not start ({exc}); serving the web viewer", file=out
            )
    grpc, _ = pick_ports(bind, grpc_port, None, False, out)
    web = pick_web_port(bind, web_port, grpc, out)
    cmd = viewer_command([], web=True, bind=bind, web_port=web, grpc_port=grpc, binary=binary)
    viewer = ViewerProcess(cmd, bind, (grpc, web)).start()
    return viewer, web_url(bind, web, grpc)


def viewer_grpc_port(viewer: ViewerProcess) -> int:
    """The gRPC port a viewer started by ``start_viewer`` listens on."""
    return viewer.ports[0]


@contextlib.contextmanager
def live_viewer(mode: str | None, out=None, every_s: float = 0.25) -> Iterator[object]:
    """For ``--live MODE``: a viewer for the whole command, yielding the ``LiveTarget``.

    Yields None when ``mode`` is None (no viewer, nothing started). The viewer stops when the
    block ends, however it ends (a stop signal is a KeyboardInterrupt in the command; a
    SIGKILL of the command takes it down through PR_SET_PDEATHSIG).
    """
    from xrm_teleop.experiment.rerun_log import LiveTarget

    if mode is None:
        yield None
        return
    out = out or sys.stderr
    viewer, where = start_viewer(mode, out=out)
    with viewer:
        print(f"live view: {where} (stops with this command)", file=out, flush=True)
        yield LiveTarget(grpc_url(viewer_grpc_port(viewer)), every_s=every_s)
