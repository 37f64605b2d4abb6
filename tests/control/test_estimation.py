"""The trackers' state filter (control.estimation)."""

import dataclasses

import numpy as np
import pytest

from agiletrack.control.estimation import StateFilter, StateFilterConfig, filter_gain

DT = 0.01


def _state(pos, vel):
    s = np.zeros((pos.shape[0], 12))
    s[:, 0:3] = pos
    s[:, 3:6] = vel
    return s


def test_exact_measurements_of_the_modelled_motion_pass_unchanged():
    f = StateFilter(StateFilterConfig(), DT, 2)
    a = np.array([[0.3, -0.2, 0.1], [1.0, 0.0, -0.5]])
    p0 = np.array([[1.0, 2.0, 1.0], [0.5, 0.5, 1.5]])
    v0 = np.array([[0.1, 0.0, 0.0], [0.0, -1.0, 0.2]])
    for k in range(200):
        t = k * DT
        s = _state(p0 + v0 * t + 0.5 * a * t * t, v0 + a * t)
        out = f.update(s, a)
        assert np.allclose(out, s, atol=1e-9)
    assert np.allclose(f.disturbance_m_s2, 0.0, atol=1e-6)


def test_noise_is_reduced_and_a_constant_push_leaves_no_bias():
    rng = np.random.Generator(np.random.PCG64(11))
    n, steps = 400, 600
    push = 0.7  # m/s^2 along x, unknown to the filter
    f = StateFilter(StateFilterConfig(), DT, n)
    pos = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    est_p, est_v, raw_v = [], [], []
    for k in range(steps):
        meas = _state(pos + rng.normal(0, 0.0005, (n, 3)), vel + rng.normal(0, 0.1, (n, 3)))
        out = f.update(meas, np.zeros((n, 3)))
        if k > 300:
            est_p.append(out[:, 0:3] - pos)
            est_v.append(out[:, 3:6] - vel)
            raw_v.append(meas[:, 3:6] - vel)
        a = np.array([push, 0.0, 0.0])
        pos = pos + vel * DT + 0.5 * a * DT * DT
        vel = vel + a * DT
    ep, ev, rv = np.array(est_p), np.array(est_v), np.array(raw_v)
    assert ev.std() < 0.4 * rv.std()  # velocity noise 10 cm/s cut by more than half
    assert ep.std() < 0.0005  # no worse than the position measurement
    assert abs(ep[..., 0].mean()) < 5e-5  # the push: no bias in x (without d: about 1 cm)
    assert f.disturbance_m_s2[:, 0].mean() == pytest.approx(push, rel=0.05)


def test_the_gain_is_a_steady_state_kalman_gain():
    k = filter_gain(StateFilterConfig(), DT)
    assert k.shape == (3, 2)
    assert np.all(np.isfinite(k)) and 0 < k[0, 0] < 1 and 0 < k[1, 1] < 1


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(StateFilterConfig)])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), True])
def test_bad_noise_figures_are_refused(field, bad):
    with pytest.raises(ValueError, match=field):
        StateFilterConfig(**{field: bad})
