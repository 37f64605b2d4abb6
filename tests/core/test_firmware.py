"""Firmware stack (Eq. 2.13-2.18): mixer signs, loop rates, step response, setpoints."""

import dataclasses

import numpy as np
import pytest

from agiletrack.core import dynamics as dyn
from agiletrack.core import firmware as fwm
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.setpoints import (
    AltitudeHold,
    from_thrust_attitude,
    pwm_to_thrust,
    thrust_to_pwm,
)
from agiletrack.core.sim import SimConfig, Simulator

P = dyn.pack_params(CRAZYFLIE)
G = fwm.pack_gains()
HOVER = CRAZYFLIE.hover_pwm


def mixed_moments(p_d=0.0, q_d=0.0, yawrate_sp=0.0):
    """Moment derivatives after one rate update from hover with a rate setpoint."""
    s = np.zeros(16)
    s[2] = 1.0
    s[12:] = HOVER
    fw = np.zeros(fwm.N_FW)
    fw[fwm.FW_P_D], fw[fwm.FW_Q_D], fw[fwm.FW_R_D] = p_d, q_d, -yawrate_sp
    sp = np.array([0.0, 0.0, yawrate_sp, HOVER])
    fwm.rate_update(s, fw, sp, G, CRAZYFLIE.pwm_max)
    pwm = fw[fwm.FW_PWM1:fwm.FW_PWM4 + 1]
    s[12:] = pwm  # as if the motors had reached the command
    out = np.zeros(16)
    dyn.derivatives(s, pwm, P, out)
    return pwm, out[9:12]


def test_positive_roll_rate_command_gives_positive_p():
    pwm, dw = mixed_moments(p_d=20.0)
    assert dw[0] > 0 and abs(dw[1]) < 1e-9 * dw[0] and abs(dw[2]) < 1e-6 * dw[0]
    assert pwm[2] > HOVER and pwm[3] > HOVER and pwm[0] < HOVER and pwm[1] < HOVER


def test_positive_pitch_rate_command_gives_positive_q():
    _pwm, dw = mixed_moments(q_d=20.0)
    assert dw[1] > 0 and abs(dw[0]) < 1e-9 * dw[1]


def test_cflib_yaw_rate_is_clockwise_positive():
    _, dw = mixed_moments(yawrate_sp=20.0)
    assert dw[2] < 0 and abs(dw[0]) < 1e-9 * abs(dw[2]) and abs(dw[1]) < 1e-9 * abs(dw[2])


def fly(setpoint, seconds, config=None):
    sim = Simulator(1, config)
    sp = np.array([setpoint], float)
    for _ in range(round(seconds * sim.config.control_hz)):
        sim.step(sp)
    return sim


def test_attitude_setpoints_accelerate_as_eq_3_9_3_10_assume():
    s = fly([10.0, 0.0, 0.0, HOVER], 0.3).state[0]
    assert s[6] > 0 and s[4] < 0 and abs(s[3]) < 1e-9          # +roll -> -y
    s = fly([0.0, 10.0, 0.0, HOVER], 0.3).state[0]
    assert s[7] > 0 and s[3] > 0 and abs(s[4]) < 1e-9          # +pitch -> +x
    s = fly([0.0, 0.0, 45.0, HOVER], 0.3).state[0]
    assert s[11] < 0 and s[8] < 0                              # cflib +yawrate -> clockwise


def test_roll_step_response_matches_spec():
    # docs/spec.md §2: a 10 deg roll step reaches 63 % in about 0.24 s and 90 % in about 0.45 s
    sim = Simulator(1)
    sp = np.array([[10.0, 0.0, 0.0, HOVER]])
    t, phi = [], []
    for _ in range(100):
        _, lx, _ = sim.step(sp, log=True)
        phi.extend(np.degrees(lx[:, 0, 6]))
    t = np.arange(1, len(phi) + 1) * sim.config.dt_s
    phi = np.array(phi)
    t63 = t[np.argmax(phi >= 6.3)]
    t90 = t[np.argmax(phi >= 9.0)]
    assert t63 == pytest.approx(0.24, abs=0.02)
    assert t90 == pytest.approx(0.45, abs=0.03)


@pytest.mark.parametrize("physics_hz", [500, 1000, 2000])
def test_loop_rates_are_applied(physics_hz):
    sim = fly([0.0, 0.0, 0.0, HOVER], 2.0, SimConfig(physics_hz=physics_hz))
    att, rate = sim.counts[0]
    assert att == 2 * 250 and rate == 2 * 500
    assert sim.tick == 2 * physics_hz


def test_zero_thrust_stops_motors_and_resets_integrators():
    sim = Simulator(1)
    sim.reset(np.array([[0.0, 0.0, 5.0]]))
    for _ in range(50):
        sim.step(np.array([[5.0, 5.0, 10.0, 0.0]]))
    assert np.all(sim.firmware_state[0] == 0.0)
    # the actual PWM decays through the motor lag (Eq. 2.12) from hover towards 0
    expected = HOVER * np.exp(-CRAZYFLIE.motor_pole_rad_s * 0.5)
    assert np.allclose(sim.motor_pwm[0], expected, rtol=1e-3)
    assert sim.status[0] == 0 and sim.state[0, 5] < -3.0  # falling


def test_rate_output_saturates_like_int16():
    s = np.zeros(16)
    fw = np.zeros(fwm.N_FW)
    fw[fwm.FW_P_D] = 1e6
    fwm.rate_update(s, fw, np.array([0, 0, 0, 30000.0]), G, CRAZYFLIE.pwm_max)
    pwm = fw[fwm.FW_PWM1:fwm.FW_PWM4 + 1]
    assert np.allclose(pwm, [30000 - 32767 / 2] * 2 + [30000 + 32767 / 2] * 2)


def test_thrust_pwm_inversion_round_trips():
    t = np.linspace(0.05, 0.55, 11)
    assert np.allclose(pwm_to_thrust(thrust_to_pwm(t)), t, rtol=1e-12)
    assert thrust_to_pwm(np.array([CRAZYFLIE.weight_n]))[0] == pytest.approx(HOVER)
    assert thrust_to_pwm(np.array([10.0]))[0] == CRAZYFLIE.pwm_max


def test_eq_3_1_conversion_signs():
    sp = from_thrust_attitude(np.array([CRAZYFLIE.weight_n]), np.array([0.1]), np.array([-0.2]),
                              np.array([0.5]))
    assert sp[0, 0] == pytest.approx(np.degrees(0.1))
    assert sp[0, 1] == pytest.approx(np.degrees(-0.2))
    assert sp[0, 2] == pytest.approx(-np.degrees(0.5))   # body CCW rate -> cflib clockwise
    assert sp[0, 3] == pytest.approx(HOVER)


def test_altitude_hold_removes_a_mass_error():
    # plant 10 % heavier than the model the altitude PID assumes
    heavy = dataclasses.replace(CRAZYFLIE, mass_kg=1.1 * CRAZYFLIE.mass_kg)
    cfg = SimConfig(params=heavy)
    sim = Simulator(1, cfg)
    hold = AltitudeHold(1, dt_s=cfg.control_dt_s)
    obs = sim.observe()
    for _ in range(800):
        thrust = hold.thrust_n(obs, 1.0)
        obs = sim.step(from_thrust_attitude(thrust, np.zeros(1), np.zeros(1), np.zeros(1)))
    assert abs(obs[0, 2] - 1.0) < 1e-3
