"""Wind the simulated vehicles fly in: steady, Dryden turbulence, 1-cosine gusts.

Turbulence follows the Dryden forms of MIL-F-8785C (the model RotorPy and most
flight simulators use), for a frozen field passing the vehicle at speed ``V`` with
scale length ``L`` (time scale ``T = L / V``), one-sided in the angular frequency
``omega`` (each integrates to ``sigma^2`` over ``[0, inf)``)::

    longitudinal (x):     Phi_u(w) = sigma^2 2T/pi / (1 + (T w)^2)
    lateral (y, z):       Phi_v(w) = sigma^2 T/pi (1 + 3 (T w)^2) / (1 + (T w)^2)^2

i.e. white noise through ``1 / (1 + T s)`` and ``(1 + sqrt(3) T s) / (1 + T s)^2``.
Both are discretised exactly at the control period (matrix exponential and the
integrated noise covariance, Van Loan 1978) and scaled so that the stationary std
is ``sigma`` exactly; the process starts in its stationary distribution.  The
inertial x axis takes the longitudinal form, y and z the lateral one (decision: a
hovering vehicle has no flight direction; docs/robustness.md).

Gusts: the discrete gust's 1-cosine shape ``A/2 (1 - cos(2 pi t / d))`` over
``d`` seconds, horizontal, in a random direction, starting as a Poisson process
(one at a time).

The wind is held over a control period (its time scales are seconds).  Random
numbers are counter-based per vehicle (:mod:`agiletrack.core.rng`).
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import (
    _jit,  # noqa: F401  (kernel cache location; before any @njit)
    rng,
)
from agiletrack.core._jit import leaf, row
from agiletrack.core.rng import block_key, normal_in_block, stream_key, uniform_at
from agiletrack.core.rowmath import rows_times

_S_TURB = 21  # counter streams
_S_TURB0 = 22
_S_GUST = 23


def dryden_psd(omega_rad_s, sigma_m_s: float, length_m: float, airspeed_m_s: float,
               lateral: bool):
    """The one-sided Dryden spectrum [(m/s)^2 / (rad/s)] at ``omega_rad_s`` (module doc)."""
    t = length_m / airspeed_m_s
    x = (t * np.asarray(omega_rad_s, dtype=float)) ** 2
    if lateral:
        return sigma_m_s ** 2 * t / math.pi * (1.0 + 3.0 * x) / (1.0 + x) ** 2
    return sigma_m_s ** 2 * 2.0 * t / math.pi / (1.0 + x)


def _discretise(a: np.ndarray, b: np.ndarray, dt: float):
    """Exact discrete ``(Ad, Qd)`` of ``x' = A x + B w`` (unit white ``w``), Van Loan."""
    from scipy.linalg import expm
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = b @ b.T
    m[n:, n:] = a.T
    e = expm(m * dt)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    return ad, 0.5 * (qd + qd.T)


class DrydenFilter:
    """Unit-std Dryden turbulence for ``N`` vehicles, three axes, at period ``dt_s``."""

    def __init__(self, length_m: float, airspeed_m_s: float, dt_s: float):
        t = length_m / airspeed_m_s
        self.a1 = math.exp(-dt_s / t)  # longitudinal: exact first order
        self.b1 = math.sqrt(1.0 - self.a1 * self.a1)
        a = np.array([[0.0, 1.0], [-1.0 / t ** 2, -2.0 / t]])
        b = np.array([[0.0], [1.0 / t ** 2]])
        ad, qd = _discretise(a, b, dt_s)
        from scipy.linalg import solve_discrete_lyapunov
        sig = solve_discrete_lyapunov(ad, qd)
        c = np.array([1.0, math.sqrt(3.0) * t])
        self.ad = ad
        self.lq = np.linalg.cholesky(qd)
        self.ls = np.linalg.cholesky(sig)
        self.c = c / math.sqrt(float(c @ sig @ c))

    def start(self, keys: np.ndarray):
        """Stationary initial states: ``(N,)`` longitudinal, ``(N, 2, 2)`` lateral."""
        z = rng.normals(keys, _S_TURB0, np.zeros(keys.shape[0], dtype=np.int64), 5)
        lon = z[:, 0]
        lat = np.stack([rows_times(z[:, 1:3], self.ls), rows_times(z[:, 3:5], self.ls)], axis=1)
        return lon, lat

    def output(self, lon, lat) -> np.ndarray:
        """``(N, 3)`` unit-std turbulence of the states."""
        out = np.empty((lon.shape[0], 3))
        _output(lon, lat, self.c, out)
        return out

    def advance(self, lon, lat, keys, counter):
        """The states one period on (in place), the noise at the vehicles' ``counter``."""
        _advance(lon, lat, keys, np.asarray(counter, dtype=np.int64), self.a1, self.b1,
                 self.ad, self.lq)


@row
def dryden_output_one(i, lon, lat, c):
    """Vehicle ``i``'s unit-std turbulence (x, y, z) of its states."""
    return (lon[i], lat[i, 0, 0] * c[0] + lat[i, 0, 1] * c[1],
            lat[i, 1, 0] * c[0] + lat[i, 1, 1] * c[1])


@row
def dryden_advance_one(i, lon, lat, key, counter, a1, b1, ad, lq):
    """Vehicle ``i``'s turbulence states one period on (five normals)."""
    bk = block_key(stream_key(key, _S_TURB), counter)
    lon[i] = a1 * lon[i] + b1 * normal_in_block(bk, 0)
    for ax in range(2):
        u0 = normal_in_block(bk, 1 + 2 * ax)
        u1 = normal_in_block(bk, 2 + 2 * ax)
        x0 = lat[i, ax, 0]
        x1 = lat[i, ax, 1]
        lat[i, ax, 0] = ad[0, 0] * x0 + ad[0, 1] * x1 + lq[0, 0] * u0 + lq[0, 1] * u1
        lat[i, ax, 1] = ad[1, 0] * x0 + ad[1, 1] * x1 + lq[1, 0] * u0 + lq[1, 1] * u1


@leaf
def _output(lon, lat, c, out):
    for i in range(lon.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = dryden_output_one(i, lon, lat, c)


@leaf
def _advance(lon, lat, keys, counter, a1, b1, ad, lq):
    for i in range(lon.shape[0]):
        dryden_advance_one(i, lon, lat, keys[i], counter[i], a1, b1, ad, lq)


@leaf
def gust_fraction(t_s, duration_s):
    """The 1-cosine gust's fraction of its peak at ``t_s`` into it (0 outside)."""
    if 0.0 <= t_s <= duration_s:
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * t_s / duration_s))
    return 0.0


def gust_shape(t_s, duration_s: float):
    """:func:`gust_fraction` of an array."""
    return np.vectorize(gust_fraction, otypes=[float])(t_s, duration_s)


class Gusts:
    """Poisson-started 1-cosine horizontal gusts for ``N`` vehicles."""

    def __init__(self, n: int, rate_hz: float, duration_s: float, dt_s: float):
        self.p_start = 1.0 - math.exp(-rate_hz * dt_s)  # a start within one period
        self.duration_s = duration_s
        self.t0 = np.full(n, -np.inf)  # each vehicle's gust start (its own time)
        self.dir = np.zeros((n, 2))

    def reset(self, idx) -> None:
        self.t0[idx] = -np.inf


@row
def gust_one(i, peak, key, counter, t, t0, direction, p_start, duration):
    """Vehicle ``i``'s gust velocity (x, y) at its time ``t``, starting one where
    none blows."""
    k = stream_key(key, _S_GUST)
    if t - t0[i] > duration and uniform_at(k, 2 * counter) < p_start:
        ang = 2.0 * math.pi * uniform_at(k, 2 * counter + 1)
        t0[i] = t
        direction[i, 0] = math.cos(ang)
        direction[i, 1] = math.sin(ang)
    shape = gust_fraction(t - t0[i], duration)
    return peak * shape * direction[i, 0], peak * shape * direction[i, 1]
