"""Audio tactors (pygame.mixer): one looping tone per tactor, distinct in pitch and in pan.

Syntacts-style: a listener (or a transducer on the skin) tells tactors apart by pitch and by
side. At init one looping Sound per tactor is built from ``mixer.get_init()`` (the device may
not give us what we asked for), each on its own reserved Channel. A tactor switching on starts
its Sound with ``play(loops=-1)`` and sets the channel volume from the intensity; switching off
stops it. Onset is the mixer's next buffer, so at most ``buffer`` samples (512 = 11.6 ms at
44.1 kHz).
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass

import numpy as np

from xrm_teleop import stops
from xrm_teleop.config import check, check_limits
from xrm_teleop.errors import DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.signals import TACTORS, Cue

N = len(TACTORS)


@dataclass
class AudioConfig:
    """Tones per tactor (shoulder, elbow, wrist, hand)."""

    pitch_hz: tuple[float, float, float, float] = (220.0, 330.0, 495.0, 742.5)  # 3:2 steps
    pan: tuple[float, float, float, float] = (-1.0, -0.35, 0.35, 1.0)  # -1 left .. +1 right
    volume: float = 0.5  # channel volume at intensity 1
    amplitude: float = 0.5  # sample peak, fraction of full scale (headroom for 4 tones)
    frequency_hz: int = 44100
    buffer_samples: int = 512  # mixer buffer: bounds onset latency
    loop_s: float = 0.5  # approximate length of each looping buffer

    def validate(self) -> None:
        check(len(self.pitch_hz) == N, "pitch_hz", f"needs {N} values")
        check(all(20.0 <= f <= 8000.0 for f in self.pitch_hz), "pitch_hz", "must be 20-8000 Hz")
        check(len(set(self.pitch_hz)) == N, "pitch_hz", "each tactor needs a distinct pitch")
        check(all(-1.0 <= p <= 1.0 for p in self.pan), "pan", "must be in -1..1")
        check(0.0 < self.volume <= 1.0, "volume", "must be in (0, 1]")
        check(0.0 < self.amplitude <= 1.0, "amplitude", "must be in (0, 1]")
        check(8000 <= self.frequency_hz <= 192000, "frequency_hz", "must be 8000-192000")
        check(
            64 <= self.buffer_samples <= 512,
            "buffer_samples",
            "must be 64-512 (onset within one buffer)",
        )
        check(0.05 <= self.loop_s <= 5.0, "loop_s", "must be 0.05-5 s")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


def tone_array(
    pitch_hz: float, pan: float, rate_hz: int, size: int, channels: int, loop_s: float, amp: float
) -> tuple[np.ndarray, float]:
    """A seamless looping sine for the mixer's (rate, size, channels); returns (array, actual Hz).

    The loop holds a whole number of cycles, so the pitch is rounded to rate/n; the pan is a
    constant-power law on channels 0/1 (mono mixers get no pan; extra channels stay silent).
    """
    cycles = max(1, round(pitch_hz * loop_s))
    n = max(2, round(rate_hz * cycles / pitch_hz))
    actual = rate_hz * cycles / n
    wave = np.sin(2.0 * np.pi * cycles * np.arange(n) / n)
    bits = abs(size)
    if size < 0:
        full, dtype = 2 ** (bits - 1) - 1, np.dtype(f"int{bits}")
        offset = 0
    elif bits == 32:
        full, dtype, offset = 1.0, np.dtype("float32"), 0  # 32 = float samples
    else:
        full, dtype = 2 ** (bits - 1) - 1, np.dtype(f"uint{bits}")
        offset = 2 ** (bits - 1)
    if channels == 1:
        gains = [1.0]
    else:
        theta = (pan + 1.0) * math.pi / 4.0
        gains = [math.cos(theta), math.sin(theta)] + [0.0] * (channels - 2)
    samples = np.stack([wave * g * amp * full + offset for g in gains], axis=1)
    if dtype.kind != "f":
        samples = np.rint(samples)
    arr = samples.astype(dtype)
    if channels == 1:
        arr = arr[:, 0]
    return np.ascontiguousarray(arr), actual


class AudioRenderer:
    """Renders each tactor as its own tone through pygame.mixer."""

    def __init__(self, config: AudioConfig | None = None, events: EventLog | None = None) -> None:
        self.config = config or AudioConfig()
        self.config.validate()
        self._events = events
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self._pg = pygame
        self._owns_mixer = False
        if not pygame.mixer.get_init():
            try:
                with native_output_to_log("SDL audio"):  # ALSA's notes when there is no card
                    pygame.mixer.init(
                        frequency=self.config.frequency_hz,
                        size=-16,
                        channels=2,
                        buffer=self.config.buffer_samples,
                    )
            except pygame.error as exc:
                raise DeviceError(
                    f"audio: no audio device could be opened ({exc}). Check the sound "
                    "output, set SDL_AUDIODRIVER=dummy for a silent run, or leave 'audio' "
                    "out of --tactors."
                ) from None
            self._owns_mixer = True
        rate, size, channels = pygame.mixer.get_init()
        self.mixer_settings = (rate, size, channels)
        self.actual_pitch_hz: list[float] = []
        self._sounds = []
        for k in range(N):
            arr, actual = tone_array(
                self.config.pitch_hz[k],
                self.config.pan[k],
                rate,
                size,
                channels,
                self.config.loop_s,
                self.config.amplitude,
            )
            self._sounds.append(pygame.sndarray.make_sound(arr))
            self.actual_pitch_hz.append(actual)
        # Reserve N channels so nothing else (UI sounds) can steal a tactor's channel.
        if pygame.mixer.get_num_channels() < N:
            pygame.mixer.set_num_channels(N)
        pygame.mixer.set_reserved(N)
        self.channels = [pygame.mixer.Channel(k) for k in range(N)]
        self._on = [False] * N
        self._volume = [0.0] * N
        self._closed = False
        self._stop_action = stops.register("audio tactors: off", self._silence)

    def render(self, cue: Cue) -> None:
        for k, x in enumerate(cue.intensity):
            level = min(1.0, max(0.0, float(x))) if x == x else 0.0
            ch = self.channels[k]
            if level > 0.0:
                volume = level * self.config.volume
                if not self._on[k]:
                    ch.play(self._sounds[k], loops=-1)
                    self._on[k] = True
                    self._volume[k] = -1.0
                if volume != self._volume[k]:
                    ch.set_volume(volume)
                    self._volume[k] = volume
            elif self._on[k]:
                ch.stop()
                self._on[k] = False

    @property
    def playing(self) -> tuple[bool, ...]:
        """Which tactor tones are sounding (from the mixer, not our bookkeeping)."""
        return tuple(bool(ch.get_busy()) for ch in self.channels)

    def _silence(self) -> None:
        """Every tone off (also the stop registry's action)."""
        for ch in self.channels:
            with contextlib.suppress(Exception):
                ch.stop()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._silence()
        self._stop_action.cancel()
        if self._owns_mixer:
            with contextlib.suppress(Exception):
                self._pg.mixer.quit()
