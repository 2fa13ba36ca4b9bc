"""DI-149 stick calibration: procedure, files, auto-loading, the CLI run against the emulator."""

from __future__ import annotations

import argparse
import re
import time

import pytest

from xrm_teleop.cli import calibrate as calmod
from xrm_teleop.devices.emulators.di149 import Di149Emulator
from xrm_teleop.devices.emulators.serve import Server
from xrm_teleop.devices.inputs import open_input
from xrm_teleop.devices.inputs.di149_calibration import (
    RETURN_MARGIN,
    SETTLE_S,
    STEPS,
    AxisCalibration,
    Di149Calibration,
    calibrate,
    calibration_path,
    find_calibration,
    load_calibration,
    save_calibration,
)
from xrm_teleop.devices.rig import load_rig
from xrm_teleop.errors import ConfigError, DeviceError
from xrm_teleop.events import EventLog

REST = (1.50, 1.80)  # off mid-scale, as real sticks are
# HORZ falls when pushed left and VERT falls when pushed up on this "wiring".
POSES = {
    "rest": REST,
    "left": (0.2, 1.8),
    "right": (3.1, 1.8),
    "up": (1.5, 0.3),
    "down": (1.5, 3.2),
    "release": (1.53, 1.80),  # the spring brings it back 30 mV off the first rest
    "sweep": None,
}
# the gate's edge: each end a little beyond where the held pushes got
EDGE = [(0.15, 1.8), (0.9, 0.8), (1.5, 0.25), (2.6, 0.9), (3.15, 1.8), (2.5, 2.9), (1.5, 3.25)]
KEYWORDS = (("again", "release"), ("Let go", "rest"), ("round", "sweep"), ("LEFT", "left"),
            ("RIGHT", "right"), ("UP", "up"), ("DOWN", "down"))


def step_of(text: str) -> str:
    return next(pose for word, pose in KEYWORDS if word in text)


class Person:
    """A fake clock, stick and person: the pose follows each prompt once Enter is "pressed".

    ``wrong`` gives, per step, the poses of failed attempts before the right one (a pose name
    or a callable (n) -> volts).
    """

    def __init__(self, wrong: dict | None = None) -> None:
        self.t = 0.0
        self.pose: object = "rest"
        self.n = 0
        self.wrong = {k: list(v) for k, v in (wrong or {}).items()}
        self.prompts: list[str] = []
        self.lines: list[str] = []
        self.said: list[str] = []
        self.readouts: list[str] = []

    # CalibrationIO
    def wait(self, text, readout):
        self.prompts.append(text)
        step = step_of(text)
        queue = self.wrong.get(step)
        self.pose = queue.pop(0) if queue else step
        self.readouts.append(readout())

    def live(self, line):
        self.lines.append(line)

    def say(self, text):
        self.said.append(text)

    # the clock and the stick
    def sleep(self, s):
        self.t += s

    def clock(self):
        return self.t

    def sample(self):
        self.n += 1
        pose = self.pose
        if callable(pose):
            return pose(self.n)
        if pose is None:
            return None
        if pose == "sweep":
            return EDGE[self.n % len(EDGE)]
        x, y = POSES[pose]
        wobble = 0.002 * (1 if self.n % 2 else -1)
        return x + wobble, y - wobble


def run(person: Person, **kw):
    kw = {"hold_s": 1.0, "sweep_s": 2.0, **kw}
    return calibrate(person.sample, io=person, sleep=person.sleep, clock=person.clock, **kw)


def test_calibrate_finds_centre_extremes_direction_and_deadzone():
    p = Person()
    cal = run(p)
    assert len(p.prompts) == len(STEPS) == 7  # one Enter per step, none repeated
    assert [step_of(t) for t in p.prompts] == [s.key for s in STEPS]
    assert all("press enter" in t.lower() for t in p.prompts)
    assert sum("ok:" in s for s in p.said) == 7
    assert p.t >= 6 * 1.0 + 2.0 + 7 * SETTLE_S  # every step sampled its full time
    assert cal.x.centre_v == pytest.approx(REST[0], abs=0.003)
    assert cal.y.centre_v == pytest.approx(REST[1], abs=0.003)
    # the ends come from the held pushes and the sweep, which went a little further
    assert (cal.x.min_v, cal.x.max_v) == pytest.approx((0.15, 3.15), abs=0.003)
    assert (cal.y.min_v, cal.y.max_v) == pytest.approx((0.25, 3.25), abs=0.003)
    assert cal.invert_x  # pushing left/up lowered the voltage
    assert cal.invert_y
    # Each half-axis is normalised separately; left/up come out positive.
    assert cal.apply(0.15, 1.8)[0] == pytest.approx(1.0, abs=3e-3)
    assert cal.apply(3.15, 1.8)[0] == pytest.approx(-1.0, abs=3e-3)
    assert cal.apply(1.5, 0.25)[1] == pytest.approx(1.0, abs=3e-3)
    assert cal.apply(*REST) == pytest.approx((0.0, 0.0), abs=3e-3)
    # the dead zone covers where the spring brought it back (30 mV of the 1.65 V half-axis)
    assert cal.return_offset == pytest.approx(0.03 / 1.65, abs=2e-3)
    assert cal.deadzone == 0.08  # min_deadzone: the wobble and the return are smaller
    assert run(Person(), min_deadzone=0.0).deadzone == pytest.approx(
        RETURN_MARGIN * cal.return_offset, abs=2e-3
    )


def test_the_live_line_shows_volts_and_normalised_position():
    p = Person()
    run(p)
    assert re.fullmatch(
        r"HORZ \d\.\d{3} V  x [+-]\d\.\d\d   VERT \d\.\d{3} V  y [+-]\d\.\d\d.*", p.readouts[0]
    )
    # while DOWN is held, VERT's top is not known yet: it is normalised to the supply rail
    down = [line for line in p.lines if "VERT 3.20" in line and "hold" in line]
    assert down
    assert "y -0.93" in down[-1]  # -(3.2 - 1.8) / (3.3 - 1.8); pushing up is +y
    assert "x +0.00" in down[-1] or "x -0.00" in down[-1]
    assert re.search(r"hold \d\.\d s", down[-1])
    # in the sweep every end is known: the gate's bottom edge reads y -1
    sweep = [line for line in p.lines if "reached" in line]
    assert any("VERT 3.250 V  y -1.00" in line for line in sweep)
    assert re.search(r"reached LEFT \d+% RIGHT \d+% UP \d+% DOWN \d+%", sweep[-1])
    assert any("starting in" in line for line in p.lines)  # the settle after Enter


def not_held(n):  # at the end of LEFT only 70 % of the time: the thumb slipped
    return POSES["left"] if n % 10 < 7 else POSES["rest"]


@pytest.mark.parametrize(
    ("step", "wrong", "reason"),
    [
        ("rest", lambda n: (1.5 + 0.3 * (n % 2), 1.8), "moved while it should rest"),
        ("rest", "left", "far from mid-scale"),
        ("left", "rest", "not pushed fully LEFT"),
        ("left", "up", "moved VERT instead of HORZ"),
        ("left", lambda n: (0.2, 0.4), "pushed diagonally"),
        ("left", not_held, "not held still at LEFT"),
        ("right", "left", "same way as LEFT"),
        # nudged the wrong way: the travel it lacks is towards the side LEFT did not go
        ("right", lambda n: (1.49, 1.8), "HORZ moved 0.01 V of about 1.80 V"),
        ("down", "up", "same way as UP"),
        ("sweep", lambda n: EDGE[0], "did not reach the edge towards RIGHT and UP and DOWN"),
        ("release", lambda n: (1.0, 1.8), "came back to x +0.3"),
        ("left", None, "fresh samples for only 0 of"),
    ],
)
def test_a_failed_step_says_why_and_is_asked_again(step, wrong, reason):
    p = Person(wrong={step: [wrong]})
    cal = run(p)
    retries = [s for s in p.said if "Not accepted" in s]
    assert len(retries) == 1
    assert reason in retries[0]
    number = [s.key for s in STEPS].index(step) + 1
    assert f"Step {number} again" in retries[0]
    assert len(p.prompts) == len(STEPS) + 1
    assert p.prompts[number] == p.prompts[number - 1]  # the same prompt, asked again
    # the bad attempt left nothing behind: the result is the clean run's
    assert cal.invert_x and cal.invert_y
    assert cal.x.centre_v == pytest.approx(REST[0], abs=0.003)
    assert (cal.x.min_v, cal.y.max_v) == pytest.approx((0.15, 3.25), abs=0.003)


def test_a_stick_that_never_moves_stops_after_the_attempts_with_the_reason():
    p = Person(wrong={"left": ["rest"] * 10})
    with pytest.raises(DeviceError, match=r"step 2 \(LEFT\) failed 3 times.*not pushed fully"):
        run(p, max_attempts=3)
    assert len(p.prompts) == 1 + 3
    assert "Nothing was saved" not in "".join(p.said)  # said by the error, not as a retry


def test_files_round_trip_and_lookup_order(tmp_path):
    cal = Di149Calibration(x=AxisCalibration(1.4, 0.1, 3.0), invert_x=True, deadzone=0.1)
    subj = calibration_path("S01", None, tmp_path / "subjects", tmp_path / "cfg")
    rig = calibration_path(None, "bench", tmp_path / "subjects", tmp_path / "cfg")
    assert subj == tmp_path / "subjects" / "S01" / "calibration-di149.toml"
    assert rig == tmp_path / "cfg" / "calibration-di149-bench.toml"
    assert find_calibration("S01", "bench", tmp_path / "subjects", tmp_path / "cfg") is None
    save_calibration(cal, rig)
    assert find_calibration("S01", "bench", tmp_path / "subjects", tmp_path / "cfg") == rig
    save_calibration(cal, subj)
    assert find_calibration("S01", "bench", tmp_path / "subjects", tmp_path / "cfg") == subj
    assert load_calibration(subj) == cal


def test_di149_input_loads_the_subject_calibration(tmp_path):
    cal = Di149Calibration(
        x=AxisCalibration(1.4, 0.2, 3.0),
        y=AxisCalibration(1.7, 0.3, 3.2),
        invert_x=True,
        deadzone=0.05,
    )
    save_calibration(cal, calibration_path("S02", None, tmp_path))
    emu = Di149Emulator()
    with Server(emu) as server:
        port = server.open_pty()
        emu.set_volts(1, 0.2)  # HORZ at its calibrated minimum = pushed left
        emu.set_volts(0, 1.7)
        events = EventLog()
        inp = open_input(f"di149:{port}", events, subject="S02", subjects_dir=tmp_path)
        try:
            assert inp.calibration == cal
            assert any("calibration loaded" in e.message for e in events.events)
            deadline = time.monotonic() + 5
            while not inp.read(0.0).ok and time.monotonic() < deadline:
                time.sleep(0.01)
            s = inp.read(0.0)
            assert s.x == pytest.approx(1.0, abs=0.01)
            assert s.y == pytest.approx(0.0, abs=0.01)
        finally:
            inp.close()


@pytest.mark.parametrize("counts_full_scale", [None, 512])
def test_calibrate_command_against_the_emulator(tmp_path, monkeypatch, capsys, counts_full_scale):
    """Also with a unit whose scale differs, given in the rig file's [di149] table."""
    rig_args: list[str] = []
    if counts_full_scale is None:
        emu = Di149Emulator()
    else:
        emu = Di149Emulator(counts_full_scale=counts_full_scale)
        rig = tmp_path / "rig.toml"
        rig.write_text(f"[di149]\ncounts_full_scale = {counts_full_scale}\n")
        rig_args = ["--rig", str(rig)]
    server = Server(emu)
    port = server.open_pty()
    # rises when pushed left/up
    poses = {
        "rest": (1.6, 1.7),
        "release": (1.6, 1.7),
        "left": (3.0, 1.7),
        "right": (0.3, 1.7),
        "up": (1.6, 3.1),
        "down": (1.6, 0.2),
    }

    # the sweep: round the four ends, one per scan, beyond the held ones at the low ends
    edge = [(3.0, 1.7), (1.6, 3.1), (0.2, 1.7), (1.6, 0.1)]

    def sweep(t, emu):
        x, y = edge[int(t / emu.scan_period_s()) % len(edge)]
        emu.set_volts(1, x)
        emu.set_volts(0, y)

    class Mover(Person):
        def wait(self, text, readout):
            self.prompts.append(text)
            step = step_of(text)
            emu.signal = sweep if step == "sweep" else None
            if step != "sweep":
                emu.set_volts(1, poses[step][0])
                emu.set_volts(0, poses[step][1])
            # let scans with the new pose arrive before sampling (a loaded machine is slow)
            time.sleep(0.2)

    mover = Mover()
    real = calmod.calibrate
    monkeypatch.setattr(
        calmod,
        "calibrate",
        lambda sample, **kw: real(sample, **{**kw, "io": mover, "settle_s": 0.02}),
    )
    parser = argparse.ArgumentParser()
    calmod.add_arguments(parser)
    args = parser.parse_args(
        [
            "--input",
            f"di149:{port}",
            "--rig-name",
            "bench",
            "--calibration-dir",
            str(tmp_path),
            "--seconds",
            "0.3",
            "--sweep-seconds",
            "0.4",
            *rig_args,
        ]
    )
    try:
        assert calmod.run(args) == 0
    finally:
        server.close()
    cal = load_calibration(tmp_path / "calibration-di149-bench.toml")
    q = 10.0 / (counts_full_scale or 2048)  # one count
    assert cal.x.centre_v == pytest.approx(1.6, abs=q)
    assert cal.y.centre_v == pytest.approx(1.7, abs=q)
    assert cal.x.max_v == pytest.approx(3.0, abs=q)
    assert cal.x.min_v == pytest.approx(0.2, abs=q)
    assert cal.y.min_v == pytest.approx(0.1, abs=q)
    assert len(mover.prompts) == len(STEPS), mover.prompts  # no step had to be asked again
    assert not cal.invert_x
    assert not cal.invert_y
    assert cal.rig == "bench"
    assert cal.device_serial == "00001234"
    out = capsys.readouterr().out
    assert f"on {port}" in out
    assert "saved" in out


def test_calibrate_rig_file_with_a_bad_field_names_file_and_field(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text("[di149]\nsrate_constant_hz = -1.0\n")
    parser = argparse.ArgumentParser()
    calmod.add_arguments(parser)
    args = parser.parse_args(["--rig", str(rig)])
    with pytest.raises(ConfigError, match=r"rig\.toml: di149\.srate_constant_hz: must be > 0"):
        calmod.run(args)


def test_calibrate_rig_takes_a_file_and_rig_name_a_name(tmp_path):
    """--rig is the rig file (as in `session --rig`), --rig-name the calibration's name."""
    parser = argparse.ArgumentParser()
    calmod.add_arguments(parser)
    rig = tmp_path / "rig.toml"
    rig.write_text("[di149]\n")
    args = parser.parse_args(["--rig", str(rig), "--rig-name", "bench"])
    assert args.rig == rig
    assert args.rig_name == "bench"
    with pytest.raises(SystemExit):  # a subject's calibration and a rig's are exclusive
        parser.parse_args(["--subject", "S01", "--rig-name", "bench"])
    with pytest.raises(SystemExit):  # a missing rig file is refused as the option is read
        parser.parse_args(["--rig", str(tmp_path / "missing.toml")])
    with pytest.raises(ConfigError, match="file not found"):  # and by the library
        load_rig(tmp_path / "missing.toml")
