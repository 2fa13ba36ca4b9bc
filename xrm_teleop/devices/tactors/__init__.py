"""Tactor renderers: turn a Cue (four intensities 0-1) into something a subject feels or hears.

The contract is ``TactorRenderer``: ``render(cue)`` once per control tick (50 ms), right after
``policy.step``; ``close()`` once, which must leave every actuator off. ``render`` should not
block the tick for long and should not raise for a device that went away mid-trial (report
it through the EventLog instead).

``open_tactors("audio,rumble,sleeve:/dev/ttyACM0", events)`` builds renderers by kind from
``RENDERERS`` (the one table of them, ``devices.spec.Scheme`` entries; kinds in any case) and
fans out with ``MultiRenderer`` when there are several. Kinds: ``none``, ``audio``,
``rumble``, ``sleeve[:URL]`` (URL is any pyserial URL; ``sleeve`` alone uses
SleeveConfig.url).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from xrm_teleop.devices.spec import DeviceSpec, Scheme, parse_list
from xrm_teleop.devices.tactors.latency import (
    ActuatorModel,
    LaggedRenderer,
    LatencyConfig,
    latency_model,
)
from xrm_teleop.events import EventLog
from xrm_teleop.signals import Cue
from xrm_teleop.sim.stages import NullRenderer, TactorRenderer

if TYPE_CHECKING:  # the renderer modules import pygame/pyserial; only their types are needed
    from xrm_teleop.devices.inputs.gamepad import Joystick
    from xrm_teleop.devices.tactors.audio import AudioConfig
    from xrm_teleop.devices.tactors.rumble import PadSource, RumbleConfig
    from xrm_teleop.devices.tactors.sleeve import SleeveConfig


class MultiRenderer:
    """Fans one cue out to several renderers; a failing renderer never stops the others.

    A renderer that raises is reported once ("device_error") and still offered later cues, so
    one that recovers by itself carries on.
    """

    def __init__(self, renderers: Sequence[TactorRenderer], events: EventLog | None = None) -> None:
        self.renderers = list(renderers)
        self._events = events
        self.failures = [0] * len(self.renderers)

    def render(self, cue: Cue) -> None:
        for i, r in enumerate(self.renderers):
            try:
                r.render(cue)
            except Exception as exc:
                self.failures[i] += 1
                if self.failures[i] == 1:
                    self._report(r, "render", exc)

    def close(self) -> None:
        for r in self.renderers:
            try:
                r.close()
            except Exception as exc:
                self._report(r, "close", exc)

    def _report(self, r: TactorRenderer, what: str, exc: Exception) -> None:
        if self._events is not None:
            with contextlib.suppress(Exception):
                self._events.emit(
                    "device_error",
                    f"tactor renderer {type(r).__name__} failed in {what}: {exc}; the others go on",
                    renderer=type(r).__name__,
                    error=repr(exc),
                )


def _open_none(arg: str | None, events: EventLog, opts: dict[str, Any]) -> TactorRenderer:
    return NullRenderer(history=bool(opts.get("history", False)))


def _open_audio(arg: str | None, events: EventLog, opts: dict[str, Any]) -> TactorRenderer:
    from xrm_teleop.devices.tactors.audio import AudioRenderer

    return AudioRenderer(opts.get("audio"), events)


def _open_rumble(arg: str | None, events: EventLog, opts: dict[str, Any]) -> TactorRenderer:
    from xrm_teleop.devices.tactors.rumble import RumbleRenderer, open_first_joystick

    if opts["gamepad"] is not None:
        return RumbleRenderer(events=events, config=opts.get("rumble"), source=opts["gamepad"])
    return RumbleRenderer(opts["pad"] or open_first_joystick(), events, opts.get("rumble"))


def _open_sleeve(arg: str | None, events: EventLog, opts: dict[str, Any]) -> TactorRenderer:
    import dataclasses

    from xrm_teleop.devices.tactors.sleeve import SleeveConfig, SleeveRenderer

    cfg = opts.get("sleeve") or SleeveConfig()
    if arg:
        cfg = dataclasses.replace(cfg, url=arg)
    return SleeveRenderer(cfg, events)


# Scheme.open here is (target, events, opts): the options of ``open_tactors`` as one dict.
RENDERERS: dict[str, Scheme[TactorRenderer]] = {
    "none": Scheme(_open_none, "none", live=False, target="none"),
    "audio": Scheme(_open_audio, "audio", target="none"),
    "rumble": Scheme(_open_rumble, "rumble", target="none"),
    "sleeve": Scheme(_open_sleeve, "sleeve[:URL]"),
}
TACTOR_HINT = "sleeve takes :URL, e.g. sleeve:/dev/ttyACM0"


def parse_spec(spec: str | Sequence[DeviceSpec]) -> list[DeviceSpec]:
    """``"audio,Sleeve:socket://h:1"`` -> the renderers' specs, each a known kind, at most once.

    Only the first ':' of an entry splits its kind from its target, so URLs keep theirs.
    """
    specs = parse_list(spec, "--tactors") if isinstance(spec, str) else list(spec)
    for s in specs:
        s.scheme(RENDERERS, "--tactors", TACTOR_HINT)
    return specs


def leaf_renderers(renderer: TactorRenderer) -> list[TactorRenderer]:
    """The renderers that do the work behind ``renderer`` (through fan-outs and lag models)."""
    inner = getattr(renderer, "renderers", None)  # MultiRenderer
    if inner is not None:
        return [leaf for r in inner for leaf in leaf_renderers(r)]
    if isinstance(renderer, LaggedRenderer):
        return leaf_renderers(renderer.inner)
    return [renderer]


def describe_renderers(renderer: TactorRenderer) -> list[str]:
    """What each renderer behind ``renderer`` gives the subject, one line each; [] if nothing.

    A renderer says so itself with a ``description`` attribute (the audio renderer names its
    SDL driver); the sleeve and rumble are named from their settings.
    """
    lines = []
    for leaf in leaf_renderers(renderer):
        description = getattr(leaf, "description", None)
        name = type(leaf).__name__
        if isinstance(leaf, NullRenderer):
            continue
        if isinstance(description, str):
            lines.append(description)
        elif name == "SleeveRenderer":
            lines.append(f"sleeve {leaf.config.url}")  # type: ignore[attr-defined]
        elif name == "RumbleRenderer":
            lines.append("gamepad rumble")
        elif name == "Skin":
            lines.append("the simulated subject's skin")
        else:
            lines.append(name)
    return lines


def live_tactors(spec: str | Sequence[DeviceSpec]) -> bool:
    """True when a renderer in ``spec`` is hardware a person feels or hears (audio, rumble,
    the sleeve): the session then runs in real time."""
    return any(RENDERERS[s.kind].live for s in parse_spec(spec))


def open_tactors(
    spec: str | Sequence[DeviceSpec],
    events: EventLog,
    *,
    gamepad: PadSource | None = None,
    pad: Joystick | None = None,
    audio: AudioConfig | None = None,
    rumble: RumbleConfig | None = None,
    sleeve: SleeveConfig | None = None,
    latency: str | LatencyConfig | ActuatorModel | None = None,
    history: bool = False,
) -> TactorRenderer:
    """Open the renderers named in ``spec`` ("audio,rumble,sleeve[:URL],none").

    For "rumble": ``gamepad``, the gamepad input the operator holds (its live pad rumbles,
    across replugs), or ``pad``, one joystick; with neither, the first pad is opened.
    audio/rumble/sleeve: AudioConfig / RumbleConfig / SleeveConfig overrides.
    latency: "erm", "lra", a LatencyConfig or an ActuatorModel to simulate actuator lag
    (default: ideal tactors). history: the "none" renderer keeps every cue.
    If one renderer fails to open, those already opened are closed and the error propagates
    (DeviceError or ConfigError: the caller decides whether to go on without it).
    """
    if gamepad is not None and pad is not None:
        raise ValueError("open_tactors: give gamepad= or pad=, not both")
    entries = parse_spec(spec)
    opts = {
        "gamepad": gamepad,
        "pad": pad,
        "audio": audio,
        "rumble": rumble,
        "sleeve": sleeve,
        "history": history,
    }
    opened: list[TactorRenderer] = []
    try:
        for entry in entries:
            opened.append(RENDERERS[entry.kind].open(entry.target, events, opts))
    except BaseException:
        for r in opened:
            with contextlib.suppress(Exception):
                r.close()
        raise
    result: TactorRenderer = opened[0] if len(opened) == 1 else MultiRenderer(opened, events)
    model = latency if isinstance(latency, ActuatorModel) else latency_model(latency)
    if model is not None:
        result = LaggedRenderer(result, model)
    return result


__all__ = [
    "RENDERERS",
    "ActuatorModel",
    "LaggedRenderer",
    "LatencyConfig",
    "MultiRenderer",
    "describe_renderers",
    "leaf_renderers",
    "latency_model",
    "live_tactors",
    "open_tactors",
    "parse_spec",
]
