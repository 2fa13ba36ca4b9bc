"""The Protocol 1.0 bus through dynamixel-sdk: ping, read, write, sync write, and their timing.

The packets are dynamixel-sdk's (``PacketHandler(1.0)``, ``GroupSyncWrite``); this module adds
what a 20 Hz control loop needs around them (docs/ax12.md, "dynamixel-sdk"):

- ``BusPort``, a ``PortHandler`` that opens its port through ``serial_link.open_port``
  (exclusive, so a second program gets "busy" instead of sharing the bus; one-line errors with
  the next step; pyserial URLs such as ``socket://`` work too) and whose reads block until the
  bytes asked for arrive or the reply's deadline passes. The SDK opens with ``timeout=0`` and
  spins on ``readPort`` until a reply or its timeout: a core (and the GIL) busy for the whole
  wait. Polling in 1 ms slices instead still woke the thread, and took the GIL, 1,000 times a
  second; on a loaded 2-core machine each wake can be descheduled holding the GIL, and a bus
  emulator in the same process (the tests) then answered late: 25-59 of 1,000 READs missed
  their 34 ms deadline, 0-43 with the blocking read (docs/ax12.md, "Timing under load").
- The reply timeout from the latency timer actually in use. The SDK waits
  ``2 x LATENCY_TIMER + 2 ms`` plus the packet's wire time with ``LATENCY_TIMER = 16``: right
  for a default FTDI, 8x too long for one set to 1 ms (each silent servo would cost 34 ms).
- ``Reply``: the data, the status error byte and the SDK's result code in one record, a read
  counted failed unless it brought exactly the bytes asked for.
- ``BusPortError``: the port itself failed (an unplugged adapter, a closed pty or socket). The
  SDK lets pyserial's errors through as they come (``termios.error`` from a flush, an
  ``OSError`` EIO/ENXIO from a write, ``SerialException``); every exchange turns them into this
  one error, which the arm handles like any lost device.
"""

from __future__ import annotations

import contextlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite, PacketHandler, PortHandler

from xrm_teleop.ax12 import (
    TORQUE_ENABLE,
)
from xrm_teleop.devices.arm import BusPortError
from xrm_teleop.devices.arm.protocol1 import (
    BROADCAST_ID,
)
from xrm_teleop.devices.serial_link import PORT_ERRORS, describe_port_error, open_port


def comm_text(result: int) -> str:
    """The SDK's words for a result code (e.g. -3001 "There is no status packet!")."""
    text = PacketHandler(1.0).getTxRxResult(result)
    return text.replace("[TxRxResult] ", "") or f"result {result}"


class BusPort(PortHandler):
    """dynamixel-sdk's port, opened exclusively with a read timeout (see the module doc)."""

    def __init__(self, port_name: str, latency_timer_ms: float) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 (the SDK's name)
        if self.is_open:
            self.closePort()
        self.ser = open_port(self.port_name, baudrate=self.baudrate, timeout_s=0.0, who="arm")
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = 10_000.0 / self.baudrate  # ms per byte at 8N1
        return True

    def readPort(self, length: int) -> bytes:  # noqa: N802
        """Up to ``length`` bytes, blocking until they are all here or the reply is due."""
        left_ms = self.packet_timeout - self.getTimeSinceStart() if self.packet_timeout else 0.0
        timeout_s = max(0.0, left_ms / 1e3)
        if timeout_s != self.ser.timeout:
            self.ser.timeout = timeout_s
        return self.ser.read(length)

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802
        """The SDK's reply timeout, from the latency timer in use instead of its 16 ms."""
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 2.0
        )


@dataclass(frozen=True, slots=True)
class Reply:
    """One exchange: ``ok`` when a well-formed status packet came (its error byte aside)."""

    ok: bool
    data: bytes = b""
    error: int = 0  # the status packet's error byte
    comm: int = COMM_SUCCESS  # dynamixel-sdk's result code

    @property
    def problem(self) -> str:
        """Why ``ok`` is False, in the SDK's words."""
        if self.ok:
            return ""
        if self.comm == COMM_SUCCESS:
            return "status packet without the data asked for"
        return comm_text(self.comm)


def sysfs_latency_timer_ms(port: str) -> int | None:
    """The FTDI latency timer Linux reports for ``port`` (/dev/ttyUSBn, or a by-id link)."""
    try:
        name = Path(os.path.realpath(port)).name
    except OSError:
        return None
    if not re.fullmatch(r"ttyUSB\d+", name):
        return None
    path = Path("/sys/bus/usb-serial/devices") / name / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


class DxlBus:
    """One open Protocol 1.0 bus. Every call returns; none raises for a silent servo."""

    def __init__(self, port: str, baud: int, latency_timer_ms: float) -> None:
        self.name = port
        self.port = BusPort(port, latency_timer_ms)
        self.port.baudrate = baud  # openPort opens at this rate (setBaudRate's fixed list)
        self.packets = PacketHandler(1.0)
        try:
            opened = self.port.openPort()
        except PORT_ERRORS as exc:  # gone between its open and the buffer flush after it
            raise BusPortError(
                f"arm: the bus port {port} failed as it opened ({describe_port_error(exc)})"
            ) from None
        if not opened:
            raise ValueError(f"baud {baud}: not a rate dynamixel-sdk can set")
        self.closed = False

    @property
    def latency_timer_ms(self) -> float:
        return self.port.latency_timer_ms

    def release(self) -> None:
        """Make the port usable after an exchange was cut short (Ctrl-C inside the SDK).

        The SDK marks the port busy while it waits for a reply and clears the mark only when
        the wait ends; an interrupt in between would leave every later call ``PORT_BUSY``,
        the torque-off included.
        """
        self.port.is_using = False
        with contextlib.suppress(Exception):
            self.port.clearPort()

    def _port_failed(self, what: str, exc: BaseException) -> BusPortError:
        self.release()  # the SDK's busy mark would refuse the torque off that follows
        return BusPortError(
            f"arm: the bus port {self.name} failed during {what} ({describe_port_error(exc)}): "
            "the USB adapter was unplugged or lost power"
        )

    def ping(self, ident: int) -> tuple[int, Reply]:
        """(model number, reply): a PING, then a READ of the model number (the SDK's ping)."""
        try:
            model, comm, error = self.packets.ping(self.port, ident)
        except PORT_ERRORS as exc:
            raise self._port_failed(f"a PING of ID {ident}", exc) from None
        return model, Reply(comm == COMM_SUCCESS, b"", error, comm)

    def read(self, ident: int, address: int, length: int) -> Reply:
        try:
            data, comm, error = self.packets.readTxRx(self.port, ident, address, length)
        except PORT_ERRORS as exc:
            raise self._port_failed(f"a READ of ID {ident}", exc) from None
        data = bytes(data or b"")
        ok = comm == COMM_SUCCESS and len(data) == length
        return Reply(ok, data if ok else b"", error, comm)

    def write(self, ident: int, address: int, data: bytes) -> Reply:
        """WRITE, waiting for the status packet (the servo must have Status Return Level 2)."""
        try:
            comm, error = self.packets.writeTxRx(self.port, ident, address, len(data), list(data))
        except PORT_ERRORS as exc:
            raise self._port_failed(f"a WRITE to ID {ident}", exc) from None
        return Reply(comm == COMM_SUCCESS, b"", error, comm)

    def write_no_reply(self, ident: int, address: int, data: bytes) -> int:
        """WRITE without waiting (broadcast, or a servo with Status Return Level < 2)."""
        try:
            return self.packets.writeTxOnly(self.port, ident, address, len(data), list(data))
        except PORT_ERRORS as exc:
            raise self._port_failed(f"a WRITE to ID {ident}", exc) from None

    def sync_write(self, address: int, length: int, data: dict[int, bytes]) -> int:
        """One broadcast SYNC_WRITE of ``length`` bytes at ``address`` per servo; no reply."""
        group = GroupSyncWrite(self.port, self.packets, address, length)
        for ident, values in data.items():
            group.addParam(ident, list(values))
        try:
            return group.txPacket()
        except PORT_ERRORS as exc:
            raise self._port_failed("a SYNC_WRITE", exc) from None

    def torque_off_all(self) -> int:
        """Broadcast Torque Enable = 0: every servo that hears it lets go; no reply to wait for."""
        self.release()
        return self.write_no_reply(BROADCAST_ID, TORQUE_ENABLE, b"\x00")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(Exception):
            self.port.closePort()


def open_bus(port: str, baud: int, latency_timer_ms: float) -> tuple[DxlBus, int | None]:
    """The bus on ``port``, waiting for replies by the latency timer Linux reports for it
    (``latency_timer_ms`` where it reports none); also returns the reported timer."""
    measured = sysfs_latency_timer_ms(port)
    latency = latency_timer_ms if measured is None else measured
    return DxlBus(port, baud, latency), measured
