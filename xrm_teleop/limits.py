"""The range of every number in every config: what a real rig could need, and no more.

A huge finite value defeats a safety limit as surely as ``inf`` does (a stale timeout of 1e9 s
lets a stalled stick drive the arm at full command for as long as the stall lasts), so every
duration and limit has an upper bound as well as a lower one. ``config.from_mapping`` checks
each number against this table whichever file it comes from (rig, protocol, profile,
calibration), ``Protocol.validate`` checks a protocol changed in code, and the device
configs check themselves. The tables in ``docs/config/`` are printed from this one
(``python -m scripts.config_limits --write``; a test fails when they differ).

Keys are config class names (unique across the package; a test checks every number of every
config has a row here and every row names a real field). Tuples and tables of numbers are
checked element by element; ``None`` (an optional number left unset) is not checked.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Limit:
    """``lo <= value <= hi``, with ``<`` at an open end; ``why`` says where the bounds come from."""

    lo: float
    hi: float
    unit: str = ""
    why: str = ""
    lo_open: bool = False
    hi_open: bool = False

    def admits(self, value: float) -> bool:
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def range_text(self) -> str:
        """``0 < x <= 5 s``: the range as a message and the docs' tables give it."""
        unit = f" {self.unit}" if self.unit else ""
        low = "<" if self.lo_open else "<="
        high = "<" if self.hi_open else "<="
        return f"{fmt(self.lo)} {low} x {high} {fmt(self.hi)}{unit}"


def fmt(number: float) -> str:
    """A bound as people write it: 14400, 0.2, 1e+07, 9223372036854775807."""
    if isinstance(number, int):
        return str(number)
    if number.is_integer() and abs(number) < 1e7:
        return str(int(number))
    return f"{number:g}"


def _l(
    lo: float,
    hi: float,
    unit: str = "",
    why: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Limit:
    return Limit(lo, hi, unit, why, lo_open, hi_open)


def _pos(hi: float, unit: str = "", why: str = "") -> Limit:
    """``0 < value <= hi``."""
    return Limit(0, hi, unit, why, lo_open=True)


_RAW = "raw position units of the 0-1023 travel"
_REG = "an AX-12 register's range"
_USB_ID = _l(0, 0xFFFF, "", "a USB id is 16 bits")
_SERIAL_BAUD = _l(1, 4_000_000, "baud", "the fastest USB-serial bridges")
_TACTOR_SIGNAL = "above any Present Load (1023) and any prediction of a learner with gamma <= 0.999"
_GVF_MAX = 1e7
_DEADZONE = Limit(0, 0.95, "of full deflection", "a dead zone of the whole travel stops the arm")

# Class name -> field -> its range. Grouped as the files that set them (docs/config/*.md).
LIMITS: dict[str, dict[str, Limit]] = {
    # ---- the rig file (devices/rig.py) ----------------------------------------------------
    "GamepadConfig": {
        "index": _l(-1, 63, "", "-1 = the first matching pad; SDL numbers pads from 0"),
        "x_axis": _l(0, 63, "", "pads report a few axes; SDL allows no more than this many"),
        "y_axis": _l(0, 63, "", "as x_axis"),
        "deadzone": _DEADZONE,
        "switch_buttons": _l(0, 127, "button index", "SDL button indices"),
        "mark_buttons": _l(0, 127, "button index", "SDL button indices"),
    },
    "Di149Config": {
        "vendor_id": _USB_ID,
        "product_id": _l(-1, 0xFFFF, "", "-1 = any product; a USB id is 16 bits"),
        "baudrate": _SERIAL_BAUD,
        "y_channel": _l(0, 7, "analog channel", "the DI-149 has 8 analog inputs"),
        "x_channel": _l(0, 7, "analog channel", "the DI-149 has 8 analog inputs"),
        "button_channel": _l(0, 7, "", "a DI bit 0-3 (digital) or analog channel 0-7"),
        "button_threshold_v": _l(-10, 10, "V", "the DI-149's +-10 V input range"),
        "scan_rate_hz": _pos(10_000, "Hz", "750 kHz / the smallest srate (75)"),
        "srate_constant_hz": _pos(1e7, "Hz", "the unconfirmed constant is 750 kHz"),
        "counts_full_scale": _l(1, 32768, "counts", "a 16-bit word at most"),
        "full_scale_v": _pos(10, "V", "the DI-149's +-10 V input range"),
        "supply_v": _pos(10, "V", "the stick's supply must stay inside the +-10 V input range"),
        "deadzone": _DEADZONE,
        "stale_s": _pos(
            1.0, "s", "the arm runs on the last command this long after a stall (20 ticks)"
        ),
        "reply_timeout_s": _pos(10, "s", "the unit echoes a command within milliseconds"),
        "reopen_interval_s": _pos(60, "s", "a replugged unit is found within a minute"),
    },
    "KeyboardConfig": {
        "window_size": _l(1, 8192, "px", "a window on any screen"),
        "repeat_hold_s": _pos(
            1.0, "s", "the stick stays deflected this long after the last key repeat"
        ),
        "first_hold_s": _pos(2.0, "s", "the stick stays deflected this long after a key press"),
    },
    "SleeveConfig": {
        "baudrate": _SERIAL_BAUD,
        "wd_ms": _l(50, 2000, "ms", "the TSP/1 firmware's watchdog range"),
        "pwm_hz": _l(0, 65535, "Hz", "a 16-bit protocol field; 0 = firmware default"),
        "dur_ms": _l(0, 65535, "ms", "a 16-bit protocol field; 0 = hold"),
        "hello_timeout_s": _pos(30, "s", "an Arduino boots in 1-2 s; the session waits this long"),
        "ping_interval_s": _pos(5, "s", "a lost sleeve must be noticed within seconds"),
        "lost_after_s": _pos(10, "s", "the subject feels nothing this long before it is reported"),
        "reconnect_interval_s": _pos(60, "s", "a replugged sleeve is found within a minute"),
        "write_timeout_s": _pos(1, "s", "a stuck port holds a tick this long (a tick is 50 ms)"),
        "nak_window_s": _pos(60, "s", "the window the failing status is judged over"),
        "fail_naks": _l(1, 10_000, "NAKs"),
        "fail_fraction": _l(0, 1, "of frames", "a fraction", lo_open=True),
    },
    "AudioConfig": {
        "pitch_hz": _l(20, 8000, "Hz", "audible, and below the Nyquist rate of 16 kHz audio"),
        "pan": _l(-1, 1, "", "-1 left .. +1 right"),
        "volume": _l(0, 1, "", "a mixer volume", lo_open=True),
        "amplitude": _l(0, 1, "of full scale", "a sample peak", lo_open=True),
        "frequency_hz": _l(8000, 192_000, "Hz", "sample rates sound cards offer"),
        "buffer_samples": _l(64, 512, "samples", "onset latency within one buffer"),
        "loop_s": _l(0.05, 5, "s", "a looping tone buffer"),
    },
    "RumbleConfig": {
        "duration_ms": _l(1, 2000, "ms", "a pad keeps rumbling this long if the host stops"),
        "refresh_ms": _l(1, 1999, "ms", "below duration_ms so the effect never lapses"),
        "gain": _l(0, 1, "", "a motor strength", lo_open=True),
    },
    "DxlArmConfig": {
        "baud": _l(9600, 1_000_000, "baud", "the rates an AX servo and dynamixel-sdk share"),
        "torque_limit": _l(0, 1023, "raw", _REG),
        "compliance_margin": _l(0, 255, "raw", _REG),
        "compliance_slope": _l(1, 254, "raw", _REG),
        "distal_compliance_slope": _l(1, 254, "raw", _REG),
        "max_speed": _l(1, 1023, "Moving Speed units", _REG),
        "reset_speed": _l(1, 1023, "Moving Speed units", _REG),
        "reset_timeout_s": _pos(
            60, "s", "the arm crosses its travel at reset speed in ~3 s; longer is a fault"
        ),
        "start_pose": _l(0, 1023, "raw", _RAW),
        "latency_timer_ms": _l(1, 255, "ms", "the FTDI latency timer's range"),
        "slow_every_ticks": _l(1, 1200, "ticks", "voltage and temperature at least once a minute"),
        "lost_after_ticks": _l(
            1, 20, "ticks", "a silent servo with torque on is stopped within 1 s"
        ),
    },
    "JointServo": {
        "id": _l(0, 252, "", "Dynamixel Protocol 1.0 IDs (253 and 254 are reserved)"),
        "safe_range": _l(0, 1023, "raw", _RAW),
    },
    # ---- the protocol file (experiment/protocol.py) ------------------------------------------
    "TaskSpec": {
        "duration_s": _pos(14_400, "s", "4 h: a long study session (the paper's tasks are 5 min)"),
        "threshold": _l(0, _GVF_MAX, "load or prediction", _TACTOR_SIGNAL),
    },
    "CalibrationConfig": {
        "k": _pos(100, "sd", "mean + k sd; beyond this the tactor never comes on"),
        "quantile": _l(0.5, 1, "", "a quantile of the noise sample", hi_open=True),
        "factor": _pos(100, "", "factor x the quantile; beyond this the tactor never comes on"),
        "free_space_margin": _l(0, 1023, "raw", _RAW),
        "min_samples": _l(2, 1_000_000, "samples", "a 4-hour training task has 288 000 ticks"),
    },
    "SwitchCue": {
        "duration_s": _pos(2, "s", "a short buzz on the newly active joint"),
        "intensity": _l(0, 1, "", "a tactor intensity", lo_open=True),
    },
    "LatencyConfig": {
        "rise_s": _l(0, 2, "s", "measured ERMs take 0.05-0.1 s"),
        "fall_s": _l(0, 2, "s", "measured ERMs take 0.05-0.1 s"),
        "delay_s": _l(0, 2, "s", "measured ERMs take 0.05-0.1 s"),
        "period_s": _l(0.001, 1, "s", "the control tick (ArmConfig.period_s)"),
    },
    "LearnerConfig": {
        "n_bins": _l(1, 65536, "bins", "at most position_units"),
        "position_units": _l(1, 65536, "raw", "1024 for an AX-12"),
        "speed_deadband": _l(0, 1023, "raw", _REG),
        "alpha": _l(0, 1, "", "beyond 1 the TD update overshoots and diverges"),
        "gamma": _l(0, 0.999, "", "a horizon of at most 1000 ticks (50 s)"),
        "lambda_": _l(0, 1, "", "a trace decay"),
    },
    "ArmConfig": {
        "period_s": _l(0.001, 1, "s", "the control tick (the paper's is 50 ms)"),
        "substeps": _l(1, 1000, "substeps", "physics substeps per tick"),
        "gravity": _l(-100, 100, "m/s^2", "about 10 times Earth's either way"),
        "start_pose": _l(0, 1023, "raw", _RAW),
        "max_goal_lead_rad": _l(0, 3.2, "rad", "half a turn", lo_open=True),
    },
    "EngineSettings": {
        "solver_iterations": _l(1, 1000, "iterations", "PyBullet's default is 50"),
        "residual_threshold": _l(0, 1, ""),
        "contact_erp": _l(0, 1, "", "an error reduction fraction"),
        "global_cfm": _l(0, 1, "", "constraint force mixing; 0 = rigid contact"),
        "contact_breaking_threshold_m": _l(0, 0.1, "m", lo_open=True),
        "collision_margin_m": _l(0, 0.01, "m", "PyBullet's is 1 mm"),
    },
    "ServoConfig": {
        "torque_limit": _l(0, 1023, "raw", _REG),
        "compliance_margin": _l(0, 255, "raw", _REG),
        "compliance_slope": _l(1, 254, "raw", _REG),
        "distal_compliance_slope": _l(1, 254, "raw", _REG),
        "supply_voltage_v": _l(5, 20, "V", "the servos' rated 9-12 V, with room either side"),
        "ambient_temperature_c": _l(-40, 80, "degC", "the servo's storage range"),
        "thermal_rise_c": _l(0, 200, "degC", "the overheating limit is 70-80 degC"),
        "thermal_time_constant_s": _pos(86_400, "s", "a day"),
        "overload_after_s": _l(0, 3600, "s", "0 = never; a servo held at its cap for an hour"),
        "voltage_sag_v": _l(0, 10, "V", "below the supply"),
        "load_noise_sd": _l(0, 1023, "raw", "the Present Load range"),
        "speed_noise_sd": _l(0, 1023, "raw", "the Present Speed range"),
        "damping_ratio": _l(0, 10, "", "of critical damping"),
        "rotor_inertia_kgm2": _pos(1, "kg m^2", "the AX-12A's reflected rotor is 0.004"),
        "gear_friction_nm": _l(0, 10, "N m", "above the stall torque of any AX servo"),
    },
    "ControllerConfig": {
        "deadzone": _DEADZONE,
        "max_speed_rad_s": _pos(10.2, "rad/s", "the AX-18A's no-load speed (97 rpm)"),
        "switch_threshold": _l(0, 1, "of full deflection", lo_open=True),
        "switch_rearm": _l(0, 1, "of full deflection", lo_open=True),
        "joints": _l(0, 3, "joint index", "shoulder, elbow, wrist, hand"),
        "start_joint": _l(0, 3, "joint index", "shoulder, elbow, wrist, hand"),
    },
    "TactorRule": {
        "threshold": _l(0, _GVF_MAX, "load or prediction", _TACTOR_SIGNAL),
        "intensity": _l(0, 1, "", "a tactor intensity", lo_open=True),
        "span": _pos(_GVF_MAX, "load or prediction", _TACTOR_SIGNAL),
        "hysteresis": _l(0, _GVF_MAX, "load or prediction", _TACTOR_SIGNAL),
        "min_on_s": _l(0, 10, "s", "a cue held longer hides the next one"),
    },
    "ReachConfig": {
        "target_seed": _l(0, 2**63 - 1, "", "a 64-bit seed"),
        "n_targets": _l(1, 10_000, "targets", "more than anyone reaches in a 4-hour task"),
        "tolerance_m": _l(0.002, 0.1, "m", "around the target the pad centre stays within"),
        "hold_s": _l(0, 10, "s", "held on the target this long"),
        "near_wall_fraction": _l(0, 1, "of targets"),
        "wall_gap_m": _l(0, 0.1, "m", "pad surface to wall"),
        "min_radius_m": _l(0, 0.3, "m", "inside the arm's reach", lo_open=True),
        "max_radius_m": _l(0, 0.3, "m", "inside the arm's reach", lo_open=True),
        "min_step_m": _l(0, 0.3, "m", "consecutive targets apart"),
        "u_range_m": _l(0, 0.3, "m", "along the box centre line"),
        "max_elbow_rad": _l(0.1, 2.6, "rad", "the joint's travel"),
        "max_shoulder_rad": _l(0.1, 2.6, "rad", "the joint's travel"),
        "autonomy": _l(0, 1, "", "0 = the subject's speed untouched, 1 = the full slowdown"),
        "min_speed_fraction": _l(0, 1, "of the command", lo_open=True),
        "switch_gamma": _l(0, 0.999, "", "a horizon of at most 1000 ticks"),
        "switch_alpha": _l(0, 1, "", "a step size", lo_open=True),
        "load_gamma": _l(0, 0.999, "", "a horizon of at most 1000 ticks"),
        "load_alpha": _l(0, 1, "", "a step size", lo_open=True),
        "lateral_bin_m": _l(0.001, 0.1, "m"),
    },
    # ---- a simulated subject's profile.toml [operator] (subject/profile.py) -----------------
    "OperatorParams": {
        "rt_mu_s": _l(0.05, 1, "s", "reaction times to a vibrotactile cue"),
        "rt_sigma_s": _l(0, 0.3, "s"),
        "rt_tau_s": _l(0, 1, "s"),
        "rt_min_s": _l(0, 1, "s", "below rt_mu_s", hi_open=True),
        "rt_median_range_s": _l(0, 2, "s", "reaction times", lo_open=True),
        "detect_intensity": _l(0, 1, "", "a tactor intensity", hi_open=True),
        "approach_deflection": _l(0.15, 1, "of full deflection", "outside the dead zone"),
        "motor_cv": _l(0, 0.5, ""),
        "motor_noise_tau_s": _pos(10, "s"),
        "thumb_tau_s": _l(0, 2, "s"),
        "direction_bias": _l(
            -0.5, 0.5, "", "produced deflection (1 +- bias)", lo_open=True, hi_open=True
        ),
        "timing_cv": _l(0, 0.5, ""),
        "belief_drift_rad_per_sqrt_s": _l(0, 1, "rad/sqrt(s)"),
        "safety_margin_rad": _l(0, 0.5, "rad", hi_open=True),
        "cue_search_rad": _pos(3.2, "rad", "half a turn"),
        "cue_refractory_rad": _l(0, 1, "rad"),
        "vision_noise_sd_rad": _l(0, 1, "rad"),
        "centre_pause_s": _l(0, 1, "s", "the paper: at most 1 s"),
        "push_timeout_s": _pos(60, "s"),
        "gain_prior_rad_s": _pos(10.2, "rad/s", "the fastest servo"),
        "wall_prior_rad": _l(0.05, 1.5, "rad", lo_open=True, hi_open=True),
    },
    # ---- a DI-149 calibration file (devices/inputs/di149_calibration.py) --------------------
    "AxisCalibration": {
        "centre_v": _l(-10, 10, "V", "the DI-149's +-10 V input range"),
        "min_v": _l(-10, 10, "V", "the DI-149's +-10 V input range"),
        "max_v": _l(-10, 10, "V", "the DI-149's +-10 V input range"),
    },
    "Di149Calibration": {
        "deadzone": _DEADZONE,
        "rest_noise": _l(0, 2, "of full deflection", "normalised, -1..1"),
        "return_offset": _l(0, 2, "of full deflection", "normalised, -1..1"),
    },
    # ---- behind command-line options (analyze, power, bus-emulator) -------------------------
    "MetricsConfig": {
        "n_bins": _l(1, 1024, "bins"),
        "bin_width": _l(1, 1024, "raw"),
        "wall_bins": _l(0, 1023, "bin"),
        "shown_bins": _l(0, 1023, "bin"),
        "lead_window_s": _pos(60, "s", "a cue this long before a contact is not its warning"),
        "false_alarm_window_s": _pos(60, "s", "as lead_window_s"),
        "tactor_on_level": _l(0, 1, "", "a tactor intensity", hi_open=True),
    },
    "PowerConfig": {
        "ns": _l(2, 200, "subjects"),
        "replicates": _l(1, 10_000, "studies"),
        "seed": _l(0, 2**63 - 1, "", "a 64-bit seed"),
        "task_seconds": _pos(14_400, "s", "as a task's duration_s"),
        "alpha": _l(0, 1, "", "a significance level", lo_open=True, hi_open=True),
    },
    "AxBusConfig": {
        "ids": _l(0, 253, "", "Dynamixel Protocol 1.0 IDs (254 is the broadcast)"),
        "firmware": _l(0, 255, "", _REG),
        "return_delay": _l(0, 254, "2 us units", _REG),
        "stale_packet_s": _pos(10, "s"),
        "max_catch_up_s": _pos(10, "s", "physics run at once after a stall"),
        "latency_timer_ms": _l(0, 255, "ms", "an FTDI timer is 1-255; 0 = no adapter"),
    },
    "BusFaults": {
        "silent": _l(0, 86_400, "s of bus time", "a day"),
        "slow_s": _l(0, 1, "s", "a reply later than this is a lost one to any host"),
        "corrupt_every": _l(0, 1_000_000, "replies"),
        "corrupt_next": _l(0, 1_000_000, "replies"),
    },
}


def limits_of(cls: type) -> dict[str, Limit]:
    """The ranges of ``cls``'s numeric fields (empty for a class with none)."""
    return LIMITS.get(cls.__name__, {})
