"""Host driver for the TSP/1 tactor sleeve (docs/hardware-facts.md) over any pyserial URL.

Lifecycle: open the port (``serial_link.open_port``: ``/dev/ttyACM0``, ``socket://...``, a pty
path), wait up to 3 s for HELLO, send CONFIG(WD_MS, PWM_HZ), then stream SET. pyserial's
open() flushes the input buffer (``reset_input_buffer``), which can discard the HELLO a device
sends the moment the port opens, so the host PINGs after 0.2 s and then every 0.5 s: a TSP/1
device that no host has configured answers STATUS followed by HELLO (emulators/sleeve.py). A STATUS
proves a device is there; the host then waits up to ``HELLO_GRACE_S`` more for its HELLO
(older firmware repeats it only every 500 ms) and carries on without one after that.

Safety: render() sends SET when the intensities change or the last frame is older than the
keepalive period (0.9 * WD_MS/3); a background thread reads replies, keeps the link alive
when render() is called less often, PINGs every ``ping_interval_s`` and notices a device that
stopped answering. STOP goes out on close(), and on any stop signal and at interpreter exit
through the emergency-stop registry (``xrm_teleop.stops``: the command owns the signals).

Faults never stop the trial: a write error or ``lost_after_s`` without any reply marks the
sleeve lost (events "device_lost", once per loss), the port is closed and reopened every
``reconnect_interval_s`` from the background thread, and "device_back" is emitted when the
device answers again. Malformed input is dropped by the parser (tsp.FrameParser).

Link status: a ``device_status`` event (device="sleeve") each time the state changes, never per
tick: ``waiting for HELLO`` (opening), ``connected``, ``NAKs`` (the device reported corrupted
frames within the last ``nak_window_s``), ``watchdog tripped`` (its outputs went off: a STATUS
with the watchdog flag, or a HELLO mid-trial, until a STATUS without the flag), ``failing``,
``lost``, ``back`` (reconnected).
``failing`` is the rule for a sleeve that NAKs (almost) every frame: within the last
``nak_window_s`` (1 s), at least ``fail_naks`` (5) NAKs, amounting to ``fail_fraction`` (80 %)
of the frames sent in that window (SETs every 75 ms, PINGs every 250 ms: about 17). It ends
when the NAKs fall below half that fraction (40 %). It emits ``device_error`` once per episode
("cues are not being delivered") and ``device_back`` when it ends; ``delivering`` is False
meanwhile (and while lost). The rule counts NAKs against frames sent, not "no STATUS for a
while", because a good SET gets no reply at all: only PINGs are answered, so losing the PINGs
alone would look the same as losing every SET.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from xrm_teleop import stops
from xrm_teleop.config import check, check_limits
from xrm_teleop.devices.serial_link import (
    PORT_ERRORS,
    PortError,
    ReconnectingLink,
    describe_port_error,
    open_port,
)
from xrm_teleop.devices.tactors import tsp
from xrm_teleop.errors import DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.signals import Cue


@dataclass
class SleeveConfig:
    """Sleeve link settings (TSP/1 defaults)."""

    url: str = "/dev/ttyACM0"
    baudrate: int = 115200  # USB-CDC ignores it; a UART bridge needs it
    wd_ms: int = tsp.WD_MS_DEFAULT
    pwm_hz: int = 0  # 0 = firmware default
    dur_ms: int = 0  # DUR_MS of each SET; 0 = hold until the next frame
    hello_timeout_s: float = 3.0  # Arduinos reset on open and boot in ~1-2 s
    ping_interval_s: float = 0.25
    lost_after_s: float = 1.0  # no reply of any kind for this long = device lost
    reconnect_interval_s: float = 1.0
    write_timeout_s: float = 0.05  # bounds how long a stuck port can hold a tick
    # "failing" (module doc, "Link status"): within nak_window_s, at least fail_naks NAKs
    # that amount to fail_fraction of the frames sent; over when they fall below half that
    nak_window_s: float = 1.0
    fail_naks: int = 5
    fail_fraction: float = 0.8

    def validate(self) -> None:
        check(
            bool(self.url), "url", "needs a pyserial URL, e.g. /dev/ttyACM0 or socket://host:port"
        )
        check(
            tsp.WD_MS_MIN <= self.wd_ms <= tsp.WD_MS_MAX,
            "wd_ms",
            f"must be {tsp.WD_MS_MIN}..{tsp.WD_MS_MAX}",
        )
        check(0 <= self.pwm_hz <= 0xFFFF, "pwm_hz", "must be 0..65535")
        check(0 <= self.dur_ms <= 0xFFFF, "dur_ms", "must be 0..65535")
        check(self.hello_timeout_s > 0, "hello_timeout_s", "must be > 0")
        check(self.ping_interval_s > 0, "ping_interval_s", "must be > 0")
        check(
            self.lost_after_s > self.ping_interval_s,
            "lost_after_s",
            "must exceed ping_interval_s",
        )
        check(self.reconnect_interval_s > 0, "reconnect_interval_s", "must be > 0")
        check(self.nak_window_s > 0, "nak_window_s", "must be > 0")
        check(self.fail_naks >= 1, "fail_naks", "must be >= 1")
        check(0.0 < self.fail_fraction <= 1.0, "fail_fraction", "must be in (0, 1]")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)

    @property
    def keepalive_s(self) -> float:
        """Longest gap between frames we send: a margin inside WD_MS/3."""
        return 0.9 * self.wd_ms / 3000.0


HELLO_GRACE_S = 0.6  # after a STATUS: > the device's 500 ms HELLO repeat (emulators/sleeve.py)
HELLO_KEYS = ("proto", "channels", "firmware", "wd_ms")


def _open_port(cfg: SleeveConfig) -> serial.SerialBase:
    """The sleeve's port (exclusive, non-blocking reads); PortError naming the fix."""
    return open_port(
        cfg.url,
        baudrate=cfg.baudrate,
        timeout_s=0,
        write_timeout_s=cfg.write_timeout_s,
        who="sleeve",
        hint="or run `xrm-teleop sleeve-emulator` and use the port it prints",
    )


def _handshake(
    port: serial.SerialBase,
    parser: tsp.FrameParser,
    timeout_s: float,
    ping_interval_s: float = 0.5,
    clock: Callable[[], float] = time.monotonic,
    hello_grace_s: float = HELLO_GRACE_S,
) -> tuple[dict[str, Any] | None, list[tsp.Frame]]:
    """Wait for HELLO. Returns (hello info or None, frames seen); DeviceError if nothing answers.

    Nothing within ``timeout_s`` is an error. A STATUS (the answer to our PING) proves a
    device is there: from then on the HELLO is awaited for ``hello_grace_s`` more, and a device
    that never says it (older firmware, or one another host is driving) gives ``None``.
    """
    start = clock()
    # First PING soon: a device that did not reset on open (pty, TCP, native USB), or whose
    # boot HELLO the open() flushed, answers it at once; one that did reset is still in its
    # bootloader and says HELLO when it boots.
    next_ping = start + min(0.2, ping_interval_s)
    seen: list[tsp.Frame] = []
    seq = 0
    hello_by: float | None = None  # set by the first STATUS
    while True:
        now = clock()
        data = port.read(256)
        hello: dict[str, Any] | None = None
        for item in parser.feed(data, now):
            if isinstance(item, tsp.Frame):
                seen.append(item)  # the whole chunk, so a STATUS after the HELLO is kept
                if item.type == tsp.HELLO and hello is None:
                    with contextlib.suppress(ValueError):
                        hello = dict(zip(HELLO_KEYS, item.unpack(), strict=True))
                elif item.type == tsp.STATUS and hello_by is None:
                    hello_by = now + hello_grace_s
        if hello is not None:
            return hello, seen
        if hello_by is not None:
            if now >= hello_by:
                return None, seen
        elif now - start >= timeout_s:
            raise DeviceError(
                f"sleeve: no HELLO or STATUS from {port.name or port.portstr!r} within "
                f"{timeout_s:g} s. Is the TSP/1 firmware (firmware/sleeve/sleeve.ino) flashed "
                "and the right port chosen? Try `xrm-teleop devices`."
            )
        if now >= next_ping:
            next_ping = now + ping_interval_s
            port.write(tsp.pack(tsp.PING, seq))
            seq += 1
        if not data:
            time.sleep(0.005)


class SleeveRenderer:
    """Tactor renderer for the TSP/1 sleeve (see the module docstring for its behaviour)."""

    def __init__(
        self,
        config: SleeveConfig | None = None,
        events: EventLog | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        port: Any = None,
        background: bool = True,
    ) -> None:
        """Open ``config.url`` (or use ``port``, any object with pyserial's read/write/close)
        and handshake. ``background=False`` runs no I/O thread: the caller calls ``poll()``."""
        self.config = config or SleeveConfig()
        self.config.validate()
        self._events = events
        self._clock = clock
        self._lock = threading.RLock()
        self._parser = tsp.FrameParser()
        self._seq = 0
        self._levels = (0, 0, 0, 0)
        self._last_tx_s = 0.0
        self._last_rx_s = 0.0
        self._last_ping_s = 0.0
        self._lost_since: float | None = None
        self._reconnect: tuple[tsp.FrameParser, list[tsp.Frame]] | None = None
        self._closed = False
        self._warned: set[str] = set()
        self._config_seq: int | None = None  # SEQ of our last CONFIG, until the device ACKs it
        self._config_sent_s = 0.0
        self._stopped = False  # our last command was STOP (no SET since)
        self.status: dict[str, Any] | None = None  # last STATUS: applied duties and flags
        self.acks: list[tuple[int, int]] = []  # (seq, code) of recent ACKs, bounded
        self.nak_count = 0
        self.frames_sent = 0
        # link status (module doc): the state last reported and what it is computed from
        self.state = ""
        self._ok_state = "connected"  # "back" after a reconnect
        self._nak_times: collections.deque[float] = collections.deque()
        self._sent_times: collections.deque[float] = collections.deque()
        self._failing_since: float | None = None
        self._watchdog = False
        self.hello: dict[str, Any] | None = None
        self._set_state(
            "waiting for HELLO", f"sleeve {self.config.url}: opened, waiting for HELLO"
        )
        port = port if port is not None else _open_port(self.config)
        # Reads and reconnects run on the link; this renderer is its handler (received,
        # reopen, reopened, lost) and shares its lock, so render() and the reader agree.
        self._io = ReconnectingLink(
            self,
            port,
            retry_s=self.config.reconnect_interval_s,
            read_size=256,
            pause_s=0.005,
            clock=clock,
            lock=self._lock,
            name="sleeve-io",
        )
        try:
            hello, seen = _handshake(port, self._parser, self.config.hello_timeout_s, clock=clock)
            self.hello = hello
            self._last_rx_s = clock()
            for frame in seen:
                if frame.type != tsp.HELLO:
                    self._on_frame(frame)
            self._send_config()
            self._update_status(clock())
        except PORT_ERRORS as exc:  # unplugged during the handshake
            with contextlib.suppress(Exception):
                port.close()
            raise DeviceError(
                f"sleeve: the port {self.config.url} failed during the handshake "
                f"({describe_port_error(exc)}): check the USB cable, then try again"
            ) from None
        except Exception:
            with contextlib.suppress(Exception):
                port.close()
            raise
        if background:
            self._io.start()
        self._stop_action = stops.register(f"sleeve {self.config.url}: STOP", self._send_stop)

    # ---- TactorRenderer -------------------------------------------------------------------
    def render(self, cue: Cue) -> None:
        """Send the cue as SET (when changed or due for a refresh); never raises for I/O."""
        levels = tuple(tsp.intensity_to_u8(x) for x in cue.intensity)
        with self._lock:
            changed = levels != self._levels
            self._levels = levels
            if not self._io.connected:
                return
            if changed or self._clock() - self._last_tx_s >= self.config.keepalive_s:
                self._send_set()

    def close(self) -> None:
        """STOP, stop the I/O thread, unregister the emergency STOP, close the port."""
        if self._closed:
            return
        self._closed = True
        self._io.stop()
        self._send_stop()
        self._stop_action.cancel()
        self._io.close()

    def __enter__(self) -> SleeveRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._io.connected

    @property
    def delivering(self) -> bool:
        """True while cues can reach the tactors: connected and not failing (module doc)."""
        return self._io.connected and not self._closed and self._failing_since is None

    # ---- sending --------------------------------------------------------------------------
    def _send(self, type_: int, *fields: int) -> bool:
        """Write one frame; a failure marks the device lost (never raises). True if sent."""
        with self._lock:
            if not self._io.connected:
                return False
            frame = tsp.pack(type_, self._seq, *fields)
            self._seq = (self._seq + 1) & 0xFF
            if not self._io.write(frame):  # a failed write has marked the sleeve lost
                return False
            self._last_tx_s = self._clock()
            self._sent_times.append(self._last_tx_s)
            self.frames_sent += 1
            return True

    def _send_set(self) -> None:
        self._stopped = False
        self._send(tsp.SET, *self._levels, self.config.dur_ms)

    def _send_config(self) -> None:
        # Until its ACK comes back, a HELLO is one the device sent before it read our CONFIG
        # (bytes arrive in order), not a reset.
        with self._lock:
            self._config_seq = self._seq
            self._config_sent_s = self._clock()
            self._send(tsp.CONFIG, self.config.wd_ms, self.config.pwm_hz)

    def _send_stop(self) -> None:
        # Best effort from any thread (close, the stop registry's helper thread, exit). The
        # lock may be held by the thread a signal paused: then the frame goes out without it
        # (one small write; the device's parser drops a frame it cuts into).
        if not self._lock.acquire(timeout=0.2):
            port = self._io.port
            with contextlib.suppress(Exception):
                if port is not None:
                    port.write(tsp.pack(tsp.STOP, self._seq))
            return
        try:
            self._levels = (0, 0, 0, 0)
            self._send(tsp.STOP)
            self._stopped = True  # the device announces itself again after a STOP
            self._io.flush()
        finally:
            self._lock.release()

    # ---- receiving: serial_link.LinkHandler (called from the reader thread) ---------------
    def poll(self) -> None:
        """One round of the reader's work, for ``background=False``: read replies,
        keepalive/PING, liveness, reconnect."""
        self._io.step()

    def received(self, data: bytes, now_s: float) -> None:
        """Replies in; keepalive SET and PING out; silence for ``lost_after_s`` is a loss."""
        now = now_s
        if data:
            self._last_rx_s = now
        for item in self._parser.feed(data, now):
            if isinstance(item, tsp.Frame):
                self._on_frame(item)
        with self._lock:
            if not self._io.connected:
                return
            if now - self._last_tx_s >= self.config.keepalive_s:
                self._send_set()
            if now - self._last_ping_s >= self.config.ping_interval_s:
                self._last_ping_s = now
                self._send(tsp.PING)
        if now - self._last_rx_s > self.config.lost_after_s:
            self._io.drop(f"no reply for {self.config.lost_after_s:g} s")
            return
        self._update_status(now)

    def _on_frame(self, frame: tsp.Frame) -> None:
        try:
            fields = frame.unpack()
        except ValueError:
            return  # a frame type or length we do not know: ignore it
        if frame.type == tsp.STATUS:
            *duty, flags = fields
            self.status = {"duty": tuple(duty), "flags": flags}
            # after our STOP the device's silence trips it on purpose: not a fault
            self._watchdog = bool(flags & tsp.FLAG_WATCHDOG) and not self._stopped
            if flags & tsp.FLAG_WATCHDOG and any(self._levels):
                self._warn_once(
                    "watchdog",
                    "sleeve watchdog tripped: the host refreshed too slowly (late ticks?)",
                )
        elif frame.type == tsp.ACK:
            self.acks = [*self.acks[-31:], (fields[0], fields[1])]
            if fields[0] == self._config_seq:
                self._config_seq = None
            if fields[1] != tsp.ACK_OK:
                self._warn_once(
                    f"ack{fields[1]}",
                    f"sleeve refused frame seq {fields[0]} (ACK code {fields[1]})",
                )
        elif frame.type == tsp.NAK:
            # reported through the link status (NAKs, failing), not a warning per NAK
            self.nak_count += 1
            self._nak_times.append(self._clock())
        elif frame.type == tsp.HELLO and self._io.connected:
            config_pending = (
                self._config_seq is not None
                # an ACK lost on the line must not hide a later reset for ever
                and self._clock() - self._config_sent_s < self.config.lost_after_s
            )
            if config_pending:
                return  # sent before the device read our CONFIG
            if self._stopped:
                self._send_config()  # its answer to our STOP: keep our WD_MS, nothing to warn
                return
            # The device reset (brown-out, cable glitch) or its watchdog tripped (the host
            # stalled for WD_MS): reconfigure and restore the outputs. Either way its outputs
            # went off: the link status says so until a STATUS without the flag comes back.
            self._watchdog = True
            # NAKs make the device's watchdog trip (it got no valid frame): the NAKs status
            # and, if they go on, the device_error say it; no warning on top
            if not self._nak_times and self._failing_since is None:
                self._emit(
                    "warning",
                    "sleeve announced itself mid-trial (HELLO: it reset or its watchdog tripped); "
                    "reconfiguring",
                    device="sleeve",
                )
            self._send_config()
            self._send_set()

    def lost(self, reason: str, now_s: float) -> None:
        self._lost_since = now_s
        # a loss ends a failing episode: the reconnect's device_back covers both
        self._failing_since = None
        self._nak_times.clear()
        self._sent_times.clear()
        self._watchdog = False
        if not self._closed:
            self._set_state("lost", f"sleeve {self.config.url} lost ({reason}); reconnecting")
            self._emit(
                "device_lost",
                f"sleeve {self.config.url} lost ({reason}); the trial continues, retrying every "
                f"{self.config.reconnect_interval_s:g} s",
                device="sleeve",
                url=self.config.url,
                reason=reason,
            )

    def reopen(self) -> Any:
        """Open the port again and wait for the device (shortly: close() waits for this)."""
        port = _open_port(self.config)
        parser = tsp.FrameParser()
        try:
            _, seen = _handshake(port, parser, min(self.config.hello_timeout_s, 0.75), 0.1)
        except Exception:  # nothing answered (or the port failed): the link retries later
            with contextlib.suppress(Exception):
                port.close()
            raise
        self._reconnect = (parser, seen)
        return port

    def reopened(self, port: Any, now_s: float) -> None:
        """Back: reconfigure, restore the latest cue, then report it."""
        assert self._reconnect is not None
        parser, seen = self._reconnect
        self._reconnect = None
        self._parser = parser
        self._last_rx_s = self._clock()
        lost_s = self._clock() - (self._lost_since or self._clock())
        self._send_config()
        self._send_set()
        for frame in seen:
            if frame.type != tsp.HELLO:
                self._on_frame(frame)
        self._ok_state = "back"
        self._set_state(
            "back", f"sleeve {self.config.url} back after {lost_s:.1f} s", lost_s=lost_s
        )
        self._emit(
            "device_back",
            f"sleeve {self.config.url} is back after {lost_s:.1f} s",
            device="sleeve",
            url=self.config.url,
            lost_s=lost_s,
        )

    # ---- link status (module doc) ---------------------------------------------------------
    def _update_status(self, now: float) -> None:
        """Recompute the link state from the NAKs, replies and flags seen; report changes."""
        cfg = self.config
        with self._lock:
            if self._closed or not self._io.connected:
                return  # lost() reported it; reopened() reports the return
            for times in (self._nak_times, self._sent_times):
                while times and now - times[0] > cfg.nak_window_s:
                    times.popleft()
            naks, sent = len(self._nak_times), len(self._sent_times)
            fraction = naks / max(1, sent)
            if self._failing_since is None:
                if naks >= cfg.fail_naks and fraction >= cfg.fail_fraction:
                    self._failing_since = now
                    self._emit(
                        "device_error",
                        f"sleeve {cfg.url} NAKs every frame ({naks} NAKs for {sent} frames sent "
                        f"in {cfg.nak_window_s:g} s): cues are not being delivered. Check the "
                        "USB cable and the sleeve's power; the trial goes on without tactor cues",
                        device="sleeve",
                        url=cfg.url,
                        reason="naks",
                        naks=naks,
                        sent=sent,
                        window_s=cfg.nak_window_s,
                    )
            elif fraction < cfg.fail_fraction / 2:
                failed_s = now - self._failing_since
                self._failing_since = None
                self._emit(
                    "device_back",
                    f"sleeve {cfg.url} takes frames again after {failed_s:.1f} s of NAKs: cues "
                    "are being delivered",
                    device="sleeve",
                    url=cfg.url,
                    reason="naks",
                    failed_s=round(failed_s, 3),
                )
            if self._failing_since is not None:
                state = "failing"
            elif self._watchdog:
                state = "watchdog tripped"
            elif naks:
                state = "NAKs"
            else:
                state = self._ok_state
            if state != self.state:  # this runs every reader round: words only for a change
                message, extra = self._status_words(state, naks)
                self._set_state(state, message, **extra)

    def _status_words(self, state: str, naks: int) -> tuple[str, dict[str, Any]]:
        """The ``device_status`` message for ``state`` and the data it carries beyond it."""
        cfg = self.config
        if state == "failing":
            return f"sleeve failing: {naks} NAKs, cues not delivered", {}
        if state == "watchdog tripped":
            return "sleeve watchdog tripped (or it reset): its outputs went off; reconfigured", {}
        if state == "NAKs":
            return (
                f"sleeve NAKs: {naks} corrupted frame(s) in {cfg.nak_window_s:g} s "
                "(check the USB cable)",
                {},
            )
        if state == "back":
            return f"sleeve {cfg.url} back", {}
        fw = (self.hello or {}).get("firmware")
        about = (
            f"firmware {fw >> 8}.{fw & 0xFF}, watchdog {cfg.wd_ms} ms"
            if fw is not None
            else "no HELLO (older firmware?)"
        )
        return f"sleeve {cfg.url}: connected, {about}", {"firmware": fw, "wd_ms": cfg.wd_ms}

    def _set_state(self, state: str, message: str, **extra: Any) -> None:
        """Emit ``device_status`` when ``state`` differs from the last one reported."""
        if state == self.state:
            return
        self.state = state
        self._emit(
            "device_status",
            message,
            device="sleeve",
            state=state,
            url=self.config.url,
            naks=len(self._nak_times),
            nak_total=self.nak_count,
            **extra,
        )

    # ---- events -------------------------------------------------------------------------
    def _emit(self, kind: str, message: str, **data: Any) -> None:
        if self._events is not None:
            with contextlib.suppress(Exception):
                self._events.emit(kind, message, **data)

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._emit("warning", message, device="sleeve")


def probe_sleeve(url: str, timeout_s: float = 1.0) -> dict | None:
    """Open ``url`` and wait for HELLO (PINGing meanwhile); None if nothing answers.

    Returns ``{"url", "proto", "channels", "firmware", "wd_ms"}`` plus ``"duty"`` and
    ``"flags"`` when a STATUS came too, e.g. ``{"url": ..., "proto": 1, "channels": 4,
    "firmware": 256, "wd_ms": 250, "duty": (0, 0, 0, 0), "flags": 0}``. Our devices (emulator,
    firmware) always say HELLO to a probe; the HELLO keys are None only for a device that
    answers STATUS but never HELLO (older firmware, or one another host is driving). Does not
    change the outputs (PING only feeds the watchdog). Boards that reset when the port opens
    (Uno/Nano) need ~2 s to boot: pass ``timeout_s=2.5`` for them. Takes at most
    ``timeout_s`` + HELLO_GRACE_S. A port we may not open raises PermissionError (so a caller
    can say so); any other failure to open is None.
    """
    try:
        port = open_port(url, timeout_s=0, write_timeout_s=0.2)
    except PortError as exc:
        if exc.reason == "denied":
            raise PermissionError(errno.EACCES, f"permission denied opening {url}") from None
        return None
    parser = tsp.FrameParser()
    try:
        hello, seen = _handshake(port, parser, timeout_s, ping_interval_s=min(0.25, timeout_s / 2))
    except (DeviceError, *PORT_ERRORS):
        return None
    finally:
        with contextlib.suppress(Exception):
            port.close()
    info: dict[str, Any] = {"url": url, **dict.fromkeys(HELLO_KEYS)}
    if hello is not None:
        info.update(hello)
    for frame in seen:
        if frame.type == tsp.STATUS:
            with contextlib.suppress(ValueError):
                *duty, flags = frame.unpack()
                info.update(duty=tuple(duty), flags=flags)
    return info
