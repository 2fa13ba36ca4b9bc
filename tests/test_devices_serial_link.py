"""serial_link: one exclusive opener, one permission check, one error, one reconnecting reader."""

from __future__ import annotations

import errno
import os
import time
import tty

import pytest
import serial

from xrm_teleop.devices.serial_link import (
    PortError,
    ReconnectingLink,
    is_permission_error,
    may_open,
    open_port,
    port_error,
)

NO_GROUP = "/dev/ttyXRM-NO-SUCH-PORT"  # no such node: the advice names the dialout group


@pytest.fixture
def pty_path():
    master, slave = os.openpty()
    tty.setraw(master)
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_permission_and_busy_messages_name_the_fix():
    denied = port_error(NO_GROUP, OSError(errno.EACCES, "Permission denied"))
    assert NO_GROUP in str(denied)
    assert "dialout" in str(denied)
    assert denied.reason == "denied"
    busy = port_error(NO_GROUP, OSError(errno.EBUSY, "Device or resource busy"))
    assert "busy" in str(busy)
    assert "close it" in str(busy)
    assert busy.reason == "busy"


def test_every_message_is_one_line_naming_the_port_and_who():
    for code in (errno.ENOENT, errno.EACCES, errno.EBUSY, errno.EIO):
        err = port_error("/dev/ttyQ", OSError(code, "boom\nsecond line"), "sleeve", "try X")
        text = str(err)
        assert text.startswith("sleeve: cannot open /dev/ttyQ: ")
        assert text.endswith("; try X")
        assert "\n" not in text
        assert isinstance(err, PortError)


def test_a_missing_port_says_where_to_look():
    with pytest.raises(PortError) as exc:
        open_port("/dev/ttyXRM-NOPE")
    assert exc.value.reason == "missing"
    assert exc.value.port == "/dev/ttyXRM-NOPE"
    assert "ls /dev/serial/by-id" in str(exc.value)
    assert "xrm-teleop devices" in str(exc.value)


def test_second_open_of_the_same_port_reports_busy(pty_path):
    first = open_port(pty_path)
    try:
        with pytest.raises(PortError, match="busy") as exc:
            open_port(pty_path)
        assert exc.value.reason == "busy"
    finally:
        first.close()
    open_port(pty_path).close()  # released on close


def test_urls_open_too_and_an_unknown_scheme_is_a_port_error():
    port = open_port("loop://", timeout_s=0.1)
    try:
        port.write(b"ab")
        assert port.read(2) == b"ab"
    finally:
        port.close()
    with pytest.raises(PortError) as exc:
        open_port("nosuchscheme://x")
    assert exc.value.reason == "other"


def test_permission_is_recognised_through_pyserial_wrapping():
    wrapped = serial.SerialException(errno.EACCES, "could not open port: Permission denied")
    assert is_permission_error(wrapped)
    assert is_permission_error(PermissionError("no"))
    try:
        try:
            raise OSError(errno.EPERM, "not permitted")
        except OSError as inner:
            raise RuntimeError("probe failed") from inner
    except RuntimeError as outer:
        assert is_permission_error(outer)
    assert is_permission_error(port_error("/dev/x", wrapped))
    assert not is_permission_error(port_error("/dev/x", OSError(errno.EBUSY, "busy")))
    assert not is_permission_error(OSError(errno.ENOENT, "gone"))
    assert not is_permission_error(None)


def test_may_open_checks_access_without_opening(tmp_path, monkeypatch, pty_path):
    assert may_open(pty_path)
    assert may_open(str(tmp_path / "not-a-node"))  # nothing to check: the open will tell
    monkeypatch.setattr(os, "access", lambda p, mode, **k: p != pty_path)
    assert not may_open(pty_path)


# --------------------------------------------------------------------------- ReconnectingLink


class FakePort:
    def __init__(self, chunks=(), fail_read=False, fail_write=False):
        self.chunks = list(chunks)
        self.fail_read = fail_read
        self.fail_write = fail_write
        self.written = bytearray()
        self.asked: list[int] = []
        self.flushed = False
        self.closed = False
        self.in_waiting = 3

    def read(self, n):
        self.asked.append(n)
        if self.fail_read:
            raise serial.SerialException(errno.EIO, "Input/output error")
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data):
        if self.fail_write:
            raise serial.SerialTimeoutException("Write timeout")
        self.written += data

    def flush(self):
        self.flushed = True

    def close(self):
        self.closed = True


class Handler:
    """Records what the link tells it; ``ports`` are what reopen() hands out, in order."""

    def __init__(self, ports=()):
        self.ports = list(ports)
        self.data: list[bytes] = []
        self.lost_reasons: list[str] = []
        self.reopens = 0
        self.reopened_ports: list = []
        self.link: ReconnectingLink | None = None
        self.fail_on: bytes | None = None

    def received(self, data, now_s):
        if data and data == self.fail_on:
            raise ValueError("bad frame")
        self.data.append(data)

    def reopen(self):
        self.reopens += 1
        if not self.ports:
            raise PortError("gone", "/dev/x", "missing")
        return self.ports.pop(0)

    def reopened(self, port, now_s):
        assert self.link is not None
        assert self.link.lock._is_owned()  # called with the link's lock held
        self.reopened_ports.append(port)

    def lost(self, reason, now_s):
        self.lost_reasons.append(reason)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make(port, ports=(), **kw):
    handler, clock = Handler(ports), Clock()
    link = ReconnectingLink(handler, port, retry_s=1.0, clock=clock, **kw)
    handler.link = link
    return link, handler, clock


def test_reads_feed_the_handler_in_the_size_asked():
    port = FakePort([b"ab", b"c"])
    link, handler, _ = make(port)
    link.step()
    link.step()
    link.step()
    assert handler.data == [b"ab", b"c", b""]
    assert port.asked == [3, 3, 3]  # what is waiting, by default
    sized, _, _ = make(FakePort(), read_size=256)
    sized.step()
    assert sized.port.asked == [256]


def test_the_handler_gets_the_time_the_read_returned():
    class SlowPort(FakePort):
        def read(self, n):
            clock.t += 0.05  # blocked for the port's read timeout
            return super().read(n)

    link, handler, clock = make(SlowPort([b"x"]))
    times = []
    handler.received = lambda data, now_s: times.append(now_s)
    link.step()
    assert times == [0.05]


def test_a_read_error_drops_once_and_reopens_every_retry_s():
    old, new = FakePort(fail_read=True), FakePort([b"back"])
    link, handler, clock = make(old, ports=[])
    link.step()
    assert not link.connected
    assert old.closed
    assert handler.lost_reasons == ["read: Input/output error, EIO"]
    clock.t = 0.99
    link.step()
    assert handler.reopens == 0  # not before retry_s
    clock.t = 1.0
    link.step()
    assert handler.reopens == 1  # refused: try again a retry_s later
    handler.ports.append(new)
    clock.t = 1.5
    link.step()
    assert handler.reopens == 1
    clock.t = 2.0
    link.step()
    assert handler.reopened_ports == [new]
    assert link.port is new
    link.step()
    assert handler.data == [b"back"]
    assert handler.lost_reasons == ["read: Input/output error, EIO"]  # once per loss


def test_drop_can_ask_for_an_immediate_reopen():
    new = FakePort()
    link, handler, clock = make(FakePort(), ports=[new])
    link.drop("stalled", retry_in_s=0.0)
    link.drop("again")  # already dropped: nothing more happens
    assert handler.lost_reasons == ["stalled"]
    link.step()
    assert link.port is new


def test_a_failed_write_drops_and_writing_while_dropped_does_nothing():
    port = FakePort(fail_write=True)
    link, handler, _ = make(port)
    assert not link.write(b"x")
    assert handler.lost_reasons == ["write: Write timeout"]
    assert not link.write(b"y")
    ok, _, _ = make(FakePort())
    assert ok.write(b"z")
    assert ok.port.written == b"z"


def test_a_handler_error_is_a_lost_device_not_a_dead_reader():
    link, handler, _ = make(FakePort([b"boom"]))
    handler.fail_on = b"boom"
    link.step()  # does not raise
    assert handler.lost_reasons == ["I/O error: ValueError('bad frame')"]


def test_stop_ends_reopening_and_close_flushes_and_closes():
    port = FakePort()
    link, handler, clock = make(FakePort(fail_read=True), ports=[port])
    link.step()
    link.stop()
    clock.t = 10.0
    link.step()
    assert handler.reopens == 0
    live, _, _ = make(port)
    live.close()
    assert port.flushed
    assert port.closed
    assert not live.connected


def test_closed_is_whether_stop_ran():
    link, _, _ = make(FakePort())
    assert not link.closed
    link.stop()
    assert link.closed
    assert link.connected  # the port stays open for a last write until close()


def test_the_background_reader_runs_until_stopped():
    port = FakePort([b"1", b"2"])
    handler = Handler()
    link = ReconnectingLink(handler, port, retry_s=1.0, pause_s=0.001)
    handler.link = link
    link.start()
    end = time.monotonic() + 3.0
    while b"2" not in handler.data and time.monotonic() < end:
        time.sleep(0.005)
    link.stop()
    assert handler.data[:2] == [b"1", b"2"]
    # stopped: stop() returned with the reader thread ended, so nothing more can be read
    assert link._thread is not None and not link._thread.is_alive()
    asked, n = len(port.asked), len(handler.data)
    port.chunks.append(b"3")
    assert (len(port.asked), len(handler.data)) == (asked, n)
