"""``lqr``: differential-flatness LQR tracker (thesis §3.1).

Change of variables (Eq. 3.3-3.5) makes the translational dynamics a triple of
double integrators plus a yaw integrator (Eq. 3.6): state
``X = [x y z vx vy vz psi]`` (Eq. 3.13), input ``u = [u_p (3), u_psi]`` in units of
acceleration.  The reference ``X^r`` and feed-forward ``u^r = [a_r + g e_z, psi_dot_r]``
(Eq. 3.12-3.14) come from the B-spline; the feedback ``u~ = -K X~`` (Eq. 3.15) has
``K`` from the continuous algebraic Riccati equation with Bryson's-rule weights
(Eq. 3.16); the command ``u = u^r + u~`` is mapped back to ``[T, phi, theta, r]`` by
Eq. 3.7, 3.9-3.11 and sent as the radio setpoint.

Two presets (:data:`LQR_THESIS`, :data:`LQR_TUNED`; LQI adds :data:`LQI_TUNED`):

- ``thesis``: Bryson's rule as literally as the thesis allows.  It names no maxima,
  so the errors get unit maxima (1 m, 1 m/s, 1 m s for LQI's integrals; 10 deg of
  yaw) and the inputs the vehicle's acceleration limit ``a_max(0)`` = 7.11 m/s^2
  (90 deg/s of yaw rate); no compensation of the inner loop (the Eq. 3.3
  assumption that the attitude is reached at once).
- ``tuned`` (the default ``lqr``): maxima chosen by a sweep on validation seeds
  (not the 500-run suite), and a lead on the feed-forward that inverts the
  firmware attitude loop's lag: ``u^r = a_r + tau_1 j_r + tau_2 s_r + g e_z`` with
  the reference jerk ``j_r`` and snap ``s_r``.  The lag is what separates the
  thesis's 20-35 cm classical results from its model-based ones (docs/spec.md §4).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from agiletrack.control.base import Controller, Reference, yaw_rate_feedforward
from agiletrack.control.estimation import StateFilter, StateFilterConfig
from agiletrack.control.flatness import (
    acceleration_estimate,
    bryson,
    clip_tilt,
    f_p_inverse,
    lqr_gain,
    predict_state,
    preset_lead,
    reference_ahead,
    yaw_rate_command,
)
from agiletrack.control.shield import WallShieldConfig, check_shield_field, tracker_shield
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.rowmath import rows_times
from agiletrack.core.setpoints import from_thrust_attitude, max_collective_thrust_n
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import POS, PSI, VEL
from agiletrack.core.units import wrap_angle


@dataclass(frozen=True, kw_only=True)
class LQRConfig:
    """Bryson's-rule maxima and the inner-loop compensation.

    ==========================  =======  ==========================================
    max_pos_error_m             m        largest acceptable position error (x, y, z)
    max_vel_error_m_s           m/s      largest acceptable velocity error
    max_yaw_error_rad           rad      largest acceptable yaw error
    max_int_error_m_s           m s      largest acceptable integral of position
                                         error (LQI only)
    max_int_error_z_m_s         m s      the same for z alone (LQI only; ``None``:
                                         ``max_int_error_m_s``)
    max_accel_m_s2              m/s^2    largest acceptable feedback acceleration
    max_yaw_rate_rad_s          rad/s    largest acceptable feedback yaw rate
    integral_limit_m_s          m s      anti-windup clamp on each integral (LQI)
    integral_zone_m             m        an axis integrates only while its position
                                         error is inside this band (LQI)
    ki_z_1_s3                   1/s^3    LQR only: an integral on the z error alone
                                         added to the vertical command (thrust and
                                         mass errors; 0 disables)
    lead_s                      s        feed-forward lead on the jerk (tau_1)
    lead2_s2                    s^2      feed-forward lead on the snap (tau_2)
    tilt_limit_deg              deg      commanded tilt is clipped here
    compensate_latency          -        carry the observed state and the reference
                                         forward by ``SimConfig.expected_latency_s``
                                         (the setpoint acts that much later)
    state_filter                -        a :class:`~agiletrack.control.estimation.
                                         StateFilterConfig`: position and velocity
                                         estimated, not taken as measured (``None``:
                                         as measured)
    wall_shield                 -        a :class:`~agiletrack.control.shield.
                                         WallShieldConfig`: the roll and pitch
                                         commands pass the wall shield, braking at
                                         the tilt limit (``None``: no shield)
    ==========================  =======  ==========================================
    """

    max_pos_error_m: float = 1.0
    max_vel_error_m_s: float = 1.0
    max_yaw_error_rad: float = math.radians(10.0)
    max_int_error_m_s: float = 1.0
    max_int_error_z_m_s: float | None = None
    max_accel_m_s2: float = CRAZYFLIE.a_max_m_s2(0.0)  # the vehicle's limit, computed
    max_yaw_rate_rad_s: float = math.radians(90.0)
    integral_limit_m_s: float = 0.5
    integral_zone_m: float = 0.1
    ki_z_1_s3: float = 0.0
    lead_s: float = 0.0
    lead2_s2: float = 0.0
    tilt_limit_deg: float = 45.0
    compensate_latency: bool = False
    state_filter: StateFilterConfig | None = None
    wall_shield: WallShieldConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.compensate_latency, bool):
            raise ConfigError(f"LQRConfig.compensate_latency: must be a bool, "
                             f"got {self.compensate_latency!r}")
        if not isinstance(self.state_filter, (StateFilterConfig, type(None))):
            raise ConfigError(f"LQRConfig.state_filter: must be a StateFilterConfig or None, "
                             f"got {self.state_filter!r}")
        check_shield_field("LQRConfig", self.wall_shield)
        for f in dataclasses.fields(self):
            if f.name in ("compensate_latency", "state_filter", "wall_shield") or (
                    f.name == "max_int_error_z_m_s" and self.max_int_error_z_m_s is None):
                continue
            v = getattr(self, f.name)
            positive = f.name.startswith("max_") or f.name in (
                "tilt_limit_deg", "integral_limit_m_s", "integral_zone_m")
            if not math.isfinite(v) or v < 0 or (positive and v == 0):
                raise ConfigError(f"LQRConfig.{f.name}: must be finite and "
                                 f"{'> 0' if positive else '>= 0'}, got {v}")
        if self.tilt_limit_deg >= 90.0:
            raise ConfigError(f"LQRConfig.tilt_limit_deg: must be < 90, got {self.tilt_limit_deg}")


# Thesis-literal: unit maxima on the errors (the thesis names none), the vehicle's
# a_max(0) = 7.11 m/s^2 on the acceleration inputs, no inner-loop compensation.
LQR_THESIS = LQRConfig()
# Tuned by sweeps on validation seeds 10000..10099 (never the 500-run suite):
# max position error {0.25..2} m, velocity {0.5..2} m/s, acceleration {2..30}
# m/s^2, lead {0..0.4} s, lead2 {0..0.04} s^2; only points whose hover start
# 0.3 m off the reference settles to 1 mm count (a 3-6 s trajectory hides a slowly
# growing instability, and stiffer gains than these have one through the slow
# attitude loop).
#
# Robustness (the plant differs from the model): a 45 deg yaw maximum (yaw gain 2 1/s
# instead of 9: the yaw loop runs through the motors' drag torque, and with motors
# twice as slow a 9 1/s loop diverges: 70 of 60-odd runs left the box); the state and
# the reference carried forward by the declared latency; and, for LQR, an integral on
# z alone (ki_z 20 1/s^3, a sweep {5, 10, 20}) that takes up a thrust or mass error
# (5 % heavier with 5 % less thrust: 6 cm z RMS without, 2.7 cm with).
# Position and velocity through the state filter (differenced mocap velocity carried
# 10 cm/s of noise into the velocity gain) and the commands through the wall shield
# (a trajectory of the suite may stop 0.3 mm from a wall): under the realistic domain
# (500-run suite, 3-D RMS) lqr went from 5.12 cm [2 out of the box] to 4.02 [0], lqi
# from 5.38 [2] to 3.99 [0]; nominal x RMS 1.91 -> 1.90 and 2.01 -> 2.00
# (docs/robustness.md).
LQR_TUNED = LQRConfig(max_accel_m_s2=12.0, lead_s=0.3, lead2_s2=0.01,
                      max_yaw_error_rad=math.radians(45.0), compensate_latency=True,
                      ki_z_1_s3=20.0, state_filter=StateFilterConfig(),
                      wall_shield=WallShieldConfig())
# LQI: the same, plus the integral maximum (sweep {0.2..5} m s; a stiffer integral
# loses stability through the slow attitude response, this one leaves a slow
# integral mode: a 0.3 m start offset is at 1.5 mm after 20 s).
# z's own integral maximum (sweep {1, 0.5, 0.25} m s) takes up thrust and mass errors
# faster (0.5 and 0.25 each left the box once on nominal); LQI's integral replaces
# LQR's z one.
LQI_TUNED = dataclasses.replace(LQR_TUNED, max_int_error_m_s=5.0, max_int_error_z_m_s=1.0,
                                ki_z_1_s3=0.0)


def flat_model(integral: bool = False):
    """``(A, B)`` of Eq. 3.6 (7 states), or Eq. 3.18 with the integral of the position
    error appended (10 states, Eq. 3.17)."""
    n = 10 if integral else 7
    A = np.zeros((n, n))
    A[0:3, 3:6] = np.eye(3)
    if integral:
        A[7:10, 0:3] = np.eye(3)
    B = np.zeros((n, 4))
    B[3:6, 0:3] = np.eye(3)
    B[6, 3] = 1.0
    return A, B


class LQRController(Controller):
    """Eq. 3.3-3.16; see the module docstring."""

    name = "lqr"
    integral = False
    presets: ClassVar[dict] = {"thesis": LQR_THESIS, "tuned": LQR_TUNED}

    def __init__(self, config: LQRConfig | str = "tuned"):
        if isinstance(config, str):
            if config not in self.presets:
                raise ConfigError(f"unknown preset {config!r}; choose from: "
                                 f"{', '.join(self.presets)}")
            config = self.presets[config]
        self.config = config
        self.A, self.B = flat_model(self.integral)
        self.Q, self.R = self.weights()
        self.K, self.P = lqr_gain(self.A, self.B, self.Q, self.R)

    def weights(self):
        c = self.config
        maxima = [c.max_pos_error_m] * 3 + [c.max_vel_error_m_s] * 3 + [c.max_yaw_error_rad]
        if self.integral:
            z = c.max_int_error_m_s if c.max_int_error_z_m_s is None else c.max_int_error_z_m_s
            maxima += [c.max_int_error_m_s] * 2 + [z]
        return bryson(maxima), bryson([c.max_accel_m_s2] * 3 + [c.max_yaw_rate_rad_s])

    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        self.params = self.model_params
        self.firmware = config.firmware
        # the lead tuned on the thesis preset, carried to the firmware flown
        self.lead_s, self.lead2_s2 = preset_lead(self.config.lead_s, self.config.lead2_s2,
                                                 self.firmware, self.params)
        self.max_thrust_n = max_collective_thrust_n(self.params, self.firmware)
        self.dt_s = config.control_dt_s
        self.n = n
        self.theta_prev = None
        self.latency_s = config.expected_latency_s if self.config.compensate_latency else 0.0
        self.thrust_prev_n = np.full(n, self.params.weight_n)
        self.integral_z_m_s = np.zeros(n)
        self.saturated = np.zeros(n, dtype=bool)
        c = self.config
        self.filter = (StateFilter(c.state_filter, self.dt_s, n)
                       if c.state_filter is not None else None)
        self.shield = tracker_shield(c.wall_shield, self.params, n, config, c.tilt_limit_deg,
                                     trajectories)
        self.observed = None  # this step's observation, as the shield reads it

    def ahead(self, state, ref: Reference):
        """The state the feedback acts on and its reference, from the observation
        ``state``: position and velocity from the state filter, then both carried
        forward over the expected latency
        (:func:`~agiletrack.control.flatness.predict_state`,
        :func:`~agiletrack.control.flatness.reference_ahead`); each step as given where
        the tracker has none.  Both use the acceleration of the last commanded thrust
        along the observed thrust axis (the filter leaves the attitude as observed).
        Notes the observation for the shield."""
        self.observed = state
        if self.filter is None and self.latency_s == 0.0:
            return state, ref
        p = self.params
        a = acceleration_estimate(state, self.thrust_prev_n / p.mass_kg, p.gravity_m_s2)
        if self.filter is not None:
            state = self.filter.update(state, a)
        if self.latency_s == 0.0:
            return state, ref
        return predict_state(state, a, self.latency_s), reference_ahead(ref, self.latency_s)

    def error_state(self, state, ref: Reference) -> np.ndarray:
        """``X~ = X - X^r`` (Eq. 3.15), ``(N, 7)``; yaw error wrapped to (-pi, pi]."""
        e = np.empty((state.shape[0], 7))
        e[:, 0:3] = state[:, POS] - ref.pos_m
        e[:, 3:6] = state[:, VEL] - ref.vel_m_s
        e[:, 6] = wrap_angle(state[:, PSI] - ref.yaw_rad)
        return e

    def feed_forward(self, ref: Reference) -> np.ndarray:
        """``u^r`` (Eq. 3.14) with the lead on jerk and snap, ``(N, 4)``; its yaw rate is
        the reference's (a yaw spline's; zero for a constant yaw)."""
        u = np.zeros((ref.pos_m.shape[0], 4))
        u[:, 0:3] = ref.acc_m_s2 + self.lead_s * ref.jerk_m_s3 + self.lead2_s2 * ref.snap_m_s4
        u[:, 2] += self.params.gravity_m_s2
        u[:, 3] = yaw_rate_feedforward(ref, u[:, 3])
        return u

    def command(self, state, u) -> np.ndarray:
        """Map ``u`` (``(N, 4)``) to the radio setpoint through Eq. 3.7, 3.9-3.11."""
        p = self.params
        u_p = u[:, 0:3].copy()
        u_p[:, 2] = np.maximum(u_p[:, 2], 0.1 * p.gravity_m_s2)  # never command a flip
        # clip the tilt at the limit, keeping the vertical component
        self.saturated = clip_tilt(u_p, self.config.tilt_limit_deg)
        thrust, phi, theta = f_p_inverse(u_p, state[:, PSI], p.mass_kg)
        if self.shield is not None:
            thrust, phi, theta = self.shield.filter_thrust_attitude(self.observed, thrust, phi,
                                                                    theta)
        self.saturated |= thrust > self.max_thrust_n
        self.thrust_prev_n = np.minimum(thrust, self.max_thrust_n)
        theta_dot = 0.0 if self.theta_prev is None else (theta - self.theta_prev) / self.dt_s
        self.theta_prev = theta
        r = yaw_rate_command(u[:, 3], phi, theta, theta_dot)
        return from_thrust_attitude(thrust, phi, theta, r, p, self.firmware)

    def __call__(self, state, ref: Reference) -> np.ndarray:
        state, ref = self.ahead(state, ref)
        e = self.error_state(state, ref)
        u = self.feed_forward(ref) - rows_times(e, self.K)  # the same bits in any batch
        c = self.config
        if c.ki_z_1_s3 > 0:
            grow = ~self.saturated & (np.abs(e[:, 2]) < c.integral_zone_m)
            self.integral_z_m_s = np.where(
                grow, np.clip(self.integral_z_m_s + e[:, 2] * self.dt_s, -c.integral_limit_m_s,
                              c.integral_limit_m_s), self.integral_z_m_s)
            u[:, 2] -= c.ki_z_1_s3 * self.integral_z_m_s
        return self.command(state, u)
