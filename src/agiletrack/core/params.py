"""Every physical constant of the Crazyflie 2.1 model, in one place.

Parameters are frozen, keyword-only dataclasses.  Each field carries its unit and
its source in the field metadata (``unit``, ``source``); vary them with
:func:`dataclasses.replace`.  Derived figures (hover RPM, speed limits, ...) are
computed properties, never typed in.

Sources: thesis Table 2.1 (rigid body, propellers), Table 2.2 (performance),
Eq. 2.11-2.12 (motors).  The firmware's constants are the presets of
:mod:`agiletrack.core.presets`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from agiletrack.core.errors import ConfigError


def _p(default: float, unit: str, source: str):
    return field(default=default, metadata={"unit": unit, "source": source})


@dataclass(frozen=True, kw_only=True)
class CrazyflieParams:
    """Physical model of the Crazyflie 2.1 (thesis §2.1).

    Every field has a ``unit`` and ``source`` in its metadata; see
    :func:`describe`.
    """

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

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ConfigError(f"CrazyflieParams.{f.name}: must be finite, got {v}")
            if v <= 0 and f.name not in ("motor_off_pwm", "eq211_volts_per_g2"):
                raise ConfigError(f"CrazyflieParams.{f.name}: must be > 0, got {v}")
        if self.eq211_volts_per_g2 >= 0:
            raise ConfigError("CrazyflieParams.eq211_volts_per_g2: must be < 0 (a concave curve)")
        if self.max_thrust_n <= self.weight_n:
            raise ConfigError("CrazyflieParams.max_thrust_n: must exceed the weight m*g")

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
    """(name, value, unit, source) for each field of a parameter dataclass."""
    return [(f.name, getattr(obj, f.name), f.metadata.get("unit", ""),
             f.metadata.get("source", "")) for f in dataclasses.fields(obj)]


CRAZYFLIE = CrazyflieParams()
ALTITUDE = AltitudeGains()
