"""The AX bus emulator's core, in process (bytes in, bytes out): packets, the control table,
status return levels, return delay, errors, the physics behind it, faults, and fuzzing."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from xrm_teleop.ax12 import (
    BAUD_RATE,
    CW_ANGLE_LIMIT,
    CW_SLOPE,
    ERR_ANGLE,
    ERR_CHECKSUM,
    ERR_INSTRUCTION,
    ERR_OVERHEAT,
    ERR_OVERLOAD,
    ERR_RANGE,
    ERR_VOLTAGE,
    GOAL_POSITION,
    ID_ADDR,
    LOCK,
    MIN_VOLTAGE,
    MOVING,
    MOVING_SPEED,
    PRESENT_POSITION,
    PRESENT_SPEED,
    PRESENT_TEMPERATURE,
    PUNCH,
    REGISTERED,
    RETURN_DELAY,
    SHUTDOWN,
    STATUS_RETURN_LEVEL,
    TABLE_SIZE,
    TEMPERATURE_LIMIT,
    TORQUE_ENABLE,
    TORQUE_LIMIT,
    le16,
    word,
)
from xrm_teleop.devices.arm.protocol1 import (
    ACTION,
    BROADCAST_ID,
    BULK_READ,
    PING,
    READ,
    REG_WRITE,
    RESET,
    SYNC_WRITE,
    WRITE,
    checksum,
    packet,
)
from xrm_teleop.devices.emulators.dynamixel import (
    AxBusConfig,
    AxBusEmulator,
    PacketParser,
)
from xrm_teleop.errors import ConfigError
from xrm_teleop.sim.arm import ArmConfig
from xrm_teleop.sim.servo import ServoConfig

FUZZ = settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


def status(ident: int, error: int = 0, params: bytes = b"") -> bytes:
    return packet(ident, error, params)


@pytest.fixture
def bus():
    emu = AxBusEmulator(AxBusConfig(return_delay=0))
    yield emu
    emu.close()


def ask(emu: AxBusEmulator, ident: int, code: int, params: bytes = b"", now: float = 0.0):
    return emu.feed(packet(ident, code, params), now)


# ---- packets -------------------------------------------------------------------------------------
def test_the_e_manual_test_vectors(bus):
    # docs/ax12.md: ping ID 1 FF FF 01 02 01 FB -> FF FF 01 02 00 FC
    assert bus.feed(bytes.fromhex("FFFF010201FB"), 0.0) == bytes.fromhex("FFFF010200FC")
    # the temperature read FF FF 01 04 02 2B 01 CC answers with Present Temperature
    reply = bus.feed(bytes.fromhex("FFFF0104022B01CC"), 0.0)
    temperature = bus.servo(1).table[PRESENT_TEMPERATURE]
    assert reply == status(1, 0, bytes([temperature]))
    assert temperature == bus.readings.temperature[0] == 25


def test_every_register_reads_back_what_the_table_holds(bus):
    for ident in (1, 2, 3, 4):
        reply = ask(bus, ident, READ, bytes((0, TABLE_SIZE)))
        assert reply == status(ident, 0, bytes(bus.servo(ident).table))
        assert word(reply[5:], 0) == 12  # Model Number: AX-12A
        assert reply[5 + 3] == ident  # ID


def test_write_changes_registers_and_answers(bus):
    assert ask(bus, 2, WRITE, bytes((GOAL_POSITION,)) + le16(600) + le16(100)) == status(2)
    assert word(bus.servo(2).table, GOAL_POSITION) == 600
    assert word(bus.servo(2).table, MOVING_SPEED) == 100
    assert ask(bus, 2, WRITE, bytes((17, 4))) == status(2)  # an EEPROM byte (Alarm LED)
    assert bus.servo(2).table[17] == 4


def test_broadcast_is_obeyed_by_all_and_answered_by_none(bus):
    assert ask(bus, BROADCAST_ID, WRITE, bytes((TORQUE_LIMIT,)) + le16(500)) == b""
    assert [word(s.table, TORQUE_LIMIT) for s in bus.bus] == [500] * 4
    assert ask(bus, BROADCAST_ID, PING) == b""
    assert ask(bus, 9, PING) == b""  # nobody has ID 9


def test_sync_write_gives_each_servo_its_own_values(bus):
    params = bytes((GOAL_POSITION, 4))
    for ident, goal in ((1, 400), (3, 700)):
        params += bytes((ident,)) + le16(goal) + le16(50)
    assert ask(bus, BROADCAST_ID, SYNC_WRITE, params) == b""
    assert word(bus.servo(1).table, GOAL_POSITION) == 400
    assert word(bus.servo(3).table, GOAL_POSITION) == 700
    assert word(bus.servo(2).table, GOAL_POSITION) == 512  # not named: untouched


def test_reg_write_waits_for_action(bus):
    assert ask(bus, 1, REG_WRITE, bytes((GOAL_POSITION,)) + le16(450)) == status(1)
    assert bus.servo(1).table[REGISTERED] == 1
    assert word(bus.servo(1).table, GOAL_POSITION) == 496
    assert ask(bus, BROADCAST_ID, ACTION) == b""
    assert word(bus.servo(1).table, GOAL_POSITION) == 450
    assert bus.servo(1).table[REGISTERED] == 0
    assert ask(bus, 1, ACTION) == status(1, ERR_INSTRUCTION)  # nothing registered


def test_reset_restores_the_factory_table_and_id_1(bus):
    ask(bus, 3, WRITE, bytes((TORQUE_LIMIT,)) + le16(100))
    assert ask(bus, 3, RESET) == status(3)
    servo = bus.bus[2]
    assert servo.ident == 1
    assert word(servo.table, TORQUE_LIMIT) == 1023
    assert servo.table[RETURN_DELAY] == 250


# ---- errors --------------------------------------------------------------------------------------
def test_a_bad_checksum_gets_the_checksum_error(bus):
    bad = bytearray(packet(1, PING))
    bad[-1] ^= 0xFF
    assert bus.feed(bytes(bad), 0.0) == status(1, ERR_CHECKSUM)
    assert bus.stats["checksum_errors"] == 1


@pytest.mark.parametrize(
    ("params", "why"),
    [
        (bytes((PRESENT_POSITION,)) + le16(100), "read-only"),
        (bytes((45, 1)), "reserved address"),
        (bytes((49, 1, 1)), "past the end of the table"),
        (bytes((GOAL_POSITION,)) + le16(1500), "value out of range"),
        (bytes((TORQUE_ENABLE, 2)), "value out of range"),
        (bytes((STATUS_RETURN_LEVEL, 3)), "value out of range"),
    ],
)
def test_writes_the_table_refuses_get_the_range_error(bus, params, why):
    before = bytes(bus.servo(1).table)
    assert ask(bus, 1, WRITE, params) == status(1, ERR_RANGE), why
    assert bytes(bus.servo(1).table) == before  # nothing written, not even a part


def test_reads_past_the_table_get_the_range_error(bus):
    assert ask(bus, 1, READ, bytes((40, 20))) == status(1, ERR_RANGE)
    assert ask(bus, 1, READ, bytes((0, 0))) == status(1, ERR_RANGE)


def test_unknown_instructions_and_bulk_read_get_the_instruction_error(bus):
    assert ask(bus, 1, 0x42) == status(1, ERR_INSTRUCTION)
    assert ask(bus, 2, BULK_READ, bytes((0, 2, 2, 36))) == status(2, ERR_INSTRUCTION)
    # the broadcast form: each servo it names answers, in order
    params = bytes((0, 2, 1, 36, 2, 3, 36))
    assert ask(bus, BROADCAST_ID, BULK_READ, params) == status(1, 64) + status(3, 64)
    assert ask(bus, 1, READ, bytes((36,))) == status(1, ERR_INSTRUCTION)  # malformed READ


def test_a_goal_beyond_the_angle_limits_gets_the_angle_error(bus):
    ask(bus, 1, WRITE, bytes((6,)) + le16(300) + le16(700))
    assert ask(bus, 1, WRITE, bytes((GOAL_POSITION,)) + le16(800)) == status(1, ERR_ANGLE)


def test_lock_freezes_the_eeprom_until_reset(bus):
    assert ask(bus, 1, WRITE, bytes((LOCK, 1))) == status(1)
    assert ask(bus, 1, WRITE, bytes((RETURN_DELAY, 0))) == status(1, ERR_RANGE)
    assert ask(bus, 1, WRITE, bytes((LOCK, 0))) == status(1, ERR_RANGE)
    assert ask(bus, 1, WRITE, bytes((TORQUE_ENABLE, 1))) == status(1)  # RAM still works


# ---- status return level and return delay --------------------------------------------------------
def test_status_return_levels(bus):
    write = bytes((TORQUE_LIMIT,)) + le16(700)
    ask(bus, 1, WRITE, bytes((STATUS_RETURN_LEVEL, 1)))
    assert ask(bus, 1, PING) == status(1)
    assert ask(bus, 1, READ, bytes((3, 1))) == status(1, 0, b"\x01")
    assert ask(bus, 1, WRITE, write) == b""  # level 1: no reply to a WRITE ...
    assert word(bus.servo(1).table, TORQUE_LIMIT) == 700  # ... but it is done
    ask(bus, 1, WRITE, bytes((STATUS_RETURN_LEVEL, 0)))
    assert ask(bus, 1, READ, bytes((3, 1))) == b""  # level 0: PING only
    assert ask(bus, 1, PING) == status(1)


def test_return_delay_holds_the_reply(bus):
    ask(bus, 1, WRITE, bytes((RETURN_DELAY, 100)))  # 200 us, for this write's status too
    assert bus.tick(0.5) == status(1)
    bus.tick(1.0)  # physics due now is run, so the next thing due is the reply
    assert ask(bus, 1, PING, now=1.0) == b""
    assert bus.idle_s(1.0) == pytest.approx(200e-6, abs=1e-9)
    assert bus.tick(1.0 + 150e-6) == b""
    assert bus.tick(1.0 + 201e-6) == status(1)


# ---- the physics behind the table ----------------------------------------------------------------
def test_feed_never_runs_the_physics_and_tick_runs_it_at_the_substep_rate(bus):
    steps = bus.stats["steps"]
    substep = 0.05 / ArmConfig().substeps  # the registers follow the physics substep by substep
    assert bus.period_s == pytest.approx(substep)
    bus.feed(packet(1, PING), 10.0)
    for _ in range(50):
        bus.feed(packet(1, READ, bytes((36, 2))), 10.0 + substep / 2)
    assert bus.stats["steps"] == steps
    bus.tick(10.0 + substep / 2)
    assert bus.stats["steps"] == steps  # less than a period since the clock started
    bus.tick(10.0 + substep * 4 + 1e-6)
    assert bus.stats["steps"] == steps + 4
    assert bus.idle_s(10.0 + substep * 4 + 1e-6) <= substep


def run_for(bus: AxBusEmulator, seconds: float, start: float = 0.0) -> float:
    t = start
    while t < start + seconds:
        t += bus.period_s
        bus.tick(t)
    return t


def test_a_written_goal_moves_the_arm_only_with_torque_on(bus):
    ask(bus, 1, WRITE, bytes((GOAL_POSITION,)) + le16(560) + le16(0))
    t = run_for(bus, 1.0)
    assert abs(bus.readings.position[0] - 496) <= 1  # torque off: the goal means nothing
    ask(bus, 1, WRITE, bytes((TORQUE_ENABLE, 1)))
    run_for(bus, 1.5, t)
    assert abs(bus.readings.position[0] - 560) <= 3
    reply = ask(bus, 1, READ, bytes((PRESENT_POSITION, 2)))
    assert word(reply[5:]) == bus.readings.position[0]  # what the bus reads is the physics


def test_moving_speed_paces_the_motion():
    fast, slow = AxBusEmulator(), AxBusEmulator()
    try:
        for emu, speed in ((fast, 0), (slow, 40)):
            ask(emu, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
            ask(emu, 1, WRITE, bytes((GOAL_POSITION,)) + le16(560) + le16(speed))
            run_for(emu, 0.5)
        # 40 units ~ 0.46 rad/s: about 45 position units in 0.5 s; no limit is much faster
        assert 30 <= slow.readings.position[0] - 496 <= 55
        assert fast.readings.position[0] - 496 > 60
    finally:
        fast.close()
        slow.close()


def test_on_step_sees_every_physics_step_with_ground_truth():
    seen = []
    emu = AxBusEmulator(on_step=lambda t, r: seen.append((t, r.contact)))
    try:
        run_for(emu, 0.5)
    finally:
        emu.close()
    # the reading made at power-up, then one per substep (the last may fall just past 0.5 s)
    assert abs(len(seen) - (1 + 0.5 / emu.period_s)) <= 1
    assert all(contact is False for _, contact in seen)


# ---- faults on demand ----------------------------------------------------------------------------
def test_a_silenced_servo_stops_answering_and_can_come_back(bus):
    bus.silence(2)
    assert ask(bus, 2, PING) == b""
    assert ask(bus, 1, PING) == status(1)
    bus.revive(2)
    assert ask(bus, 2, PING) == status(2)
    bus.silence(3, after_s=5.0)  # the bus clock started at 0 (the first feed)
    assert ask(bus, 3, PING, now=4.0) == status(3)
    assert ask(bus, 3, PING, now=5.5) == b""


def test_slow_replies_and_corrupted_bytes(bus):
    bus.faults.slow_s[1] = 0.004
    assert ask(bus, 1, PING, now=0.0) == b""
    assert bus.tick(0.0041) == status(1)
    bus.corrupt(1)
    bad = ask(bus, 2, PING, now=1.0)
    assert len(bad) == 6 and bad != status(2)
    assert checksum(bad[2:-1]) != bad[-1]
    assert ask(bus, 2, PING, now=1.0) == status(2)  # only the one reply
    bus.faults.slow_s.clear()
    bus.faults.corrupt_every = 2
    replies = [ask(bus, 1, PING, now=2.0) for _ in range(4)]
    assert sum(r != status(1) for r in replies) == 2


def test_overload_when_pushed_into_the_wall_shuts_the_servo_down():
    emu = AxBusEmulator(AxBusConfig(return_delay=0), servo_config=ServoConfig(overload_after_s=0.5))
    try:
        ask(emu, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
        # a goal past the wall at ~Present Position 390: the shoulder pushes at its cap
        ask(emu, 1, WRITE, bytes((GOAL_POSITION,)) + le16(300) + le16(0))
        t = run_for(emu, 1.2)
        assert emu.readings.contact is True
        reply = ask(emu, 1, PING, now=t)
        assert reply[4] & ERR_OVERLOAD
        assert word(emu.servo(1).table, TORQUE_LIMIT) == 0  # the alarm shutdown
        assert ask(emu, 2, PING, now=t) == status(2)  # the others are fine
        # the host re-arms it by writing the Torque Limit
        ask(emu, 1, WRITE, bytes((GOAL_POSITION,)) + le16(480) + le16(0) + le16(1023), now=t)
        run_for(emu, 0.2, t)
        assert not ask(emu, 1, PING, now=t + 0.2)[4] & ERR_OVERLOAD
    finally:
        emu.close()


def test_the_servos_own_conditions_show_in_every_status(bus):
    ask(bus, 2, WRITE, bytes((MIN_VOLTAGE, 130)))  # above the 12 V it is fed
    run_for(bus, 0.1)
    assert ask(bus, 2, PING, now=1.0) == status(2, ERR_VOLTAGE)
    assert ask(bus, 1, PING, now=1.0) == status(1)


def test_config_and_fault_settings_are_checked():
    with pytest.raises(ConfigError, match="ids: IDs repeat"):
        AxBusConfig(ids=(1, 1, 2, 3)).validate()
    with pytest.raises(ConfigError, match="model"):
        AxBusConfig(model="MX-28").validate()
    with pytest.raises(ConfigError, match="overload_after_s"):
        ServoConfig(overload_after_s=-1).validate()


# ---- the parser: resynchronisation and fuzzing ---------------------------------------------------
def test_parser_resynchronises_after_noise_and_a_truncated_packet():
    parser = PacketParser()
    ping = packet(1, PING)
    # noise, then a WRITE cut short: its LENGTH (6) reaches into the PING after it, so it
    # completes with a bad checksum (as a servo would see it); the PING inside is still found
    data = b"\x00\xff\x13" + packet(2, WRITE, bytes((30, 1, 2)))[:6] + ping
    got = parser.feed(data, 0.0)
    assert [(p.ident, p.code, p.checksum_ok) for p in got] == [(2, WRITE, False), (1, PING, True)]
    # a long packet cut short gives way at once to a whole, valid packet inside it
    got = parser.feed(packet(2, WRITE, bytes((30,)) + bytes(40))[:9] + ping, 0.0)
    assert [(p.ident, p.checksum_ok) for p in got] == [(1, True)]
    # FF FF FF: the header starts one byte later
    assert parser.feed(b"\xff" + ping, 0.0)[0].ident == 1


def test_parser_drops_a_stale_partial_packet():
    parser = PacketParser(stale_s=0.1)
    assert parser.feed(packet(1, READ, bytes((36, 2)))[:5], 0.0) == []
    assert parser.feed(b"", 0.05) == []
    assert parser.feed(b"", 0.2) == []
    assert parser.pending < 5
    assert parser.feed(packet(3, PING), 0.3)[0].ident == 3


valid_packets = st.builds(
    lambda ident, code, params: packet(ident, code, params),
    st.sampled_from((1, 2, 3, 4)),
    st.sampled_from((PING, READ)),
    st.just(bytes((36, 2))),
)


@FUZZ
@given(st.binary(max_size=300), valid_packets)
def test_parser_finds_the_next_good_packet_after_any_garbage(garbage, good):
    parser = PacketParser(stale_s=0.1)
    parser.feed(garbage, 0.0)
    got = parser.feed(good, 0.0) + parser.feed(b"", 1.0)
    # garbage may hide packets of its own; the good packet is always found, last
    ok = [p for p in got if p.checksum_ok]
    assert ok and packet(ok[-1].ident, ok[-1].code, ok[-1].params) == good


@FUZZ
@given(st.lists(st.binary(max_size=80), max_size=12), st.integers(0, 3))
def test_random_and_truncated_packets_never_crash_the_bus(chunks, cut):
    emu = FUZZ_BUS
    t = 0.0
    for chunk in chunks:
        emu.feed(chunk, t)
        emu.feed(packet(1, WRITE, bytes((GOAL_POSITION,)) + le16(500))[: 4 + cut], t)
        t += 0.01
        emu.tick(t)
    assert emu.parser.pending <= 300 + 80


@pytest.fixture(autouse=True, scope="module")
def _fuzz_bus():
    global FUZZ_BUS
    FUZZ_BUS = AxBusEmulator(AxBusConfig(return_delay=0))
    yield
    FUZZ_BUS.close()


FUZZ_BUS: AxBusEmulator


# ---- the command -------------------------------------------------------------------------------
def test_the_bus_emulator_command_serves_a_pty_with_its_faults():
    import os
    import re
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler, PortHandler

    repo = Path(__file__).resolve().parent.parent
    cmd = [sys.executable, "-m", "xrm_teleop", "bus-emulator", "--quiet", "--model", "AX-18A",
           "--ids", "1,2,3,7", "--silent", "3", "--slow", "2:3"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, text=True, env=os.environ)
    try:
        line = proc.stdout.readline()
        match = re.search(r"use --arm dxl:(/dev/\S+)", line)
        assert match, line
        port = PortHandler(match.group(1))
        assert port.openPort()
        ph = PacketHandler(1.0)
        try:
            assert ph.ping(port, 1)[:2] == (18, COMM_SUCCESS)
            assert ph.ping(port, 2)[:2] == (18, COMM_SUCCESS)  # 3 ms late, inside the timeout
            assert ph.ping(port, 7)[:2] == (18, COMM_SUCCESS)
            assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT  # --silent 3
        finally:
            port.closePort()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_bus_emulator_fault_options_are_checked():
    from argparse import Namespace

    from xrm_teleop.cli.bus_emulator import faults_from

    args = Namespace(silent=["3@2.5"], slow=["2:4"], corrupt_every=5, overload_after=1.5)
    faults = faults_from(args)
    assert faults.silent == {3: 2.5} and faults.slow_s == {2: 0.004}
    assert faults.corrupt_every == 5
    with pytest.raises(ConfigError, match="--silent 'x': ID or ID@SECONDS"):
        faults_from(Namespace(silent=["x"], slow=[], corrupt_every=0, overload_after=None))


# ---- behaviours from docs/ax12.md's table (e-manual vs emulator) ---------------------------
def test_compliance_slope_acts_as_its_ranges_representative_value(bus):
    from xrm_teleop.ax12 import RAD_PER_UNIT, compliance_slope_units

    assert ask(bus, 1, WRITE, bytes((CW_SLOPE, 25, 25))) == status(1)  # the e-manual's example
    assert ask(bus, 2, WRITE, bytes((CW_SLOPE, 0, 0))) == status(2)  # step 1 covers 0-3
    assert ask(bus, 3, WRITE, bytes((CW_SLOPE, 255))) == status(3, ERR_RANGE)
    run_for(bus, 0.01)
    stall = bus.servos.model.stall_torque_nm
    assert compliance_slope_units(25) == 16
    assert bus.servos._kps[0] == pytest.approx(stall / (16 * RAD_PER_UNIT))
    assert bus.servos._kps[1] == pytest.approx(stall / (2 * RAD_PER_UNIT))


def test_moving_speed_past_1023_is_for_wheel_mode_and_punch_starts_at_32(bus):
    assert ask(bus, 1, WRITE, bytes((MOVING_SPEED,)) + le16(1024)) == status(1, ERR_RANGE)
    assert ask(bus, 1, WRITE, bytes((PUNCH,)) + le16(31)) == status(1, ERR_RANGE)
    assert ask(bus, 1, WRITE, bytes((PUNCH,)) + le16(32)) == status(1)
    ask(bus, 1, WRITE, bytes((CW_ANGLE_LIMIT,)) + le16(0) + le16(0))  # wheel mode
    assert ask(bus, 1, WRITE, bytes((MOVING_SPEED,)) + le16(1024 + 300)) == status(1)


def test_shutdown_with_the_angle_limit_bit_cuts_the_output(bus):
    ask(bus, 1, WRITE, bytes((CW_ANGLE_LIMIT,)) + le16(300) + le16(700))
    assert ask(bus, 1, WRITE, bytes((GOAL_POSITION,)) + le16(800)) == status(1, ERR_ANGLE)
    assert word(bus.servo(1).table, TORQUE_LIMIT) == 1023  # factory Shutdown 36: no angle bit
    ask(bus, 1, WRITE, bytes((SHUTDOWN, 36 | ERR_ANGLE)))
    assert ask(bus, 1, WRITE, bytes((GOAL_POSITION,)) + le16(800)) == status(1, ERR_ANGLE)
    assert word(bus.servo(1).table, TORQUE_LIMIT) == 0


def test_wheel_mode_turns_by_the_output_share_in_its_direction(bus):
    # the hand in wheel mode: Moving Speed is the output, bit 10 the direction
    ask(bus, 4, WRITE, bytes((CW_ANGLE_LIMIT,)) + le16(0) + le16(0))
    ask(bus, 4, WRITE, bytes((TORQUE_ENABLE, 1)))
    ask(bus, 4, WRITE, bytes((MOVING_SPEED,)) + le16(200))  # 20 % CCW
    start = bus.readings.position[3]
    t = run_for(bus, 0.3)
    assert bus.readings.position[3] > start + 10
    speed = word(ask(bus, 4, READ, bytes((PRESENT_SPEED, 2)), now=t)[5:])
    assert not speed & 0x400 and 120 <= speed <= 260  # ~20 % of full speed, in 0.1 % units
    ask(bus, 4, WRITE, bytes((MOVING_SPEED,)) + le16(1024 + 200), now=t)  # 20 % CW
    turned = bus.readings.position[3]
    run_for(bus, 0.4, t)
    assert bus.readings.position[3] < turned - 10


def test_two_servos_on_one_id_collide(bus):
    assert ask(bus, 2, WRITE, bytes((ID_ADDR, 1))) == status(1)  # answered from its new ID
    reply = ask(bus, 1, READ, bytes((PRESENT_POSITION, 2)))
    assert len(reply) == 8 and reply != status(1, 0, reply[5:7])
    assert checksum(reply[2:-1]) != reply[-1] or reply[5:7] != le16(bus.readings.position[0])
    assert bus.stats["collisions"] == 1


def test_torque_off_reads_no_load_no_noise_and_not_moving(bus):
    t = run_for(bus, 0.3)
    reply = ask(bus, 1, READ, bytes((PRESENT_SPEED, 4)), now=t)
    assert reply[5:9] == bytes(4)  # Present Speed and Load exactly 0 at rest, torque off
    assert bus.servo(1).table[MOVING] == 0


def test_moving_stays_1_while_the_goal_is_out_of_reach(bus):
    ask(bus, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
    t = run_for(bus, 0.3)
    assert bus.servo(1).table[MOVING] == 0  # holding where it is: execution complete
    ask(bus, 1, WRITE, bytes((GOAL_POSITION,)) + le16(300), now=t)  # into the wall
    run_for(bus, 1.0, t)
    assert bus.readings.contact and abs(bus.readings.speed[0] & 0x3FF) < 20
    assert bus.servo(1).table[MOVING] == 1  # at rest, off goal: execution not complete


def test_registers_follow_the_physics_between_control_ticks(bus):
    ask(bus, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
    ask(bus, 1, WRITE, bytes((GOAL_POSITION,)) + le16(560) + le16(100))  # ~230 units/s
    t = run_for(bus, 0.1)
    seen = set()
    for k in range(12):  # one 50 ms tick, read every substep
        bus.tick(t + k * bus.period_s)
        reply = ask(bus, 1, READ, bytes((PRESENT_POSITION, 2)), now=t + k * bus.period_s)
        seen.add(word(reply[5:]))
    assert len(seen) >= 6


def mean_speeds(joint: int, goal: int, moving_speed: int, seconds: float):
    """(units/s from Present Speed, units/s from Present Position) over the middle of a move."""
    from xrm_teleop.ax12 import RPM_PER_SPEED_UNIT

    per_unit = RPM_PER_SPEED_UNIT / 60 * 360 * 1023 / 300  # Present Speed unit -> positions/s
    emu = AxBusEmulator(AxBusConfig(return_delay=0))
    try:
        ask(emu, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
        ask(emu, joint + 1, WRITE, bytes((GOAL_POSITION,)) + le16(goal) + le16(moving_speed))
        t, samples = 0.0, []
        while t < seconds * 0.8:
            t += emu.period_s
            emu.tick(t)
            if t > seconds * 0.2:
                r = emu.readings
                samples.append((t, r.position[joint], r.speed[joint] & 0x3FF))
    finally:
        emu.close()
    (t0, p0, _), (t1, p1, _) = samples[0], samples[-1]
    reported = sum(s for *_, s in samples) / len(samples) * per_unit
    return reported, (p1 - p0) / (t1 - t0), moving_speed * per_unit


@pytest.mark.parametrize("moving_speed", [40, 120, 250])
def test_present_speed_matches_the_measured_motion_and_moving_speed(moving_speed):
    """The hand's free travel: Present Speed against its own motion (Present Position over
    time) and against the Moving Speed asked for, over the middle of the move: within 10 %."""
    reported, measured, asked = mean_speeds(3, 900, moving_speed, 388 / (moving_speed * 2.27))
    assert reported == pytest.approx(measured, rel=0.10)
    assert reported == pytest.approx(asked, rel=0.10)


def test_the_shoulders_present_speed_matches_its_motion():
    """The shoulder carries the arm: it lags the profile, then catches up; what it reports is
    still what it does."""
    reported, measured, _ = mean_speeds(0, 575, 120, 0.3)
    assert reported == pytest.approx(measured, rel=0.10)


def test_the_line_speed_must_match_the_baud_rate_register(bus):
    bus.set_line_baud(57_600)  # pyax12's default, at 1 Mbps servos: a silent bus
    assert ask(bus, 1, PING) == b""
    assert bus.stats["unheard"] == 1
    bus.set_line_baud(1_000_000)
    assert ask(bus, 1, WRITE, bytes((BAUD_RATE, 34))) == status(1)  # 57,143 bps
    bus.set_line_baud(57_600)  # within the e-manual's 3 %
    assert ask(bus, 1, PING) == status(1)
    assert ask(bus, 2, PING) == b""


def test_the_timing_model_adds_wire_time_and_the_latency_timer():
    emu = AxBusEmulator(AxBusConfig(return_delay=0, wire=True, latency_timer_ms=16))
    try:
        emu.tick(0.0)
        read = packet(1, READ, bytes((PRESENT_POSITION, 6)))
        assert emu.feed(read, 0.0) == b""
        # 1 ms USB frame + 16 ms latency timer + (8 + 12 bytes) x 10 us at 1 Mbps
        due = 0.001 + 0.016 + 20 * 10e-6
        assert emu.tick(due - 1e-4) == b""
        assert len(emu.tick(due + 1e-6)) == 12
    finally:
        emu.close()


def test_a_stall_overloads_after_the_default_3_s_and_shuts_down():
    emu = AxBusEmulator(AxBusConfig(return_delay=0))
    try:
        ask(emu, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
        ask(emu, 1, WRITE, bytes((GOAL_POSITION,)) + le16(300))
        t = run_for(emu, 2.5)
        assert not ask(emu, 1, PING, now=t)[4] & ERR_OVERLOAD
        t = run_for(emu, 1.0, t)
        assert ask(emu, 1, PING, now=t)[4] & ERR_OVERLOAD
        assert word(emu.servo(1).table, TORQUE_LIMIT) == 0
    finally:
        emu.close()


def test_heat_raises_overheating_and_shuts_the_servo_down():
    # Shutdown on overheating only, and a low Temperature Limit: the stall heats past it
    emu = AxBusEmulator(AxBusConfig(return_delay=0), servo_config=ServoConfig(overload_after_s=0))
    try:
        ask(emu, BROADCAST_ID, WRITE, bytes((TORQUE_ENABLE, 1)))
        ask(emu, 1, WRITE, bytes((TEMPERATURE_LIMIT, 27)))
        ask(emu, 1, WRITE, bytes((GOAL_POSITION,)) + le16(300))
        t = run_for(emu, 2.0)
        reply = ask(emu, 1, READ, bytes((PRESENT_TEMPERATURE, 1)), now=t)
        assert reply[4] & ERR_OVERHEAT and reply[5] > 27
        assert word(emu.servo(1).table, TORQUE_LIMIT) == 0
    finally:
        emu.close()
