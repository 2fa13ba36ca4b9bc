"""A pilot session as an experimenter runs it (issue 21), in a real terminal: tmux types and
reads the screen, SDL's disk audio driver stands in for the speakers (its file is what the
subject would have heard), and the sleeve emulator on TCP is a sleeve whose cable can be pulled.
Skipped where tmux is not installed."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from tmux_helpers import Terminals

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux")

RATE = 44100  # the audio renderer's mixer: 16-bit stereo


@pytest.fixture
def terminal():
    opened = Terminals()
    yield opened
    opened.close()


def session(subjects: Path, subject: str, *extra: str) -> str:
    return (
        f"{sys.executable} -m xrm_teleop session --subject {subject} --input keyboard "
        f"--subjects-dir {subjects} --no-rerun " + " ".join(extra)
    )


def only_session(subjects: Path, subject: str) -> Path:
    return next((subjects / subject / "sessions").iterdir())


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


def runs(values: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    out, start = [], None
    for i, v in enumerate([*values, False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            out.append((start, i - start))
            start = None
    return out


def sounding(raw: Path) -> tuple[list[tuple[float, float]], float]:
    """What SDL's disk driver wrote: (start s, duration s) of each stretch where the left channel
    (the shoulder's pan) sounds, and the loudest frequency over them (Hz)."""
    samples = np.fromfile(raw, dtype="<i2").reshape(-1, 2).astype(np.float64) / 32768.0
    window = RATE // 20
    n = len(samples) // window
    left = samples[: n * window, 0].reshape(n, window)
    loud = np.sqrt((left**2).mean(axis=1)) > 0.05
    stretches = [(s / 20, length / 20) for s, length in runs(loud)]
    tone = np.concatenate([left[s : s + length].ravel() for s, length in runs(loud)] or [[0.0]])
    spectrum = np.abs(np.fft.rfft(tone))
    return stretches, float(np.fft.rfftfreq(len(tone), 1 / RATE)[spectrum.argmax()])


def test_a_keyboard_session_sounds_the_tactor_nudges_on_taps_and_moves_on_holds(tmp_path, terminal):
    raw = tmp_path / "speakers.raw"
    protocol = tmp_path / "tlx.toml"
    protocol.write_text('[questionnaire]\nkind = "nasa-tlx"\n')
    t = terminal(
        session(
            tmp_path, "P01", "--task-seconds", "12", "--tasks", "training,reactive",
            "--protocol", str(protocol),
        ),
        env={"SDL_AUDIODRIVER": "disk", "SDL_DISKAUDIOFILE": str(raw)},
    )
    screen = t.wait_for("Enter or s to start")
    # no --tactors: the subject gets sound, and the console says so, with the keys' speed
    assert "tactors: audio (SDL disk, 44100 Hz, 2 ch) (the default; --tactors to choose)" in screen
    assert "tap = nudge 0.05 rad, hold = 0.50 rad/s ([keyboard] speed = 0.5)" in screen
    assert "threshold: 650 (the paper's)" in screen
    t.keys("Enter")
    t.wait_for("time left")
    t.tap("Left", times=4)
    t.keys("m")
    t.wait_for("last key m: mark 1 at")  # acknowledged on screen
    t.hold("Left", 3.0)  # into the left wall: the load passes 650, the shoulder tactor sounds
    # the questionnaire: letters are echoed and refused, not dropped
    t.wait_for("1/6 Mental demand", timeout=40)
    t.type("abc")
    t.wait_for("> abc")
    t.keys("Enter")
    t.wait_for("'abc' is not a rating: type a number from 0 to 100")
    t.type("40")
    t.keys("Enter")
    t.wait_for("2/6 Physical demand")
    t.keys("Escape")
    t.wait_for("1 of 6 subscales answered: this task's index is partial")
    # before the reactive task: the threshold calibrated from this training, beside the paper's
    screen = t.wait_for("P01 · task 2: reactive")
    screen = t.wait_for("Enter or s to start")
    assert re.search(r"threshold: \d+ \(calibrated from this subject's training noise; paper 420\)",
                     screen), screen
    t.keys("q")
    screen = t.wait_for("EXIT=")
    assert "EXIT=0" in screen

    folder = only_session(tmp_path, "P01")
    record = tomllib.loads((folder / "session.toml").read_text())
    assert record["tactors"] == "audio"
    assert record["tactors_chosen"].startswith("default: ")
    assert record["tactors_live"] == ["audio (SDL disk, 44100 Hz, 2 ch)"]
    rows = (folder / "workload.csv").read_text().splitlines()
    assert rows[1].count(",1/6,yes,") == 1  # the partial index is flagged

    table = pq.read_table(folder / "01-training.parquet").to_pydict()
    x, position = np.asarray(table["stick_x"]), np.asarray(table["shoulder_position"])
    moving = runs(x != 0)
    taps, hold = moving[:4], max(moving, key=lambda r: r[1])
    # each tap: exactly tap_s (two ticks) at the keyboard speed, and a small, equal nudge
    assert [length for _, length in taps] == [2, 2, 2, 2]
    assert all(x[s] == 0.5 for s, _ in taps)
    # each nudge: from the tick before it to where the arm settled, before the next motion
    ends = [min(s + 10, nxt - 1) for (s, _), (nxt, _) in zip(taps, moving[1:5], strict=True)]
    nudges = [int(position[end] - position[s - 1]) for (s, _), end in zip(taps, ends)]
    assert all(5 <= n <= 15 for n in nudges), nudges
    assert max(nudges) - min(nudges) <= 4, nudges
    # the hold: continuous motion at about 0.5 rad/s (98 raw units/s) until the wall
    assert hold[1] >= 30, moving
    free = [k for k in range(hold[0], hold[0] + hold[1]) if not table["contact"][k]]
    speed = (position[free[-1]] - position[free[0]]) / ((free[-1] - free[0]) * 0.05)
    assert 70 <= speed <= 125, speed

    # what the subject heard: the shoulder's 220 Hz tone for as long as the tactor was on
    on = [e for e in events(folder) if e["kind"] in ("tactor_on", "tactor_off")]
    assert [e["kind"] for e in on][:2] == ["tactor_on", "tactor_off"]
    on_s = on[1]["time_s"] - on[0]["time_s"]
    stretches, pitch = sounding(raw)
    assert len(stretches) == 1, stretches
    assert abs(stretches[0][1] - on_s) <= 0.3, (stretches, on_s)
    assert abs(pitch - 220.0) < 2.0
    if shutil.which("sox"):
        start, length = stretches[0]
        stat = subprocess.run(
            ["sox", "-t", "raw", "-r", str(RATE), "-e", "signed", "-b", "16", "-c", "2",
             str(raw), "-n", "remix", "1", "trim", str(start + 0.1), str(length - 0.2), "stat"],
            capture_output=True, text=True, check=True,
        ).stderr
        assert 200 <= int(re.search(r"Rough\s+frequency:\s+(\d+)", stat).group(1)) <= 240


def test_without_a_sound_device_the_default_is_refused_with_the_options(tmp_path, terminal):
    t = terminal(session(tmp_path, "P02", "--task-seconds", "5"))  # SDL's silent dummy driver
    screen = t.wait_for("EXIT=")
    assert "EXIT=1" in screen  # one clear line before anything ran (README, "Exit codes")
    assert "give the subject tactor feedback" in screen
    assert "'dummy', which makes no sound" in screen
    assert "--tactors none" in screen and "--tactors sleeve:PORT" in screen
    assert not (tmp_path / "P02").exists()  # nothing written for a session that cannot start


def test_q_at_the_first_prompt_leaves_no_folder(tmp_path, terminal):
    (tmp_path / "S9").mkdir()  # another subject's folder is left alone
    t = terminal(session(tmp_path, "P03", "--tactors", "none"))
    t.wait_for("Enter or s to start")
    t.keys("q")
    screen = t.wait_for("EXIT=")
    assert "EXIT=0" in screen
    assert "Nothing was recorded; no session folder was kept." in screen
    assert "session folder:" not in screen
    assert sorted(p.name for p in tmp_path.iterdir()) == ["S9"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sleeve(port: int) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "sleeve-emulator", "--tcp", f"127.0.0.1:{port}",
         "--no-live"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    assert "sleeve emulator running" in proc.stdout.readline()
    return proc


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(10)


def table_lines(screen: str) -> list[str]:
    return [line for line in screen.splitlines() if line[:13].strip() in LABELS]


LABELS = {"subject", "time left", "load", "prediction", "tactors", "active joint", "input"}


def test_the_console_stays_legible_when_a_device_drops_and_the_terminal_shrinks(
    tmp_path, terminal
):
    port = free_port()
    emulator = sleeve(port)
    try:
        t = terminal(
            session(
                tmp_path, "P04", "--task-seconds", "25", "--tasks", "training,no_feedback",
                "--tactors", f"sleeve:socket://127.0.0.1:{port}",
            ),
            width=72,
        )
        t.wait_for("Enter or s to start", timeout=40)
        t.keys("Enter")
        t.wait_for("connected")
        stop(emulator)  # the sleeve's cable is pulled: a long message
        screen = t.wait_for("LOST", join=False)
        lines = screen.splitlines()
        assert all(len(line) <= 72 for line in lines)
        lost = next(line for line in lines if "LOST" in line)
        assert lost.startswith("      sleeve LOST") and lost.rstrip().endswith("…"), lost
        # every label whole: the long message is cut on its own line, it squeezes nothing
        assert {line[:12].strip() for line in table_lines(screen)} == LABELS, screen
        emulator = sleeve(port)  # plugged back
        screen = t.wait_for("ok (back)", timeout=20, join=False)
        assert {line[:12].strip() for line in table_lines(screen)} == LABELS, screen
        t.resize(56, 40)  # the experimenter narrows the window
        time.sleep(1.5)
        screen = t.screen(join=False)
        rows = [line.strip() for line in screen.splitlines()]
        # no ghost of the old table: each row once, the load's number still in view
        assert sum(row.startswith("time left ") for row in rows) == 1, screen
        assert sum(row.startswith("active joint ") for row in rows) == 1, screen
        assert re.search(r"load [█·|]+ +\d+$", screen, re.MULTILINE), screen
        assert all(len(line) <= 56 for line in screen.splitlines())
        screen = t.wait_for("task 2: no_feedback", timeout=40)
        t.keys("Enter")
        time.sleep(2.0)
        screen = t.screen()
        # the warnings shown are this task's: the sleeve dropping was in the last one
        warnings = screen[screen.index("warnings") :].splitlines()[:3]
        assert not any("sleeve" in w for w in warnings), screen
        t.keys("a")
        t.wait_for("EXIT=", timeout=30)
    finally:
        stop(emulator)
    kinds = [e["kind"] for e in events(only_session(tmp_path, "P04"))]
    assert "device_lost" in kinds and "device_back" in kinds
