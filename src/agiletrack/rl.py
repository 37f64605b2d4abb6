"""Reinforcement-learning environment of the thesis's PPO tracker (§4), Gymnasium API.

:class:`TrackingEnv` is one vehicle on the batched simulator (N = 1), one
trajectory of the thesis distribution per episode, altitude by the altitude PID.

**Action** ``Box(-1, 1, (2,))``: ``[phi_cmd, theta_cmd]`` scaled by
``ACTION_SCALE_DEG`` (30 deg), sent as the roll/pitch of the radio setpoint.

**Observation** (Eq. 4.3, ``Box(-inf, inf, (9,))``, SI units):
``[P_x - x, P_y - y, dP_x - vx, dP_y - vy, A(t-1) - A(t-2) (2), x, y, z]``: position
errors [m], velocity errors [m/s], the change between the last two actions [rad],
and the position [m].

Registered as ``agiletrack/Tracking-v0`` (``gymnasium.make``).  A batched
vector environment and training are not built yet.

**Reward** (Eq. 4.4 with Table 4.1, as printed):
``R = 2 sum_{i=1..5} (exp(-alpha_i |Omega_i|) - 1)`` with ``Omega_1,2`` the position
errors in cm, ``Omega_3,4`` the velocity errors in cm/s and ``Omega_5`` the norm of
the action change in deg/s; ``alpha = (0.027, 0.027, 0.0085, 0.0085, 4)``.  As
printed it is never positive, which contradicts Table 4.1's "positive reward when"
column; this is the thesis-faithful variant (``reward="thesis"``).

**Episode end**: *terminated* with reward -100 when the vehicle leaves
0 < x < 4, 0 < y < 4, 0 < z < 2 m (§4.2) or crashes; *truncated* when the
trajectory's span ends.
"""

from __future__ import annotations

import math
from typing import ClassVar

import gymnasium as gym
import numpy as np

from .evaluate import THESIS_BOX_M
from .setpoints import AltitudeHold, from_attitude_altitude
from .sim import ExitStatus, SimConfig, Simulator
from .trajectory import thesis_trajectory

ACTION_SCALE_DEG = 30.0  # action 1.0 commands this tilt
ALPHA = np.array([0.027, 0.027, 0.0085, 0.0085, 4.0])  # Table 4.1
OUT_OF_BOX_REWARD = -100.0  # §4.2
M_TO_CM = 100.0
MAX_SEED = 2 ** 31 - 1  # trajectory seeds drawn per episode


def thesis_reward(pos_err_m, vel_err_m_s, action_rate_rad_s) -> np.ndarray:
    """Eq. 4.4 as printed (``(N,)``): position ``(N, 2)`` [m], velocity ``(N, 2)`` [m/s]
    errors and action change rate ``(N, 2)`` [rad/s], converted to cm, cm/s, deg/s."""
    omega = np.empty((np.shape(pos_err_m)[0], 5))
    omega[:, 0:2] = np.abs(pos_err_m) * M_TO_CM
    omega[:, 2:4] = np.abs(vel_err_m_s) * M_TO_CM
    omega[:, 4] = np.degrees(np.linalg.norm(action_rate_rad_s, axis=1))
    return 2.0 * np.sum(np.exp(-ALPHA * omega) - 1.0, axis=1)


class TrackingEnv(gym.Env):
    """One Crazyflie tracking thesis trajectories (see the module docstring)."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, config: SimConfig | None = None, reward: str = "thesis"):
        if reward != "thesis":
            raise ValueError(f"TrackingEnv.reward: unknown variant {reward!r}; choose from: thesis")
        self.config = config if config is not None else SimConfig()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (9,), dtype=np.float32)
        self._sim = Simulator(1, self.config)
        self._scale = math.radians(ACTION_SCALE_DEG)
        self._traj = None

    def _reference(self, k: int):
        tr = self._traj
        r = tr.evaluate_all(tr.t_start_s + k * self.config.control_dt_s)[0]
        return r[0], r[1], r[2]

    def _observe(self):
        x = self._state
        pos, vel, _ = self._reference(self._k)
        obs = np.empty(9, dtype=np.float32)
        obs[0:2] = pos[0:2] - x[0:2]
        obs[2:4] = vel[0:2] - x[3:5]
        obs[4:6] = self._a1 - self._a2
        obs[6:9] = x[0:3]
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        traj_seed = int(self.np_random.integers(0, MAX_SEED))
        if options and "trajectory" in options:
            self._traj = options["trajectory"]
        else:
            self._traj = thesis_trajectory(traj_seed)
        self._n_steps = math.floor(self._traj.duration_s / self.config.control_dt_s + 1e-9)
        self._sim.reset(self._traj.evaluate(self._traj.t_start_s))
        self._hold = AltitudeHold(1, dt_s=self.config.control_dt_s)
        self._k = 0
        self._a1 = np.zeros(2)
        self._a2 = np.zeros(2)
        self._state = self._sim.observe()[0]
        return self._observe(), {"trajectory_seed": traj_seed}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * self._scale
        pos, vel, acc = self._reference(self._k)
        sp = from_attitude_altitude(a[0:1], a[1:2], self._state[None, :], self._hold,
                                    np.array([pos[2]]), np.array([vel[2]]), np.array([acc[2]]))
        self._state = self._sim.step(sp)[0]
        self._a2, self._a1 = self._a1, a
        self._k += 1
        obs = self._observe()
        x = self._state
        lo, hi = THESIS_BOX_M
        outside = bool(np.any(x[0:3] <= lo) or np.any(x[0:3] >= hi))
        crashed = bool(self._sim.status[0] != ExitStatus.FLYING)
        terminated = outside or crashed
        if terminated:
            reward = OUT_OF_BOX_REWARD
        else:
            rate = (self._a1 - self._a2) / self.config.control_dt_s
            reward = float(thesis_reward(obs[None, 0:2], obs[None, 2:4], rate[None, :])[0])
        truncated = (not terminated) and self._k >= self._n_steps
        return obs, reward, terminated, truncated, {"out_of_bounds": outside, "crashed": crashed}


gym.register(id="agiletrack/Tracking-v0", entry_point="agiletrack.rl:TrackingEnv")
