"""Rigid-body and motor dynamics of the Crazyflie (thesis Eq. 2.1-2.12), compiled.

State per vehicle, Eq. 2.1 (SI units, radians), NWU inertial frame, body frame
x-forward / y-left / z-up, ZYX Euler angles::

    index  0  1  2  3   4   5   6    7      8    9  10 11
    name   x  y  z  vx  vy  vz  phi  theta  psi  p  q  r

``vx, vy, vz`` are *inertial* velocities (Eq. 2.1).  Eq. 2.3 writes the
translational dynamics for body velocities; rotating it into the inertial frame
(Eq. 2.6) removes the ``omega x v`` term and gives ``dv/dt = R_b^o F^b / m - g e_z``,
which is what :func:`derivatives` integrates.  Drag Eq. 2.5 acts on all three body
axes and is implemented as ``u|u|`` so it always opposes motion (docs/spec.md §1).

Motors (Eq. 2.11-2.12): the actual PWM of each motor follows the commanded PWM
through a first-order lag (pole 15.4666 rad/s); ``RPM = 0.2685 PWM + 4070.3``; a
motor whose actual PWM is below ``motor_off_pwm`` is stopped.  Thrust per motor is
``C_T RPM^2``; the yaw torque ``C_D RPM^2``.  Eq. 2.11's PWM is the 2015 firmware's
motor command, measured through its battery compensation (docs/firmware.md#decisions):
a firmware that drives the motors with a duty ratio (``current``) reaches Eq. 2.11
through :func:`eq211_command_of_volts`.  A vehicle whose ``motor_command`` is
``duty`` (the brushless one) has the duty itself as its motor state, its speed
affine in the motor voltage (``rpm_per_pwm`` is the rpm per volt at the battery's
full duty, per 65535).

Motor layout (X frame, seen from above, x forward)::

        M4 (front-left, CW)      M1 (front-right, CCW)
                      \\          /
                       +--------+      (y to the left)
                      /          \\
        M3 (back-left, CCW)      M2 (back-right, CW)

Moments (Eq. 2.9): ``Mx = d C_T/sqrt2 (-w1^2 - w2^2 + w3^2 + w4^2)``,
``My = d C_T/sqrt2 (-w1^2 + w2^2 + w3^2 - w4^2)``,
``Mz = C_D (-w1^2 + w2^2 - w3^2 + w4^2)``.

Parameters reach the compiled code as a flat float64 array built by
:func:`pack_params`; indices are the ``P_*`` constants.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core import state as sx
from agiletrack.core._jit import leaf
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams, MotorCommand
from agiletrack.core.state import (  # noqa: F401  (re-exported)
    N_EXTENDED,
    N_STATE,
    PHI,
    PSI,
    STATE_NAMES,
    THETA,
    VX,
    VY,
    VZ,
    X,
    Y,
    Z,
)
from agiletrack.core.state import N_MOTORS as N_MOTOR
from agiletrack.core.units import rpm_of_pwm

N_INTEGRATED = N_EXTENDED  # RK4 integrates the rigid body and the motor lags together
M1 = sx.MOTOR_PWM.start  # the first motor's actual PWM in the extended row

(P_MASS, P_G, P_IXX, P_IYY, P_IZZ, P_ARM, P_CT, P_CD, P_DRAG_K, P_RPM_A, P_RPM_B,
 P_POLE, P_PWM_MAX, P_MOTOR_OFF, P_CRASH_SPEED, P_FX, P_FY, P_FZ,
 P_INV_MASS, P_INV_IXX, P_INV_IYY, P_INV_IZZ, P_LEVER, P_VBAT, P_EQ_FS, P_EQ_A1,
 P_EQ_A2) = range(27)
# the plant model's per-vehicle differences (core.plant; nominal: 1, the pole, full scale, 0):
# each rotor's C_T (and C_D) factor, each motor's pole, the cap on the motors' command
# (battery sag), the centre of mass in the body frame, the wind velocity, the rotor radius
# of the ground effect (0: off)
P_KT1 = 27
P_POLE1 = 31
P_PWM_CAP, P_COMX, P_COMY, P_WX, P_WY, P_WZ, P_GE_R = range(35, 42)
# what a motor's state measures (CrazyflieParams.motor_command): MOTOR_EQ211 or MOTOR_DUTY
P_MOTOR_CMD = 42
N_PARAMS = 43
MOTOR_EQ211, MOTOR_DUTY = 0.0, 1.0


def pack_params(params: CrazyflieParams = CRAZYFLIE, disturbance_force_n=(0.0, 0.0, 0.0)
                ) -> np.ndarray:
    """Flat parameter array for the compiled kernels.

    ``disturbance_force_n``: a constant external force in the inertial frame [N]
    (wind, a tether; robustness studies), zero by default.
    """
    p = np.empty(N_PARAMS)
    p[P_FX:P_FZ + 1] = disturbance_force_n
    p[P_MASS] = params.mass_kg
    p[P_G] = params.gravity_m_s2
    p[P_IXX] = params.ixx_kg_m2
    p[P_IYY] = params.iyy_kg_m2
    p[P_IZZ] = params.izz_kg_m2
    p[P_ARM] = params.arm_length_m
    p[P_CT] = params.thrust_coef_n_rpm2
    p[P_CD] = params.torque_coef_nm_rpm2
    p[P_DRAG_K] = params.drag_k_kg_m
    p[P_RPM_A] = params.rpm_per_pwm
    p[P_RPM_B] = params.rpm_offset
    p[P_POLE] = params.motor_pole_rad_s
    p[P_PWM_MAX] = params.pwm_max
    p[P_MOTOR_OFF] = params.motor_off_pwm
    p[P_CRASH_SPEED] = params.crash_speed_m_s
    # derived once here so the hot loop multiplies instead of dividing
    p[P_INV_MASS] = 1.0 / params.mass_kg
    p[P_INV_IXX] = 1.0 / params.ixx_kg_m2
    p[P_INV_IYY] = 1.0 / params.iyy_kg_m2
    p[P_INV_IZZ] = 1.0 / params.izz_kg_m2
    p[P_LEVER] = params.arm_length_m * params.thrust_coef_n_rpm2 / math.sqrt(2.0)  # Eq. 2.9
    p[P_VBAT] = params.battery_voltage_v  # what the firmware's battery monitor reads
    p[P_EQ_FS] = params.eq211_full_scale_g  # Eq. 2.11's command <-> motor voltage
    p[P_EQ_A1] = params.eq211_volts_per_g
    p[P_EQ_A2] = params.eq211_volts_per_g2
    p[P_KT1:P_KT1 + N_MOTOR] = 1.0
    p[P_POLE1:P_POLE1 + N_MOTOR] = params.motor_pole_rad_s
    p[P_PWM_CAP] = params.pwm_max
    p[P_COMX:P_GE_R + 1] = 0.0
    p[P_MOTOR_CMD] = MOTOR_DUTY if params.motor_command is MotorCommand.DUTY else MOTOR_EQ211
    return p


@leaf
def eq211_command_of_volts(volts, full_scale_g, a1, a2):
    """The Eq. 2.11 command a motor at ``volts`` behaves as: the 2015 compensation
    ``V = a1 g + a2 g^2`` (``g = cmd / 65536 x full scale``) inverted on its rising
    branch; past the curve's top, the top."""
    disc = a1 * a1 + 4.0 * a2 * volts
    g = -a1 / (2.0 * a2) if disc <= 0.0 else (-a1 + math.sqrt(disc)) / (2.0 * a2)
    return max(g, 0.0) / full_scale_g * 65536.0


@leaf
def eq211_volts_of_command(cmd, full_scale_g, a1, a2):
    """The motor voltage of an Eq. 2.11 command (the 2015 compensation's curve)."""
    g = cmd / 65536.0 * full_scale_g
    return a2 * g * g + a1 * g


@leaf
def motor_rpm(pwm_actual, P):
    """Eq. 2.11, with a stopped motor below ``motor_off_pwm``
    (:func:`~agiletrack.core.units.rpm_of_pwm` with the packed parameters)."""
    return rpm_of_pwm(pwm_actual, P[P_RPM_A], P[P_RPM_B], P[P_MOTOR_OFF])


@leaf
def derivatives(s, pwm_cmd, P, out):
    """Time derivative of the 16-vector ``[state(12), motor_pwm_actual(4)]``.

    ``pwm_cmd`` (4,) is the commanded motor PWM, held over the step.
    Eq. 2.2-2.12.
    """
    phi = s[PHI]
    theta = s[THETA]
    psi = s[PSI]
    p = s[sx.P]
    q = s[sx.Q]
    r = s[sx.R]
    cph = math.cos(phi)
    sph = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    cps = math.cos(psi)
    sps = math.sin(psi)

    # Eq. 2.2: R_o^b (inertial -> body); rows are the body axes in inertial coordinates.
    r00 = cth * cps
    r01 = cth * sps
    r02 = -sth
    r10 = sph * sth * cps - cph * sps
    r11 = sph * sth * sps + cph * cps
    r12 = sph * cth
    r20 = cph * sth * cps + sph * sps
    r21 = cph * sth * sps - sph * cps
    r22 = cph * cth

    vx = s[VX]
    vy = s[VY]
    vz = s[VZ]
    # body-frame airspeed u, v, w (velocity less the wind)
    ax = vx - P[P_WX]
    ay = vy - P[P_WY]
    az = vz - P[P_WZ]
    u = r00 * ax + r01 * ay + r02 * az
    v = r10 * ax + r11 * ay + r12 * az
    w = r20 * ax + r21 * ay + r22 * az

    ct = P[P_CT]
    w1 = motor_rpm(s[M1], P)
    w2 = motor_rpm(s[M1 + 1], P)
    w3 = motor_rpm(s[M1 + 2], P)
    w4 = motor_rpm(s[M1 + 3], P)
    w1 *= w1 * P[P_KT1]  # each rotor's own C_T (and C_D) factor
    w2 *= w2 * P[P_KT1 + 1]
    w3 *= w3 * P[P_KT1 + 2]
    w4 *= w4 * P[P_KT1 + 3]
    ge = ground_effect(s[Z], P[P_GE_R]) if P[P_GE_R] > 0.0 else 1.0
    t1 = w1 * ge
    t2 = w2 * ge
    t3 = w3 * ge
    t4 = w4 * ge

    k = P[P_DRAG_K]
    # Eq. 2.4-2.5, body frame, drag u|u| (docs/spec.md §1)
    fx = -k * u * abs(u)
    fy = -k * v * abs(v)
    rotors = ct * (t1 + t2 + t3 + t4)
    fz = rotors - k * w * abs(w)

    inv_m = P[P_INV_MASS]
    out[X] = vx
    out[Y] = vy
    out[Z] = vz
    # Eq. 2.6 applied to Eq. 2.3: inertial acceleration = (R_b^o F^b + F_ext)/m - g e_z
    out[VX] = (r00 * fx + r10 * fy + r20 * fz + P[P_FX]) * inv_m
    out[VY] = (r01 * fx + r11 * fy + r21 * fz + P[P_FY]) * inv_m
    out[VZ] = (r02 * fx + r12 * fy + r22 * fz + P[P_FZ]) * inv_m - P[P_G]

    # Eq. 2.10 Euler kinematics
    inv_cth = 1.0 / cth
    yaw_term = (sph * q + cph * r) * inv_cth
    out[PHI] = p + yaw_term * sth
    out[THETA] = cph * q - sph * r
    out[PSI] = yaw_term

    # Eq. 2.9 moments, Eq. 2.7-2.8 Euler's equations with diagonal inertia
    # (thrust at the rotor plane's centre, about a centre of mass at (cx, cy): -c x T)
    lever = P[P_LEVER]
    mx = lever * (-t1 - t2 + t3 + t4) - P[P_COMY] * rotors
    my = lever * (-t1 + t2 + t3 - t4) + P[P_COMX] * rotors
    mz = P[P_CD] * (-w1 + w2 - w3 + w4)
    ixx = P[P_IXX]
    iyy = P[P_IYY]
    izz = P[P_IZZ]
    out[sx.P] = (mx + (iyy - izz) * q * r) * P[P_INV_IXX]
    out[sx.Q] = (my + (izz - ixx) * r * p) * P[P_INV_IYY]
    out[sx.R] = (mz + (ixx - iyy) * p * q) * P[P_INV_IZZ]

    # Eq. 2.12 first-order motor lag on the PWM, each motor its own pole; the command
    # no higher than what the battery still gives
    cap = P[P_PWM_CAP]
    for i in range(N_MOTOR):
        c = pwm_cmd[i]
        if c > cap:  # noqa: PLR1730  (a NaN command stays NaN: the simulator's guard sees it)
            c = cap
        out[M1 + i] = P[P_POLE1 + i] * (c - s[M1 + i])


@leaf
def ground_effect(z_m, radius_m):
    """Cheeseman-Bennett thrust factor ``1 / (1 - (R / 4z)^2)`` at height ``z_m``
    (no lower than ``R / 2``: the formula's pole at the ground is not a rotor's)."""
    z = max(z_m, 0.5 * radius_m)
    z4 = 16.0 * z * z
    return z4 / (z4 - radius_m * radius_m)  # one division: the same factor


@leaf
def rk4_step(s, pwm_cmd, dt, P, work):
    """One classical RK4 step of :func:`derivatives`, in place on ``s`` (16,).

    ``work`` is a (5, 16) scratch array (no allocation in the hot loop).
    """
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    tmp = work[4]
    n = s.shape[0]
    derivatives(s, pwm_cmd, P, k1)
    for i in range(n):
        tmp[i] = s[i] + 0.5 * dt * k1[i]
    derivatives(tmp, pwm_cmd, P, k2)
    for i in range(n):
        tmp[i] = s[i] + 0.5 * dt * k2[i]
    derivatives(tmp, pwm_cmd, P, k3)
    for i in range(n):
        tmp[i] = s[i] + dt * k3[i]
    derivatives(tmp, pwm_cmd, P, k4)
    for i in range(n):
        s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@leaf
def ground_contact(s, P):
    """Keep the vehicle above z = 0.  Returns True if the contact is a crash.

    Touching the ground faster than ``crash_speed_m_s`` is a crash; a slower
    touch is a landing: the vehicle rests level with zero velocity and rates
    until its thrust lifts it again.
    """
    if s[Z] >= 0.0:
        return False
    speed = math.sqrt(s[VX] * s[VX] + s[VY] * s[VY] + s[VZ] * s[VZ])
    s[Z] = 0.0
    for i in (VX, VY, PHI, THETA, sx.P, sx.Q, sx.R):
        s[i] = 0.0
    s[VZ] = max(s[VZ], 0.0)
    return speed > P[P_CRASH_SPEED]
