"""One pty/TCP server for every device emulator: the emulator is bytes in, bytes out; this is I/O.

An emulator (a ``DeviceCore``) never touches a file descriptor. ``feed(data, now_s)`` takes what
the host sent and returns the reply bytes; ``tick(now_s)`` runs its timers and returns what it
sends unasked (a scan stream, a HELLO); ``idle_s(now_s)`` says how long it may wait before the
next tick; ``on_connect(now_s)`` is a new host on a TCP port (the device's power-up, for a
device that resets when a host connects) and ``on_disconnect()`` that host going away.

``Server`` serves one core to one host at a time, from one thread, on a pty pair or a TCP port
(loopback unless told otherwise)::

    server = Server(SleeveEmulator())
    path = server.open_pty()        # or: host, port = server.listen_tcp(); then server.url
    ...                             # --tactors sleeve:<path>
    server.close()

A pty keeps its slave end open, so the master never reads EIO while no host has the port
open; the core keeps running, as a device powered on a USB hub does. Writes never block the
core's timing: bytes the host is not reading are dropped and counted in ``overruns``, as a USB
device drops what its buffer cannot hold. ``line_speed`` (optional) hears the baud rate the
host has set on the pty (its termios) whenever it changes, for a core that cares (the AX bus).

The serving thread does I/O only and wakes the moment bytes arrive; a core with heavy work of
its own (the AX bus's physics) does it on a thread of its own. A pty's kernel still holds
written bytes for a few microseconds before its reader can have them; a host that flushes its
output right after writing (pypot) can lose them there, whoever reads (docs/ax12.md).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import select
import socket
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger("xrm_teleop.devices.emulators")

MAX_WAIT_S = 0.02  # longest the server sleeps between ticks, whatever a core asks
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class DeviceCore(Protocol):
    """A device's side of its protocol, without I/O (see the module doc)."""

    def feed(self, data: bytes, now_s: float) -> bytes: ...

    def tick(self, now_s: float) -> bytes: ...

    def idle_s(self, now_s: float) -> float: ...

    def on_connect(self, now_s: float) -> bytes: ...

    def on_disconnect(self) -> None: ...


class Server:
    """Serves one ``DeviceCore`` on a pty or a TCP port until ``close()``."""

    def __init__(
        self,
        core: DeviceCore,
        *,
        name: str = "emulator",
        clock: Callable[[], float] = time.monotonic,
        line_speed: Callable[[float | None], None] | None = None,
    ) -> None:
        self.core = core
        self._line_speed = line_speed
        self._baud: float | None = None
        self.name = name
        self._clock = clock
        self._master: int | None = None  # pty: the device's end
        self._slave: int | None = None  # pty: held open (see the module doc)
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._drop_request = threading.Event()
        self._dropped = threading.Event()
        self.url = ""  # the pty path or socket://host:port, for the host side
        self.address: tuple[str, int] | None = None
        self.overruns = 0  # writes cut short because the host was not reading

    # ---- transports -----------------------------------------------------------------------
    def open_pty(self) -> str:
        """Serve a new pty pair; returns the path the host opens (e.g. /dev/pts/3)."""
        self._check_unused()
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: the bytes pass as they are
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.url = os.ttyname(slave)
        self._start()
        return self.url

    def listen_tcp(self, host: str = "127.0.0.1", port: int = 0) -> tuple[str, int]:
        """Serve TCP on host:port (0 = a free port); returns the bound (host, port).

        The host side opens ``socket://host:port`` (``self.url``). Anything but a loopback
        address is reachable from other machines, so that is logged as a warning.
        """
        self._check_unused()
        if host not in LOOPBACK:
            log.warning("%s listening on %s: reachable from other machines", self.name, host)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        try:  # SO_REUSEADDR: rebind after a restart
            listener = socket.create_server((host, port), family=family)
        except OSError as exc:
            from xrm_teleop.errors import DeviceError

            raise DeviceError(
                f"--tcp {host}:{port}: cannot listen there ({exc.strerror or exc})"
            ) from None
        listener.setblocking(False)
        self._listener = listener
        self.address = (host, listener.getsockname()[1])
        shown = f"[{host}]" if ":" in host else host
        self.url = f"socket://{shown}:{self.address[1]}"
        self._start()
        return self.address

    def disconnect(self) -> None:
        """Drop the host now: a TCP client is closed (the next one is a new host); a pty's
        device end is closed for good, so the host sees its port fail as if unplugged."""
        if self._thread is None or not self._thread.is_alive():
            return
        self._dropped.clear()
        self._drop_request.set()
        self._dropped.wait(2.0)

    def close(self) -> None:
        """Stop serving and release the pty/sockets (idempotent)."""
        self._closing.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        for sock in (self._client, self._listener):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()
        self._client = self._listener = None

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_unused(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"{self.name}: already serving {self.url}; use another Server")

    def _start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    # ---- the serving thread (the only one touching the fds) --------------------------------
    def _host(self) -> int | socket.socket | None:
        return self._client if self._listener is not None else self._master

    def _run(self) -> None:
        core = self.core
        while not self._closing.is_set():
            if self._drop_request.is_set():
                self._hang_up()
                self._drop_request.clear()
                self._dropped.set()
            conn = self._host()
            wait = max(0.0, min(MAX_WAIT_S, core.idle_s(self._clock())))
            if conn is None:
                if self._listener is not None:
                    self._accept(wait)
                else:
                    self._closing.wait(wait or MAX_WAIT_S)  # a pty closed for good
                if self._host() is None:
                    core.tick(self._clock())  # nobody there: timers run, bytes go nowhere
                continue
            try:
                ready, _, _ = select.select([conn], [], [], wait)
            except (OSError, ValueError):
                self._closing.wait(MAX_WAIT_S)
                continue
            if ready:
                data = self._read(conn)
                if data == b"":
                    self._hang_up()
                    continue
                if data:
                    self._check_line_speed()
                    self._write(conn, core.feed(data, self._clock()))
            self._write(conn, core.tick(self._clock()))

    def _check_line_speed(self) -> None:
        if self._line_speed is None or self._slave is None:
            return
        baud = pty_baud(self._slave)
        if baud != self._baud:
            self._baud = baud
            self._line_speed(baud)

    def _accept(self, wait: float) -> None:
        assert self._listener is not None
        try:
            ready, _, _ = select.select([self._listener], [], [], wait)
            if not ready:
                return
            client, _ = self._listener.accept()
        except OSError:
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self._write(client, self.core.on_connect(self._clock()))

    def _hang_up(self) -> None:
        """The host is gone (or is being dropped): close its end and tell the core."""
        if self._listener is not None:
            if self._client is not None:
                with contextlib.suppress(OSError):
                    self._client.close()
                self._client = None
        elif self._master is not None:
            with contextlib.suppress(OSError):
                os.close(self._master)
            self._master = None
        self.core.on_disconnect()

    def _read(self, conn: int | socket.socket) -> bytes | None:
        """Bytes from the host; b"" when a TCP host hung up; None when there was nothing."""
        try:
            if isinstance(conn, socket.socket):
                data = conn.recv(4096)
                # ACK at once: a host that Nagles (pyserial's socket://) would otherwise hold
                # its next small packet until the delayed ACK, 40 ms later
                with contextlib.suppress(OSError):
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
                return data
            return os.read(conn, 4096)
        except BlockingIOError:
            return None
        except OSError as exc:
            if isinstance(conn, socket.socket):
                return b""  # reset by the peer: the same as a hang-up
            if exc.errno == errno.EIO:  # pty without a host right now: wait, do not spin
                self._closing.wait(MAX_WAIT_S)
            return None

    def _write(self, conn: int | socket.socket, data: bytes) -> None:
        if not data:
            return
        try:
            sent = conn.send(data) if isinstance(conn, socket.socket) else os.write(conn, data)
        except BlockingIOError:
            sent = 0
        except OSError:
            return  # the host is gone; the next read notices
        if sent < len(data):
            self.overruns += 1


_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios) if n[1:].isdigit() and n[0] == "B"}
_BOTHER = 0o010000
_TCGETS2 = 0x802C542A  # struct termios2: 4 flags, c_line, 19 c_cc, c_ispeed, c_ospeed


def pty_baud(fd: int) -> float | None:
    """The output baud rate set on a tty (a pty's slave end), or None if it cannot be read.

    A standard rate comes back from tcgetattr as a B-constant; a custom one (pyserial sets
    those through termios2, BOTHER) is read with TCGETS2.
    """
    try:
        speed = termios.tcgetattr(fd)[5]
    except termios.error:
        return None
    if speed in _SPEEDS:
        return float(_SPEEDS[speed])
    if speed == _BOTHER:
        try:
            raw = fcntl.ioctl(fd, _TCGETS2, bytes(44))
        except OSError:
            return None
        return float(struct.unpack_from("I", raw, 40)[0])
    return None


def parse_tcp(text: str) -> tuple[str, int]:
    """``"PORT"``, ``"HOST:PORT"`` or ``"[V6HOST]:PORT"`` (the emulator commands' ``--tcp``);
    loopback by default. HOST is an IP address or ``localhost``; PORT 0 is a free port."""
    import ipaddress

    from xrm_teleop.errors import ConfigError

    host, _, port = text.rpartition(":")
    if not (port.isascii() and port.isdigit()) or int(port) > 65535:
        raise ConfigError(f"--tcp: expected [HOST:]PORT (e.g. 127.0.0.1:5757), got {text!r}")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    host = host or "127.0.0.1"
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ConfigError(
                f"--tcp {text!r}: {host!r} is not an IP address to listen on "
                "(e.g. 127.0.0.1, 0.0.0.0, [::1])"
            ) from None
    return host, int(port)
