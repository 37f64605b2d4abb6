"""Sine and cosine of one angle together, for the compiled model rollouts.

The reduced model that ``cem`` plans on and the wall shield predicts with
(:mod:`agiletrack.control.attitude_model`) takes the sine and cosine of the roll and
pitch at every predicted step.  Four libm calls there kept the compiler from running
the rollouts side by side in vector lanes (a call cannot go into a lane); alone, one
rollout at a time, replacing them took a solve from 0.52 to 0.46 ms, and in lanes to
0.215 ms (docs/performance.md).  :func:`sin_cos` gives both from one argument reduction
and two polynomials in the same square.

Decision (docs/performance.md#trigonometry): one Cody-Waite reduction by ``pi/2``
(``x = k pi/2 + r``, ``|r| <= pi/4``, ``pi/2`` split so that ``k`` times its first part
is exact for ``|k| < 2^20``), Taylor polynomials in ``r`` (the sine's to ``r^17``, the
cosine's to ``r^18``: their first omitted terms are below 1e-16 of the result), and the
quadrant chosen by selects, not branches, so that a loop over many angles vectorises.
Measured against libm (tests/core/test_trig.py): at most 1 unit in the last place
apart for ``|x| <= 10^4``, and within 1.2e-16 of it up to ``LIMIT_RAD`` (8e5 rad);
NaN beyond that and for a non-finite ``x``.  ``sin(-0.0)`` is ``+0.0``.  The polynomials are
plain multiply-adds in a fixed order (numba contracts none into FMAs): the same bits
on every machine and in a vector lane as alone, where libm's result may depend on
the CPU features its dispatch finds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)

# the coefficients are 1/n! with the series' signs (computed, not typed in)
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = (
    (-1.0) ** (i + 1) / math.factorial(2 * i + 3) for i in range(8))
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16, _C18 = (
    (-1.0) ** (i + 1) / math.factorial(2 * i + 2) for i in range(9))


def _leading_bits(v: float, bits: int) -> float:
    """``v`` truncated to its ``bits`` leading significant bits."""
    m, e = math.frexp(v)
    return math.ldexp(math.floor(m * 2.0 ** bits), e - bits)


PI_2_HI = _leading_bits(math.pi / 2, 33)  # k * PI_2_HI exact for |k| < 2^20
# the rest of pi/2: exact difference to math.pi / 2, plus math.pi's own rounding error,
# which is sin(math.pi) (to 1e-32), halved
PI_2_LO = (math.pi / 2 - PI_2_HI) + math.sin(math.pi) / 2
TWO_OVER_PI = 2 / math.pi
LIMIT_RAD = 2.0 ** 18 * math.pi  # |x| beyond (|k| >= 2^19): NaN, not a wrong value


@njit(cache=True, inline="always")
def _kernel(r):
    """(sin r, cos r) for ``|r| <= pi/4`` (plus a few ulp): the Taylor series."""
    z = r * r
    ps = _S15 + z * _S17
    ps = _S13 + z * ps
    ps = _S11 + z * ps
    ps = _S9 + z * ps
    ps = _S7 + z * ps
    ps = _S5 + z * ps
    ps = _S3 + z * ps
    pc = _C16 + z * _C18
    pc = _C14 + z * pc
    pc = _C12 + z * pc
    pc = _C10 + z * pc
    pc = _C8 + z * pc
    pc = _C6 + z * pc
    pc = _C4 + z * pc
    pc = _C2 + z * pc
    return r + r * (z * ps), 1.0 + z * pc


@njit(cache=True, inline="always")
def sin_cos(x):
    """``(sin x, cos x)`` of one angle [rad] (module doc: within 1 ulp of libm for
    ``|x| <= 10^4``)."""
    k = np.floor(x * TWO_OVER_PI + 0.5)  # the nearest multiple of pi/2 (a float)
    s, c = _kernel((x - k * PI_2_HI) - k * PI_2_LO)
    q = k - 4.0 * np.floor(0.25 * k)  # the quadrant, 0..3 (NaN stays NaN)
    odd = (q == 1.0) | (q == 3.0)
    sin_x = c if odd else s
    cos_x = s if odd else c
    sin_x = -sin_x if q >= 2.0 else sin_x
    cos_x = -cos_x if (q == 1.0) | (q == 2.0) else cos_x
    if not abs(x) <= LIMIT_RAD:  # (a select: compiled without a branch)
        sin_x = math.nan
        cos_x = math.nan
    return sin_x, cos_x
