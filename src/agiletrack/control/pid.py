"""``pid``: the cascaded position/velocity PID that Crazyflie users fly by default.

Structure of the firmware's ``position_controller_pid.c``: position P ->
velocity setpoint (plus the reference velocity as feed-forward) -> velocity PI
-> roll/pitch in degrees, in the yaw-aligned frame; thrust from the altitude PID
(:class:`~agiletrack.core.setpoints.AltitudeHold`).  Gains follow the firmware's
defaults (velocity Kp 25 deg/(m/s), Ki 1 deg/m; position Kp 1 /s, see
:class:`PIDGains`); no
acceleration feed-forward, so it lags on agile references, as the real one does.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from agiletrack.control.base import Controller, Reference, yaw_hold
from agiletrack.core.errors import ConfigError
from agiletrack.core.frames import yaw_frame
from agiletrack.core.params import ALTITUDE, AltitudeGains
from agiletrack.core.setpoints import AltitudeHold, from_attitude_altitude
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import POS_XY, PSI, VEL_XY


def _g(default, unit, source):
    return field(default=default, metadata={"unit": unit, "source": source})


@dataclass(frozen=True, kw_only=True)
class PIDGains:
    pos_kp_1_s: float = _g(
        1.0, "1/s", "firmware xKp/yKp is 2.0; with the thesis's slower attitude gains (3.5, "
        "today's firmware uses 6) 2.0 oscillates on agile references: 1.0, by a sweep")
    vel_kp_deg_per_m_s: float = _g(25.0, "deg/(m/s)", "firmware vxKp/vyKp")
    vel_ki_deg_per_m: float = _g(1.0, "deg/m", "firmware vxKi/vyKi")
    vel_i_limit_m: float = _g(5.0, "m", "decision: bounds integral wind-up")
    tilt_limit_deg: float = _g(
        40.0, "deg", "decision: the firmware's 20 deg rpLimit cannot fly the thesis's "
        "7 m/s^2 references (35 deg of tilt); raised to 40")
    altitude: AltitudeGains = _g(ALTITUDE, "", "params.AltitudeGains")  # noqa: RUF009 (frozen)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and (not math.isfinite(v) or v < 0):
                raise ConfigError(f"PIDGains.{f.name}: must be finite and >= 0, got {v}")


class PIDController(Controller):
    name = "pid"

    def __init__(self, gains: PIDGains | None = None):
        self.gains = gains if gains is not None else PIDGains()

    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        self.dt_s = config.control_dt_s
        self.integral_m = np.zeros((n, 2))
        self.hold = AltitudeHold(n, dt_s=self.dt_s, gains=self.gains.altitude,
                                 params=self.model_params, firmware=config.firmware)

    def __call__(self, state: np.ndarray, ref: Reference) -> np.ndarray:
        g = self.gains
        v_sp = ref.vel_m_s[:, :2] + g.pos_kp_1_s * (ref.pos_m[:, :2] - state[:, POS_XY])
        ev = v_sp - state[:, VEL_XY]
        self.integral_m = np.clip(self.integral_m + ev * self.dt_s,
                                  -g.vel_i_limit_m, g.vel_i_limit_m)
        cmd = g.vel_kp_deg_per_m_s * ev + g.vel_ki_deg_per_m * self.integral_m
        # along body x and body y (yaw frame)
        fwd, left = yaw_frame(state[:, PSI], cmd[:, 0], cmd[:, 1])
        lim = g.tilt_limit_deg
        theta_deg = np.clip(fwd, -lim, lim)      # +pitch accelerates forward
        phi_deg = np.clip(-left, -lim, lim)      # +roll accelerates to the right (-y)
        return from_attitude_altitude(np.radians(phi_deg), np.radians(theta_deg), state,
                                      self.hold, ref.pos_m[:, 2], ref.vel_m_s[:, 2],
                                      ref.acc_m_s2[:, 2], yaw_hold(ref, state[:, PSI]))
