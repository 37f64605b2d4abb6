"""The yaw-frame rotation, written once: a horizontal world vector ``(x, y)`` seen in
the frame turned by the yaw ``psi`` (forward along the body's x axis projected on
the ground, left along its y axis), ``R(psi)^T`` of thesis Eq. 3.8:

``forward = cos(psi) x + sin(psi) y``, ``left = -sin(psi) x + cos(psi) y``.

:func:`to_yaw_frame` is the compiled kernel (cosine and sine given, so a loop that
rotates several vectors computes them once); :func:`yaw_frame` calls it over numpy
arrays, so both give the same bits.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf


@leaf
def to_yaw_frame(cos_psi, sin_psi, x, y):
    """``(forward, left)`` of the world vector ``(x, y)`` at yaw ``psi``."""
    return cos_psi * x + sin_psi * y, -sin_psi * x + cos_psi * y


@leaf
def _yaw_frame_all(psi, x, y, fwd, left):
    for i in range(psi.shape[0]):
        fwd[i], left[i] = to_yaw_frame(math.cos(psi[i]), math.sin(psi[i]), x[i], y[i])


def yaw_frame(psi_rad, x, y) -> tuple[np.ndarray, np.ndarray]:
    """``(forward, left)`` arrays of the world vectors ``(x, y)`` at yaw ``psi_rad``
    (broadcast together, any shape)."""
    arrays = np.broadcast_arrays(psi_rad, x, y)
    shape = arrays[0].shape
    psi, xs, ys = (np.ascontiguousarray(a, dtype=float).reshape(-1) for a in arrays)
    fwd = np.empty(psi.shape[0])
    left = np.empty(psi.shape[0])
    _yaw_frame_all(psi, xs, ys, fwd, left)
    return fwd.reshape(shape), left.reshape(shape)
