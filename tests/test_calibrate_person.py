"""Calibration as a person does it: `calibrate` in one terminal, the key-driven DI-149 emulator
in another, both driven through tmux (send-keys, capture-pane) the way a person reads and
types. Also the terminal prompt's own behaviour on a pty. Skipped without tmux."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import sys
import threading
import time
from pathlib import Path

import pytest
from tmux_helpers import CALIBRATION_MOVES, TmuxWindows

from xrm_teleop.cli.calibrate import TerminalIO
from xrm_teleop.devices.inputs.di149_calibration import SETTLE_S, load_calibration
from xrm_teleop.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
HOLD_S = 0.5  # short holds keep the test quick; the flow is the one a person follows
SWEEP_S = 1.6
CIRCLE_S = 1.2  # one lap fits in the sweep


class Tmux(TmuxWindows):
    """The calibration's terminal: each window shows how its command ended (``[exit N]``)."""

    def __init__(self, socket: Path) -> None:
        super().__init__(socket, timeout_s=10.0)

    def start(self, window: str, command: str) -> None:  # type: ignore[override]
        super().start(window, command, then='echo "[exit $?]"; sleep 60', width=220)


@pytest.fixture
def tmux(tmp_path):
    if shutil.which("tmux") is None:
        pytest.skip("needs tmux (apt-get install tmux)")
    # a short path: tmux sockets must fit in sun_path
    socket = Path("/tmp") / f"xrm-tmux-{os.getpid()}-{tmp_path.name[-12:]}"
    t = Tmux(socket)
    try:
        yield t
    finally:
        t.close()


def command(*args: str) -> str:
    env = f"env PYTHONPATH={shlex.quote(str(ROOT))} XDG_CONFIG_HOME=/nonexistent"
    return f"cd {shlex.quote(str(ROOT))} && {env} {shlex.quote(sys.executable)} -m xrm_teleop " + (
        " ".join(shlex.quote(a) for a in args)
    )


READOUT = r"HORZ \d\.\d{3} V  x ([+-]\d\.\d\d)   VERT"


def still_prompting(tmux: Tmux) -> None:
    """Proof that the calibrator is still at its prompt after a wait (so a check that nothing
    was accepted meanwhile is not vacuous on a slow machine): a stick move made now shows in
    its live readout, which only the prompt draws. The stick is left at rest."""
    for key, moved in (("l", lambda x: x > 0.5), ("c", lambda x: abs(x) < 0.2)):
        tmux.keys("emu", key)
        deadline = time.monotonic() + 20.0
        while not moved(float(list(re.finditer(READOUT, tmux.screen("cal")))[-1].group(1))):
            assert time.monotonic() < deadline, "the live readout did not follow the stick"
            time.sleep(0.05)


def test_a_person_calibrates_against_the_key_driven_emulator(tmux, tmp_path):
    tmux.start("emu", command("di149-emulator", "--pattern", "keys", "--period", str(CIRCLE_S)))
    url = tmux.wait_for("emu", r"use --input di149:(\S+)").group(1)
    tmux.wait_for("emu", r"stick: at rest")
    tmux.start(
        "cal",
        command(
            "calibrate",
            "--input",
            f"di149:{url}",
            "--rig-name",
            "tmux",
            "--calibration-dir",
            str(tmp_path),
            "--seconds",
            str(HOLD_S),
            "--sweep-seconds",
            str(SWEEP_S),
        ),
    )
    tmux.wait_for("cal", rf"Calibrating the DI-149 on {re.escape(url)}")
    for oks, (step, (key, status)) in enumerate(CALIBRATION_MOVES.items(), 1):
        prompt = rf"Step {step}/7: .*[pP]ress Enter"
        tmux.wait_for("cal", prompt)
        if step in (1, 6):
            # the prompt waits, the live readout running: nothing is accepted until Enter
            time.sleep(HOLD_S + SETTLE_S + 0.2)
            still_prompting(tmux)
            assert tmux.screen("cal").count("ok:") == oks - 1
        if step == 3:
            # RIGHT with the stick left at the centre: refused with the reason, asked again
            tmux.keys("emu", "c")
            tmux.wait_for("emu", r"stick: at rest", count=1)
            tmux.keys("cal", "Enter")
            tmux.wait_for("cal", r"Not accepted: the stick was not pushed fully RIGHT")
            tmux.wait_for("cal", prompt, count=2)
        tmux.keys("emu", key)
        tmux.wait_for("emu", rf"stick: {status}")
        tmux.keys("cal", "Enter")
        if step == 4:
            tmux.keys("cal", "Enter")  # pressed twice: the extra one must not skip DOWN
        tmux.wait_for("cal", r"  ok: ", count=oks)
        if step == 4:
            tmux.wait_for("cal", r"Step 5/7")
            time.sleep(HOLD_S + SETTLE_S + 0.2)  # a skipped step would have passed by now
            still_prompting(tmux)
            assert tmux.screen("cal").count("ok:") == oks
    saved = tmux.wait_for("cal", r"(?m)^saved (\S+)").group(1)
    tmux.wait_for("cal", r"\[exit 0\]")
    screen = tmux.screen("cal")
    assert screen.count("Not accepted") == 1
    assert "ok: LEFT: HORZ rises" in screen
    assert "ok: UP: VERT rises" in screen
    # what the emulated stick really is (cli/di149_emulator.py: its StickModel for 3.3 V)
    cal = load_calibration(saved)
    assert Path(saved) == tmp_path / "calibration-di149-tmux.toml"
    assert cal.rig == "tmux"
    assert cal.device_serial == "00001234"
    assert not cal.invert_x  # pushing left raised HORZ, as the emulator is wired
    assert not cal.invert_y
    one = 10.0 / 2048  # one count
    assert cal.x.centre_v == pytest.approx(0.491 * 3.3, abs=3 * one)
    assert cal.y.centre_v == pytest.approx(0.518 * 3.3, abs=3 * one)
    for axis in (cal.x, cal.y):
        assert axis.min_v == pytest.approx(0.025 * 3.3, abs=0.02)
        assert axis.max_v == pytest.approx(0.975 * 3.3, abs=0.02)
    assert 0.08 <= cal.deadzone <= 0.1
    # q ends the emulator cleanly and gives the terminal back
    tmux.keys("emu", "q")
    tmux.wait_for("emu", r"\[exit 0\]")


# ---- the terminal prompt on its own (a pty, no tmux needed) ---------------------------------


class Screen:
    def __init__(self, tty: bool) -> None:
        self.text = ""
        self.tty = tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return self.tty


def test_terminal_prompt_waits_for_enter_refreshing_the_readout_and_drops_typed_ahead():
    master, slave = os.openpty()
    try:
        stdin = os.fdopen(slave, "r", closefd=False)
        out = Screen(tty=True)
        io = TerminalIO(stdin, out, refresh_s=0.02)
        os.write(master, b"\n")  # pressed before the prompt appeared: must not count
        time.sleep(0.05)
        calls = []

        def readout() -> str:
            calls.append(1)
            return f"HORZ 1.650 V  x +0.0{len(calls) % 10}"

        threading.Timer(0.3, os.write, (master, b"\n")).start()
        t0 = time.monotonic()
        io.wait("Step 1/7: Let go of the stick", readout)
        assert time.monotonic() - t0 >= 0.25  # it waited for the Enter pressed at 0.3 s
        assert len(calls) >= 5  # the live line kept refreshing while waiting
        assert "Step 1/7: Let go of the stick\n" in out.text
        assert "\r\x1b[KHORZ 1.650 V" in out.text
        assert "[Enter when ready]" in out.text
        io.say("  ok: rest")
        assert out.text.endswith("  ok: rest\n")
    finally:
        os.close(master)
        os.close(slave)


def test_terminal_prompt_on_a_pipe_takes_one_line_per_step_and_stops_at_eof():
    r, w = os.pipe()
    os.write(w, b"\n\n")  # two steps' Enters piped at once
    os.close(w)
    with os.fdopen(r, "r") as stdin:
        out = Screen(tty=False)
        io = TerminalIO(stdin, out, refresh_s=0.01)
        io.wait("Step 1/7", lambda: "readout")
        io.wait("Step 2/7", lambda: "readout")
        assert "readout" not in out.text  # no live line without a terminal
        with pytest.raises(ConfigError, match="stdin closed"):
            io.wait("Step 3/7", lambda: "readout")
