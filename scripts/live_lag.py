#!/usr/bin/env python3
"""How far behind a live session the rerun web viewer is, measured in headless Chromium.

Runs ``xrm-teleop session ... --live web`` (the arguments after ``--``), opens the URL it prints
in headless Chromium (software GL, as ``cdp_screenshot.py``), and every ``--every`` seconds asks
the page's viewer what it holds: the web viewer's ``viewer_state()`` (its Viewer Control API,
a protobuf) names the recording it shows and the latest ``time_s`` it has. The session runs on
the real-time clock, so the lag is the time since that trial started (its ``task_start`` in
``events.jsonl``) minus that latest ``time_s``. Prints one line per sample and, at the end, the
largest lag seen after the page had loaded::

    python3 scripts/live_lag.py --seconds 120 -- --subject L01 --input sim:sim-03 \\
        --clock realtime --non-interactive --subjects-dir /tmp/lag --task-seconds 100

Only the standard library (and the DevTools client beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cdp_screenshot import CHROMIUM_FLAGS, DevTools, free_port, page_target  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
# the served page keeps the viewer's handle here once the app has started
STATE_JS = "window._handle ? Array.from(window._handle.viewer_state()) : null"


# ---- the viewer's state: protobuf wire format, just enough of it ----------------------------
def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def fields(data: bytes) -> list[tuple[int, int | bytes]]:
    """(field number, value) of one protobuf message: ints, or bytes for length-delimited."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
            out.append((number, value))
        elif wire == 2:
            n, i = _varint(data, i)
            out.append((number, data[i : i + n]))
            i += n
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            out.append((number, int.from_bytes(data[i : i + size], "little")))
            i += size
        else:
            raise ValueError(f"protobuf wire type {wire} not understood")
    return out


def recordings(state: bytes) -> dict[str, float]:
    """Each recording the viewer holds (its store id) -> the latest ``time_s`` in it (s).

    GetStateResponse field 3 is a recording: 1 its store id, 2 a timeline (1 the name, 3 the
    range: 2 its end, in ns for a duration timeline).
    """
    out: dict[str, float] = {}
    for number, recording in fields(state):
        if number != 3 or not isinstance(recording, bytes):
            continue
        parts = fields(recording)
        store = next((v.decode() for n, v in parts if n == 1 and isinstance(v, bytes)), "")
        for n, timeline in parts:
            if n != 2 or not isinstance(timeline, bytes):
                continue
            t = dict(fields(timeline))
            name = dict(fields(t.get(1, b""))).get(1, b"")
            if name == b"time_s" and isinstance(t.get(3), bytes):
                end = dict(fields(t[3])).get(2)
                if isinstance(end, int):
                    out[store] = end / 1e9
    return out


# ---- the measurement ----------------------------------------------------------------------
def task_starts(subjects: Path) -> dict[str, float]:
    """'<NN>-<task>' -> the wall time (epoch s) its trial started, from events.jsonl."""
    out = {}
    for events in subjects.glob("*/sessions/*/events.jsonl"):
        index = 0
        for line in events.read_text().splitlines():
            try:
                event = json.loads(line)
            except ValueError:
                continue  # a line being written
            if event.get("kind") == "task_start":
                index = event["data"].get("index", index + 1)
                stem = f"{index:02d}-{event['data']['task']}"
                out[stem] = datetime.fromisoformat(event["utc"]).timestamp()
    return out


def measure(url: str, subjects: Path, seconds: float, every: float, log=print) -> list[dict]:
    """Samples of the viewer's lag behind the running session: wall time, trial, lag (s)."""
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    if binary is None:
        raise SystemExit("chromium is not installed (apt-get install chromium)")
    port = free_port()
    profile = tempfile.mkdtemp(prefix="lag-chromium-")
    chromium = subprocess.Popen(
        [binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
         f"--remote-debugging-port={port}", "--window-size=1600,1000", "about:blank"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    samples: list[dict] = []
    try:
        tools = DevTools(page_target(port, time.monotonic() + 60), timeout_s=120)
        tools.call("Page.navigate", url=url)
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            raw = tools.evaluate(STATE_JS)
            now = time.time()
            if raw is not None:
                held = recordings(bytes(raw))
                starts = task_starts(subjects)
                for store, latest in held.items():
                    stem = store.rsplit("/", 1)[-1]
                    if stem in starts:
                        sample = {"wall_s": round(time.monotonic() - start, 1), "trial": stem,
                                  "viewer_s": round(latest, 2),
                                  "lag_s": round(now - starts[stem] - latest, 2)}
                        samples.append(sample)
                        log(json.dumps(sample))
            time.sleep(every)
    finally:
        chromium.terminate()
        try:
            chromium.wait(10)
        except subprocess.TimeoutExpired:
            chromium.kill()
            chromium.wait()
        shutil.rmtree(profile, ignore_errors=True)
    return samples


def newest_trial_lags(samples: list[dict]) -> list[float]:
    """The lag of the trial being recorded at each moment (the newest trial seen so far)."""
    out, newest = [], ""
    for s in samples:
        newest = max(newest, s["trial"])
        if s["trial"] == newest:
            out.append(s["lag_s"])
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="how long to watch")
    parser.add_argument("--every", type=float, default=5.0, help="s between samples")
    parser.add_argument("session", nargs=argparse.REMAINDER, help="-- then session arguments")
    args = parser.parse_args()
    session_args = [a for a in args.session if a != "--"]
    subjects = Path(session_args[session_args.index("--subjects-dir") + 1])
    xrm = os.environ.get("XRM_TELEOP", str(REPO / ".venv" / "bin" / "xrm-teleop"))
    proc = subprocess.Popen(
        [xrm, "session", *session_args, "--live", "web"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        url = None
        for line in proc.stderr:  # type: ignore[union-attr]
            found = re.search(r"live view: (http\S+)", line)
            if found:
                url = found.group(1)
                break
        if url is None:
            raise SystemExit("the session printed no live view URL")
        # keep reading what the session says, so it never blocks on a full pipe
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # type: ignore[union-attr]
        samples = measure(url, subjects, args.seconds, args.every)
    finally:
        proc.terminate()
        proc.wait(60)
    lags = newest_trial_lags(samples)
    print(f"largest lag {max(lags):.1f} s, last {lags[-1]:.1f} s over {len(lags)} samples"
          if lags else "no samples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
