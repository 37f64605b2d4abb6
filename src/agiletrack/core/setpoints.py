"""Thin conversions from the thesis's command forms onto the radio setpoint.

Every tracker ends with the radio setpoint ``(N, 4)`` =
``[roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm]`` that cflib's
``send_setpoint`` takes (conventions in :mod:`agiletrack.core.firmware`), so its
output can be sent to a real Crazyflie unchanged.

- :func:`from_thrust_attitude`: the thesis's ``v = [T_d, phi_d, theta_d, r_d]``
  (Eq. 3.1; SI units, radians, body yaw rate ``r_d`` counter-clockwise positive).
- :class:`AltitudeHold` + :func:`from_attitude_altitude`: ``[phi_d, theta_d]`` with
  the altitude PID providing thrust (thesis §4, §5).

Each formula is one compiled kernel (:func:`base_pwm_of_thrust`,
:func:`thrust_of_base_pwm`, :func:`altitude_thrust`, :func:`radio_setpoint`): the
numpy functions run it over the batch, and the learning environment's compiled
step calls it per vehicle, so both get the same bits.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import ALTITUDE, CRAZYFLIE, AltitudeGains, CrazyflieParams
from agiletrack.core.state import PHI, THETA, VZ, Z
from agiletrack.core.units import pwm_of_rpm, rpm_of_pwm, rpm_of_thrust, thrust_of_rpm

# ------------------------------------------------------------ compiled kernels
# One copy of each formula; the numpy functions below call these over the batch, and
# the learning environment's compiled step calls them per vehicle.


@leaf
def base_pwm_of_thrust(thrust_n, ct4, rpm_per_pwm, rpm_offset, pwm_max):
    """Collective thrust [N] -> base PWM: ``4 C_T RPM^2`` and Eq. 2.11 inverted (the
    motor lag's steady state), negative thrust as 0, clipped to 0..``pwm_max``;
    ``ct4 = 4 C_T``."""
    pwm = pwm_of_rpm(rpm_of_thrust(max(thrust_n, 0.0), ct4), rpm_per_pwm, rpm_offset)
    return min(max(pwm, 0.0), pwm_max)


@leaf
def thrust_of_base_pwm(pwm, ct4, rpm_per_pwm, rpm_offset, motor_off_pwm):
    """Base PWM -> steady-state collective thrust [N] (Eq. 2.11, ``4 C_T RPM^2``)."""
    return thrust_of_rpm(rpm_of_pwm(pwm, rpm_per_pwm, rpm_offset, motor_off_pwm), ct4)


@leaf
def altitude_thrust(ez, evz, az_ref, phi, theta, integral, dt, kp, kd, ki, i_lim, min_cos,
                    mass, g):
    """The altitude PID of :class:`AltitudeHold` for one vehicle: position and velocity
    errors ``ez``, ``evz``, reference acceleration ``az_ref``, attitude ``phi``,
    ``theta``, the integral before the step.  Returns ``(thrust_n, integral)``."""
    integral = min(max(integral + ez * dt, -i_lim), i_lim)
    az = az_ref + kp * ez + kd * evz + ki * integral
    tilt = max(math.cos(phi) * math.cos(theta), min_cos)
    return mass * (g + az) / tilt, integral


@leaf
def radio_setpoint(thrust_n, phi_rad, theta_rad, r_rad_s, ct4, rpm_per_pwm, rpm_offset, pwm_max,
                   out):
    """Eq. 3.1 command -> radio setpoint row ``out (4,)`` (:func:`from_thrust_attitude`)."""
    out[0] = math.degrees(phi_rad)
    out[1] = math.degrees(theta_rad)
    out[2] = -math.degrees(r_rad_s)
    out[3] = base_pwm_of_thrust(thrust_n, ct4, rpm_per_pwm, rpm_offset, pwm_max)


@leaf
def _base_pwm_all(thrust, ct4, rpm_per_pwm, rpm_offset, pwm_max, out):
    for i in range(thrust.shape[0]):
        out[i] = base_pwm_of_thrust(thrust[i], ct4, rpm_per_pwm, rpm_offset, pwm_max)


@leaf
def _thrust_all(pwm, ct4, rpm_per_pwm, rpm_offset, motor_off_pwm, out):
    for i in range(pwm.shape[0]):
        out[i] = thrust_of_base_pwm(pwm[i], ct4, rpm_per_pwm, rpm_offset, motor_off_pwm)


@leaf
def _setpoint_all(thrust, phi, theta, r, ct4, rpm_per_pwm, rpm_offset, pwm_max, out):
    for i in range(thrust.shape[0]):
        radio_setpoint(thrust[i], phi[i], theta[i], r[i], ct4, rpm_per_pwm, rpm_offset, pwm_max,
                       out[i])


@leaf
def _altitude_all(z_ref, vz_ref, az_ref, state, integral, dt, kp, kd, ki, i_lim, min_cos, mass,
                  g, out):
    for i in range(state.shape[0]):
        out[i], integral[i] = altitude_thrust(
            z_ref[i] - state[i, Z], vz_ref[i] - state[i, VZ], az_ref[i], state[i, PHI],
            state[i, THETA], integral[i], dt, kp, kd, ki, i_lim, min_cos, mass, g)


# ------------------------------------------------------------ numpy functions
def _flat(x, shape=None) -> np.ndarray:
    """``x`` as a contiguous float64 vector (broadcast to ``shape`` first if given)."""
    x = np.asarray(x, dtype=float)
    if shape is not None:
        x = np.broadcast_to(x, shape)
    return np.ascontiguousarray(x).reshape(-1)


def thrust_to_pwm(thrust_n, params: CrazyflieParams = CRAZYFLIE) -> np.ndarray:
    """Collective thrust [N] ``(N,)`` -> base PWM, inverting ``4 C_T RPM^2`` and
    Eq. 2.11 (steady state of the motor lag); clipped to 0..65535
    (:func:`base_pwm_of_thrust` over the array)."""
    t = np.asarray(thrust_n, dtype=float)
    out = np.empty(t.shape)
    _base_pwm_all(_flat(t), 4.0 * params.thrust_coef_n_rpm2, params.rpm_per_pwm,
                  params.rpm_offset, params.pwm_max, out.reshape(-1))
    return out[()]


def pwm_to_thrust(pwm, params: CrazyflieParams = CRAZYFLIE) -> np.ndarray:
    """Base PWM -> steady-state collective thrust [N] (inverse of :func:`thrust_to_pwm`
    on the spinning range; :func:`thrust_of_base_pwm` over the array)."""
    x = np.asarray(pwm, dtype=float)
    out = np.empty(x.shape)
    _thrust_all(_flat(x), 4.0 * params.thrust_coef_n_rpm2, params.rpm_per_pwm,
                params.rpm_offset, params.motor_off_pwm, out.reshape(-1))
    return out[()]


def from_thrust_attitude(thrust_n, phi_rad, theta_rad, r_rad_s,
                         params: CrazyflieParams = CRAZYFLIE) -> np.ndarray:
    """Eq. 3.1 command ``[T_d, phi_d, theta_d, r_d]`` (each ``(N,)``) -> radio setpoint ``(N, 4)``.

    The yaw rate changes sign: cflib's yaw rate is clockwise-positive
    (:func:`radio_setpoint` per vehicle).
    """
    thrust_n = np.asarray(thrust_n, dtype=float)
    n = thrust_n.shape[0]
    out = np.empty((n, 4))
    _setpoint_all(_flat(thrust_n), _flat(phi_rad, (n,)), _flat(theta_rad, (n,)),
                  _flat(r_rad_s, (n,)), 4.0 * params.thrust_coef_n_rpm2, params.rpm_per_pwm,
                  params.rpm_offset, params.pwm_max, out)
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
        """Collective thrust [N] ``(N,)`` for the observed state ``(N, 12)``
        (:func:`altitude_thrust` per vehicle)."""
        g = self.gains
        p = self.params
        n = self.integral_m_s.shape[0]
        state = np.asarray(state, dtype=float)
        if state.ndim != 2 or state.shape[0] != n or state.shape[1] <= THETA:
            raise ConfigError(f"AltitudeHold.thrust_n: state must be ({n}, 12), got {state.shape}")
        out = np.empty(n)
        _altitude_all(_flat(z_ref_m, (n,)), _flat(vz_ref_m_s, (n,)), _flat(az_ref_m_s2, (n,)),
                      state, self.integral_m_s, self.dt_s, g.kp_1_s2, g.kd_1_s, g.ki_1_s3,
                      g.i_limit_m_s, self.min_cos, p.mass_kg, p.gravity_m_s2, out)
        return out


def from_attitude_altitude(phi_rad, theta_rad, state, hold: AltitudeHold, z_ref_m,
                           vz_ref_m_s=0.0, az_ref_m_s2=0.0, r_rad_s=0.0) -> np.ndarray:
    """``[phi_d, theta_d]`` + altitude hold -> radio setpoint ``(N, 4)`` (thesis §4, §5)."""
    thrust = hold.thrust_n(state, z_ref_m, vz_ref_m_s, az_ref_m_s2)
    return from_thrust_attitude(thrust, phi_rad, theta_rad, r_rad_s, hold.params)
