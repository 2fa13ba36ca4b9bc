"""`xrm-teleop view`: which recordings it opens, how it starts the viewer, how it stops it.

The process tests run the real rerun binary (skipped where it cannot run headless): the
viewer and its servers must live exactly as long as ``view``, whatever stops it.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from test_live import (
    CLI,
    REPO,
    children_of,
    headless_env,
    need_rerun,
    read_until,
    record_trial,
    recordings,
    tap,
    ticks_of,
    wait_gone,
)

from xrm_teleop.cli import view
from xrm_teleop.errors import DataError, DeviceError
from xrm_teleop.experiment import viewer


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    return parser.parse_args(argv)


def make_subject(root: Path) -> tuple[Path, list[Path]]:
    """subjects/S01/sessions/<ts>/NN-task.{parquet,rrd}, two sessions."""
    files = []
    for session in ("20240101T100000Z", "20240102T100000Z"):
        folder = root / "S01" / "sessions" / session
        folder.mkdir(parents=True)
        for stem in ("01-training", "02-predictive"):
            (folder / f"{stem}.parquet").write_bytes(b"")
            (folder / f"{stem}.rrd").write_bytes(b"")
            files.append(folder / f"{stem}.rrd")
    (root / "S01" / "sessions" / "20240102T100000Z" / "03-none.parquet").write_bytes(b"")
    return root / "S01", files


def test_print_lists_a_session_folders_recordings(tmp_path, capsys):
    subject, files = make_subject(tmp_path)
    session = files[0].parent
    assert view.run(parse(str(session), "--print")) == 0
    out = capsys.readouterr()
    assert out.out.splitlines() == [
        str(session / "01-training.rrd"),
        str(session / "02-predictive.rrd"),
    ]
    assert "--bind 127.0.0.1" in out.err


def test_subject_folder_opens_every_session(tmp_path, capsys):
    subject, files = make_subject(tmp_path)
    view.run(parse(str(subject), "--print"))
    assert capsys.readouterr().out.splitlines() == [str(f) for f in sorted(files)]


def test_a_trial_table_opens_the_recording_beside_it(tmp_path):
    _, files = make_subject(tmp_path)
    assert viewer.find_recordings(files[0].with_suffix(".parquet")) == [files[0]]
    lonely = files[-1].parent / "03-none.parquet"
    with pytest.raises(DataError, match="rerun off"):
        viewer.find_recordings(lonely)


def test_nothing_to_open_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="no .rrd recordings"):
        viewer.find_recordings(tmp_path)
    with pytest.raises(DataError, match="no such file"):
        viewer.find_recordings(tmp_path / "missing")


class FakeViewer:
    """Stands in for ViewerProcess: records the command, 'runs' until told to stop."""

    started: list[FakeViewer] = []

    def __init__(self, cmd, bind="127.0.0.1", ports=()) -> None:
        self.cmd, self.bind, self.ports = cmd, bind, ports
        self.stopped = False

    def start(self, timeout_s: float = 30.0):
        FakeViewer.started.append(self)
        return self

    def wait(self) -> int:
        return 0

    def log_tail(self) -> str:
        return ""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.stopped = True


def test_forwarder_and_live_viewer_command_lines(tmp_path, monkeypatch):
    import io

    files = [tmp_path / "a.rrd", tmp_path / "b.rrd"]
    assert viewer.forward_command(files, "127.0.0.1", 9876, "rerun") == [
        *("rerun", "--bind", "127.0.0.1", "--port", "9876"),
        *(str(f) for f in files),
    ]
    monkeypatch.setattr(viewer, "rerun_binary", lambda: "/opt/rerun")
    monkeypatch.setattr(viewer, "has_display", lambda: True)
    monkeypatch.setattr(viewer, "ViewerProcess", FakeViewer)
    FakeViewer.started = []
    live, where = viewer.start_viewer("native", out=io.StringIO())
    assert where == "the rerun viewer window"
    assert live.cmd == [
        *("/opt/rerun", "--bind", "127.0.0.1", "--port", str(live.ports[0])),
        "--expect-data-soon",
    ]


@pytest.fixture
def fake_viewer(monkeypatch):
    FakeViewer.started = []
    forwarded = []
    monkeypatch.setattr(view, "ViewerProcess", FakeViewer)
    monkeypatch.setattr(view, "run_forwarder", lambda *a: forwarded.append(a))
    monkeypatch.setattr(view, "rerun_binary", lambda: "/opt/rerun/rerun")
    return FakeViewer.started, forwarded


def test_no_display_points_to_web(tmp_path, monkeypatch, fake_viewer):
    _, files = make_subject(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(DeviceError, match="--web"):
        view.run(parse(str(files[0])))
    assert fake_viewer[0] == []


@pytest.mark.parametrize("web", [False, True])
def test_viewer_servers_bind_to_localhost(tmp_path, monkeypatch, fake_viewer, web):
    _, files = make_subject(tmp_path)
    monkeypatch.setenv("DISPLAY", ":99")
    grpc, page = viewer.free_port("127.0.0.1"), viewer.free_port("127.0.0.1")
    argv = [str(files[0].parent), "--grpc-port", str(grpc)]
    assert view.run(parse(*argv, *(["--web", "--web-port", str(page)] if web else []))) == 0
    (started,), forwarded = fake_viewer
    cmd = started.cmd
    assert cmd[0] == "/opt/rerun/rerun"
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--port") + 1] == str(grpc)
    assert started.stopped
    if web:
        # the web server starts empty (idle) and the files are streamed into it
        assert "--serve-web" in cmd and cmd[cmd.index("--web-viewer-port") + 1] == str(page)
        assert not any(a.endswith(".rrd") for a in cmd)
        assert started.ports == (grpc, page)
        ((sent, bind, port, _),) = forwarded
        assert sent == files[:2] and bind == "127.0.0.1" and port == grpc
    else:
        assert cmd[-2:] == [str(files[0]), str(files[1])] and forwarded == []
        assert started.ports == (grpc,)


def test_rerun_binary_is_the_executable_not_the_python_wrapper():
    # the console-script wrapper does not pass SIGTERM on: killing it orphaned the viewer
    path = Path(viewer.rerun_binary())
    with open(path, "rb") as f:
        assert f.read(2) != b"#!"


def listener(port: int = 0) -> socket.socket:
    s = socket.socket()
    s.bind(("127.0.0.1", port))
    s.listen()
    return s


def test_a_taken_default_port_is_replaced_by_a_free_one(monkeypatch, capsys):
    with listener() as grpc_holder, listener() as web_holder:
        taken_grpc = grpc_holder.getsockname()[1]
        taken_web = web_holder.getsockname()[1]
        monkeypatch.setattr(viewer, "DEFAULT_GRPC_PORT", taken_grpc)
        monkeypatch.setattr(viewer, "DEFAULT_WEB_PORT", taken_web)
        grpc, page = viewer.pick_ports("127.0.0.1", None, None, web=True)
    assert grpc != taken_grpc and page != taken_web and grpc != page
    err = capsys.readouterr().err
    assert f"port {taken_grpc} is in use; the viewer's gRPC server uses {grpc}" in err
    assert f"port {taken_web} is in use; the web viewer uses {page}" in err


def test_a_taken_port_given_explicitly_is_an_error():
    with listener() as holder:
        port = holder.getsockname()[1]
        with pytest.raises(DeviceError, match=f"web viewer port {port} on 127.0.0.1 is already"):
            viewer.pick_ports("127.0.0.1", None, port, web=True)
    assert viewer.port_is_free("127.0.0.1", port)


def test_listens_on_tells_our_child_from_another_process():
    with listener() as ours:
        port = ours.getsockname()[1]
        assert viewer.listens_on(os.getpid(), "127.0.0.1", port)
        other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
        try:
            assert not viewer.listens_on(other.pid, "127.0.0.1", port)
        finally:
            other.kill()
            other.wait()


def test_web_needs_a_bind_reachable_over_loopback(tmp_path, monkeypatch, fake_viewer):
    _, files = make_subject(tmp_path)
    with pytest.raises(DeviceError, match="--bind 0.0.0.0"):
        view.run(parse(str(files[0]), "--web", "--bind", "192.0.2.7"))
    assert fake_viewer[0] == []


# ---- the real viewer, in child processes -----------------------------------------------------
@pytest.fixture(scope="module")
def trial_rrd(tmp_path_factory) -> Path:
    need_rerun()
    folder = tmp_path_factory.mktemp("S01") / "sessions" / "20240101T100000Z"
    folder.mkdir(parents=True)
    return record_trial(folder / "04-predictive", None, n=60).rrd_path


def start_view(rrd: Path, *extra: str) -> tuple[subprocess.Popen, int, int, str]:
    """``xrm-teleop view RRD --web`` on free ports, once its URL is printed."""
    grpc, page = viewer.free_port("127.0.0.1"), viewer.free_port("127.0.0.1")
    argv = ["view", str(rrd), "--web", "--grpc-port", str(grpc), "--web-port", str(page)]
    proc = subprocess.Popen(
        [*CLI, *argv, *extra],
        cwd=REPO,
        env=headless_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = read_until(proc.stderr, "web viewer: http://")[-1].split("web viewer: ")[1].strip()
    except BaseException:
        proc.kill()
        raise
    return proc, grpc, page, url


def test_view_web_serves_the_recording_on_localhost(trial_rrd, tmp_path):
    proc, grpc, page, url = start_view(trial_rrd)
    try:
        assert url == viewer.web_url("127.0.0.1", page, grpc)
        with urllib.request.urlopen(f"http://127.0.0.1:{page}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
        served = recordings(tap(grpc, tmp_path / "tap.rrd"))
        (rid,) = served
        assert rid.endswith("04-predictive")
        assert ticks_of(served[rid]["/arm/joints/shoulder"]) == list(range(60))
        (server,) = children_of(proc.pid)
        # below the loop's priority, so that a busy viewer cannot make ticks late
        assert int(Path(f"/proc/{server}/stat").read_text().rsplit(")", 1)[1].split()[16]) == (
            os.nice(0) + viewer.VIEWER_NICE
        )
        # only this machine: nothing answers on the machine's other addresses
        assert viewer.listens_on(server, "127.0.0.1", grpc)
        assert _bound_addresses(grpc) == {"127.0.0.1"}
        assert _bound_addresses(page) == {"127.0.0.1"}
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)


def _bound_addresses(port: int) -> set[str]:
    """The local addresses TCP listeners on ``port`` are bound to (IPv4, /proc/net/tcp)."""
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        addr, hexport = fields[1].split(":")
        if fields[3] == "0A" and int(hexport, 16) == port:
            out.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGKILL])
def test_view_web_stops_its_server_whatever_stops_it(trial_rrd, sig):
    proc, grpc, page, _ = start_view(trial_rrd)
    try:
        (server,) = children_of(proc.pid)
        proc.send_signal(sig)  # SIGINT is what Ctrl-C sends
        proc.wait(30)
    finally:
        proc.kill()
    assert wait_gone(server), f"{signal.Signals(sig).name} orphaned the rerun server"
    if sig != signal.SIGKILL:
        assert proc.returncode == 0
    # the ports are free again: the next `view` gets them, not a stale server
    deadline = time.monotonic() + 10
    while not (viewer.port_is_free("127.0.0.1", grpc) and viewer.port_is_free("127.0.0.1", page)):
        assert time.monotonic() < deadline, "ports still taken"
        time.sleep(0.1)


def test_a_second_view_on_taken_ports_says_so(trial_rrd):
    first, grpc, page, _ = start_view(trial_rrd)
    try:
        argv = ["view", str(trial_rrd), "--web", "--grpc-port", str(grpc), "--web-port", "0"]
        second = subprocess.run(
            [*CLI, *argv],
            cwd=REPO,
            env=headless_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode == 1
        assert f"viewer gRPC port {grpc} on 127.0.0.1 is already in use" in second.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(30)
