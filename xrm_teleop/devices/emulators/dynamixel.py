"""The simulated XRM as a Dynamixel Protocol 1.0 bus: four AX servos, bytes in, bytes out.

``AxBusEmulator`` is a ``serve.DeviceCore``: ``serve.Server`` puts it on a pty (which
dynamixel-sdk, pypot and pyax12 open as a port) or a TCP port (``xrm-teleop bus-emulator``).
Behind the control table runs the project's own simulated arm (``sim/xrm.SimulatedXRM``: the
PyBullet arm and its servo emulation) at the physics' substep rate: what the bus reads is what
the simulated servos report, and what it writes drives the physics.

Threads: ``feed()`` (the server's I/O thread) parses packets, answers from the latest registers
and changes them, never waiting for the physics; ``start()`` runs the physics on a thread of
its own, one substep (period / substeps, 5 ms by default) at a time in real time, whatever
the host does, and refreshes the Present registers after each. Without ``start()``, ``tick()``
runs the physics instead (deterministic, for tests). A register written between two substeps
takes effect at the next one, as on a servo whose control loop samples its registers.

Packets (docs/ax12.md, "Protocol 1.0 packets"): PING, READ, WRITE, REG_WRITE, ACTION, RESET and
SYNC_WRITE; BULK_READ and unknown instructions get the instruction error; broadcast (0xFE)
never gets a reply. Status Return Level, Return Delay Time, the Baud Rate register against the
line's speed, Shutdown, wheel mode and colliding IDs behave as docs/ax12.md's table says; an
optional timing model adds the wire time and the USB adapter's latency timer.

The parser resynchronises on the next FF FF header after noise, a truncated packet or a bad
checksum (fuzzed in tests/test_emulators_dynamixel.py). Faults on demand (``BusFaults``): a
servo that stops answering, slow replies, corrupted reply bytes.
"""

from __future__ import annotations

import heapq
import itertools
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from xrm_teleop.ax12 import (
    BAUD_RATE,
    BY_ADDRESS,
    CCW_ANGLE_LIMIT,
    CCW_MARGIN,
    CCW_SLOPE,
    CONDITION_ERRORS,
    CW_ANGLE_LIMIT,
    CW_MARGIN,
    CW_SLOPE,
    ERR_ANGLE,
    ERR_CHECKSUM,
    ERR_INSTRUCTION,
    ERR_OVERHEAT,
    ERR_OVERLOAD,
    ERR_RANGE,
    ERR_VOLTAGE,
    FACTORY,
    FIRMWARE,
    GOAL_POSITION,
    ID_ADDR,
    LOCK,
    MAX_TORQUE,
    MAX_VOLTAGE,
    MIN_VOLTAGE,
    MODEL_NUMBER,
    MODELS,
    MOVING,
    MOVING_SPEED,
    PRESENT_LOAD,
    PRESENT_POSITION,
    PRESENT_SPEED,
    PRESENT_TEMPERATURE,
    PRESENT_VOLTAGE,
    RAD_S_PER_SPEED_UNIT,
    REGISTERED,
    RETURN_DELAY,
    SHUTDOWN,
    STATUS_RETURN_LEVEL,
    TABLE_SIZE,
    TEMPERATURE_LIMIT,
    TORQUE_ENABLE,
    TORQUE_LIMIT,
    baud_matches,
    baud_of,
    decode_signed,
    encode_signed,
    is_wheel_mode,
    le16,
    position_to_rad,
    register_at,
    register_value,
    word,
)
from xrm_teleop.config import check
from xrm_teleop.devices.arm.protocol1 import (
    ACTION,
    BROADCAST_ID,
    BULK_READ,
    HEADER,
    PING,
    READ,
    REG_WRITE,
    RESET,
    SYNC_WRITE,
    WRITE,
    checksum,
    packet,
)
from xrm_teleop.devices.arm.timing import USB_FRAME_MS
from xrm_teleop.events import EventLog
from xrm_teleop.signals import CW_BIT, MAGNITUDE_MASK, ServoReadings
from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.servo import ServoBank, ServoConfig
from xrm_teleop.sim.xrm import SimulatedXRM

MAX_WAIT_S = 0.02  # the longest idle_s() ever asks for, so a fault set from outside acts soon
# While the physics runs on its thread, the interpreter switches threads at least this often:
# the I/O thread must get it soon after bytes arrive. At CPython's default 5 ms, each of the
# dozen hand-overs a packet needs can wait that long behind a busy thread of the same process
# (a session's tick beside an in-process emulator): READ round trip p50 8 ms, p90 20-33 ms,
# against 2 ms and 7-9 ms at 0.5 ms (docs/ax12.md, "Timing under load").
SWITCH_INTERVAL_S = 0.0005
WHEEL_LEAD_RAD = 0.05  # how far a wheel-mode servo's set point may run ahead of the horn
BITS_PER_BYTE = 10  # 8N1


# ---- the instruction parser ------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Instruction:
    """One instruction packet as received; ``checksum_ok`` False when its checksum failed."""

    ident: int
    code: int
    params: bytes
    checksum_ok: bool = True


class PacketParser:
    """Instruction packets out of a byte stream, resynchronising on the next FF FF header.

    Noise before a header is dropped. ``FF FF FF`` starts the packet one byte later (ID 0xFF
    does not exist). A LENGTH below 2 drops the header. A complete packet with a bad checksum
    is returned once with ``checksum_ok=False`` and the scan goes on from the byte after its
    header, so a packet hidden inside it (a truncated packet followed by a good one) is found.
    An incomplete packet gives way at once to a complete, valid packet starting inside it, and
    is dropped ``stale_s`` after it began if it never completes.
    """

    def __init__(self, stale_s: float = 0.1) -> None:
        self.stale_s = stale_s
        self.dropped = 0  # bytes thrown away while hunting for a header
        self._buf = bytearray()
        self._since: float | None = None  # when the incomplete head packet was first seen

    def feed(self, data: bytes, now_s: float) -> list[Instruction]:
        self._buf += data
        out: list[Instruction] = []
        while (item := self._next(now_s)) is not None:
            out.append(item)
        return out

    @property
    def pending(self) -> int:
        """Bytes held for a packet not yet complete."""
        return len(self._buf)

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.dropped += n
        self._since = None

    def _next(self, now_s: float) -> Instruction | None:
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # a trailing FF may be the first byte of the next header
                self._drop(len(buf) - (1 if buf.endswith(b"\xff") else 0))
                return None
            if start:
                self._drop(start)
            if len(buf) < 4:
                return None
            ident, length = buf[2], buf[3]
            if ident == 0xFF:
                self._drop(1)
                continue
            if length < 2:
                self._drop(2)
                continue
            total = length + 4
            if len(buf) < total:
                if self._give_way(now_s):
                    continue
                return None
            body = bytes(buf[2 : total - 1])
            item = Instruction(ident, buf[4], bytes(buf[5 : total - 1]))
            if checksum(body) == buf[total - 1]:
                del buf[:total]
                self._since = None
                return item
            self._drop(2)
            return Instruction(item.ident, item.code, item.params, checksum_ok=False)

    def _give_way(self, now_s: float) -> bool:
        """Drop the incomplete head packet if a valid one starts inside it, or it went stale."""
        buf = self._buf
        at = buf.find(HEADER, 2)
        while at >= 0:
            if at + 4 <= len(buf) and buf[at + 2] != 0xFF and buf[at + 3] >= 2:
                end = at + buf[at + 3] + 4
                if end <= len(buf) and checksum(buf[at + 2 : end - 1]) == buf[end - 1]:
                    self._drop(at)
                    return True
            at = buf.find(HEADER, at + 1)
        if self._since is None:
            self._since = now_s
        elif now_s - self._since > self.stale_s:
            self._drop(2)
            return True
        return False


# ---- configuration and faults ------------------------------------------------------------------
@dataclass
class AxBusConfig:
    """The emulated bus: one servo per joint (``signals.JOINTS`` order).

    ``model`` is every joint's: the servo emulation (``sim/servo.ServoBank``) runs one model
    for the whole arm, so the bus cannot report a model it does not simulate.
    ``wire``: replies wait for the bytes' time on the wire at the servo's Baud Rate;
    ``latency_timer_ms``: and for the USB adapter (one USB frame out, the latency timer back),
    as ``devices/arm/timing.py`` estimates a real bus. Both off: replies after Return Delay
    Time only.
    """

    ids: tuple[int, int, int, int] = (1, 2, 3, 4)
    model: str = "AX-12A"
    firmware: int = 24  # any value: the host only prints it
    return_delay: int = 250  # factory Return Delay Time (500 us); 0 answers at once
    stale_packet_s: float = 0.1
    max_catch_up_s: float = 0.2  # physics run at once after a stall; a longer one is skipped
    wire: bool = False
    latency_timer_ms: float = 0.0

    def validate(self) -> None:
        check(len(set(self.ids)) == len(self.ids), "ids", f"IDs repeat: {list(self.ids)}")
        check(all(0 <= i <= 253 for i in self.ids), "ids", "servo IDs are 0-253")
        check(
            self.model in MODELS, "model", f"{self.model!r} is not one of {', '.join(MODELS)}"
        )
        check(0 <= self.firmware <= 255, "firmware", "must be 0-255")
        check(0 <= self.return_delay <= 254, "return_delay", "must be 0-254 (2 us units)")
        check(self.stale_packet_s > 0, "stale_packet_s", "must be > 0")
        check(self.max_catch_up_s > 0, "max_catch_up_s", "must be > 0")
        check(
            0 <= self.latency_timer_ms <= 255,
            "latency_timer_ms",
            "must be 0-255 ms (an FTDI timer is 1-255; 0 = no adapter)",
        )


@dataclass
class BusFaults:
    """Faults on demand. Times are bus seconds (since the emulator's first tick or feed).

    ``silent``: servo ID -> bus time from which it never answers again (until ``revive``).
    ``slow_s``: servo ID -> extra delay before each of its replies.
    ``corrupt_every``: every n-th reply on the bus gets one byte changed (0 = never);
    ``corrupt_next`` replies from now on are corrupted first.
    (Overload and overheating are not faults but the servos' own protection:
    ``ServoConfig.overload_after_s`` and the thermal model.)
    """

    silent: dict[int, float] = field(default_factory=dict)
    slow_s: dict[int, float] = field(default_factory=dict)
    corrupt_every: int = 0
    corrupt_next: int = 0

    def validate(self) -> None:
        check(all(d >= 0 for d in self.slow_s.values()), "slow_s", "delays must be >= 0")
        check(self.corrupt_every >= 0, "corrupt_every", "must be >= 0")


# ---- one servo's control table -------------------------------------------------------------------
class BusServo:
    """The control table of the servo on one joint, and its firmware's side of the physics."""

    def __init__(self, joint: int, ident: int, model: str, firmware: int) -> None:
        self.joint = joint
        self.model = MODELS[model]
        self.firmware = firmware
        self.table = bytearray(TABLE_SIZE)
        self.pending: tuple[int, bytes] | None = None  # a REG_WRITE waiting for ACTION
        self.overload_latched = False
        self.conditions = 0  # error bits of the servo's own state (voltage, heat, overload)
        self.setpoint_rad: float | None = None  # where the Moving Speed profile has got to
        self.factory_reset(ident)

    @property
    def ident(self) -> int:
        return self.table[ID_ADDR]

    @property
    def wheel_mode(self) -> bool:
        return is_wheel_mode(word(self.table, CW_ANGLE_LIMIT), word(self.table, CCW_ANGLE_LIMIT))

    def value(self, address: int) -> int:
        return register_value(self.table, BY_ADDRESS[address])

    def _put(self, address: int, value: int) -> None:
        if BY_ADDRESS[address].size == 2:
            self.table[address : address + 2] = le16(value)
        else:
            self.table[address] = value & 0xFF

    def factory_reset(self, ident: int) -> None:
        """Factory values (docs/ax12.md); RESET also makes the ID 1, as on the real servo."""
        keep = bytes(self.table[PRESENT_POSITION : MOVING + 1])
        self.table[:] = bytes(TABLE_SIZE)
        self.table[PRESENT_POSITION : MOVING + 1] = keep
        for address, v in FACTORY.items():
            self._put(address, v)
        put = self._put
        put(MODEL_NUMBER, self.model.model_number)
        put(FIRMWARE, self.firmware)
        put(ID_ADDR, ident)
        put(TEMPERATURE_LIMIT, self.model.temperature_limit_c)
        put(MAX_TORQUE, self.model.max_torque)
        # at power-up the goal is where the horn is, so enabling torque does not jump
        put(GOAL_POSITION, word(self.table, PRESENT_POSITION))
        put(TORQUE_LIMIT, self.model.max_torque)
        self.pending = None
        self.overload_latched = False
        self.setpoint_rad = None

    # -- instructions ---------------------------------------------------------------------------
    def check_write(self, address: int, data: bytes) -> int:
        """The error bits a WRITE of ``data`` at ``address`` gets; 0 = it may be written.

        Outside the table, a byte of a read-only or reserved address, a value out of its
        register's range (Moving Speed above 1023 in joint mode), an EEPROM byte while Lock is
        1, or clearing Lock: the range error, and nothing is written.
        """
        if not data or address + len(data) > TABLE_SIZE:
            return ERR_RANGE
        scratch = bytearray(self.table)
        scratch[address : address + len(data)] = data
        locked = self.table[LOCK] == 1
        seen: set[int] = set()
        for a in range(address, address + len(data)):
            reg = register_at(a)
            if reg is None or not reg.writable:
                return ERR_RANGE
            if reg.address in seen:
                continue
            seen.add(reg.address)
            value = register_value(scratch, reg)
            if not reg.low <= value <= reg.high:
                return ERR_RANGE
            if locked and (reg.eeprom or (reg.address == LOCK and value == 0)):
                return ERR_RANGE
        wheel = is_wheel_mode(word(scratch, CW_ANGLE_LIMIT), word(scratch, CCW_ANGLE_LIMIT))
        if MOVING_SPEED in seen and not wheel and word(scratch, MOVING_SPEED) > MAGNITUDE_MASK:
            return ERR_RANGE
        return 0

    def write(self, address: int, data: bytes) -> int:
        """Apply a checked write; returns the angle-limit error bit for a goal beyond a limit."""
        before_enable = self.table[TORQUE_ENABLE]
        self.table[address : address + len(data)] = data
        touched = range(address, address + len(data))
        if TORQUE_LIMIT in touched or TORQUE_LIMIT + 1 in touched:
            self.overload_latched = False  # re-arming after an alarm shutdown
        if TORQUE_ENABLE in touched and self.table[TORQUE_ENABLE] and not before_enable:
            self.setpoint_rad = None  # the profile starts from where the horn is now
        if (GOAL_POSITION in touched or GOAL_POSITION + 1 in touched) and not self.wheel_mode:
            goal = word(self.table, GOAL_POSITION)
            lo, hi = word(self.table, CW_ANGLE_LIMIT), word(self.table, CCW_ANGLE_LIMIT)
            if not lo <= goal <= hi:
                return ERR_ANGLE
        return 0

    def execute(self, ins: Instruction) -> tuple[int, bytes]:
        """(error bits, reply params) for one instruction addressed to this servo."""
        code, params = ins.code, ins.params
        if code == PING:
            return 0, b""
        if code == READ:
            if len(params) != 2:
                return ERR_INSTRUCTION, b""
            address, n = params
            if n == 0 or address + n > TABLE_SIZE:
                return ERR_RANGE, b""
            return 0, bytes(self.table[address : address + n])
        if code in (WRITE, REG_WRITE):
            if len(params) < 2:
                return ERR_INSTRUCTION, b""
            address, data = params[0], params[1:]
            error = self.check_write(address, data)
            if error:
                return error, b""
            if code == WRITE:
                return self.write(address, data), b""
            self.pending = (address, data)
            self.table[REGISTERED] = 1
            return 0, b""
        if code == ACTION:
            if self.pending is None:
                return ERR_INSTRUCTION, b""
            address, data = self.pending
            self.pending = None
            self.table[REGISTERED] = 0
            return self.write(address, data), b""
        if code == RESET:
            return 0, b""  # the reset itself happens after the reply (AxBusEmulator)
        return ERR_INSTRUCTION, b""

    def shut_down_on(self, error: int) -> None:
        """Shutdown (address 18): an error whose bit is set cuts the output by setting Torque
        Limit to 0, until the host writes it again (the e-manual's alarm shutdown)."""
        if error & self.table[SHUTDOWN]:
            self.table[TORQUE_LIMIT : TORQUE_LIMIT + 2] = b"\x00\x00"

    def reply_level_allows(self, code: int) -> bool:
        """Status Return Level 0: PING only; 1: PING and READ; 2: every instruction."""
        level = self.table[STATUS_RETURN_LEVEL]
        return code == PING or level >= 2 or (level == 1 and code == READ)

    # -- the firmware's side of the physics, once per physics step ----------------------------
    def drive(self, bank: ServoBank, q_rad: float, period_s: float) -> None:
        """Registers -> the servo emulation: torque cap, compliance, the Goal it heads for.

        Joint mode: Moving Speed 0 sends the servo straight at Goal Position (the servo's "no
        speed limit"); otherwise the point it holds moves towards the goal at Moving Speed, and
        that point's velocity is the emulation's velocity feedforward. Wheel mode: Moving Speed
        is the output (bits 0-9, 0.1 % each; bit 10 = CW): the torque cap scales with it and
        the held point runs at that share of the no-load speed.
        """
        j = self.joint
        table = self.table
        limit = word(table, TORQUE_LIMIT) if table[TORQUE_ENABLE] else 0
        wheel = self.wheel_mode
        raw_speed = word(table, MOVING_SPEED)
        if wheel:
            limit = round(limit * (raw_speed & MAGNITUDE_MASK) / MAGNITUDE_MASK)
        if bank.torque_limit[j] != limit:
            bank.set_torque_limit(j, limit)
        # one margin and one slope per joint in the emulation: the CW/CCW pair is averaged
        margin = (table[CW_MARGIN] + table[CCW_MARGIN] + 1) // 2
        slope = (table[CW_SLOPE] + table[CCW_SLOPE] + 1) // 2
        if bank.compliance[j] != (margin, slope):
            bank.set_compliance(j, margin, slope)
        bank.temperature_limit_c[j] = table[TEMPERATURE_LIMIT]
        if not table[TORQUE_ENABLE]:
            self.setpoint_rad = None
            bank.set_goal(j, q_rad)
            return
        start = q_rad if self.setpoint_rad is None else self.setpoint_rad
        no_load = self.model.no_load_speed_rad_s
        if wheel:
            share = (raw_speed & MAGNITUDE_MASK) / MAGNITUDE_MASK
            v = (-share if raw_speed & CW_BIT else share) * no_load
            new = min(q_rad + WHEEL_LEAD_RAD, max(q_rad - WHEEL_LEAD_RAD, start + v * period_s))
            self.setpoint_rad = new
            bank.set_goal(j, new, v)
            return
        lo, hi = word(table, CW_ANGLE_LIMIT), word(table, CCW_ANGLE_LIMIT)
        goal = position_to_rad(min(hi, max(lo, word(table, GOAL_POSITION))))
        speed = raw_speed & MAGNITUDE_MASK
        if speed == 0:
            self.setpoint_rad = goal
            bank.set_goal(j, goal)
            return
        step = min(speed * RAD_S_PER_SPEED_UNIT, no_load) * period_s
        new = start + max(-step, min(step, goal - start))
        self.setpoint_rad = new
        bank.set_goal(j, new, (new - start) / period_s)

    def present(self, readings: ServoReadings, bank: ServoBank) -> None:
        """The servo's Present registers and its error conditions after a physics step."""
        j, table = self.joint, self.table
        table[PRESENT_POSITION : PRESENT_POSITION + 2] = le16(readings.position[j])
        speed = readings.speed[j]
        if self.wheel_mode:  # the e-manual: Present Speed counts 0.1 % of full speed there
            rad_s = decode_signed(speed) * RAD_S_PER_SPEED_UNIT
            speed = encode_signed(rad_s / self.model.no_load_speed_rad_s * MAGNITUDE_MASK)
        table[PRESENT_SPEED : PRESENT_SPEED + 2] = le16(speed)
        table[PRESENT_LOAD : PRESENT_LOAD + 2] = le16(readings.load[j])
        table[PRESENT_VOLTAGE] = max(0, min(255, readings.voltage[j]))
        table[PRESENT_TEMPERATURE] = max(0, min(255, readings.temperature[j]))
        table[MOVING] = int(readings.moving[j])
        if bank.alarms[j] & ERR_OVERLOAD:
            self.overload_latched = True  # until the host writes Torque Limit
        conditions = (ERR_OVERLOAD if self.overload_latched else 0) | (
            bank.alarms[j] & ERR_OVERHEAT
        )
        if not table[MIN_VOLTAGE] <= table[PRESENT_VOLTAGE] <= table[MAX_VOLTAGE]:
            conditions |= ERR_VOLTAGE
        self.conditions = conditions
        self.shut_down_on(conditions & CONDITION_ERRORS)


# ---- the bus ------------------------------------------------------------------------------------
class AxBusEmulator:
    """Four emulated AX servos on one Protocol 1.0 bus, backed by the simulated arm.

    ``arm_config`` and ``servo_config`` default to the session's (``ArmConfig``, ``ServoConfig``
    with ``config.model``); the physics runs at the arm's substep rate, one substep per step.
    ``on_step(bus_time_s, readings)`` sees every physics step's readings, ground truth included
    (tests compare contact with it). ``readings`` is the latest step's; ``stats`` counts
    packets, replies and errors. ``set_line_baud`` tells the bus the host's line speed (None:
    not known, every servo hears the host).
    """

    def __init__(
        self,
        config: AxBusConfig | None = None,
        faults: BusFaults | None = None,
        *,
        arm_config: ArmConfig | None = None,
        servo_config: ServoConfig | None = None,
        seed: int = 0,
        on_step: Callable[[float, ServoReadings], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or AxBusConfig()
        self.config.validate()
        self.faults = faults or BusFaults()
        self.faults.validate()
        servo_config = servo_config or ServoConfig(model=self.config.model)
        if servo_config.model != self.config.model:
            raise ValueError(
                f"servo_config.model {servo_config.model!r} differs from the bus model "
                f"{self.config.model!r}"
            )
        arm_config = arm_config or ArmConfig()
        # the servos' own loop: one physics substep per step, registers refreshed after each
        substep = ArmConfig(**{**arm_config.__dict__, "substeps": 1,
                               "period_s": arm_config.period_s / arm_config.substeps})  # fmt: skip
        self.events = EventLog()
        self.xrm = SimulatedXRM(Arm(substep), ServoBank(servo_config, seed=seed))
        self.servos = self.xrm.servos
        self.period_s = substep.period_s
        self.on_step = on_step
        self.parser = PacketParser(self.config.stale_packet_s)
        self.bus: list[BusServo] = [
            BusServo(j, ident, self.config.model, self.config.firmware)
            for j, ident in enumerate(self.config.ids)
        ]
        for servo in self.bus:
            servo.table[RETURN_DELAY] = self.config.return_delay
        self.stats = {"packets": 0, "replies": 0, "checksum_errors": 0, "corrupted": 0,
                      "skipped_steps": 0, "steps": 0, "collisions": 0,
                      "unheard": 0}  # fmt: skip
        self.line_baud: float | None = None
        self._clock = clock
        self._lock = threading.RLock()  # the tables: I/O thread vs physics thread
        self._outbox: list[tuple[float, int, bytes]] = []  # (due, order, bytes) heap
        self._order = itertools.count()
        self._wire_free = 0.0  # when the bus wire is free again (timing model)
        self._t0: float | None = None
        self._now = 0.0
        self._next_step = math.inf
        self._physics: threading.Thread | None = None
        self._switch_interval: float | None = None  # the interpreter's, before start()
        self._stop = threading.Event()
        self.readings: ServoReadings
        self.xrm.reset_pose()
        self._step()  # the registers hold a first reading before any host asks
        for servo in self.bus:
            servo.table[GOAL_POSITION : GOAL_POSITION + 2] = le16(
                self.readings.position[servo.joint]
            )

    @property
    def physics(self) -> Arm:
        return self.xrm.physics

    # -- faults and settings, from any thread ----------------------------------------------------
    @property
    def bus_time_s(self) -> float:
        return 0.0 if self._t0 is None else self._now - self._t0

    def silence(self, ident: int, after_s: float = 0.0) -> None:
        """Servo ``ident`` stops answering ``after_s`` from now."""
        self.faults.silent[ident] = self.bus_time_s + after_s

    def revive(self, ident: int) -> None:
        self.faults.silent.pop(ident, None)

    def corrupt(self, replies: int = 1) -> None:
        """The next ``replies`` replies each get one byte changed."""
        self.faults.corrupt_next += replies

    def set_line_baud(self, bps: float | None) -> None:
        """The host's line speed (a pty's termios, or ``--baud`` over TCP); None = unknown."""
        self.line_baud = bps

    def servo(self, ident: int) -> BusServo:
        """The (first) servo answering to ``ident`` (KeyError if none)."""
        for s in self.bus:
            if s.ident == ident:
                return s
        raise KeyError(ident)

    # -- the physics thread --------------------------------------------------------------------
    def start(self) -> None:
        """Run the physics on its own thread, in real time, until ``close()``; meanwhile the
        interpreter switches threads every ``SWITCH_INTERVAL_S`` at most."""
        if self._physics is not None:
            return
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        self._clock_at(self._clock())
        self._physics = threading.Thread(target=self._run_physics, name="ax-physics", daemon=True)
        self._physics.start()

    def _run_physics(self) -> None:
        while not self._stop.is_set():
            now = self._clock()
            wait = self._next_step - now
            if wait > 0:
                self._stop.wait(wait)
                continue
            self._advance_to(now)

    def _advance_to(self, now_s: float) -> None:
        """Run the steps due by ``now_s``; after a stall longer than max_catch_up_s, skip."""
        behind = now_s - self._next_step
        if behind > self.config.max_catch_up_s:
            missed = math.floor(behind / self.period_s)
            self.stats["skipped_steps"] += missed
            self._next_step += missed * self.period_s
        while now_s >= self._next_step:
            self._step()
            self._next_step += self.period_s

    # -- DeviceCore ------------------------------------------------------------------------------
    def _clock_at(self, now_s: float) -> None:
        if self._t0 is None:
            self._t0 = now_s
            self._next_step = now_s + self.period_s
        self._now = max(self._now, now_s)

    def feed(self, data: bytes, now_s: float) -> bytes:
        with self._lock:
            self._clock_at(now_s)
            for ins in self.parser.feed(data, now_s):
                self._execute(ins, now_s)
            return self._due(now_s)

    def tick(self, now_s: float) -> bytes:
        if self._physics is None:
            with self._lock:
                self._clock_at(now_s)
            self._advance_to(now_s)
        with self._lock:
            self._clock_at(now_s)
            for ins in self.parser.feed(b"", now_s):  # a stale partial packet times out
                self._execute(ins, now_s)
            return self._due(now_s)

    def idle_s(self, now_s: float) -> float:
        due = self._outbox[0][0] if self._outbox else math.inf
        if self._physics is None:
            due = min(due, self._next_step)
        return max(0.0, min(MAX_WAIT_S, due - now_s))

    def on_connect(self, now_s: float) -> bytes:
        return b""  # a bus does not reset when a host plugs in

    def on_disconnect(self) -> None:
        pass  # the servos keep holding whatever they were told, as real ones do

    def close(self) -> None:
        self._stop.set()
        if self._physics is not None and self._physics is not threading.current_thread():
            self._physics.join(timeout=2.0)
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None
        self.xrm.close()

    # -- physics ----------------------------------------------------------------------------------
    def _step(self) -> None:
        period, servos, q = self.period_s, self.servos, self.xrm.q
        with self._lock:
            for servo in self.bus:
                servo.drive(servos, q[servo.joint], period)
        readings = self.xrm.advance()  # no lock: the I/O thread answers meanwhile
        with self._lock:
            self.readings = readings
            for servo in self.bus:
                servo.present(readings, servos)
            self.stats["steps"] += 1
        if self.on_step is not None:
            self.on_step(self.bus_time_s, readings)

    # -- instructions -----------------------------------------------------------------------------
    def _hears(self, servo: BusServo) -> bool:
        """A servo at a Baud Rate the host's line does not match sees only garbage."""
        return self.line_baud is None or baud_matches(self.line_baud, servo.table[BAUD_RATE])

    def _targets(self, ident: int) -> list[BusServo]:
        on_id = [s for s in self.bus if ident in (BROADCAST_ID, s.ident)]
        heard = [s for s in on_id if self._hears(s)]
        if len(heard) < len(on_id):
            self.stats["unheard"] += 1
        return heard

    def _execute(self, ins: Instruction, now_s: float) -> None:
        self.stats["packets"] += 1
        size = len(ins.params) + 6
        if not ins.checksum_ok:
            self.stats["checksum_errors"] += 1
            if ins.ident != BROADCAST_ID:
                replies = []
                for servo in self._targets(ins.ident):
                    servo.shut_down_on(ERR_CHECKSUM)
                    if servo.table[STATUS_RETURN_LEVEL] >= 1:
                        replies.append((servo, ERR_CHECKSUM, b""))
                self._answer(replies, size, now_s)
            return
        if ins.code == SYNC_WRITE:
            self._sync_write(ins.params)
            return
        if ins.code == BULK_READ:
            # AX firmware has no BULK_READ: every servo it names answers the instruction error
            named = self._bulk_read_ids(ins.params) if ins.ident == BROADCAST_ID else [ins.ident]
            for ident in named:
                self._answer([(s, ERR_INSTRUCTION, b"") for s in self._targets(ident)], size, now_s)
            return
        replies = []
        targets = self._targets(ins.ident)
        for servo in targets:
            allowed = servo.reply_level_allows(ins.code)
            error, params = servo.execute(ins)
            servo.shut_down_on(error)
            if ins.ident != BROADCAST_ID and allowed:
                replies.append((servo, error, params))
        self._answer(replies, size, now_s)
        if ins.code == RESET:  # after the reply, which comes from the old ID
            for servo in targets:
                servo.factory_reset(1)

    def _sync_write(self, params: bytes) -> None:
        """SYNC_WRITE: address, L, then (ID, L bytes) per servo; malformed ones are ignored."""
        if len(params) < 2:
            return
        address, n = params[0], params[1]
        body = params[2:]
        if n == 0 or len(body) % (n + 1):
            return
        for at in range(0, len(body), n + 1):
            data = body[at + 1 : at + 1 + n]
            for servo in self._targets(body[at]):
                error = servo.check_write(address, data) or servo.write(address, data)
                servo.shut_down_on(error)

    @staticmethod
    def _bulk_read_ids(params: bytes) -> list[int]:
        # Protocol 1.0 BULK_READ: 0x00, then (length, ID, address) per servo
        return [params[i + 1] for i in range(1, len(params) - 2, 3)]

    def _answer(self, replies: list[tuple[BusServo, int, bytes]], size: int, now_s: float) -> None:
        """Queue the status packets of one instruction; two servos on one ID collide."""
        faults = self.faults
        packets: list[tuple[BusServo, bytearray]] = []
        for servo, error, params in replies:
            silent_from = faults.silent.get(servo.ident)
            if silent_from is not None and self.bus_time_s >= silent_from:
                continue
            data = bytearray(packet(servo.ident, (error | servo.conditions) & 0x7F, params))
            packets.append((servo, data))
        if not packets:
            return
        servo, data = packets[0]
        if len(packets) > 1:
            # both drive the wire at once (same ID, same Return Delay): where either pulls a
            # bit low it reads low, so the host gets the bytes ANDed, and a bad checksum
            self.stats["collisions"] += 1
            for _, other in packets[1:]:
                both = itertools.zip_longest(data, other, fillvalue=0xFF)
                data = bytearray(a & b for a, b in both)
        self.stats["replies"] += 1  # counted first: corrupt_every counts this reply too
        if faults.corrupt_next > 0 or (
            faults.corrupt_every and self.stats["replies"] % faults.corrupt_every == 0
        ):
            faults.corrupt_next = max(0, faults.corrupt_next - 1)
            data[-2] ^= 0x55  # the byte before the checksum: the host's checksum fails
            self.stats["corrupted"] += 1
        due = now_s + self._reply_delay_s(servo, size, len(data))
        due += faults.slow_s.get(servo.ident, 0.0)
        heapq.heappush(self._outbox, (due, next(self._order), bytes(data)))

    def _reply_delay_s(self, servo: BusServo, sent_bytes: int, reply_bytes: int) -> float:
        """Return Delay Time, plus (timing model) the wire and the USB adapter."""
        delay = servo.table[RETURN_DELAY] * 2e-6
        cfg = self.config
        if cfg.latency_timer_ms:
            delay += USB_FRAME_MS / 1e3 + cfg.latency_timer_ms / 1e3
        if cfg.wire:
            byte_s = BITS_PER_BYTE / baud_of(servo.table[BAUD_RATE])
            delay += (sent_bytes + reply_bytes) * byte_s
        return delay

    def _due(self, now_s: float) -> bytes:
        out = bytearray()
        while self._outbox and self._outbox[0][0] <= now_s:
            out += heapq.heappop(self._outbox)[2]
        return bytes(out)
