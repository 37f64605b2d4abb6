"""Counter-based random numbers (core.rng): the ziggurat's distribution, blocks, and
Box-Muller kept for cem."""

import math

import numpy as np
from numba import njit
from scipy import stats

from agiletrack.core.rng import (
    block_key,
    box_muller_at,
    normal_at,
    normal_in_block,
    splitmix64,
    stream_key,
    uniform_at,
)


@njit(cache=False)
def _normals(key, n, out):
    for i in range(n):
        out[i] = normal_at(key, i)


@njit(cache=False)
def _block(key, counters, m, out):
    for i in range(counters.shape[0]):
        bk = block_key(key, counters[i])
        for j in range(m):
            out[i, j] = normal_in_block(bk, j)


def test_ziggurat_normals_have_the_normal_distribution():
    z = np.empty(2_000_000)
    _normals(stream_key(np.uint64(20261217), 3), z.size, z)
    assert abs(z.mean()) < 0.003 and abs(z.std() - 1.0) < 0.003
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # the tails (the base layer's tail beyond R = 3.44 and the wedges) have their mass
    for x in (2.0, 3.0, 3.5, 4.0):
        expected = 2 * stats.norm.sf(x)
        got = np.mean(np.abs(z) > x)
        assert abs(got - expected) < 5 * math.sqrt(expected / z.size), x


def test_a_block_is_a_pure_function_of_key_counter_and_index():
    key = stream_key(np.uint64(7), 1)
    counters = np.arange(50_000, dtype=np.int64)
    a = np.empty((counters.size, 12))
    _block(key, counters, 12, a)
    b = np.empty((3, 12))
    _block(key, counters[[49_999, 3, 17]], 12, b)
    assert np.array_equal(b, a[[49_999, 3, 17]])
    # independent members and counters: correlations at noise level, unit variance
    c = np.corrcoef(a.T)
    assert np.max(np.abs(c - np.eye(12))) < 0.03
    assert np.allclose(a.std(axis=0), 1.0, atol=0.02)
    assert abs(np.corrcoef(a[1:, 0], a[:-1, 0])[0, 1]) < 0.03


def _splitmix_py(x):
    m = (1 << 64) - 1
    x = (x + 0x9E3779B97F4A7C15) & m
    z = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & m
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
    return z ^ (z >> 31)


def test_box_muller_and_uniforms_are_the_documented_formulas():
    # cem's sampling stays on Box-Muller's numbers, bit for bit
    key = 0x1234_5678_9ABC_DEF0
    for idx in (0, 1, 977, 123_456):
        h1 = _splitmix_py(key ^ _splitmix_py(2 * idx))
        h2 = _splitmix_py(key ^ _splitmix_py(2 * idx + 1))
        u1 = ((h1 >> 11) + 1) * (1.0 / 9007199254740993.0)
        u2 = (h2 >> 11) * (1.0 / 9007199254740992.0)
        want = math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)
        assert box_muller_at(np.uint64(key), idx) == want
        h = _splitmix_py(key ^ _splitmix_py(idx))
        assert uniform_at(np.uint64(key), idx) == (h >> 11) * 2.0 ** -53
    assert int(splitmix64(np.uint64(5))) == _splitmix_py(5)
