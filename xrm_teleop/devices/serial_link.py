"""One way to open a serial port, and one way to say why it would not open.

Every driver and probe (DI-149, tactor sleeve) opens its port with ``open_port``: a device path
or any pyserial URL (``socket://``, ``loop://``, ``spy://``, a pty path), always with
``exclusive=True``. pyserial takes an ``flock`` on POSIX and Windows ports are exclusive anyway,
so a second opener is told "busy" instead of silently sharing (and splitting) the byte stream;
URL handlers without a local device ignore the flag (docs/hardware-facts.md, pyserial).

A port that will not open raises ``PortError``: one line naming the port, why, and the next
step (``xrm-teleop devices``). ``is_permission_error`` is the one test for "this user may not
open it", also when pyserial wrapped the OSError.

A port that fails once open (an adapter pulled, a pty closed, a socket reset) raises one of
``PORT_ERRORS`` from pyserial: ``termios.error`` from a flush or buffer reset (not an OSError),
an ``OSError`` (EIO, ENXIO; ``SerialException`` is one) from a read or write, or a
``TypeError`` from the socket handler after its peer vanished. Every call site catches that
tuple, and ``describe_port_error`` words any of them.

``socket://`` ports get TCP_NODELAY: the Dynamixel bus sends a broadcast that has no reply and
then a READ at once, and Nagle's algorithm held the READ back until the first packet's
(delayed) ACK, ~40 ms, so the servo's reply missed its timeout.

``ReconnectingLink`` is pyserial's ``ReaderThread`` + ``Protocol`` split with reconnection: one
thread reads the port and feeds a driver's ``LinkHandler`` (which owns the framing, a
sans-IO decoder fed with bytes); a failed read or write, or the handler saying the device went
quiet, drops the port, and the link reopens it through the handler every ``retry_s`` until it
comes back. The DI-149 input and the sleeve renderer both run on it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any, Literal, Protocol

from xrm_teleop.errors import DeviceError

NEXT_STEPS = "run `xrm-teleop devices` to list what is connected"

try:
    import termios

    _TermiosError: type[Exception] = termios.error
except ImportError:  # Windows: no termios, pyserial raises SerialException only

    class _NoTermios(Exception):
        """Never raised: without termios there is no termios error to catch."""

    _TermiosError = _NoTermios


# what an open port raises when the device behind it is gone (see the module doc)
PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, TypeError, _TermiosError)


def describe_port_error(exc: BaseException) -> str:
    """'Input/output error, EIO' for any of ``PORT_ERRORS`` (termios.error is a bare tuple;
    pyserial's SerialException keeps the OSError it replaced as its context)."""
    inner = exc.__cause__ or exc.__context__
    if getattr(exc, "errno", None) is None and isinstance(inner, OSError) and inner.errno:
        exc = inner
    code = getattr(exc, "errno", None)
    text = getattr(exc, "strerror", None)
    if code is None and isinstance(exc, _TermiosError) and len(exc.args) == 2:
        code, text = exc.args
    name = errno.errorcode.get(code, "") if isinstance(code, int) else ""
    text = text or str(exc) or type(exc).__name__
    return f"{text}, {name}" if name else str(text)

Reason = Literal["missing", "denied", "busy", "other"]


class PortError(DeviceError):
    """A serial port that would not open; ``reason`` says why, the message what to do."""

    def __init__(self, message: str, port: str, reason: Reason) -> None:
        super().__init__(message)
        self.port = port
        self.reason = reason


def is_permission_error(exc: BaseException | None) -> bool:
    """EACCES/EPERM anywhere in ``exc``'s cause chain (pyserial keeps the errno it wraps)."""
    seen = 0
    while exc is not None and seen < 5:  # bounded: a cause chain may loop
        if isinstance(exc, PortError):
            return exc.reason == "denied"
        if isinstance(exc, PermissionError) or getattr(exc, "errno", None) in (
            errno.EACCES,
            errno.EPERM,
        ):
            return True
        exc, seen = exc.__cause__ or exc.__context__, seen + 1
    return False


def _group_of(device: str) -> str | None:
    try:
        import grp

        return grp.getgrgid(os.stat(device).st_gid).gr_name
    except (ImportError, KeyError, OSError):
        return None


def permission_note(device: str) -> str:
    """What to do about a port this user may not open (names the device's group if known)."""
    group = _group_of(device)
    owner = f" (group {group!r})" if group else ""
    join = f"`sudo usermod -aG {group or 'dialout'} $USER`"
    return (
        f"permission denied (EACCES): this user may not open {device}{owner}. "
        f"`ls -l {device}` shows who may; {join}, then log out and back in, or add a udev rule"
    )


def may_open(device: str) -> bool:
    """Read+write permission, checked without opening (an open resets many Arduinos)."""
    if not os.path.exists(device):
        return True  # not a device node (a URL, or gone): opening it will tell
    return os.access(device, os.R_OK | os.W_OK)


def _reason(exc: BaseException) -> Reason:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text or "FileNotFoundError" in text:
        return "missing"
    if is_permission_error(exc) or "Permission denied" in text:
        return "denied"
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "lock" in text.lower():
        return "busy"  # pyserial's failed exclusive flock says "Could not exclusively lock"
    return "other"


def port_error(port: str, exc: BaseException, who: str = "", hint: str = "") -> PortError:
    """The one-line PortError for ``port`` failing to open with ``exc``.

    ``who`` prefixes the message (e.g. "sleeve"); ``hint`` is a device-specific last resort
    appended to the advice (e.g. the emulator to try instead).
    """
    reason = _reason(exc)
    head = f"{who}: cannot open {port}" if who else f"cannot open {port}"
    if reason == "missing":
        why = (
            "it does not exist: check the cable and that the device is plugged in, look in "
            f"`ls /dev/serial/by-id`, or {NEXT_STEPS}"
        )
    elif reason == "denied":
        why = permission_note(port)
    elif reason == "busy":
        why = (
            "it is busy: another program has it open (another xrm-teleop, a serial monitor, "
            "ModemManager); close it and try again"
        )
    else:
        why = f"{exc}; {NEXT_STEPS}"
    message = f"{head}: {why}" + (f"; {hint}" if hint else "")
    return PortError(message.replace("\n", " "), port, reason)


def open_port(
    url: str,
    *,
    baudrate: int = 115200,
    timeout_s: float | None = 0.0,
    write_timeout_s: float | None = None,
    who: str = "",
    hint: str = "",
) -> Any:
    """Open a device path or pyserial URL, exclusively; failures raise ``PortError``.

    ``timeout_s`` is pyserial's read timeout (0 = return at once, None = block),
    ``write_timeout_s`` its write timeout (None = block). Returns the open pyserial port.
    """
    import serial

    try:
        port = serial.serial_for_url(
            url,
            baudrate=baudrate,
            timeout=timeout_s,
            write_timeout=write_timeout_s,
            exclusive=True,
        )
    except (serial.SerialException, OSError, ValueError, _TermiosError) as exc:
        # termios.error: the device went away inside open() (its buffer flush)
        raise port_error(url, exc, who, hint) from None
    no_delay(port)
    return port


def no_delay(port: Any) -> None:
    """TCP_NODELAY on a ``socket://`` port (see the module doc); nothing for other ports."""
    sock = getattr(port, "_socket", None)
    if isinstance(sock, socket.socket):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class LinkHandler(Protocol):
    """A driver's side of a ``ReconnectingLink``: what the bytes mean, not how the port is kept.

    All four are called from the reader thread (or ``step``'s caller); ``reopened`` with the
    link's lock held.
    """

    def received(self, data: bytes, now_s: float) -> None:
        """Bytes read (b"" when none came in time), ``now_s`` when the read returned; may
        ``drop`` the link (a stall, silence)."""
        ...

    def reopen(self) -> Any:
        """Open and set up the port again; raise to be retried ``retry_s`` later."""
        ...

    def reopened(self, port: Any, now_s: float) -> None:
        """The reopened port is in place: restore the device's state."""
        ...

    def lost(self, reason: str, now_s: float) -> None:
        """The port was dropped and closed; reopening starts."""
        ...


class ReconnectingLink:
    """Keeps one open port for a ``LinkHandler``: reads, drops on failure, reopens, writes.

    ``read_size`` None reads what is waiting (at least one byte, so the port's read timeout
    paces the loop); a number reads up to that many. ``pause_s`` is the wait between reads of
    a port opened with ``timeout=0``. ``lock`` (the driver's, so both take one lock in one
    order) guards the port; ``write`` may be called from any thread.
    """

    def __init__(
        self,
        handler: LinkHandler,
        port: Any,
        *,
        retry_s: float,
        read_size: int | None = None,
        pause_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        lock: threading.RLock | None = None,
        name: str = "serial-link",
    ) -> None:
        self.handler = handler
        self.port: Any = port
        self.retry_s = retry_s
        self.lock = lock if lock is not None else threading.RLock()
        self._read_size = read_size
        self._pause_s = pause_s
        self._clock = clock
        self._name = name
        self._next_retry_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def closed(self) -> bool:
        """No more reopening (the port may still be open for a last write): ``stop`` ran."""
        return self._stop.is_set()

    @property
    def connected(self) -> bool:
        return self.port is not None

    def start(self) -> None:
        """Read in a daemon thread until ``stop``."""
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def step(self) -> None:
        """One round: read and feed the handler or, while dropped, reopen when it is due.

        Never raises: anything unexpected (a handler bug) drops the port like a lost device,
        so a background reader cannot die silently.
        """
        try:
            self._step()
        except Exception as exc:
            self.drop(f"I/O error: {exc!r}")

    def _step(self) -> None:
        with self.lock:
            port = self.port
        if port is None:
            now = self._clock()
            if not self.closed and now >= self._next_retry_s:
                self._next_retry_s = now + self.retry_s
                self._reopen()
            return
        try:
            data = port.read(self._read_size or max(1, port.in_waiting))
        except PORT_ERRORS as exc:
            self.drop(f"read: {describe_port_error(exc)}")
            return
        # the time after the read: a read may block up to the port's timeout (DI-149: 50 ms)
        self.handler.received(data, self._clock())

    def write(self, data: bytes) -> bool:
        """Write to the port; a failure drops the link. False when nothing was written."""
        with self.lock:
            port = self.port
            if port is None:
                return False
            try:
                port.write(data)
            except PORT_ERRORS as exc:
                self.drop(f"write: {describe_port_error(exc)}")
                return False
            return True

    def flush(self) -> None:
        with self.lock, contextlib.suppress(Exception):
            if self.port is not None:
                self.port.flush()

    def drop(self, reason: str, *, retry_in_s: float | None = None) -> None:
        """Close the port and reopen it ``retry_in_s`` (default ``retry_s``) from now."""
        with self.lock:
            port, self.port = self.port, None
            if port is None:
                return
            now = self._clock()
            self._next_retry_s = now + (self.retry_s if retry_in_s is None else retry_in_s)
        with contextlib.suppress(Exception):
            port.close()
        self.handler.lost(reason, now)

    def stop(self) -> None:
        """No more reopening; the reader thread ends (joined unless this is it)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def close(self) -> None:
        """``stop``, then flush and close the port."""
        self.stop()
        with self.lock:
            port, self.port = self.port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.flush()
            with contextlib.suppress(Exception):
                port.close()

    def _reopen(self) -> None:
        try:
            port = self.handler.reopen()
        except Exception:  # the handler has said why (its state); try again later
            return
        with self.lock:
            if self.closed:
                with contextlib.suppress(Exception):
                    port.close()
                return
            self.port = port
            self.handler.reopened(port, self._clock())

    def _run(self) -> None:
        while not self._stop.is_set():
            self.step()
            if self.port is None:
                wait = self._next_retry_s - self._clock()
                self._stop.wait(min(0.05, max(0.0, wait)) or self._pause_s)
            elif self._pause_s:
                self._stop.wait(self._pause_s)


__all__ = [
    "NEXT_STEPS",
    "PORT_ERRORS",
    "LinkHandler",
    "PortError",
    "ReconnectingLink",
    "describe_port_error",
    "is_permission_error",
    "may_open",
    "no_delay",
    "open_port",
    "permission_note",
    "port_error",
]
