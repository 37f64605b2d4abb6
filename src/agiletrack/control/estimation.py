"""A tracker's own estimate of position and velocity: a constant-gain Kalman filter.

A motion-capture link gives positions to a fraction of a millimetre, but the
velocity ``fly`` hands a tracker is their difference over one 10 ms period: half a
millimetre of position noise becomes about 13 cm/s of velocity noise (the weights of
:func:`~agiletrack.core.plant_runtime.backward_difference_weights` are 1.5, 2 and
0.5 over the period).  Fed to a feedback law with a velocity gain of a few
1/s, that is a degree or more of tilt noise, and it was what sent ``lqr`` and
``lqi`` out of the box under the realistic domain (docs/robustness.md).

Each axis has the state ``[p, v, d]`` driven by the acceleration the tracker expects
(its last commanded thrust along the observed thrust axis, gravity included:
:func:`~agiletrack.control.flatness.acceleration_estimate`) plus ``d``, an unknown
acceleration that drifts slowly (a push, wind, a thrust or centre-of-mass error), over
one control period; it measures ``p`` and ``v``.  The gain is the steady-state gain
of the discrete Kalman filter for the noise figures of :class:`StateFilterConfig`
(``scipy.linalg.solve_discrete_are``).  The prediction carries the motion, so the
filter smooths noise without the lag a plain low-pass would add; the model's error
enters as white acceleration noise, and a constant one is taken up by ``d``, so it
leaves no bias in the estimate (without ``d``, a 0.7 m/s^2 push biased the
estimated position by 1 cm).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from agiletrack.core.errors import ConfigError
from agiletrack.core.state import POS, VEL


@dataclass(frozen=True, kw_only=True)
class StateFilterConfig:
    """Noise figures the filter is designed for (not the plant's: a tracker does
    not know its plant).

    ==================  =====  ======================================================
    position_noise_m    m      std of a measured position (mocap: 0.1-0.5 mm)
    velocity_noise_m_s  m/s    std of a measured velocity (differenced mocap: 5-15
                               cm/s; an onboard estimator's: about 1 cm/s)
    accel_noise_m_s2    m/s^2  std of the acceleration model's error over a period
                               (drag, motor lag, wind, the attitude loop's lag)
    disturbance_drift_m_s2_per_s  m/s^2/s  how fast the unknown acceleration ``d``
                               drifts (std of its change over one second)
    ==================  =====  ======================================================

    Defaults: the worst position noise of the realistic domain, the velocity noise
    of half its differenced value, and an acceleration error of 2 m/s^2; a sweep
    on ``lqi`` (500-run suite under the realistic domain and nominal, docs/robustness.md;
    the filter then without ``d``) of the velocity noise {0.05, 0.1} m/s and the
    acceleration error {1, 2, 4} m/s^2 moved the realistic RMS by 5 % at most and the
    nominal one by under 1 %.  Adding ``d`` (drift 1 m/s^2 per second) took lqi's
    realistic 3-D RMS from 4.09 to 3.99 cm and its nominal x RMS from 2.04 to 2.00 cm.
    """

    position_noise_m: float = 0.0005
    velocity_noise_m_s: float = 0.05
    accel_noise_m_s2: float = 2.0
    disturbance_drift_m_s2_per_s: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ConfigError(f"StateFilterConfig.{f.name}: must be a finite number > 0, "
                                  f"got {v!r}")


def filter_model(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F, B)`` of one axis over one period: ``x+ = F x + B a`` for ``x = [p, v, d]``."""
    h = dt_s
    f = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    b = np.array([0.5 * h * h, h, 0.0])
    return f, b


def filter_gain(config: StateFilterConfig, dt_s: float) -> np.ndarray:
    """The ``(3, 2)`` steady-state Kalman gain of one axis (module doc): the update
    adds ``K @ [p_meas - p_pred, v_meas - v_pred]`` to the prediction."""
    from scipy.linalg import solve_discrete_are
    f, b = filter_model(dt_s)
    h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    q = config.accel_noise_m_s2 ** 2 * np.outer(b, b)
    q[2, 2] += config.disturbance_drift_m_s2_per_s ** 2 * dt_s
    r = np.diag([config.position_noise_m ** 2, config.velocity_noise_m_s ** 2])
    p = solve_discrete_are(f.T, h.T, q, r)  # the prediction's covariance
    return p @ h.T @ np.linalg.inv(h @ p @ h.T + r)


class StateFilter:
    """The filter of ``N`` vehicles (module doc)."""

    def __init__(self, config: StateFilterConfig, dt_s: float, n: int):
        self.config = config
        self.dt_s = float(dt_s)
        self.gain = filter_gain(config, self.dt_s)
        self.f, self.b = filter_model(self.dt_s)
        self.x = np.zeros((n, 3, 3))  # per vehicle and axis: [p, v, d]
        self.started = False

    def update(self, state: np.ndarray, accel_m_s2: np.ndarray) -> np.ndarray:
        """The observed ``state (N, 12)`` with its position and velocity replaced by
        the estimate after this measurement; ``accel_m_s2 (N, 3)``: the acceleration
        over the period just ended.  The first call takes the measurement as it is."""
        meas = np.stack([state[:, POS], state[:, VEL]], axis=2)  # (N, 3 axes, 2)
        if not self.started:
            self.x[:, :, 0:2] = meas
            self.x[:, :, 2] = 0.0
            self.started = True
        else:
            pred = self.x @ self.f.T + np.asarray(accel_m_s2)[:, :, None] * self.b
            self.x = pred + (meas - pred[:, :, 0:2]) @ self.gain.T
        out = np.array(state, dtype=float)
        out[:, POS] = self.x[:, :, 0]
        out[:, VEL] = self.x[:, :, 1]
        return out

    @property
    def disturbance_m_s2(self) -> np.ndarray:
        """``(N, 3)`` the estimated unknown acceleration ``d``."""
        return self.x[:, :, 2]

