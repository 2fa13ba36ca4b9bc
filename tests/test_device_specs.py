"""Device specs (``kind[:target]``) through the command line: one parser, kinds in any case.

Regression tests for two bugs of the copies this parser replaced: ``--tactors Sleeve:PORT``
with the simulated subject ran the real sleeve on the fast clock (the clock's copy did not
lower-case the kind), and ``--input SIM:sim-01`` failed as "unknown input 'sim'" in an error
that listed ``sim`` as known.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from xrm_teleop.cli import main
from xrm_teleop.devices.emulators.serve import Server
from xrm_teleop.devices.emulators.sleeve import SleeveEmulator
from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.rig_builder import choose_clock

ROOT = Path(__file__).resolve().parents[1]


def session_toml(subjects: Path, subject: str) -> dict:
    (folder,) = (subjects / subject / "sessions").iterdir()
    return tomllib.loads((folder / "session.toml").read_text())


def test_the_simulated_subject_is_named_in_any_case(tmp_path, capsys):
    code = main(
        [
            "session",
            "--subject",
            "S01",
            "--input",
            "SIM:sim-01",
            "--non-interactive",
            "--task-seconds",
            "0.5",
            "--no-rerun",
            "--subjects-dir",
            str(tmp_path),
        ]
    )
    assert code == 0, capsys.readouterr().err
    record = session_toml(tmp_path, "S01")
    assert record["simulated"] is True
    assert record["clock"] == "fast"  # nobody at the controls
    assert (tmp_path / "S01" / "profile.toml").is_file()  # the profile it ran, kept


def test_an_unknown_input_lists_every_kind_and_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:  # refused as the command line is read
        main(
            ["session", "--subject", "S01", "--input", "Joystick", "--non-interactive",
             "--subjects-dir", str(tmp_path)]  # fmt: skip
        )
    assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "unknown kind 'joystick'" in err
    assert "sim[:PROFILE]" in err and "recorded:PATH" in err
    assert "Traceback" not in err
    assert not (tmp_path / "S01").exists()  # refused before anything was written


def test_a_sleeve_named_in_capitals_runs_the_session_in_real_time(tmp_path):
    """The simulated subject with the real sleeve: real time, as with ``sleeve`` written small."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with Server(SleeveEmulator()) as server:
        port = server.open_pty()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "xrm_teleop",
                "session",
                "--subject",
                "S02",
                "--input",
                "sim:sim-01",
                "--tactors",
                f"Sleeve:{port}",
                "--non-interactive",
                "--task-seconds",
                "0.2",
                "--no-rerun",
                "--subjects-dir",
                str(tmp_path),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
    assert proc.returncode == 0, proc.stderr
    assert session_toml(tmp_path, "S02")["clock"] == "realtime"


@pytest.mark.parametrize(
    ("input_spec", "tactors", "arm", "realtime"),
    [
        ("sim:sim-01", "none", "sim", False),
        ("SIM:sim-01", "None", "SIM", False),
        ("Recorded:/x", "none", "sim", False),
        ("sim", "Sleeve:/dev/ttyACM0", "sim", True),
        ("sim", "none, AUDIO", "sim", True),
        ("sim", "RUMBLE", "sim", True),
        ("sim", "none", "DXL:/dev/pts/9", True),
        ("Keyboard", "none", "sim", True),
        ("GAMEPAD:0", "none", "sim", True),
    ],
)
def test_the_clock_follows_every_device_whatever_its_case(input_spec, tactors, arm, realtime):
    assert choose_clock(None, input_spec, tactors, arm).realtime is realtime


def test_a_misspelt_device_is_refused_by_the_clock_too():
    with pytest.raises(ConfigError, match="unknown kind 'buzzer'"):
        choose_clock(None, "sim", "buzzer", "sim")
    with pytest.raises(ConfigError, match="unknown kind 'robot'"):
        choose_clock(None, "sim", "none", "robot")
