"""The Dynamixel bus: one READ's round trip, and one tick's exchange with and without the
emulator's timing model, against the 50 ms control period.

Everything runs against ``xrm-teleop bus-emulator`` in its own process on a pty, as a user runs
it. READ round trip: dynamixel-sdk's ``read2ByteTxRx`` of Present Position, back to back. A
tick's exchange: ``DynamixelXRM`` (the project's real-arm stage) at 20 Hz in real time with a
scripted wall-to-wall sweep; the figure is ``DynamixelXRM.exchange_s``: the sync write of Goal
Position + Moving Speed and the four READs of one tick. Without the timing model a pty has no
wire and no USB, so this is the software's share; with ``--wire --latency-timer MS`` the
emulator holds each reply for the wire time at 1 Mbps and the USB adapter (one frame out, the
latency timer back), which ``devices/arm/timing.py`` estimates for a real bus.
pypot on a pty: how many of pypot's sync writes, each read back at once, the pty itself loses
to pypot's flushOutput (docs/ax12.md, "pypot on a pty"; over TCP the test suite loses none), and
beside it the kernel's share alone: writes to a pty that nobody reads, each flushed (TCOFLUSH)
10 us later, pypot's gap from one packet's write to the next packet's flush.
Target: the exchange takes at most half the tick (room to spare for the rest of it).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np

from .common import REPO, Figure, info, target

SECTION = "bus exchange"
PERIOD_S = 0.05
TARGET_MS = 25.0  # half the 50 ms tick


def _start_emulator(*options: str) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "xrm_teleop", "bus-emulator", "--pty", "--quiet", *options]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True, env=os.environ)
    line = proc.stdout.readline() if proc.stdout else ""
    match = re.search(r"--arm dxl:(\S+)", line)
    if not match:
        proc.kill()
        raise RuntimeError(f"bus-emulator did not start: {line!r}")
    return proc, match.group(1)


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def read_round_trips(n: int) -> tuple[np.ndarray, int]:
    """ms per READ of Present Position (dynamixel-sdk), and how many got no reply."""
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    proc, port = _start_emulator("--return-delay", "0")
    try:
        handler, packets = PortHandler(port), PacketHandler(1.0)
        handler.openPort()
        try:
            ms, failed = [], 0
            for k in range(n):
                t0 = time.perf_counter()
                _, comm, _ = packets.read2ByteTxRx(handler, 1 + k % 4, 36)
                ms.append((time.perf_counter() - t0) * 1e3)
                failed += comm != COMM_SUCCESS
        finally:
            handler.closePort()
    finally:
        _stop(proc)
    return np.asarray(ms), failed


def measure(seconds: float, *options: str, wait_ms: float = 16.0) -> tuple[np.ndarray, int, int]:
    """Exchange time per tick (ms), ticks that missed a reply, ticks run. ``wait_ms`` is the
    driver's latency timer: it only sets how long dynamixel-sdk waits for each reply."""
    from xrm_teleop.devices.arm.config import DxlArmConfig
    from xrm_teleop.devices.arm.xrm import DynamixelXRM
    from xrm_teleop.events import EventLog
    from xrm_teleop.signals import JointCommand

    proc, port = _start_emulator(*options)
    events = EventLog()
    try:
        arm = DynamixelXRM(DxlArmConfig(port=port, latency_timer_ms=wait_ms), events)
        try:
            arm.reset_pose()
            arm.exchange_s.clear()
            n = int(round(seconds / PERIOD_S))
            t0 = time.perf_counter()
            for k in range(n):
                velocity = 1.0 if (k * PERIOD_S) % 4.0 < 2.0 else -1.0  # wall to wall
                arm.step(JointCommand(0, velocity))
                deadline = t0 + (k + 1) * PERIOD_S
                time.sleep(max(0.0, deadline - time.perf_counter()))
            ms = np.asarray(arm.exchange_s) * 1e3
        finally:
            arm.close()
    finally:
        _stop(proc)
    missed = sum(1 for e in events.events if e.kind == "warning" and "did not answer" in e.message)
    return ms, missed, len(ms)


def pypot_pty_losses(n: int) -> tuple[int, int] | None:
    """Of ``n`` pypot sync writes each read back at once on a pty: how many never arrived, and
    how many exchanges pypot gave up on. pypot waits 1 s for each, not its 50 ms: the figure
    is what the pty loses, not how late a loaded machine schedules the emulator."""
    try:
        import pypot.dynamixel
        from pypot.dynamixel.io.abstract_io import DxlError
    except ImportError:
        return None
    proc, port = _start_emulator("--return-delay", "0")
    try:
        io = pypot.dynamixel.DxlIO(port, convert=False, timeout=1.0)
        lost = failed = 0
        try:
            for k in range(n):
                value = 1 + k % 1000
                try:
                    io.set_moving_speed({1: value})
                    lost += io.get_moving_speed((1,)) != (value,)
                except DxlError:
                    failed += 1
        finally:
            io.close()
    finally:
        _stop(proc)
    return lost, failed


def pty_flush_losses(n: int, gap_us: float) -> int:
    """Of ``n`` 8-byte writes to a pty's host end, each followed ``gap_us`` later by TCOFLUSH
    (pyserial's ``flushOutput``), how many never reach the device end. Nobody reads until
    0.5 ms after each flush: what is lost, the kernel discarded before any reader could see it.
    """
    import termios
    import tty

    device, host = os.openpty()
    tty.setraw(host)
    os.set_blocking(device, False)
    arrived = 0
    try:
        for k in range(n):
            os.write(host, bytes((0xFF, 0xFF, 0xFE, 4, 3, 32, k & 0xFF, 0)))
            end = time.perf_counter() + gap_us / 1e6
            while time.perf_counter() < end:
                pass
            termios.tcflush(host, termios.TCOFLUSH)
            time.sleep(0.0005)
            with contextlib.suppress(BlockingIOError):
                arrived += len(os.read(device, 4096)) // 8
    finally:
        os.close(device)
        os.close(host)
    return n - arrived


def run(seconds: float = 20.0) -> list[Figure]:
    from xrm_teleop.devices.arm.timing import estimate_tick_ms

    s = SECTION
    rt, failed = read_round_trips(2000 if seconds >= 10 else 500)
    out = [
        info(s, "pty: READ round trip p50", float(np.percentile(rt, 50)), "ms",
             f"{len(rt)} READs of Present Position, dynamixel-sdk, Return Delay 0"),
        info(s, "pty: READ round trip p99", float(np.percentile(rt, 99)), "ms"),
        target(s, "pty: READs without a reply", failed, "ticks", 0, note=f"of {len(rt)}"),
    ]  # fmt: skip
    ms, missed, ticks = measure(seconds)
    p50, p99, worst = (float(np.percentile(ms, q)) for q in (50, 99, 100))
    note = f"{ticks} ticks at 20 Hz, pty, emulator in its own process, no timing model"
    out += [
        info(s, "pty: exchange per tick p50 (sync write + 4 READs)", p50, "ms", note),
        target(s, "pty: exchange per tick p99", p99, "ms", TARGET_MS, note="half the 50 ms tick"),
        info(s, "pty: exchange per tick max", worst, "ms"),
        target(s, "pty: ticks with a reply missing", missed, "ticks", 0, note=f"of {ticks}"),
    ]
    for latency in (1.0, 16.0):
        options = ("--wire", "--latency-timer", f"{latency:g}")
        # the SDK waits 2 x its timer + 2 ms per reply: room for the modelled 18 ms and the
        # jitter of a loaded machine
        ms, missed, ticks = measure(seconds / 2, *options, wait_ms=40.0)
        est = estimate_tick_ms(latency_timer_ms=latency)
        name = f"timing model, 1 Mbps, latency timer {latency:g} ms: exchange per tick"
        out += [
            info(s, f"{name} p50", float(np.percentile(ms, 50)), "ms",
                 f"{ticks} ticks; estimate {est.total_ms:.1f} ms (devices/arm/timing.py)"),
            info(s, f"{name} p99", float(np.percentile(ms, 99)), "ms",
                 f"{missed} ticks with a reply missing"),
        ]  # fmt: skip
    for latency, rdt, what in ((1.0, 500.0, "factory RDT 500 us"), (1.0, 0.0, "RDT 0")):
        est = estimate_tick_ms(latency_timer_ms=latency, return_delay_us=rdt)
        out.append(
            target(
                s,
                f"1 Mbps FTDI, latency timer 1 ms, {what}: exchange (estimate)",
                est.total_ms,
                "ms",
                TARGET_MS,
                note=f"{est.per_read_ms:.2f} ms per READ; devices/arm/timing.py",
            )
        )
    slow = estimate_tick_ms(latency_timer_ms=16.0)
    out.append(
        info(
            s,
            "1 Mbps FTDI, factory latency timer 16 ms: exchange (estimate)",
            slow.total_ms,
            "ms",
            "over the 50 ms tick: set the latency timer to 1 ms (docs/xrm-first-contact.md)",
        )
    )
    pypot = pypot_pty_losses(1000)
    if pypot is not None:
        lost, failed = pypot
        out.append(
            info(s, "pypot on a pty: sync writes the pty lost to its flushOutput", lost,
                 "writes", f"of 1,000 ({failed} exchanges failed); over TCP: 0 "
                 "(tests/test_bus_clients.py)")
        )  # fmt: skip
    out.append(
        info(s, "pty alone: writes flushed 10 us later that nobody could read",
             pty_flush_losses(1000, 10.0), "writes", "of 1,000; the kernel's share (docs/ax12.md)")
    )  # fmt: skip
    return out
