"""The AX-12A / AX-18A control table and Protocol 1.0 constants, defined once.

The real-arm backend (``devices/arm/xrm.py``) and the bus emulator
(``devices/emulators/dynamixel.py``) both read these. Facts: docs/ax12.md ("Control table",
"Protocol 1.0 packets"). Nothing here imports dynamixel-sdk.
"""

from __future__ import annotations

from dataclasses import dataclass

# ---- Protocol 1.0 ------------------------------------------------------------------------
HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE

PING, READ, WRITE, REG_WRITE, ACTION, RESET = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
SYNC_WRITE, BULK_READ = 0x83, 0x92

# Status error byte, bit -> name (docs/ax12.md, "Protocol 1.0 packets").
ERR_VOLTAGE = 1 << 0
ERR_ANGLE = 1 << 1
ERR_OVERHEAT = 1 << 2
ERR_RANGE = 1 << 3
ERR_CHECKSUM = 1 << 4
ERR_OVERLOAD = 1 << 5
ERR_INSTRUCTION = 1 << 6
ERROR_NAMES: dict[int, str] = {
    ERR_VOLTAGE: "input voltage",
    ERR_ANGLE: "angle limit",
    ERR_OVERHEAT: "overheating",
    ERR_RANGE: "range",
    ERR_CHECKSUM: "checksum",
    ERR_OVERLOAD: "overload",
    ERR_INSTRUCTION: "instruction",
}
# Conditions of the servo itself (they persist while they last); the others describe the
# instruction packet just answered.
CONDITION_ERRORS = ERR_VOLTAGE | ERR_OVERHEAT | ERR_OVERLOAD
PACKET_ERRORS = ERR_ANGLE | ERR_RANGE | ERR_CHECKSUM | ERR_INSTRUCTION


def error_names(error: int) -> list[str]:
    """The names of the bits set in a status error byte, lowest bit first."""
    return [name for bit, name in ERROR_NAMES.items() if error & bit]


def checksum(body: bytes | bytearray | list[int]) -> int:
    """~(ID + LENGTH + INSTRUCTION/ERROR + params) & 0xFF over the bytes after the header."""
    return ~sum(body) & 0xFF


def packet(ident: int, code: int, params: bytes | bytearray = b"") -> bytes:
    """An instruction (code = instruction) or status (code = error byte) packet."""
    body = bytes((ident, len(params) + 2, code)) + bytes(params)
    return HEADER + body + bytes((checksum(body),))


# ---- the control table ---------------------------------------------------------------------
@dataclass(frozen=True)
class Register:
    address: int
    size: int  # bytes, little-endian
    name: str
    writable: bool
    eeprom: bool
    low: int = 0  # accepted values when writable (a write outside is a range error)
    high: int = 0


TABLE_SIZE = 50  # addresses 0-49 exist; 45 is reserved (reads 0)

REGISTERS: tuple[Register, ...] = (
    Register(0, 2, "Model Number", False, True),
    Register(2, 1, "Firmware Version", False, True),
    Register(3, 1, "ID", True, True, 0, 253),
    Register(4, 1, "Baud Rate", True, True, 0, 254),
    Register(5, 1, "Return Delay Time", True, True, 0, 254),
    Register(6, 2, "CW Angle Limit", True, True, 0, 1023),
    Register(8, 2, "CCW Angle Limit", True, True, 0, 1023),
    Register(11, 1, "Temperature Limit", True, True, 0, 150),
    Register(12, 1, "Min Voltage Limit", True, True, 50, 250),
    Register(13, 1, "Max Voltage Limit", True, True, 50, 250),
    Register(14, 2, "Max Torque", True, True, 0, 1023),
    Register(16, 1, "Status Return Level", True, True, 0, 2),
    Register(17, 1, "Alarm LED", True, True, 0, 127),
    Register(18, 1, "Shutdown", True, True, 0, 127),
    Register(24, 1, "Torque Enable", True, False, 0, 1),
    Register(25, 1, "LED", True, False, 0, 1),
    Register(26, 1, "CW Compliance Margin", True, False, 0, 255),
    Register(27, 1, "CCW Compliance Margin", True, False, 0, 255),
    Register(28, 1, "CW Compliance Slope", True, False, 1, 254),
    Register(29, 1, "CCW Compliance Slope", True, False, 1, 254),
    Register(30, 2, "Goal Position", True, False, 0, 1023),
    Register(32, 2, "Moving Speed", True, False, 0, 2047),
    Register(34, 2, "Torque Limit", True, False, 0, 1023),
    Register(36, 2, "Present Position", False, False),
    Register(38, 2, "Present Speed", False, False),
    Register(40, 2, "Present Load", False, False),
    Register(42, 1, "Present Voltage", False, False),
    Register(43, 1, "Present Temperature", False, False),
    Register(44, 1, "Registered", False, False),
    Register(46, 1, "Moving", False, False),
    Register(47, 1, "Lock", True, False, 0, 1),
    Register(48, 2, "Punch", True, False, 0, 1023),
)
BY_ADDRESS: dict[int, Register] = {r.address: r for r in REGISTERS}

# The addresses the code uses by name.
MODEL_NUMBER, FIRMWARE, ID_ADDR, BAUD_RATE, RETURN_DELAY = 0, 2, 3, 4, 5
CW_ANGLE_LIMIT, CCW_ANGLE_LIMIT, TEMPERATURE_LIMIT = 6, 8, 11
MIN_VOLTAGE, MAX_VOLTAGE, MAX_TORQUE = 12, 13, 14
STATUS_RETURN_LEVEL, ALARM_LED, SHUTDOWN = 16, 17, 18
TORQUE_ENABLE, LED = 24, 25
CW_MARGIN, CCW_MARGIN, CW_SLOPE, CCW_SLOPE = 26, 27, 28, 29
GOAL_POSITION, MOVING_SPEED, TORQUE_LIMIT = 30, 32, 34
PRESENT_POSITION, PRESENT_SPEED, PRESENT_LOAD = 36, 38, 40
PRESENT_VOLTAGE, PRESENT_TEMPERATURE, REGISTERED, MOVING, LOCK, PUNCH = 42, 43, 44, 46, 47, 48

MODEL_NUMBERS: dict[str, int] = {"AX-12A": 12, "AX-18A": 18}
MODEL_NAMES: dict[int, str] = {v: k for k, v in MODEL_NUMBERS.items()}

# Factory defaults that differ between the two models (docs/ax12.md).
TEMPERATURE_LIMIT_DEFAULT = {"AX-12A": 70, "AX-18A": 75}
MAX_TORQUE_DEFAULT = {"AX-12A": 1023, "AX-18A": 983}


def register_at(address: int) -> Register | None:
    """The register starting at ``address`` or containing it (the high byte of a word)."""
    reg = BY_ADDRESS.get(address)
    if reg is None:
        low = BY_ADDRESS.get(address - 1)
        if low is not None and low.size == 2:
            return low
    return reg


def word(data: bytes | bytearray | list[int], offset: int = 0) -> int:
    return data[offset] | (data[offset + 1] << 8)


def register_value(table: bytes | bytearray, reg: Register) -> int:
    """``reg``'s value in a control table read from address 0 (a word for 2-byte ones)."""
    return word(table, reg.address) if reg.size == 2 else table[reg.address]


def le16(value: int) -> bytes:
    return bytes((value & 0xFF, (value >> 8) & 0xFF))
