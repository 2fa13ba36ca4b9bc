"""DATAQ DI-149 + SparkFun thumb joystick (the paper's stick) as an InputSource.

The pieces: ``di149_codec`` (the binary scan stream), ``di149_link`` (the ASCII commands that
find, identify and start the unit), ``di149_calibration`` (the stick's centre, range and
direction); this module holds the settings (:class:`Di149Config`) and the input, whose
background reader keeps the newest scan. The protocol facts are in docs/hardware-facts.md.

Facts not confirmed on hardware (product id, counts per full scale, the srate constant) are
fields of :class:`Di149Config`; what the device reports is logged as a ``device_info`` event.
See docs/di149-first-contact.md for what to check on a real unit.

Wiring assumed by the defaults (docs/hardware-facts.md, "Thumb joystick"): VERT on analog
channel 0, HORZ on analog channel 1, SEL (push button, active low) on digital input DI0. With
no calibration file the rest centre is taken as ``supply_v / 2`` and the full sweep
0..supply_v; run ``xrm-teleop calibrate --input di149`` for a real centre, range and direction.
"""

from __future__ import annotations

import contextlib
import logging
import shlex
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from xrm_teleop.config import check, check_limits
from xrm_teleop.devices.inputs import LossTracker, config_option, lost_sample, radial_deadzone
from xrm_teleop.devices.inputs.di149_calibration import (
    Di149Calibration,
    find_calibration,
    load_calibration,
)
from xrm_teleop.devices.inputs.di149_codec import DIGITAL_ENTRY, ScanDecoder
from xrm_teleop.devices.inputs.di149_link import (
    DATAQ_VID,
    find_di149_ports,
    open_di149_port,
    setup_stream,
)
from xrm_teleop.devices.serial_link import (
    NEXT_STEPS,
    PORT_ERRORS,
    ReconnectingLink,
    describe_port_error,
)
from xrm_teleop.errors import DeviceError, DeviceTimeout
from xrm_teleop.events import EventLog
from xrm_teleop.signals import BUTTON_SWITCH, StickSample
from xrm_teleop.sim.stages import InputDefaults

log = logging.getLogger("xrm_teleop.devices.inputs.di149")


# --------------------------------------------------------------------------- config


@dataclass
class Di149Config:
    """DI-149 settings. Fields marked [U] are not confirmed on hardware: check on first contact."""

    port: str = ""  # "" = find by USB vendor id; else a device path or a pyserial URL
    vendor_id: int = DATAQ_VID
    product_id: int = -1  # [U] probably 0x1490; -1 = accept any product id (it is logged)
    baudrate: int = 115200  # USB CDC ignores it
    y_channel: int = 0  # analog channel wired to VERT
    x_channel: int = 1  # analog channel wired to HORZ
    button: Literal["none", "digital", "analog"] = "digital"
    button_channel: int = 0  # DI bit 0-3 (digital) or analog channel 0-7 (analog)
    button_active_low: bool = True  # SEL reads low when pressed
    button_threshold_v: float = 1.0  # analog button: below this counts as the low state
    scan_rate_hz: float = 100.0  # scans per second requested (each scan = every entry once)
    srate_constant_hz: float = 750_000.0  # [U] throughput = srate_constant_hz / srate
    counts_full_scale: int = 2048  # [U] counts at +full_scale_v (2048 for a 12-bit word)
    full_scale_v: float = 10.0  # +-10 V input range
    supply_v: float = 3.3  # joystick supply (the paper's 3.3 V); default centre = supply_v/2
    invert_x: bool = False  # applied after calibration (calibration may flip it too)
    invert_y: bool = False
    deadzone: float = 0.1  # radial, scaled, on the calibrated stick (0.08-0.12 proposed)
    stale_s: float = 0.2  # a sample older than this is refused (ok=False)
    reply_timeout_s: float = 0.5  # wait for each command's echo
    reopen_interval_s: float = 1.0  # reader retries a lost/stalled port this often
    clear_scan_list: bool = True  # send `slist 0 xffff` before writing the list

    def validate(self) -> None:
        check(0 <= self.vendor_id <= 0xFFFF, "vendor_id", "must be a USB id 0x0000-0xffff")
        check(
            -1 <= self.product_id <= 0xFFFF,
            "product_id",
            "must be -1 (any) or a USB id 0x0000-0xffff",
        )
        check(self.baudrate > 0, "baudrate", "must be > 0")
        check(0 <= self.x_channel <= 7, "x_channel", "must be an analog channel 0-7")
        check(0 <= self.y_channel <= 7, "y_channel", "must be an analog channel 0-7")
        check(self.x_channel != self.y_channel, "y_channel", "must differ from x_channel")
        if self.button == "digital":
            check(0 <= self.button_channel <= 3, "button_channel", "must be a DI bit 0-3")
        elif self.button == "analog":
            check(0 <= self.button_channel <= 7, "button_channel", "must be an analog channel 0-7")
            check(
                self.button_channel not in (self.x_channel, self.y_channel),
                "button_channel",
                "must differ from the stick channels",
            )
        check(self.scan_rate_hz > 0, "scan_rate_hz", "must be > 0")
        check(self.srate_constant_hz > 0, "srate_constant_hz", "must be > 0")
        srate = self.srate()
        check(
            75 <= srate <= 65535,
            "scan_rate_hz",
            f"gives srate {srate}, outside the device's 75-65535 (lower or raise the rate)",
        )
        check(self.counts_full_scale > 0, "counts_full_scale", "must be > 0")
        check(self.full_scale_v > 0, "full_scale_v", "must be > 0")
        check(self.supply_v > 0, "supply_v", "must be > 0")
        check(0.0 <= self.deadzone < 1.0, "deadzone", "must be in [0, 1)")
        check(self.stale_s > 0, "stale_s", "must be > 0")
        check(self.reply_timeout_s > 0, "reply_timeout_s", "must be > 0")
        check(self.reopen_interval_s > 0, "reopen_interval_s", "must be > 0")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)

    def scan_list(self) -> tuple[int, ...]:
        """Scan-list words in order: x channel, y channel, then the button entry if any."""
        words = [self.x_channel, self.y_channel]
        if self.button == "digital":
            words.append(DIGITAL_ENTRY)
        elif self.button == "analog":
            words.append(self.button_channel)
        return tuple(words)

    def srate(self) -> int:
        """The `srate` divisor for ``scan_rate_hz`` over the whole scan list."""
        throughput_hz = self.scan_rate_hz * len(self.scan_list())
        return round(self.srate_constant_hz / throughput_hz)

    def counts_to_volts(self, counts: int) -> float:
        return counts * self.full_scale_v / self.counts_full_scale


# --------------------------------------------------------------------------- input


@dataclass(frozen=True, slots=True)
class Di149Scan:
    """The newest decoded scan: stick volts, button level, and when it arrived (monotonic s)."""

    x_v: float
    y_v: float
    pressed: bool
    received_s: float


@dataclass
class _Shared:
    """State the reader thread writes and read() consumes (guarded by ``lock``)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    latest: Di149Scan | None = None
    port_ok: bool = False
    error: str = ""
    pending: list[tuple[str, str, dict[str, Any]]] = field(default_factory=list)


class Di149Input(InputDefaults):
    """The DI-149 as an InputSource: a background reader keeps the newest scan.

    ``read`` refuses a scan older than ``config.stale_s``. The reader (a
    ``serial_link.ReconnectingLink`` with this input as its handler) reopens a lost port every
    ``config.reopen_interval_s``, a stalled one at once, and re-sends the setup.
    """

    # read() applies the calibration's dead zone (or Di149Config.deadzone); False on an
    # instance whose effective dead zone is 0
    applies_deadzone: bool = True

    def __init__(
        self,
        config: Di149Config,
        events: EventLog,
        calibration: Di149Calibration | None = None,
        *,
        calibration_source: str = "",
    ) -> None:
        """Open, set up and start the unit; ``calibration`` None = the uncalibrated default
        (reported as the ``uncalibrated`` status). ``calibration_source`` (a file name) is
        only reported."""
        config.validate()
        self.config = config
        self.events = events
        self.calibrated = calibration is not None
        self.calibration_source = calibration_source
        self.calibration = calibration or Di149Calibration.default(config.supply_v)
        self.calibration.validate()
        self.status = ""  # the last device_status state (see _set_status)
        self.applies_deadzone = self.deadzone > 0.0
        self._tracker = LossTracker(events, "di149")
        self._shared = _Shared()
        self._closing = threading.Event()
        self._words = config.scan_list()
        self._usb: dict[str, Any] = {}
        self._opened_s = 0.0
        self._reopening = False  # the next drop is a stall being reopened, not a lost port
        self.decoder = ScanDecoder(self._words)
        self.port = self._resolve_port()
        ser = open_di149_port(self.port, config.baudrate)
        try:
            self.info = self._setup(ser)
        except PORT_ERRORS as exc:  # unplugged during the setup
            with contextlib.suppress(Exception):
                ser.close()
            raise DeviceError(
                f"DI-149 on {self.port}: the port failed during the setup "
                f"({describe_port_error(exc)}): check the USB cable, then try again"
            ) from None
        except BaseException:
            with contextlib.suppress(Exception):
                ser.close()
            raise
        self._emit_info(self.info)
        self._opened_s = time.monotonic()
        with self._shared.lock:
            self._shared.port_ok = True
        self._first_scan = threading.Event()
        self._link = ReconnectingLink(
            self, ser, retry_s=config.reopen_interval_s, name="di149-reader"
        )
        self._link.start()
        # Fail at open, not on the first tick, if the device never starts streaming.
        wait_s = config.reply_timeout_s + 10.0 / config.scan_rate_hz
        if not self._first_scan.wait(wait_s):
            self.close()
            raise DeviceTimeout(
                f"DI-149 on {self.port} answered the setup but sent no scans within "
                f"{wait_s:.1f} s after `start`: check srate_constant_hz/scan_rate_hz, unplug "
                "and replug it, and see docs/di149-first-contact.md"
            )
        if self.calibrated:
            source = f" from {calibration_source}" if calibration_source else ""
            self._set_status("connected", f"DI-149 on {self.port}: connected, calibrated{source}")
        else:
            self._set_status(
                "uncalibrated",
                f"DI-149 on {self.port}: connected but not calibrated (centre and range guessed)",
            )

    @property
    def deadzone(self) -> float:
        """The radial dead zone read() applies: the calibration's, else the config's."""
        dz = self.calibration.deadzone
        return self.config.deadzone if dz is None else dz

    # -- InputSource

    def read(self, now_s: float) -> StickSample:
        """The newest fresh scan as a calibrated stick sample; ok=False if stale or lost."""
        if self._closing.is_set():
            return lost_sample(now_s, "DI-149 input closed")
        with self._shared.lock:
            latest = self._shared.latest
            port_ok = self._shared.port_ok
            error = self._shared.error
            pending, self._shared.pending = self._shared.pending, []
        for kind, message, data in pending:
            self.events.emit(kind, message, **data)
        age_s = time.monotonic() - latest.received_s if latest else float("inf")
        if not port_ok:
            detail = f"DI-149 port {self.port} lost" + (f": {error}" if error else "")
            self._tracker.mark_lost(detail, port=self.port)
            self._set_status("lost", detail)
            return lost_sample(now_s, detail)
        if latest is None or age_s > self.config.stale_s:
            detail = (
                f"DI-149 stream stalled: no scan for {age_s * 1000:.0f} ms"
                if latest
                else "DI-149: no scan received yet"
            )
            self._tracker.mark_lost(detail, port=self.port)
            self._set_status("stale", detail)
            return lost_sample(now_s, detail)
        was_lost = self._tracker.lost  # set with the "lost" and "stale" states, and only then
        self._tracker.mark_back(port=self.port)
        if was_lost:
            self._set_status("back", f"DI-149 on {self.port}: back, scans arriving")
        x, y = self.calibration.apply(latest.x_v, latest.y_v)
        if self.config.invert_x:
            x = -x
        if self.config.invert_y:
            y = -y
        x, y = radial_deadzone(x, y, self.deadzone)
        buttons = BUTTON_SWITCH if latest.pressed else 0
        return StickSample(x, y, buttons, now_s, True, "")

    def close(self) -> None:
        """Stop the reader, send `stop`, close the port."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._link.stop()
        self._link.write(b"stop\r")
        self._link.close()

    # -- raw access (calibration)

    def latest_scan(self) -> Di149Scan | None:
        """The newest decoded scan (volts), or None; used by calibration."""
        with self._shared.lock:
            return self._shared.latest

    # -- internals

    def _set_status(self, state: str, message: str) -> None:
        """Emit ``device_status`` when the state changes (never per tick): ``connected``,
        ``uncalibrated`` (connected, default calibration), ``stale`` (no fresh scan: the
        stream stalled, or none yet), ``lost`` (the port failed), ``back``."""
        if state == self.status:
            return
        self.status = state
        self.events.emit(
            "device_status",
            message,
            device="di149",
            state=state,
            port=self.port,
            calibrated=self.calibrated,
        )

    def _resolve_port(self) -> str:
        if self.config.port:
            return self.config.port
        ports = find_di149_ports(self.config.vendor_id, self.config.product_id)
        if not ports:
            raise DeviceError(
                f"no DI-149 found: no serial port has USB vendor id 0x{self.config.vendor_id:04x}. "
                "Check the cable, `ls /dev/serial/by-id`, or name the port: "
                f"--input di149:/dev/ttyUSB0 ({NEXT_STEPS})"
            )
        if len(ports) > 1:
            names = ", ".join(p.device for p in ports)
            raise DeviceError(
                f"several DATAQ devices found ({names}): choose one, e.g. "
                f"--input di149:{ports[0].device}"
            )
        p = ports[0]
        log.info("DI-149 found on %s (hwid %s)", p.device, p.hwid)
        self._usb = {"vid": p.vid, "pid": p.pid, "hwid": p.hwid}
        return p.device

    def _setup(self, ser: Any) -> dict[str, str]:
        cfg = self.config
        return setup_stream(
            ser,
            scan_list=self._words,
            srate=cfg.srate(),
            timeout_s=cfg.reply_timeout_s,
            clear_scan_list=cfg.clear_scan_list,
            port=self.port,
        )

    def _emit_info(self, info: dict[str, str], pending: bool = False) -> None:
        data: dict[str, Any] = {"port": self.port, **info, **self._usb}
        data.update(
            srate=self.config.srate(),
            scan_list=[f"x{w:04x}" for w in self._words],
            srate_constant_hz=self.config.srate_constant_hz,
            counts_full_scale=self.config.counts_full_scale,
        )
        message = (
            f"DI-149 on {self.port}: model {info.get('model', '?')!r}, firmware "
            f"{info.get('firmware', '?')!r}, serial {info.get('serial', '?')!r}"
        )
        log.info("%s", message)
        if pending:
            self._shared.pending.append(("device_info", message, data))
        else:
            self.events.emit("device_info", message, **data)

    def _scan_to_volts(self, values: tuple[int, ...], now: float) -> Di149Scan:
        cfg = self.config
        x_v = cfg.counts_to_volts(values[0])
        y_v = cfg.counts_to_volts(values[1])
        pressed = False
        if cfg.button == "digital":
            level = bool(values[2] >> cfg.button_channel & 1)
            pressed = level != cfg.button_active_low
        elif cfg.button == "analog":
            level = cfg.counts_to_volts(values[2]) >= cfg.button_threshold_v
            pressed = level != cfg.button_active_low
        return Di149Scan(x_v, y_v, pressed, now)

    # -- serial_link.LinkHandler (called from the reader thread)

    def received(self, data: bytes, now_s: float) -> None:
        """Keep the newest scan; a port that stays open but silent is reopened at once.

        ``now_s`` is the link's time.monotonic() after the read, the clock read() ages by."""
        if data:
            try:
                scans = self.decoder.feed(data)
            except Exception as exc:  # defensive: the decoder is meant never to raise
                log.warning("DI-149 decoder error (resetting): %s", exc)
                self.decoder.reset()
                scans = []
            if scans:
                scan = self._scan_to_volts(scans[-1], now_s)
                with self._shared.lock:
                    self._shared.latest = scan
                self._first_scan.set()
                return
        with self._shared.lock:
            latest = self._shared.latest
        last_s = max(latest.received_s if latest else 0.0, self._opened_s)
        if now_s - last_s > self.config.stale_s + self.config.reopen_interval_s:
            # Stalled with the port still open: reopen and re-send the setup now, and call it
            # lost only if that fails.
            self._reopening = True
            self._link.drop("stream stalled; reopening", retry_in_s=0.0)

    def lost(self, reason: str, now_s: float) -> None:
        if self._closing.is_set():
            return  # the last `stop` failed to go out: the port is gone, nobody is reading
        with self._shared.lock:
            if not self._reopening:
                self._shared.port_ok = False
            self._shared.error = reason
        self._reopening = False
        log.warning("DI-149 %s: %s", self.port, reason)
        self._opened_s = time.monotonic()

    def reopen(self) -> Any:
        try:
            if not self.config.port:
                self.port = self._resolve_port()  # the unit may come back on another port
            ser = open_di149_port(self.port, self.config.baudrate)
        except DeviceError as exc:
            self._refused(str(exc))
            raise
        try:
            info = self._setup(ser)
        except Exception as exc:
            with contextlib.suppress(Exception):
                ser.close()
            self._refused(str(exc))
            raise
        self.decoder.reset()
        self._opened_s = time.monotonic()
        with self._shared.lock:
            self._shared.port_ok = True
            self._shared.error = ""
            self._emit_info(info, pending=True)
        return ser

    def reopened(self, port: Any, now_s: float) -> None:
        pass  # reopen() re-sent the setup; the stream resumes by itself

    def _refused(self, error: str) -> None:
        with self._shared.lock:
            self._shared.port_ok = False
            self._shared.error = error


def open_di149(target: str | None, events: EventLog, **options: Any) -> Di149Input:
    """Factory for ``INPUTS["di149"]``: ``target`` = port path or pyserial URL (None = auto).

    Options: ``di149`` (a Di149Config or its ``[di149]`` TOML table), ``calibration`` (a
    Di149Calibration or a TOML path), ``subject``/``rig_name``/``subjects_dir``/
    ``calibration_dir`` to find a saved calibration, ``rig_file`` (the rig TOML, only named in
    the advice below), and any Di149Config field by name (overrides the config). The target
    overrides ``port``. Other options are ignored.

    With no calibration found, a ``warning`` event names the exact ``xrm-teleop calibrate``
    command that saves one where this lookup will find it (``calibrate_command``).
    """
    from dataclasses import fields, replace

    config = config_option(options, "di149", Di149Config)
    names = {f.name for f in fields(Di149Config)}
    overrides = {k: options.pop(k) for k in list(options) if k in names}
    if target:
        overrides["port"] = target
    if overrides:
        config = replace(config, **overrides)
    calibration = options.pop("calibration", None)
    source = ""
    if calibration is not None and not isinstance(calibration, Di149Calibration):
        source = str(calibration)
        calibration = load_calibration(calibration)
    subject = options.pop("subject", None)
    rig_name = options.pop("rig_name", None)
    subjects_dir = options.pop("subjects_dir", None)
    calibration_dir = options.pop("calibration_dir", None)
    if calibration is None:
        path = find_calibration(subject, rig_name, subjects_dir, calibration_dir)
        if path is not None:
            calibration = load_calibration(path)
            source = str(path)
            events.emit("device_info", f"DI-149 calibration loaded from {path}", path=str(path))
    device = Di149Input(config, events, calibration, calibration_source=source)
    if calibration is None:
        command = calibrate_command(
            device.port,
            subject=subject,
            rig_name=rig_name,
            subjects_dir=subjects_dir,
            calibration_dir=calibration_dir,
            rig_file=options.pop("rig_file", None),
        )
        events.emit(
            "warning",
            f"DI-149 on {device.port} is not calibrated: its centre, range and direction are "
            f"guesses (rest {config.supply_v / 2:g} V, range 0-{config.supply_v:g} V), so the "
            f"arm may drift or move the wrong way. Stop, calibrate it (about a minute): {command}",
            device="di149",
            port=device.port,
            command=command,
        )
    return device


def calibrate_command(
    port: str,
    *,
    subject: str | None = None,
    rig_name: str | None = None,
    subjects_dir: str | Path | None = None,
    calibration_dir: str | Path | None = None,
    rig_file: str | Path | None = None,
) -> str:
    """The ``xrm-teleop calibrate`` line that saves a calibration where this input looks.

    A subject's calibration when there is a subject (as ``find_calibration`` prefers), else the
    rig name's, else the default file every session finds.
    """
    parts = ["xrm-teleop", "calibrate", "--input", f"di149:{port}"]
    if subject:
        parts += ["--subject", subject]
        if subjects_dir is not None and Path(subjects_dir) != Path("subjects"):
            parts += ["--subjects-dir", str(subjects_dir)]
    elif rig_name:
        parts += ["--rig-name", rig_name]
    if not subject and calibration_dir is not None:
        parts += ["--calibration-dir", str(calibration_dir)]
    if rig_file:
        parts += ["--rig", str(rig_file)]
    return shlex.join(parts)
