"""Derived figures of docs/spec.md §1, computed from the parameters."""

import dataclasses

import numpy as np
import pytest

from agiletrack.core.params import ALTITUDE, CRAZYFLIE, CrazyflieParams, describe


def test_hover_rpm_and_pwm():
    assert CRAZYFLIE.hover_rpm == pytest.approx(16249, abs=1)
    assert CRAZYFLIE.hover_pwm == pytest.approx(45358, abs=1)
    # four motors at hover RPM carry the weight
    assert 4 * CRAZYFLIE.thrust_coef_n_rpm2 * CRAZYFLIE.hover_rpm ** 2 == pytest.approx(
        CRAZYFLIE.mass_kg * CRAZYFLIE.gravity_m_s2, rel=1e-12)


def test_speed_limits():
    assert CRAZYFLIE.max_forward_speed_m_s == pytest.approx(7.36, abs=0.005)
    # Eq. 2.28a with Table 2.2 gives 4.19 m/s, not the printed 2.96 m/s
    assert CRAZYFLIE.max_climb_rate_m_s == pytest.approx(4.19, abs=0.005)


def test_acceleration_limit_fig_2_5():
    assert CRAZYFLIE.a_max_m_s2(0.0) == pytest.approx(7.11, abs=0.005)
    assert CRAZYFLIE.a_max_m_s2(0.7) == pytest.approx(7.05, abs=0.005)
    # zero at the max forward speed, decreasing in between, vectorised
    v = np.linspace(0, CRAZYFLIE.max_forward_speed_m_s, 50)
    a = CRAZYFLIE.a_max_m_s2(v)
    assert a.shape == (50,) and abs(a[-1]) < 1e-9 and np.all(np.diff(a) < 0)


def test_derived_figures_follow_the_parameters():
    heavy = dataclasses.replace(CRAZYFLIE, mass_kg=1.1 * CRAZYFLIE.mass_kg)
    assert heavy.hover_rpm == pytest.approx(CRAZYFLIE.hover_rpm * np.sqrt(1.1))
    assert heavy.a_max_m_s2(0.0) < CRAZYFLIE.a_max_m_s2(0.0)


def test_every_field_has_unit_and_source():
    for obj in (CRAZYFLIE, ALTITUDE):
        for name, _, unit, source in describe(obj):
            assert unit and source, name


def test_invalid_parameters_are_refused():
    with pytest.raises(ValueError, match="mass_kg"):
        CrazyflieParams(mass_kg=-1.0)
    with pytest.raises(ValueError, match="max_thrust_n"):
        CrazyflieParams(max_thrust_n=0.1)
    with pytest.raises(TypeError):
        CrazyflieParams(0.03)  # keyword-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        CRAZYFLIE.mass_kg = 1.0
