"""Counter-based random numbers: a value is a pure function of ``(key, counter)``.

A per-vehicle key and a counter that is the vehicle's own (its control step since
reset, a channel) give every vehicle of a batch the numbers it would get alone, in
any batch, in any order: what "vehicle k of a randomised batch equals the same
vehicle alone, bit for bit" needs, without one ``numpy.random.Generator`` per
vehicle and per step.  The mixer is splitmix64 (Steele, Lea, Flood, *Fast
splittable pseudorandom number generators*, OOPSLA 2014); normals by the
ziggurat (:func:`normal_at`).

Decision: the ziggurat rather than Box-Muller.  Box-Muller needs a logarithm, a
square root, a sine and a cosine per pair (about 40 ns a number here); the
ziggurat, one hash, a table look-up and a multiplication for 98.8 % of the draws,
and it is exact (no approximation of the distribution): about 8 ns a number in a
block (:func:`normal_in_block`), part of what brought the plant model at batch 4096
from 1.5x to about 1.2x the nominal time (docs/performance.md).  The cross-entropy
tracker keeps Box-Muller (:func:`box_muller_at`): its tuned figures are on those
numbers.

Keys come from a seed through :func:`vehicle_keys` (numpy's ``SeedSequence`` for the
seed, then the mixer per vehicle id), so a seed means the same numbers everywhere.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf

_GOLDEN = 0x9E3779B97F4A7C15
_UNIT_53 = 1.0 / 9007199254740992.0  # 2^-53
_UNIT_53_OPEN = 1.0 / 9007199254740993.0  # (0, 1]: a log's argument


@njit(cache=True, inline="always")
def splitmix64(x):
    """splitmix64's output function of the state ``x`` (uint64)."""
    x = (x + np.uint64(_GOLDEN))
    z = x
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@leaf
def uniform_at(key, idx):
    """Uniform on [0, 1) from the counter ``(key, idx)``."""
    key = np.uint64(key)  # a key is unsigned: signed arithmetic would change the numbers
    h = splitmix64(key ^ splitmix64(np.uint64(idx)))
    return np.int64(h >> np.uint64(11)) * _UNIT_53


# The ziggurat of Marsaglia and Tsang ("The ziggurat method for generating random
# variables", J. Stat. Softw. 5(8), 2000) in Doornik's form for doubles ("An improved
# ziggurat method to generate normal random samples", 2005): 128 layers of equal area
# _ZIG_V under the density's right half, the base layer ending at _ZIG_R and holding
# the tail.  _ZIG_X[i] is layer i's outer edge (layer 0's: its area over f(R)),
# _ZIG_RATIO[i] the share of layer i inside the layer above, where a draw is accepted
# at once (98.8 % of draws).
_ZIG_LAYERS = 128
_ZIG_R = 3.442619855899
_ZIG_V = 9.91256303526217e-3


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros(_ZIG_LAYERS + 1)
    f = math.exp(-0.5 * _ZIG_R * _ZIG_R)
    x[0] = _ZIG_V / f
    x[1] = _ZIG_R
    for i in range(2, _ZIG_LAYERS):
        x[i] = math.sqrt(-2.0 * math.log(_ZIG_V / x[i - 1] + f))
        f = math.exp(-0.5 * x[i] * x[i])
    return x, x[1:] / x[:-1]


_ZIG_X, _ZIG_RATIO = _ziggurat_tables()
_ZIG_MASK = _ZIG_LAYERS - 1


@njit(cache=True, inline="always")
def _unit(h):
    """A uniform on [0, 1) from the top 53 bits of ``h`` (through a signed integer:
    the same value, a cheaper conversion than an unsigned one's)."""
    return np.int64(h >> np.uint64(11)) * _UNIT_53


@leaf
def normal_at(key, idx):
    """Standard normal from the counter ``(key, idx)``: :func:`ziggurat` of its hash."""
    key = np.uint64(key)  # a key is unsigned: signed arithmetic would change the numbers
    return ziggurat(splitmix64(key ^ splitmix64(np.uint64(idx))))


@njit(cache=True, inline="always")
def block_key(key, counter):
    """The key of a block of numbers drawn together at ``counter`` (a vehicle's
    step): :func:`normal_in_block` gives its members for one hash each."""
    key = np.uint64(key)  # a key is unsigned: signed arithmetic would change the numbers
    return splitmix64(key ^ splitmix64(np.uint64(counter)))


@njit(cache=True, inline="always")
def normal_in_block(bkey, j):
    """Standard normal number ``j`` of the block :func:`block_key` ``bkey``:
    splitmix64's own sequence from the block's key, then :func:`ziggurat`."""
    return ziggurat(splitmix64(bkey + np.uint64(j) * np.uint64(_GOLDEN)))


@njit(cache=True, inline="always")
def ziggurat(h):
    """The standard normal of the 64-bit hash ``h`` by the ziggurat (module doc); a
    rejected try (1.2 %) goes on along ``h``'s splitmix64 chain
    (:func:`_ziggurat_rejected`), so the number is a pure function of ``h``."""
    layer = int(h & np.uint64(_ZIG_MASK))  # the low bits: independent of _unit's
    u = 2.0 * _unit(h) - 1.0
    if abs(u) < _ZIG_RATIO[layer]:
        return u * _ZIG_X[layer]
    return _ziggurat_rejected(h, layer, u)


@leaf
def _ziggurat_rejected(h, layer, u):
    """:func:`ziggurat` past a rejected first try: the tail or the wedge, then new
    tries along the chain."""
    while True:
        h = splitmix64(h)
        if layer == 0:  # the tail beyond R (Marsaglia 1964)
            while True:
                e = -math.log(1.0 - _unit(h)) / _ZIG_R
                h = splitmix64(h)
                y = -math.log(1.0 - _unit(h))
                h = splitmix64(h)
                if 2.0 * y >= e * e:
                    return -(_ZIG_R + e) if u < 0.0 else _ZIG_R + e
        x = u * _ZIG_X[layer]  # the wedge: accept under the density itself
        f_out = math.exp(-0.5 * (_ZIG_X[layer] ** 2 - x * x))
        f_in = math.exp(-0.5 * (_ZIG_X[layer + 1] ** 2 - x * x))
        if f_in + _unit(h) * (f_out - f_in) < 1.0:
            return x
        h = splitmix64(h)
        layer = int(h & np.uint64(_ZIG_MASK))
        u = 2.0 * _unit(h) - 1.0
        if abs(u) < _ZIG_RATIO[layer]:
            return u * _ZIG_X[layer]


@leaf
def box_muller_at(key, idx):
    """Standard normal from the counter ``(key, idx)`` by Box-Muller (the cosine of
    the pair): the cross-entropy tracker's sampling, kept as it was tuned."""
    key = np.uint64(key)  # a key is unsigned: signed arithmetic would change the numbers
    h1 = splitmix64(key ^ splitmix64(np.uint64(2 * idx)))
    h2 = splitmix64(key ^ splitmix64(np.uint64(2 * idx + 1)))
    u1 = ((h1 >> np.uint64(11)) + np.uint64(1)) * _UNIT_53_OPEN
    u2 = (h2 >> np.uint64(11)) * _UNIT_53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@leaf
def stream_key(key, stream):
    """The key of one of a vehicle's streams."""
    key = np.uint64(key)  # a key is unsigned: signed arithmetic would change the numbers
    return key ^ splitmix64(np.uint64(stream))


@leaf
def _fill(keys, stream, counter, normal, out):
    n, m = out.shape
    for i in range(n):
        k = stream_key(keys[i], stream)
        base = counter[i] * m
        for j in range(m):
            out[i, j] = normal_at(k, base + j) if normal else uniform_at(k, base + j)


def normals(keys: np.ndarray, stream: int, counter: np.ndarray, m: int) -> np.ndarray:
    """``(N, m)`` standard normals: vehicle ``i``'s ``m`` numbers of ``stream`` at
    its own ``counter[i]`` (``(N,)`` int64)."""
    out = np.empty((keys.shape[0], m))
    _fill(keys, np.int64(stream), np.asarray(counter, dtype=np.int64), True, out)
    return out


def uniforms(keys: np.ndarray, stream: int, counter: np.ndarray, m: int) -> np.ndarray:
    """``(N, m)`` uniforms on [0, 1), as :func:`normals`."""
    out = np.empty((keys.shape[0], m))
    _fill(keys, np.int64(stream), np.asarray(counter, dtype=np.int64), False, out)
    return out


@leaf
def _keys(root, ids, out):
    for i in range(ids.shape[0]):
        out[i] = splitmix64(root ^ splitmix64(np.uint64(ids[i])))


def seed_root(seed) -> np.uint64:
    """The 64-bit root of a seed (an int, a ``SeedSequence`` or ``None`` for fresh
    entropy), through numpy's ``SeedSequence``."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return ss.generate_state(1, np.uint64)[0]


def vehicle_keys(seed, vehicle_ids, salt: int = 0) -> np.ndarray:
    """``(N,)`` uint64 keys of the vehicles ``vehicle_ids`` under ``seed``;
    ``salt`` separates independent uses of one seed."""
    ids = np.asarray(vehicle_ids, dtype=np.int64).reshape(-1)
    out = np.empty(ids.shape[0], dtype=np.uint64)
    root = np.uint64(seed_root(seed) ^ np.uint64(salt))
    _keys(root, ids, out)
    return out
