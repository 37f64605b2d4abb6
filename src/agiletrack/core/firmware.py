"""The Crazyflie's on-board attitude stack (thesis §2.2, legacy firmware), compiled.

Input is the radio setpoint exactly as cflib's
``commander.send_setpoint(roll_deg, pitch_deg, yawrate_deg_s, thrust)`` takes it:

=========  ============  =====================================================
index      name          meaning (our FLU body frame, ZYX Euler, Eq. 2.2)
=========  ============  =====================================================
0          roll_deg      desired roll phi_d; positive = right side down,
                         accelerates toward -y
1          pitch_deg     desired pitch theta_d; positive = nose down,
                         accelerates toward +x.  cflib negates pitch on the
                         wire (the firmware's internal pitch is nose-up
                         positive), so this value is passed to cflib unchanged
2          yawrate_deg_s desired yaw rate, cflib convention: positive =
                         clockwise seen from above = *negative* body rate r
                         (the firmware negates it on receipt)
3          thrust        collective base PWM, 0..65535 (``PWM_base`` of
                         Eq. 2.18); 0 stops the motors and resets the
                         integrators, as the firmware does
=========  ============  =====================================================

Loops: attitude PI (Eq. 2.13-2.14) at ``attitude_hz`` (250 Hz) on angle errors
in degrees -> body-rate setpoints in deg/s; rate P (roll, pitch, Eq. 2.15-2.16)
and PI (yaw, Eq. 2.17) at ``rate_hz`` (500 Hz) -> PWM deltas, saturated to
int16 as the firmware does; then the mixer.

Mixer.  Eq. 2.18 as printed sends a roll command to the pitch axis: it does not
agree with the moments of Eq. 2.9.  We derive it from the layout of Eq. 2.9
(M1 front-right, M2 back-right, M3 back-left, M4 front-left) so that a positive
delta produces a positive moment on its own axis::

    PWM_m1 = PWM_base - d_phi/2 - d_theta/2 - d_psi
    PWM_m2 = PWM_base - d_phi/2 + d_theta/2 + d_psi
    PWM_m3 = PWM_base + d_phi/2 + d_theta/2 - d_psi
    PWM_m4 = PWM_base + d_phi/2 - d_theta/2 + d_psi

(the yaw column is Eq. 2.18's; the roll and pitch columns are swapped with
respect to it).  Each motor is clipped to 0..65535.

Firmware state per vehicle, ``(N, N_FW)``: ``FW_*`` indices below.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf
from agiletrack.core.params import FIRMWARE, FirmwareGains
from agiletrack.core.state import PHI, THETA, P, Q, R

SETPOINT_NAMES = ("roll_deg", "pitch_deg", "yawrate_deg_s", "thrust_pwm")
N_SETPOINT = 4

(FW_I_ROLL, FW_I_PITCH, FW_I_YAWRATE, FW_P_D, FW_Q_D, FW_R_D,
 FW_PWM1, FW_PWM2, FW_PWM3, FW_PWM4) = range(10)
N_FW = 10

(G_ATT_KP, G_ATT_KI, G_ATT_ILIM, G_RATE_KP, G_YAW_KI, G_YAW_ILIM, G_OUT_LIM,
 G_DT_ATT, G_DT_RATE) = range(9)
N_GAINS = 9

RAD2DEG = 180.0 / math.pi


def pack_gains(gains: FirmwareGains = FIRMWARE) -> np.ndarray:
    g = np.empty(N_GAINS)
    g[G_ATT_KP] = gains.attitude_kp
    g[G_ATT_KI] = gains.attitude_ki
    g[G_ATT_ILIM] = gains.attitude_i_limit_deg_s
    g[G_RATE_KP] = gains.rate_kp_pwm_per_deg_s
    g[G_YAW_KI] = gains.yaw_rate_ki_pwm_per_deg
    g[G_YAW_ILIM] = gains.yaw_rate_i_limit_deg
    g[G_OUT_LIM] = gains.rate_output_limit_pwm
    g[G_DT_ATT] = 1.0 / gains.attitude_hz
    g[G_DT_RATE] = 1.0 / gains.rate_hz
    return g


@leaf
def _clip(x, lo, hi):
    return lo if x < lo else (min(x, hi))


@leaf
def attitude_update(s, fw, sp, G):
    """Eq. 2.13-2.14: attitude PI -> body-rate setpoints (deg/s)."""
    dt = G[G_DT_ATT]
    lim = G[G_ATT_ILIM]
    e_roll = sp[0] - s[PHI] * RAD2DEG
    e_pitch = sp[1] - s[THETA] * RAD2DEG
    fw[FW_I_ROLL] = _clip(fw[FW_I_ROLL] + e_roll * dt, -lim, lim)
    fw[FW_I_PITCH] = _clip(fw[FW_I_PITCH] + e_pitch * dt, -lim, lim)
    fw[FW_P_D] = G[G_ATT_KP] * e_roll + G[G_ATT_KI] * fw[FW_I_ROLL]
    fw[FW_Q_D] = G[G_ATT_KP] * e_pitch + G[G_ATT_KI] * fw[FW_I_PITCH]
    fw[FW_R_D] = -sp[2]  # cflib yaw rate is clockwise-positive


@leaf
def rate_update(s, fw, sp, G, pwm_max):
    """Eq. 2.15-2.17 and the mixer: body-rate errors -> motor PWM commands."""
    base = sp[3]
    if base <= 0.0:  # firmware: zero thrust stops the motors and resets the PIDs
        for i in range(N_FW):
            fw[i] = 0.0
        return
    kp = G[G_RATE_KP]
    olim = G[G_OUT_LIM]
    e_r = fw[FW_R_D] - s[R] * RAD2DEG
    ylim = G[G_YAW_ILIM]
    fw[FW_I_YAWRATE] = _clip(fw[FW_I_YAWRATE] + e_r * G[G_DT_RATE], -ylim, ylim)
    d_phi = _clip(kp * (fw[FW_P_D] - s[P] * RAD2DEG), -olim, olim)
    d_theta = _clip(kp * (fw[FW_Q_D] - s[Q] * RAD2DEG), -olim, olim)
    d_psi = _clip(kp * e_r + G[G_YAW_KI] * fw[FW_I_YAWRATE], -olim, olim)
    base = min(base, pwm_max)
    hr = 0.5 * d_phi
    hp = 0.5 * d_theta
    fw[FW_PWM1] = _clip(base - hr - hp - d_psi, 0.0, pwm_max)
    fw[FW_PWM2] = _clip(base - hr + hp + d_psi, 0.0, pwm_max)
    fw[FW_PWM3] = _clip(base + hr + hp - d_psi, 0.0, pwm_max)
    fw[FW_PWM4] = _clip(base + hr - hp + d_psi, 0.0, pwm_max)
