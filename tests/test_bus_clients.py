"""Two Protocol 1.0 libraries this project did not write drive the bus emulator: pypot
(Poppy project, ``pypot.dynamixel.DxlIO``) and pyax12 (``pyax12.connection.Connection``).

They are test-only extras (``pip install -e '.[bus-clients]'``); without them these tests skip.
Each test's e-manual facts are cited in docs/ax12.md ("Checked with other people's software").

pypot flushes its output buffer before every packet; on a pty the kernel can discard a write
that has no reply (SYNC_WRITE) when the next flush comes microseconds later, before any reader
can see it, however fast it reads (docs/ax12.md, "pypot on a pty"). So pypot reads on the pty,
where every packet waits for its reply, and writes over TCP (``socket://``), as on a real
adapter where the bytes have left before the flush; on the pty, the test accounts for every
write: those the emulator got took effect, and only those never reached it are lost.
"""

from __future__ import annotations

import time

import pytest
from bus_helpers import ServedBus

from xrm_teleop.ax12 import (
    ERR_OVERLOAD,
    MOVING_SPEED,
    PUNCH,
    SHUTDOWN,
    STATUS_RETURN_LEVEL,
    TORQUE_LIMIT,
    word,
)
from xrm_teleop.devices.emulators.dynamixel import AxBusConfig, AxBusEmulator
from xrm_teleop.devices.emulators.serve import Server

pypot_dynamixel = pytest.importorskip("pypot.dynamixel", reason="pypot not installed")


def wait_until(condition, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


@pytest.fixture
def bus():
    b = ServedBus(AxBusConfig(return_delay=0))
    yield b
    b.close()


@pytest.fixture
def dxl(bus):
    """pypot on the pty."""
    io = pypot_dynamixel.DxlIO(bus.port, baudrate=1_000_000, convert=False)
    yield io
    io.close()


@pytest.fixture
def tcp_bus(monkeypatch):
    """The emulator on TCP, and pypot opening ``socket://`` URLs through pyserial."""
    import serial
    from pypot.dynamixel.io import abstract_io

    emu = AxBusEmulator(AxBusConfig(return_delay=0))
    server = Server(emu, name="bus")
    server.listen_tcp()
    emu.start()
    monkeypatch.setattr(
        abstract_io.serial, "Serial", lambda url, baudrate, **kw: serial.serial_for_url(url, **kw)
    )
    yield emu, server.url
    server.close()
    emu.close()


@pytest.fixture
def tcp_dxl(tcp_bus):
    emu, url = tcp_bus
    io = pypot_dynamixel.DxlIO(url, convert=False)
    yield emu, io
    io.close()


# ---- pypot -----------------------------------------------------------------------------------
def test_pypot_scans_the_four_servos_and_reads_their_control_tables(dxl):
    assert dxl.scan(range(10)) == [1, 2, 3, 4]
    assert dxl.get_model((1, 2, 3, 4)) == ("AX-12",) * 4
    assert dxl.get_angle_limit((1,)) == ((0, 1023),)
    assert dxl.get_return_delay_time((1,)) == (0,)
    assert dxl.get_max_torque((3,)) == (1023,)
    assert dxl.get_status_return_level((2,)) == (2,)
    assert dxl.get_compliance_slope((4,)) == ((32, 32),)
    assert dxl.get_present_temperature((1,)) == (25,)


def test_pypot_moves_the_arm_with_sync_writes(tcp_dxl):
    bus, dxl = tcp_dxl
    dxl.enable_torque((1, 2))
    dxl.set_moving_speed({1: 150, 2: 150})  # one SYNC_WRITE for both
    dxl.set_goal_position({1: 540, 2: 470})
    assert wait_until(lambda: abs(dxl.get_present_position((1,))[0] - 540) <= 4, 3.0)
    assert abs(dxl.get_present_position((2,))[0] - 470) <= 6
    assert bus.readings.position[0] == pytest.approx(540, abs=4)  # what the physics did


def test_pypot_sees_the_load_at_the_wall_and_the_overload_error(tcp_bus):
    from pypot.dynamixel.error import BaseErrorHandler

    class Seen(BaseErrorHandler):
        errors: list[str] = []

        def handle_overload_error(self, instruction_packet):
            self.errors.append("overload")

    emu, url = tcp_bus
    io = pypot_dynamixel.DxlIO(url, convert=False, error_handler_cls=Seen)
    try:
        io.enable_torque((1, 2, 3, 4))  # the others hold, so the hand meets the wall
        io.set_goal_position({1: 300})  # past the wall at ~390: pushed at the torque cap
        assert wait_until(lambda: (io.get_present_load((1,)) or (0,))[0] & 0x3FF > 900, 3.0)
        assert io.get_present_load((1,))[0] & 0x400  # CW: pushing towards lower positions
        # the factory Shutdown (36) has the overload bit: a few seconds later it lets go
        assert wait_until(lambda: bool(emu.servo(1).conditions & ERR_OVERLOAD), 6.0)
        io.get_present_position((1,))
        assert "overload" in Seen.errors
        assert word(emu.servo(1).table, TORQUE_LIMIT) == 0
    finally:
        io.close()


def test_pypot_status_return_level_read_only(tcp_dxl):
    bus, dxl = tcp_dxl
    dxl.set_status_return_level({3: 1})  # a SYNC_WRITE: no reply to wait for
    assert wait_until(lambda: bus.servo(3).table[STATUS_RETURN_LEVEL] == 1, 1.0)
    assert dxl.get_status_return_level((3,)) == (1,)  # READs still answered
    assert dxl.ping(3)


def test_pypot_write_then_read_loop_loses_none_of_1000_writes(tcp_dxl):
    """Each sync write read back at once: the emulator drains the wire continuously."""
    bus, dxl = tcp_dxl
    lost = 0
    for k in range(1000):
        value = 1 + k % 1000
        dxl.set_moving_speed({1: value})
        if dxl.get_moving_speed((1,)) != (value,):
            lost += 1
    assert lost == 0
    assert word(bus.servo(1).table, MOVING_SPEED) == 1000


def test_pypot_write_then_read_on_a_pty_loses_only_what_never_reached_the_emulator(bus):
    """The kernel's share cannot be zero on a pty (docs/ax12.md: 0-10 of 1,000 on an idle
    2-core machine, up to hundreds under load): a write the emulator received is applied and
    read back, every time; one it never received is what pypot sees lost."""
    dxl = pypot_dynamixel.DxlIO(bus.port, baudrate=1_000_000, convert=False, timeout=1.0)
    received: list[int] = []
    sync_write = bus.emu._sync_write

    def seen(params: bytes) -> None:
        received.append(word(params, 3))  # address, length, then ID and the 2-byte value
        sync_write(params)

    bus.emu._sync_write = seen
    n, lost = 500, []
    try:
        for k in range(n):
            value = 1 + k
            dxl.set_moving_speed({1: value})
            if dxl.get_moving_speed((1,)) != (value,):  # every READ is answered
                lost.append(value)
    finally:
        dxl.close()
    assert received and lost == [v for v in range(1, n + 1) if v not in received]


# ---- pyax12 ----------------------------------------------------------------------------------
@pytest.fixture
def pyax12():
    return pytest.importorskip("pyax12.connection", reason="pyax12 not installed")


def test_pyax12_at_its_default_57600_bps_hears_nothing_from_1_mbps_servos(pyax12, bus):
    conn = pyax12.Connection(port=bus.port)  # pyax12's default: 57,600 bps
    try:
        assert list(conn.scan(range(1, 5))) == []
        assert bus.emu.stats["unheard"] > 0
    finally:
        conn.close()
    conn = pyax12.Connection(port=bus.port, baudrate=1_000_000)
    try:
        assert list(conn.scan(range(1, 5))) == [1, 2, 3, 4]
    finally:
        conn.close()


def test_pyax12_follows_a_servo_moved_to_57600_bps(pyax12, bus):
    conn = pyax12.Connection(port=bus.port, baudrate=1_000_000)
    try:
        conn.write_data(2, 4, 34)  # Baud Rate 34: 2,000,000 / 35 = 57,143 bps (0.8 % off)
    finally:
        conn.close()
    conn = pyax12.Connection(port=bus.port, baudrate=57_600)
    try:
        assert list(conn.scan(range(1, 5))) == [2]
    finally:
        conn.close()


def test_pyax12_control_table_moves_and_error_bits(pyax12, bus):
    from pyax12.status_packet import AngleLimitError, RangeError

    conn = pyax12.Connection(port=bus.port, baudrate=1_000_000)
    try:
        table = dict(conn.get_control_table_tuple(1))
        assert table["model_number"] == "AX-12+" and table["punch"] == 32
        assert table["overload_alarm_shutdown"] == table["overheating_alarm_shutdown"] == "on"
        with pytest.raises(RangeError):  # the e-manual's Punch range starts at 32
            conn.write_data(1, PUNCH, bytes((31, 0)))
        with pytest.raises(RangeError):  # Moving Speed 1024-2047 is for wheel mode
            conn.set_speed(1, 1500)
        conn.write_data(1, 24, 1)  # Torque Enable
        conn.goto(1, 530, speed=120)
        assert wait_until(lambda: abs(conn.get_present_position(1) - 530) <= 4, 3.0)
        conn.write_data(1, SHUTDOWN, 36 | 2)  # Shutdown on the angle-limit error too
        conn.set_cw_angle_limit(1, 400)
        with pytest.raises(AngleLimitError):
            conn.goto(1, 300)
        assert word(bus.emu.servo(1).table, TORQUE_LIMIT) == 0  # output cut
    finally:
        conn.close()

