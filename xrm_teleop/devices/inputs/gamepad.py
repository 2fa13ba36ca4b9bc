"""A gamepad (pygame joystick) as the operator's stick, with hot-plug.

Default mapping (an Xbox-style pad, left stick): pygame axis 0 is + to the right and axis 1
is + toward the operator, so both are inverted: **x = +1 with the stick pushed left** (CCW)
and y = +1 pushed away ("up"). Button 0 (A / cross) = BUTTON_SWITCH, button 1 (B / circle)
= BUTTON_MARK. All of it is configurable in :class:`GamepadConfig`.

Hot-plug: pads are opened on ``JOYDEVICEADDED`` (which carries ``device_index``; SDL also
sends it at init for pads already plugged in) and forgotten on ``JOYDEVICEREMOVED`` (which
carries ``instance_id``), so state is keyed by instance id. ``read`` pumps the joystick
events itself; ``SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS=1`` lets it work without a focused
window. The joystick sits behind the tiny :class:`Joystick` protocol; :class:`FakeJoystick`
and :class:`FakeBackend` stand in for hardware (tests, demos). ``GamepadInput.joystick``
is the live joystick, shared with the rumble tactor renderer.
"""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from xrm_teleop.config import check, check_limits
from xrm_teleop.devices.inputs import LossTracker, config_option, lost_sample, radial_deadzone
from xrm_teleop.errors import DeviceError
from xrm_teleop.events import EventLog
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.signals import BUTTON_MARK, BUTTON_SWITCH, StickSample
from xrm_teleop.sim.stages import InputDefaults

log = logging.getLogger("xrm_teleop.devices.inputs.gamepad")


@dataclass
class GamepadConfig:
    """Which pad, which axes and buttons, and how to shape them."""

    index: int = -1  # device index at open; -1 = the first pad that matches name/guid
    name: str = ""  # case-insensitive substring of the pad's name; "" = any
    guid: str = ""  # exact SDL GUID; "" = any
    x_axis: int = 0
    y_axis: int = 1
    invert_x: bool = True  # pygame axis 0 is + right; we want + left
    invert_y: bool = True  # pygame axis 1 is + down; we want + up
    deadzone: float = 0.15  # radial, scaled
    switch_buttons: tuple[int, ...] = (0,)
    mark_buttons: tuple[int, ...] = (1,)
    require_present: bool = True  # False: start with no pad and wait for one to be plugged in

    def validate(self) -> None:
        check(self.index >= -1, "index", "must be -1 (any) or a device index >= 0")
        check(self.x_axis >= 0, "x_axis", "must be >= 0")
        check(self.y_axis >= 0, "y_axis", "must be >= 0")
        check(self.x_axis != self.y_axis, "y_axis", "must differ from x_axis")
        check(0.0 <= self.deadzone < 1.0, "deadzone", "must be in [0, 1)")
        check(all(b >= 0 for b in self.switch_buttons), "switch_buttons", "must be >= 0")
        check(all(b >= 0 for b in self.mark_buttons), "mark_buttons", "must be >= 0")
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)


class Joystick(Protocol):
    """The part of pygame.joystick.JoystickType the gamepad input and rumble renderer use."""

    def get_axis(self, axis: int, /) -> float: ...
    def get_button(self, button: int, /) -> bool: ...
    def get_numaxes(self) -> int: ...
    def get_numbuttons(self) -> int: ...
    def get_instance_id(self) -> int: ...
    def get_name(self) -> str: ...
    def get_guid(self) -> str: ...
    def rumble(self, low_frequency: float, high_frequency: float, duration: int) -> bool: ...
    def stop_rumble(self) -> None: ...


class Backend(Protocol):
    """Opens joysticks and yields hot-plug events (pygame or a fake)."""

    def count(self) -> int: ...
    def open(self, device_index: int) -> Joystick: ...
    def hotplug_events(self) -> list[tuple[str, int]]:
        """Pending ("added", device_index) / ("removed", instance_id) events."""
        ...


def init_pygame_joystick() -> None:
    """Initialise pygame's event and joystick systems, headless if need be."""
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    with native_output_to_log("SDL"):  # e.g. XDG_RUNTIME_DIR notes on a headless machine
        if not pygame.display.get_init():
            try:
                pygame.display.init()  # events need the video subsystem; no window is opened
            except pygame.error:
                os.environ["SDL_VIDEODRIVER"] = "dummy"  # no display (ssh, CI): events work
                pygame.display.init()
        if not pygame.joystick.get_init():
            pygame.joystick.init()


class PygameBackend:
    """Real joysticks through pygame 2."""

    def __init__(self) -> None:
        init_pygame_joystick()
        import pygame

        self._pg = pygame
        self._types = [
            pygame.JOYAXISMOTION,
            pygame.JOYBALLMOTION,
            pygame.JOYHATMOTION,
            pygame.JOYBUTTONDOWN,
            pygame.JOYBUTTONUP,
            pygame.JOYDEVICEADDED,
            pygame.JOYDEVICEREMOVED,
        ]

    def count(self) -> int:
        return self._pg.joystick.get_count()

    def open(self, device_index: int) -> Joystick:
        return self._pg.joystick.Joystick(device_index)

    def hotplug_events(self) -> list[tuple[str, int]]:
        pg = self._pg
        out = []
        # Take every joystick event (axis/button state is read from the joystick itself), so
        # the queue cannot fill up and drop a later ADDED; other events stay for their owners.
        for ev in pg.event.get(eventtype=self._types):
            if ev.type == pg.JOYDEVICEADDED:
                out.append(("added", ev.device_index))
            elif ev.type == pg.JOYDEVICEREMOVED:
                out.append(("removed", ev.instance_id))
        return out


@dataclass
class FakeJoystick:
    """A stand-in joystick: set ``axes``/``buttons``; ``rumbles`` records rumble calls."""

    instance_id: int = 0
    name: str = "Fake Pad"
    guid: str = "03000000fa4e00000000000000000000"
    axes: list[float] = field(default_factory=lambda: [0.0] * 6)
    buttons: list[bool] = field(default_factory=lambda: [False] * 12)
    rumble_supported: bool = True
    rumbles: list[tuple[float, float, int]] = field(default_factory=list)

    def get_axis(self, axis: int) -> float:
        return self.axes[axis]

    def get_button(self, button: int) -> bool:
        return self.buttons[button]

    def get_numaxes(self) -> int:
        return len(self.axes)

    def get_numbuttons(self) -> int:
        return len(self.buttons)

    def get_instance_id(self) -> int:
        return self.instance_id

    def get_name(self) -> str:
        return self.name

    def get_guid(self) -> str:
        return self.guid

    def rumble(self, low_frequency: float, high_frequency: float, duration: int) -> bool:
        self.rumbles.append((low_frequency, high_frequency, duration))
        return self.rumble_supported

    def stop_rumble(self) -> None:
        self.rumbles.append((0.0, 0.0, 1))


class FakeBackend:
    """Fake pads by device index; hot-plug comes from pygame events posted by the caller.

    ``plug(joy)`` / ``unplug(joy)`` update the device list and post JOYDEVICEADDED /
    JOYDEVICEREMOVED, exactly what SDL does for a real pad, so the pygame event path is used.
    """

    def __init__(self, pads: list[FakeJoystick] | None = None, use_pygame_events: bool = True):
        self.pads: list[FakeJoystick] = list(pads or [])
        self._queue: list[tuple[str, int]] = []
        self._pg: Any = None
        if use_pygame_events:
            init_pygame_joystick()
            import pygame

            self._pg = pygame

    def count(self) -> int:
        return len(self.pads)

    def open(self, device_index: int) -> Joystick:
        try:
            return self.pads[device_index]
        except IndexError:
            raise DeviceError(f"fake gamepad: no device index {device_index}") from None

    def plug(self, joy: FakeJoystick) -> None:
        self.pads.append(joy)
        self._post("added", len(self.pads) - 1)

    def unplug(self, joy: FakeJoystick) -> None:
        self.pads.remove(joy)
        self._post("removed", joy.instance_id)

    def _post(self, kind: str, value: int) -> None:
        pg = self._pg
        if pg is None:
            self._queue.append((kind, value))
        elif kind == "added":
            pg.event.post(pg.event.Event(pg.JOYDEVICEADDED, device_index=value))
        else:
            pg.event.post(pg.event.Event(pg.JOYDEVICEREMOVED, instance_id=value))

    def hotplug_events(self) -> list[tuple[str, int]]:
        pg = self._pg
        if pg is None:
            out, self._queue = self._queue, []
            return out
        out = []
        for ev in pg.event.get(eventtype=[pg.JOYDEVICEADDED, pg.JOYDEVICEREMOVED]):
            if ev.type == pg.JOYDEVICEADDED:
                out.append(("added", ev.device_index))
            else:
                out.append(("removed", ev.instance_id))
        return out


def describe(joy: Joystick) -> str:
    return f"{joy.get_name()!r} (guid {joy.get_guid()}, instance {joy.get_instance_id()})"


class GamepadInput(InputDefaults):
    """The gamepad as an InputSource; reconnects on a matching JOYDEVICEADDED."""

    # read() applies GamepadConfig.deadzone; False on an instance configured with deadzone 0
    applies_deadzone: bool = True

    def __init__(
        self, config: GamepadConfig, events: EventLog, backend: Backend | None = None
    ) -> None:
        config.validate()
        self.config = config
        self.applies_deadzone = config.deadzone > 0.0
        self.events = events
        self.backend: Backend = backend if backend is not None else PygameBackend()
        self._tracker = LossTracker(events, "gamepad")
        self._open: dict[int, Joystick] = {}  # every matching pad seen, by instance id
        self._active: int | None = None  # instance id we read from
        self._closed = False
        self._initial_index = config.index
        for i in range(self.backend.count()):
            self._consider(i)
        if self._active is None and config.require_present:
            raise DeviceError(self._not_found_message())
        self._initial_index = -1  # after open, any matching pad may take over
        if self._active is None:
            self._tracker.mark_lost("no gamepad yet; plug one in")

    @property
    def joystick(self) -> Joystick | None:
        """The live joystick (for rumble), or None while unplugged."""
        return self._open.get(self._active) if self._active is not None else None

    def read(self, now_s: float) -> StickSample:
        """Pump hot-plug events, then the mapped stick; ok=False with x=y=0 if unplugged."""
        if self._closed:
            return lost_sample(now_s, "gamepad closed")
        try:
            for kind, value in self.backend.hotplug_events():
                if kind == "added":
                    self._consider(value)
                else:
                    self._remove(value)
            joy = self.joystick
            if joy is None:
                detail = "gamepad unplugged; plug it back in"
                self._tracker.mark_lost(detail)
                return lost_sample(now_s, detail)
            cfg = self.config
            x = float(joy.get_axis(cfg.x_axis))
            y = float(joy.get_axis(cfg.y_axis))
            buttons = 0
            if any(joy.get_button(b) for b in cfg.switch_buttons):
                buttons |= BUTTON_SWITCH
            if any(joy.get_button(b) for b in cfg.mark_buttons):
                buttons |= BUTTON_MARK
        except Exception as exc:  # a pad vanishing mid-read (pygame.error): stop, don't crash
            detail = f"gamepad read failed: {exc}"
            self._tracker.mark_lost(detail)
            return lost_sample(now_s, detail)
        self._tracker.mark_back(describe(joy))
        x = -x if cfg.invert_x else x
        y = -y if cfg.invert_y else y
        x, y = radial_deadzone(max(-1.0, min(1.0, x)), max(-1.0, min(1.0, y)), cfg.deadzone)
        return StickSample(x, y, buttons, now_s, True, "")

    def close(self) -> None:
        """Forget the pads (pygame closes them at quit); stop any rumble."""
        if self._closed:
            return
        self._closed = True
        for joy in self._open.values():
            with contextlib.suppress(Exception):
                joy.rumble(0.0, 0.0, 1)
        self._open.clear()
        self._active = None

    # -- internals

    def _matches(self, joy: Joystick, device_index: int) -> bool:
        cfg = self.config
        if self._initial_index >= 0 and device_index != self._initial_index:
            return False
        if cfg.name and cfg.name.lower() not in joy.get_name().lower():
            return False
        if cfg.guid and cfg.guid.lower() != joy.get_guid().lower():
            return False
        need = max(self.config.x_axis, self.config.y_axis) + 1
        return joy.get_numaxes() >= need

    def _consider(self, device_index: int) -> None:
        try:
            joy = self.backend.open(device_index)
            instance = joy.get_instance_id()
        except Exception as exc:
            log.warning("gamepad: cannot open device index %s: %s", device_index, exc)
            return
        if instance in self._open:
            return  # SDL's ADDED at init for a pad we opened already
        if not self._matches(joy, device_index):
            log.info("gamepad: ignoring %s (does not match the config)", describe(joy))
            return
        self._open[instance] = joy
        if self._active is None:
            self._active = instance
            log.info("gamepad: using %s", describe(joy))
            self.events.emit("device_info", f"gamepad {describe(joy)}", **_info(joy))

    def _remove(self, instance_id: int) -> None:
        self._open.pop(instance_id, None)
        if instance_id == self._active:
            self._active = next(iter(self._open), None)
            if self._active is None:
                self._tracker.mark_lost("gamepad unplugged; plug it back in", instance=instance_id)

    def _not_found_message(self) -> str:
        n = self.backend.count()
        cfg = self.config
        want = []
        if self._initial_index >= 0:
            want.append(f"index {self._initial_index}")
        if cfg.name:
            want.append(f"name containing {cfg.name!r}")
        if cfg.guid:
            want.append(f"guid {cfg.guid}")
        what = " with " + ", ".join(want) if want else ""
        return (
            f"no gamepad{what} found (pygame sees {n} joystick{'s' if n != 1 else ''}): plug one "
            "in, check it appears in `ls /dev/input/by-id`, and run `xrm-teleop devices` for "
            "the exact --input argument"
        )


def _info(joy: Joystick) -> dict[str, Any]:
    return {
        "name": joy.get_name(),
        "guid": joy.get_guid(),
        "instance_id": joy.get_instance_id(),
        "axes": joy.get_numaxes(),
    }


def open_gamepad(target: str | None, events: EventLog, **options: Any) -> GamepadInput:
    """Factory for ``INPUTS["gamepad"]``: target = device index, GUID (32 hex) or name part.

    Options: ``gamepad`` (a GamepadConfig or its ``[gamepad]`` TOML table), ``backend``, and
    any GamepadConfig field by name (overrides the config). The target overrides
    ``index``/``guid``/``name``. Other options are ignored.
    """
    from dataclasses import fields

    config = config_option(options, "gamepad", GamepadConfig)
    names = {f.name for f in fields(GamepadConfig)}
    overrides = {k: options.pop(k) for k in list(options) if k in names}
    if target:
        t = target.strip()
        if t.isdigit():
            overrides["index"] = int(t)
        elif len(t) == 32 and all(c in "0123456789abcdefABCDEF" for c in t):
            overrides["guid"] = t
        else:
            overrides["name"] = t
    if overrides:
        config = replace(config, **overrides)
    return GamepadInput(config, events, options.pop("backend", None))
