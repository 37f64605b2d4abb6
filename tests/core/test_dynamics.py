"""Rigid body, drag and motors (Eq. 2.2-2.12): tests that fail on a wrong model."""

import dataclasses
import math

import numpy as np
import pytest

from agiletrack.core import dynamics as dyn
from agiletrack.core.params import CRAZYFLIE

P = dyn.pack_params(CRAZYFLIE)


def deriv(s16, cmd=None):
    out = np.zeros(16)
    cmd = np.zeros(4) if cmd is None else np.asarray(cmd, float)
    dyn.derivatives(np.asarray(s16, float), cmd, P, out)
    return out


def integrate(s16, cmd, seconds, dt=1e-3, params=P):
    s = np.array(s16, float)
    work = np.zeros((5, 16))
    for _ in range(round(seconds / dt)):
        dyn.rk4_step(s, np.asarray(cmd, float), dt, params, work)
    return s


def hover_state():
    s = np.zeros(16)
    s[2] = 1.0
    s[12:] = CRAZYFLIE.hover_pwm
    return s


def test_hover_is_an_equilibrium():
    d = deriv(hover_state(), np.full(4, CRAZYFLIE.hover_pwm))
    assert np.max(np.abs(d)) < 1e-9


def test_free_fall_at_g_with_motors_off():
    no_drag = dyn.pack_params(dataclasses.replace(CRAZYFLIE, effective_area_m2=1e-300))
    s = np.zeros(16)
    s[2] = 10.0
    s = integrate(s, np.zeros(4), 1.0, params=no_drag)
    g = CRAZYFLIE.gravity_m_s2
    assert s[5] == pytest.approx(-g, rel=1e-12)
    assert s[2] == pytest.approx(10.0 - 0.5 * g, rel=1e-12)
    assert np.all(s[[0, 1, 3, 4, 6, 7, 8, 9, 10, 11]] == 0.0)


def test_drag_opposes_motion_terminal_velocity():
    # falling with motors off: drag u|u| must oppose the motion; terminal speed sqrt(mg/k)
    s = np.zeros(16)
    s[2] = 1000.0
    s = integrate(s, np.zeros(4), 20.0, dt=2e-3)
    v_term = math.sqrt(CRAZYFLIE.weight_n / CRAZYFLIE.drag_k_kg_m)
    assert s[5] == pytest.approx(-v_term, rel=1e-4)
    # moving along +x and +y: decelerates on every axis
    s = hover_state()
    s[3], s[4] = 2.0, -3.0
    d = deriv(s, np.full(4, CRAZYFLIE.hover_pwm))
    assert d[3] < 0 and d[4] > 0


def test_torque_free_rotation_conserves_angular_momentum():
    s = np.zeros(16)
    s[2] = 100.0
    s[9:12] = (0.4, -0.3, 3.0)  # rad/s, well away from theta = 90 deg over the run
    J = np.diag([CRAZYFLIE.ixx_kg_m2, CRAZYFLIE.iyy_kg_m2, CRAZYFLIE.izz_kg_m2])

    def L_inertial(st):
        phi, th, psi = st[6:9]
        cph, sph, cth, sth, cps, sps = (math.cos(phi), math.sin(phi), math.cos(th),
                                        math.sin(th), math.cos(psi), math.sin(psi))
        R_ob = np.array([[cth * cps, cth * sps, -sth],
                         [sph * sth * cps - cph * sps, sph * sth * sps + cph * cps, sph * cth],
                         [cph * sth * cps + sph * sps, cph * sth * sps - sph * cps, cph * cth]])
        return R_ob.T @ (J @ st[9:12])

    L0 = L_inertial(s)
    E0 = s[9:12] @ J @ s[9:12]
    s1 = integrate(s, np.zeros(4), 1.0, dt=5e-4)
    assert not np.allclose(s1[9:12], s[9:12])  # it did precess
    assert np.allclose(L_inertial(s1), L0, rtol=0, atol=1e-9 * np.linalg.norm(L0) + 1e-14)
    assert s1[9:12] @ J @ s1[9:12] == pytest.approx(E0, rel=1e-8)


@pytest.mark.parametrize("motor, signs", [
    (0, (-1, -1, -1)),  # M1 front-right: roll -, pitch -, yaw - (Eq. 2.9)
    (1, (-1, +1, +1)),  # M2 back-right
    (2, (+1, +1, -1)),  # M3 back-left
    (3, (+1, -1, +1)),  # M4 front-left
])
def test_each_motor_moment_signs(motor, signs):
    s = hover_state()
    s[12 + motor] += 1000.0
    d = deriv(s, s[12:])
    assert tuple(np.sign(d[9:12]).astype(int)) == signs


def test_thrust_direction_follows_eq_2_2():
    # psi = 0: thrust along [cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta)]
    phi, theta = 0.3, -0.2
    s = hover_state()
    s[6], s[7] = phi, theta
    d = deriv(s, s[12:])
    a_thrust = d[3:6] + np.array([0, 0, CRAZYFLIE.gravity_m_s2])
    expected = np.array([math.cos(phi) * math.sin(theta), -math.sin(phi),
                         math.cos(phi) * math.cos(theta)])
    assert np.allclose(a_thrust / np.linalg.norm(a_thrust), expected, atol=1e-12)


def test_motor_lag_first_order_eq_2_12():
    s = hover_state()
    s[12:] = 20000.0
    tau = 1.0 / CRAZYFLIE.motor_pole_rad_s
    s = integrate(s, np.full(4, 40000.0), tau, dt=tau / 1000)
    assert np.allclose(s[12:], 20000.0 + 20000.0 * (1 - math.exp(-1)), rtol=1e-9)


def test_motor_map_eq_2_11_and_stopped_motor():
    assert dyn.motor_rpm(45000.0, P) == pytest.approx(0.2685 * 45000 + 4070.3)
    assert dyn.motor_rpm(0.0, P) == 0.0


def test_ground_contact_crash_and_landing():
    s = np.zeros(16)
    s[2] = -0.001
    s[5] = -3.0
    assert dyn.ground_contact(s, P) is True
    assert s[2] == 0.0 and s[5] == 0.0
    s = np.zeros(16)
    s[2] = -1e-4
    s[5] = -0.2
    assert dyn.ground_contact(s, P) is False
    assert s[2] == 0.0
    s = np.zeros(16)
    s[2] = 0.5
    assert dyn.ground_contact(s, P) is False and s[2] == 0.5
