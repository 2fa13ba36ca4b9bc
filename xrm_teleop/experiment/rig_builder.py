"""Opens everything one session's ticks touch: the arm, the learner, the input, the tactors.

The arm is the simulated XRM, or with ``--arm dxl:PORT`` a real one (``devices/arm/``).

Devices open before anything is written, so a session that cannot start leaves no folder
behind; whatever opened before a failure is closed again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop.devices.arm import ARMS, arm_spec, is_real_arm
from xrm_teleop.devices.inputs import INPUTS, RECORDED, SIMULATED_SUBJECT, input_scheme
from xrm_teleop.devices.rig import input_options, tactor_options
from xrm_teleop.devices.spec import DeviceSpec
from xrm_teleop.devices.tactors import live_tactors
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.events import EventLog
from xrm_teleop.experiment.protocol import Protocol
from xrm_teleop.predict.learner import Learner
from xrm_teleop.sim.controller import Controller, ControllerConfig
from xrm_teleop.sim.loop import FastClock, RealTimeClock, Rig
from xrm_teleop.sim.stages import ArmStage, InputSource, TactorRenderer
from xrm_teleop.trial_file import SUFFIX, read_trial_metadata


def is_simulated_subject(input_spec: str | DeviceSpec) -> bool:
    """True when ``--input`` is the simulated subject (``sim[:PROFILE]``, in any case)."""
    spec = input_spec if isinstance(input_spec, DeviceSpec) else DeviceSpec.parse(input_spec)
    return spec.kind == SIMULATED_SUBJECT


def choose_clock(
    clock: str | None, input_spec: str, tactor_spec: str, arm: str = "sim"
) -> FastClock | RealTimeClock:
    """Real time whenever a person or a hardware device is in the loop (``Scheme.live``)."""
    real_arm = is_real_arm(arm)
    if clock == "realtime":
        return RealTimeClock()
    if clock == "fast":
        if real_arm:  # --arm: a real arm (or the bus emulator) lives in real time
            raise ConfigError(
                f"--clock fast with --arm {arm}: a real arm moves in real time; drop "
                "--clock or use --clock realtime"
            )
        return FastClock()
    if clock is not None:
        raise ConfigError(f"--clock {clock!r}: use realtime or fast")
    live = real_arm or input_scheme(input_spec).live or live_tactors(tactor_spec)
    return RealTimeClock() if live else FastClock()


def keep_simulated_profile(profile_path: Path, subject_dir: Path) -> None:
    """Copy the profile a simulated subject ran into its folder (once the rig has opened:
    a start that fails writes nothing)."""
    own = subject_dir / "profile.toml"
    if profile_path.resolve() != own.resolve() and not own.exists():
        shutil.copyfile(profile_path, own)


def recorded_controller_deadzone(input_spec: str) -> float | None:
    """The controller dead zone logged by the session a ``recorded:`` input replays."""
    spec = DeviceSpec.parse(input_spec, "--input")
    if spec.kind != RECORDED or not spec.target:
        return None
    path = Path(spec.target)
    files = sorted(path.glob(f"*{SUFFIX}")) if path.is_dir() else [path]
    for f in files:
        with contextlib.suppress(DataError):
            deadzone = read_trial_metadata(f).controller_deadzone
            if deadzone is not None:
                return deadzone
    return None


def controller_config(
    base: ControllerConfig, input_source: InputSource, input_spec: str
) -> ControllerConfig:
    """The controller's dead zone: 0 under a device's own; a replay's recorded one."""
    cfg = base
    if input_source.applies_deadzone:
        cfg = dataclasses.replace(cfg, deadzone=0.0)  # never two dead zones in a row
    recorded = recorded_controller_deadzone(input_spec)
    if recorded is not None:
        cfg = dataclasses.replace(cfg, deadzone=recorded)
    return cfg


def open_renderers(
    tactor_spec: str,
    events: EventLog,
    input_source: InputSource,
    rig_configs: dict[str, Any],
    protocol: Protocol,
) -> TactorRenderer:
    from xrm_teleop.devices.inputs.gamepad import GamepadInput
    from xrm_teleop.devices.tactors import (
        LaggedRenderer,
        MultiRenderer,
        latency_model,
        open_tactors,
    )

    configs = tactor_options(rig_configs)
    # rumble follows the session's own pad across replugs
    pad = input_source if isinstance(input_source, GamepadInput) else None
    renderers = [open_tactors(tactor_spec, events, gamepad=pad, **configs)]
    skin = input_source.felt_tactors
    if skin is not None:
        # a simulated subject feels the actuators' own lag; real hardware has it physically
        model = latency_model(protocol.actuator, period_s=protocol.arm.period_s)
        renderers.append(LaggedRenderer(skin, model) if model is not None else skin)
    return renderers[0] if len(renderers) == 1 else MultiRenderer(renderers, events)


@dataclasses.dataclass
class RigRequest:
    """What a session asks the rig to be (from its options)."""

    subject: str
    input_spec: str
    tactor_spec: str
    subjects_dir: Path
    subject_dir: Path
    seed: int
    weights: Path | None = None
    view: bool = False
    profile: Path | None = None
    rig_path: Path | None = None  # the rig file, named in the advice devices give
    arm_spec: str = "sim"  # --arm: sim, or dxl:PORT (a real XRM; devices/arm/)
    arm_baud: int | None = None  # --baud (default: the rig file's [arm] baud)


def open_arm(
    request: RigRequest, protocol: Protocol, events: EventLog, rig_configs: dict[str, Any]
) -> ArmStage:
    """``--arm``: the simulated XRM, or a real one (``dxl:PORT``: no physics in this process,
    the bus is the arm)."""
    spec = arm_spec(request.arm_spec)
    if request.view and is_real_arm(spec):
        raise ConfigError(
            f"--view shows the simulated arm; with --arm {request.arm_spec} the arm is real "
            "(`xrm-teleop bus-emulator --gui` shows an emulated one)"
        )
    return spec.open(
        ARMS,
        "--arm",
        events,
        arm_config=protocol.arm,
        servo_config=protocol.servo,
        seed=request.seed,
        gui=request.view,
        rig_arm=rig_configs.get("arm"),
        baud=request.arm_baud,
        period_s=protocol.arm.period_s,
        max_goal_lead_rad=protocol.arm.max_goal_lead_rad,
    )


def open_operator(
    request: RigRequest,
    protocol: Protocol,
    events: EventLog,
    rig_configs: dict[str, Any],
    seeds: np.random.SeedSequence,
) -> InputSource:
    """``--input``: a device a person holds, a replay, or the simulated subject."""
    spec = DeviceSpec.parse(request.input_spec, "--input")
    return spec.open(
        INPUTS,
        "--input",
        events,
        subject=request.subject,
        subjects_dir=Path(request.subjects_dir),
        subject_dir=request.subject_dir,
        rig_file=request.rig_path,
        profile=request.profile,
        subject_seed=int(seeds.spawn(1)[0].generate_state(1)[0]),
        period_s=protocol.arm.period_s,
        **input_options(rig_configs),
    )


@dataclasses.dataclass
class SessionRig(Rig):
    """The rig a session runs: its learner is the concrete GVF it trains, saves with the
    calibration and replays frozen (``predict.learner.Learner``, not just a ``LearnerStage``)."""

    learner: Learner = dataclasses.field(default_factory=Learner)


def build_rig(
    request: RigRequest,
    protocol: Protocol,
    events: EventLog,
    rig_configs: dict[str, Any],
    seeds: np.random.SeedSequence,
) -> SessionRig:
    """Open the arm, learner, input and tactors in that order; on failure close what opened."""
    opened: list[Any] = []
    try:
        arm = open_arm(request, protocol, events, rig_configs)
        opened.append(arm)
        learner = (
            Learner.load(request.weights, protocol.learner)
            if request.weights
            else Learner(protocol.learner)
        )
        source = open_operator(request, protocol, events, rig_configs, seeds)
        opened.append(source)
        tactors = open_renderers(request.tactor_spec, events, source, rig_configs, protocol)
        opened.append(tactors)
        controller = Controller(controller_config(protocol.controller, source, request.input_spec))
        return SessionRig(
            input=source,
            controller=controller,
            arm=arm,
            learner=learner,
            tactors=tactors,
            events=events,
        )
    except BaseException:
        for device in reversed(opened):
            with contextlib.suppress(Exception):
                device.close()
        raise


def close_rig(rig: Rig) -> None:
    """Tactors off first, then the input, then the physics; one failure never skips the rest."""
    for device in (rig.tactors, rig.input, rig.arm):
        with contextlib.suppress(Exception):
            device.close()
