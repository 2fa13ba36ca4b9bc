"""The AX-12 bus emulator served on a pty for one test (shared by the real-arm tests)."""

from __future__ import annotations

import gc
from pathlib import Path

from xrm_teleop.ax12 import (
    TORQUE_ENABLE,
)
from xrm_teleop.devices.arm.config import DxlArmConfig
from xrm_teleop.devices.emulators.dynamixel import AxBusConfig, AxBusEmulator, BusFaults
from xrm_teleop.devices.emulators.serve import Server

# How long the driver waits for each reply in tests that are not about timing: dynamixel-sdk
# waits 2 x the latency timer + 2 ms, so 202 ms instead of the FTDI default's 34 ms. The
# emulator runs in the test's own process, and on a loaded 2-core machine (CI, or the shared
# development machine) the process is sometimes not scheduled for longer than 34 ms; a late
# reply is then a "silent servo" and the test sees a fault nobody injected. Tests of the
# timeouts themselves say their own wait; the bus's timing is measured by `make bench`.
PATIENT_LATENCY_MS = 100.0
PATIENT_RIG = f"[arm]\nlatency_timer_ms = {PATIENT_LATENCY_MS:g}\n"


def patient(port: str, **config) -> DxlArmConfig:
    """The arm's config for ``port``, waiting ``PATIENT_LATENCY_MS`` for replies."""
    return DxlArmConfig(port=port, **{"latency_timer_ms": PATIENT_LATENCY_MS, **config})


def patient_rig(folder: Path) -> Path:
    """A rig file whose [arm] waits ``PATIENT_LATENCY_MS`` for replies (for --rig)."""
    path = folder / "patient-rig.toml"
    path.write_text(PATIENT_RIG)
    return path


class ServedBus:
    """``port`` is the pty a host opens; ``truth`` holds (shoulder Present Position, contact)
    for every physics step, the ground truth a real arm's table cannot have. A context
    manager: the emulator's threads never outlive the test, whatever fails.

    While it serves, the objects the test process already holds are out of the cyclic garbage
    collector's full passes (``gc.freeze``): a full pass holds the GIL, so the emulator's
    threads in this process answer nothing until it ends, and over the whole suite's heap one
    took 0.2-2.5 s on a loaded 2-core machine (17 such pauses in three runs of the bus tests),
    past any reply wait. What the test itself makes is collected as usual.
    """

    def __init__(self, config: AxBusConfig | None = None, faults: BusFaults | None = None,
                 **emulator) -> None:
        gc.freeze()
        self.truth: list[tuple[int, bool]] = []
        try:
            self.emu = AxBusEmulator(
                config, faults, on_step=lambda t, r: self.truth.append((r.position[0], r.contact)),
                **emulator,
            )
        except BaseException:
            gc.unfreeze()
            raise
        self.server = Server(self.emu, name="bus", line_speed=self.emu.set_line_baud)
        self.port = self.server.open_pty()
        self.emu.start()

    def torque(self) -> list[int]:
        return [s.table[TORQUE_ENABLE] for s in self.emu.bus]

    def close(self) -> None:
        self.server.close()
        self.emu.close()
        gc.unfreeze()

    def __enter__(self) -> ServedBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
