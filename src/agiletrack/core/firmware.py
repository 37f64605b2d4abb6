"""The Crazyflie's on-board attitude stack, compiled: one kernel per firmware preset.

Presets (:mod:`agiletrack.core.presets`): ``thesis`` (the thesis's reading of the
legacy firmware, §2.2: :func:`attitude_update` + :func:`rate_update`, unchanged
from the first model), ``legacy-2015`` (:func:`legacy_cycle`, the 2015.08.1 code as
it runs) and ``current`` (:func:`current_tick`, 2026.08 with the PID controller).
:func:`firmware_tick` runs whichever the packed constants (:func:`pack_firmware`)
name.  Every preset takes the same radio setpoint:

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
3          thrust        the 16-bit thrust of the packet.  ``thesis``: the
                         collective base PWM (``PWM_base`` of Eq. 2.18; 0
                         stops the motors and resets the integrators).  The
                         real presets take it as the wire carries it (rounded
                         to an integer 0..65535, as ``fly`` sends it), apply
                         their commander's rules (``legacy-2015``: <= 1000 is
                         0; ``current``: < 1000 is 0; both clamp at 60000) and
                         their battery compensation: for ``current`` it is in
                         thrust units (65535 = 0.12 N per motor believed),
                         not PWM.  :mod:`agiletrack.core.setpoints` converts
                         newtons to this field for each preset.
=========  ============  =====================================================

``thesis`` loops: attitude PI (Eq. 2.13-2.14) at ``attitude_hz`` (250 Hz) on angle errors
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

``legacy-2015`` differs from ``thesis`` (each a line of the firmware, cited in
the preset): the attitude integral advances by 1/500 s per 250 Hz update (half
the elapsed time); integral lower limits stay at -5000; the yaw-rate setpoint is
read every 500 Hz cycle; rate outputs are truncated to int16; the mixer halves
with ``>> 1`` on integers and a uint16 thrust; zero thrust resets the PIDs but
keeps the rate setpoints; each motor's command passes the battery compensation
(``volts = 0.088 g - 0.0006239 g^2`` of ``g = cmd/65536 x 60``, over the battery
voltage, capped at full duty), which Eq. 2.11 was measured through.

Both real presets end in a duty ratio (through the motor timer, ``motor_pwm_bits``,
16 by default); :func:`_motor_out` gives the motor its voltage, duty x battery, as
the Eq. 2.11 command the 2015 curve gives that voltage for (docs/firmware.md).

``current`` runs at the 1 kHz main loop: every tick the gyro passes the 80 Hz
second-order low-pass (``lpf2p``), the battery voltage its low-pass (gain 0.01),
the controller's last outputs the mixer, the battery compensation (the inverse of
a cubic thrust-of-voltage curve) and the cap that lowers all four motors by the
highest one's excess over 65535; every second tick (500 Hz) the packet's yaw rate
moves the yaw-angle setpoint, the attitude PIDs (roll/pitch PI, yaw PID with D on
the measurement) and the rate PIDs (PID with D on the measurement on the filtered
gyro) run.  Zero thrust re-initialises every PID and the yaw setpoint.

The sign conventions inside are this package's (FLU body, our pitch nose-down);
where the firmware's integer rounding is not symmetric (``>> 1``) the kernel
rounds the firmware's own signed value.

Firmware state per vehicle, ``(N, N_FW)``: ``FW_*`` indices below.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf
from agiletrack.core.dynamics import (
    MOTOR_DUTY,
    P_EQ_A1,
    P_EQ_A2,
    P_EQ_FS,
    P_MOTOR_CMD,
    P_PWM_MAX,
    P_VBAT,
    eq211_command_of_volts,
    eq211_volts_of_command,
)
from agiletrack.core.presets import (
    THESIS,
    BatteryCompensation,
    FirmwareName,
    FirmwarePreset,
    MixerHalf,
    MotorSaturation,
    YawControl,
)
from agiletrack.core.state import PHI, PSI, THETA, P, Q, R

SETPOINT_NAMES = ("roll_deg", "pitch_deg", "yawrate_deg_s", "thrust_pwm")
N_SETPOINT = 4

(FW_I_ROLL, FW_I_PITCH, FW_I_YAWRATE, FW_P_D, FW_Q_D, FW_R_D,
 FW_PWM1, FW_PWM2, FW_PWM3, FW_PWM4,
 # the real presets' further state
 FW_I_ROLLRATE, FW_I_PITCHRATE, FW_PREV_PHI, FW_PREV_THETA, FW_PREV_P, FW_PREV_Q, FW_PREV_R,
 FW_YAW_SP, FW_I_YAW, FW_PREV_YAW, FW_OUT_ROLL, FW_OUT_PITCH, FW_OUT_YAW, FW_THRUST,
 FW_LPF_P, _FW_LPF_P2, FW_LPF_Q, _FW_LPF_Q2, FW_LPF_R, _FW_LPF_R2, FW_VBAT) = range(31)
N_FW = 31

(G_ATT_KP, G_ATT_KI, G_ATT_ILIM, G_RATE_KP, G_YAW_KI, G_YAW_ILIM, G_OUT_LIM,
 G_DT_ATT, G_DT_RATE,
 G_KIND, G_ATT_ILIM_LO, G_ATT_KD, G_RATE_KI, G_RATE_KD, G_RATE_ILIM, G_RATE_ILIM_LO,
 G_YAWRATE_KP, G_YAW_ILIM_LO, G_YAWCTL, G_YAW_KP, G_YAW_KI_ANG, G_YAW_KD, G_YAW_ILIM_ANG,
 G_INTEGER, G_MIXER, G_SAT, G_PWM_DIV, G_PWM_SCALE, G_THRUST_OFF, G_THRUST_MAX, G_KEEP_SP,
 G_LPF_ON, G_LPF_B0, G_LPF_B1, G_LPF_B2, G_LPF_A1, G_LPF_A2,
 G_COMP, G_QUAD_FS, G_QUAD_A1, G_QUAD_A2, G_CUB_C0, G_CUB_C1, G_CUB_C2, G_CUB_C3,
 G_CUB_TMAX, G_CUB_TMIN, G_CUB_VMIN, G_SUPPLY_B) = range(49)
N_GAINS = 49

KIND_THESIS, KIND_LEGACY, KIND_CURRENT = 0.0, 1.0, 2.0
_KIND = {FirmwareName.THESIS: KIND_THESIS, FirmwareName.LEGACY_2015: KIND_LEGACY,
         FirmwareName.CURRENT: KIND_CURRENT}
MIX_EXACT, MIX_SHIFT, MIX_TRUNC = 0.0, 1.0, 2.0
_MIX = {MixerHalf.EXACT: MIX_EXACT, MixerHalf.SHIFT: MIX_SHIFT, MixerHalf.TRUNCATE: MIX_TRUNC}
COMP_NONE, COMP_QUAD, COMP_CUBIC = 0.0, 1.0, 2.0
_COMP = {BatteryCompensation.NONE: COMP_NONE, BatteryCompensation.QUADRATIC: COMP_QUAD,
         BatteryCompensation.CUBIC: COMP_CUBIC}

RAD2DEG = 180.0 / math.pi
UINT16_MAX = 65535.0  # the 16-bit motor ratio and thrust field (stdint.h)


def lpf2p_coefficients(sample_hz: float, cutoff_hz: float) -> tuple[float, ...]:
    """``(b0, b1, b2, a1, a2)`` of the firmware's second-order Butterworth low-pass
    (crazyflie-firmware 2026.08 src/utils/src/filter.c:74-86)."""
    fr = sample_hz / cutoff_hz
    ohm = math.tan(math.pi / fr)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return (b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c,
            (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c)


def pack_firmware(preset: FirmwarePreset = THESIS) -> np.ndarray:
    """Flat constant array of ``preset`` for the compiled kernels (``G_*`` indices)."""
    f = preset
    g = np.zeros(N_GAINS)
    g[G_ATT_KP] = f.attitude_kp
    g[G_ATT_KI] = f.attitude_ki
    g[G_ATT_ILIM] = f.attitude_i_limit_deg_s
    g[G_RATE_KP] = f.rate_kp_pwm_per_deg_s
    g[G_YAW_KI] = f.yaw_rate_ki_pwm_per_deg
    g[G_YAW_ILIM] = f.yaw_rate_i_limit_deg
    g[G_OUT_LIM] = f.rate_output_limit_pwm
    g[G_DT_ATT] = 1.0 / f.attitude_integral_hz  # what the attitude PIDs integrate with
    g[G_DT_RATE] = 1.0 / f.rate_hz
    g[G_KIND] = _KIND[f.name]
    g[G_ATT_ILIM_LO] = f.attitude_i_limit_low_deg_s
    g[G_ATT_KD] = f.attitude_kd
    g[G_RATE_KI] = f.rate_ki_pwm_per_deg
    g[G_RATE_KD] = f.rate_kd_pwm_per_deg_s2
    g[G_RATE_ILIM] = f.rate_i_limit_deg
    g[G_RATE_ILIM_LO] = f.rate_i_limit_low_deg
    g[G_YAWRATE_KP] = f.yaw_rate_kp_pwm_per_deg_s
    g[G_YAW_ILIM_LO] = f.yaw_rate_i_limit_low_deg
    g[G_YAWCTL] = 1.0 if f.yaw_control is YawControl.ANGLE else 0.0
    g[G_YAW_KP] = f.yaw_kp_1_s
    g[G_YAW_KI_ANG] = f.yaw_ki_1_s2
    g[G_YAW_KD] = f.yaw_kd
    g[G_YAW_ILIM_ANG] = f.yaw_i_limit_deg_s
    g[G_INTEGER] = 1.0 if f.integer_outputs else 0.0
    g[G_MIXER] = _MIX[f.mixer_half]
    g[G_SAT] = 1.0 if f.motor_saturation is MotorSaturation.LOWER_ALL else 0.0
    g[G_PWM_DIV] = float(2 ** (16 - f.motor_pwm_bits))  # motorsConv16ToBits: >> (16 - bits)
    g[G_PWM_SCALE] = UINT16_MAX / (2 ** f.motor_pwm_bits - 1)  # timer counts -> 16-bit duty
    g[G_THRUST_OFF] = f.thrust_off_max_raw
    g[G_THRUST_MAX] = f.thrust_max_raw
    g[G_KEEP_SP] = 1.0 if f.reset_keeps_rate_setpoints else 0.0
    if f.gyro_lpf_cutoff_hz > 0:
        g[G_LPF_ON] = 1.0
        g[G_LPF_B0:G_LPF_A2 + 1] = lpf2p_coefficients(f.gyro_lpf_sample_hz,
                                                      f.gyro_lpf_cutoff_hz)
    g[G_COMP] = _COMP[f.battery_compensation]
    g[G_QUAD_FS] = f.quad_full_scale_g
    g[G_QUAD_A1] = f.quad_v_per_g
    g[G_QUAD_A2] = f.quad_v_per_g2
    g[G_CUB_C0:G_CUB_C3 + 1] = f.cubic_coef_n
    g[G_CUB_TMAX] = f.cubic_thrust_max_n
    g[G_CUB_TMIN] = f.cubic_thrust_min_n
    g[G_CUB_VMIN] = f.cubic_min_supply_v
    g[G_SUPPLY_B] = f.supply_filter_gain
    return g


def pack_gains(preset: FirmwarePreset = THESIS) -> np.ndarray:
    """:func:`pack_firmware` (the name of the first, thesis-only model)."""
    return pack_firmware(preset)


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


# ------------------------------------------------------------ the real firmwares
@leaf
def _clip_lohi(x, lo, hi):
    """Upper limit first, then the lower one, as the firmwares' ``pidUpdate`` does."""
    if x > hi:
        return hi
    if x < lo:
        return lo
    return x


@leaf
def _output(x, lim, integer):
    """``saturateSignedInt16``: +-``lim``, then (integer outputs) the ``(int16_t)``
    cast, which truncates toward zero."""
    if x > lim:
        return lim
    if x < -lim:
        return -lim
    return float(int(x)) if integer else x


@leaf
def _half(d, mode):
    """Half a mixer input: exactly, ``>> 1`` (floor) or ``(int16_t)(d / 2.0f)`` (trunc)."""
    if mode == MIX_SHIFT:
        return math.floor(d * 0.5)
    if mode == MIX_TRUNC:
        return float(int(d * 0.5))
    return 0.5 * d


@leaf
def _wire_thrust(x, off_max, max_raw):
    """The packet's uint16 thrust (rounded, as ``fly`` sends it) after the commander's
    rules: ``<= off_max`` is 0, above ``max_raw`` is ``max_raw``."""
    raw = np.rint(min(max(x, 0.0), UINT16_MAX))
    if raw <= off_max:
        return 0.0
    return min(raw, max_raw)


@leaf
def _cbrt(x):
    return -((-x) ** (1.0 / 3.0)) if x < 0.0 else x ** (1.0 / 3.0)


@leaf
def cubic_volts(thrust_n, c0, c1, c2, c3):
    """The motor voltage whose thrust is ``thrust_n`` on the cubic
    ``c0 + c1 V + c2 V^2 + c3 V^3``, in the firmware's closed form (2026.08
    src/drivers/src/motors.c:205-214)."""
    p = -c2 / (3.0 * c3)
    q = p * p * p + (c2 * c1 - 3.0 * c3 * (c0 - thrust_n)) / (6.0 * c3 * c3)
    r = c1 / (3.0 * c3)
    w = r - p * p
    qrp = math.sqrt(q * q + w * w * w)
    return _cbrt(q + qrp) + _cbrt(q - qrp) + p


@leaf
def cubic_thrust(volts, c0, c1, c2, c3):
    """Per-motor thrust [N] at motor voltage ``volts`` on the firmware's cubic."""
    return c0 + volts * (c1 + volts * (c2 + volts * c3))


@leaf
def compensate(cmd, vbat, G):
    """One motor's 16-bit command -> its PWM ratio through the preset's battery
    compensation (none, the legacy quadratic, or the current cubic inverted)."""
    comp = G[G_COMP]
    if comp == COMP_QUAD:
        # the 2015 curve (2015.08.1 drivers/src/motors.c:217-218), Eq. 2.11's own
        volts = eq211_volts_of_command(cmd, G[G_QUAD_FS], G[G_QUAD_A1], G[G_QUAD_A2])
        pct = min(volts / vbat, 1.0)
        return float(int(pct * UINT16_MAX))
    if comp == COMP_CUBIC:
        if vbat < G[G_CUB_VMIN]:
            return 0.0
        thrust = cmd / UINT16_MAX * G[G_CUB_TMAX]
        if thrust < G[G_CUB_TMIN]:
            return 0.0
        volts = cubic_volts(thrust, G[G_CUB_C0], G[G_CUB_C1], G[G_CUB_C2], G[G_CUB_C3])
        return float(int(UINT16_MAX * (volts / vbat)))
    return cmd


@leaf
def _timer(ratio, G):
    """The motor timer: ``ratio >> (16 - bits)`` counts of ``2^bits - 1``, as a 16-bit duty."""
    return math.floor(ratio / G[G_PWM_DIV]) * G[G_PWM_SCALE]


@leaf
def _lpf2p(fw, k, x, G):
    """``lpf2pApply`` on the delay elements ``fw[k], fw[k + 1]``."""
    d0 = x - fw[k] * G[G_LPF_A1] - fw[k + 1] * G[G_LPF_A2]
    if not np.isfinite(d0):
        d0 = x
    out = d0 * G[G_LPF_B0] + fw[k] * G[G_LPF_B1] + fw[k + 1] * G[G_LPF_B2]
    fw[k + 1] = fw[k]
    fw[k] = d0
    return out


@leaf
def _cap_angle(a):
    while a > 180.0:
        a -= 360.0
    while a < -180.0:
        a += 360.0
    return a


@leaf
def _motor_out(ratio, G, prm):
    """A 16-bit PWM ratio through the motor timer to the motor: the motor voltage is
    that duty of the battery, which Eq. 2.11 reaches as the command the 2015
    compensation gives that voltage (the motor state's unit; docs/firmware.md).  A
    duty motor (the brushless vehicle's ESC) takes the duty itself."""
    if prm[P_MOTOR_CMD] == MOTOR_DUTY:
        return min(_timer(ratio, G), prm[P_PWM_MAX])
    volts = _timer(ratio, G) / UINT16_MAX * prm[P_VBAT]
    # above 3.03 V the motor runs past the command range Eq. 2.11 was measured on: held there
    return min(eq211_command_of_volts(volts, prm[P_EQ_FS], prm[P_EQ_A1], prm[P_EQ_A2]),
               prm[P_PWM_MAX])


@leaf
def _motors(fw, thrust, d_phi, d_theta_fw, d_psi, vbat, G, prm):
    """The mixer (X frame, the firmware's own pitch sign ``d_theta_fw``), the battery
    compensation, the motor saturation and the timer -> ``fw[FW_PWM1..4]`` in Eq. 2.11's
    command (:func:`_motor_out`)."""
    mode = G[G_MIXER]
    r = _half(d_phi, mode)
    p = _half(d_theta_fw, mode)
    m1 = thrust - r + p - d_psi
    m2 = thrust - r - p + d_psi
    m3 = thrust + r - p - d_psi
    m4 = thrust + r + p + d_psi
    lower_all = G[G_SAT] == 1.0
    if not lower_all:  # limitThrust: each motor to 0..65535, before the compensation
        m1 = min(max(m1, 0.0), UINT16_MAX)
        m2 = min(max(m2, 0.0), UINT16_MAX)
        m3 = min(max(m3, 0.0), UINT16_MAX)
        m4 = min(max(m4, 0.0), UINT16_MAX)
    c1 = compensate(m1, vbat, G)
    c2 = compensate(m2, vbat, G)
    c3 = compensate(m3, vbat, G)
    c4 = compensate(m4, vbat, G)
    if lower_all:  # powerDistributionCap: all lowered by the excess, then >= 0
        red = max(c1, c2, c3, c4) - UINT16_MAX
        red = max(red, 0.0)
        c1 = max(c1 - red, 0.0)
        c2 = max(c2 - red, 0.0)
        c3 = max(c3 - red, 0.0)
        c4 = max(c4 - red, 0.0)
    fw[FW_PWM1] = _motor_out(c1, G, prm)
    fw[FW_PWM2] = _motor_out(c2, G, prm)
    fw[FW_PWM3] = _motor_out(c3, G, prm)
    fw[FW_PWM4] = _motor_out(c4, G, prm)


@leaf
def legacy_cycle(s, fw, sp, G, prm, att_due):
    """One 500 Hz cycle of the 2015.08.1 stabilizer (``stabilizerTask``): the
    attitude PIDs if due, the yaw-rate setpoint, the rate PIDs, the thrust rules,
    the mixer or the zero-thrust reset."""
    thrust = _wire_thrust(sp[3], G[G_THRUST_OFF], G[G_THRUST_MAX])
    if att_due:
        dt = G[G_DT_ATT]  # IMU_UPDATE_DT: half the 250 Hz period
        e_roll = sp[0] - s[PHI] * RAD2DEG
        e_pitch = sp[1] - s[THETA] * RAD2DEG
        lo = G[G_ATT_ILIM_LO]
        hi = G[G_ATT_ILIM]
        fw[FW_I_ROLL] = _clip_lohi(fw[FW_I_ROLL] + e_roll * dt, lo, hi)
        fw[FW_I_PITCH] = _clip_lohi(fw[FW_I_PITCH] + e_pitch * dt, lo, hi)
        fw[FW_P_D] = G[G_ATT_KP] * e_roll + G[G_ATT_KI] * fw[FW_I_ROLL]
        fw[FW_Q_D] = G[G_ATT_KP] * e_pitch + G[G_ATT_KI] * fw[FW_I_PITCH]
    fw[FW_R_D] = -sp[2]  # every cycle (cflib's yaw rate is clockwise-positive)
    dt_r = G[G_DT_RATE]
    e_p = fw[FW_P_D] - s[P] * RAD2DEG
    e_q = fw[FW_Q_D] - s[Q] * RAD2DEG
    e_r = fw[FW_R_D] - s[R] * RAD2DEG
    lo = G[G_RATE_ILIM_LO]
    hi = G[G_RATE_ILIM]
    fw[FW_I_ROLLRATE] = _clip_lohi(fw[FW_I_ROLLRATE] + e_p * dt_r, lo, hi)
    fw[FW_I_PITCHRATE] = _clip_lohi(fw[FW_I_PITCHRATE] + e_q * dt_r, lo, hi)
    fw[FW_I_YAWRATE] = _clip_lohi(fw[FW_I_YAWRATE] + e_r * dt_r, G[G_YAW_ILIM_LO],
                                  G[G_YAW_ILIM])
    olim = G[G_OUT_LIM]
    integer = G[G_INTEGER] == 1.0
    d_phi = _output(G[G_RATE_KP] * e_p + G[G_RATE_KI] * fw[FW_I_ROLLRATE], olim, integer)
    d_theta = _output(G[G_RATE_KP] * e_q + G[G_RATE_KI] * fw[FW_I_PITCHRATE], olim, integer)
    d_psi = _output(G[G_YAWRATE_KP] * e_r + G[G_YAW_KI] * fw[FW_I_YAWRATE], olim, integer)
    if thrust > 0.0:
        # the firmware's pitch output is nose-up positive: -d_theta
        _motors(fw, thrust, d_phi, -d_theta, d_psi, prm[P_VBAT], G, prm)
        return
    _motors(fw, 0.0, 0.0, 0.0, 0.0, prm[P_VBAT], G, prm)  # distributePower(0, 0, 0, 0)
    keep = G[G_KEEP_SP] == 1.0
    for i in (FW_I_ROLL, FW_I_PITCH, FW_I_YAWRATE, FW_I_ROLLRATE, FW_I_PITCHRATE):
        fw[i] = 0.0  # controllerResetAllPID
    if not keep:
        fw[FW_P_D] = 0.0
        fw[FW_Q_D] = 0.0
        fw[FW_R_D] = 0.0


@leaf
def _reinit_current(s, fw):
    """``controllerPidReinitialize`` and the yaw setpoint reset (controller_pid.c:
    43-50, 175-178): attitude PIDs restart from the measured angles, rate PIDs from 0."""
    for i in (FW_I_ROLL, FW_I_PITCH, FW_I_YAW, FW_I_ROLLRATE, FW_I_PITCHRATE, FW_I_YAWRATE):
        fw[i] = 0.0
    fw[FW_PREV_PHI] = s[PHI] * RAD2DEG
    fw[FW_PREV_THETA] = s[THETA] * RAD2DEG
    fw[FW_PREV_YAW] = _cap_angle(s[PSI] * RAD2DEG)
    fw[FW_PREV_P] = 0.0
    fw[FW_PREV_Q] = 0.0
    fw[FW_PREV_R] = 0.0
    fw[FW_YAW_SP] = fw[FW_PREV_YAW]


@leaf
def _pid(e, meas, prev, integ, kp, ki, kd, dt, lo, hi, wrap):
    """``pidUpdate`` of 2026.08 (src/utils/src/pid.c:58-145): P, D on the measurement,
    then the integral.  Returns ``(output, integral)``."""
    delta = -(meas - prev)
    if wrap:
        if delta > 180.0:
            delta -= 360.0
        elif delta < -180.0:
            delta += 360.0
    out = kp * e + kd * (delta / dt)
    integ = _clip_lohi(integ + e * dt, lo, hi)
    return out + ki * integ, integ


@leaf
def current_tick(s, fw, sp, G, prm, att_due):
    """One 1 kHz tick of the 2026.08 stabilizer with the PID controller: sensors
    (gyro low-pass), the controller (500 Hz part if due), the zero-thrust rule, the
    motors (battery filter, mixer, compensation, cap)."""
    if G[G_LPF_ON] == 1.0:
        gp = _lpf2p(fw, FW_LPF_P, s[P] * RAD2DEG, G)
        gq = _lpf2p(fw, FW_LPF_Q, s[Q] * RAD2DEG, G)
        gr = _lpf2p(fw, FW_LPF_R, s[R] * RAD2DEG, G)
    else:
        gp = s[P] * RAD2DEG
        gq = s[Q] * RAD2DEG
        gr = s[R] * RAD2DEG
    if att_due:
        dt = G[G_DT_ATT]
        phi = s[PHI] * RAD2DEG
        theta = s[THETA] * RAD2DEG
        psi = _cap_angle(s[PSI] * RAD2DEG)  # the estimator's yaw is within +-180 deg
        yaw_angle = G[G_YAWCTL] == 1.0
        if yaw_angle:  # the packet's yaw rate moves the yaw setpoint (controller_pid.c:87-88)
            fw[FW_YAW_SP] = _cap_angle(_cap_angle(fw[FW_YAW_SP] - sp[2] * dt))
        fw[FW_THRUST] = _wire_thrust(sp[3], G[G_THRUST_OFF], G[G_THRUST_MAX])
        alo = G[G_ATT_ILIM_LO]
        ahi = G[G_ATT_ILIM]
        p_d, fw[FW_I_ROLL] = _pid(sp[0] - phi, phi, fw[FW_PREV_PHI], fw[FW_I_ROLL],
                                  G[G_ATT_KP], G[G_ATT_KI], G[G_ATT_KD], dt, alo, ahi, False)
        q_d, fw[FW_I_PITCH] = _pid(sp[1] - theta, theta, fw[FW_PREV_THETA], fw[FW_I_PITCH],
                                   G[G_ATT_KP], G[G_ATT_KI], G[G_ATT_KD], dt, alo, ahi, False)
        fw[FW_PREV_PHI] = phi
        fw[FW_PREV_THETA] = theta
        if yaw_angle:
            e_yaw = fw[FW_YAW_SP] - psi  # pidUpdate wraps the yaw error once (pid.c:64-70)
            if e_yaw > 180.0:
                e_yaw -= 360.0
            elif e_yaw < -180.0:
                e_yaw += 360.0
            r_d, fw[FW_I_YAW] = _pid(e_yaw, psi, fw[FW_PREV_YAW], fw[FW_I_YAW], G[G_YAW_KP],
                                     G[G_YAW_KI_ANG], G[G_YAW_KD], dt,
                                     -G[G_YAW_ILIM_ANG], G[G_YAW_ILIM_ANG], True)
            fw[FW_PREV_YAW] = psi
        else:
            r_d = -sp[2]
        fw[FW_P_D] = p_d
        fw[FW_Q_D] = q_d
        fw[FW_R_D] = r_d
        dtr = G[G_DT_RATE]
        rlo = G[G_RATE_ILIM_LO]
        rhi = G[G_RATE_ILIM]
        o_p, fw[FW_I_ROLLRATE] = _pid(p_d - gp, gp, fw[FW_PREV_P], fw[FW_I_ROLLRATE],
                                      G[G_RATE_KP], G[G_RATE_KI], G[G_RATE_KD], dtr, rlo, rhi,
                                      False)
        o_q, fw[FW_I_PITCHRATE] = _pid(q_d - gq, gq, fw[FW_PREV_Q], fw[FW_I_PITCHRATE],
                                       G[G_RATE_KP], G[G_RATE_KI], G[G_RATE_KD], dtr, rlo, rhi,
                                       False)
        o_r, fw[FW_I_YAWRATE] = _pid(r_d - gr, gr, fw[FW_PREV_R], fw[FW_I_YAWRATE],
                                     G[G_YAWRATE_KP], G[G_YAW_KI], 0.0, dtr,
                                     G[G_YAW_ILIM_LO], G[G_YAW_ILIM], False)
        fw[FW_PREV_P] = gp
        fw[FW_PREV_Q] = gq
        fw[FW_PREV_R] = gr
        olim = G[G_OUT_LIM]
        integer = G[G_INTEGER] == 1.0
        fw[FW_OUT_ROLL] = _output(o_p, olim, integer)
        fw[FW_OUT_PITCH] = _output(o_q, olim, integer)
        fw[FW_OUT_YAW] = _output(o_r, olim, integer)
    thrust = fw[FW_THRUST]
    if thrust == 0.0:  # controller_pid.c:163-179, every tick
        fw[FW_OUT_ROLL] = 0.0
        fw[FW_OUT_PITCH] = 0.0
        fw[FW_OUT_YAW] = 0.0
        _reinit_current(s, fw)
    b = G[G_SUPPLY_B]
    fw[FW_VBAT] = fw[FW_VBAT] + b * (prm[P_VBAT] - fw[FW_VBAT])
    # the firmware's pitch output is nose-up positive: -FW_OUT_PITCH
    _motors(fw, thrust, fw[FW_OUT_ROLL], -fw[FW_OUT_PITCH], fw[FW_OUT_YAW], fw[FW_VBAT], G, prm)


@leaf
def firmware_tick(s, fw, sp, tick, att_div, loop_div, G, prm):
    """The preset's firmware for physics tick ``tick``: what is due then.
    ``att_div``, ``loop_div``: physics ticks per attitude update and per rate-loop
    cycle (``thesis``, ``legacy-2015``) or per main-loop tick (``current``).  Returns
    (attitude loop ran, rate loop ran)."""
    kind = G[G_KIND]
    if kind == KIND_THESIS:
        att = tick % att_div == 0
        rate = tick % loop_div == 0
        if att:
            attitude_update(s, fw, sp, G)
        if rate:
            rate_update(s, fw, sp, G, prm[P_PWM_MAX])
        return att, rate
    if tick % loop_div != 0:
        return False, False
    att = tick % att_div == 0
    if kind == KIND_LEGACY:
        legacy_cycle(s, fw, sp, G, prm, att)
        return att, True
    current_tick(s, fw, sp, G, prm, att)
    return att, att


@leaf
def reset_row(s, fw, hover_cmd, hover_sp, G, prm):
    """A firmware state ``fw (N_FW,)`` as after flying level at hover for a while over
    the rigid-body state ``s``: integrators and filters at 0, motor commands
    ``hover_cmd``, the yaw setpoint at the yaw, the thrust in force ``hover_sp``, the
    battery filter converged."""
    for c in range(fw.shape[0]):
        fw[c] = hover_cmd if FW_PWM1 <= c <= FW_PWM4 else 0.0
    if G[G_KIND] == KIND_CURRENT:
        _reinit_current(s, fw)
        fw[FW_THRUST] = hover_sp
        fw[FW_VBAT] = prm[P_VBAT]
