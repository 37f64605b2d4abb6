"""The one-copy kernels of core.units, core.frames and core.setpoints: each numpy
function is its scalar kernel run over the batch, bit for bit."""

import math

import numpy as np
import pytest

from agiletrack.core import setpoints as spt
from agiletrack.core.frames import to_yaw_frame, yaw_frame
from agiletrack.core.params import ALTITUDE, CRAZYFLIE
from agiletrack.core.sim import Simulator
from agiletrack.core.state import PHI, THETA, VZ, Z
from agiletrack.core.units import (
    motor_rpm,
    pwm_of_rpm,
    rpm_of_pwm,
    rpm_of_thrust,
    thrust_of_rpm,
    wrap_angle,
)

P = CRAZYFLIE
CT4 = 4.0 * P.thrust_coef_n_rpm2
RNG = np.random.Generator(np.random.PCG64(2024))


def bits(a):
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def test_eq_2_11_kernels_hand_worked():
    assert rpm_of_pwm(45000.0, P.rpm_per_pwm, P.rpm_offset, P.motor_off_pwm) == pytest.approx(
        0.2685 * 45000 + 4070.3)
    assert rpm_of_pwm(0.5, P.rpm_per_pwm, P.rpm_offset, P.motor_off_pwm) == 0.0  # stopped
    assert pwm_of_rpm(0.2685 * 45000 + 4070.3, P.rpm_per_pwm, P.rpm_offset) == pytest.approx(45000)
    rpm = rpm_of_thrust(P.weight_n, CT4)
    assert rpm == pytest.approx(P.hover_rpm)
    assert thrust_of_rpm(rpm, CT4) == pytest.approx(P.weight_n)
    # the parameters' derived figures are these kernels
    assert P.hover_pwm == pwm_of_rpm(rpm_of_thrust(P.weight_n, CT4), P.rpm_per_pwm, P.rpm_offset)


def test_motor_rpm_batched_equals_the_kernel_looped():
    pwm = np.concatenate([RNG.uniform(-10.0, 66000.0, 3000), [0.0, -0.0, 1.0, 0.9999, 65535.0]])
    want = [rpm_of_pwm(x, P.rpm_per_pwm, P.rpm_offset, P.motor_off_pwm) for x in pwm]
    got = motor_rpm(pwm, P.rpm_per_pwm, P.rpm_offset, P.motor_off_pwm)
    assert np.array_equal(bits(got), bits(want))
    # the simulator's motor RPM is the same function of its actual PWM
    sim = Simulator(8)
    assert np.array_equal(bits(sim.motor_rpm),
                          bits(motor_rpm(sim.motor_pwm, P.rpm_per_pwm, P.rpm_offset,
                                         P.motor_off_pwm)))
    assert motor_rpm(np.zeros((2, 3)), 1.0, 0.0, 1.0).shape == (2, 3)


def test_thrust_and_pwm_batched_equal_the_kernels_looped():
    t = np.concatenate([RNG.uniform(-0.1, 1.0, 3000), [0.0, -0.0, P.weight_n]])
    want = [spt.base_pwm_of_thrust(x, CT4, P.rpm_per_pwm, P.rpm_offset, P.pwm_max) for x in t]
    assert np.array_equal(bits(spt.thrust_to_pwm(t)), bits(want))
    pwm = RNG.uniform(-10.0, 66000.0, 3000)
    want = [spt.thrust_of_base_pwm(x, CT4, P.rpm_per_pwm, P.rpm_offset, P.motor_off_pwm)
            for x in pwm]
    assert np.array_equal(bits(spt.pwm_to_thrust(pwm)), bits(want))
    # scalars in, numpy scalars out (as the flight loop uses them)
    assert float(spt.thrust_to_pwm(P.weight_n)) == pytest.approx(P.hover_pwm)
    assert float(spt.pwm_to_thrust(P.hover_pwm)) == pytest.approx(P.weight_n)


def test_radio_setpoint_batched_equals_the_kernel_looped():
    n = 2000
    thrust = RNG.uniform(-0.1, 0.8, n)
    phi, theta, r = (RNG.uniform(-1.5, 1.5, n) for _ in range(3))
    got = spt.from_thrust_attitude(thrust, phi, theta, r)
    want = np.empty((n, 4))
    for i in range(n):
        spt.radio_setpoint(thrust[i], phi[i], theta[i], r[i], spt.pack_thrust_map(P), want[i])
    assert np.array_equal(bits(got), bits(want))


def test_altitude_hold_batched_equals_the_kernel_looped():
    n = 500
    hold = spt.AltitudeHold(n, dt_s=0.01)
    integral = np.zeros(n)
    g = ALTITUDE
    for _ in range(30):
        state = RNG.normal(0.0, 1.0, (n, 12))
        z_ref, vz_ref = RNG.normal(1.0, 0.3, n), RNG.normal(0.0, 1.0, n)
        az_ref = RNG.normal(0.0, 3.0, n)
        got = hold.thrust_n(state, z_ref, vz_ref, az_ref)
        want = np.empty(n)
        for i in range(n):
            want[i], integral[i] = spt.altitude_thrust(
                z_ref[i] - state[i, Z], vz_ref[i] - state[i, VZ], az_ref[i], state[i, PHI],
                state[i, THETA], integral[i], 0.01, g.kp_1_s2, g.kd_1_s, g.ki_1_s3,
                g.i_limit_m_s, hold.min_cos, P.mass_kg, P.gravity_m_s2)
        assert np.array_equal(bits(got), bits(want))
        assert np.array_equal(bits(hold.integral_m_s), bits(integral))
    with pytest.raises(ValueError, match=r"AltitudeHold\.thrust_n"):
        hold.thrust_n(np.zeros((n + 1, 12)), 1.0)


def test_yaw_frame_batched_equals_the_kernel_looped():
    psi = np.concatenate([RNG.uniform(-7.0, 7.0, 3000), [0.0, -0.0, math.pi]])
    x, y = RNG.normal(0.0, 5.0, psi.size), RNG.normal(0.0, 5.0, psi.size)
    fwd, left = yaw_frame(psi, x, y)
    want = np.array([to_yaw_frame(math.cos(p), math.sin(p), a, b)
                     for p, a, b in zip(psi, x, y, strict=True)])
    assert np.array_equal(bits(fwd), bits(want[:, 0]))
    assert np.array_equal(bits(left), bits(want[:, 1]))
    # a scalar yaw broadcasts; at 90 deg world +y is forward, world +x is to the right
    fwd, left = yaw_frame(math.pi / 2, np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    assert fwd == pytest.approx([0.0, 1.0], abs=1e-15) and left == pytest.approx([-1.0, 0.0])
    assert yaw_frame(np.zeros((2, 3)), 1.0, 2.0)[0].shape == (2, 3)


def test_wrap_angle():
    a = np.array([0.0, math.pi, -math.pi, 3 * math.pi / 2, -7.0, 7.0])
    w = wrap_angle(a)
    assert np.all((w > -math.pi - 1e-12) & (w <= math.pi + 1e-12))
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert wrap_angle(np.array([3 * math.pi / 2]))[0] == pytest.approx(-math.pi / 2)
