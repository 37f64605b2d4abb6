"""Thin conversions from the thesis's command forms onto the radio setpoint.

Every tracker ends with the radio setpoint ``(N, 4)`` =
``[roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm]`` that cflib's
``send_setpoint`` takes (conventions in :mod:`agiletrack.core.firmware`), so its
output can be sent to a real Crazyflie unchanged.

- :func:`from_thrust_attitude`: the thesis's ``v = [T_d, phi_d, theta_d, r_d]``
  (Eq. 3.1; SI units, radians, body yaw rate ``r_d`` counter-clockwise positive).
- :class:`AltitudeHold` + :func:`from_attitude_altitude`: ``[phi_d, theta_d]`` with
  the altitude PID providing thrust (thesis §4, §5).

The thrust field depends on the firmware preset the vehicle runs
(:mod:`agiletrack.core.presets`): ``thesis`` and ``legacy-2015`` take Eq. 2.11's
command (the 2015 firmware's, measured through its own battery compensation);
``current`` takes thrust units that its cubic battery compensation turns into a
duty, so the field for a collective thrust is that compensation inverted on the
tracker's model of the vehicle (:func:`setpoint_of_thrust`, :func:`pack_thrust_map`).

Each formula is one compiled kernel (:func:`base_pwm_of_thrust`,
:func:`thrust_of_base_pwm`, :func:`setpoint_of_thrust`, :func:`thrust_of_setpoint`,
:func:`altitude_thrust`, :func:`radio_setpoint`): the numpy functions run it over the
batch, and the learning environment's compiled step calls it per vehicle, so both
get the same bits.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core import firmware as fwm
from agiletrack.core._jit import leaf
from agiletrack.core.dynamics import eq211_command_of_volts, eq211_volts_of_command
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import (
    ALTITUDE,
    CRAZYFLIE,
    AltitudeGains,
    CrazyflieParams,
    MotorCommand,
)
from agiletrack.core.presets import THESIS, BatteryCompensation, FirmwarePreset
from agiletrack.core.state import PHI, THETA, VZ, Z
from agiletrack.core.units import pwm_of_rpm, rpm_of_pwm, rpm_of_thrust, thrust_of_rpm

# the packed thrust map (pack_thrust_map): the tracker's vehicle model and the preset's
# compensation
(TM_COMP, TM_CT4, TM_RPM_A, TM_RPM_B, TM_PWM_MAX, TM_MOTOR_OFF, TM_EQ_FS, TM_EQ_A1, TM_EQ_A2,
 TM_C0, TM_C1, TM_C2, TM_C3, TM_TMAX, TM_DUTY, TM_VBAT) = range(16)
N_TM = 16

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
def setpoint_of_thrust(thrust_n, TM):
    """Collective thrust [N] -> the setpoint's thrust field for the packed thrust map
    ``TM``: the motors' steady state (``4 C_T RPM^2``, Eq. 2.11), clipped to
    0..65535 (:func:`base_pwm_of_thrust`); for the ``current`` preset that command's
    motor voltage (the 2015 curve Eq. 2.11 was measured through) through the current
    firmware's thrust-of-voltage cubic, in its thrust units (65535 = ``TMAX`` per motor)."""
    pwm = base_pwm_of_thrust(thrust_n, TM[TM_CT4], TM[TM_RPM_A], TM[TM_RPM_B], TM[TM_PWM_MAX])
    if TM[TM_COMP] != fwm.COMP_CUBIC:
        return pwm
    if TM[TM_DUTY] != 0.0:  # a duty motor: its voltage is the duty of the battery
        volts = pwm / fwm.UINT16_MAX * TM[TM_VBAT]
    else:  # the command within Eq. 2.11's range (the plant holds a motor at its top, 65535)
        volts = eq211_volts_of_command(pwm, TM[TM_EQ_FS], TM[TM_EQ_A1], TM[TM_EQ_A2])
    units = fwm.cubic_thrust(volts, TM[TM_C0], TM[TM_C1], TM[TM_C2], TM[TM_C3]) \
        / TM[TM_TMAX] * fwm.UINT16_MAX
    return min(max(units, 0.0), fwm.UINT16_MAX)


@leaf
def thrust_of_setpoint(cmd, TM):
    """The setpoint's thrust field -> steady-state collective thrust [N]: the inverse
    of :func:`setpoint_of_thrust` on the spinning range (no integer rounding)."""
    if TM[TM_COMP] == fwm.COMP_CUBIC:
        volts = fwm.cubic_volts(cmd / fwm.UINT16_MAX * TM[TM_TMAX], TM[TM_C0], TM[TM_C1],
                                TM[TM_C2], TM[TM_C3])
        if TM[TM_DUTY] != 0.0:
            cmd = min(volts / TM[TM_VBAT] * fwm.UINT16_MAX, TM[TM_PWM_MAX])
        else:
            cmd = min(eq211_command_of_volts(volts, TM[TM_EQ_FS], TM[TM_EQ_A1],
                                             TM[TM_EQ_A2]), TM[TM_PWM_MAX])
    return thrust_of_base_pwm(cmd, TM[TM_CT4], TM[TM_RPM_A], TM[TM_RPM_B], TM[TM_MOTOR_OFF])


@leaf
def radio_setpoint(thrust_n, phi_rad, theta_rad, r_rad_s, TM, out):
    """Eq. 3.1 command -> radio setpoint row ``out (4,)`` (:func:`from_thrust_attitude`)."""
    out[0] = math.degrees(phi_rad)
    out[1] = math.degrees(theta_rad)
    out[2] = -math.degrees(r_rad_s)
    out[3] = setpoint_of_thrust(thrust_n, TM)


@leaf
def _setpoint_thrust_all(thrust, TM, out):
    for i in range(thrust.shape[0]):
        out[i] = setpoint_of_thrust(thrust[i], TM)


@leaf
def _thrust_all(cmd, TM, out):
    for i in range(cmd.shape[0]):
        out[i] = thrust_of_setpoint(cmd[i], TM)


@leaf
def _setpoint_all(thrust, phi, theta, r, TM, out):
    for i in range(thrust.shape[0]):
        radio_setpoint(thrust[i], phi[i], theta[i], r[i], TM, out[i])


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


def pack_thrust_map(params: CrazyflieParams = CRAZYFLIE,
                    firmware: FirmwarePreset = THESIS) -> np.ndarray:
    """The thrust map ``(N_TM,)`` of a vehicle model ``params`` under ``firmware``."""
    tm = np.zeros(N_TM)
    # the legacy compensation is the one Eq. 2.11 was measured through: its command is
    # Eq. 2.11's PWM, as the thesis's is
    tm[TM_COMP] = (fwm.COMP_CUBIC if firmware.battery_compensation is BatteryCompensation.CUBIC
                   else fwm.COMP_NONE)
    tm[TM_CT4] = 4.0 * params.thrust_coef_n_rpm2
    tm[TM_RPM_A] = params.rpm_per_pwm
    tm[TM_RPM_B] = params.rpm_offset
    tm[TM_PWM_MAX] = params.pwm_max
    tm[TM_MOTOR_OFF] = params.motor_off_pwm
    tm[TM_EQ_FS] = params.eq211_full_scale_g
    tm[TM_EQ_A1] = params.eq211_volts_per_g
    tm[TM_EQ_A2] = params.eq211_volts_per_g2
    if firmware.battery_compensation is BatteryCompensation.CUBIC:
        tm[TM_C0:TM_C3 + 1] = firmware.cubic_coef_n
        tm[TM_TMAX] = firmware.cubic_thrust_max_n
    tm[TM_DUTY] = 1.0 if params.motor_command is MotorCommand.DUTY else 0.0
    tm[TM_VBAT] = params.battery_voltage_v
    return tm


def thrust_to_setpoint(thrust_n, params: CrazyflieParams = CRAZYFLIE,
                       firmware: FirmwarePreset = THESIS) -> np.ndarray:
    """Collective thrust [N] ``(N,)`` -> the setpoint's thrust field under ``firmware``
    (:func:`setpoint_of_thrust` over the array): for ``thesis`` the base PWM,
    inverting ``4 C_T RPM^2`` and Eq. 2.11 (steady state of the motor lag), clipped
    to 0..65535."""
    t = np.asarray(thrust_n, dtype=float)
    out = np.empty(t.shape)
    _setpoint_thrust_all(_flat(t), pack_thrust_map(params, firmware), out.reshape(-1))
    return out[()]


def setpoint_to_thrust(cmd, params: CrazyflieParams = CRAZYFLIE,
                       firmware: FirmwarePreset = THESIS) -> np.ndarray:
    """The setpoint's thrust field -> steady-state collective thrust [N] (inverse of
    :func:`thrust_to_setpoint` on the spinning range; :func:`thrust_of_setpoint`)."""
    x = np.asarray(cmd, dtype=float)
    out = np.empty(x.shape)
    _thrust_all(_flat(x), pack_thrust_map(params, firmware), out.reshape(-1))
    return out[()]


# the thesis preset's names: its thrust field is the base PWM
thrust_to_pwm = thrust_to_setpoint
pwm_to_thrust = setpoint_to_thrust


def from_thrust_attitude(thrust_n, phi_rad, theta_rad, r_rad_s,
                         params: CrazyflieParams = CRAZYFLIE,
                         firmware: FirmwarePreset = THESIS) -> np.ndarray:
    """Eq. 3.1 command ``[T_d, phi_d, theta_d, r_d]`` (each ``(N,)``) -> radio setpoint ``(N, 4)``
    for a vehicle running ``firmware``.

    The yaw rate changes sign: cflib's yaw rate is clockwise-positive
    (:func:`radio_setpoint` per vehicle).
    """
    thrust_n = np.asarray(thrust_n, dtype=float)
    n = thrust_n.shape[0]
    out = np.empty((n, 4))
    _setpoint_all(_flat(thrust_n), _flat(phi_rad, (n,)), _flat(theta_rad, (n,)),
                  _flat(r_rad_s, (n,)), pack_thrust_map(params, firmware), out)
    return out


class AltitudeHold:
    """Altitude PID (thesis §4/§5 use one but give no gains; ours are in
    :class:`~agiletrack.core.params.AltitudeGains`).

    ``a_z = a_z,ref + kp (z_ref - z) + kd (vz_ref - vz) + ki int(z_ref - z)``,
    ``T = m (g + a_z) / (cos(phi) cos(theta))`` with the tilt compensation capped
    at ``max_tilt_comp_deg``.  Runs at the control rate; state is ``(N,)``.
    """

    def __init__(self, n: int, *, dt_s: float, gains: AltitudeGains = ALTITUDE,
                 params: CrazyflieParams = CRAZYFLIE, firmware: FirmwarePreset = THESIS):
        if dt_s <= 0:
            raise ConfigError(f"AltitudeHold.dt_s: must be > 0, got {dt_s}")
        self.gains = gains
        self.params = params
        #: the firmware the thrust goes to (its thrust field, :func:`thrust_to_setpoint`)
        self.firmware = firmware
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
    return from_thrust_attitude(thrust, phi_rad, theta_rad, r_rad_s, hold.params, hold.firmware)


def max_collective_thrust_n(params: CrazyflieParams = CRAZYFLIE,
                            firmware: FirmwarePreset = THESIS) -> float:
    """The largest collective thrust [N] a setpoint can ask of ``firmware`` on the model
    ``params``: four motors at full PWM for ``thesis``; for the real presets the
    commander's clamp (``thrust_max_raw``) through the battery compensation."""
    if firmware == THESIS:
        return params.motor_max_thrust_n
    return float(setpoint_to_thrust(float(firmware.thrust_max_raw), params, firmware))
