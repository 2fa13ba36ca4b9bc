"""The PyBullet window (``session --view``): refused cleanly without a display; under Xvfb it
opens quietly, without the debug panels, with the camera on the arm and its box."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import display_helpers
import pytest

from xrm_teleop.errors import DeviceError
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.sim import gui_view
from xrm_teleop.sim.arm import Arm

REPO = Path(__file__).resolve().parent.parent


def test_no_display_names_the_flags_that_open_the_window(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(DeviceError, match=r"`session --view` or `sweep --gui`.*DISPLAY is not"):
        Arm(gui=True)


def test_a_display_that_does_not_answer_is_refused_not_fatal(monkeypatch):
    # PyBullet would exit the process with status 1 here, with no exception to catch
    if gui_view.ctypes.util.find_library("X11") is None:
        pytest.skip("libX11 is not installed")
    monkeypatch.setenv("DISPLAY", ":4711")
    with pytest.raises(DeviceError, match="cannot open display ':4711'"):
        Arm(gui=True)


def test_c_level_chatter_goes_to_the_debug_log_and_the_console_comes_back(capfd, monkeypatch):
    # a handler of our own, not propagated: other tests' CLI runs leave a stderr handler on root
    records: list[logging.LogRecord] = []
    catcher = logging.Handler(logging.DEBUG)
    catcher.emit = records.append
    native = logging.getLogger("xrm_teleop.native")
    monkeypatch.setattr(native, "propagate", False)
    level = native.level
    native.setLevel(logging.DEBUG)  # setLevel, not the attribute: it clears logging's cache
    native.addHandler(catcher)
    try:
        with native_output_to_log("pybullet GUI"):
            os.write(1, b"chatter on fd 1\n")
            os.write(2, b"chatter on fd 2\n")
        os.write(1, b"after\n")
    finally:
        native.removeHandler(catcher)
        native.setLevel(level)
    out, err = capfd.readouterr()
    assert out == "after\n"
    assert err == ""
    logged = [r.getMessage() for r in records]
    assert logged == ["pybullet GUI: chatter on fd 1", "pybullet GUI: chatter on fd 2"]


CHILD = textwrap.dedent(
    """
    from xrm_teleop.sim.arm import Arm

    arm = Arm(gui=True)
    width, height, dist, x, y, z = arm.view.camera
    pid = arm.view.proc.pid
    arm.close()
    print(f"CAMERA {width:.0f} {height:.0f} {dist:.3f} {x:.3f} {y:.3f} {z:.3f} {pid}")
    """
)


@pytest.fixture(scope="module")
def xvfb():
    with display_helpers.xvfb() as display:
        if display is None:
            pytest.skip("Xvfb is not installed or did not start")
        yield display


def test_the_window_is_quiet_and_framed_on_the_arm(xvfb):
    child = subprocess.run(
        [sys.executable, "-c", CHILD],
        cwd=REPO,
        env={**os.environ, "DISPLAY": xvfb},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert child.returncode == 0, child.stderr
    # nothing but our line: no GL context, thread or shutdown chatter (the build-time banner
    # printed when pybullet is imported is the one line left, on stderr)
    assert child.stdout.splitlines()[-1].startswith("CAMERA")
    assert len(child.stdout.splitlines()) == 1, child.stdout
    assert [line for line in child.stderr.splitlines() if "build time" not in line] == []
    _, width, height, dist, x, y, z, pid = child.stdout.split()
    assert not Path(f"/proc/{pid}").exists()  # the window's process ended with the arm
    assert (int(width), int(height)) == (1200, 800)
    # half a metre from the box, not PyBullet's 5 m from the origin
    assert 0.2 < float(dist) < 1.0
    assert 0.05 < float(x) < 0.3 and abs(float(y)) < 0.1 and 0.1 < float(z) < 0.35


TRIAL = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    from xrm_teleop.sim.arm import Arm
    from xrm_teleop.sim.loop import make_rig, run_trial
    from xrm_teleop.sim.scripted import ScriptedInput, sweep_script

    def trial(gui, kill_window_at=None):
        arm = Arm(gui=gui)
        rig = make_rig(ScriptedInput(sweep_script(2.0)), arm=arm, seed=3)

        def on_tick(k, result):
            if k == kill_window_at:  # the experimenter closes the window mid-trial
                os.kill(arm.view.proc.pid, signal.SIGKILL)
                arm.view.proc.wait()

        out = run_trial(rig, 120, on_tick=on_tick)
        columns = rig.recorder.columns()
        rows = np.column_stack([columns[c] for c in sorted(columns) if c.endswith(("_position",
                                "_load", "_speed"))])
        alive = arm.view.alive if arm.view is not None else None
        arm.close()
        return out.ticks, rows, alive

    ticks, plain, _ = trial(False)
    ticks_v, viewed, alive = trial(True)
    ticks_k, killed, alive_k = trial(True, kill_window_at=40)
    print("SAME", ticks == ticks_v == ticks_k == 120, bool((plain == viewed).all()),
          bool((plain == killed).all()), alive, alive_k)
    """
)


def test_the_window_changes_nothing_of_the_trial_and_closing_it_stops_only_it(xvfb):
    # the physics is DIRECT whether or not the window is open: the same ticks, bit for bit
    child = subprocess.run(
        [sys.executable, "-c", TRIAL],
        cwd=REPO,
        env={**os.environ, "DISPLAY": xvfb},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert child.returncode == 0, child.stderr
    assert child.stdout.split()[-5:] == ["True", "True", "True", "True", "False"], child.stdout
