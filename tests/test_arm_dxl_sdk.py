"""dynamixel-sdk, as any other program would use it, against the bus emulator on a pty.

The SDK's own PortHandler and Protocol 1.0 PacketHandler (not this project's wrapper): ping,
read and write of every register class, sync write, broadcast, REG_WRITE + ACTION, checksum,
range and instruction errors, status return levels, and the physics answering the bus.
"""

from __future__ import annotations

import math
import time

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from xrm_teleop.ax12 import (
    ERR_CHECKSUM,
    ERR_INSTRUCTION,
    ERR_RANGE,
    GOAL_POSITION,
    MOVING_SPEED,
    PRESENT_POSITION,
    REGISTERED,
    REGISTERS,
    STATUS_RETURN_LEVEL,
    TORQUE_ENABLE,
    TORQUE_LIMIT,
)
from xrm_teleop.devices.arm.protocol1 import (
    BROADCAST_ID,
    BULK_READ,
    packet,
)
from xrm_teleop.devices.emulators.dynamixel import AxBusEmulator
from xrm_teleop.devices.emulators.serve import Server


@pytest.fixture
def sdk_bus(monkeypatch):
    # The SDK waits 2 x 16 ms + 2 ms for a reply; on a loaded 2-core test machine the
    # emulator's thread is sometimes scheduled later than that. Real timing is benchmarked.
    import dynamixel_sdk.port_handler as sdk_port

    monkeypatch.setattr(sdk_port, "LATENCY_TIMER", 100)
    emu = AxBusEmulator()
    server = Server(emu, name="bus")
    port = PortHandler(server.open_pty())
    assert port.openPort()  # the SDK opens the pty path itself, at 1 Mbps
    yield emu, port, PacketHandler(1.0)
    port.closePort()
    server.close()
    emu.close()


def test_ping_finds_four_ax12a(sdk_bus):
    _, port, ph = sdk_bus
    for ident in (1, 2, 3, 4):
        model, comm, error = ph.ping(port, ident)
        assert (model, comm, error) == (12, COMM_SUCCESS, 0)
    assert ph.ping(port, 5)[1] == COMM_RX_TIMEOUT  # "There is no status packet!"


def test_every_register_reads_through_the_sdk(sdk_bus):
    emu, port, ph = sdk_bus
    servo = emu.servo(2)
    for reg in REGISTERS:
        if reg.size == 2:
            value, comm, error = ph.read2ByteTxRx(port, 2, reg.address)
        else:
            value, comm, error = ph.read1ByteTxRx(port, 2, reg.address)
        assert (comm, error) == (COMM_SUCCESS, 0), reg.name
        if reg.address < PRESENT_POSITION or reg.address > 46:  # not changing under physics
            assert value == servo.value(reg.address), reg.name


def test_writes_of_each_register_class(sdk_bus):
    emu, port, ph = sdk_bus
    cases = [
        (1, 25, 1),  # RAM, 1 byte: LED
        (2, GOAL_POSITION, 600),  # RAM, 2 bytes
        (1, 5, 10),  # EEPROM, 1 byte: Return Delay Time
        (2, 14, 900),  # EEPROM, 2 bytes: Max Torque
    ]
    for size, address, value in cases:
        write = ph.write1ByteTxRx if size == 1 else ph.write2ByteTxRx
        read = ph.read1ByteTxRx if size == 1 else ph.read2ByteTxRx
        assert write(port, 3, address, value) == (COMM_SUCCESS, 0)
        assert read(port, 3, address) == (value, COMM_SUCCESS, 0)
        assert emu.servo(3).value(address) == value
    # read-only, and out of range: the range error, nothing written
    assert ph.write2ByteTxRx(port, 3, PRESENT_POSITION, 5) == (COMM_SUCCESS, ERR_RANGE)
    assert ph.write2ByteTxRx(port, 3, TORQUE_LIMIT, 2000) == (COMM_SUCCESS, ERR_RANGE)
    assert emu.servo(3).value(TORQUE_LIMIT) == 1023


def test_sync_write_and_broadcast(sdk_bus):
    emu, port, ph = sdk_bus
    group = GroupSyncWrite(port, ph, GOAL_POSITION, 4)
    for ident, goal in ((1, 450), (2, 500), (3, 550), (4, 600)):
        assert group.addParam(ident, [goal & 0xFF, goal >> 8, 30, 0])
    assert group.txPacket() == COMM_SUCCESS
    assert ph.read2ByteTxRx(port, 4, GOAL_POSITION)[0] == 600
    assert [s.value(GOAL_POSITION) for s in emu.bus] == [450, 500, 550, 600]
    assert [s.value(MOVING_SPEED) for s in emu.bus] == [30] * 4
    assert ph.write2ByteTxOnly(port, BROADCAST_ID, TORQUE_LIMIT, 400) == COMM_SUCCESS
    assert ph.read2ByteTxRx(port, 1, TORQUE_LIMIT)[0] == 400
    assert [s.value(TORQUE_LIMIT) for s in emu.bus] == [400] * 4


def test_reg_write_then_action(sdk_bus):
    emu, port, ph = sdk_bus
    assert ph.regWriteTxRx(port, 2, GOAL_POSITION, 2, [0x20, 0x02]) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, REGISTERED) == (1, COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 2, GOAL_POSITION)[0] == 512  # not yet
    assert ph.action(port, BROADCAST_ID) == COMM_SUCCESS
    assert ph.read2ByteTxRx(port, 2, GOAL_POSITION)[0] == 0x220
    assert ph.read1ByteTxRx(port, 2, REGISTERED)[0] == 0


def raw_exchange(port, ph, data: bytes):
    """Send bytes as they are and read one status packet with the SDK's own receiver."""
    port.clearPort()
    port.writePort(data)
    port.setPacketTimeout(6)
    return ph.rxPacket(port)


def test_checksum_and_instruction_errors(sdk_bus):
    _, port, ph = sdk_bus
    bad = bytearray(packet(1, 0x02, bytes((PRESENT_POSITION, 2))))
    bad[-1] ^= 0x0F
    status, comm = raw_exchange(port, ph, bytes(bad))
    assert comm == COMM_SUCCESS and status[4] == ERR_CHECKSUM
    status, comm = raw_exchange(port, ph, packet(2, BULK_READ, bytes((0, 2, 2, 36))))
    assert comm == COMM_SUCCESS and status[4] == ERR_INSTRUCTION  # AX has no BULK_READ
    assert ph.read2ByteTxRx(port, 1, PRESENT_POSITION)[1:] == (COMM_SUCCESS, 0)  # in step again


def test_status_return_levels(sdk_bus):
    emu, port, ph = sdk_bus
    assert ph.write1ByteTxRx(port, 1, STATUS_RETURN_LEVEL, 1) == (COMM_SUCCESS, 0)
    comm, _ = ph.write2ByteTxRx(port, 1, TORQUE_LIMIT, 700)
    assert comm == COMM_RX_TIMEOUT  # level 1 answers no WRITE ...
    assert ph.read2ByteTxRx(port, 1, TORQUE_LIMIT) == (700, COMM_SUCCESS, 0)  # ... but did it
    assert ph.write1ByteTxOnly(port, 1, STATUS_RETURN_LEVEL, 0) == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 1, 3)[1] == COMM_RX_TIMEOUT  # level 0: READ unanswered
    assert ph.ping(port, 1)[1] != COMM_SUCCESS  # the SDK's ping reads the model: it fails too
    status, comm = raw_exchange(port, ph, packet(1, 0x01))
    assert comm == COMM_SUCCESS and status[:5] == [0xFF, 0xFF, 1, 2, 0]  # a bare PING answers
    assert emu.servo(1).table[STATUS_RETURN_LEVEL] == 0


def test_the_sdk_drives_the_simulated_arm(sdk_bus):
    emu, port, ph = sdk_bus
    start = ph.read2ByteTxRx(port, 1, PRESENT_POSITION)[0]
    assert ph.write2ByteTxRx(port, 1, GOAL_POSITION, start + 60) == (COMM_SUCCESS, 0)
    # torque off: the arm stays put for 0.3 s of the emulator's physics, counted in its steps
    # (a loaded machine cannot make this pass by simulating nothing)
    due = emu.stats["steps"] + math.ceil(0.3 / emu.period_s)
    deadline = time.monotonic() + 30.0  # a guard against hanging, not a timing assertion
    while emu.stats["steps"] < due and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emu.stats["steps"] >= due
    assert abs(ph.read2ByteTxRx(port, 1, PRESENT_POSITION)[0] - start) <= 2
    assert ph.write1ByteTxRx(port, 1, TORQUE_ENABLE, 1) == (COMM_SUCCESS, 0)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        position = ph.read2ByteTxRx(port, 1, PRESENT_POSITION)[0]
        if abs(position - (start + 60)) <= 3:
            break
        time.sleep(0.05)
    assert abs(position - (start + 60)) <= 3
