"""Dynamixel AX-12A / AX-18A emulation: the joint-mode control law, readings, heat and alarms.

The servo's facts (models, registers, units and every raw-unit conversion) are
``xrm_teleop/ax12.py``; the conversions are re-exported here for the code that has always
imported them from this module. Physics works in radians, rad/s and N*m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from xrm_teleop.ax12 import (
    CONTINUOUS_TORQUE_FRACTION,
    ERR_OVERHEAT,
    ERR_OVERLOAD,
    MODELS,
    RAD_PER_UNIT,
    RAD_S_PER_SPEED_UNIT,
    RPM_PER_SPEED_UNIT,
    ServoModel,
    compliance_slope_units,
    decode_signed,
    encode_signed,
    is_cw,
    load_to_fraction,
    magnitude,
    position_to_rad,
    rad_s_to_speed,
    rad_to_position,
    speed_to_rad_s,
    torque_to_load,
)
from xrm_teleop.config import check
from xrm_teleop.signals import CW_BIT, JOINTS, MAGNITUDE_MASK, JointCommand, ServoReadings

__all__ = [
    "MODELS",
    "RAD_PER_UNIT",
    "RAD_S_PER_SPEED_UNIT",
    "RPM_PER_SPEED_UNIT",
    "SATURATED_FRACTION",
    "ServoBank",
    "ServoConfig",
    "ServoModel",
    "compliance_slope_units",
    "decode_signed",
    "encode_signed",
    "is_cw",
    "load_to_fraction",
    "magnitude",
    "position_to_rad",
    "rad_s_to_speed",
    "rad_to_position",
    "speed_to_rad_s",
    "torque_to_load",
]

# Output at or above this share of the torque cap counts as "cannot be controlled with the set
# maximum torque" (the e-manual's overload condition): the law is saturated.
SATURATED_FRACTION = 0.95


# ---- configuration ---------------------------------------------------------------------------


@dataclass
class ServoConfig:
    """One servo type and its control-table settings.

    Defaults are the AX-12A's factory values, with Moving Speed 0 (= no speed limit: the
    controller integrates the stick into Goal Position at its own speed), except the
    Compliance Slope of the three distal servos (``distal_compliance_slope``): the paper's
    arm "deflecting noticeably" at the walls (its Fig. 4 has the shoulder in bins 11-12 and
    18-20 there) needs them at the e-manual's most compliant step, 128 (docs/xrm-flex.md).
    """

    model: str = "AX-12A"
    torque_limit: int = 1023  # addr 34, 0-1023 fraction of stall torque
    compliance_margin: int = 1  # addr 26/27, position units of dead band around the goal
    # addr 28/29 of the shoulder servo: output reaches the torque cap this many position
    # units past the margin (the factory 32: full torque 9.4 deg past the goal)
    compliance_slope: int = 32
    # addr 28/29 of the elbow, wrist and hand servos, which hold while the stick drives the
    # shoulder. 128 = full torque 37.5 deg past the goal, so a wall pushing on the held joints
    # folds them as the paper's arm did (docs/xrm-flex.md); 32 gives the factory-stiff arm.
    distal_compliance_slope: int = 128
    supply_voltage_v: float = 12.0
    ambient_temperature_c: float = 25.0
    # First-order thermal model: dT/dt = (T_amb + rise*(load fraction)^2 - T) / time constant
    # (copper loss rises with the square of the current). No AX-12 thermal measurement is
    # published (docs/ax12.md, "Heat"): the rise is derived from ROBOTIS's continuous rating
    # (a fifth of stall torque runs indefinitely, so it settles at the Temperature Limit):
    # rise = (limit - ambient) / 0.2^2; 0 = that derivation for the model. The time constant
    # reads the e-manual's "wait 20 minutes to cool" after an overheating shutdown as three
    # time constants.
    thermal_rise_c: float = 0.0
    thermal_time_constant_s: float = 400.0
    # Overload: the output held at the torque cap this long raises the overload error (the
    # e-manual: "the current load cannot be controlled with the set maximum torque"; ROBOTIS
    # staff: "when a high current flows for a few seconds"). 0 = never.
    overload_after_s: float = 3.0
    voltage_sag_v: float = 0.6  # supply droop at full load
    # Sensor noise on Present Load (raw units, Gaussian, seeded) and on Present Speed.
    load_noise_sd: float = 6.0
    speed_noise_sd: float = 1.0
    # Velocity feedback gain of the servo's loop relative to critical damping of the rotor.
    damping_ratio: float = 0.7
    rotor_inertia_kgm2: float = 4.0e-3  # reflected AX-12A rotor, must match urdf/generate.py
    gear_friction_nm: float = 0.06  # Coulomb friction of the 254:1 gearbox (applied in physics)

    def validate(self) -> None:
        check(self.model in MODELS, "model", f"{self.model!r} is not one of {', '.join(MODELS)}")
        check(0 <= self.torque_limit <= 1023, "torque_limit", "must be 0-1023")
        check(0 <= self.compliance_margin <= 255, "compliance_margin", "must be 0-255")
        check(0 <= self.compliance_slope <= 254, "compliance_slope", "must be 0-254")
        check(0 <= self.distal_compliance_slope <= 254, "distal_compliance_slope", "must be 0-254")
        check(self.load_noise_sd >= 0, "load_noise_sd", "must be >= 0")
        check(self.thermal_rise_c >= 0, "thermal_rise_c", "must be >= 0 (0 = from the model)")
        check(self.thermal_time_constant_s > 0, "thermal_time_constant_s", "must be > 0")
        check(self.overload_after_s >= 0, "overload_after_s", "must be >= 0 s (0 = never)")
        check(self.rotor_inertia_kgm2 > 0, "rotor_inertia_kgm2", "must be > 0")
        check(self.gear_friction_nm >= 0, "gear_friction_nm", "must be >= 0")

    @property
    def servo_model(self) -> ServoModel:
        return MODELS[self.model]

    @property
    def stall_rise_c(self) -> float:
        """Steady temperature rise at stall torque (the derivation in the field's comment)."""
        if self.thermal_rise_c:
            return self.thermal_rise_c
        limit = self.servo_model.temperature_limit_c
        return (limit - self.ambient_temperature_c) / CONTINUOUS_TORQUE_FRACTION**2


@dataclass
class ServoBank:
    """The four servos' registers and their joint-mode control law.

    ``control_torques`` runs once per physics substep (the arm calls it); ``read`` runs
    once per control tick and produces what a READ of the Present registers returns.
    """

    config: ServoConfig = field(default_factory=ServoConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        cfg = self.config
        model = cfg.servo_model
        n = len(JOINTS)
        self.model = model
        self.rng = np.random.default_rng(self.seed)
        self._noise: list[list[float]] = []
        self._noise_row = 0
        self.goal_rad = [0.0] * n
        self.goal_velocity = [0.0] * n  # rad/s the goal is moving at (velocity feedforward)
        self.torque_limit = [cfg.torque_limit] * n
        self.temperature_c = [cfg.ambient_temperature_c] * n
        self.temperature_limit_c = [model.temperature_limit_c] * n  # address 11
        self._rise = cfg.stall_rise_c
        self.saturated_s = [0.0] * n  # how long each output has been held at its cap
        self.alarms = [0] * n  # ERR_OVERLOAD / ERR_OVERHEAT a real servo would report now
        self.onsets = [0] * n  # the bits of ``alarms`` that began at the last read
        self.new_alarms = 0  # any joint's onsets, one int: cheap to test every tick
        self._stall = model.stall_torque_nm
        self._max_speed = model.no_load_speed_rad_s
        self._cap = [self._stall * tl / 1023.0 for tl in self.torque_limit]
        self._inv_max_speed = 1.0 / self._max_speed
        # per-joint registers (all start from the config): Moving Speed 0 = no speed limit
        self.moving_speed = [0] * n
        self._speed_cap = [self._max_speed] * n
        self.compliance: list[tuple[int, int]] = [(0, 0)] * n
        self._kps = [0.0] * n  # N*m/rad: full torque one slope past the margin
        self._kds = [0.0] * n
        self._margins = [0.0] * n
        # the law's inputs per joint, kept in place between substeps and refreshed by the
        # register writes below (set_goal, set_torque_limit, set_compliance)
        idle = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._law: list[tuple[float, float, float, float, float, float]] = [idle] * n
        for j in range(n):
            slope = cfg.compliance_slope if j == 0 else cfg.distal_compliance_slope
            self.set_compliance(j, cfg.compliance_margin, slope)

    # -- commands (what a host would WRITE) --
    def set_torque_limit(self, joint: int, raw: int) -> None:
        self.torque_limit[joint] = min(1023, max(0, int(raw)))
        self._cap[joint] = self._stall * self.torque_limit[joint] / 1023.0
        self._refresh_law(joint)

    def set_moving_speed(self, joint: int, raw: int) -> None:
        """Moving Speed (addr 32, joint mode): ~0.111 rpm per unit, 0 = the motor's maximum."""
        raw = min(1023, max(0, int(raw)))
        self.moving_speed[joint] = raw
        limit = raw * RAD_S_PER_SPEED_UNIT if raw else self._max_speed
        self._speed_cap[joint] = min(limit, self._max_speed)

    def set_compliance(
        self, joint: int, margin: int | None = None, slope: int | None = None
    ) -> None:
        """CW/CCW Compliance Margin (addr 26/27, position units) and Slope (addr 28/29)."""
        old_margin, old_slope = self.compliance[joint]
        margin = old_margin if margin is None else min(255, max(0, int(margin)))
        slope = old_slope if slope is None else min(254, max(0, int(slope)))
        self.compliance[joint] = (margin, slope)
        self._margins[joint] = margin * RAD_PER_UNIT
        kp = self._stall / (compliance_slope_units(slope) * RAD_PER_UNIT)
        self._kps[joint] = kp
        self._kds[joint] = (
            2.0 * self.config.damping_ratio * math.sqrt(kp * self.config.rotor_inertia_kgm2)
        )
        self._refresh_law(joint)

    def _refresh_law(self, joint: int) -> None:
        self._law[joint] = (
            self.goal_rad[joint],
            self.goal_velocity[joint],
            self._cap[joint],
            self._kps[joint],
            self._kds[joint],
            self._margins[joint],
        )

    def reseed(self, seed: int) -> None:
        """Restart the sensor-noise stream (per task, so one task re-simulates on its own)."""
        self.rng = np.random.default_rng(seed)
        self._noise = []
        self._noise_row = 0

    def set_goal(self, joint: int, goal_rad: float, velocity_rad_s: float = 0.0) -> None:
        lim = position_to_rad(1023)
        self.goal_rad[joint] = min(lim, max(-lim, goal_rad))
        self.goal_velocity[joint] = velocity_rad_s
        self._refresh_law(joint)

    def hold(self, positions_rad: list[float] | tuple[float, ...]) -> None:
        for j, q in enumerate(positions_rad):
            self.set_goal(j, q)

    def apply(
        self,
        command: JointCommand,
        q: tuple[float, ...] | list[float],
        dt: float,
        max_lead_rad: float,
    ) -> None:
        """Integrate the active joint's velocity command into its Goal Position.

        The goal may lead the measured position by at most ``max_lead_rad`` so that pushing
        against a wall saturates the load but releasing the stick does not leave the servo
        straining towards a far-away goal. Released stick -> goal = present position (hold).
        """
        j = command.active_joint
        v = command.velocity_rad_s
        if v == 0.0:
            if self.goal_velocity[j] != 0.0:
                self.set_goal(j, q[j])
            return
        cap = self._speed_cap[j]
        v = max(-cap, min(cap, v))
        goal = self.goal_rad[j] + v * dt
        goal = min(q[j] + max_lead_rad, max(q[j] - max_lead_rad, goal))
        self.set_goal(j, goal, v)

    # -- the joint-mode law, per substep --
    def control_torques(self, states: tuple | list) -> list[float]:
        """Motor torque (N*m) per joint from PyBullet joint states (q, qd, ...): the AX-12 law.

        No output within the compliance margin, output rising with the position error
        across the slope (plus velocity feedback towards the goal's own velocity), capped
        at Torque Limit x stall torque and falling linearly to zero at the no-load speed
        in the direction of motion (a DC motor's torque-speed line). Runs every substep,
        from the inputs the register writes keep in place (write registers through the
        ``set_*`` methods, not into ``goal_rad`` and the other lists).
        """
        inv_max = self._inv_max_speed
        out = []
        for state, (goal, goal_v, cap, kp, kd, margin) in zip(states, self._law):
            w = state[1]
            err = goal - state[0]
            if err > margin:
                err -= margin
            elif err < -margin:
                err += margin
            else:
                err = 0.0
            tau = kp * err + kd * (goal_v - w)
            if tau * w > 0.0:
                f = 1.0 - (w if w > 0.0 else -w) * inv_max
                cap = cap * f if f > 0.0 else 0.0
            out.append(cap if tau > cap else (-cap if tau < -cap else tau))
        return out

    # -- readings, per tick --
    def read(
        self,
        q: tuple[float, ...],
        qd: tuple[float, ...],
        torque_nm: tuple[float, ...],
        dt: float,
        contact: bool,
    ) -> ServoReadings:
        """Present registers for this tick, with seeded sensor noise and 10-bit quantisation."""
        cfg = self.config
        if self._noise_row >= len(self._noise):
            # noise drawn in blocks: one Generator call per 256 ticks instead of one per tick
            self._noise = self.rng.standard_normal((256, 8)).tolist()
            self._noise_row = 0
        noise = self._noise[self._noise_row]
        self._noise_row += 1
        load_sd, speed_sd = cfg.load_noise_sd, cfg.speed_noise_sd * RAD_S_PER_SPEED_UNIT
        inv_stall = 1.0 / self._stall
        thermal = dt / cfg.thermal_time_constant_s
        rise, ambient = self._rise, cfg.ambient_temperature_c
        compliance = self.compliance
        supply, sag = cfg.supply_voltage_v, cfg.voltage_sag_v
        temps, goals = self.temperature_c, self.goal_rad
        # rad_to_position / encode_signed inlined (same arithmetic): this runs every tick.
        rad_per_unit, speed_unit = RAD_PER_UNIT, RAD_S_PER_SPEED_UNIT
        mask, cw = MAGNITUDE_MASK, CW_BIT
        position, speed, load, temp, volt, moving, goal = [], [], [], [], [], [], []
        caps, saturated, alarms, onsets = self._cap, self.saturated_s, self.alarms, self.onsets
        overload_after = cfg.overload_after_s
        new_alarms = 0
        for j in range(4):
            pos_raw = round(512 + q[j] / rad_per_unit)
            pos_raw = 1023 if pos_raw > 1023 else (0 if pos_raw < 0 else pos_raw)
            position.append(pos_raw)
            w = qd[j]
            cap = caps[j]
            # torque off: no output, so no load and no drive noise (Present Load is inferred
            # from the output); Present Speed is the horn's motion
            units = (w + (noise[4 + j] * speed_sd if cap else 0.0)) / speed_unit
            m = round(units if units >= 0 else -units)
            if m > mask:
                m = mask
            speed.append(m | cw if units < 0 and m else m)
            frac = torque_nm[j] * inv_stall
            # noise perturbs the magnitude and keeps the sign of the drive
            mag = abs(frac) * 1023.0 + (noise[j] * load_sd if cap else 0.0)
            if mag > 0.0:
                m = round(mag)
                if m > mask:
                    m = mask
                load.append(m | cw if frac < 0.0 and m else m)
            else:
                load.append(0)
            temps[j] += (ambient + rise * frac * frac - temps[j]) * thermal
            temp.append(int(temps[j] + 0.5))
            if cap and abs(torque_nm[j]) >= SATURATED_FRACTION * cap:
                saturated[j] += dt
            else:
                saturated[j] = 0.0
            bits = ERR_OVERLOAD if overload_after and saturated[j] >= overload_after else 0
            if temp[j] > self.temperature_limit_c[j]:
                bits |= ERR_OVERHEAT
            onsets[j] = bits & ~alarms[j]
            new_alarms |= onsets[j]
            alarms[j] = bits
            volt.append(int((supply - sag * abs(frac)) * 10 + 0.5))
            goal_raw = round(512 + goals[j] / rad_per_unit)
            goal_raw = 1023 if goal_raw > 1023 else (0 if goal_raw < 0 else goal_raw)
            goal.append(goal_raw)
            # Moving: the goal not reached (beyond the margin) or the horn moving, by its own
            # power only: with torque off it is 0 (docs/ax12.md, "Moving")
            off_goal = abs(goal_raw - pos_raw) > compliance[j][0]
            moving.append(bool(cap) and (off_goal or abs(w) > 0.05))
        self.new_alarms = new_alarms
        # positional, in signals.ServoReadings field order (cheaper than keywords per tick)
        return ServoReadings(
            tuple(position),
            tuple(speed),
            tuple(load),
            tuple(volt),  # voltage
            tuple(temp),  # temperature
            tuple(moving),
            tuple(goal),
            contact,
            tuple(torque_nm),
        )
