"""Every physical constant of the vehicle models, in one place.

Parameters are frozen, keyword-only dataclasses.  Each field carries its unit and
its source in the field metadata (``unit``, ``source``); vary them with
:func:`dataclasses.replace`.  Derived figures (hover RPM, speed limits, ...) are
computed properties, never typed in.

Two vehicles (:class:`VehicleName`):

- ``cf21``, the Crazyflie 2.1 of the thesis (:data:`CRAZYFLIE`): Table 2.1 (rigid body,
  propellers), Table 2.2 (performance), Eq. 2.11-2.12 (motors);
- ``cf21-brushless``, the Crazyflie 2.1 Brushless (:data:`CRAZYFLIE_BRUSHLESS`): the
  firmware's platform file (crazyflie-firmware 2026.08
  ``src/platform/interface/platform_defaults_cf21bl.h``) and the identified model of
  utiasDSL/drone-models (``drone_models/data/params.toml``, ``[cf21B_500]``), with the
  decisions named in each field's source (docs/vehicles.md).

A vehicle's own sources are its ``sources`` (:meth:`CrazyflieParams.source`); the
field metadata's are the ``cf21``'s.  The firmware's constants are the presets of
:mod:`agiletrack.core.presets`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

import numpy as np

from agiletrack.core.checks import parse_enum
from agiletrack.core.errors import ConfigError


class VehicleName(enum.Enum):
    """The vehicles modelled: the plant's parameters and the firmware build they fly."""

    CF21 = "cf21"                       # Crazyflie 2.1, brushed motors (the thesis's)
    CF21_BRUSHLESS = "cf21-brushless"   # Crazyflie 2.1 Brushless


class MotorCommand(enum.Enum):
    """What a motor's state (the lagged command of Eq. 2.12) measures, which
    ``rpm = rpm_per_pwm x state + rpm_offset`` turns into a speed."""

    # Eq. 2.11's PWM: the 2015 firmware's command, which a duty ratio reaches through
    # that firmware's compensation curve (the eq211_* fields; docs/firmware.md#decisions)
    EQ211 = "eq211"
    # the 16-bit duty ratio itself: the speed is affine in the motor voltage, duty x the
    # battery voltage (an ESC's throttle; the brushless vehicle)
    DUTY = "duty"


def _p(default: float, unit: str, source: str):
    return field(default=default, metadata={"unit": unit, "source": source})


_NOT_NUMBERS = ("vehicle", "motor_command", "sources")


@dataclass(frozen=True, kw_only=True)
class CrazyflieParams:
    """Physical model of a Crazyflie (thesis §2.1; the defaults are the ``cf21``'s).

    Every field has a ``unit`` and ``source`` in its metadata; ``sources`` overrides
    the source of the fields it names (another vehicle's); see :func:`describe`.
    """

    vehicle: VehicleName = field(default=VehicleName.CF21, metadata={
        "unit": "choice", "source": "the vehicle these parameters model (the firmware build it "
                              "flies: core.presets)"})
    motor_command: MotorCommand = field(default=MotorCommand.EQ211, metadata={
        "unit": "choice", "source": "Eq. 2.11 (the command its fit was measured through)"})

    mass_kg: float = _p(0.034, "kg", "Table 2.1")
    arm_length_m: float = _p(39.7e-3, "m", "Table 2.1")
    ixx_kg_m2: float = _p(1.395e-5, "kg m^2", "Table 2.1")
    iyy_kg_m2: float = _p(1.436e-5, "kg m^2", "Table 2.1")
    izz_kg_m2: float = _p(2.173e-5, "kg m^2", "Table 2.1")
    thrust_coef_n_rpm2: float = _p(3.1582e-10, "N/rpm^2", "Table 2.1 (C_T)")
    torque_coef_nm_rpm2: float = _p(7.9379e-12, "N m/rpm^2", "Table 2.1 (propeller C_D)")
    gravity_m_s2: float = _p(9.81, "m/s^2", "Table 2.2")
    air_density_kg_m3: float = _p(1.225, "kg/m^3", "Table 2.2")
    body_drag_coef: float = _p(0.9, "1", "Table 2.2 (body C_D)")
    effective_area_m2: float = _p(8.1e-3, "m^2", "Table 2.2")
    max_thrust_n: float = _p(0.41202, "N", "Table 2.2 (T_max, feasibility only)")
    rpm_per_pwm: float = _p(0.2685, "rpm/pwm", "Eq. 2.11 slope")
    rpm_offset: float = _p(4070.3, "rpm", "Eq. 2.11 offset")
    motor_pole_rad_s: float = _p(15.4666, "rad/s", "Eq. 2.12")
    pwm_max: float = _p(65535.0, "pwm", "16-bit motor command (§2.1.1)")
    motor_off_pwm: float = _p(
        1.0, "pwm",
        "decision: below this actual PWM the motor is stopped (Eq. 2.11 is an affine fit "
        "of the spinning range; a stopped motor gives no thrust)")
    crash_speed_m_s: float = _p(
        1.0, "m/s", "decision: touching the ground faster than this is a crash")
    battery_voltage_v: float = _p(
        3.7, "V", "decision: a LiPo at mid-charge (the firmware's own figure, crazyflie-firmware "
        "2026.08 src/drivers/src/motors.c:186-187); what the motors get at full duty and what "
        "the real presets' battery compensation reads")
    # Eq. 2.11 maps the 2015 firmware's motor command, which that firmware's battery
    # compensation turns into a motor voltage (decision, docs/firmware.md#decisions): a
    # motor at voltage V turns at Eq. 2.11 of the command this curve gives V for
    eq211_full_scale_g: float = _p(
        60.0, "g (per 65536)", "crazyflie-firmware 2015.08.1 drivers/src/motors.c:217: the "
        "command Eq. 2.11 was measured through, read as grams")
    eq211_volts_per_g: float = _p(
        0.088, "V/g", "crazyflie-firmware 2015.08.1 drivers/src/motors.c:218")
    eq211_volts_per_g2: float = _p(
        -0.0006239, "V/g^2", "crazyflie-firmware 2015.08.1 drivers/src/motors.c:218")

    sources: tuple[tuple[str, str], ...] = field(default=(), metadata={
        "unit": "", "source": "where this vehicle's values come from, per field"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "vehicle", parse_enum(VehicleName, self.vehicle,
                                                       "CrazyflieParams.vehicle"))
        object.__setattr__(self, "motor_command", parse_enum(
            MotorCommand, self.motor_command, "CrazyflieParams.motor_command"))
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(dict(self.sources)) - names)
        if unknown:
            raise ConfigError(f"CrazyflieParams.sources: unknown fields {unknown}")
        for f in dataclasses.fields(self):
            if f.name in _NOT_NUMBERS:
                continue
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ConfigError(f"CrazyflieParams.{f.name}: must be finite, got {v}")
            if v <= 0 and f.name not in ("motor_off_pwm", "eq211_volts_per_g2"):
                raise ConfigError(f"CrazyflieParams.{f.name}: must be > 0, got {v}")
        if self.eq211_volts_per_g2 >= 0:
            raise ConfigError("CrazyflieParams.eq211_volts_per_g2: must be < 0 (a concave curve)")
        if self.max_thrust_n <= self.weight_n:
            raise ConfigError("CrazyflieParams.max_thrust_n: must exceed the weight m*g")

    def source(self, field_name: str) -> str:
        """Where this vehicle's value of ``field_name`` comes from."""
        own = dict(self.sources)
        if field_name in own:
            return own[field_name]
        return next(f for f in dataclasses.fields(self) if f.name == field_name
                    ).metadata.get("source", "")

    @property
    def title(self) -> str:
        """The vehicle's name in words (a table's title)."""
        return VEHICLE_TITLES[self.vehicle]

    # ------------------------------------------------------------------ derived
    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def drag_k_kg_m(self) -> float:
        """Quadratic body-drag factor ``rho C_D A_eff / 2`` [kg/m] (Eq. 2.5)."""
        return 0.5 * self.air_density_kg_m3 * self.body_drag_coef * self.effective_area_m2

    # Eq. 2.11 and 4 C_T RPM^2 are the compiled kernels of core.units, imported on use
    # (this module stays free of numba)
    @property
    def hover_rpm(self) -> float:
        """RPM per motor at which four motors carry the weight (``C_T RPM^2 = mg/4``)."""
        from agiletrack.core.units import rpm_of_thrust
        return rpm_of_thrust(self.weight_n, 4.0 * self.thrust_coef_n_rpm2)

    @property
    def hover_pwm(self) -> float:
        """PWM per motor at hover, by inverting Eq. 2.11."""
        return self.rpm_to_pwm(self.hover_rpm)

    def rpm_to_pwm(self, rpm: float) -> float:
        """Eq. 2.11 inverted: the PWM at which a motor turns at ``rpm``."""
        from agiletrack.core.units import pwm_of_rpm
        return pwm_of_rpm(float(rpm), self.rpm_per_pwm, self.rpm_offset)

    @property
    def motor_max_thrust_n(self) -> float:
        """Total thrust of four motors at full PWM (Eq. 2.11 at 65535); larger than
        the Table 2.2 ``T_max`` used for feasibility."""
        from agiletrack.core.units import rpm_of_pwm, thrust_of_rpm
        rpm = rpm_of_pwm(self.pwm_max, self.rpm_per_pwm, self.rpm_offset, self.motor_off_pwm)
        return thrust_of_rpm(rpm, 4.0 * self.thrust_coef_n_rpm2)

    @property
    def max_forward_speed_m_s(self) -> float:
        """Eq. 2.28b: level flight at full thrust, drag balancing the horizontal thrust."""
        return math.sqrt(self.a_max_m_s2(0.0) * self.mass_kg / self.drag_k_kg_m)

    @property
    def max_climb_rate_m_s(self) -> float:
        """Eq. 2.28a solved with Table 2.2: 4.19 m/s.  The thesis prints 2.96 m/s,
        which Table 2.2 does not reproduce (2.96 m/s would need about 1.9x the
        drag area); we report the computed figure."""
        excess = self.max_thrust_n - self.weight_n
        return math.sqrt(excess / self.drag_k_kg_m)

    def a_max_m_s2(self, speed_m_s):
        """Max horizontal acceleration at altitude hold and horizontal speed ``v``
        (Eq. 2.27 at ``T_max``, Fig. 2.5).  Accepts scalars or arrays."""
        t = self.max_thrust_n
        ratio = self.weight_n / t
        a0 = math.sqrt(1.0 - ratio * ratio) * t / self.mass_kg
        v = np.asarray(speed_m_s, dtype=float)
        out = a0 - self.drag_k_kg_m * v * v / self.mass_kg
        return float(out) if out.ndim == 0 else out


@dataclass(frozen=True, kw_only=True)
class AltitudeGains:
    """Altitude PID (not given in the thesis; tuned here, see docs/model.md).

    Output is a vertical acceleration command [m/s^2] added to gravity and
    divided by ``cos(phi) cos(theta)`` to give the collective thrust.
    """

    kp_1_s2: float = _p(40.0, "1/s^2", "tuned: sweep {12..40} with cem under a 10 % mass error")
    ki_1_s3: float = _p(60.0, "1/s^3",
                        "tuned: a 10 % mass error costs 0.8 cm of z RMS, 4.2 at ki 6")
    kd_1_s: float = _p(12.0, "1/s", "tuned")
    i_limit_m_s: float = _p(0.5, "m s", "decision: bounds integral wind-up")
    max_tilt_comp_deg: float = _p(60.0, "deg", "decision: tilt compensation capped here")


def describe(obj) -> list[tuple[str, float, str, str]]:
    """(name, value, unit, source) for each field of a parameter dataclass (a
    vehicle's own sources where it has them; its ``sources`` field left out)."""
    own = dict(getattr(obj, "sources", ()) or ())
    return [(f.name, getattr(obj, f.name), f.metadata.get("unit", ""),
             own.get(f.name, f.metadata.get("source", "")))
            for f in dataclasses.fields(obj) if f.name != "sources"]


CRAZYFLIE = CrazyflieParams()
ALTITUDE = AltitudeGains()

VEHICLE_TITLES = {VehicleName.CF21: "Crazyflie 2.1",
                  VehicleName.CF21_BRUSHLESS: "Crazyflie 2.1 Brushless"}

# ------------------------------------------------------ the Crazyflie 2.1 Brushless
_BL = "crazyflie-firmware 2026.08 src/platform/interface/platform_defaults_cf21bl.h"
_DM = ("utiasDSL/drone-models (commit 35982d3f) drone_models/data/params.toml "
       "[cf21B_500]")
# the firmware's thrust of one motor at motor voltage V [N]: c0 + c1 V + c2 V^2 + c3 V^3,
# measured on this vehicle (VMOTOR2THRUST0..3; the same four in drone-models' vmotor2thrust)
BRUSHLESS_VMOTOR2THRUST = (-0.014058926705279723, 0.04265273261724981,
                           0.0018327760144017432, 0.0020576974784587178)  # :68-71
BRUSHLESS_THRUST_MIN_N = 0.02136263065537499   # :61, per motor
BRUSHLESS_THRUST_MAX_N = 0.2                   # :65, per motor (the default build)
BRUSHLESS_THRUST2TORQUE_M = 0.00569278844371417  # :72
# drone-models' identified speed of a motor at voltage V: rpm = a0 + a1 V (vmotor2rpm)
BRUSHLESS_VMOTOR2RPM = (2938.3995608848436, 6001.834195381014)
# drone-models' identified horizontal rotor drag [N/(m/s)] of this vehicle and of the
# Crazyflie 2.x with the propellers of Table 2.1 ([cf2x_L250]; drag_matrix[0][0]): their
# ratio scales Table 2.2's drag area (decision: no quadratic drag is published for it)
BRUSHLESS_DRAG_XY = 0.02149163
CF2X_L250_DRAG_XY = 0.01471782
# the voltage range the thrust coefficient is fitted over: the compensation's own range
_FIT_SAMPLES = 201


def _cubic(v, c):
    return c[0] + v * (c[1] + v * (c[2] + v * c[3]))


def _cubic_root(thrust_n, c) -> float:
    """The motor voltage where the cubic gives ``thrust_n`` (bisection: it rises
    over 0..10 V)."""
    lo, hi = 0.0, 10.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _cubic(mid, c) < thrust_n:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def brushless_thrust_coef_n_rpm2() -> float:
    """``C_T`` of the brushless vehicle: the least-squares fit of ``C_T rpm(V)^2``
    (drone-models' ``rpm(V)``) to the firmware's thrust-of-voltage cubic, sampled
    uniformly in voltage from ``THRUST_MIN`` to ``THRUST_MAX``; so that on the nominal
    plant the firmware's compensation gives the thrust it believes."""
    v = np.linspace(_cubic_root(BRUSHLESS_THRUST_MIN_N, BRUSHLESS_VMOTOR2THRUST),
                    _cubic_root(BRUSHLESS_THRUST_MAX_N, BRUSHLESS_VMOTOR2THRUST),
                    _FIT_SAMPLES)
    rpm2 = (BRUSHLESS_VMOTOR2RPM[0] + BRUSHLESS_VMOTOR2RPM[1] * v) ** 2
    return float(np.sum(_cubic(v, BRUSHLESS_VMOTOR2THRUST) * rpm2) / np.sum(rpm2 * rpm2))


_BL_CT = brushless_thrust_coef_n_rpm2()
_UINT16_MAX = 65535.0  # the duty's full scale, CRAZYFLIE.pwm_max

CRAZYFLIE_BRUSHLESS = CrazyflieParams(
    vehicle=VehicleName.CF21_BRUSHLESS,
    motor_command=MotorCommand.DUTY,
    mass_kg=0.0393,
    arm_length_m=0.050,
    ixx_kg_m2=25e-6, iyy_kg_m2=28e-6, izz_kg_m2=49e-6,
    thrust_coef_n_rpm2=_BL_CT,
    torque_coef_nm_rpm2=BRUSHLESS_THRUST2TORQUE_M * _BL_CT,
    effective_area_m2=CRAZYFLIE.effective_area_m2 * BRUSHLESS_DRAG_XY / CF2X_L250_DRAG_XY,
    max_thrust_n=4.0 * BRUSHLESS_THRUST_MAX_N,
    rpm_per_pwm=BRUSHLESS_VMOTOR2RPM[1] * CRAZYFLIE.battery_voltage_v / _UINT16_MAX,
    rpm_offset=BRUSHLESS_VMOTOR2RPM[0],
    motor_pole_rad_s=15.416891997523813,
    sources=(
        ("vehicle", "the Crazyflie 2.1 Brushless"),
        ("motor_command", "decision: an ESC's throttle, the duty ratio (DShot, crazyflie-"
                          "firmware 2026.08 configs/cf21bl_defconfig:4); the speed affine in "
                          "the motor voltage (drone-models' vmotor2rpm)"),
        ("mass_kg", f"{_BL}:52 (CF_MASS: with propeller guards, the 350 mAh battery and a "
                    f"Lighthouse deck; drone-models' flown one weighs 43.38 g)"),
        ("arm_length_m", f"{_BL}:46 (ARM_LENGTH; drone-models' L = 0.035355 is it over "
                         f"sqrt 2)"),
        ("ixx_kg_m2", f"{_DM} J[0][0]"),
        ("iyy_kg_m2", f"{_DM} J[1][1]"),
        ("izz_kg_m2", f"{_DM} J[2][2]"),
        ("thrust_coef_n_rpm2", "least-squares fit of C_T rpm(V)^2 to the firmware's thrust "
                               f"cubic ({_BL}:68-71) over THRUST_MIN..THRUST_MAX (:61, :65), "
                               f"rpm(V) from {_DM} vmotor2rpm "
                               "(brushless_thrust_coef_n_rpm2)"),
        ("torque_coef_nm_rpm2", f"THRUST2TORQUE ({_BL}:72) times C_T"),
        ("gravity_m_s2", "Table 2.2"),
        ("air_density_kg_m3", "Table 2.2"),
        ("body_drag_coef", "Table 2.2 (body C_D; the drag area carries the difference)"),
        ("effective_area_m2", "decision: Table 2.2's area times the ratio of drone-models' "
                              "identified horizontal drag, [cf21B_500] over [cf2x_L250] "
                              "(0.02149 / 0.01472)"),
        ("max_thrust_n", f"4 x THRUST_MAX ({_BL}:65): the most the firmware's compensation "
                         "asks of a motor (feasibility)"),
        ("rpm_per_pwm", f"{_DM} vmotor2rpm[1] (6001.8 rpm/V) at full duty of the "
                        "battery_voltage_v battery, per 65535"),
        ("rpm_offset", f"{_DM} vmotor2rpm[0]"),
        ("motor_pole_rad_s", f"{_DM} rotor_dyn_coef_simple"),
        ("pwm_max", "16-bit duty (the ESC's throttle)"),
        ("motor_off_pwm", "decision: as the cf21's (the firmware's THRUST_MIN stops the "
                          "motors before it)"),
        ("crash_speed_m_s", "decision: as the cf21's"),
        ("battery_voltage_v", "decision: a 1S LiPo at mid-charge, as the cf21's"),
        ("eq211_full_scale_g", "not used by a duty motor (motor_command duty)"),
        ("eq211_volts_per_g", "not used by a duty motor (motor_command duty)"),
        ("eq211_volts_per_g2", "not used by a duty motor (motor_command duty)"),
    ))

VEHICLES = {VehicleName.CF21: CRAZYFLIE, VehicleName.CF21_BRUSHLESS: CRAZYFLIE_BRUSHLESS}
VEHICLE_NAMES = tuple(v.value for v in VehicleName)


def nominal_params(params: CrazyflieParams) -> CrazyflieParams:
    """The nominal model of the vehicle ``params`` describe (a plant scaled for a
    robustness study keeps its ``vehicle``): what its trackers believe in."""
    return VEHICLES[params.vehicle]


def vehicle_params(name) -> CrazyflieParams:
    """The nominal parameters of the vehicle ``name`` (``"cf21"``, ``"cf21-brushless"``
    or a :class:`VehicleName`); :class:`CrazyflieParams` are returned as they are."""
    if isinstance(name, CrazyflieParams):
        return name
    return VEHICLES[parse_enum(VehicleName, name, "vehicle")]
