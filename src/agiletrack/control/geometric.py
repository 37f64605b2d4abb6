"""``geometric``: differential-flatness tracker with drag and inner-loop feed-forward.

A classical tracker a control engineer would pick today, on the same attitude
interface as the others: the desired force direction from a PD(+I) law on the
position and velocity errors plus the flat-output feed-forward (thesis ref. [2],
Faessler et al., differential flatness with drag), the thrust chosen for the
measured attitude (as Lee et al.'s SE(3) controller projects it), and the attitude
and thrust from the inverse map of Eq. 3.7-3.10:

``f = a_r + tau_1 j_r + tau_2 s_r + (k/m) v_r|v_r| + Kp e_p + Kd e_v + Ki int e_p + g e_z``

``T = m f_z / b_3z`` (vertical balance at the measured attitude; ``m f . b_3``
and Eq. 3.7's ``m |f|`` are options), ``(phi, theta)`` from ``f`` (Eq. 3.9-3.10),
yaw rate by a P law.

- ``(k/m) v_r|v_r|`` is the body-drag feed-forward (Eq. 2.5, taken per inertial axis);
- ``tau_1 j_r + tau_2 s_r`` inverts the firmware attitude loop's lag (a 10 deg step
  takes 0.24 s to reach 63 %): the attitude commanded now is the one the vehicle
  will have reached when it is needed.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np

from agiletrack.control.base import Controller, Reference, yaw_rate_feedforward
from agiletrack.control.flatness import (
    acceleration_estimate,
    clip_tilt,
    f_p,
    f_p_inverse,
    predict_state,
    preset_lead,
    reference_ahead,
)
from agiletrack.control.shield import WallShieldConfig, check_shield_field, tracker_shield
from agiletrack.core.errors import ConfigError
from agiletrack.core.setpoints import from_thrust_attitude, max_collective_thrust_n
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import PHI, POS, PSI, THETA, VEL
from agiletrack.core.units import wrap_angle


class ThrustMode(enum.Enum):
    PROJECT = "project"
    NORM = "norm"
    VERTICAL = "vertical"


DEFAULT_WALL_SHIELD = WallShieldConfig()


@dataclass(frozen=True, kw_only=True)
class GeometricConfig:
    """Gains of the geometric tracker.

    Defaults from sweeps on validation seeds 10000..10099 (not the 500-run
    suite): kp {2..28}, kd {2..25}, ki {0, 3, 5}, lead {0.25..0.35} s, lead2
    {0..0.02} s^2, each thrust mode, keeping only points whose hover start 0.3 m
    off the reference settles to 1 mm (stiffer ones, e.g. kp 14 / kd 21, track a
    3-6 s trajectory well but are unstable at hover through the slow attitude
    loop).  The vertical-balance thrust won (z error 0.2 cm against 1.3 cm
    projected); an integral (ki 2-3) did not improve tracking and slowed settling.
    Robustness: an integral on z alone (ki_z 30, sweep {3, 10, 20, 40}) takes up a
    thrust or mass error (5 % heavier with 5 % less thrust: z RMS 8.7 cm without,
    about 2.7 cm with; nominal z 0.21 -> 0.25 cm), and the state and the reference
    are carried forward by the declared latency (``compensate_latency``).

    =====================  =======  ===============================================
    kp_1_s2                1/s^2    position gain
    kd_1_s                 1/s      velocity gain
    ki_1_s3                1/s^3    integral gain (0 disables)
    ki_z_1_s3              1/s^3    integral gain on z alone, added to ``ki_1_s3``
                                    there (thrust and mass errors; 0 disables)
    integral_limit_m_s     m s      clamp on each integral
    lead_s                 s        feed-forward lead on the jerk (tau_1)
    lead2_s2               s^2      feed-forward lead on the snap (tau_2)
    drag_feedforward       1        1 to add the body-drag feed-forward, 0 not
    yaw_kp_1_s             1/s      yaw-error gain to the yaw-rate command
    tilt_limit_deg         deg      commanded tilt is clipped here
    thrust                 -        how the collective thrust is chosen:
                                    ``ThrustMode.PROJECT`` ``T = m f . b_3``,
                                    ``NORM`` ``T = m |f|`` (Eq. 3.7), ``VERTICAL``
                                    ``T = m f_z / b_3z`` (exact vertical balance
                                    at the measured attitude)
    compensate_latency     -        carry the observed state and the reference
                                    forward by ``SimConfig.expected_latency_s``
    wall_shield            -        a :class:`~agiletrack.control.shield.
                                    WallShieldConfig`: roll and pitch pass the wall
                                    shield, braking at the tilt limit (``None``: no
                                    shield)
    =====================  =======  ===============================================

    The wall shield: a trajectory of the suite may stop a fraction of a millimetre
    from a wall; under the realistic domain (500-run suite) one run left the box
    without it (docs/robustness.md).  The state filter
    (:mod:`~agiletrack.control.estimation`) that ``lqr`` and ``lqi`` use is left out:
    it won 2 % under the realistic domain (3.29 -> 3.23 cm) for 0.01 cm of nominal
    y RMS, where ``lqr`` and ``lqi`` gain 20 % and lose nothing.
    """

    kp_1_s2: float = 10.0
    kd_1_s: float = 14.0
    ki_1_s3: float = 0.0
    ki_z_1_s3: float = 30.0
    integral_limit_m_s: float = 0.2
    lead_s: float = 0.3
    lead2_s2: float = 0.01
    drag_feedforward: float = 1.0
    yaw_kp_1_s: float = 2.0
    tilt_limit_deg: float = 45.0
    thrust: ThrustMode = ThrustMode.VERTICAL
    compensate_latency: bool = True
    wall_shield: WallShieldConfig | None = DEFAULT_WALL_SHIELD

    def __post_init__(self) -> None:
        check_shield_field("GeometricConfig", self.wall_shield)
        if not isinstance(self.thrust, ThrustMode):
            raise ConfigError(f"GeometricConfig.thrust: must be a ThrustMode, got {self.thrust!r}")
        if not isinstance(self.compensate_latency, bool):
            raise ConfigError(f"GeometricConfig.compensate_latency: must be a bool, "
                             f"got {self.compensate_latency!r}")
        for f in dataclasses.fields(self):
            if f.name in ("thrust", "compensate_latency", "wall_shield"):
                continue
            v = getattr(self, f.name)
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"GeometricConfig.{f.name}: must be finite and >= 0, got {v}")
        if not 0 < self.tilt_limit_deg < 90:
            raise ConfigError(f"GeometricConfig.tilt_limit_deg: must be in (0, 90), "
                             f"got {self.tilt_limit_deg}")


class GeometricController(Controller):
    name = "geometric"

    def __init__(self, config: GeometricConfig | None = None):
        self.config = config if config is not None else GeometricConfig()

    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        self.params = self.model_params
        self.firmware = config.firmware
        # the lead tuned on the thesis preset, carried to the firmware flown
        self.lead_s, self.lead2_s2 = preset_lead(self.config.lead_s, self.config.lead2_s2,
                                                 self.firmware, self.params)
        self.max_thrust_n = max_collective_thrust_n(self.params, self.firmware)
        self.dt_s = config.control_dt_s
        self.integral_m_s = np.zeros((n, 3))
        self.saturated = np.zeros(n, dtype=bool)
        self.latency_s = config.expected_latency_s if self.config.compensate_latency else 0.0
        self.thrust_prev_n = np.full(n, self.params.weight_n)
        c = self.config
        self.ki_1_s3 = np.array([c.ki_1_s3, c.ki_1_s3, c.ki_1_s3 + c.ki_z_1_s3])
        self.shield = tracker_shield(c.wall_shield, self.params, n, config, c.tilt_limit_deg,
                                     trajectories)

    def __call__(self, state, ref: Reference) -> np.ndarray:
        c = self.config
        p = self.params
        observed = state
        if self.latency_s > 0.0:
            a = acceleration_estimate(state, self.thrust_prev_n / p.mass_kg, p.gravity_m_s2)
            state = predict_state(state, a, self.latency_s)
            ref = reference_ahead(ref, self.latency_s)
        e_p = ref.pos_m - state[:, POS]
        e_v = ref.vel_m_s - state[:, VEL]
        if c.ki_1_s3 > 0 or c.ki_z_1_s3 > 0:
            grow = ~self.saturated
            self.integral_m_s[grow] = np.clip(self.integral_m_s[grow] + e_p[grow] * self.dt_s,
                                              -c.integral_limit_m_s, c.integral_limit_m_s)
        drag = c.drag_feedforward * (p.drag_k_kg_m / p.mass_kg) * ref.vel_m_s * np.abs(ref.vel_m_s)
        f = (ref.acc_m_s2 + self.lead_s * ref.jerk_m_s3 + self.lead2_s2 * ref.snap_m_s4 + drag
             + c.kp_1_s2 * e_p + c.kd_1_s * e_v + self.ki_1_s3 * self.integral_m_s)
        f[:, 2] = np.maximum(f[:, 2] + p.gravity_m_s2, 0.1 * p.gravity_m_s2)
        self.saturated = clip_tilt(f, c.tilt_limit_deg)
        _, phi, theta = f_p_inverse(f, state[:, PSI], p.mass_kg)
        b3 = f_p(np.full(state.shape[0], p.mass_kg), state[:, PHI], state[:, THETA],
                 state[:, PSI], p.mass_kg)
        if c.thrust is ThrustMode.PROJECT:
            thrust = p.mass_kg * np.maximum(np.sum(f * b3, axis=1), 0.0)
        elif c.thrust is ThrustMode.NORM:
            thrust = p.mass_kg * np.linalg.norm(f, axis=1)
        else:
            thrust = p.mass_kg * f[:, 2] / np.maximum(b3[:, 2], 0.5)
        if self.shield is not None:
            thrust, phi, theta = self.shield.filter_thrust_attitude(observed, thrust, phi, theta)
        self.saturated |= thrust > self.max_thrust_n
        self.thrust_prev_n = np.minimum(thrust, self.max_thrust_n)
        yaw_err = wrap_angle(ref.yaw_rad - state[:, PSI])
        r = yaw_rate_feedforward(ref, c.yaw_kp_1_s * yaw_err)
        return from_thrust_attitude(thrust, phi, theta, r, p, self.firmware)
