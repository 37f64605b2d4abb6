"""The firmware presets, fact by fact, against the crazyflie-firmware code they cite.

Each test states one behaviour of a real firmware (tag 2015.08.1 for ``legacy-2015``,
2026.08 for ``current``; file:line in the test's comment) and, where the thesis model
(``thesis``) behaves otherwise, that it does: a test here fails if a real preset falls
back to the thesis's reading.  The kernels are called one cycle at a time on numpy rows
(``s (16,)`` rigid body + motors, ``fw (N_FW,)`` firmware state, ``sp (4,)`` the radio
setpoint); the expected values are worked out here from the firmware's formulas, not
from the kernels.

The motor state (``fw[FW_PWM1..4]``, the plant's motors) is in Eq. 2.11's command: the
2015 firmware's motor command, measured through its battery compensation
(``V = 0.088 g - 0.0006239 g^2``, 2015.08.1 drivers/src/motors.c:214-223).  A real
preset's firmware produces a 16-bit duty; the motor gets that duty of the battery and
turns as Eq. 2.11 of the command that curve gives its voltage.  Where a fact is about the
duty, the duty is read back from the command through that curve (:func:`duties`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess

import numpy as np
import pytest
from scipy import signal

from agiletrack.core import dynamics as dyn
from agiletrack.core import firmware as fwm
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.presets import (
    CURRENT,
    CURRENT_CF21BL,
    LEGACY_2015,
    PRESET_NAMES,
    PRESETS,
    THESIS,
    FirmwareName,
    FirmwarePreset,
    describe_preset,
    firmware_preset,
)
from agiletrack.core.response import step_response
from agiletrack.core.setpoints import (
    pack_thrust_map,
    setpoint_of_thrust,
    thrust_of_setpoint,
    thrust_to_setpoint,
)
from agiletrack.core.sim import SimConfig, Simulator, loop_dividers
from agiletrack.core.state import N_EXTENDED, N_STATE, PHI, PSI, THETA, P, Q, R, Z

PRM = dyn.pack_params(CRAZYFLIE)
G = {name: fwm.pack_firmware(p) for name, p in PRESETS.items()}
HOVER_PWM = CRAZYFLIE.hover_pwm
VBAT_V = CRAZYFLIE.battery_voltage_v
FLYING_THRUST_RAW = 30000.0  # a thrust field every preset passes to its motors
REAL = (LEGACY_2015, CURRENT)

# the firmwares' own numbers, written out here so that the checks do not read the presets
UINT16_MAX = 65535
TIMER_COUNTS = 255          # MOTORS_PWM_PERIOD, 8-bit timer: motors.h:48-49 (2026.08)
TIMER_DUTY_PER_COUNT = 257  # one timer count as a 16-bit duty: 65535 / 255
# 2026.08 src/platform/interface/platform_defaults_cf2.h:69-74 (Crazyflie 2.1+)
CUBIC_C = (-0.02476537915958403, 0.06523793527519485, -0.026792504967750107,
           0.006776789303971145)
CUBIC_THRUST_MIN_N = 0.012817578393224994
CUBIC_THRUST_MAX_N = 0.12
CUBIC_MIN_SUPPLY_V = 2.0    # 2026.08 src/drivers/src/motors.c:193
# the 2015 compensation's curve (2015.08.1 drivers/src/motors.c:217-218), through which
# Eq. 2.11 was measured: a command worth 60 g at 65536, V = 0.088 g - 0.0006239 g^2
LEGACY_FULL_SCALE_G = 60.0
LEGACY_V_PER_G = 0.088
LEGACY_V_PER_G2 = -0.0006239
LEGACY_TOP_V = LEGACY_V_PER_G ** 2 / (-4.0 * LEGACY_V_PER_G2)  # 3.10 V at 70.5 g
# the 8-bit motor timer: 2015.08.1 drivers/interface/motors.h:63, drivers/src/motors.c:80-83;
# 2026.08 src/drivers/interface/motors.h:48, src/drivers/src/motors.c:146-148
TIMER_SOURCE = {FirmwareName.LEGACY_2015: "2015.08.1 drivers/interface/motors.h:63, "
                                          "drivers/src/motors.c:80-83",
                FirmwareName.CURRENT: "2026.08 src/drivers/interface/motors.h:48, "
                                      "src/drivers/src/motors.c:146-148"}


# ------------------------------------------------------------------ helpers
def level_row() -> np.ndarray:
    """Level, at rest, 1 m up, motors at the hover PWM: the kernels' ``s`` row."""
    s = np.zeros(N_EXTENDED)
    s[Z] = 1.0
    s[N_STATE:] = HOVER_PWM
    return s


def fresh_fw(preset: FirmwarePreset, s: np.ndarray, thrust_raw=FLYING_THRUST_RAW):
    """The firmware state as the simulator resets it over ``s``."""
    fw = np.zeros(fwm.N_FW)
    fwm.reset_row(s, fw, HOVER_PWM, thrust_raw, G[preset.name.value], PRM)
    return fw


def run(preset: FirmwarePreset, s, fw, sp, ticks) -> None:
    """The preset's firmware for the physics ticks ``ticks`` at its own main-loop rate
    (the state ``s`` held)."""
    att_div, loop_div = loop_dividers(SimConfig(firmware=preset))
    for k in ticks:
        fwm.firmware_tick(s, fw, np.asarray(sp, float), k, att_div, loop_div,
                          G[preset.name.value], PRM)


def attitude_ticks(preset: FirmwarePreset, n: int) -> range:
    """Physics ticks covering exactly ``n`` attitude updates (from tick 0)."""
    att_div, _ = loop_dividers(SimConfig(firmware=preset))
    return range(n * att_div - att_div + 1)


def legacy_volts(cmd: float) -> float:
    """2015.08.1 drivers/src/motors.c:217-218: a 16-bit command read as grams (65536 = 60 g),
    the quadratic grams -> volts."""
    grams = cmd / 65536.0 * LEGACY_FULL_SCALE_G
    return LEGACY_V_PER_G2 * grams * grams + LEGACY_V_PER_G * grams


def legacy_duty(cmd: float, vbat_v: float) -> int:
    """2015.08.1 drivers/src/motors.c:214-223: the voltage over the battery, capped at 1,
    as a uint16 duty."""
    return int(min(legacy_volts(cmd) / vbat_v, 1.0) * UINT16_MAX)


def legacy_counts(cmd: float, vbat_v: float) -> int:
    """The legacy duty through the 8-bit timer (``>> 8``, motors.c:80-83)."""
    return (legacy_duty(cmd, vbat_v) >> 8) & 0xFF


def eq211_of_volts(volts: float) -> float:
    """Eq. 2.11's command of a motor at ``volts``: the 2015 curve solved by numpy.roots,
    the root on its rising branch (0..70.5 g)."""
    assert 0.0 <= volts < LEGACY_TOP_V
    if volts == 0.0:
        return 0.0
    roots = np.roots([LEGACY_V_PER_G2, LEGACY_V_PER_G, -volts])
    top_g = LEGACY_V_PER_G / (-2.0 * LEGACY_V_PER_G2)
    rising = roots.real[(np.abs(roots.imag) < 1e-12) & (roots.real > 0) & (roots.real < top_g)]
    assert rising.size == 1
    return float(rising[0]) / LEGACY_FULL_SCALE_G * 65536.0


def eq211_of_duty(duty_ratio: float, vbat_v: float) -> float:
    """Eq. 2.11's command of a motor driven with the 16-bit ``duty_ratio`` of ``vbat_v``,
    held at 65535 past the curve's measured range (above 3.03 V)."""
    volts = duty_ratio / UINT16_MAX * vbat_v
    if volts >= legacy_volts(65535.0):
        return 65535.0
    return eq211_of_volts(volts)


def prm_at(vbat_v: float) -> np.ndarray:
    """The packed plant with a battery of ``vbat_v``."""
    return dyn.pack_params(dataclasses.replace(CRAZYFLIE, battery_voltage_v=vbat_v))


def with_8_bit_timer(preset: FirmwarePreset) -> FirmwarePreset:
    """``preset`` with the CF2's 8-bit motor timer modelled (the presets leave its steps
    inside Eq. 2.11's smooth fit), citing the timer's lines."""
    src = dict(preset.sources) | {"motor_pwm_bits": TIMER_SOURCE[preset.name]}
    return dataclasses.replace(preset, motor_pwm_bits=8, sources=tuple(src.items()))


def cubic_volts_by_roots(thrust_n: float) -> float:
    """The motor voltage of ``thrust_n`` on the 2026.08 cubic, by numpy.roots (the cubic
    rises monotonically: one real root)."""
    c0, c1, c2, c3 = CUBIC_C
    roots = np.roots([c3, c2, c1, c0 - thrust_n])
    real = roots[np.abs(roots.imag) < 1e-9].real
    assert real.size == 1
    return float(real[0])


def current_ratio_exact(cmd: float, vbat_v: float) -> float:
    """2026.08 src/drivers/src/motors.c:180-222 before its conversion to an integer."""
    if vbat_v < CUBIC_MIN_SUPPLY_V:
        return 0.0
    thrust = cmd / UINT16_MAX * CUBIC_THRUST_MAX_N
    if thrust < CUBIC_THRUST_MIN_N:
        return 0.0
    return UINT16_MAX * cubic_volts_by_roots(thrust) / vbat_v


def current_ratio(cmd: float, vbat_v: float) -> int:
    """As stabilizer.c:217 stores it (int32), away from a rounding boundary."""
    x = current_ratio_exact(cmd, vbat_v)
    assert x == 0.0 or abs(x - round(x)) > 1e-6  # the integer part is unambiguous
    return int(x)


def duty(counts: int) -> float:
    """An 8-bit timer compare value as a 16-bit duty."""
    return float(counts * TIMER_DUTY_PER_COUNT)


def motor_commands(preset: FirmwarePreset, thrust, d_phi, d_theta_fw, d_psi, vbat_v=VBAT_V):
    """The preset's mixer + battery compensation + saturation + timer, read by the motors
    of a plant on a ``vbat_v`` battery -> (4,) Eq. 2.11 commands."""
    fw = np.zeros(fwm.N_FW)
    fwm._motors(fw, float(thrust), float(d_phi), float(d_theta_fw), float(d_psi), vbat_v,
                fwm.pack_firmware(preset), prm_at(vbat_v))
    return fw[fwm.FW_PWM1:fwm.FW_PWM4 + 1].copy()


def duties(preset: FirmwarePreset, thrust, d_phi, d_theta_fw, d_psi, vbat_v=VBAT_V):
    """The (4,) 16-bit duties the firmware drove the motors with: each motor's Eq. 2.11
    command through the 2015 curve, as a fraction of the battery (an integer)."""
    cmd = motor_commands(preset, thrust, d_phi, d_theta_fw, d_psi, vbat_v)
    volts = np.array([legacy_volts(c) for c in cmd])
    assert np.all(volts < LEGACY_TOP_V - 1e-3)  # the curve is invertible there
    ratio = volts / vbat_v * UINT16_MAX
    assert np.all(np.abs(ratio - np.rint(ratio)) < 1e-6), ratio
    return np.rint(ratio)


# ------------------------------------------------------------------ attitude PIDs
def test_legacy_attitude_integral_advances_half_the_elapsed_time():
    # 2015.08.1 modules/src/controller.c:73-74: the attitude PIDs get IMU_UPDATE_DT (1/500 s,
    # hal/interface/imu.h:37) but run every second cycle (stabilizer.c:62,264)
    for preset, dt in ((LEGACY_2015, 1 / 500), (THESIS, 1 / 250), (CURRENT, 1 / 500)):
        s = level_row()
        fw = fresh_fw(preset, s)
        run(preset, s, fw, [10.0, 0.0, 0.0, FLYING_THRUST_RAW], attitude_ticks(preset, 1))
        assert fw[fwm.FW_I_ROLL] == pytest.approx(10.0 * dt, rel=1e-12), preset.name
        assert fw[fwm.FW_P_D] == pytest.approx(
            preset.attitude_kp * 10.0 + preset.attitude_ki * 10.0 * dt, rel=1e-12)
    # over one second of a held 10 deg error: 5 deg s in the legacy firmware, 10 in the thesis's
    one_s = {}
    for preset in (LEGACY_2015, THESIS):
        s = level_row()
        fw = fresh_fw(preset, s)
        run(preset, s, fw, [10.0, 0.0, 0.0, FLYING_THRUST_RAW], range(500))
        one_s[preset.name] = fw[fwm.FW_I_ROLL]
    assert one_s[FirmwareName.LEGACY_2015] == pytest.approx(5.0, rel=1e-9)
    assert one_s[FirmwareName.THESIS] == pytest.approx(10.0, rel=1e-9)


def test_legacy_integral_lower_limits_stay_at_minus_5000():
    # 2015.08.1 modules/src/pid.c:46-47 (pidInit: +-DEFAULT_PID_INTEGRATION_LIMIT = 5000,
    # pid.h:63), pid.c:83-85 (pidSetIntegralLimit sets only the upper one)
    ticks = range(1000)  # 500 attitude updates, 1000 rate updates
    ends = {}
    for preset in (LEGACY_2015, THESIS):
        for sign in (1.0, -1.0):
            s = level_row()
            fw = fresh_fw(preset, s)
            # roll error 40 deg: +-0.08 deg s per legacy update; yaw-rate error 300 deg/s
            run(preset, s, fw, [40.0 * sign, 0.0, 300.0 * sign, FLYING_THRUST_RAW], ticks)
            ends[preset.name, sign] = fw[fwm.FW_I_ROLL], fw[fwm.FW_I_YAWRATE]
    leg = FirmwareName.LEGACY_2015
    # a positive roll error: the upper limit 20 (pid.h:50); a negative one runs past -20
    assert ends[leg, 1.0][0] == 20.0
    assert ends[leg, -1.0][0] == pytest.approx(-40.0, rel=1e-9)  # 500 x -40/500
    # cflib's yaw rate is clockwise-positive: +300 is a negative body-rate error, unbounded
    # below (-300 deg/s for 2 s = -600 deg) and capped at 166.7 above (pid.h:45)
    assert ends[leg, 1.0][1] == pytest.approx(-600.0, rel=1e-9)
    assert ends[leg, -1.0][1] == 166.7
    th = FirmwareName.THESIS
    assert ends[th, 1.0][0] == 20.0 and ends[th, -1.0][0] == -20.0
    assert ends[th, 1.0][1] == -166.7 and ends[th, -1.0][1] == 166.7
    # current: symmetric limits (2026.08 src/utils/src/pid.c:111-114)
    assert CURRENT.attitude_i_limit_low_deg_s == -CURRENT.attitude_i_limit_deg_s
    assert CURRENT.rate_i_limit_low_deg == -CURRENT.rate_i_limit_deg
    assert CURRENT.yaw_rate_i_limit_low_deg == -CURRENT.yaw_rate_i_limit_deg


def test_legacy_reads_the_yaw_rate_setpoint_every_cycle():
    # 2015.08.1 modules/src/stabilizer.c:301-304: yawRateDesired = -eulerYawDesired in the
    # 500 Hz loop, outside the attitude branch
    for preset, follows in ((LEGACY_2015, True), (THESIS, False)):
        s = level_row()
        fw = fresh_fw(preset, s)
        run(preset, s, fw, [0.0, 0.0, 20.0, FLYING_THRUST_RAW], [0])  # an attitude tick
        assert fw[fwm.FW_R_D] == -20.0
        run(preset, s, fw, [0.0, 0.0, 50.0, FLYING_THRUST_RAW], [1])  # a rate-only tick
        assert fw[fwm.FW_R_D] == (-50.0 if follows else -20.0), preset.name
        run(preset, s, fw, [0.0, 0.0, 50.0, FLYING_THRUST_RAW], [2])
        assert fw[fwm.FW_R_D] == -50.0


def test_legacy_zero_thrust_resets_the_pids_but_keeps_the_rate_setpoints():
    # 2015.08.1 modules/src/stabilizer.c:338-342 (distributePower(0...), controllerResetAllPID,
    # controller.c:125-133); the rate setpoints are stabilizer.c's statics (:79-81)
    sp = [10.0, -5.0, 20.0, FLYING_THRUST_RAW]
    for preset in (LEGACY_2015, THESIS):
        s = level_row()
        fw = fresh_fw(preset, s)
        run(preset, s, fw, sp, [0, 1])
        kept = fw[[fwm.FW_P_D, fwm.FW_Q_D, fwm.FW_R_D]].copy()
        assert np.all(kept != 0.0) and fw[fwm.FW_I_ROLL] != 0.0
        run(preset, s, fw, [*sp[:3], 0.0], [2])
        for i in (fwm.FW_I_ROLL, fwm.FW_I_PITCH, fwm.FW_I_YAWRATE, fwm.FW_I_ROLLRATE,
                  fwm.FW_I_PITCHRATE):
            assert fw[i] == 0.0
        assert np.all(fw[fwm.FW_PWM1:fwm.FW_PWM4 + 1] == 0.0)
        rate_sp = fw[[fwm.FW_P_D, fwm.FW_Q_D, fwm.FW_R_D]]
        if preset is LEGACY_2015:
            # tick 2 is an attitude tick: the PIDs ran once more before the reset
            e = np.array([10.0, -5.0])
            expected = LEGACY_2015.attitude_kp * e + LEGACY_2015.attitude_ki * e * 2 / 500
            assert rate_sp[:2] == pytest.approx(expected, rel=1e-12)
            assert rate_sp[2] == -20.0
        else:
            assert np.all(rate_sp == 0.0)


def test_current_zero_thrust_reinitialises_the_controller_every_tick():
    # 2026.08 src/modules/src/controller/controller_pid.c:161-179 runs on every 1 kHz call:
    # outputs 0, every PID reset (attitude ones to the measured angles, :43-50,
    # attitude_pid_controller.c:183-191), the yaw setpoint to the measured yaw
    s = level_row()
    fw = fresh_fw(CURRENT, s)
    run(CURRENT, s, fw, [10.0, 0.0, 30.0, FLYING_THRUST_RAW], range(4))
    assert fw[fwm.FW_I_ROLL] != 0.0 and fw[fwm.FW_OUT_ROLL] != 0.0 and fw[fwm.FW_YAW_SP] != 0.0
    run(CURRENT, s, fw, [10.0, 0.0, 30.0, 0.0], [4])  # the controller reads thrust 0
    integrals = [fwm.FW_I_ROLL, fwm.FW_I_PITCH, fwm.FW_I_YAW, fwm.FW_I_ROLLRATE,
                 fwm.FW_I_PITCHRATE, fwm.FW_I_YAWRATE]
    outputs = [fwm.FW_OUT_ROLL, fwm.FW_OUT_PITCH, fwm.FW_OUT_YAW]
    assert not fw[integrals + outputs].any()
    assert not fw[fwm.FW_PWM1:fwm.FW_PWM4 + 1].any()
    s[PHI], s[THETA], s[PSI] = 0.1, -0.2, 0.5
    run(CURRENT, s, fw, [10.0, 0.0, 30.0, 0.0], [5])  # a tick without the controller
    assert fw[fwm.FW_PREV_PHI] == pytest.approx(math.degrees(0.1), rel=1e-12)
    assert fw[fwm.FW_PREV_THETA] == pytest.approx(math.degrees(-0.2), rel=1e-12)
    assert fw[fwm.FW_YAW_SP] == pytest.approx(math.degrees(0.5), rel=1e-12)
    assert fw[fwm.FW_PREV_YAW] == fw[fwm.FW_YAW_SP]
    assert not fw[[fwm.FW_PREV_P, fwm.FW_PREV_Q, fwm.FW_PREV_R]].any()


# ------------------------------------------------------------------ integer outputs
def test_rate_outputs_truncate_toward_zero_and_saturate_at_int16():
    # saturateSignedInt16: 2015.08.1 modules/src/controller.c:36-45, 2026.08
    # src/modules/src/controller/attitude_pid_controller.c:46-55
    for x, want in ((100.7, 100.0), (-100.7, -100.0), (0.9, 0.0), (-0.9, 0.0),
                    (32766.9, 32766.0), (40000.0, 32767.0), (-40000.0, -32767.0)):
        assert fwm._output(x, 32767.0, True) == want
    assert fwm._output(-100.7, 32767.0, False) == -100.7  # the thesis model: float outputs
    # through the current controller: one update from level with a roll error e; the roll
    # PI gives 6e + 3 (e/500), the rate PID 250 p_d + 500 (p_d/500) (D: no gyro change)
    for e, want in ((10.0, 15075.0), (-10.0, -15075.0), (30.0, 32767.0), (-30.0, -32767.0)):
        p_d = 6.0 * e + 3.0 * e / 500
        exact = 250.0 * p_d + 500.0 * p_d / 500
        assert abs(exact) > 32767 or abs(exact - want) == pytest.approx(0.06, abs=1e-9)
        s = level_row()
        fw = fresh_fw(CURRENT, s)
        run(CURRENT, s, fw, [e, 0.0, 0.0, FLYING_THRUST_RAW], [0])
        assert fw[fwm.FW_P_D] == pytest.approx(p_d, rel=1e-12)
        assert fw[fwm.FW_OUT_ROLL] == want


# ------------------------------------------------------------------ the mixer
def _rounding_visible(duty_of, lo, hi):
    """A thrust T at which the motor command T+lo and T+hi give different duties."""
    for t in range(30000, 40000):
        if duty_of(t + lo) != duty_of(t + hi):
            return t
    raise AssertionError("no thrust found")


def test_legacy_mixer_halves_with_a_shift_current_with_a_truncation():
    # 2015.08.1 modules/src/stabilizer.c:569-574: r = roll >> 1 (rounds toward -inf),
    # m1 = thrust - r + p + yaw; 2026.08 src/modules/src/power_distribution_quadrotor.c:86-92:
    # r = (int16_t)(roll / 2.0f) (toward zero)
    assert fwm._half(-3.0, fwm.MIX_SHIFT) == -2.0 and fwm._half(3.0, fwm.MIX_SHIFT) == 1.0
    assert fwm._half(-3.0, fwm.MIX_TRUNC) == -1.0 and fwm._half(3.0, fwm.MIX_TRUNC) == 1.0
    assert fwm._half(-3.0, fwm.MIX_EXACT) == -1.5
    assert (-3 >> 1, int(-3 / 2.0)) == (-2, -1)  # what the C expressions give

    # legacy: a roll output of -3 moves m1, m2 by +2 and m3, m4 by -2 (before compensation);
    # compared on the duties the motors get
    def leg(c):
        return legacy_duty(c, VBAT_V)

    t = _rounding_visible(leg, 1, 2)
    got = duties(LEGACY_2015, t, -3.0, 0.0, 0.0)
    assert list(got) == [leg(t + 2)] * 2 + [leg(t - 2)] * 2
    assert got[0] != leg(t + 1)  # not the truncating half
    # +3 halves to +1 either way
    assert list(duties(LEGACY_2015, t, 3.0, 0.0, 0.0)) == [leg(t - 1)] * 2 + [leg(t + 1)] * 2
    # the firmware's pitch too: m1 = thrust - r + p, so p = -3 >> 1 = -2 lowers m1
    got = duties(LEGACY_2015, t, 0.0, -3.0, 0.0)
    assert got[0] == leg(t - 2)
    assert got[1] == leg(t + 2)
    # in Eq. 2.11's command, which the legacy compensation leaves the mixer's: m1 - m3 is
    # 4 (not 2), up to each duty's int cast
    cmd = motor_commands(LEGACY_2015, t, -3.0, 0.0, 0.0)
    assert cmd[0] == pytest.approx(eq211_of_duty(leg(t + 2), VBAT_V), rel=1e-12)
    one_duty = eq211_of_duty(leg(t + 2) + 1, VBAT_V) - eq211_of_duty(leg(t + 2), VBAT_V)
    assert abs(cmd[0] - cmd[2] - 4.0) < one_duty
    assert cmd[0] - cmd[2] > 2.0

    # current: the same roll output of -3 moves them by +-1
    def cur(c):
        return current_ratio(c, VBAT_V)

    t = _rounding_visible(cur, 1, 2)
    got = duties(CURRENT, t, -3.0, 0.0, 0.0)
    assert list(got) == [cur(t + 1)] * 2 + [cur(t - 1)] * 2
    assert got[0] != cur(t + 2)  # not the shifting half


def test_current_lowers_all_motors_by_the_excess_legacy_clips_each():
    # 2026.08 src/modules/src/power_distribution_quadrotor.c:160-189 (after the battery
    # compensation, stabilizer.c:255-261); 2015.08.1 stabilizer.c:588-600 (limitThrust, each
    # motor alone, before motors.c's compensation).  A discharged battery (3.0 V) and a yaw
    # output of 6000: m1, m3 = 54000, m2, m4 = 66000.
    vbat, thrust, yaw = 3.0, 60000, 6000.0
    lo, hi = current_ratio(thrust - yaw, vbat), current_ratio(thrust + yaw, vbat)
    assert hi > UINT16_MAX  # the compensated command of m2, m4 exceeds 16 bits
    excess = hi - UINT16_MAX
    got = duties(CURRENT, thrust, 0.0, 0.0, yaw, vbat)
    assert list(got) == [lo - excess, UINT16_MAX] * 2
    assert got[0] < lo  # the low motors are lowered too
    # legacy: the high ones clipped at 65535 before the compensation, the low ones untouched
    got = duties(LEGACY_2015, thrust, 0.0, 0.0, yaw, vbat)
    assert list(got) == [legacy_duty(54000, vbat), legacy_duty(65535, vbat)] * 2
    # nothing is lowered while every motor fits
    got = duties(CURRENT, 40000, 0.0, 0.0, 2000.0, VBAT_V)
    assert list(got) == [current_ratio(38000, VBAT_V), current_ratio(42000, VBAT_V)] * 2
    # the same through the CF2's 8-bit timer (after the saturation, before the motors)
    got = duties(with_8_bit_timer(CURRENT), thrust, 0.0, 0.0, yaw, vbat)
    assert list(got) == [duty((lo - excess) >> 8), duty(TIMER_COUNTS)] * 2
    got = duties(with_8_bit_timer(LEGACY_2015), thrust, 0.0, 0.0, yaw, vbat)
    assert list(got) == [duty(legacy_counts(54000, vbat)), duty(legacy_counts(65535, vbat))] * 2


@pytest.mark.parametrize("preset", REAL, ids=lambda p: p.name.value)
def test_motor_timer_has_8_bits(preset):
    # motorsConv16ToBits: ratio >> (16 - 8) & 0xff (2015.08.1 drivers/src/motors.c:80-83,
    # 2026.08 src/drivers/src/motors.c:146-149) on a 255-count period, where the preset
    # models the timer (motor_pwm_bits=8); the presets' default (16) drives the motors with
    # the 16-bit duty itself, the timer's steps being inside Eq. 2.11's fit
    timed = with_8_bit_timer(preset)
    assert (preset.motor_pwm_bits, timed.motor_pwm_bits) == (16, 8)
    assert timed.source("motor_pwm_bits") == TIMER_SOURCE[preset.name]
    g8 = fwm.pack_firmware(timed)
    rng = np.random.Generator(np.random.PCG64(7))
    off_step = 0
    for _ in range(200):
        # below the top of Eq. 2.11's range, where a command still gives its duty back
        thrust = float(rng.integers(2000, 50001))
        got = duties(timed, thrust, *rng.integers(-3000, 3001, 3).astype(float))
        assert np.all(got % TIMER_DUTY_PER_COUNT == 0)
        assert np.all((got >= 0) & (got <= UINT16_MAX))
        # level: the count is the compensated command's top 8 bits
        ratio = fwm.compensate(thrust, VBAT_V, g8)
        assert list(duties(timed, thrust, 0.0, 0.0, 0.0)) == [duty(int(ratio) >> 8)] * 4
        # without the timer: the compensated command itself
        assert list(duties(preset, thrust, 0.0, 0.0, 0.0)) == [float(int(ratio))] * 4
        off_step += int(ratio) % TIMER_DUTY_PER_COUNT != 0
    assert off_step > 150  # the two differ whenever the motors spin (current: >= 7000)
    # the thesis model drives the motors with a continuous PWM
    s = level_row()
    fw = fresh_fw(THESIS, s)
    run(THESIS, s, fw, [0.0, 0.0, 0.0, 30000.5], [0])
    assert fw[fwm.FW_PWM1] == 30000.5


# ------------------------------------------------------------------ commander
def test_commander_thrust_rules():
    # 2015.08.1 modules/src/commander.c:34-35,192-204 (> MIN_THRUST passes, > MAX_THRUST
    # clamps); 2026.08 src/modules/src/crtp_commander_rpyt.c:38-39,135-139 (< MIN_THRUST is
    # 0, fminf(raw, MAX_THRUST)); the packet's thrust is a uint16 (rounded as fly sends it)
    def wire(preset, x):
        g = G[preset.name.value]
        return fwm._wire_thrust(x, g[fwm.G_THRUST_OFF], g[fwm.G_THRUST_MAX])

    cases = {LEGACY_2015: {0: 0, 1000: 0, 1001: 1001, 1000.4: 0, 1000.6: 1001, 999.5: 0,
                           30000.49: 30000, 60000: 60000, 60001: 60000, 65535: 60000,
                           70000: 60000, -5: 0},
             CURRENT: {0: 0, 999: 0, 1000: 1000, 999.4: 0, 999.6: 1000, 999.5: 1000,
                       30000.51: 30001, 60000: 60000, 60001: 60000, 65535: 60000,
                       70000: 60000, -5: 0}}
    for preset, table in cases.items():
        for x, want in table.items():
            assert wire(preset, x) == want, (preset.name, x)
    # through the cycles: legacy 1000 stops the motors and resets the PIDs, 1001 flies
    s = level_row()
    fw = fresh_fw(LEGACY_2015, s)
    run(LEGACY_2015, s, fw, [5.0, 0.0, 0.0, 1000.0], [0])
    assert fw[fwm.FW_I_ROLL] == 0.0 and fw[fwm.FW_PWM1] == 0.0
    run(LEGACY_2015, s, fw, [5.0, 0.0, 0.0, 1001.0], [2])
    assert fw[fwm.FW_I_ROLL] > 0.0 and fw[fwm.FW_PWM1] > 0.0
    # current 999 is off (the PIDs re-initialised every tick), 1000 is the thrust in force
    fw = fresh_fw(CURRENT, s)
    run(CURRENT, s, fw, [5.0, 0.0, 0.0, 999.0], [0])
    assert fw[fwm.FW_THRUST] == 0.0 and fw[fwm.FW_I_ROLL] == 0.0
    run(CURRENT, s, fw, [5.0, 0.0, 0.0, 1000.0], [2])
    assert fw[fwm.FW_THRUST] == 1000.0 and fw[fwm.FW_I_ROLL] > 0.0
    # the thesis model runs its motors at any positive base PWM
    fw = fresh_fw(THESIS, s)
    run(THESIS, s, fw, [0.0, 0.0, 0.0, 500.0], [0])
    assert fw[fwm.FW_PWM1] == 500.0


# ------------------------------------------------------------------ current: yaw
def test_current_integrates_the_yaw_rate_into_a_yaw_setpoint():
    # 2026.08 src/modules/src/controller/controller_pid.c:85-88,112: at 500 Hz the yaw
    # setpoint moves by attitudeRate.yaw * 1/500 s, and crtp_commander_rpyt.c:215 makes
    # attitudeRate.yaw = -(the packet's yaw rate): cflib's +yaw rate is clockwise
    s = level_row()
    fw = fresh_fw(CURRENT, s)
    sp = [0.0, 0.0, 90.0, FLYING_THRUST_RAW]
    assert fw[fwm.FW_YAW_SP] == 0.0
    run(CURRENT, s, fw, sp, [0])
    assert fw[fwm.FW_YAW_SP] == pytest.approx(-90.0 / 500, rel=1e-12)
    run(CURRENT, s, fw, sp, [1])  # a 1 kHz tick without the controller
    assert fw[fwm.FW_YAW_SP] == pytest.approx(-90.0 / 500, rel=1e-12)
    run(CURRENT, s, fw, sp, range(2, 1000))
    assert fw[fwm.FW_YAW_SP] == pytest.approx(-90.0, rel=1e-9)  # 500 updates, 1 s
    # capAngle (controller_pid.c:52-64): the setpoint stays within +-180 deg
    fw[fwm.FW_YAW_SP] = -179.9
    run(CURRENT, s, fw, sp, [1000])
    assert fw[fwm.FW_YAW_SP] == pytest.approx(180.0 - 0.08, rel=1e-9)
    # the rate presets have no yaw setpoint
    for preset in (THESIS, LEGACY_2015):
        fw = fresh_fw(preset, s)
        run(preset, s, fw, sp, range(100))
        assert fw[fwm.FW_YAW_SP] == 0.0


def test_current_keeps_turning_to_the_integrated_heading():
    # closed loop: 1 s of a 90 deg/s (clockwise) yaw rate, then 0 for 1.5 s
    turned = {}
    for name in PRESET_NAMES:
        sim = Simulator(1, SimConfig(firmware=name))
        sp = np.array([[0.0, 0.0, 90.0, sim.hover_setpoint]])
        for _ in range(100):
            sim.step(sp)
        at_release = math.degrees(sim.state[0, PSI])
        sp[0, 2] = 0.0
        for _ in range(150):
            sim.step(sp)
        turned[name] = at_release, math.degrees(sim.state[0, PSI])
    release, end = turned["current"]
    assert -85.0 < release < -60.0  # the heading lags the yaw setpoint (-90 deg)
    assert end == pytest.approx(-90.0, abs=5.0)  # and reaches it after the release
    assert end - release < -10.0  # turning on, past the release point
    for name in ("thesis", "legacy-2015"):  # the rate loop stops near the release point
        release, end = turned[name]
        assert release < -85.0 and abs(end - release) < 5.0, name


# ------------------------------------------------------------------ battery compensation
def test_current_battery_curve_is_the_firmware_cubic_inverted():
    g = G["current"]
    # no PWM below THRUST_MIN (motors.c:198-202): 7000 of 65535 is 0.0128 N
    assert fwm.compensate(6999.0, VBAT_V, g) == 0.0
    assert fwm.compensate(7001.0, VBAT_V, g) > 0.0
    assert fwm.compensate(0.0, VBAT_V, g) == 0.0
    for cmd in (7001.0, 20000.0, 30000.0, 45000.0, 60000.0, 65535.0):
        for vbat in (3.0, 3.7, 4.2):
            assert fwm.compensate(cmd, vbat, g) == current_ratio(cmd, vbat), (cmd, vbat)
        # a fuller battery needs a shorter duty for the same thrust
        assert fwm.compensate(cmd, 4.2, g) < fwm.compensate(cmd, 3.0, g)
    # the closed form (motors.c:209-214) against numpy.roots over the range
    for t in np.linspace(CUBIC_THRUST_MIN_N, 0.13, 60):
        assert fwm.cubic_volts(t, *CUBIC_C) == pytest.approx(cubic_volts_by_roots(t), rel=1e-10)
        assert fwm.cubic_thrust(cubic_volts_by_roots(t), *CUBIC_C) == pytest.approx(t, rel=1e-10)
    # below 2 V the compensation is off (motors.c:193-196)
    assert fwm.compensate(30000.0, 1.99, g) == 0.0
    assert fwm.compensate(30000.0, 2.0, g) == current_ratio(30000.0, 2.0)
    # not capped here: the cap is the mixer's (see the excess test)
    assert fwm.compensate(60000.0, 2.5, g) > UINT16_MAX
    # end to end: the duty of the battery is the motor's voltage, and Eq. 2.11 reads it as
    # the 2015 command of that voltage: the cubic, then the 2015 curve inverted
    for cmd in (7001.0, 20000.0, 30000.0, 45000.0, 60000.0, 65535.0):
        volts = cubic_volts_by_roots(cmd / UINT16_MAX * CUBIC_THRUST_MAX_N)
        for vbat in (3.0, 3.7, 4.2):
            ratio = current_ratio(cmd, vbat)
            if ratio > UINT16_MAX:
                continue
            got = fwm._motor_out(fwm.compensate(cmd, vbat, g), g, prm_at(vbat))
            assert got == pytest.approx(eq211_of_duty(ratio, vbat), rel=1e-9), (cmd, vbat)
            # the battery drops out up to the duty's int cast (within Eq. 2.11's range)
            if eq211_of_volts(volts) < UINT16_MAX:
                assert eq211_of_duty(ratio, vbat) <= eq211_of_volts(volts) \
                    < eq211_of_duty(ratio + 1, vbat)
    assert fwm._motor_out(fwm.compensate(6999.0, VBAT_V, g), g, PRM) == 0.0  # stopped


def test_legacy_battery_curve_is_the_quadratic_capped_at_one():
    g = G["legacy-2015"]
    for cmd in (1001, 10000, 30000, 45000, 60000, 65535):
        for vbat in (3.0, 3.7, 4.2):
            grams = cmd / 65536.0 * 60
            volts = -0.0006239 * grams * grams + 0.088 * grams
            want = float(int(min(volts / vbat, 1.0) * UINT16_MAX))
            assert fwm.compensate(float(cmd), vbat, g) == want, (cmd, vbat)
    # 65535 is worth 3.03 V: above a 3.0 V battery the ratio is capped at 1
    assert fwm.compensate(65535.0, 3.0, g) == UINT16_MAX
    assert fwm.compensate(60000.0, 2.9, g) == UINT16_MAX
    assert fwm.compensate(65535.0, 3.7, g) < UINT16_MAX
    # end to end: Eq. 2.11 was measured through this compensation, so the motor's command is
    # the mixer's up to the duty's int cast, on any battery above the command's voltage
    for cmd in (1001, 10000, 30000, 45000, 60000, 65535):
        for vbat in (3.0, 3.7, 4.2):
            if legacy_volts(cmd) >= vbat:
                continue
            d = legacy_duty(cmd, vbat)
            got = fwm._motor_out(fwm.compensate(float(cmd), vbat, g), g, prm_at(vbat))
            assert got == pytest.approx(eq211_of_duty(d, vbat), rel=1e-12), (cmd, vbat)
            above = eq211_of_duty(d + 1, vbat)  # held at 65535 at the range's top
            assert eq211_of_duty(d, vbat) <= cmd and (cmd < above or above == UINT16_MAX), \
                (cmd, vbat)
    # below the command's voltage the duty's cap at 1 limits it to the battery's voltage
    for cmd, vbat in ((65535.0, 3.0), (60000.0, 2.9)):
        got = fwm._motor_out(fwm.compensate(cmd, vbat, g), g, prm_at(vbat))
        assert got == pytest.approx(eq211_of_volts(vbat), rel=1e-12)
        assert got < cmd - 2000.0
    # the thesis model: the command is the PWM
    assert fwm.compensate(30000.5, 3.0, G["thesis"]) == 30000.5


# ------------------------------------------------------------------ current: gyro filter
def test_gyro_lowpass_is_the_firmware_80_hz_butterworth():
    # 2026.08 src/utils/src/filter.c:74-86 on 1 kHz samples, cutoff 80 Hz
    # (src/hal/src/sensors_bmi088_bmp3xx.c:140,546)
    b0, b1, b2, a1, a2 = fwm.lpf2p_coefficients(1000.0, 80.0)
    ohm = math.tan(math.pi / (1000.0 / 80.0))
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    assert (b0, b1, b2) == pytest.approx((ohm * ohm / c, 2 * ohm * ohm / c, ohm * ohm / c),
                                         rel=1e-14)
    assert (a1, a2) == pytest.approx((2.0 * (ohm * ohm - 1.0) / c,
                                      (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c),
                                     rel=1e-14)
    # the same filter as a second-order Butterworth by the bilinear transform: DC gain 1,
    # -3 dB at 80 Hz
    bs, as_ = signal.butter(2, 80.0, fs=1000.0)
    assert np.allclose([b0, b1, b2], bs, rtol=1e-12) and np.allclose([1, a1, a2], as_, rtol=1e-12)
    assert (b0 + b1 + b2) / (1.0 + a1 + a2) == pytest.approx(1.0, rel=1e-12)
    _, h = signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=[80.0], fs=1000.0)
    assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    g = G["current"]
    assert tuple(g[fwm.G_LPF_B0:fwm.G_LPF_A2 + 1]) == (b0, b1, b2, a1, a2)
    assert g[fwm.G_LPF_ON] == 1.0 and G["thesis"][fwm.G_LPF_ON] == 0.0
    assert G["legacy-2015"][fwm.G_LPF_ON] == 0.0


def test_current_gyro_filter_advances_every_1_khz_tick():
    # sensorsAcquire filters each 1 kHz sample (sensors_bmi088_bmp3xx.c:325-330); the rate
    # PIDs read it at 500 Hz.  A 1 rad/s roll-rate step, three ticks:
    b0, b1, b2, a1, a2 = fwm.lpf2p_coefficients(1000.0, 80.0)
    x = math.degrees(1.0)
    d1 = d2 = 0.0
    outs = []
    for _ in range(3):  # lpf2pApply, filter.c:88-101
        d0 = x - d1 * a1 - d2 * a2
        outs.append(d0 * b0 + d1 * b1 + d2 * b2)
        d2, d1 = d1, d0
    s = level_row()
    s[P] = 1.0
    fw = fresh_fw(CURRENT, s)
    run(CURRENT, s, fw, [0.0, 0.0, 0.0, FLYING_THRUST_RAW], [0])
    assert fw[fwm.FW_PREV_P] == pytest.approx(outs[0], rel=1e-12)
    before = fw[fwm.FW_LPF_P]
    run(CURRENT, s, fw, [0.0, 0.0, 0.0, FLYING_THRUST_RAW], [1])  # no controller this tick
    assert fw[fwm.FW_LPF_P] != before  # the filter moved
    assert fw[fwm.FW_PREV_P] == pytest.approx(outs[0], rel=1e-12)
    run(CURRENT, s, fw, [0.0, 0.0, 0.0, FLYING_THRUST_RAW], [2])
    assert fw[fwm.FW_PREV_P] == pytest.approx(outs[2], rel=1e-12)  # three samples, not two
    assert outs[2] != pytest.approx(outs[1], rel=1e-6)


# ------------------------------------------------------------------ the preset objects
def test_watchdog_and_commander_fields():
    # 2015.08.1 modules/interface/commander.h:38-39, 2026.08 src/modules/src/supervisor.c:58-59
    for preset in PRESETS.values():
        assert preset.level_off_after_s == 0.5
        assert preset.shutdown_after_s == 2.0
        assert preset.thrust_max_raw == (65535 if preset is THESIS else 60000)
    # 2026.08 supervisor.c:434-435 "Locked, reboot required"; 2015.08.1 commander.c:91-93
    # unlocks on a zero-thrust packet
    assert CURRENT.lock_until_reboot is True
    assert LEGACY_2015.lock_until_reboot is False
    assert (LEGACY_2015.thrust_off_max_raw, CURRENT.thrust_off_max_raw) == (1000, 999)
    assert (LEGACY_2015.main_loop_hz, CURRENT.main_loop_hz, THESIS.main_loop_hz) == \
        (500, 1000, 500)


_NA = "not used by this preset"
_CITE = re.compile(r"(?:[\w./-]+\.[ch]|Kconfig):\d+")


def test_every_field_has_a_unit_and_every_real_value_a_cited_line():
    numeric = {"int", "float", "tuple[float, float, float, float]"}
    for f in dataclasses.fields(FirmwarePreset):
        assert "unit" in f.metadata, f.name
        if f.type in numeric:
            assert f.metadata["unit"].strip(), f.name
    for preset in [*PRESETS.values(), CURRENT_CF21BL]:
        rows = describe_preset(preset)
        assert {r[0] for r in rows} == {f.name for f in dataclasses.fields(FirmwarePreset)} \
            - {"name", "tag", "vehicle", "sources"}
        for field, _value, _unit, source in rows:
            assert source.strip(), (preset.name, field)
            assert preset.source(field) == source
    for preset, tag in ((LEGACY_2015, "2015.08.1"), (CURRENT, "2026.08"),
                        (CURRENT_CF21BL, "2026.08")):
        assert preset.tag.startswith(tag)
        for field, source in preset.sources:
            if source.startswith(_NA):
                continue
            assert tag in source, (preset.name, field, source)
            assert _CITE.search(source), (preset.name, field, source)


def test_construction_checks_sources_and_values():
    src = dict(LEGACY_2015.sources)
    del src["attitude_kp"]
    with pytest.raises(ConfigError, match=r"attitude_kp: no source given"):
        dataclasses.replace(LEGACY_2015, sources=tuple(src.items()))
    with pytest.raises(ConfigError, match="no source given"):
        dataclasses.replace(CURRENT, sources=(*CURRENT.sources[:-1], ("lock_until_reboot", " ")))
    with pytest.raises(ConfigError, match="unknown fields"):
        dataclasses.replace(CURRENT, sources=(*CURRENT.sources, ("attitude_kq", "x.c:1")))
    bad = [("attitude_kp", math.nan), ("rate_kp_pwm_per_deg_s", math.inf),
           ("attitude_kp", "3.5"), ("attitude_hz", 300), ("attitude_hz", 0),
           ("main_loop_hz", 500.0), ("attitude_integral_hz", 0), ("motor_pwm_bits", 17),
           ("motor_pwm_bits", 0), ("thrust_off_max_raw", 60000), ("thrust_max_raw", 70000),
           ("attitude_i_limit_low_deg_s", 5.0), ("rate_i_limit_low_deg", 1.0),
           ("supply_filter_gain", 0.0), ("supply_filter_gain", 1.5),
           ("gyro_lpf_cutoff_hz", 500.0), ("gyro_lpf_cutoff_hz", -1.0),
           ("gyro_lpf_sample_hz", 500.0), ("cubic_thrust_min_n", 0.2),
           ("cubic_coef_n", (1.0, 2.0, 3.0)), ("cubic_coef_n", (0.0, 1.0, 1.0, math.nan)),
           ("level_off_after_s", 2.0), ("shutdown_after_s", 0.1),
           ("mixer_half", "round"), ("yaw_control", "heading")]
    for field, value in bad:
        with pytest.raises(ConfigError, match=field):
            dataclasses.replace(CURRENT, **{field: value})
    with pytest.raises(ConfigError, match="quad_v_per_g2"):
        dataclasses.replace(LEGACY_2015, quad_v_per_g2=0.001)
    with pytest.raises(ConfigError, match="firmware: unknown variant 'legacy'"):
        firmware_preset("legacy")
    with pytest.raises(ConfigError, match="unknown variant"):
        SimConfig(firmware="2015")
    # a valid variation constructs, and names resolve to the same objects
    assert dataclasses.replace(CURRENT, attitude_kp=7.0).attitude_kp == 7.0
    assert [firmware_preset(n) for n in PRESET_NAMES] == [THESIS, LEGACY_2015, CURRENT]
    assert firmware_preset(CURRENT) is CURRENT
    assert firmware_preset(FirmwareName.LEGACY_2015) is LEGACY_2015


FIRMWARE_GIT_ENV = "AGILETRACK_FIRMWARE_GIT"  # a git directory of bitcraze/crazyflie-firmware


def _git_show(git_dir: str, tag: str, path: str) -> list[str] | None:
    r = subprocess.run(["git", "--git-dir", git_dir, "show", f"{tag}:{path}"],
                       capture_output=True, text=True, check=False)
    return r.stdout.splitlines() if r.returncode == 0 else None


@pytest.mark.skipif(not os.environ.get(FIRMWARE_GIT_ENV),
                    reason=f"set {FIRMWARE_GIT_ENV} to a crazyflie-firmware git directory")
def test_cited_lines_exist_in_the_firmware_and_defines_match():
    git_dir = os.environ[FIRMWARE_GIT_ENV]
    define = re.compile(r"#define\s+\w+\s+\(?(-?\d+(?:\.\d+)?)f?\)?\s*(?://.*)?$")
    cite = re.compile(r"((?:[\w.-]+/)*[\w.-]+\.[ch]|Kconfig):([\d,-]+)")
    # where the first cited line defines a number the field is derived from, not equal to
    derived = {("legacy-2015", "attitude_hz"): lambda d: LEGACY_2015.main_loop_hz / d,
               ("current", "thrust_off_max_raw"): lambda d: d - 1,  # "< MIN_THRUST"
               # decision: the CF2's 8-bit timer (the define cited) is inside Eq. 2.11's fit;
               # the presets drive the motors with the 16-bit duty
               ("legacy-2015", "motor_pwm_bits"): lambda d: 16.0 if d == 8 else math.nan,
               ("current", "motor_pwm_bits"): lambda d: 16.0 if d == 8 else math.nan}
    cases = [(LEGACY_2015, "2015.08.1", None), (CURRENT, "2026.08", None),
             (CURRENT_CF21BL, "2026.08", None),
             # the timer as the firmware has it, where a test models it
             (with_8_bit_timer(LEGACY_2015), "2015.08.1", {"motor_pwm_bits"}),
             (with_8_bit_timer(CURRENT), "2026.08", {"motor_pwm_bits"})]
    wrong, checked = [], []
    for preset, tag, only in cases:
        listing = subprocess.run(["git", "--git-dir", git_dir, "ls-tree", "-r", "--name-only",
                                  tag], capture_output=True, text=True, check=True).stdout.split()
        for field, source in preset.sources:
            if only is not None and field not in only:
                continue
            first_line = None
            for path, lines in cite.findall(source):
                found = [f for f in listing if f == path] or \
                    [f for f in listing if f.endswith("/" + path)]
                assert len(found) == 1, (preset.name, field, path, found[:3])
                text = _git_show(git_dir, tag, found[0])
                for part in filter(None, lines.split(",")):
                    a, _, b = part.partition("-")
                    for n in (int(a), int(b or a)):
                        assert 1 <= n <= len(text), (preset.name, field, path, n)
                    if first_line is None:
                        first_line = text[int(a) - 1]
            value = getattr(preset, field)
            m = define.search(first_line or "")
            if m and isinstance(value, (int, float)) and not isinstance(value, bool):
                rule = float if only else derived.get((preset.name.value, field), float)
                want = rule(float(m.group(1)))
                checked.append(field)
                if value != want:
                    wrong.append((preset.name.value, field, value, first_line.strip()))
    assert not wrong
    assert len(checked) >= 40, checked  # the gains, limits, thresholds and curve constants


# ------------------------------------------------------------------ the thesis preset
def _clip(x, lo, hi):
    return lo if x < lo else min(x, hi)


def _old_attitude_update(s, fw, sp):
    """The first model's attitude_update (Eq. 2.13-2.14), in Python."""
    dt, lim = 1.0 / 250, 20.0
    e_roll = sp[0] - s[PHI] * fwm.RAD2DEG
    e_pitch = sp[1] - s[THETA] * fwm.RAD2DEG
    fw[0] = _clip(fw[0] + e_roll * dt, -lim, lim)
    fw[1] = _clip(fw[1] + e_pitch * dt, -lim, lim)
    fw[3] = 3.5 * e_roll + 2.0 * fw[0]
    fw[4] = 3.5 * e_pitch + 2.0 * fw[1]
    fw[5] = -sp[2]


def _old_rate_update(s, fw, sp, pwm_max):
    """The first model's rate_update (Eq. 2.15-2.18), in Python."""
    base = sp[3]
    if base <= 0.0:
        fw[:] = 0.0
        return
    kp, olim, ylim = 70.0, 32767.0, 166.7
    e_r = fw[5] - s[R] * fwm.RAD2DEG
    fw[2] = _clip(fw[2] + e_r * (1.0 / 500), -ylim, ylim)
    d_phi = _clip(kp * (fw[3] - s[P] * fwm.RAD2DEG), -olim, olim)
    d_theta = _clip(kp * (fw[4] - s[Q] * fwm.RAD2DEG), -olim, olim)
    d_psi = _clip(kp * e_r + 16.7 * fw[2], -olim, olim)
    base = min(base, pwm_max)
    hr, hp = 0.5 * d_phi, 0.5 * d_theta
    fw[6] = _clip(base - hr - hp - d_psi, 0.0, pwm_max)
    fw[7] = _clip(base - hr + hp + d_psi, 0.0, pwm_max)
    fw[8] = _clip(base + hr + hp - d_psi, 0.0, pwm_max)
    fw[9] = _clip(base + hr - hp + d_psi, 0.0, pwm_max)


def test_thesis_preset_is_the_first_model_bit_for_bit():
    rng = np.random.Generator(np.random.PCG64(11))
    s = level_row()
    fw = fresh_fw(THESIS, s)
    ref = np.zeros(10)
    sp = np.array([0.0, 0.0, 0.0, HOVER_PWM])
    g = G["thesis"]
    for k in range(3000):
        if k % 37 == 0:  # a new setpoint now and then: big errors, zero and saturated thrust
            sp[:3] = rng.uniform(-60, 60, 3)
            sp[3] = rng.choice([0.0, -1.0, 70000.0, *rng.uniform(100, 65535, 5)])
        s[PHI:R + 1] = rng.normal(0.0, 0.5, 6)
        att, rate = fwm.firmware_tick(s, fw, sp, k, 2, 1, g, PRM)
        assert (att, rate) == (k % 2 == 0, True)
        if att:
            _old_attitude_update(s, ref, sp)
        _old_rate_update(s, ref, sp, CRAZYFLIE.pwm_max)
        assert fw[:10].tobytes() == ref.tobytes(), k
        assert not fw[10:].any()
    # the thesis gains as packed are the first model's
    assert (g[fwm.G_DT_ATT], g[fwm.G_DT_RATE]) == (1.0 / 250, 1.0 / 500)


# ------------------------------------------------------------------ thrust field and hover
@pytest.mark.parametrize("preset", list(PRESETS.values()), ids=PRESET_NAMES)
def test_thrust_field_conversions_invert_each_other(preset):
    tm = pack_thrust_map(CRAZYFLIE, preset)
    for t in np.linspace(0.3 * CRAZYFLIE.weight_n, CRAZYFLIE.max_thrust_n, 40):
        cmd = setpoint_of_thrust(t, tm)
        assert preset.thrust_off_max_raw < cmd <= UINT16_MAX
        assert thrust_of_setpoint(cmd, tm) == pytest.approx(t, rel=1e-10)
    lo = max(preset.thrust_off_max_raw + 1, 8000)
    for cmd in np.linspace(lo, preset.thrust_max_raw, 40):
        assert setpoint_of_thrust(thrust_of_setpoint(cmd, tm), tm) == pytest.approx(cmd, rel=1e-10)
    # the hover field, through the preset's compensation and the motors, gives the hover
    # PWM of Eq. 2.11: up to the duty's int cast for the real presets
    hover = setpoint_of_thrust(CRAZYFLIE.weight_n, tm)
    g = G[preset.name.value]
    ratio = fwm.compensate(hover, VBAT_V, g)
    if preset is THESIS:
        assert ratio == pytest.approx(HOVER_PWM, rel=1e-12)
        return
    assert ratio == float(int(ratio))
    assert fwm._motor_out(ratio, g, PRM) == pytest.approx(eq211_of_duty(ratio, VBAT_V),
                                                          rel=1e-12)
    assert eq211_of_duty(ratio, VBAT_V) <= HOVER_PWM < eq211_of_duty(ratio + 1, VBAT_V)


def test_legacy_thrust_field_is_the_thesis_pwm_current_its_thrust_units():
    # Eq. 2.11's PWM is the 2015 firmware's command (measured through its compensation): the
    # legacy vehicle takes the thesis's field for the same thrust, hover at the hover PWM
    tm_th, tm_leg, tm_cur = (pack_thrust_map(CRAZYFLIE, p) for p in (THESIS, LEGACY_2015,
                                                                      CURRENT))
    thrusts = np.linspace(0.3 * CRAZYFLIE.weight_n, CRAZYFLIE.max_thrust_n, 40)
    for t in thrusts:
        assert setpoint_of_thrust(t, tm_leg) == setpoint_of_thrust(t, tm_th)
    assert np.array_equal(thrust_to_setpoint(thrusts, CRAZYFLIE, LEGACY_2015),
                          thrust_to_setpoint(thrusts, CRAZYFLIE, THESIS))
    assert Simulator(1, SimConfig(firmware=LEGACY_2015)).hover_setpoint == \
        pytest.approx(CRAZYFLIE.hover_pwm, rel=1e-12)
    assert Simulator(1, SimConfig(firmware=THESIS)).hover_setpoint == CRAZYFLIE.hover_pwm
    # current: the hover PWM's voltage on the 2015 curve, its thrust on the 2026.08 cubic,
    # in thrust units (65535 = 0.12 N per motor)
    def current_field(pwm):
        units = float(np.polyval(CUBIC_C[::-1], legacy_volts(pwm))) / CUBIC_THRUST_MAX_N
        return min(units * UINT16_MAX, UINT16_MAX)

    for t in thrusts:
        assert setpoint_of_thrust(t, tm_cur) == pytest.approx(
            current_field(setpoint_of_thrust(t, tm_th)), rel=1e-10)
    want = current_field(HOVER_PWM)
    assert Simulator(1, SimConfig(firmware=CURRENT)).hover_setpoint == \
        pytest.approx(want, rel=1e-10)
    assert want < HOVER_PWM - 500.0  # not the PWM


def _hover_after(name: str, vbat_v: float, steps: int = 200) -> Simulator:
    """A vehicle on a ``vbat_v`` battery after ``steps`` control periods at its hover
    setpoint (the same on every battery)."""
    sim = Simulator(1, SimConfig(firmware=name, params=dataclasses.replace(
        CRAZYFLIE, battery_voltage_v=vbat_v)))
    assert sim.hover_setpoint == Simulator(1, SimConfig(firmware=name)).hover_setpoint
    sp = np.array([[0.0, 0.0, 0.0, sim.hover_setpoint]])
    for _ in range(steps):
        sim.step(sp)
    return sim


def test_battery_compensation_holds_hover_on_any_battery_the_thesis_ignores_it():
    # the real presets compensate the battery (2015.08.1 drivers/src/motors.c:214-223,
    # 2026.08 src/drivers/src/motors.c:180-222): the same setpoint hovers on 3.7 V and 4.2 V,
    # with a shorter duty on the fuller battery
    for preset in REAL:
        hover = Simulator(1, SimConfig(firmware=preset)).hover_setpoint
        g = G[preset.name.value]
        wire = float(np.rint(hover))
        assert fwm.compensate(wire, 4.2, g) < fwm.compensate(wire, 3.7, g)
        for vbat in (3.7, 4.2):
            sim = _hover_after(preset.name.value, vbat)
            one_duty = eq211_of_duty(fwm.compensate(wire, vbat, g) + 1, vbat) \
                - eq211_of_duty(fwm.compensate(wire, vbat, g), vbat)
            assert np.all(np.abs(sim.motor_pwm[0] - HOVER_PWM) < one_duty), (preset.name, vbat)
            assert abs(sim.state[0, Z] - 1.0) < _drift_m(one_duty, 2.0), (preset.name, vbat)
    # the thesis model's setpoint is the motors' PWM whatever the battery
    ref = _hover_after("thesis", 3.7)
    for vbat in (3.0, 4.2):
        sim = _hover_after("thesis", vbat)
        assert sim.state.tobytes() == ref.state.tobytes()
        assert sim.motor_pwm.tobytes() == ref.motor_pwm.tobytes()


def _drift_m(delta_pwm: float, t_s: float) -> float:
    """How far a thrust ``delta_pwm`` of Eq. 2.11 above hover climbs in ``t_s`` from rest."""
    p = CRAZYFLIE

    def thrust(pwm):  # Eq. 2.11 and 4 C_T RPM^2
        return 4.0 * p.thrust_coef_n_rpm2 * (p.rpm_per_pwm * pwm + p.rpm_offset) ** 2

    a = p.gravity_m_s2 * (thrust(HOVER_PWM + delta_pwm) / p.weight_n - 1.0)
    return 0.5 * a * t_s * t_s


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_simulator_hovers_at_its_hover_setpoint(name):
    sim = Simulator(1, SimConfig(firmware=name))
    sp = np.array([[0.0, 0.0, 0.0, sim.hover_setpoint]])
    for _ in range(200):
        sim.step(sp)
    s = sim.state[0]
    assert np.all(np.abs(s[[0, 1, 3, 4]]) < 1e-9) and np.all(np.abs(s[PHI:R + 1]) < 1e-9)
    if name == "thesis":
        assert abs(s[Z] - 1.0) < 1e-9
    else:  # the duty's int cast holds the motors within one duty of the hover PWM
        one_duty = eq211_of_duty(legacy_duty(HOVER_PWM, VBAT_V) + 1, VBAT_V) \
            - eq211_of_duty(legacy_duty(HOVER_PWM, VBAT_V), VBAT_V)
        assert one_duty < 2.0  # and a duty count is worth under 2 of Eq. 2.11's PWM there
        assert np.all(np.abs(sim.motor_pwm[0] - HOVER_PWM) <= one_duty)
        assert abs(s[Z] - 1.0) <= _drift_m(one_duty, 2.0)
        assert abs(s[Z] - 1.0) <= _drift_m(TIMER_DUTY_PER_COUNT, 2.0)


# ------------------------------------------------------------------ step responses
def test_current_inner_loop_is_faster_and_legacy_slower_than_the_thesis_model():
    m = {name: step_response(name, "roll", 10.0).metrics() for name in PRESET_NAMES}
    # 2026.08's gains (rate PID 250/500/2.5 at 500 Hz, attitude PI 6/3) against Eq. 2.13-2.16:
    # about 0.65 of the thesis model's rise time
    assert m["current"]["t63_s"] < 0.7 * m["thesis"]["t63_s"]
    assert m["current"]["t90_s"] < 0.7 * m["thesis"]["t90_s"]
    # the legacy firmware's half-step attitude integral rises and settles later than the
    # thesis model, and all of that is the integral (the same firmware integrating over its
    # full 1/250 s period follows the thesis model within 0.01 s; the compensation cancels
    # against Eq. 2.11)
    assert m["legacy-2015"]["t90_s"] > m["thesis"]["t90_s"]
    assert m["legacy-2015"]["t63_s"] > m["thesis"]["t63_s"] + 0.01
    full_step = dataclasses.replace(LEGACY_2015, attitude_integral_hz=250)
    m_full = step_response(full_step, "roll", 10.0).metrics()
    assert m["legacy-2015"]["t90_s"] - m_full["t90_s"] > 0.03
    assert m["legacy-2015"]["t63_s"] - m_full["t63_s"] > 0.01
    assert m_full["t90_s"] == pytest.approx(m["thesis"]["t90_s"], abs=0.01)
    assert m_full["t63_s"] == pytest.approx(m["thesis"]["t63_s"], abs=0.01)
