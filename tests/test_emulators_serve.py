"""The one emulator server: a DeviceCore on a pty or a loopback TCP port, one host at a time."""

from __future__ import annotations

import os
import socket
import time

import pytest
import serial

from xrm_teleop.devices.emulators.serve import Server, parse_tcp
from xrm_teleop.errors import ConfigError


class Echo:
    """A core that upper-cases what it is fed and sends ``pending`` on its next tick."""

    def __init__(self) -> None:
        self.connects = 0
        self.disconnects = 0
        self.ticks = 0
        self.pending = b""

    def feed(self, data: bytes, now_s: float) -> bytes:
        return data.upper()

    def tick(self, now_s: float) -> bytes:
        self.ticks += 1
        out, self.pending = self.pending, b""
        return out

    def idle_s(self, now_s: float) -> float:
        return 0.005

    def on_connect(self, now_s: float) -> bytes:
        self.connects += 1
        return b"HI"

    def on_disconnect(self) -> None:
        self.disconnects += 1


def until(cond, timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def read_exactly(port, n: int, timeout_s: float = 3.0) -> bytes:
    out = b""
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        out += port.read(n - len(out))
    return out


def test_pty_replies_and_unasked_bytes_reach_the_host():
    core = Echo()
    with Server(core) as server:
        path = server.open_pty()
        assert server.url == path
        assert path.startswith("/dev/")
        port = serial.Serial(path, timeout=0.1)
        try:
            port.write(b"ping")
            assert read_exactly(port, 4) == b"PING"
            core.pending = b"tick"
            assert read_exactly(port, 4) == b"tick"
        finally:
            port.close()
    assert core.connects == 0  # a pty has no connection: the device was never "reset"


def test_tcp_on_loopback_with_a_connect_per_host():
    core = Echo()
    with Server(core) as server:
        host, port_number = server.listen_tcp()
        assert host == "127.0.0.1"
        assert port_number > 0
        assert server.url == f"socket://127.0.0.1:{port_number}"
        for n in (1, 2):  # one host after the other; each is greeted as a new one
            # a raw socket: pyserial's open() flushes its input, and could drop the greeting
            host_end = socket.create_connection(("127.0.0.1", port_number), timeout=2.0)
            try:
                assert host_end.recv(2) == b"HI"
                host_end.sendall(b"x")
                assert host_end.recv(1) == b"X"
            finally:
                host_end.close()
            assert until(lambda n=n: core.disconnects == n)
        assert core.connects == 2
        port = serial.serial_for_url(server.url, timeout=0.1)  # and pyserial's socket:// works
        try:
            port.write(b"y")
            got = b""
            end = time.monotonic() + 3.0
            while not got.endswith(b"Y") and time.monotonic() < end:
                got += port.read(8)
            assert got in (b"Y", b"HIY")  # the greeting, unless open() flushed it
        finally:
            port.close()


def test_neither_end_of_a_tcp_bus_holds_small_packets_back():
    """Nagle's algorithm would hold each small write until the last one is ACKed, and a
    delayed ACK comes 40 ms later: every READ after the first in a tick would miss its reply."""
    from xrm_teleop.devices.serial_link import open_port

    with Server(Echo()) as server:
        server.listen_tcp()
        host = open_port(server.url, timeout_s=0.1)  # the drivers' way to open a port
        try:
            assert host._socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
            assert until(lambda: server._client is not None)
            assert server._client.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        finally:
            host.close()


def test_disconnect_drops_a_tcp_host_and_the_next_one_is_served():
    core = Echo()
    with Server(core) as server:
        _, number = server.listen_tcp()
        first = socket.create_connection(("127.0.0.1", number), timeout=2.0)
        try:
            assert first.recv(2) == b"HI"
            server.disconnect()
            assert first.recv(1) == b""  # closed by the device side
            assert core.disconnects == 1
        finally:
            first.close()
        second = socket.create_connection(("127.0.0.1", number), timeout=2.0)
        try:
            assert second.recv(2) == b"HI"
        finally:
            second.close()


def test_disconnect_closes_a_pty_for_good_and_the_core_keeps_running():
    core = Echo()
    with Server(core) as server:
        path = server.open_pty()
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            server.disconnect()
            assert core.disconnects == 1
            with pytest.raises(OSError):  # the device end is gone: EIO, as when unplugged
                for _ in range(100):
                    os.write(fd, b"x")
                    os.read(fd, 1)
            ticks = core.ticks
            assert until(lambda: core.ticks > ticks)
        finally:
            os.close(fd)


def test_a_host_that_does_not_read_costs_bytes_not_timing():
    class Flood(Echo):
        def tick(self, now_s: float) -> bytes:
            self.ticks += 1
            return b"\x55" * 4096

    core = Flood()
    with Server(core) as server:
        path = server.open_pty()
        port = serial.Serial(path, timeout=0)  # opened, never read
        try:
            assert until(lambda: server.overruns > 0)
            ticks = core.ticks
            assert until(lambda: core.ticks > ticks + 10)  # still ticking on time
        finally:
            port.close()


def test_one_transport_per_server_and_close_is_idempotent():
    server = Server(Echo())
    server.open_pty()
    with pytest.raises(RuntimeError, match="already serving"):
        server.listen_tcp()
    server.close()
    server.close()


@pytest.mark.parametrize(
    ("text", "want"),
    [("5757", ("127.0.0.1", 5757)), ("0.0.0.0:80", ("0.0.0.0", 80)), (":9", ("127.0.0.1", 9))],
)
def test_parse_tcp(text, want):
    assert parse_tcp(text) == want


@pytest.mark.parametrize("text", ["host", "host:", "h:99999", "h:port"])
def test_parse_tcp_refuses_what_is_not_a_port(text):
    with pytest.raises(ConfigError, match=r"\[HOST:\]PORT"):
        parse_tcp(text)
