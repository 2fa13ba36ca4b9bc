"""The live web view keeps up: a real-time session streams to ``--live web`` while headless
Chromium (software GL, as on a machine without a GPU) shows it, and the page's viewer is asked
what it holds (``scripts/live_lag.py``). At 20 Hz every 0.25 s it fell behind without bound
(43 -> 84 -> 127 s over a 200 s task); the decimated stream must stay within a few seconds.
Slow (about two minutes); skipped without chromium."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))

WATCH_S = 100.0
# the page itself takes tens of seconds to load and draw here; then the viewer must catch up
# and stay close: batches go out every 2 s, so a few seconds behind is the design
CAUGHT_UP_S = 8.0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_web_viewer_stays_within_seconds_of_a_live_session(tmp_path):
    if shutil.which("chromium") is None and shutil.which("chromium-browser") is None:
        pytest.skip("chromium is not installed")
    from live_lag import measure, newest_trial_lags

    subjects = tmp_path / "subjects"
    proc = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "session", "--subject", "L01", "--input",
         "sim:sim-03", "--clock", "realtime", "--non-interactive", "--subjects-dir",
         str(subjects), "--task-seconds", "200", "--tasks", "training", "--live", "web"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    said: list[str] = []
    try:
        url = None
        for line in proc.stderr:  # type: ignore[union-attr]
            said.append(line)
            found = re.search(r"live view: (http\S+)", line)
            if found:
                url = found.group(1)
                break
        assert url, "".join(said)
        threading.Thread(target=lambda: said.extend(proc.stderr), daemon=True).start()
        samples = measure(url, subjects, WATCH_S, every=5.0, log=lambda line: None)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    lags = newest_trial_lags(samples)
    assert len(lags) >= 4, samples
    tail = lags[-3:]  # the last 15 s watched
    assert max(tail) <= CAUGHT_UP_S, samples
    assert lags[-1] <= lags[0] + 1.0, samples  # never falling further behind
