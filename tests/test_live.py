"""The live view: trials streamed to a running rerun viewer while the .rrd is written.

The viewer here is the real ``rerun`` binary as a gRPC server (``--serve-grpc``, or the web
server ``--live web`` starts); what it received is read back by a second ``rerun`` that
connects to it and saves everything to a file (``tap``). Tests that need the binary skip
when it cannot run on this machine.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from xrm_teleop.experiment import viewer
from xrm_teleop.experiment.recording import TrialRecorder
from xrm_teleop.experiment.rerun_log import LiveTarget, RerunTrialLog
from xrm_teleop.sim.loop import make_rig, run_trial
from xrm_teleop.sim.scripted import ScriptedInput, sweep_script
from xrm_teleop.trial_file import read_trial_table

REPO = Path(__file__).resolve().parent.parent
META = {"task": "predictive", "feedback": "predictive", "thresholds": {"predictive": 900.0}}
CLI = [sys.executable, "-c", "import sys; from xrm_teleop.cli import main; sys.exit(main())"]


# ---- helpers (also used by test_view.py) ---------------------------------------------------
@functools.cache
def rerun_runs_headless() -> str:
    """'' if the rerun binary can serve gRPC here, else why not (for pytest.skip)."""
    try:
        binary = viewer.rerun_binary()
        port = viewer.free_port("127.0.0.1")
        server = viewer.ViewerProcess(
            [binary, "--bind", "127.0.0.1", "--port", str(port), "--serve-grpc"],
            ports=(port,),
        )
        with server:
            server.start(timeout_s=20)
    except Exception as exc:  # any failure means: cannot test against the real binary
        return f"the rerun binary cannot run headless here: {exc}"
    return ""


def need_rerun() -> None:
    reason = rerun_runs_headless()
    if reason:
        pytest.skip(reason)


def grpc_server() -> viewer.ViewerProcess:
    """A started ``rerun --serve-grpc`` on a free port (a viewer without a window)."""
    port = viewer.free_port("127.0.0.1")
    cmd = [viewer.rerun_binary(), "--bind", "127.0.0.1", "--port", str(port), "--serve-grpc"]
    return viewer.ViewerProcess(cmd, ports=(port,)).start()


def tap(grpc_port: int, out: Path, settle_s: float = 1.0, timeout_s: float = 60.0) -> Path:
    """Everything the server on ``grpc_port`` holds, saved to ``out`` by a connecting rerun.

    Stops the tap once the file has stopped growing for ``settle_s``.
    """
    cmd = [
        viewer.rerun_binary(),
        "--connect",
        viewer.grpc_url(grpc_port),
        "--save",
        str(out),
    ]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.Popen(
        cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + timeout_s
        size, stable_since = -1, time.monotonic()
        while time.monotonic() < deadline:  # a guard against hanging, not a timing assertion
            now_size = out.stat().st_size if out.exists() else -1
            if now_size != size:
                size, stable_since = now_size, time.monotonic()
            elif size > 0 and time.monotonic() - stable_since > settle_s:
                break
            if proc.poll() is not None:
                raise AssertionError(f"the tap exited: {proc.stderr.read().decode()[-500:]}")
            time.sleep(0.1)
    finally:
        proc.terminate()
        proc.wait(10)
    return out


def recordings(path: Path) -> dict[str, dict[str, list]]:
    """recording id -> entity path -> record batches, read with rerun's own reader."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a tapped file has no footer: read by a full scan
        reader = RrdReader(path)
        for entry in reader.recordings():
            entities: dict[str, list] = {}
            for chunk in reader.stream(store=entry):
                batch = chunk.to_record_batch()
                entity = batch.schema.metadata[b"rerun:entity_path"].decode()
                entities.setdefault(entity, []).append(batch)
            out[entry.recording_id] = entities
    return out


def ticks_of(batches: list) -> list[int]:
    """The ``tick`` index of every row of an entity's batches (static batches have none)."""
    return sorted(t for b in batches if "tick" in b.schema.names for t in b["tick"].to_pylist())


def children_of(pid: int) -> list[int]:
    """Direct child processes of ``pid`` (Linux /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        out += [int(c) for c in task.read_text().split()]
    return out


def gone(pid: int) -> bool:
    """True if ``pid`` no longer runs (exited, or a zombie nobody reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def wait_gone(pid: int, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if gone(pid):
            return True
        time.sleep(0.05)
    return False


class TickClock:
    """Wall time as a 20 Hz trial sees it, 0.05 s per row recorded, however often it is read.

    Flushes and live batches then fall on the same ticks in every run.
    """

    def __init__(self) -> None:
        self.recorder: TrialRecorder | None = None

    def __call__(self) -> float:
        return len(self.recorder) * 0.05 if self.recorder is not None else 0.0


def record_trial(stem: Path, live: LiveTarget | None, n: int = 120, on_tick=None) -> TrialRecorder:
    rig = make_rig(ScriptedInput(sweep_script(2.0)))
    clock = TickClock()
    rig.recorder = clock.recorder = TrialRecorder(
        stem, META, events=rig.events, live=live, clock=clock
    )
    rig.events.emit("task_start", "predictive starts")
    outcome = run_trial(rig, n, on_tick=on_tick)
    assert outcome.complete and outcome.ticks == n
    return rig.recorder


# ---- the recorder with a live viewer ------------------------------------------------------
@pytest.fixture(scope="module")
def server():
    need_rerun()
    with grpc_server() as proc:
        yield proc


def test_live_stream_reaches_the_viewer_while_the_file_is_written(server, tmp_path):
    port = server.ports[0]
    recorder = record_trial(tmp_path / "01-predictive", LiveTarget(viewer.grpc_url(port)))
    assert not [e for e in recorder._events.events if e.kind == "warning"]
    live = recordings(tap(port, tmp_path / "tap.rrd"))
    (rid,) = [r for r in live if r.endswith("01-predictive")]
    streamed = live[rid]
    # every 4th tick (5 Hz), the scene, the signed load and the events reached the viewer
    assert ticks_of(streamed["/arm/joints/shoulder"]) == list(range(0, 120, 4))
    assert ticks_of(streamed["/servos/load_signed"]) == list(range(0, 120, 4))
    assert any(e.startswith("/xrm/visual_geometries/") for e in streamed)
    assert "/events" in streamed and "/thresholds/predictive" in streamed
    # and the file holds the same recording, every tick of it, complete
    (file_id,) = recordings(tmp_path / "01-predictive.rrd")
    assert file_id == rid
    (kept,) = recordings(tmp_path / "01-predictive.rrd").values()
    assert ticks_of(kept["/servos/load_signed"]) == list(range(120))
    _, meta = read_trial_table(tmp_path / "01-predictive.parquet")
    assert meta["complete"] is True and meta["rows"] == 120


def test_the_live_view_gets_a_light_stream_every_two_seconds_at_5_hz(server, tmp_path):
    batches: list[list[int]] = []
    original = RerunTrialLog._send_batch

    def counting(self, rec, col, events):
        if rec is not self.rec and col is not None:  # the live stream's, not the file's
            batches.append(list(col["tick"]))
        return original(self, rec, col, events)

    target = LiveTarget(viewer.grpc_url(server.ports[0]))
    assert (target.every_s, target.keep_every) == (2.0, 4)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RerunTrialLog, "_send_batch", counting)
        record_trial(tmp_path / "t", target, n=200)
    # one batch per 2 s of 40 ticks (5, the last at the end), never one per tick; a
    # browser rendering in software keeps up with that (tests/test_live_lag.py)
    assert 5 <= len(batches) <= 7
    assert max(len(b) for b in batches) <= 10
    assert [t for b in batches for t in b] == list(range(0, 200, 4))  # each kept row once


def test_the_console_hears_when_the_live_view_falls_behind_and_catches_up():
    said: list[str] = []

    class Sender:  # what the live sender thread has measured
        lag_s, delivered = 0.0, 0

    log = RerunTrialLog.__new__(RerunTrialLog)  # only the lag bookkeeping, no viewer
    target, sender = LiveTarget("rerun+http://127.0.0.1:9/proxy"), Sender()
    log._warn, log._handed, log._lagging = said.append, [0.0, 2.0, 4.0], False
    # three batches handed over, none delivered: the oldest has been on its way 5 s, within
    # every_s (2 s) + LIVE_LAG_WARN_S (5 s)
    log._say_lag(sender, target, 5.0)
    assert said == []
    log._say_lag(sender, target, 8.0)  # 8 s: said once
    log._say_lag(sender, target, 9.0)
    assert said == [
        "live view 8 s behind: the viewer is not keeping up (the recording is complete; watch "
        "from another machine, or close the viewer)"
    ]
    Sender.delivered, Sender.lag_s = 3, 2.5  # all delivered, the last one in 2.5 s
    log._say_lag(sender, target, 10.0)
    assert said[1:] == ["live view caught up (2.5 s behind)"]


def test_the_live_sender_gets_every_column_the_rrd_shows():
    from xrm_teleop.experiment.rerun_log import _SENT_COLUMNS
    from xrm_teleop.trial_table import COLUMN_NAMES

    assert set(_SENT_COLUMNS) <= set(COLUMN_NAMES)


def test_a_live_batch_that_fails_stops_the_live_view_not_the_trial(server, tmp_path):
    original = RerunTrialLog._send_batch

    def failing(self, rec, col, events):
        if rec is not self.rec:
            raise RuntimeError("viewer said no")
        return original(self, rec, col, events)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RerunTrialLog, "_send_batch", failing)
        recorder = record_trial(tmp_path / "t", LiveTarget(viewer.grpc_url(server.ports[0])))
    warnings_ = [e.message for e in recorder._events.events if e.kind == "warning"]
    assert warnings_ == ["live view stopped: viewer said no"]
    _, meta = read_trial_table(recorder.parquet_path)
    assert meta["complete"] is True and meta["rows"] == 120
    (streams,) = recordings(recorder.rrd_path).values()
    assert ticks_of(streams["/servos/load_signed"]) == list(range(120))


def test_the_rrd_is_the_same_with_or_without_live(server, tmp_path):
    off = record_trial(tmp_path / "off" / "01-predictive", None)
    on = record_trial(
        tmp_path / "on" / "01-predictive", LiveTarget(viewer.grpc_url(server.ports[0]))
    )
    assert off._live is None  # off by default: nothing is streamed, nothing checked per tick
    cols_off, _ = read_trial_table(off.parquet_path)
    cols_on, _ = read_trial_table(on.parquet_path)
    for name, values in cols_off.items():
        nan_ok = values.dtype.kind == "f"
        assert np.array_equal(values, cols_on[name], equal_nan=nan_ok), name
    compare = subprocess.run(
        [
            viewer.rerun_binary(),
            "rrd",
            "compare",
            "--unordered",
            str(off.rrd_path),
            str(on.rrd_path),
        ],
        capture_output=True,
        text=True,
    )
    assert compare.returncode == 0, compare.stdout + compare.stderr


def test_a_viewer_that_is_not_there_costs_a_warning_not_the_trial(tmp_path):
    port = viewer.free_port("127.0.0.1")  # nothing listens here
    t0 = time.monotonic()
    recorder = record_trial(tmp_path / "t", LiveTarget(viewer.grpc_url(port)), n=60)
    assert time.monotonic() - t0 < 4.0  # no 5 s wait for a connection that cannot happen
    warnings_ = [e.message for e in recorder._events.events if e.kind == "warning"]
    assert len(warnings_) == 1 and "not answering" in warnings_[0]
    _, meta = read_trial_table(recorder.parquet_path)
    assert meta["complete"] is True and meta["rows"] == 60
    assert recorder.rrd_path.stat().st_size > 0


def test_a_viewer_that_dies_mid_trial_does_not_stop_it(tmp_path):
    need_rerun()
    proc = grpc_server()

    def kill_viewer(k, result):
        if k == 40:
            proc.stop()

    t0 = time.monotonic()
    recorder = record_trial(
        tmp_path / "t", LiveTarget(viewer.grpc_url(proc.ports[0])), on_tick=kill_viewer
    )
    assert time.monotonic() - t0 < 4.0  # closing the orphaned stream happened off-thread
    _, meta = read_trial_table(recorder.parquet_path)
    assert meta["complete"] is True and meta["rows"] == 120
    (streams,) = recordings(recorder.rrd_path).values()
    assert ticks_of(streams["/arm/joints/shoulder"]) == list(range(120))


# ---- whole commands ------------------------------------------------------------------------
def start_cli(*argv: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *argv],
        cwd=REPO,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def read_until(stream, marker: str, timeout_s: float = 60.0) -> list[str]:
    """Lines of ``stream`` up to the one containing ``marker`` (AssertionError if none)."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        lines.append(line)
        if marker in line:
            return lines
    raise AssertionError(f"{marker!r} never printed; got:\n{''.join(lines)}")


def headless_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    return {**env, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}


def session_argv(tmp_path: Path, *extra: str) -> list[str]:
    return [
        "session",
        "--subject",
        "S01",
        "--input",
        "sim:sim-03",
        "--non-interactive",
        "--subjects-dir",
        str(tmp_path / "subjects"),
        *extra,
    ]


def test_session_live_web_prints_the_url_and_stops_the_viewer_with_it(tmp_path):
    need_rerun()
    argv = session_argv(tmp_path, "--task-seconds", "1", "--live", "web")
    proc = subprocess.Popen(
        [*CLI, *argv],
        cwd=REPO,
        env=headless_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = read_until(proc.stderr, "live view: http://")
        url = lines[-1].split("live view: ", 1)[1].split()[0]
        assert url.startswith("http://localhost:") and "?url=rerun%2Bhttp" in url
        (server_pid,) = children_of(proc.pid)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "04-predictive.parquet" in out
    assert wait_gone(server_pid)  # the viewer lived exactly as long as the session


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_session_live_viewer_stops_on_signals(tmp_path, sig):
    need_rerun()
    argv = session_argv(tmp_path, "--task-seconds", "60", "--clock", "realtime", "--live", "web")
    proc = subprocess.Popen(
        [*CLI, *argv],
        cwd=REPO,
        env=headless_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        read_until(proc.stderr, "live view: http://")
        (server_pid,) = children_of(proc.pid)
        read_until(proc.stderr, "task 1: training")
        time.sleep(1.0)  # mid-trial
        proc.send_signal(sig)
        proc.wait(60)
    finally:
        proc.kill()
    assert wait_gone(server_pid), f"{signal.Signals(sig).name} left the viewer running"


@pytest.mark.slow  # two spawned worker sessions
def test_study_live_streams_the_chosen_subject(tmp_path):
    from xrm_teleop.experiment.protocol import load_protocol
    from xrm_teleop.experiment.study import find_profiles, run_study

    need_rerun()
    with grpc_server() as proc:
        url = viewer.grpc_url(proc.ports[0])
        results = run_study(
            load_protocol(None),
            find_profiles(["sim-01", "sim-02"]),
            tmp_path,
            task_seconds=4.0,  # the calibrated thresholds need 20 ticks of free motion
            workers=1,
            progress=False,
            live_subject="sim-02",
            live_url=url,
        )
        assert all(r.complete for r in results)
        streamed = recordings(tap(proc.ports[0], tmp_path / "tap.rrd"))
    subjects = {rid.split("/")[0] for rid in streamed}
    assert subjects == {"sim-02"}  # that subject's four trials, nobody else's
    assert len(streamed) == 4


def test_study_live_names_an_unknown_subject(tmp_path):
    from xrm_teleop.errors import ConfigError
    from xrm_teleop.experiment.protocol import load_protocol
    from xrm_teleop.experiment.study import find_profiles, run_study

    with pytest.raises(ConfigError, match="sim-09: not one of"):
        run_study(
            load_protocol(None),
            find_profiles(["sim-01"]),
            tmp_path,
            task_seconds=1.0,
            workers=1,
            progress=False,
            live_subject="sim-09",
            live_url="rerun+http://127.0.0.1:1/proxy",
        )


def test_live_without_rerun_is_refused(tmp_path):
    proc = subprocess.run(
        [*CLI, *session_argv(tmp_path, "--live", "--no-rerun")],
        cwd=REPO,
        env=headless_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "--live streams the rerun recording: drop --no-rerun" in proc.stderr


def test_native_live_view_without_a_display_names_the_web_option(monkeypatch):
    from xrm_teleop.errors import DeviceError

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(DeviceError, match="--live web"):
        viewer.start_viewer("native")
