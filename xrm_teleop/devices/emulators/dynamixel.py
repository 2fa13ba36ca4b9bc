"""The simulated XRM as a Dynamixel Protocol 1.0 bus: four AX servos, bytes in, bytes out.

``AxBusEmulator`` is a ``serve.DeviceCore``: ``serve.Server`` puts it on a pty (which
dynamixel-sdk opens as a port) or a TCP port (``xrm-teleop bus-emulator``). Behind the control
table run the project's own PyBullet arm (``sim/arm.py``) and servo emulation
(``sim/servo.py``): what the bus reads is what the simulated servos report, and what it writes
drives the physics.

Time: ``feed()`` only parses packets, answers from the latest registers and changes them; the
physics advances in ``tick()``, one control period (50 ms) at a time in real time, whatever the
host does. A register written between two physics steps takes effect at the next one, as on a
servo whose control loop samples its registers.

Packets (docs/ax12.md, "Protocol 1.0 packets"): PING, READ, WRITE, REG_WRITE, ACTION, RESET and
SYNC_WRITE; BULK_READ and unknown instructions get the instruction error; broadcast (0xFE)
never gets a reply. Status Return Level (0: PING only, 1: also READ, 2: everything) and Return
Delay Time (2 us per unit) are honoured. Where docs/ax12.md is silent the emulator's choice is
listed in docs/ax12.md, "The bus emulator".

The parser resynchronises on the next FF FF header after noise, a truncated packet or a bad
checksum (fuzzed in tests/test_emulators_dynamixel.py). Faults on demand (``BusFaults``): a
servo that stops answering, slow replies, corrupted reply bytes, and the overload error when a
servo is held saturated (pushed into a wall) for a while.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from xrm_teleop.config import check
from xrm_teleop.devices.arm.control_table import (
    ACTION,
    ALARM_LED,
    BAUD_RATE,
    BROADCAST_ID,
    BULK_READ,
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
    FIRMWARE,
    GOAL_POSITION,
    HEADER,
    ID_ADDR,
    LOCK,
    MAX_TORQUE,
    MAX_TORQUE_DEFAULT,
    MAX_VOLTAGE,
    MIN_VOLTAGE,
    MODEL_NUMBER,
    MODEL_NUMBERS,
    MOVING,
    MOVING_SPEED,
    PING,
    PRESENT_LOAD,
    PRESENT_POSITION,
    PRESENT_SPEED,
    PRESENT_TEMPERATURE,
    PRESENT_VOLTAGE,
    PUNCH,
    READ,
    REG_WRITE,
    REGISTERED,
    RESET,
    RETURN_DELAY,
    SHUTDOWN,
    STATUS_RETURN_LEVEL,
    SYNC_WRITE,
    TABLE_SIZE,
    TEMPERATURE_LIMIT,
    TEMPERATURE_LIMIT_DEFAULT,
    TORQUE_ENABLE,
    TORQUE_LIMIT,
    WRITE,
    checksum,
    le16,
    packet,
    register_at,
    register_value,
    word,
)
from xrm_teleop.signals import MAGNITUDE_MASK, ServoReadings
from xrm_teleop.sim.arm import Arm, ArmConfig
from xrm_teleop.sim.servo import (
    MODELS,
    RAD_S_PER_SPEED_UNIT,
    ServoBank,
    ServoConfig,
    position_to_rad,
)

MAX_WAIT_S = 0.02  # the longest idle_s() ever asks for, so a fault set from outside acts soon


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
    """

    ids: tuple[int, int, int, int] = (1, 2, 3, 4)
    model: str = "AX-12A"
    firmware: int = 24  # any value: the host only prints it
    return_delay: int = 250  # factory Return Delay Time (500 us); 0 answers at once
    stale_packet_s: float = 0.1
    max_catch_up_steps: int = 4  # physics steps run at once after a stall, then it skips

    def validate(self) -> None:
        check(len(set(self.ids)) == len(self.ids), "ids", f"IDs repeat: {list(self.ids)}")
        check(all(0 <= i <= 252 for i in self.ids), "ids", "servo IDs are 0-252")
        check(
            self.model in MODEL_NUMBERS,
            "model",
            f"{self.model!r} is not one of {', '.join(MODEL_NUMBERS)}",
        )
        check(0 <= self.firmware <= 255, "firmware", "must be 0-255")
        check(0 <= self.return_delay <= 254, "return_delay", "must be 0-254 (2 us units)")
        check(self.stale_packet_s > 0, "stale_packet_s", "must be > 0")
        check(self.max_catch_up_steps >= 1, "max_catch_up_steps", "must be >= 1")


@dataclass
class BusFaults:
    """Faults on demand. Times are bus seconds (since the emulator's first tick or feed).

    ``silent``: servo ID -> bus time from which it never answers again (until ``revive``).
    ``slow_s``: servo ID -> extra delay before each of its replies.
    ``corrupt_every``: every n-th reply on the bus gets one byte changed (0 = never);
    ``corrupt_next`` replies from now on are corrupted first.
    ``overload_after_s``: a servo held at its torque cap this long (pushed into a wall) raises
    the overload error, and its Shutdown bit 5 (set by default) turns its torque off. None = a
    servo never overloads (the servo emulation has no thermal trip of its own).
    """

    silent: dict[int, float] = field(default_factory=dict)
    slow_s: dict[int, float] = field(default_factory=dict)
    corrupt_every: int = 0
    corrupt_next: int = 0
    overload_after_s: float | None = None

    def validate(self) -> None:
        check(all(d >= 0 for d in self.slow_s.values()), "slow_s", "delays must be >= 0")
        check(self.corrupt_every >= 0, "corrupt_every", "must be >= 0")
        check(
            self.overload_after_s is None or self.overload_after_s > 0,
            "overload_after_s",
            "must be > 0 s (or none)",
        )


# ---- one servo's control table -------------------------------------------------------------------
class BusServo:
    """The control table of the servo on one joint, and its firmware's side of the physics."""

    def __init__(self, joint: int, ident: int, model: str, firmware: int) -> None:
        self.joint = joint
        self.model = model
        self.firmware = firmware
        self.table = bytearray(TABLE_SIZE)
        self.pending: tuple[int, bytes] | None = None  # a REG_WRITE waiting for ACTION
        self.overload_latched = False
        self.conditions = 0  # error bits of the servo's own state (voltage, heat, overload)
        self.saturated_s = 0.0
        self.setpoint_rad: float | None = None  # where the Moving Speed profile has got to
        self.factory_reset(ident)

    @property
    def ident(self) -> int:
        return self.table[ID_ADDR]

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
        put = self._put
        put(MODEL_NUMBER, MODEL_NUMBERS[self.model])
        put(FIRMWARE, self.firmware)
        put(ID_ADDR, ident)
        put(BAUD_RATE, 1)
        put(RETURN_DELAY, 250)
        put(CW_ANGLE_LIMIT, 0)
        put(CCW_ANGLE_LIMIT, 1023)
        put(TEMPERATURE_LIMIT, TEMPERATURE_LIMIT_DEFAULT[self.model])
        put(MIN_VOLTAGE, 60)
        put(MAX_VOLTAGE, 140)
        put(MAX_TORQUE, MAX_TORQUE_DEFAULT[self.model])
        put(STATUS_RETURN_LEVEL, 2)
        put(ALARM_LED, 36)
        put(SHUTDOWN, 36)
        for address, v in ((CW_MARGIN, 1), (CCW_MARGIN, 1), (CW_SLOPE, 32), (CCW_SLOPE, 32)):
            put(address, v)
        # at power-up the goal is where the horn is, so enabling torque does not jump
        put(GOAL_POSITION, word(self.table, PRESENT_POSITION))
        put(TORQUE_LIMIT, MAX_TORQUE_DEFAULT[self.model])
        put(PUNCH, 32)
        self.pending = None
        self.overload_latched = False
        self.saturated_s = 0.0
        self.setpoint_rad = None

    # -- instructions ---------------------------------------------------------------------------
    def check_write(self, address: int, data: bytes) -> int:
        """The error bits a WRITE of ``data`` at ``address`` gets; 0 = it may be written.

        Outside the table, a byte of a read-only or reserved address, a value out of its
        register's range, an EEPROM byte while Lock is 1, or clearing Lock: the range error,
        and nothing is written.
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
        return 0

    def write(self, address: int, data: bytes) -> int:
        """Apply a checked write; returns the angle-limit error bit for a goal beyond a limit."""
        before_enable = self.table[TORQUE_ENABLE]
        self.table[address : address + len(data)] = data
        touched = range(address, address + len(data))
        if TORQUE_LIMIT in touched or TORQUE_LIMIT + 1 in touched:
            self.overload_latched = False  # re-arming after an alarm shutdown
            self.saturated_s = 0.0
        if TORQUE_ENABLE in touched and self.table[TORQUE_ENABLE] and not before_enable:
            self.setpoint_rad = None  # the profile starts from where the horn is now
        if GOAL_POSITION in touched or GOAL_POSITION + 1 in touched:
            goal = word(self.table, GOAL_POSITION)
            lo, hi = word(self.table, CW_ANGLE_LIMIT), word(self.table, CCW_ANGLE_LIMIT)
            if not (lo == hi == 0) and not lo <= goal <= hi:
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

    def reply_level_allows(self, code: int) -> bool:
        """Status Return Level 0: PING only; 1: PING and READ; 2: every instruction."""
        level = self.table[STATUS_RETURN_LEVEL]
        return code == PING or level >= 2 or (level == 1 and code == READ)

    # -- the firmware's side of the physics, once per physics step ----------------------------
    def drive(self, bank: ServoBank, q_rad: float, period_s: float) -> None:
        """Registers -> the servo emulation: torque cap, compliance, the Goal it heads for.

        Moving Speed 0 sends the servo straight at Goal Position (the servo's "no speed
        limit"); otherwise the point it holds moves towards the goal at Moving Speed, and that
        point's velocity is the emulation's velocity feedforward.
        """
        j = self.joint
        table = self.table
        limit = word(table, TORQUE_LIMIT) if table[TORQUE_ENABLE] else 0
        if bank.torque_limit[j] != limit:
            bank.set_torque_limit(j, limit)
        # one margin and one slope per joint in the emulation: the CW/CCW pair is averaged
        margin = (table[CW_MARGIN] + table[CCW_MARGIN] + 1) // 2
        slope = (table[CW_SLOPE] + table[CCW_SLOPE] + 1) // 2
        if bank.compliance[j] != (margin, slope):
            bank.set_compliance(j, margin, slope)
        if not table[TORQUE_ENABLE]:
            self.setpoint_rad = None
            bank.set_goal(j, q_rad)
            return
        lo, hi = word(table, CW_ANGLE_LIMIT), word(table, CCW_ANGLE_LIMIT)
        goal_raw = word(table, GOAL_POSITION)
        if not (lo == hi == 0):
            goal_raw = min(hi, max(lo, goal_raw))
        goal = position_to_rad(goal_raw)
        speed = word(table, MOVING_SPEED) & MAGNITUDE_MASK
        start = q_rad if self.setpoint_rad is None else self.setpoint_rad
        if speed == 0:
            self.setpoint_rad = goal
            bank.set_goal(j, goal)
            return
        step = min(speed * RAD_S_PER_SPEED_UNIT, MODELS[self.model].no_load_speed_rad_s) * period_s
        new = start + max(-step, min(step, goal - start))
        self.setpoint_rad = new
        bank.set_goal(j, new, (new - start) / period_s)

    def present(
        self, readings: ServoReadings, torque_nm: float, period_s: float, overload_after_s
    ) -> None:
        """The servo's Present registers and its error conditions after a physics step."""
        j, table = self.joint, self.table
        table[PRESENT_POSITION : PRESENT_POSITION + 2] = le16(readings.position[j])
        table[PRESENT_SPEED : PRESENT_SPEED + 2] = le16(readings.speed[j])
        table[PRESENT_LOAD : PRESENT_LOAD + 2] = le16(readings.load[j])
        table[PRESENT_VOLTAGE] = max(0, min(255, readings.voltage[j]))
        table[PRESENT_TEMPERATURE] = max(0, min(255, readings.temperature[j]))
        table[MOVING] = int(readings.moving[j])
        enabled = table[TORQUE_ENABLE] == 1
        limit = word(table, TORQUE_LIMIT) if enabled else 0
        if overload_after_s is not None and limit > 0:
            cap = MODELS[self.model].stall_torque_nm * limit / 1023.0
            if abs(torque_nm) >= 0.95 * cap:
                self.saturated_s += period_s
            else:
                self.saturated_s = 0.0
            if self.saturated_s >= overload_after_s:
                self.overload_latched = True
        conditions = ERR_OVERLOAD if self.overload_latched else 0
        if not table[MIN_VOLTAGE] <= table[PRESENT_VOLTAGE] <= table[MAX_VOLTAGE]:
            conditions |= ERR_VOLTAGE
        if table[PRESENT_TEMPERATURE] > table[TEMPERATURE_LIMIT]:
            conditions |= ERR_OVERHEAT
        self.conditions = conditions
        if conditions & table[SHUTDOWN] & CONDITION_ERRORS:
            # the alarm shutdown: Torque Limit to 0 (docs/ax12.md), until the host writes it
            table[TORQUE_LIMIT : TORQUE_LIMIT + 2] = b"\x00\x00"


# ---- the bus ------------------------------------------------------------------------------------
class AxBusEmulator:
    """Four emulated AX servos on one Protocol 1.0 bus, backed by the simulated arm.

    ``physics`` and ``servos`` default to the session's defaults (``ArmConfig``,
    ``ServoConfig`` with ``config.model``). ``on_step(bus_time_s, readings)`` sees every
    physics step's readings, ground truth included (tests compare contact with it).
    ``readings`` is the latest step's; ``stats`` counts packets, replies and errors.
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
        self.physics = Arm(arm_config or ArmConfig())
        self.servos = ServoBank(servo_config, seed=seed)
        self.physics.set_gear_friction(servo_config.gear_friction_nm)  # as SimulatedXRM does
        self.period_s = self.physics.config.period_s
        self.on_step = on_step
        self.parser = PacketParser(self.config.stale_packet_s)
        self.bus: list[BusServo] = [
            BusServo(j, ident, self.config.model, self.config.firmware)
            for j, ident in enumerate(self.config.ids)
        ]
        for servo in self.bus:
            servo.table[RETURN_DELAY] = self.config.return_delay
        self.stats = {"packets": 0, "replies": 0, "checksum_errors": 0, "corrupted": 0,
                      "skipped_steps": 0, "steps": 0}  # fmt: skip
        self._outbox: list[tuple[float, int, bytes]] = []  # (due, order, bytes) heap
        self._order = itertools.count()
        self._t0: float | None = None
        self._now = 0.0
        self._next_step = math.inf
        self.readings: ServoReadings
        self.q = self.physics.reset()
        self.servos.hold(self.q)
        self._step()  # the registers hold a first reading before any host asks
        for servo in self.bus:
            servo.table[GOAL_POSITION : GOAL_POSITION + 2] = le16(
                self.readings.position[servo.joint]
            )

    # -- faults, from any thread --------------------------------------------------------------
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

    def servo(self, ident: int) -> BusServo:
        """The servo answering to ``ident`` (KeyError if none)."""
        for s in self.bus:
            if s.ident == ident:
                return s
        raise KeyError(ident)

    # -- DeviceCore ------------------------------------------------------------------------------
    def _clock(self, now_s: float) -> None:
        if self._t0 is None:
            self._t0 = now_s
            self._next_step = now_s + self.period_s
        self._now = now_s

    def feed(self, data: bytes, now_s: float) -> bytes:
        self._clock(now_s)
        for ins in self.parser.feed(data, now_s):
            self._execute(ins, now_s)
        return self._due(now_s)

    def tick(self, now_s: float) -> bytes:
        self._clock(now_s)
        if now_s >= self._next_step:
            steps = 0
            while now_s >= self._next_step and steps < self.config.max_catch_up_steps:
                self._step()
                self._next_step += self.period_s
                steps += 1
            if now_s >= self._next_step:  # stalled too long: skip, do not run a backlog
                missed = math.floor((now_s - self._next_step) / self.period_s) + 1
                self.stats["skipped_steps"] += missed
                self._next_step = now_s + self.period_s
        for ins in self.parser.feed(b"", now_s):  # a stale partial packet times out
            self._execute(ins, now_s)
        return self._due(now_s)

    def idle_s(self, now_s: float) -> float:
        due = min(self._next_step, self._outbox[0][0] if self._outbox else math.inf)
        return max(0.0, min(MAX_WAIT_S, due - now_s))

    def on_connect(self, now_s: float) -> bytes:
        return b""  # a bus does not reset when a host plugs in

    def on_disconnect(self) -> None:
        pass  # the servos keep holding whatever they were told, as real ones do

    def close(self) -> None:
        self.physics.close()

    # -- physics ----------------------------------------------------------------------------------
    def _step(self) -> None:
        period = self.period_s
        for servo in self.bus:
            servo.drive(self.servos, self.q[servo.joint], period)
        state = self.physics.step(self.servos)
        self.q = state.q
        self.readings = self.servos.read(state.q, state.qd, state.torque_nm, period, state.contact)
        overload_after = self.faults.overload_after_s
        for servo in self.bus:
            servo.present(self.readings, state.torque_nm[servo.joint], period, overload_after)
        self.stats["steps"] += 1
        if self.on_step is not None:
            self.on_step(self.bus_time_s, self.readings)

    # -- instructions -----------------------------------------------------------------------------
    def _targets(self, ident: int) -> list[BusServo]:
        if ident == BROADCAST_ID:
            return list(self.bus)
        return [s for s in self.bus if s.ident == ident]

    def _execute(self, ins: Instruction, now_s: float) -> None:
        self.stats["packets"] += 1
        if not ins.checksum_ok:
            self.stats["checksum_errors"] += 1
            if ins.ident != BROADCAST_ID:
                for servo in self._targets(ins.ident):
                    if servo.table[STATUS_RETURN_LEVEL] >= 1:
                        self._reply(servo, ERR_CHECKSUM, b"", now_s)
            return
        if ins.code == SYNC_WRITE:
            self._sync_write(ins.params)
            return
        if ins.code == BULK_READ:
            # AX firmware has no BULK_READ: every servo it names answers the instruction error
            named = self._bulk_read_ids(ins.params) if ins.ident == BROADCAST_ID else [ins.ident]
            for ident in named:
                for servo in self._targets(ident):
                    self._reply(servo, ERR_INSTRUCTION, b"", now_s)
            return
        for servo in self._targets(ins.ident):
            allowed = servo.reply_level_allows(ins.code)
            error, params = servo.execute(ins)
            if ins.ident != BROADCAST_ID and allowed:
                self._reply(servo, error, params, now_s)
            if ins.code == RESET:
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
                if not servo.check_write(address, data):
                    servo.write(address, data)

    @staticmethod
    def _bulk_read_ids(params: bytes) -> list[int]:
        # Protocol 1.0 BULK_READ: 0x00, then (length, ID, address) per servo
        return [params[i + 1] for i in range(1, len(params) - 2, 3)]

    def _reply(self, servo: BusServo, error: int, params: bytes, now_s: float) -> None:
        faults = self.faults
        silent_from = faults.silent.get(servo.ident)
        if silent_from is not None and self.bus_time_s >= silent_from:
            return
        data = bytearray(packet(servo.ident, (error | servo.conditions) & 0x7F, params))
        self.stats["replies"] += 1  # counted first: corrupt_every counts this reply too
        if faults.corrupt_next > 0 or (
            faults.corrupt_every and self.stats["replies"] % faults.corrupt_every == 0
        ):
            faults.corrupt_next = max(0, faults.corrupt_next - 1)
            data[-2] ^= 0x55  # the byte before the checksum: the host's checksum fails
            self.stats["corrupted"] += 1
        delay = servo.table[RETURN_DELAY] * 2e-6 + faults.slow_s.get(servo.ident, 0.0)
        heapq.heappush(self._outbox, (now_s + delay, next(self._order), bytes(data)))

    def _due(self, now_s: float) -> bytes:
        out = bytearray()
        while self._outbox and self._outbox[0][0] <= now_s:
            out += heapq.heappop(self._outbox)[2]
        return bytes(out)
