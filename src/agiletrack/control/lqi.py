"""``lqi``: differential-flatness LQI tracker (thesis §3.2).

The LQR design of :mod:`~agiletrack.control.lqr` with the integral of the
position error appended to the state (Eq. 3.17), the augmented model Eq. 3.18,
``u = u^r + u~`` (Eq. 3.19) and ``u~ = -K X~`` from the Riccati equation of
Eq. 3.20 with Bryson's-rule weights.

Anti-windup: an integral advances only while the command is not saturated
(tilt or thrust limit: conditional integration) and while that axis's position
error is inside ``integral_zone_m`` (integral separation: a large transient,
such as a start far from the reference, does not charge the slow integral
mode), and each integral is clamped to ``integral_limit_m_s``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from agiletrack.control.base import Reference
from agiletrack.control.lqr import LQI_TUNED, LQR_THESIS, LQRController
from agiletrack.core.rowmath import rows_times
from agiletrack.core.sim import SimConfig


class LQIController(LQRController):
    name = "lqi"
    integral = True
    presets: ClassVar[dict] = {"thesis": LQR_THESIS, "tuned": LQI_TUNED}

    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        super().reset(n, config, trajectories)
        self.integral_m_s = np.zeros((n, 3))
        self.saturated = np.zeros(n, dtype=bool)

    def __call__(self, state, ref: Reference) -> np.ndarray:
        state, ref = self.ahead(state, ref)
        e = self.error_state(state, ref)
        lim = self.config.integral_limit_m_s
        grow = ~self.saturated[:, None] & (np.abs(e[:, 0:3]) < self.config.integral_zone_m)
        self.integral_m_s = np.where(
            grow, np.clip(self.integral_m_s + e[:, 0:3] * self.dt_s, -lim, lim), self.integral_m_s)
        x = np.concatenate([e, self.integral_m_s], axis=1)
        u = self.feed_forward(ref) - rows_times(x, self.K)  # the same bits in any batch
        return self.command(state, u)
