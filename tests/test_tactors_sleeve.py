"""Host driver <-> emulator over real ptys and TCP (no hardware)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from xrm_teleop.devices.emulators.serve import Server
from xrm_teleop.devices.emulators.sleeve import HELLO_REPEAT_MS, SleeveEmulator
from xrm_teleop.devices.tactors import tsp
from xrm_teleop.devices.tactors.sleeve import (
    HELLO_GRACE_S,
    SleeveConfig,
    SleeveRenderer,
    _handshake,
    probe_sleeve,
)
from xrm_teleop.errors import DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.signals import Cue

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def pty_server():
    emu = SleeveEmulator(wd_ms=250)
    with Server(emu, name="sleeve-emulator") as server:
        server.open_pty()
        yield emu, server


@pytest.fixture
def pty_emulator(pty_server):
    emu, server = pty_server
    return emu, server.url


def host(url, events=None, **kw):
    return SleeveRenderer(SleeveConfig(url=url, **kw), events)


def kinds(events):
    """Event kinds other than the link status (device_status is checked with states())."""
    return [e.kind for e in events.events if e.kind != "device_status"]


def states(events):
    return [e.data["state"] for e in events.events if e.kind == "device_status"]


def test_set_frames_arrive_decoded_and_stop_on_close(pty_emulator):
    emu, path = pty_emulator
    r = host(path)
    assert r.connected  # HELLO, or STATUS to the early PING (a pty does not reset the device)
    assert emu.wait_for(lambda e: e.frames_of(tsp.CONFIG))
    assert emu.frames_of(tsp.CONFIG)[0].unpack() == (250, 0)
    r.render(Cue((1.0, 0.5, 0.0, 0.2)))
    assert emu.wait_for(lambda e: e.frames_of(tsp.SET))
    assert emu.frames_of(tsp.SET)[-1].unpack() == (255, 128, 0, 51, 0)
    assert emu.intensities == (255, 128, 0, 51)
    r.render(Cue((0.0, 0.0, 0.75, 0.0)))
    assert emu.wait_for(lambda e: e.intensities == (0, 0, 191, 0))
    n_before = len(emu.frames)
    r.close()
    assert emu.wait_for(lambda e: any(f.type == tsp.STOP for f in e.frames[n_before:]))
    assert emu.intensities == (0, 0, 0, 0)


def test_keepalive_refreshes_when_render_is_not_called(pty_emulator):
    emu, path = pty_emulator
    r = host(path)
    r.render(Cue((0.6, 0.0, 0.0, 0.0)))
    t0 = time.monotonic()
    # Wait for several watchdog periods' worth of frames without calling render again.
    assert emu.wait_for(lambda e: len(e.frames_of(tsp.SET)) >= 10, timeout_s=5.0)
    assert emu.trips == []
    assert emu.intensities[0] == 153
    assert len(emu.frames_of(tsp.PING)) >= 1
    assert r.status is not None
    assert time.monotonic() - t0 > 0.25  # sanity: the SETs were spread over > WD_MS
    r.close()


def test_watchdog_zeroes_outputs_after_host_goes_silent(pty_emulator):
    emu, path = pty_emulator
    port = serial.Serial(path, 115200, timeout=0.5)
    port.write(tsp.pack(tsp.SET, 1, 200, 200, 200, 200, 0))
    assert emu.wait_for(lambda e: e.intensities == (200,) * 4)
    assert emu.wait_for(lambda e: e.watchdog_tripped, timeout_s=3.0)
    assert emu.intensities == (0, 0, 0, 0)
    # the trip came one watchdog period after the last valid frame (emulator's own clock)
    assert emu.trips[0] - emu.frame_times[-1] >= 0.25
    port.close()


def test_crc_errors_over_the_pty_are_naked_and_dropped(pty_emulator):
    emu, path = pty_emulator
    port = serial.Serial(path, 115200, timeout=0.5)
    bad = bytearray(tsp.pack(tsp.SET, 1, 255, 255, 255, 255, 0))
    bad[-2] ^= 0x5A
    port.write(bytes(bad))
    parser = tsp.FrameParser()
    got = []
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not any(f.type == tsp.NAK for f in got):
        got += [x for x in parser.feed(port.read(64)) if isinstance(x, tsp.Frame)]
    nak = [f for f in got if f.type == tsp.NAK]
    assert nak
    assert nak[0].unpack() == (tsp.NAK_CRC,)
    assert emu.frames == []
    assert emu.intensities == (0, 0, 0, 0)
    port.close()


HOST_SCRIPT = """
import sys, time
from xrm_teleop import stops
from xrm_teleop.signals import Cue
from xrm_teleop.devices.tactors.sleeve import SleeveConfig, SleeveRenderer
r = SleeveRenderer(SleeveConfig(url=sys.argv[1]))
r.render(Cue((1.0, 0.0, 0.0, 0.0)))
with stops.installed():  # as every command does (cli.main)
    try:
        print("ready", flush=True)
        while True:
            time.sleep(0.05)
            r.render(Cue((1.0, 0.0, 0.0, 0.0)))
    except KeyboardInterrupt as stop:
        print("stopping", flush=True)
        time.sleep(2.0)  # a long cleanup: the STOP must not wait for it (nor for close)
        sys.exit(stops.signal_exit(stops.stop_signal_of(stop)))
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_stop_signal_sends_stop_at_once_through_the_registry(pty_emulator, signum):
    emu, path = pty_emulator
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", HOST_SCRIPT, path],
        stdout=subprocess.PIPE,
        env=env,
        cwd=ROOT,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        assert emu.wait_for(lambda e: e.intensities[0] == 255)
        assert not emu.frames_of(tsp.STOP)
        proc.send_signal(signum)
        assert proc.stdout.readline().strip() == "stopping"
        # the STOP is out before the cleanup ends (nothing else was sent after it)
        assert emu.wait_for(lambda e: e.frames_of(tsp.STOP), timeout_s=1.0)
        assert emu.intensities == (0, 0, 0, 0) and proc.poll() is None
        assert proc.wait(timeout=10) == 128 + signum
    finally:
        if proc.poll() is None:
            proc.kill()
    first_stop = next(i for i, f in enumerate(emu.frames) if f.type == tsp.STOP)
    later_sets = [f for f in emu.frames[first_stop:] if f.type == tsp.SET]
    assert all(not any(f.payload[:4]) for f in later_sets)  # nothing turned a tactor back on
    assert emu.intensities == (0, 0, 0, 0)


def test_the_sleeve_registers_its_stop_only_while_open(pty_emulator):
    from xrm_teleop import stops

    emu, path = pty_emulator
    r = SleeveRenderer(SleeveConfig(url=path))
    assert f"sleeve {path}: STOP" in stops.actions()
    r.render(Cue((1.0, 1.0, 0.0, 0.0)))
    assert emu.wait_for(lambda e: e.intensities[:2] == (255, 255))
    assert stops.run_actions() == []  # what a stop signal runs
    assert emu.wait_for(lambda e: e.frames_of(tsp.STOP))
    r.close()
    assert f"sleeve {path}: STOP" not in stops.actions()


def test_device_lost_and_back_over_tcp():
    emu = SleeveEmulator()
    server = Server(emu)
    host_port = server.listen_tcp()
    events = EventLog()
    r = host(server.url, events, reconnect_interval_s=0.1, lost_after_s=0.5)
    r.render(Cue((0.5, 0.0, 0.0, 0.0)))
    assert emu.wait_for(lambda e: e.intensities[0] == 128)
    server.close()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not any(e.kind == "device_lost" for e in events.events):
        r.render(Cue((0.5, 0.0, 0.0, 0.0)))  # the trial goes on: render never raises
        time.sleep(0.02)
    assert kinds(events) == ["device_lost"]
    assert not r.connected
    assert not r.delivering
    for _ in range(5):
        r.render(Cue((0.7, 0.0, 0.0, 0.0)))  # while lost: no error, no duplicate warnings
    assert kinds(events) == ["device_lost"]
    assert states(events) == ["waiting for HELLO", "connected", "lost"]
    emu2 = SleeveEmulator()
    server2 = Server(emu2)
    server2.listen_tcp(*host_port)
    try:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(
            e.kind == "device_back" for e in events.events
        ):
            time.sleep(0.02)
        assert kinds(events) == ["device_lost", "device_back"]
        assert states(events) == ["waiting for HELLO", "connected", "lost", "back"]
        assert r.delivering
        # the reconnect restores the latest cue
        assert emu2.wait_for(lambda e: e.intensities[0] == tsp.intensity_to_u8(0.7))
    finally:
        r.close()
        server2.close()


def test_device_lost_when_it_stops_answering(pty_server):
    _, server = pty_server
    events = EventLog()
    r = host(server.url, events, lost_after_s=0.4, reconnect_interval_s=0.2)
    server.close()  # the pty goes away: writes fail or nothing answers
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not kinds(events):
        r.render(Cue((0.3, 0.0, 0.0, 0.0)))
        time.sleep(0.02)
    assert kinds(events) == ["device_lost"]
    lost = next(e for e in events.events if e.kind == "device_lost")
    assert lost.data["device"] == "sleeve"
    assert states(events)[-1] == "lost"
    r.close()


def test_probe_sleeve(pty_emulator):
    emu, path = pty_emulator
    info = probe_sleeve(path, timeout_s=1.0)
    assert info is not None
    assert info["url"] == path
    assert info.get("proto") == 1 or "duty" in info
    assert probe_sleeve("/dev/does-not-exist-xrm", timeout_s=0.2) is None
    assert probe_sleeve("loop://", timeout_s=0.3) is None  # our own PINGs are not an answer


def test_open_without_device_is_a_clear_device_error():
    with pytest.raises(DeviceError, match="HELLO"):
        host("loop://", hello_timeout_s=0.3)
    with pytest.raises(DeviceError, match="cannot open"):
        host("/dev/does-not-exist-xrm")


class SilentPort:
    """Says HELLO once, then never answers (a hung device)."""

    name = "silent"

    def __init__(self):
        self.chunks = [tsp.pack(tsp.HELLO, 0, 1, 4, 0x0100, 250)]
        self.written = bytearray()
        self.closed = False

    def read(self, n):
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data):
        self.written += data

    def close(self):
        self.closed = True


def test_device_lost_when_pings_go_unanswered():
    t = [0.0]
    port, events = SilentPort(), EventLog()
    cfg = SleeveConfig(
        url="/dev/does-not-exist-xrm", lost_after_s=1.0
    )
    r = SleeveRenderer(cfg, events, port=port, background=False, clock=lambda: t[0])
    while t[0] < 0.9:
        t[0] += 0.05
        r.render(Cue((1.0, 0.0, 0.0, 0.0)))
        r.poll()
    assert r.connected
    assert kinds(events) == []
    # a hung device answers nothing at all: that is a loss (below), not NAKs or failing
    assert states(events) == ["waiting for HELLO", "connected"]
    pings = tsp.FrameParser().feed(bytes(port.written))
    assert sum(f.type == tsp.PING for f in pings) >= 3
    t[0] = 1.05
    r.poll()
    assert not r.connected
    assert port.closed
    assert kinds(events) == ["device_lost"]
    for _ in range(3):  # retries (the port path does not exist) stay quiet and never raise
        t[0] += 1.0
        r.poll()
        r.render(Cue((1.0, 0.0, 0.0, 0.0)))
    assert kinds(events) == ["device_lost"]
    assert states(events) == ["waiting for HELLO", "connected", "lost"]
    r.close()


EMULATOR_CLI = """
import argparse
import sys
from xrm_teleop.cli import sleeve_emulator as emulator
p = argparse.ArgumentParser()
emulator.add_arguments(p)
args = p.parse_args(["--tcp", "127.0.0.1:0", "--no-live", "--wd-ms", "300", *sys.argv[1:]])
raise SystemExit(emulator.run(args))
"""


def test_sleeve_emulator_cli_corrupt_every_makes_the_host_fail():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", EMULATOR_CLI, "--corrupt-every", "1"],
        stdout=subprocess.PIPE,
        env=env,
        cwd=ROOT,
        text=True,
    )
    try:
        url = proc.stdout.readline().split("sleeve:")[1].split()[0]
        events = EventLog()
        r = host(url, events)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and r.delivering:
            r.render(Cue((1.0, 0.0, 0.0, 0.0)))
            time.sleep(0.05)
        assert not r.delivering
        assert "device_error" in kinds(events)
        r.close()
        line = proc.stdout.readline()
        assert "corrupting 1 in 1" in line
    finally:
        proc.kill()
        proc.wait(timeout=10)


def test_sleeve_emulator_cli_serves_tcp():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", EMULATOR_CLI], stdout=subprocess.PIPE, env=env, cwd=ROOT, text=True
    )
    try:
        first = proc.stdout.readline()
        url = first.split("sleeve:")[1].split()[0]
        assert url.startswith("socket://127.0.0.1:")
        # pyserial's open() may flush the HELLO sent on connect; the emulator then says HELLO
        # right after the STATUS answering the probe's PING, so the fields are always there.
        info = probe_sleeve(url, timeout_s=2.0)
        assert info is not None
        assert info["wd_ms"] == 300  # --wd-ms
        assert info["proto"] == 1
        r = host(url)
        r.render(Cue((0.0, 1.0, 0.0, 0.0)))
        line = ""
        while "elbow 255" not in line:
            line = proc.stdout.readline()
            assert line, "emulator exited"
        r.close()  # STOP, then the host disconnects
        while "stopped by host" not in line:
            line = proc.stdout.readline()
            assert line, "emulator exited"
            assert "WATCHDOG" not in line
        # The watchdog flag comes up WD_MS (300 ms) after the STOP; the display must not turn
        # it into a trip. Wait until the line says the flag is up, so this checks something
        # however slow the machine.
        while "watchdog flag up" not in line:
            line = proc.stdout.readline()
            assert line, "emulator exited"
            assert "WATCHDOG TRIPPED" not in line
        assert "stopped by host" in line
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0
        assert "WATCHDOG TRIPPED" not in rest
    finally:
        if proc.poll() is None:
            proc.kill()


# ---- the handshake when pyserial's open() flushed the boot HELLO (deterministic) -------------
class FakeClock:
    """Advances 5 ms per reading, so a handshake loop runs in simulated time."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 0.005
        return self.t


class EmulatorPort:
    """A pyserial-like port onto an in-process SleeveEmulator. The HELLO the device sent when
    it booted is not delivered: that is what ``reset_input_buffer()`` in pyserial's open()
    can do to it."""

    name = "emulated"

    def __init__(self, emu, chunk=256):
        self.emu = emu
        self.rx = bytearray()
        self.chunk = chunk  # bytes per read: a slow link delivers a frame at a time
        self.closed = False

    def read(self, n):
        self.rx += self.emu.tick()
        n = min(n, self.chunk)
        out, self.rx[:] = bytes(self.rx[:n]), self.rx[n:]
        return out

    def write(self, data):
        self.rx += self.emu.feed(data)

    def flush(self):
        pass

    def close(self):
        self.closed = True


class LegacyEmulator(SleeveEmulator):
    """Older firmware: HELLO only at boot and until the first valid frame; a PING is answered
    with STATUS only; no HELLO after a STOP or a watchdog trip."""

    def _start_announcing(self, now):
        pass

    def feed(self, data, now_s=None):
        out = super().feed(data, now_s)
        self._announce = False
        return b"".join(
            tsp.pack(f.type, f.seq, *f.unpack())
            for f in tsp.FrameParser().feed(out)
            if isinstance(f, tsp.Frame) and f.type != tsp.HELLO
        )


def test_handshake_gets_hello_with_the_first_status_when_the_boot_hello_was_flushed():
    clock = FakeClock()
    emu = SleeveEmulator(wd_ms=300, clock=clock)
    port = EmulatorPort(emu)
    hello, seen = _handshake(port, tsp.FrameParser(), timeout_s=3.0, clock=clock)
    assert hello == {"proto": 1, "channels": 4, "firmware": 0x0100, "wd_ms": 300}
    assert [f.type for f in seen] == [tsp.STATUS, tsp.HELLO]  # the answer to the PING
    assert clock.t < HELLO_REPEAT_MS / 1000.0  # it did not wait for the repeat timer


def test_handshake_waits_for_a_repeated_hello_after_a_status():
    class TimerOnly(SleeveEmulator):  # repeats HELLO, but never right after a STATUS
        def feed(self, data, now_s=None):
            out = tsp.FrameParser().feed(super().feed(data, now_s))
            return b"".join(
                tsp.pack(f.type, f.seq, *f.unpack()) for f in out if f.type != tsp.HELLO
            )

    clock = FakeClock()
    hello, seen = _handshake(
        EmulatorPort(TimerOnly(clock=clock)), tsp.FrameParser(), 3.0, clock=clock
    )
    assert hello is not None
    assert hello["wd_ms"] == 250
    assert seen[0].type == tsp.STATUS
    assert clock.t < 0.2 + HELLO_GRACE_S

    # a device that never says HELLO after the STATUS: no error, no hello, after the grace
    clock = FakeClock()
    hello, seen = _handshake(
        EmulatorPort(LegacyEmulator(clock=clock)), tsp.FrameParser(), 3.0, clock=clock
    )
    assert hello is None
    assert seen
    assert all(f.type == tsp.STATUS for f in seen)
    assert 0.2 + HELLO_GRACE_S <= clock.t < 3.0


def test_probe_always_reports_the_hello_fields(monkeypatch):
    emu = SleeveEmulator(wd_ms=300)
    monkeypatch.setattr(serial, "serial_for_url", lambda *a, **k: EmulatorPort(emu))
    info = probe_sleeve("socket://flushed", timeout_s=1.0)
    assert info["wd_ms"] == 300
    assert info["proto"] == 1
    assert info["channels"] == 4
    assert info["duty"] == (0, 0, 0, 0)
    assert info["flags"] == 0
    # older firmware: found, the HELLO fields are there but unknown
    monkeypatch.setattr(serial, "serial_for_url", lambda *a, **k: EmulatorPort(LegacyEmulator()))
    info = probe_sleeve("socket://legacy", timeout_s=1.0)
    assert info is not None
    assert info["wd_ms"] is None
    assert info["duty"] == (0, 0, 0, 0)


def test_probe_raises_permission_error_instead_of_swallowing_it(monkeypatch):
    import errno

    def denied(url, **kw):  # what pyserial raises for EACCES (SerialException keeps errno)
        raise serial.SerialException(errno.EACCES, f"could not open port {url}: Permission denied")

    monkeypatch.setattr(serial, "serial_for_url", denied)
    with pytest.raises(PermissionError):
        probe_sleeve("/dev/ttyACM9", timeout_s=0.2)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may open anything")
def test_probe_of_an_unreadable_port_is_a_permission_error(tmp_path):
    path = tmp_path / "ttyLOCKED"
    path.write_bytes(b"")
    path.chmod(0)
    with pytest.raises(PermissionError):
        probe_sleeve(str(path), timeout_s=0.2)


def test_renderer_tells_a_device_reset_from_hellos_it_caused():
    t = [0.0]
    clock = lambda: t[0]  # noqa: E731
    emu = SleeveEmulator(clock=clock)
    port, events = EmulatorPort(emu, chunk=12), EventLog()  # 12 bytes = one HELLO
    # Two HELLOs queued before we said anything (boot + a repeat): the handshake takes the
    # first; the second reaches poll() before the ACK of our CONFIG, so it is not a reset.
    port.rx += tsp.pack(tsp.HELLO, 0, 1, 4, 0x0100, 250) * 2
    cfg = SleeveConfig(url="emulated")
    r = SleeveRenderer(cfg, events, port=port, background=False, clock=clock)
    assert emu.frames_of(tsp.CONFIG)
    assert r.hello["wd_ms"] == 250
    r.render(Cue((0.5, 0.0, 0.0, 0.0)))
    for _ in range(3):
        t[0] += 0.05
        r.poll()
    assert kinds(events) == []
    assert emu.intensities[0] == 128
    # the device resets (brown-out): it says HELLO, the host reconfigures and restores
    port.rx += emu.reset(t[0])
    t[0] += 0.05
    r.poll()
    assert kinds(events) == ["warning"]
    assert "announced itself" in next(e for e in events.events if e.kind == "warning").message
    assert len(emu.frames_of(tsp.CONFIG)) == 2
    assert emu.intensities[0] == 128
    # our own STOP (e.g. from a signal handler) makes the device announce itself: not a reset
    hellos = sum(f.type == tsp.HELLO for f in emu.sent)
    port.chunk = 256
    r._send_stop()
    for _ in range(3):
        t[0] += 0.05
        r.poll()
    assert sum(f.type == tsp.HELLO for f in emu.sent) > hellos  # it did say HELLO
    assert kinds(events) == ["warning"]  # and we did not call it a reset
    r.close()


def test_handshake_over_tcp_after_the_connect_hello_was_flushed():
    # The reviewer's race, made certain: the HELLO a new TCP connection gets is in our input
    # buffer, then reset_input_buffer() (what pyserial's open() calls) throws it away.
    emu = SleeveEmulator(wd_ms=300)
    with Server(emu) as server:
        server.listen_tcp()
        port = serial.serial_for_url(server.url, timeout=0)
        try:
            assert emu.wait_for(lambda e: e.resets == 2)  # accepted: the connect HELLO is out
            deadline = time.monotonic() + 2.0
            while not port.in_waiting and time.monotonic() < deadline:
                time.sleep(0.002)
            assert port.in_waiting
            port.reset_input_buffer()
            hello, _ = _handshake(port, tsp.FrameParser(), timeout_s=2.0)
        finally:
            port.close()
    assert hello is not None
    assert hello["wd_ms"] == 300


# ---- link status: device_status, NAKs, failing (deterministic, in-process) ------------------


class Bench:
    """A renderer on an in-process emulator, both on one fake clock advanced by ``run``."""

    def __init__(self, **cfg):
        self.t = [0.0]
        clock = lambda: self.t[0]  # noqa: E731
        self.emu = SleeveEmulator(clock=clock)
        self.port = EmulatorPort(self.emu)
        # the boot HELLO reaches the host (the handshake's clock stands still until it does)
        self.port.rx += tsp.pack(tsp.HELLO, 0, 1, 4, 0x0100, 250)
        self.events = EventLog()
        self.stamps: list[tuple[str, float]] = []  # (kind, fake time) of every event
        self.events.subscribe(lambda e: self.stamps.append((e.kind, self.t[0])))
        config = SleeveConfig(url="emulated", **cfg)
        self.r = SleeveRenderer(config, self.events, port=self.port, background=False, clock=clock)

    def run(self, seconds, cue=None, step=0.005):
        """The loop's render every 50 ms and the reader's poll every 5 ms, for ``seconds``."""
        cue = cue or Cue((0.5, 0.0, 0.0, 0.0))
        end = self.t[0] + seconds
        while self.t[0] < end - 1e-9:
            self.t[0] += step
            if round(self.t[0] / step) % 10 == 0:
                self.r.render(cue)
            self.r.poll()

    def of(self, kind):
        return [e for e in self.events.events if e.kind == kind]


def test_status_events_come_on_changes_only_with_their_fields():
    b = Bench()
    b.run(2.0)
    assert states(b.events) == ["waiting for HELLO", "connected"]  # not one per tick
    connected = b.of("device_status")[1]
    assert connected.data == {
        "device": "sleeve",
        "state": "connected",
        "url": "emulated",
        "naks": 0,
        "nak_total": 0,
        "firmware": 0x0100,
        "wd_ms": 250,
    }
    assert "firmware 1.0" in connected.message
    assert b.r.delivering
    assert b.emu.intensities[0] == 128
    b.r.close()


def test_the_status_words_are_made_only_when_the_state_changes(monkeypatch):
    b = Bench()
    made = []
    words = b.r._status_words
    monkeypatch.setattr(b.r, "_status_words", lambda *a: made.append(a[0]) or words(*a))
    b.run(2.0)  # 400 reader rounds, the state unchanged
    assert made == []
    b.emu.corrupt(every=4)
    b.run(1.0)
    assert made and len(made) == len(states(b.events)) - 2  # one per change, no more
    b.r.close()


def test_a_few_naks_are_a_status_not_a_failure():
    b = Bench()
    b.run(0.5)
    b.emu.corrupt(every=4)  # one frame in four arrives corrupted
    b.run(2.0)
    assert b.r.nak_count >= 5
    assert "NAKs" in states(b.events)
    assert "failing" not in states(b.events)
    assert kinds(b.events) == []  # no device_error, no warning: the cues get through
    assert b.r.delivering
    nak_status = next(e for e in b.of("device_status") if e.data["state"] == "NAKs")
    assert nak_status.data["naks"] >= 1
    assert "check the USB cable" in nak_status.message
    b.emu.corrupt(0)
    b.run(1.5)
    assert states(b.events)[-1] == "connected"  # a window with no NAK: clean again
    b.r.close()


def test_a_sleeve_that_naks_every_frame_is_a_failed_device_until_good_replies_return():
    b = Bench()
    b.run(0.5)
    assert b.emu.intensities[0] == 128
    b.emu.corrupt(every=1)
    t_bad = b.t[0]
    b.run(3.0, cue=Cue((1.0, 0.0, 0.0, 0.0)))
    assert b.emu.intensities[0] == 0  # the cue really did not arrive (its watchdog tripped)
    (error,) = b.of("device_error")  # once per episode, however long it lasts
    assert error.data == {
        "device": "sleeve",
        "url": "emulated",
        "reason": "naks",
        "naks": error.data["naks"],
        "sent": error.data["sent"],
        "window_s": 1.0,
    }
    assert error.data["naks"] >= 0.8 * error.data["sent"] >= 5
    assert "cues are not being delivered" in error.message
    # declared when 80 % of the last second's frames were NAKed, not at the first NAK
    error_s = next(t for kind, t in b.stamps if kind == "device_error")
    assert 0.6 <= error_s - t_bad <= 1.0
    assert not b.r.delivering
    assert b.r.state == "failing"
    assert states(b.events)[-1] == "failing"
    assert "warning" not in kinds(b.events)  # its HELLOs while failing are not warned again
    b.emu.corrupt(0)
    t_good = b.t[0]
    b.run(1.5)
    (back,) = b.of("device_back")
    assert back.data["reason"] == "naks"
    # over when fewer than 40 % of the last second's frames were NAKed: ~0.6 s after the fix
    back_s = next(t for kind, t in b.stamps if kind == "device_back")
    assert 0.4 <= back_s - t_good <= 0.8
    assert back.data["failed_s"] == pytest.approx(back_s - error_s, abs=0.01)
    assert b.r.delivering
    assert b.emu.intensities[0] == 128  # the latest cue is restored
    b.run(1.5)
    assert states(b.events)[-1] == "connected"
    # the NAKs first; the device's watchdog trips as nothing valid reaches it; then failing;
    # after it, the NAKs still in the window; then a clean window
    assert states(b.events) == [
        "waiting for HELLO",
        "connected",
        "NAKs",
        "watchdog tripped",
        "failing",
        "NAKs",
        "connected",
    ]
    assert kinds(b.events).count("device_error") == 1
    b.r.close()


def test_watchdog_trip_is_a_status_that_clears_with_the_next_status():
    b = Bench()
    b.run(0.5)
    b.t[0] += 0.6  # the whole host stalls for longer than WD_MS (250 ms)
    b.run(1.0)
    # the HELLO after the trip says so; the next STATUS (its flag cleared by our SET) ends it
    assert states(b.events) == ["waiting for HELLO", "connected", "watchdog tripped", "connected"]
    assert kinds(b.events) == ["warning"]  # the HELLO mid-trial, as before
    assert b.emu.intensities[0] == 128
    b.r.close()


def test_failing_over_the_pty_with_the_emulators_fault_hook(pty_server):
    emu, server = pty_server
    events = EventLog()
    r = host(server.url, events)
    try:
        r.render(Cue((0.8, 0.0, 0.0, 0.0)))
        assert emu.wait_for(lambda e: e.intensities[0] == 204)
        emu.corrupt(every=1)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and r.delivering:
            r.render(Cue((0.8, 0.0, 0.0, 0.0)))
            time.sleep(0.05)
        assert not r.delivering
        assert kinds(events).count("device_error") == 1
        emu.corrupt(0)
        assert emu.wait_for(lambda e: e.intensities[0] == 204, timeout_s=3.0)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not r.delivering:
            time.sleep(0.02)
        assert r.delivering
        assert "device_back" in kinds(events)
    finally:
        r.close()
