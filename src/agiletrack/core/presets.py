"""The three firmware presets: the attitude stack a simulated Crazyflie runs.

=================  ==========================================================
``thesis``         the thesis's reading of the legacy firmware (§2.2): attitude
                   PI at 250 Hz integrating with its own period, rate P / yaw-rate
                   PI at 500 Hz, float arithmetic, the setpoint's thrust is the
                   motors' PWM.  The default of the thesis reproduction.
``legacy-2015``    bitcraze/crazyflie-firmware tag ``2015.08.1`` (commit
                   ``61e23e51``), the only release with exactly the thesis's gains,
                   as its code really runs (see :data:`LEGACY_2015`).
``current``        tag ``2026.08`` (commit ``54f31e24``) with the PID controller
                   and the legacy roll/pitch/yaw-rate/thrust setpoint that cflib's
                   ``send_setpoint`` sends (see :data:`CURRENT`).  What a Crazyflie
                   flashed with a release today runs; the default of ``fly``.
=================  ==========================================================

The Crazyflie 2.1 Brushless (``--vehicle cf21-brushless``) flies ``current`` as its
own build of 2026.08 (``PLATFORM_CF21BL``, :data:`CURRENT_CF21BL`): that platform's
rate gains, its thrust cubic and DShot's 11-bit throttle.  ``thesis`` and
``legacy-2015`` are the brushed Crazyflie's (2015.08.1 predates the platform);
:func:`firmware_preset` names the presets a vehicle has.

A preset is a frozen, keyword-only :class:`FirmwarePreset`; every numeric field
has a unit (field metadata) and, per preset, a source (``sources``: the file and
line in that firmware tag, or the thesis equation, or "decision: ...").  Vary one
with :func:`dataclasses.replace`; the structure of each firmware (order of
operations, integer arithmetic, which state a reset clears) is code, in
:mod:`agiletrack.core.firmware`, selected by ``name``.

Line numbers: legacy files are under the tag's root (``modules/``, ``drivers/``,
``hal/``), current files under ``src/``.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

from agiletrack.core.checks import is_int, is_real, parse_enum
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import (
    BRUSHLESS_THRUST_MAX_N,
    BRUSHLESS_THRUST_MIN_N,
    BRUSHLESS_VMOTOR2THRUST,
    VehicleName,
)


class FirmwareName(enum.Enum):
    THESIS = "thesis"
    LEGACY_2015 = "legacy-2015"
    CURRENT = "current"


class YawControl(enum.Enum):
    """How the packet's yaw rate is flown."""

    RATE = "rate"    # the yaw rate is the rate loop's setpoint (legacy, thesis)
    ANGLE = "angle"  # integrated into a yaw-angle setpoint, flown by a yaw PID (current)


class MixerHalf(enum.Enum):
    """How the mixer halves the roll and pitch outputs (X configuration)."""

    EXACT = "exact"        # d/2 in floating point (thesis model)
    SHIFT = "shift"        # ``int16 >> 1``: rounds toward minus infinity (legacy)
    TRUNCATE = "truncate"  # ``(int16_t)(d / 2.0f)``: rounds toward zero (current)


class MotorSaturation(enum.Enum):
    CLIP = "clip"            # each motor clipped to 0..65535 on its own
    LOWER_ALL = "lower-all"  # all four lowered by the highest one's excess over 65535


class BatteryCompensation(enum.Enum):
    """How the motor command is scaled by the battery voltage."""

    NONE = "none"            # the command is the motor PWM (thesis model)
    QUADRATIC = "quadratic"  # legacy: grams -> volts, a quadratic (motors.c 2015)
    CUBIC = "cubic"          # current: newtons <-> volts, a cubic, inverted (motors.c 2026)


def _f(unit: str):
    return field(metadata={"unit": unit})


@dataclass(frozen=True, kw_only=True)
class FirmwarePreset:
    """One firmware's attitude stack, constants and structure switches.

    Angles in degrees, rates in deg/s, controller outputs in PWM units, as in the
    firmware.  ``sources`` maps every other field's name to where its value comes
    from; construction fails if one is missing.
    """

    name: FirmwareName = field(metadata={"unit": ""})
    tag: str = _f("")
    vehicle: VehicleName = field(default=VehicleName.CF21, metadata={"unit": ""})
    main_loop_hz: int = _f("Hz")
    attitude_hz: int = _f("Hz")
    rate_hz: int = _f("Hz")
    attitude_integral_hz: int = _f("Hz")
    attitude_kp: float = _f("1/s")
    attitude_ki: float = _f("1/s^2")
    attitude_kd: float = _f("1")
    attitude_i_limit_deg_s: float = _f("deg s")
    attitude_i_limit_low_deg_s: float = _f("deg s")
    rate_kp_pwm_per_deg_s: float = _f("pwm/(deg/s)")
    rate_ki_pwm_per_deg: float = _f("pwm/deg")
    rate_kd_pwm_per_deg_s2: float = _f("pwm/(deg/s^2)")
    rate_i_limit_deg: float = _f("deg")
    rate_i_limit_low_deg: float = _f("deg")
    yaw_rate_kp_pwm_per_deg_s: float = _f("pwm/(deg/s)")
    yaw_rate_ki_pwm_per_deg: float = _f("pwm/deg")
    yaw_rate_i_limit_deg: float = _f("deg")
    yaw_rate_i_limit_low_deg: float = _f("deg")
    yaw_rate_setpoint_hz: int = _f("Hz")
    yaw_control: YawControl = field(metadata={"unit": ""})
    yaw_kp_1_s: float = _f("1/s")
    yaw_ki_1_s2: float = _f("1/s^2")
    yaw_kd: float = _f("1")
    yaw_i_limit_deg_s: float = _f("deg s")
    rate_output_limit_pwm: float = _f("pwm")
    integer_outputs: bool = _f("")
    mixer_half: MixerHalf = field(metadata={"unit": ""})
    motor_saturation: MotorSaturation = field(metadata={"unit": ""})
    motor_pwm_bits: int = _f("bit")
    thrust_off_max_raw: int = _f("thrust")
    thrust_max_raw: int = _f("thrust")
    reset_keeps_rate_setpoints: bool = _f("")
    gyro_lpf_cutoff_hz: float = _f("Hz")
    gyro_lpf_sample_hz: float = _f("Hz")
    battery_compensation: BatteryCompensation = field(metadata={"unit": ""})
    quad_full_scale_g: float = _f("g (per 65536)")
    quad_v_per_g: float = _f("V/g")
    quad_v_per_g2: float = _f("V/g^2")
    cubic_coef_n: tuple[float, float, float, float] = _f("N, N/V, N/V^2, N/V^3 (per motor)")
    cubic_thrust_max_n: float = _f("N (per motor)")
    cubic_thrust_min_n: float = _f("N (per motor)")
    cubic_min_supply_v: float = _f("V")
    supply_filter_gain: float = _f("1 (per main-loop tick)")
    level_off_after_s: float = _f("s")
    shutdown_after_s: float = _f("s")
    lock_until_reboot: bool = _f("")
    sources: tuple[tuple[str, str], ...] = _f("")

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", parse_enum(FirmwareName, self.name,
                                                    "FirmwarePreset.name"))
        object.__setattr__(self, "vehicle", parse_enum(VehicleName, self.vehicle,
                                                       "FirmwarePreset.vehicle"))
        for fname, cls in (("yaw_control", YawControl), ("mixer_half", MixerHalf),
                           ("motor_saturation", MotorSaturation),
                           ("battery_compensation", BatteryCompensation)):
            object.__setattr__(self, fname, parse_enum(cls, getattr(self, fname),
                                                       f"FirmwarePreset.{fname}"))
        src = dict(self.sources)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            where = f"FirmwarePreset({self.name.value}).{f.name}"
            if f.name in ("name", "tag", "vehicle", "sources"):
                continue
            if f.name not in src or not str(src[f.name]).strip():
                raise ConfigError(f"{where}: no source given")
            if isinstance(v, (bool, enum.Enum)):
                continue
            if isinstance(v, tuple):
                if len(v) != 4 or not all(is_real(c) and math.isfinite(c) for c in v):
                    raise ConfigError(f"{where}: must be 4 finite numbers, got {v!r}")
                continue
            if not is_real(v) or not math.isfinite(v):
                raise ConfigError(f"{where}: must be a finite number, got {v!r}")
        unknown = set(src) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"FirmwarePreset({self.name.value}).sources: unknown fields "
                              f"{sorted(unknown)}")
        for fname in ("main_loop_hz", "attitude_hz", "rate_hz", "attitude_integral_hz",
                      "yaw_rate_setpoint_hz", "motor_pwm_bits", "thrust_off_max_raw",
                      "thrust_max_raw"):
            if not is_int(getattr(self, fname)):
                raise ConfigError(f"FirmwarePreset({self.name.value}).{fname}: must be an "
                                  f"integer, got {getattr(self, fname)!r}")
        for fname in ("attitude_hz", "rate_hz", "yaw_rate_setpoint_hz"):
            hz = getattr(self, fname)
            if hz <= 0 or self.main_loop_hz % hz:
                raise ConfigError(f"FirmwarePreset({self.name.value}).{fname}: must divide "
                                  f"main_loop_hz={self.main_loop_hz}, got {hz}")
        if self.attitude_integral_hz <= 0:
            raise ConfigError(f"FirmwarePreset({self.name.value}).attitude_integral_hz: "
                              f"must be > 0")
        if not 1 <= self.motor_pwm_bits <= 16:
            raise ConfigError(f"FirmwarePreset({self.name.value}).motor_pwm_bits: must be "
                              f"1..16, got {self.motor_pwm_bits}")
        if not 0 <= self.thrust_off_max_raw < self.thrust_max_raw <= 65535:
            raise ConfigError(f"FirmwarePreset({self.name.value}).thrust_max_raw: need "
                              f"0 <= thrust_off_max_raw < thrust_max_raw <= 65535")
        for fname in ("attitude_i_limit_low_deg_s", "rate_i_limit_low_deg",
                      "yaw_rate_i_limit_low_deg"):
            if getattr(self, fname) > 0:
                raise ConfigError(f"FirmwarePreset({self.name.value}).{fname}: must be <= 0")
        if not 0 < self.supply_filter_gain <= 1:
            raise ConfigError(f"FirmwarePreset({self.name.value}).supply_filter_gain: must be "
                              f"in (0, 1]")
        if self.gyro_lpf_cutoff_hz < 0 or (self.gyro_lpf_cutoff_hz > 0 and (
                self.gyro_lpf_sample_hz != self.main_loop_hz
                or self.gyro_lpf_cutoff_hz >= self.gyro_lpf_sample_hz / 2)):
            raise ConfigError(f"FirmwarePreset({self.name.value}).gyro_lpf_cutoff_hz: needs "
                              f"0 (off) or a cutoff below half of gyro_lpf_sample_hz = "
                              f"main_loop_hz")
        if self.battery_compensation is BatteryCompensation.CUBIC and not (
                0 < self.cubic_thrust_min_n < self.cubic_thrust_max_n
                and self.cubic_coef_n[3] != 0):
            raise ConfigError(f"FirmwarePreset({self.name.value}).cubic_coef_n: need a "
                              f"cubic and 0 < cubic_thrust_min_n < cubic_thrust_max_n")
        if self.battery_compensation is BatteryCompensation.QUADRATIC and not (
                self.quad_full_scale_g > 0 and self.quad_v_per_g > 0 and self.quad_v_per_g2 < 0):
            raise ConfigError(f"FirmwarePreset({self.name.value}).quad_v_per_g2: need a "
                              f"concave quadratic and a positive full scale")
        if not 0 < self.level_off_after_s < self.shutdown_after_s:
            raise ConfigError(f"FirmwarePreset({self.name.value}).shutdown_after_s: need "
                              f"0 < level_off_after_s < shutdown_after_s")

    def source(self, field_name: str) -> str:
        """Where the value of ``field_name`` comes from."""
        return dict(self.sources)[field_name]

    @property
    def requires_arming(self) -> bool:
        """The build keeps the motors off until an arming request: the brushless's
        (``PLATFORM_CF21BL`` selects ``CONFIG_MOTORS_REQUIRE_ARMING``, crazyflie-firmware
        2026.08 Kconfig:68, src/modules/src/supervisor.c:61-65); the cf21's arm themselves."""
        return self.vehicle is VehicleName.CF21_BRUSHLESS

    @property
    def attitude_integral_dt_s(self) -> float:
        """The ``dt`` the attitude PIDs integrate with (``1 / attitude_integral_hz``);
        the legacy firmware's is half its loop period."""
        return 1.0 / self.attitude_integral_hz


# --------------------------------------------------------------------- presets
_T = "thesis §2.2"
_NA = "not used by this preset"
_L = "2015.08.1 "
_C = "2026.08 "

THESIS = FirmwarePreset(
    name=FirmwareName.THESIS, tag="thesis §2.2 (legacy firmware as the thesis reads it)",
    main_loop_hz=500, attitude_hz=250, rate_hz=500, attitude_integral_hz=250,
    attitude_kp=3.5, attitude_ki=2.0, attitude_kd=0.0,
    attitude_i_limit_deg_s=20.0, attitude_i_limit_low_deg_s=-20.0,
    rate_kp_pwm_per_deg_s=70.0, rate_ki_pwm_per_deg=0.0, rate_kd_pwm_per_deg_s2=0.0,
    rate_i_limit_deg=33.3, rate_i_limit_low_deg=-33.3,
    yaw_rate_kp_pwm_per_deg_s=70.0, yaw_rate_ki_pwm_per_deg=16.7,
    yaw_rate_i_limit_deg=166.7, yaw_rate_i_limit_low_deg=-166.7,
    yaw_rate_setpoint_hz=250, yaw_control=YawControl.RATE,
    yaw_kp_1_s=0.0, yaw_ki_1_s2=0.0, yaw_kd=0.0, yaw_i_limit_deg_s=360.0,
    rate_output_limit_pwm=32767.0, integer_outputs=False, mixer_half=MixerHalf.EXACT,
    motor_saturation=MotorSaturation.CLIP, motor_pwm_bits=16,
    thrust_off_max_raw=0, thrust_max_raw=65535, reset_keeps_rate_setpoints=False,
    gyro_lpf_cutoff_hz=0.0, gyro_lpf_sample_hz=500.0,
    battery_compensation=BatteryCompensation.NONE,
    quad_full_scale_g=0.0, quad_v_per_g=0.0, quad_v_per_g2=0.0,
    cubic_coef_n=(0.0, 0.0, 0.0, 0.0), cubic_thrust_max_n=0.0, cubic_thrust_min_n=0.0,
    cubic_min_supply_v=0.0, supply_filter_gain=1.0,
    level_off_after_s=0.5, shutdown_after_s=2.0, lock_until_reboot=False,
    sources=(
        ("main_loop_hz", f"{_T}: the rate loop's 500 Hz"),
        ("attitude_hz", f"{_T}: attitude loop at 250 Hz"),
        ("rate_hz", f"{_T}: rate loop at 500 Hz"),
        ("attitude_integral_hz", f"{_T}, Eq. 2.13-2.14: integrates with its own period"),
        ("attitude_kp", "Eq. 2.13-2.14, pid.h PID_ROLL_KP"),
        ("attitude_ki", "Eq. 2.13-2.14, pid.h PID_ROLL_KI"),
        ("attitude_kd", "Eq. 2.13-2.14 (PI)"),
        ("attitude_i_limit_deg_s", "pid.h PID_ROLL_INTEGRATION_LIMIT (thesis §2.2)"),
        ("attitude_i_limit_low_deg_s", "decision of the thesis model: symmetric limit"),
        ("rate_kp_pwm_per_deg_s", "Eq. 2.15-2.16, pid.h"),
        ("rate_ki_pwm_per_deg", "Eq. 2.15-2.16 (P only)"),
        ("rate_kd_pwm_per_deg_s2", "Eq. 2.15-2.16 (P only)"),
        ("rate_i_limit_deg", _NA + " (rate loop is P only)"),
        ("rate_i_limit_low_deg", _NA + " (rate loop is P only)"),
        ("yaw_rate_kp_pwm_per_deg_s", "Eq. 2.17"),
        ("yaw_rate_ki_pwm_per_deg", "Eq. 2.17"),
        ("yaw_rate_i_limit_deg", "firmware PID_YAW_RATE_INTEGRATION_LIMIT paired with KI 16.7"),
        ("yaw_rate_i_limit_low_deg", "decision of the thesis model: symmetric limit"),
        ("yaw_rate_setpoint_hz", "decision of the thesis model: read by the attitude loop"),
        ("yaw_control", f"{_T}: yaw-rate PI only"),
        ("yaw_kp_1_s", _NA + " (yaw rate flown directly)"),
        ("yaw_ki_1_s2", _NA + " (yaw rate flown directly)"),
        ("yaw_kd", _NA + " (yaw rate flown directly)"),
        ("yaw_i_limit_deg_s", _NA + " (yaw rate flown directly)"),
        ("rate_output_limit_pwm", "firmware saturateSignedInt16"),
        ("integer_outputs", "decision of the thesis model: float outputs"),
        ("mixer_half", "Eq. 2.18 (halves in floating point)"),
        ("motor_saturation", "Eq. 2.18: each motor clipped to 0..65535"),
        ("motor_pwm_bits", "decision of the thesis model: a continuous PWM"),
        ("thrust_off_max_raw", "decision of the thesis model: only thrust 0 stops"),
        ("thrust_max_raw", "16-bit thrust, no commander clamp in the thesis model"),
        ("reset_keeps_rate_setpoints", "decision of the thesis model: zero thrust clears all"),
        ("gyro_lpf_cutoff_hz", "decision of the thesis model: ideal gyro"),
        ("gyro_lpf_sample_hz", _NA + " (no gyro filter)"),
        ("battery_compensation", "Eq. 2.11: the setpoint's thrust is the motor PWM"),
        ("quad_full_scale_g", _NA), ("quad_v_per_g", _NA), ("quad_v_per_g2", _NA),
        ("cubic_coef_n", _NA), ("cubic_thrust_max_n", _NA), ("cubic_thrust_min_n", _NA),
        ("cubic_min_supply_v", _NA), ("supply_filter_gain", _NA + " (no compensation)"),
        ("level_off_after_s", "commander watchdog COMMANDER_WDT_TIMEOUT_STABILIZE (sitl)"),
        ("shutdown_after_s", "commander watchdog COMMANDER_WDT_TIMEOUT_SHUTDOWN (sitl)"),
        ("lock_until_reboot", "sitl: the thrust lock reopens on a zero-thrust setpoint"),
    ))

LEGACY_2015 = FirmwarePreset(
    name=FirmwareName.LEGACY_2015, tag="2015.08.1 (commit 61e23e51)",
    main_loop_hz=500, attitude_hz=250, rate_hz=500, attitude_integral_hz=500,
    attitude_kp=3.5, attitude_ki=2.0, attitude_kd=0.0,
    attitude_i_limit_deg_s=20.0, attitude_i_limit_low_deg_s=-5000.0,
    rate_kp_pwm_per_deg_s=70.0, rate_ki_pwm_per_deg=0.0, rate_kd_pwm_per_deg_s2=0.0,
    rate_i_limit_deg=33.3, rate_i_limit_low_deg=-5000.0,
    yaw_rate_kp_pwm_per_deg_s=70.0, yaw_rate_ki_pwm_per_deg=16.7,
    yaw_rate_i_limit_deg=166.7, yaw_rate_i_limit_low_deg=-5000.0,
    yaw_rate_setpoint_hz=500, yaw_control=YawControl.RATE,
    yaw_kp_1_s=0.0, yaw_ki_1_s2=0.0, yaw_kd=0.0, yaw_i_limit_deg_s=360.0,
    rate_output_limit_pwm=32767.0, integer_outputs=True, mixer_half=MixerHalf.SHIFT,
    motor_saturation=MotorSaturation.CLIP, motor_pwm_bits=16,
    thrust_off_max_raw=1000, thrust_max_raw=60000, reset_keeps_rate_setpoints=True,
    gyro_lpf_cutoff_hz=0.0, gyro_lpf_sample_hz=500.0,
    battery_compensation=BatteryCompensation.QUADRATIC,
    quad_full_scale_g=60.0, quad_v_per_g=0.088, quad_v_per_g2=-0.0006239,
    cubic_coef_n=(0.0, 0.0, 0.0, 0.0), cubic_thrust_max_n=0.0, cubic_thrust_min_n=0.0,
    cubic_min_supply_v=0.0, supply_filter_gain=1.0,
    level_off_after_s=0.5, shutdown_after_s=2.0, lock_until_reboot=False,
    sources=(
        ("main_loop_hz", _L + "modules/src/stabilizer.c:253 (IMU_UPDATE_FREQ, "
                              "hal/interface/imu.h:36)"),
        ("attitude_hz", _L + "modules/src/stabilizer.c:62,264 (divider 2)"),
        ("rate_hz", _L + "modules/src/stabilizer.c:307 (every cycle)"),
        ("attitude_integral_hz", _L + "modules/src/controller.c:73-74 (pidInit with "
                                      "IMU_UPDATE_DT, hal/interface/imu.h:37)"),
        ("attitude_kp", _L + "modules/interface/pid.h:47"),
        ("attitude_ki", _L + "modules/interface/pid.h:48"),
        ("attitude_kd", _L + "modules/interface/pid.h:49"),
        ("attitude_i_limit_deg_s", _L + "modules/interface/pid.h:50, controller.c:76"),
        ("attitude_i_limit_low_deg_s", _L + "modules/src/pid.c:47 (iLimitLow = "
                                            "-DEFAULT_PID_INTEGRATION_LIMIT, pid.h:63; "
                                            "pidSetIntegralLimit, pid.c:83-85, sets only "
                                            "the upper one)"),
        ("rate_kp_pwm_per_deg_s", _L + "modules/interface/pid.h:32"),
        ("rate_ki_pwm_per_deg", _L + "modules/interface/pid.h:33"),
        ("rate_kd_pwm_per_deg_s2", _L + "modules/interface/pid.h:34"),
        ("rate_i_limit_deg", _L + "modules/interface/pid.h:35"),
        ("rate_i_limit_low_deg", _L + "modules/src/pid.c:47, pid.h:63"),
        ("yaw_rate_kp_pwm_per_deg_s", _L + "modules/interface/pid.h:42"),
        ("yaw_rate_ki_pwm_per_deg", _L + "modules/interface/pid.h:43"),
        ("yaw_rate_i_limit_deg", _L + "modules/interface/pid.h:45"),
        ("yaw_rate_i_limit_low_deg", _L + "modules/src/pid.c:47, pid.h:63"),
        ("yaw_rate_setpoint_hz", _L + "modules/src/stabilizer.c:301-304 (every cycle)"),
        ("yaw_control", _L + "modules/src/commander.c:56 (yaw type RATE)"),
        ("yaw_kp_1_s", _L + "modules/interface/pid.h:57"),
        ("yaw_ki_1_s2", _L + "modules/interface/pid.h:58"),
        ("yaw_kd", _L + "modules/interface/pid.h:59"),
        ("yaw_i_limit_deg_s", _L + "modules/interface/pid.h:60"),
        ("rate_output_limit_pwm", _L + "modules/src/controller.c:36-45"),
        ("integer_outputs", _L + "modules/src/controller.c:44 ((int16_t) cast)"),
        ("mixer_half", _L + "modules/src/stabilizer.c:569-570 (roll >> 1, pitch >> 1)"),
        ("motor_saturation", _L + "modules/src/stabilizer.c:588-600 (limitThrust)"),
        ("motor_pwm_bits", "decision: the CF2's 8-bit motor timer (" + _L + "drivers/interface/"
                           "motors.h:63, drivers/src/motors.c:80-83) is inside Eq. 2.11, whose "
                           "smooth fit was measured through it; 8 models its steps"),
        ("thrust_off_max_raw", _L + "modules/src/commander.c:34,192-199 (> MIN_THRUST)"),
        ("thrust_max_raw", _L + "modules/src/commander.c:35,201-204"),
        ("reset_keeps_rate_setpoints", _L + "modules/src/stabilizer.c:338-342 and "
                                            "controller.c:125-133 (rate setpoints are "
                                            "stabilizer.c:79-81, not reset)"),
        ("gyro_lpf_cutoff_hz", "decision: the MPU6500's own 98 Hz DLPF "
                               "(2015.08.1 hal/src/imu_cf2.c:187) is not modelled"),
        ("gyro_lpf_sample_hz", _NA + " (no gyro filter)"),
        ("battery_compensation", _L + "drivers/interface/motors.h:78 "
                                      "(ENABLE_THRUST_BAT_COMPENSATED), motors.c:214-223; "
                                      "Eq. 2.11 was measured through it, so it cancels "
                                      "against the plant except its cap at full duty"),
        ("quad_full_scale_g", _L + "drivers/src/motors.c:217"),
        ("quad_v_per_g", _L + "drivers/src/motors.c:218"),
        ("quad_v_per_g2", _L + "drivers/src/motors.c:218"),
        ("cubic_coef_n", _NA), ("cubic_thrust_max_n", _NA), ("cubic_thrust_min_n", _NA),
        ("cubic_min_supply_v", _NA),
        ("supply_filter_gain", _L + "drivers/src/motors.c:219 (unfiltered voltage)"),
        ("level_off_after_s", _L + "modules/interface/commander.h:38, commander.c:105-110"),
        ("shutdown_after_s", _L + "modules/interface/commander.h:39, commander.c:111-117"),
        ("lock_until_reboot", _L + "modules/src/commander.c:91-93 (a zero-thrust "
                                   "setpoint unlocks again)"),
    ))

CURRENT = FirmwarePreset(
    name=FirmwareName.CURRENT, tag="2026.08 (commit 54f31e24)",
    main_loop_hz=1000, attitude_hz=500, rate_hz=500, attitude_integral_hz=500,
    attitude_kp=6.0, attitude_ki=3.0, attitude_kd=0.0,
    attitude_i_limit_deg_s=20.0, attitude_i_limit_low_deg_s=-20.0,
    rate_kp_pwm_per_deg_s=250.0, rate_ki_pwm_per_deg=500.0, rate_kd_pwm_per_deg_s2=2.5,
    rate_i_limit_deg=33.3, rate_i_limit_low_deg=-33.3,
    yaw_rate_kp_pwm_per_deg_s=120.0, yaw_rate_ki_pwm_per_deg=16.7,
    yaw_rate_i_limit_deg=166.7, yaw_rate_i_limit_low_deg=-166.7,
    yaw_rate_setpoint_hz=500, yaw_control=YawControl.ANGLE,
    yaw_kp_1_s=6.0, yaw_ki_1_s2=1.0, yaw_kd=0.35, yaw_i_limit_deg_s=360.0,
    rate_output_limit_pwm=32767.0, integer_outputs=True, mixer_half=MixerHalf.TRUNCATE,
    motor_saturation=MotorSaturation.LOWER_ALL, motor_pwm_bits=16,
    thrust_off_max_raw=999, thrust_max_raw=60000, reset_keeps_rate_setpoints=False,
    gyro_lpf_cutoff_hz=80.0, gyro_lpf_sample_hz=1000.0,
    battery_compensation=BatteryCompensation.CUBIC,
    quad_full_scale_g=0.0, quad_v_per_g=0.0, quad_v_per_g2=0.0,
    cubic_coef_n=(-0.02476537915958403, 0.06523793527519485, -0.026792504967750107,
                  0.006776789303971145),
    cubic_thrust_max_n=0.12, cubic_thrust_min_n=0.012817578393224994,
    cubic_min_supply_v=2.0, supply_filter_gain=0.01,
    level_off_after_s=0.5, shutdown_after_s=2.0, lock_until_reboot=True,
    sources=(
        ("main_loop_hz", _C + "src/modules/interface/stabilizer_types.h:371 (RATE_MAIN_LOOP)"),
        ("attitude_hz", _C + "src/modules/interface/stabilizer_types.h:372 (ATTITUDE_RATE), "
                             "controller_pid.c:119"),
        ("rate_hz", _C + "src/modules/src/controller/controller_pid.c:119,142 (with the "
                         "attitude PIDs)"),
        ("attitude_integral_hz", _C + "src/modules/src/controller/controller_pid.c:13,30"),
        ("attitude_kp", _C + "src/platform/interface/platform_defaults_cf2.h:114"),
        ("attitude_ki", _C + "src/platform/interface/platform_defaults_cf2.h:115"),
        ("attitude_kd", _C + "src/platform/interface/platform_defaults_cf2.h:116"),
        ("attitude_i_limit_deg_s", _C + "src/platform/interface/platform_defaults_cf2.h:118"),
        ("attitude_i_limit_low_deg_s", _C + "src/utils/src/pid.c:111-114 (symmetric)"),
        ("rate_kp_pwm_per_deg_s", _C + "src/platform/interface/platform_defaults_cf2.h:96"),
        ("rate_ki_pwm_per_deg", _C + "src/platform/interface/platform_defaults_cf2.h:97"),
        ("rate_kd_pwm_per_deg_s2", _C + "src/platform/interface/platform_defaults_cf2.h:98 "
                                        "(D on the measurement, src/utils/src/pid.c:82-99)"),
        ("rate_i_limit_deg", _C + "src/platform/interface/platform_defaults_cf2.h:100"),
        ("rate_i_limit_low_deg", _C + "src/utils/src/pid.c:111-114 (symmetric)"),
        ("yaw_rate_kp_pwm_per_deg_s", _C + "src/platform/interface/platform_defaults_cf2.h:108"),
        ("yaw_rate_ki_pwm_per_deg", _C + "src/platform/interface/platform_defaults_cf2.h:109"),
        ("yaw_rate_i_limit_deg", _C + "src/platform/interface/platform_defaults_cf2.h:112"),
        ("yaw_rate_i_limit_low_deg", _C + "src/utils/src/pid.c:111-114 (symmetric)"),
        ("yaw_rate_setpoint_hz", _C + "src/modules/src/controller/controller_pid.c:85-88"),
        ("yaw_control", _C + "src/modules/src/controller/controller_pid.c:86-88 (the rate "
                             "moves the yaw-angle setpoint; YAW_MAX_DELTA 0, "
                             "platform_defaults.h:119)"),
        ("yaw_kp_1_s", _C + "src/platform/interface/platform_defaults_cf2.h:126"),
        ("yaw_ki_1_s2", _C + "src/platform/interface/platform_defaults_cf2.h:127"),
        ("yaw_kd", _C + "src/platform/interface/platform_defaults_cf2.h:128"),
        ("yaw_i_limit_deg_s", _C + "src/platform/interface/platform_defaults_cf2.h:130"),
        ("rate_output_limit_pwm", _C + "src/modules/src/controller/attitude_pid_controller.c:"
                                       "46-55"),
        ("integer_outputs", _C + "src/modules/src/controller/attitude_pid_controller.c:54"),
        ("mixer_half", _C + "src/modules/src/power_distribution_quadrotor.c:86-87"),
        ("motor_saturation", _C + "src/modules/src/power_distribution_quadrotor.c:160-189"),
        ("motor_pwm_bits", "decision: the CF2's 8-bit motor timer (" + _C + "src/drivers/"
                           "interface/motors.h:48, src/drivers/src/motors.c:146-148) is inside "
                           "Eq. 2.11, whose smooth fit was measured through it; 8 models its "
                           "steps"),
        ("thrust_off_max_raw", _C + "src/modules/src/crtp_commander_rpyt.c:38,135 "
                                    "(< MIN_THRUST)"),
        ("thrust_max_raw", _C + "src/modules/src/crtp_commander_rpyt.c:39,138"),
        ("reset_keeps_rate_setpoints", _C + "src/modules/src/controller/controller_pid.c:"
                                            "163-179 (rate setpoints recomputed each update)"),
        ("gyro_lpf_cutoff_hz", _C + "src/hal/src/sensors_bmi088_bmp3xx.c:140,330 "
                                    "(lpf2p, src/utils/src/filter.c:74-101)"),
        ("gyro_lpf_sample_hz", _C + "src/hal/src/sensors_bmi088_bmp3xx.c:61,546"),
        ("battery_compensation", _C + "Kconfig:86-89 (default y), src/drivers/src/motors.c:"
                                      "180-222"),
        ("quad_full_scale_g", _NA), ("quad_v_per_g", _NA), ("quad_v_per_g2", _NA),
        ("cubic_coef_n", _C + "src/platform/interface/platform_defaults_cf2.h:69-72 "
                              "(CONFIG_CRAZYFLIE_21_PLUS, the default: Kconfig:99)"),
        ("cubic_thrust_max_n", _C + "src/platform/interface/platform_defaults_cf2.h:74"),
        ("cubic_thrust_min_n", _C + "src/platform/interface/platform_defaults_cf2.h:73 "
                                    "(below it the PWM is 0: motors.c:199-202)"),
        ("cubic_min_supply_v", _C + "src/drivers/src/motors.c:193-196"),
        ("supply_filter_gain", _C + "src/modules/src/stabilizer.c:211-213"),
        ("level_off_after_s", _C + "src/modules/src/supervisor.c:58,482-484,625-635"),
        ("shutdown_after_s", _C + "src/modules/src/supervisor.c:59,485-487"),
        ("lock_until_reboot", _C + "src/modules/src/supervisor.c:434-435 "
                                   "(\"Locked, reboot required\")"),
    ))

_BL = _C + "src/platform/interface/platform_defaults_cf21bl.h"
CURRENT_CF21BL = dataclasses.replace(
    CURRENT, vehicle=VehicleName.CF21_BRUSHLESS,
    tag="2026.08 (commit 54f31e24), the Crazyflie 2.1 Brushless build (cf21bl_defconfig)",
    rate_kp_pwm_per_deg_s=200.0, rate_ki_pwm_per_deg=400.0,
    motor_pwm_bits=11,
    cubic_coef_n=BRUSHLESS_VMOTOR2THRUST,
    cubic_thrust_max_n=BRUSHLESS_THRUST_MAX_N, cubic_thrust_min_n=BRUSHLESS_THRUST_MIN_N,
    sources=tuple((k, {
        "attitude_kp": f"{_BL}:95", "attitude_ki": f"{_BL}:96", "attitude_kd": f"{_BL}:97",
        "attitude_i_limit_deg_s": f"{_BL}:99",
        "rate_kp_pwm_per_deg_s": f"{_BL}:77", "rate_ki_pwm_per_deg": f"{_BL}:78",
        "rate_kd_pwm_per_deg_s2": f"{_BL}:79 (D on the measurement, src/utils/src/pid.c:82-99)",
        "rate_i_limit_deg": f"{_BL}:81",
        "yaw_rate_kp_pwm_per_deg_s": f"{_BL}:89", "yaw_rate_ki_pwm_per_deg": f"{_BL}:90",
        "yaw_rate_i_limit_deg": f"{_BL}:93",
        "yaw_kp_1_s": f"{_BL}:107", "yaw_ki_1_s2": f"{_BL}:108", "yaw_kd": f"{_BL}:109",
        "yaw_i_limit_deg_s": f"{_BL}:111",
        "motor_pwm_bits": _C + "src/drivers/src/motors.c:617-618 (DShot, configs/"
                               "cf21bl_defconfig:4: the 16-bit ratio >> 5 to DShot's 11 "
                               "bits; below 47 it is 0, :620-623, under THRUST_MIN's duty)",
        "battery_compensation": _C + "Kconfig:86-89 (default y for PLATFORM_CF21BL), "
                                     "src/drivers/src/motors.c:180-222",
        "cubic_coef_n": f"{_BL}:68-71",
        "cubic_thrust_max_n": f"{_BL}:65 (CONFIG_THRUST_BAT_COMPENSATION_MAX_THRUST's "
                              "default 200 mN, Kconfig:115-119)",
        "cubic_thrust_min_n": f"{_BL}:61 (below it the PWM is 0: motors.c:199-202)",
    }.get(k, v)) for k, v in CURRENT.sources))

PRESETS = {p.name.value: p for p in (THESIS, LEGACY_2015, CURRENT)}
PRESET_NAMES = tuple(PRESETS)
# each vehicle's presets by name; a vehicle's first one is its default in simulation
VEHICLE_PRESETS = {
    VehicleName.CF21: PRESETS,
    VehicleName.CF21_BRUSHLESS: {CURRENT_CF21BL.name.value: CURRENT_CF21BL},
}


def firmware_preset(name, vehicle=VehicleName.CF21) -> FirmwarePreset:
    """The preset called ``name`` (``"thesis"``, ``"legacy-2015"``, ``"current"``, or a
    :class:`FirmwareName`) as the vehicle ``vehicle`` (a
    :class:`~agiletrack.core.params.VehicleName` or its value) runs it; a
    :class:`FirmwarePreset` is returned as it is.  A preset the vehicle does not have
    is a :class:`ConfigError` naming the ones it has."""
    if isinstance(name, FirmwarePreset):
        return name
    fname = parse_enum(FirmwareName, name, "firmware").value
    v = parse_enum(VehicleName, vehicle, "vehicle")
    own = VEHICLE_PRESETS[v]
    if fname not in own:
        raise ConfigError(f"firmware: the {v.value} has no {fname!r} preset; choose from: "
                          f"{', '.join(own)}")
    return own[fname]


def default_firmware(vehicle=VehicleName.CF21) -> FirmwarePreset:
    """The preset a simulation of ``vehicle`` runs unless told: ``thesis`` for the
    ``cf21`` (the reproduction's), ``current`` for the brushless."""
    return next(iter(VEHICLE_PRESETS[parse_enum(VehicleName, vehicle, "vehicle")].values()))


def describe_preset(preset: FirmwarePreset) -> list[tuple[str, object, str, str]]:
    """(field, value, unit, source) for each constant of ``preset``."""
    src = dict(preset.sources)
    return [(f.name, getattr(preset, f.name), f.metadata.get("unit", ""), src.get(f.name, ""))
            for f in dataclasses.fields(preset)
            if f.name not in ("name", "tag", "vehicle", "sources")]
