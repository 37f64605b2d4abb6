"""Thin conversions from the thesis's command forms onto the radio setpoint.

Every tracker ends with the radio setpoint ``(N, 4)`` =
``[roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm]`` that cflib's
``send_setpoint`` takes (conventions in :mod:`agiletrack.core.firmware`), so its
output can be sent to a real Crazyflie unchanged.

- :func:`from_thrust_attitude`: the thesis's ``v = [T_d, phi_d, theta_d, r_d]``
  (Eq. 3.1; SI units, radians, body yaw rate ``r_d`` counter-clockwise positive).
- :class:`AltitudeHold` + :func:`from_attitude_altitude`: ``[phi_d, theta_d]`` with
  the altitude PID providing thrust (thesis §4, §5).
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core.errors import ConfigError
from agiletrack.core.params import ALTITUDE, CRAZYFLIE, AltitudeGains, CrazyflieParams


def thrust_to_pwm(thrust_n, params: CrazyflieParams = CRAZYFLIE) -> np.ndarray:
    """Collective thrust [N] ``(N,)`` -> base PWM, inverting ``4 C_T RPM^2`` and
    Eq. 2.11 (steady state of the motor lag); clipped to 0..65535."""
    t = np.maximum(np.asarray(thrust_n, dtype=float), 0.0)
    rpm = np.sqrt(t / (4.0 * params.thrust_coef_n_rpm2))
    pwm = (rpm - params.rpm_offset) / params.rpm_per_pwm
    return np.clip(pwm, 0.0, params.pwm_max)


def pwm_to_thrust(pwm, params: CrazyflieParams = CRAZYFLIE) -> np.ndarray:
    """Base PWM -> steady-state collective thrust [N] (inverse of :func:`thrust_to_pwm`
    on the spinning range)."""
    pwm = np.asarray(pwm, dtype=float)
    rpm = np.where(pwm < params.motor_off_pwm, 0.0, params.rpm_per_pwm * pwm + params.rpm_offset)
    return 4.0 * params.thrust_coef_n_rpm2 * rpm * rpm


def from_thrust_attitude(thrust_n, phi_rad, theta_rad, r_rad_s,
                         params: CrazyflieParams = CRAZYFLIE) -> np.ndarray:
    """Eq. 3.1 command ``[T_d, phi_d, theta_d, r_d]`` (each ``(N,)``) -> radio setpoint ``(N, 4)``.

    The yaw rate changes sign: cflib's yaw rate is clockwise-positive.
    """
    thrust_n = np.asarray(thrust_n, dtype=float)
    out = np.empty((thrust_n.shape[0], 4))
    out[:, 0] = np.degrees(phi_rad)
    out[:, 1] = np.degrees(theta_rad)
    out[:, 2] = -np.degrees(r_rad_s)
    out[:, 3] = thrust_to_pwm(thrust_n, params)
    return out


class AltitudeHold:
    """Altitude PID (thesis §4/§5 use one but give no gains; ours are in
    :class:`~agiletrack.core.params.AltitudeGains`).

    ``a_z = a_z,ref + kp (z_ref - z) + kd (vz_ref - vz) + ki int(z_ref - z)``,
    ``T = m (g + a_z) / (cos(phi) cos(theta))`` with the tilt compensation capped
    at ``max_tilt_comp_deg``.  Runs at the control rate; state is ``(N,)``.
    """

    def __init__(self, n: int, *, dt_s: float, gains: AltitudeGains = ALTITUDE,
                 params: CrazyflieParams = CRAZYFLIE):
        if dt_s <= 0:
            raise ConfigError(f"AltitudeHold.dt_s: must be > 0, got {dt_s}")
        self.gains = gains
        self.params = params
        self.dt_s = dt_s
        self.integral_m_s = np.zeros(n)
        #: the tilt compensation's floor: cos of ``gains.max_tilt_comp_deg``
        self.min_cos = math.cos(math.radians(gains.max_tilt_comp_deg))

    def reset(self) -> None:
        self.integral_m_s[:] = 0.0

    def thrust_n(self, state, z_ref_m, vz_ref_m_s=0.0, az_ref_m_s2=0.0) -> np.ndarray:
        """Collective thrust [N] ``(N,)`` for the observed state ``(N, 12)``."""
        g = self.gains
        ez = np.asarray(z_ref_m, dtype=float) - state[:, 2]
        evz = np.asarray(vz_ref_m_s, dtype=float) - state[:, 5]
        self.integral_m_s = np.clip(self.integral_m_s + ez * self.dt_s, -g.i_limit_m_s, g.i_limit_m_s)
        az = az_ref_m_s2 + g.kp_1_s2 * ez + g.kd_1_s * evz + g.ki_1_s3 * self.integral_m_s
        tilt = np.maximum(np.cos(state[:, 6]) * np.cos(state[:, 7]), self.min_cos)
        p = self.params
        return p.mass_kg * (p.gravity_m_s2 + az) / tilt


def from_attitude_altitude(phi_rad, theta_rad, state, hold: AltitudeHold, z_ref_m,
                           vz_ref_m_s=0.0, az_ref_m_s2=0.0, r_rad_s=0.0) -> np.ndarray:
    """``[phi_d, theta_d]`` + altitude hold -> radio setpoint ``(N, 4)`` (thesis §4, §5)."""
    thrust = hold.thrust_n(state, z_ref_m, vz_ref_m_s, az_ref_m_s2)
    r = np.broadcast_to(np.asarray(r_rad_s, dtype=float), thrust.shape)
    return from_thrust_attitude(thrust, phi_rad, theta_rad, r, hold.params)
