"""The stage contracts, checked by devices.contract over every device we can open headless."""

from __future__ import annotations

import os
from contextlib import ExitStack

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from xrm_teleop.devices.contract import (
    LAST_CUE,
    ContractError,
    check_input,
    check_renderer,
)
from xrm_teleop.devices.emulators.di149 import Di149Emulator
from xrm_teleop.devices.emulators.serve import Server
from xrm_teleop.devices.emulators.sleeve import SleeveEmulator
from xrm_teleop.devices.inputs import INPUTS, open_input, radial_deadzone
from xrm_teleop.devices.inputs.gamepad import FakeBackend, FakeJoystick
from xrm_teleop.devices.spec import DeviceSpec
from xrm_teleop.devices.tactors import LaggedRenderer, MultiRenderer, open_tactors, tsp
from xrm_teleop.devices.tactors.latency import latency_model
from xrm_teleop.devices.tactors.sleeve import SleeveConfig
from xrm_teleop.errors import ConfigError
from xrm_teleop.events import EventLog
from xrm_teleop.paper import TASK_NO_FEEDBACK
from xrm_teleop.signals import StickSample
from xrm_teleop.sim.stages import InputDefaults, InputSource, NullRenderer


def test_a_device_spec_keeps_urls_whole_and_its_kind_in_any_case():
    parse = DeviceSpec.parse
    assert parse("di149:socket://127.0.0.1:5000") == DeviceSpec("di149", "socket://127.0.0.1:5000")
    assert parse(" Gamepad ") == DeviceSpec("gamepad")
    assert parse("recorded:C:/x.parquet") == DeviceSpec("recorded", "C:/x.parquet")
    assert parse("SIM:Sim-01") == DeviceSpec("sim", "Sim-01")  # the target keeps its case
    assert str(parse("Sleeve: /dev/ttyACM0")) == "sleeve:/dev/ttyACM0"
    for bad, says in (("", "empty"), (":x", "nothing before"), ("di149:", "empty target")):
        with pytest.raises(ConfigError, match=says):
            parse(bad, "--input")


def test_unknown_input_names_the_known_ones():
    with pytest.raises(ConfigError, match="unknown kind 'joystick'.*gamepad.*sim\\[:PROFILE\\]"):
        open_input("joystick", EventLog())
    assert {"gamepad", "keyboard", "di149", "recorded", "sim"} <= set(INPUTS)


@pytest.mark.parametrize(
    ("x", "y", "dz", "want"),
    [(0.05, 0.05, 0.1, (0.0, 0.0)), (0.6, 0.0, 0.2, (0.5, 0.0)), (1.0, 1.0, 0.1, None)],
)
def test_radial_deadzone(x, y, dz, want):
    got = radial_deadzone(x, y, dz)
    if want is None:  # the corner: magnitude capped at 1, direction kept
        assert np.hypot(*got) == pytest.approx(1.0)
        assert got[0] == pytest.approx(got[1])
    else:
        assert got == pytest.approx(want)


def _recorded(tmp_path) -> str:
    n = 5
    pq.write_table(
        pa.table(
            {
                "time_s": np.arange(n) * 0.05,
                "stick_x": np.full(n, 0.5),
                "stick_y": np.zeros(n),
                "stick_buttons": np.zeros(n, dtype=np.int32),
                "input_ok": np.ones(n, dtype=bool),
            }
        ),
        tmp_path / "t.parquet",
    )
    return f"recorded:{tmp_path / 't.parquet'}"


INPUT_KINDS = [
    "gamepad",
    "gamepad-unplugged",
    "keyboard-window",
    "keyboard-terminal",
    "di149",
    "recorded",
    "scripted",
    "sim",
]


def _open(kind: str, tmp_path, stack: ExitStack, **options):
    """Open one input of ``kind`` headless; its helpers are closed by ``stack``."""
    spec = kind
    if kind.startswith("gamepad"):
        backend = FakeBackend()
        if kind == "gamepad":
            backend.plug(FakeJoystick(instance_id=1))
        else:
            options["require_present"] = False  # waits for a pad: every read is lost
        options["backend"] = backend
        spec = "gamepad"
    elif kind == "keyboard-window":  # SDL's dummy driver: events posted by the tests
        spec, options["allow_hidden_window"] = "keyboard:window", True
    elif kind == "keyboard-terminal":
        master, slave = os.openpty()
        stack.callback(os.close, master)
        stack.callback(os.close, slave)
        spec, options["fd"] = "keyboard:terminal", slave
    elif kind == "di149":
        server = stack.enter_context(Server(Di149Emulator()))
        spec = f"di149:{server.open_pty()}"
    elif kind == "recorded":
        spec = _recorded(tmp_path)
    elif kind == "sim":  # as the session opens it
        spec = "sim:sim-01"
        options.setdefault("subjects_dir", tmp_path)
        options["period_s"] = 0.05
    elif kind == "scripted":
        from xrm_teleop.sim.scripted import ScriptedInput

        return ScriptedInput(lambda t: (0.25, -0.5, 1))
    return open_input(spec, EventLog(), **options)


@pytest.mark.parametrize("kind", INPUT_KINDS)
def test_every_input_keeps_the_contract(kind, tmp_path):
    with ExitStack() as stack:
        # the session begins a task before the first read: the simulated subject needs it
        check_input(_open(kind, tmp_path, stack), task=TASK_NO_FEEDBACK)
        check_input(_open(kind, tmp_path, stack))  # and a read before any task is lost


def test_the_simulated_subject_moves_the_stick_under_the_contract(tmp_path):
    """Not only lost samples: after begin_task it pushes the stick, within the rules."""
    with ExitStack() as stack:
        subject = _open("sim", tmp_path, stack)
        subject.begin_task(TASK_NO_FEEDBACK, "", None)
        samples = [subject.read(k * 0.05) for k in range(40)]
        check_input(subject, times=(2.0, 2.05), task=None)
    assert all(s.ok for s in samples)
    assert any(s.x != 0.0 for s in samples)


# --------------------------------------------------------------------------- dead zones


def _input_classes():
    from xrm_teleop.devices.inputs.di149 import Di149Input
    from xrm_teleop.devices.inputs.gamepad import GamepadInput
    from xrm_teleop.devices.inputs.keyboard import KeyboardTerminalInput, KeyboardWindowInput
    from xrm_teleop.devices.inputs.recorded import RecordedInput
    from xrm_teleop.subject import SimulatedSubject

    return {
        SimulatedSubject: False,
        GamepadInput: True,
        Di149Input: True,
        KeyboardWindowInput: False,
        KeyboardTerminalInput: False,
        RecordedInput: False,
    }


def test_every_input_class_declares_whether_it_applies_a_deadzone():
    for cls, default in _input_classes().items():
        assert "applies_deadzone" in vars(cls), cls.__name__
        assert vars(cls)["applies_deadzone"] is default, cls.__name__


@pytest.mark.parametrize(
    ("kind", "applies"),
    [
        ("gamepad", True),
        ("gamepad-dz0", False),
        ("di149", True),
        ("keyboard-window", False),
        ("keyboard-terminal", False),
        ("recorded", False),
        ("sim", False),
    ],
)
def test_opened_inputs_report_applies_deadzone(kind, applies, tmp_path):
    from xrm_teleop.devices.inputs.gamepad import GamepadConfig

    options: dict = {"subject": "S01", "subjects_dir": tmp_path}  # as the session passes them
    if kind == "gamepad-dz0":
        kind, options["gamepad"] = "gamepad", GamepadConfig(deadzone=0.0)
    with ExitStack() as stack:
        inp = _open(kind, tmp_path, stack, **options)
        assert inp.applies_deadzone is applies
        inp.close()


def test_inputs_declare_the_optional_members_by_default():
    from xrm_teleop.sim.scripted import ScriptedInput

    scripted = ScriptedInput(lambda t: (0.0, 0.0))
    assert isinstance(scripted, InputSource)
    assert scripted.applies_deadzone is False
    assert scripted.felt_tactors is None


def test_one_deadzone_when_the_controller_defers_to_the_gamepad():
    """Gamepad dz 0.15 then controller dz 0.10 hides a stick at 0.2 (effective ~0.235);
    with the controller's dead zone at 0, as applies_deadzone asks, 0.2 moves the arm."""
    from xrm_teleop.devices.inputs.gamepad import GamepadConfig, GamepadInput
    from xrm_teleop.sim.controller import Controller, ControllerConfig

    backend = FakeBackend()
    pad = FakeJoystick(instance_id=1)
    backend.plug(pad)
    inp = GamepadInput(GamepadConfig(), EventLog(), backend)
    assert inp.applies_deadzone
    pad.axes[0] = -0.2  # pushed left by 0.2 of travel
    sample = inp.read(0.0)
    double = Controller(ControllerConfig(deadzone=0.10)).step(sample).velocity_rad_s
    single = Controller(ControllerConfig(deadzone=0.0)).step(sample).velocity_rad_s
    assert double == 0.0
    assert single == pytest.approx((0.2 - 0.15) / (1 - 0.15))
    inp.close()


# --------------------------------------------------------------------------- renderers


class StandInJoystick:
    def __init__(self):
        self.level = (0.0, 0.0)

    def rumble(self, low, high, duration):
        self.level = (low, high)
        return True

    def stop_rumble(self):
        self.level = (0.0, 0.0)


@pytest.mark.parametrize("name", ["none", "audio", "rumble", "sleeve", "none,audio,rumble,sleeve"])
def test_every_renderer_keeps_the_contract_and_ends_off(name):
    """The contract's cue stream reaches the device; close() leaves every actuator off."""
    emu = SleeveEmulator()
    pad = StandInJoystick()
    with Server(emu) as server:
        spec = name.replace("sleeve", f"sleeve:{server.open_pty()}")
        r = open_tactors(
            spec, EventLog(), pad=pad, sleeve=SleeveConfig()
        )
        check_renderer(r, close=False)
        if "sleeve" in name:
            want = tsp.intensity_to_u8(LAST_CUE.intensity[0])
            assert emu.wait_for(lambda e: e.intensities[0] == want)
        if "rumble" in name:
            assert pad.level == (LAST_CUE.intensity[0], LAST_CUE.intensity[0])
        r.close()
        if "sleeve" in name:
            assert emu.wait_for(lambda e: e.intensities == (0, 0, 0, 0))
            assert emu.wait_for(lambda e: bool(e.frames_of(tsp.STOP)))
        assert pad.level == (0.0, 0.0)


def test_wrapping_renderers_keep_the_contract():
    check_renderer(MultiRenderer([NullRenderer(), NullRenderer()]))
    check_renderer(LaggedRenderer(NullRenderer(), latency_model("erm")))


# --------------------------------------------------------------------------- the checker


class Wild(InputDefaults):
    """An input that breaks one rule at a time (``rule``)."""

    def __init__(self, rule: str) -> None:
        self.rule = rule
        self.closes = 0

    def read(self, now_s: float) -> StickSample:
        if self.rule == "raises":
            raise OSError("unplugged")
        if self.rule == "x":
            return StickSample(1.5, 0.0, 0, now_s)
        if self.rule == "lost-moving":
            return StickSample(0.3, 0.0, 0, now_s, False, "gone")
        if self.rule == "lost-silent":
            return StickSample(0.0, 0.0, 0, now_s, False, "")
        if self.rule == "tuple":
            return (0.0, 0.0)  # type: ignore[return-value]
        if self.rule == "after-close" and self.closes:
            raise RuntimeError("closed")
        return StickSample(0.0, 0.0, 0, now_s)

    def close(self) -> None:
        if self.rule == "close-twice" and self.closes:
            raise RuntimeError("already closed")
        self.closes += 1


@pytest.mark.parametrize(
    ("rule", "match"),
    [
        ("raises", r"Wild\.read\(0\.0\) raised OSError"),
        ("x", r"returned x=1\.5: x must be a float in \[-1, 1\]"),
        ("lost-moving", "a lost sample is x = y = 0"),
        ("lost-silent", "without a detail"),
        ("tuple", "not a StickSample"),
        ("close-twice", r"Wild\.close\(\) raised"),
        ("after-close", r"read\(0\.1\) after close\(\)|Wild\.read\(0\.1\) raised"),
    ],
)
def test_check_input_names_the_broken_rule(rule, match):
    with pytest.raises(ContractError, match=match):
        check_input(Wild(rule))
    check_input(Wild("none"))  # and a well-behaved one passes


def test_check_input_wants_the_declared_members():
    class NoMembers:
        def read(self, now_s):
            return StickSample(time_s=now_s)

        def close(self):
            pass

    with pytest.raises(ContractError, match="begin_task"):
        check_input(NoMembers())

    class BadSkin(Wild):
        felt_tactors = object()

    with pytest.raises(ContractError, match="felt_tactors"):
        check_input(BadSkin("none"))

    class OddDeadzone(Wild):
        applies_deadzone = 0  # type: ignore[assignment]

    with pytest.raises(ContractError, match="applies_deadzone"):
        check_input(OddDeadzone("none"))


def test_check_renderer_names_the_broken_rule():
    class Raises(NullRenderer):
        def render(self, cue):
            if cue.intensity[0] != cue.intensity[0]:
                raise ValueError("NaN")

    with pytest.raises(ContractError, match=r"Raises\.render\(.*\) raised ValueError"):
        check_renderer(Raises())

    class Answers(NullRenderer):
        def render(self, cue):
            return True

    with pytest.raises(ContractError, match="returns nothing"):
        check_renderer(Answers())

    class Slow(NullRenderer):
        def render(self, cue):
            import time

            time.sleep(0.02)

    with pytest.raises(ContractError, match="must not block the tick"):
        check_renderer(Slow(), max_render_s=0.01)

    class NoClose:
        def render(self, cue):
            pass

    with pytest.raises(ContractError, match="close"):
        check_renderer(NoClose())
