"""The DI-149 emulator core driven in-process (bytes in, bytes out, an explicit clock)."""

from __future__ import annotations

import pytest

from xrm_teleop.devices.emulators.di149 import Di149Emulator, KeyStick, StickModel, circle_signal
from xrm_teleop.devices.inputs.di149_codec import DIGITAL_ENTRY, ScanDecoder

SETUP = b"slist 0 x0001\rslist 1 x0000\rslist 2 x0008\rsrate 2500\rbin\r"


def started(**kw) -> Di149Emulator:
    emu = Di149Emulator(**kw)
    emu.feed(SETUP, 0.0)
    emu.feed(b"start\r", 0.0)
    return emu


def test_commands_are_echoed_and_info_answered():
    emu = Di149Emulator()
    assert emu.feed(b"stop\r", 0.0) == b"stop\r"
    assert emu.feed(b"info 0\rinfo 6\r", 0.0) == b"info 0 DATAQ\rinfo 6 00001234\r"
    assert emu.feed(b"reset 1\r", 0.0) == b"reset 1"  # no CR after reset, as the device
    assert emu.feed(b"srate 2", 0.0) == b""  # half a command: nothing yet
    assert emu.feed(b"500\n", 0.0) == b"srate 2500\r"
    assert emu.commands == ["stop", "info 0", "info 6", "reset 1", "srate 2500"]


def test_scan_list_rate_and_the_stream_timing():
    emu = started()
    assert emu.scan_list == [1, 0, DIGITAL_ENTRY]
    assert emu.srate == 2500
    period = emu.scan_period_s()
    assert period == pytest.approx(0.01)  # 2500 * 3 / 750 kHz
    emu.set_counts(1, 700)
    emu.set_counts(0, -300)
    emu.set_digital(0b1110)
    dec = ScanDecoder(emu.scan_list)
    assert dec.feed(emu.tick(0.0)) == [(700, -300, 0b1110)]  # the first scan at once
    assert emu.tick(0.005) == b""  # not due yet
    assert emu.idle_s(0.005) == pytest.approx(period - 0.005)
    assert len(dec.feed(emu.tick(period))) == 1
    assert emu.scans_sent == 2


def test_a_late_host_gets_a_short_burst_not_the_whole_backlog():
    emu = started()
    emu.tick(0.0)
    late = 1.0  # 100 periods late
    burst = 0
    while emu.tick(late):
        burst += 1
    assert burst == 1  # one scan per tick, and the schedule restarts from now
    assert emu.idle_s(late) == pytest.approx(emu.scan_period_s())


def test_stall_mute_inject_drop():
    emu = started()
    emu.tick(0.0)
    emu.stall(True)
    assert emu.tick(1.0) == b""
    assert emu.feed(b"info 1\r", 1.0) == b"info 1 149\r"  # commands still answered
    emu.stall(True, commands=True)
    assert emu.feed(b"info 1\r", 1.0) == b""
    assert emu.commands[-1] == "info 1"  # heard, not answered
    emu.stall(False)
    emu.inject(b"\x00\x13")
    emu.drop(1)
    data = emu.tick(2.0)
    assert data[:1] == b"\x13"  # the injected bytes come first; the first of them was dropped
    assert len(data) == 1 + 6
    assert emu.bytes_dropped_by_hook == 1


def test_the_host_going_away_stops_the_stream_and_a_new_one_starts_clean():
    emu = started()
    emu.tick(0.0)
    emu.feed(b"inf", 0.0)  # the host vanished mid-command
    emu.on_disconnect()
    assert not emu.streaming
    assert emu.tick(1.0) == b""
    assert emu.on_connect(2.0) == b""
    assert emu.feed(b"o 0\r", 2.0) == b"o 0\r"  # no "inf" left over from the last host


def test_nothing_streams_in_ascii_mode_or_without_a_scan_list():
    emu = Di149Emulator()
    emu.feed(b"start\r", 0.0)
    assert emu.tick(0.0) == b""
    assert emu.idle_s(0.0) > 0  # idle, not spinning
    emu.feed(SETUP + b"asc\r", 0.0)
    assert emu.tick(1.0) == b""


def test_circle_signal_moves_the_stick_each_scan():
    emu = started(signal=circle_signal(period_s=4.0))
    dec = ScanDecoder(emu.scan_list)
    first = dec.feed(emu.tick(10.0))[0]  # the signal's clock starts at the first scan
    quarter = dec.feed(emu.tick(11.0))[0]
    assert first[0] == emu.volts_to_counts(3.3 / 2 * 1.9)  # cos 0: HORZ at its top
    assert first[2] == 0xE  # button pressed in the first tenth of a lap
    assert quarter[1] == emu.volts_to_counts(3.3 / 2 * 1.9)  # sin 90: VERT at its top
    assert quarter[2] == 0xF


# ---- the stick moved by keys (di149-emulator --pattern keys) ---------------------------------


def scans_until(emu: Di149Emulator, dec: ScanDecoder, t0: float, t1: float) -> list[tuple]:
    """Every scan the emulator sends from t0 to t1 (its own clock), decoded."""
    out = []
    t = t0
    while t <= t1 + 1e-9:
        out += dec.feed(emu.tick(t))
        t += emu.scan_period_s()
    return out


def volts(emu: Di149Emulator, counts: int) -> float:
    return counts * emu.full_scale_v / emu.counts_full_scale


def test_keys_hold_the_stick_at_each_end_after_a_thumbs_travel():
    model = StickModel()
    stick = KeyStick(model)
    emu = started(signal=stick.signal)
    dec = ScanDecoder(emu.scan_list)
    rest = scans_until(emu, dec, 0.0, 0.1)[-1]
    assert volts(emu, rest[0]) == pytest.approx(model.rest_x_v, abs=0.02)
    assert volts(emu, rest[1]) == pytest.approx(model.rest_y_v, abs=0.02)
    assert "at rest" in stick.status()
    ends = {
        "l": (model.high_v, model.rest_y_v),
        "r": (model.low_v, model.rest_y_v),
        "u": (model.rest_x_v, model.high_v),
        "d": (model.rest_x_v, model.low_v),
        "c": (model.rest_x_v, model.rest_y_v),
    }
    t = 0.1
    for key, (x_v, y_v) in ends.items():
        assert stick.press(key)
        half_way = scans_until(emu, dec, t, t + model.travel_s / 2)[-1]
        if key != "c":
            assert "moving to" in stick.status()
            # still on its way: a thumb takes travel_s to get there
            assert abs(volts(emu, half_way[0]) - x_v) + abs(volts(emu, half_way[1]) - y_v) > 0.3
        held = scans_until(emu, dec, t + model.travel_s / 2, t + 2 * model.travel_s)[-1]
        assert volts(emu, held[0]) == pytest.approx(x_v, abs=0.02)
        assert volts(emu, held[1]) == pytest.approx(y_v, abs=0.02)
        t += 2 * model.travel_s + emu.scan_period_s()
    assert stick.press("l")
    scans_until(emu, dec, t, t + 1.0)
    assert stick.status().startswith("stick: held LEFT")
    assert "x +1.00 y +0.00" in stick.status()
    assert not stick.press("z")  # unknown: the caller says so
    assert stick.mode == "l"


def test_slow_circle_reaches_every_end_and_the_button_is_pressed_briefly():
    model = StickModel(circle_period_s=2.0)
    stick = KeyStick(model)
    emu = started(signal=stick.signal)
    dec = ScanDecoder(emu.scan_list)
    assert stick.press("s")
    lap = scans_until(emu, dec, 0.0, 0.5 + model.circle_period_s)
    xs = [volts(emu, s[0]) for s in lap]
    ys = [volts(emu, s[1]) for s in lap]
    assert min(xs) == pytest.approx(model.low_v, abs=0.02)
    assert max(xs) == pytest.approx(model.high_v, abs=0.02)
    assert min(ys) == pytest.approx(model.low_v, abs=0.02)
    assert max(ys) == pytest.approx(model.high_v, abs=0.02)
    assert "slow circle" in stick.status()
    assert all(s[2] == 0xF for s in lap)  # button up
    assert stick.press("b")
    t = 3.0
    pressed = scans_until(emu, dec, t, t + model.button_s / 2)
    assert pressed[-1][2] == 0xE  # DI0 low: SEL pressed
    assert "PRESSED" in stick.status()
    later = scans_until(emu, dec, t + model.button_s / 2, t + 2 * model.button_s)
    assert later[-1][2] == 0xF


def test_keys_pattern_needs_a_terminal(monkeypatch):
    import argparse
    import os
    import sys

    from xrm_teleop.cli import di149_emulator as cli
    from xrm_teleop.errors import ConfigError

    r, w = os.pipe()
    with os.fdopen(r) as pipe:
        monkeypatch.setattr(sys, "stdin", pipe)
        parser = argparse.ArgumentParser()
        cli.add_arguments(parser)
        with pytest.raises(ConfigError, match="not one: run it in a terminal"):
            cli.run(parser.parse_args(["--pattern", "keys"]))
    os.close(w)


def test_the_keys_pattern_reads_the_shared_terminal_reader_until_q(capsys):
    import os
    import termios
    import threading
    import time

    from xrm_teleop.cli import di149_emulator as cli
    from xrm_teleop.devices.terminal_keys import TerminalKeys

    master, slave = os.openpty()
    stick = KeyStick(StickModel())
    keys = TerminalKeys(fd=slave)
    done = threading.Thread(target=cli._drive_by_keys, args=(stick, keys), daemon=True)
    out = ""

    def wait_for(ready) -> bool:
        nonlocal out
        deadline = time.monotonic() + 5.0
        while not ready() and time.monotonic() < deadline:
            time.sleep(0.01)
            out += capsys.readouterr().out
        return ready()

    try:
        done.start()
        # a key typed before cbreak waits for Enter, and one typed while it is being set is
        # flushed (TCSAFLUSH): wait for the mode itself, not for the reader's note of it
        assert wait_for(lambda: not termios.tcgetattr(slave)[3] & termios.ICANON)
        os.write(master, b"l")
        assert wait_for(lambda: stick.mode == "l")
        os.write(master, b"x")
        assert wait_for(lambda: "unknown key 'x'" in out)
        os.write(master, b"\x1b[A")  # an arrow: not one of this stick's keys
        assert wait_for(lambda: "unknown key up" in out)
        assert stick.mode == "l"  # neither changed what the stick does
        os.write(master, b"q")
        done.join(5.0)
        assert not done.is_alive()
        assert keys._saved is None  # the terminal mode was given back
    finally:
        if done.is_alive():
            os.write(master, b"q")
            done.join(5.0)
        os.close(master)
        os.close(slave)
