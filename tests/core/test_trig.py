"""The sine-cosine kernel of the model rollouts (agiletrack.core.trig)."""

import math

import numpy as np
from numba import njit

from agiletrack.core.trig import LIMIT_RAD, sin_cos


@njit(cache=False)
def _loop(xs, s, c):  # a plain loop over many angles: compiled into vector lanes
    for i in range(xs.size):
        s[i], c[i] = sin_cos(xs[i])


def _ulps(a, b):
    return np.abs(a - b) / np.spacing(np.abs(b))


def test_within_one_ulp_of_libm():
    rng = np.random.default_rng(0)
    xs = np.concatenate([rng.uniform(-math.pi, math.pi, 400_000), rng.uniform(-1e4, 1e4, 200_000),
                         rng.uniform(-1e-3, 1e-3, 50_000), np.linspace(-2.5, 2.5, 50_001)])
    s, c = np.empty_like(xs), np.empty_like(xs)
    _loop(xs, s, c)
    assert _ulps(s, np.sin(xs)).max() <= 1.0
    assert _ulps(c, np.cos(xs)).max() <= 1.0
    big = rng.uniform(-LIMIT_RAD, LIMIT_RAD, 100_000)
    sb, cb = np.empty_like(big), np.empty_like(big)
    _loop(big, sb, cb)
    assert np.abs(sb - np.sin(big)).max() <= 2.5e-16 and np.abs(cb - np.cos(big)).max() <= 2.5e-16


def test_lanes_equal_one_angle_alone_and_special_values():
    """In vector lanes each angle gets the bits it gets alone (the scalar call from
    Python); NaN out for non-finite angles and beyond LIMIT_RAD."""
    rng = np.random.default_rng(1)
    xs = rng.uniform(-4.0, 4.0, 1001)
    s, c = np.empty_like(xs), np.empty_like(xs)
    _loop(xs, s, c)
    for i in range(0, xs.size, 97):
        assert sin_cos(xs[i]) == (s[i], c[i])
    special = np.array([np.nan, np.inf, -np.inf, 2 * LIMIT_RAD, 0.0, math.pi / 2, -math.pi])
    s, c = np.empty_like(special), np.empty_like(special)
    _loop(special, s, c)
    assert np.all(np.isnan(s[:4])) and np.all(np.isnan(c[:4]))
    assert s[4] == 0.0 and c[4] == 1.0
    assert s[5] == 1.0 and abs(c[5]) < 1e-16 and c[6] == -1.0
