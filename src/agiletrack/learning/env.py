"""Reinforcement-learning environments of the thesis's PPO tracker (§4), Gymnasium API.

:class:`TrackingEnv` is one vehicle (``gymnasium.Env``, registered as
``agiletrack/Tracking-v0``); :class:`TrackingVectorEnv` is ``N`` vehicles stepped
by the compiled simulator in one call (``gymnasium.vector.VectorEnv``, same-step
autoreset).  Both share one core, so vehicle ``k`` of a vector environment reset
with ``seed`` is, step for step, the single environment reset with ``seed + k``
(Gymnasium's convention for sub-environment seeds).

Each episode flies one trajectory of the "thesis" distribution, drawn from the
vehicle's own generator from *training* seeds ``>= TRAIN_SEED_MIN`` (the 500-run
suite is seeds 0..499, validation 10000..), either fresh (``pool_size=None``) or
from a pool of the first ``pool_size`` training trajectories; altitude by the altitude PID
(:class:`~agiletrack.core.setpoints.AltitudeHold`) on the reference's z.  With
``wall_fraction`` > 0 that share of the training trajectories (decided per seed)
is its :func:`~agiletrack.reference.trajectory.wall_stop_variant`, moved to stop 0 to
``WALL_STOP_TRAIN_MAX_M`` from a wall, where one exists (:func:`training_trajectory`):
the distribution's references can stop at a wall (suite run 330 stops 0.34 mm
from y = 0), which plain training meets too rarely to learn to stop short.

**Action** ``Box(-1, 1, (2,))``: ``[phi_cmd, theta_cmd]`` times
``ACTION_SCALE_DEG`` (40 deg; ``a_max(0)`` = 7.1 m/s^2 needs 36 deg of tilt), sent
as the roll/pitch of the radio setpoint; clipped to the box.

**Observation** (``ObservationMode``): the layouts of
:mod:`agiletrack.control.observation` (``thesis``, ``feedforward``, ``feedforward-wall``), the
same code the ``ppo`` tracker flies with.  ``feedforward-wall`` adds the distances to the
nearer x and y walls because the position from the centre (over 2 m) cannot show the few
millimetres that decide whether a stop at a wall overshoots it.

**Reward** (``RewardMode``, Eq. 4.4 with Table 4.1; ``Omega_1,2`` the position
errors in cm, ``Omega_3,4`` the velocity errors in cm/s, ``Omega_5`` the norm of
the action change in deg/s; ``alpha = (0.027, 0.027, 0.0085, 0.0085, 4)``):

- ``thesis``: ``R = 2 sum_i (exp(-alpha_i |Omega_i|) - 1)`` as printed: never
  positive, against Table 4.1's "positive reward when" column; leaving the box
  (-100 once) then pays better than flying on badly.
- ``corrected``: ``R = 2 sum_i exp(-alpha_i |Omega_i|)`` (0..10, the printed
  reward + 10), positive as Table 4.1 says, so staying in the box is always worth
  more than leaving it.  ``Omega_5`` stays in deg/s as printed, where
  ``alpha_5 = 4`` makes its term ~0 for any action change at all (Table 4.1's
  thresholds would agree with ``Omega_5`` as the per-step change in rad: 600
  deg/s is 6 deg per step, ``exp(-4 x 0.105) = 0.66``, the level of its 50 cm/s,
  ``exp(-0.0085 x 50) = 0.65``); that reading trained worse here (docs/ppo.md).
- ``tracking`` (default of training): the corrected reward's four tracking terms
  without the fifth, ``R = 2 sum_{i<=4} exp(-alpha_i |Omega_i|)`` (0..8).  As
  printed, the fifth term pays only for an action that does not change at all, and
  an action clipped to the box does not: a policy trained on ``corrected`` learned to
  hold its commands past the clip for that bonus (held at the limit on 73 % of the
  steps after 3 M nominal and 3 M realistic-domain steps, where noisy observations leave
  it no other way to earn the term), and its tracking got worse the longer it trained.

``wall_penalty`` (default 0) subtracts ``wall_penalty * (1 - d / 1 cm)^2`` per
step for each x or y wall (of the box that ends the episode, so shrunk by
``box_margin_m``) closer than ``d`` < ``WALL_PENALTY_DIST_M`` (1 cm): a
dense signal where the -100 is a rare, sparse one (``cem`` carries the same
kind of box penalty in its cost).

**Plant** (``config.plant``, :mod:`agiletrack.core.plant`): off nominal, each episode
flies its own draw, as the vehicle id ``PLANT_ID_MAX``-uniform from the vehicle's own
generator (``Simulator.reset_vehicles(..., plant_ids=...)``, simulator seed
``PLANT_SEED``); nominal draws nothing, so the generator streams stay as before.  The
policy and the altitude PID see the sensed state; the reward and the box read the true
state.

**Episode end**: *terminated* with reward -100 when the vehicle leaves
0 < x < 4, 0 < y < 4, 0 < z < 2 m (§4.2; shrunk by ``box_margin_m`` if given) or
crashes; *truncated* when the trajectory's span ends.
"""

from __future__ import annotations

import ast
import copy
import enum
import math
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from numba import njit, prange

from agiletrack.control.observation import (  # noqa: F401  (re-exported: the environment's observation)
    ACTION_SCALE_DEG,
    BOX_CENTRE_XY_M,
    FF_SCALE,
    FF_WALL_SCALE,
    LOOKAHEAD_S,
    OBS_SIZE,
    WALL_SCALE_M,
    ObservationMode,
    episode_table,
    lookahead_steps,
    observation_flags,
    observation_layout,
    observe_row,
    observe_rows,
    observe_table,
    reference_table,
    wall_distance,
)
from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf, row_kernel
from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.checks import is_real, parse_enum
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import nominal_params
from agiletrack.core.setpoints import AltitudeHold, altitude_thrust, pack_thrust_map, radio_setpoint
from agiletrack.core.sim import ExitStatus, SimConfig, Simulator
from agiletrack.core.state import ATT, PHI, POS, RATES, THETA, VEL, VX, VY, VZ, X, Y, Z
from agiletrack.reference.trajectory import thesis_trajectory, wall_stop_variant

_FLYING = int(ExitStatus.FLYING)
ALPHA = np.array([0.027, 0.027, 0.0085, 0.0085, 4.0])  # Table 4.1
OUT_OF_BOX_REWARD = -100.0  # §4.2
M_TO_CM = 100.0
TRAIN_SEED_MIN = 1_000_000  # training trajectories never overlap the suite or validation
MAX_SEED = 2 ** 31 - 1
WALL_STOP_TRAIN_MAX_M = 0.005  # decision: wall-stop training margins uniform in (0, 5 mm]
_WALL_STREAM = 0x57A11  # SeedSequence key of the per-seed wall-stop decision
WALL_PENALTY_DIST_M = 0.01  # wall_penalty acts within this distance of an x or y wall
PLANT_SEED = TRAIN_SEED_MIN  # the simulator seed of training plants (the suite flies seed 0)
PLANT_ID_MAX = 2 ** 62  # an episode's plant id: uniform in [0, this) from its vehicle's generator


def check_wall_options(wall_fraction, wall_penalty, owner: str = "") -> None:
    """The wall-experiment options (module doc), or one line naming the bad one."""
    if not (is_real(wall_fraction) and 0.0 <= wall_fraction <= 1.0):
        raise ConfigError(f"{owner}wall_fraction: must be in [0, 1], got {wall_fraction!r}")
    if not (is_real(wall_penalty) and 0.0 <= wall_penalty < math.inf):
        raise ConfigError(f"{owner}wall_penalty: must be finite and >= 0, got {wall_penalty!r}")


class RewardMode(enum.Enum):
    THESIS = "thesis"
    CORRECTED = "corrected"
    TRACKING = "tracking"


#: the code of each reward mode in the compiled step (:func:`step_reward`)
_THESIS_CODE, _CORRECTED_CODE, _TRACKING_CODE = 0, 1, 2
REWARD_CODE = {RewardMode.THESIS: _THESIS_CODE, RewardMode.CORRECTED: _CORRECTED_CODE,
               RewardMode.TRACKING: _TRACKING_CODE}



def thesis_reward(pos_err_m, vel_err_m_s, action_rate_rad_s) -> np.ndarray:
    """Eq. 4.4 as printed (``(N,)``): position ``(N, 2)`` [m], velocity ``(N, 2)`` [m/s]
    errors and action change rate ``(N, 2)`` [rad/s], converted to cm, cm/s, deg/s
    (:func:`step_reward`, the environment's own kernel, per row)."""
    return _rewards(pos_err_m, vel_err_m_s, action_rate_rad_s, RewardMode.THESIS)


def corrected_reward(pos_err_m, vel_err_m_s, action_rate_rad_s) -> np.ndarray:
    """Eq. 4.4 without the ``-1`` (``(N,)``, 0..10): positive, as Table 4.1 says."""
    return _rewards(pos_err_m, vel_err_m_s, action_rate_rad_s, RewardMode.CORRECTED)


def tracking_reward(pos_err_m, vel_err_m_s, action_rate_rad_s) -> np.ndarray:
    """The corrected reward's four tracking terms (``(N,)``, 0..8); the action rate is
    taken for the signature's sake and does not count (module doc)."""
    return _rewards(pos_err_m, vel_err_m_s, action_rate_rad_s, RewardMode.TRACKING)


def _rewards(pos_err_m, vel_err_m_s, action_rate_rad_s, mode: RewardMode) -> np.ndarray:
    e = [np.ascontiguousarray(a, dtype=float) for a in (pos_err_m, vel_err_m_s,
                                                         action_rate_rad_s)]
    n = e[0].shape[0]
    if any(a.shape != (n, 2) for a in e):
        raise ConfigError(f"reward: errors and action rates must be (N, 2), got "
                          f"{[a.shape for a in e]}")
    out = np.empty(n)
    _reward_all(*e, REWARD_CODE[mode], ALPHA, out)
    return out


def training_trajectory(seed: int, wall_fraction: float = 0.0):
    """Training trajectory ``seed``: the thesis trajectory, or with probability
    ``wall_fraction`` (drawn from ``(seed, _WALL_STREAM)``, so fixed per seed) its
    wall-stop variant at a margin uniform in (0, ``WALL_STOP_TRAIN_MAX_M``] where it
    has one.  ``wall_fraction=0`` is exactly :func:`thesis_trajectory`."""
    traj = thesis_trajectory(seed)
    if wall_fraction > 0.0:
        rng = np.random.Generator(np.random.PCG64([int(seed), _WALL_STREAM]))
        pick, u = rng.random(2)
        if pick < wall_fraction:
            moved = wall_stop_variant(traj, WALL_STOP_TRAIN_MAX_M * (1.0 - u))
            traj = moved if moved is not None else traj
    return traj


_POOL_CACHE: dict = {}  # (size, control_dt_s, wall_fraction) -> pool, the newest _POOL_KEEP
_POOL_KEEP = 4


def training_pool(size: int, control_dt_s: float = 0.01, wall_fraction: float = 0.0, *,
                  executor=None) -> tuple:
    """The first ``size`` training trajectories, seeds ``TRAIN_SEED_MIN + j``
    (:func:`training_trajectory`), each with its reference table
    (:func:`reference_table` over its span plus the look-ahead): generating one
    costs ~3 ms, evaluating it ~0.3 ms, so a pool keeps a large batch's resets cheap.

    Kept for the next call with the same arguments.  ``executor`` (a
    ``concurrent.futures`` executor of another process): its second half is built
    there while this process builds the first (the same entries: each depends only on
    its seed)."""
    key = (int(size), float(control_dt_s), float(wall_fraction))
    pool = _POOL_CACHE.pop(key, None)
    if pool is None:
        half = key[0] // 2 if executor is not None else key[0]
        tail = (executor.submit(pool_entries, half, key[0], control_dt_s, wall_fraction)
                if half < key[0] else None)
        pool = pool_entries(0, half, control_dt_s, wall_fraction)
        if tail is not None:
            from concurrent.futures.process import BrokenProcessPool
            try:
                pool += tail.result()
            except BrokenProcessPool:  # the helper is gone: the rest is built here
                pool += pool_entries(half, key[0], control_dt_s, wall_fraction)
        while len(_POOL_CACHE) >= _POOL_KEEP:
            _POOL_CACHE.pop(next(iter(_POOL_CACHE)))
    _POOL_CACHE[key] = pool  # the newest last
    return pool


def pool_entries(lo: int, hi: int, control_dt_s: float, wall_fraction: float) -> tuple:
    """Entries ``lo .. hi - 1`` of :func:`training_pool`."""
    trajs = (training_trajectory(TRAIN_SEED_MIN + j, wall_fraction) for j in range(lo, hi))
    return tuple((traj, episode_table(traj, control_dt_s)) for traj in trajs)



# ------------------------------------------------------------ compiled step pieces
# The environment's per-step work as compiled functions of one vehicle ``i``
# (altitude PID + setpoint; reward + out-of-box flag; observation), each calling the
# one kernel of its formula: AltitudeHold's and from_attitude_altitude's
# (core.setpoints), the reward functions' (step_reward) and the ppo tracker's
# observation (observe_row).  Each step runs them over the batch in two passes
# (before and after the simulator), serial or threaded like the simulator itself.

@leaf
def step_reward(ex, ey, evx, evy, rate_x, rate_y, mode, alpha):
    """Eq. 4.4 of one vehicle (module doc): position errors ``ex, ey`` [m], velocity
    errors ``evx, evy`` [m/s], action change rate [rad/s]; ``mode``
    (:data:`REWARD_CODE`): 0 as printed, 1 corrected (+ 10), 2 tracking (no fifth
    term, + 8)."""
    r = 0.0  # summed in numpy's order, term by term
    r += math.exp(-alpha[0] * (abs(ex) * M_TO_CM)) - 1.0
    r += math.exp(-alpha[1] * (abs(ey) * M_TO_CM)) - 1.0
    r += math.exp(-alpha[2] * (abs(evx) * M_TO_CM)) - 1.0
    r += math.exp(-alpha[3] * (abs(evy) * M_TO_CM)) - 1.0
    if mode != _TRACKING_CODE:
        rate_deg_s = math.degrees(math.sqrt(rate_x * rate_x + rate_y * rate_y))
        r += math.exp(-alpha[4] * rate_deg_s) - 1.0
    r *= 2.0
    if mode == _CORRECTED_CODE:
        r += 2.0 * alpha.shape[0]
    elif mode == _TRACKING_CODE:
        r += 2.0 * (alpha.shape[0] - 1)
    return r


@leaf
def _reward_all(pos_err, vel_err, rate, mode, alpha, out):
    for i in range(out.shape[0]):
        out[i] = step_reward(pos_err[i, 0], pos_err[i, 1], vel_err[i, 0], vel_err[i, 1],
                             rate[i, 0], rate[i, 1], mode, alpha)


@leaf
def _setpoint_row(i, action, scale_rad, state, table, k, integral, dt, kp, kd, ki, i_lim, min_cos,
                  mass, g, TM, a_out, sp_out):
    """AltitudeHold + from_attitude_altitude for vehicle ``i`` (their kernels)."""
    for j in range(2):
        a = min(max(action[i, j], -1.0), 1.0)
        a_out[i, j] = a * scale_rad
    kk = k[i]
    thrust, integral[i] = altitude_thrust(
        table[i, kk, 0, 2] - state[i, Z], table[i, kk, 1, 2] - state[i, VZ], table[i, kk, 2, 2],
        state[i, PHI], state[i, THETA], integral[i], dt, kp, kd, ki, i_lim, min_cos, mass, g)
    radio_setpoint(thrust, a_out[i, 0], a_out[i, 1], 0.0, TM, sp_out[i])


@leaf
def _reward_row(i, mode, state, table, k, a1, a2, dt, alpha, wall_w, wall_d, box, reward,
                outside):
    kk = k[i]
    r = step_reward(table[i, kk, 0, 0] - state[i, X], table[i, kk, 0, 1] - state[i, Y],
                    table[i, kk, 1, 0] - state[i, VX], table[i, kk, 1, 1] - state[i, VY],
                    (a1[i, 0] - a2[i, 0]) / dt, (a1[i, 1] - a2[i, 1]) / dt, mode, alpha)
    if wall_w > 0.0:  # wall proximity: quadratic from wall_d to wall_w at the wall
        for j in range(2):
            d = wall_distance(state, i, j, box)
            if d < wall_d:
                u = (wall_d - d) / wall_d
                r -= wall_w * u * u
    reward[i] = r
    out = False
    for j in range(3):
        if state[i, X + j] <= box[0, j] or state[i, X + j] >= box[1, j]:
            out = True
    outside[i] = out



@leaf
def _pre_rows(lo, hi, action, scale_rad, state, table, k, integral, dt, kp, kd, ki, i_lim, min_cos,
              mass, g, TM, a_out, sp_out):
    for i in range(lo, hi):
        _setpoint_row(i, action, scale_rad, state, table, k, integral, dt, kp, kd, ki, i_lim,
                      min_cos, mass, g, TM, a_out, sp_out)


@njit(cache=True, parallel=True)
def _pre_parallel(chunk, action, scale_rad, state, table, k, integral, dt, kp, kd, ki, i_lim,
                  min_cos, mass, g, TM, a_out, sp_out):
    n = state.shape[0]
    for b in prange((n + chunk - 1) // chunk):  # whole rows a task: one reference count each
        _pre_rows(b * chunk, min(n, (b + 1) * chunk), action, scale_rad, state, table, k, integral,
                  dt, kp, kd, ki, i_lim, min_cos, mass, g, TM, a_out, sp_out)


@leaf
def _post_rows(lo, hi, mode, feedforward, wall, true_state, state, table, k, ahead, a1, a2, dt,
               alpha, wall_w, wall_d, box, scale_rad, ff_scale, centre, obs_box, reward, outside,
               obs):
    for i in range(lo, hi):
        _reward_row(i, mode, true_state, table, k, a1, a2, dt, alpha, wall_w, wall_d,
                    box, reward, outside)
        observe_row(i, feedforward, wall, state, table, k, ahead, a1, a2, scale_rad, ff_scale,
                     centre, obs_box, obs)


@njit(cache=True, parallel=True)
def _post_parallel(chunk, mode, feedforward, wall, true_state, state, table, k, ahead, a1, a2,
                   dt, alpha, wall_w, wall_d, box, scale_rad, ff_scale, centre, obs_box, reward,
                   outside, obs):
    n = state.shape[0]
    for b in prange((n + chunk - 1) // chunk):  # whole rows a task: one reference count each
        _post_rows(b * chunk, min(n, (b + 1) * chunk), mode, feedforward, wall, true_state,
                   state, table, k, ahead, a1, a2, dt, alpha, wall_w, wall_d, box, scale_rad,
                   ff_scale, centre, obs_box, reward, outside, obs)


class _Core:
    """``N`` vehicles, each with its own generator, trajectory and episode clock."""

    def __init__(self, n: int, config: SimConfig, observation, reward, pool_size=None,
                 parallel=None, box_margin_m: float = 0.0, wall_fraction: float = 0.0,
                 wall_penalty: float = 0.0):
        if not (np.isfinite(box_margin_m) and 0.0 <= box_margin_m < 0.5):
            raise ConfigError(f"box_margin_m: must be in [0, 0.5) m, got {box_margin_m!r}")
        check_wall_options(wall_fraction, wall_penalty)
        self.wall_fraction = float(wall_fraction)
        self.wall_penalty = float(wall_penalty)
        # the walls that end an episode (and that wall_penalty measures to)
        self._term_box = THESIS_BOX_M + np.array([[box_margin_m], [-box_margin_m]])
        if pool_size is not None and (not isinstance(pool_size, (int, np.integer))
                                      or pool_size < 1):
            raise ConfigError(f"pool_size: must be None or an integer >= 1, got {pool_size!r}")
        self.pool = (training_pool(int(pool_size), config.control_dt_s, self.wall_fraction)
                     if pool_size else None)
        self.n = n
        self.config = config
        self.obs_mode = parse_enum(ObservationMode, observation, "observation")
        self.reward_mode = parse_enum(RewardMode, reward, "reward")
        # domain randomisation: each episode's plant (and sensing noise) is the draw of
        # ``config.plant`` as a vehicle id taken from the vehicle's own generator
        self.randomised = not config.plant.nominal
        self.sim = Simulator(n, config, parallel=parallel, seed=PLANT_SEED)
        self.plant_id = np.zeros(n, dtype=np.int64)
        self.hold = AltitudeHold(n, dt_s=config.control_dt_s, firmware=config.firmware,
                                 params=nominal_params(config.params))  # the trackers' model
        h, g, p = self.hold, self.hold.gains, self.hold.params
        self._pid = (h.dt_s, g.kp_1_s2, g.kd_1_s, g.ki_1_s3, g.i_limit_m_s, h.min_cos, p.mass_kg,
                     p.gravity_m_s2, pack_thrust_map(p, config.firmware))
        self._ahead = np.array(lookahead_steps(config.control_dt_s), dtype=np.int64)
        self.scale_rad = math.radians(ACTION_SCALE_DEG)
        self.rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        self.traj_seed = np.zeros(n, dtype=np.int64)
        self.table = np.zeros((n, 1, 3, 3))
        self.n_steps = np.zeros(n, dtype=np.int64)
        self.k = np.zeros(n, dtype=np.int64)
        self.a1 = np.zeros((n, 2))
        self.a2 = np.zeros((n, 2))
        self.state = self.sim.observe()

    def seed(self, i: int, seed) -> None:
        self.rngs[i] = seeding.np_random(seed)[0]

    def _install(self, i: int, seed: int, traj, tab=None) -> None:
        """Vehicle ``i`` flies ``traj`` (reference table computed unless given)."""
        if tab is None:
            tab = episode_table(traj, self.config.control_dt_s)
        if tab.shape[0] > self.table.shape[1]:
            grown = np.zeros((self.n, tab.shape[0], 3, 3))
            grown[:, :self.table.shape[1]] = self.table
            self.table = grown
        self.table[i, :tab.shape[0]] = tab
        self.table[i, tab.shape[0]:] = tab[-1]
        self.traj_seed[i] = seed
        self.n_steps[i] = math.floor(traj.duration_s / self.config.control_dt_s + 1e-9)

    def _draw(self, i: int):
        """Vehicle ``i``'s next trajectory seed, trajectory and table (``None``: compute)."""
        if self.pool is not None:
            seed = TRAIN_SEED_MIN + int(self.rngs[i].integers(len(self.pool)))
            return seed, *self.pool[seed - TRAIN_SEED_MIN]
        seed = int(self.rngs[i].integers(TRAIN_SEED_MIN, MAX_SEED))
        return seed, None, None

    def reset_vehicles(self, idx, trajectories=None) -> None:
        starts = np.empty((len(idx), 3))
        yaws = np.empty(len(idx))
        for j, i in enumerate(idx):
            seed, traj, tab = self._draw(i)  # drawn even when given: generators stay in step
            if self.randomised:  # nominal: no draw, the generator's stream as before
                self.plant_id[i] = int(self.rngs[i].integers(PLANT_ID_MAX))
            if trajectories is not None:
                traj, tab = trajectories[j], None
            elif traj is None:
                traj = training_trajectory(seed, self.wall_fraction)
            self._install(i, seed, traj, tab)
            starts[j] = self.table[i, 0, 0]
            yaws[j] = traj.yaw_rad
        idx = np.asarray(idx, dtype=np.int64)
        self.sim.reset_vehicles(idx, starts, yaws,
                                plant_ids=self.plant_id[idx] if self.randomised else None)
        self.hold.integral_m_s[idx] = 0.0
        self.k[idx] = 0
        self.a1[idx] = 0.0
        self.a2[idx] = 0.0
        self.state[idx] = _observe_rows(self.sim, idx)

    def observe(self, rows=None, out=None) -> np.ndarray:
        return observe_table(self.obs_mode, self.state, self.table, self.k, self.a1, self.a2,
                             self.config.control_dt_s, rows, out)

    def step(self, action):
        """One control period of every vehicle: ``(reward, terminated, truncated,
        outside, crashed, observation)``, the observation before any autoreset."""
        act = np.asarray(action, dtype=float).reshape(self.n, 2)
        a = np.empty((self.n, 2))
        sp = np.empty((self.n, 4))
        par = self.sim.threaded
        pre = row_kernel(_pre_parallel, _pre_rows, par, self.n)
        post = row_kernel(_post_parallel, _post_rows, par, self.n)
        pre(act, self.scale_rad, self.state, self.table, self.k, self.hold.integral_m_s,
            *self._pid, a, sp)
        self.state = self.sim.step(sp)
        self.a2, self.a1 = self.a1, a
        self.k += 1
        reward = np.empty(self.n)
        outside = np.empty(self.n, dtype=np.bool_)
        obs = np.empty((self.n, OBS_SIZE[self.obs_mode]), dtype=np.float32)
        feedforward, wall, scale = observation_flags(self.obs_mode)
        post(REWARD_CODE[self.reward_mode], feedforward, wall, self.sim.state,
             self.state, self.table,
             self.k, self._ahead, self.a1, self.a2, self.config.control_dt_s, ALPHA,
             self.wall_penalty, WALL_PENALTY_DIST_M, self._term_box, self.scale_rad,
             scale, BOX_CENTRE_XY_M, THESIS_BOX_M, reward, outside, obs)
        crashed = self.sim.status != _FLYING
        terminated = outside | crashed
        reward[terminated] = OUT_OF_BOX_REWARD
        truncated = ~terminated & (self.k >= self.n_steps)
        return reward, terminated, truncated, outside, crashed, obs

    # ------------------------------------------------------------ checkpointing
    def get_state(self) -> dict:
        """Everything needed to continue exactly (arrays and generator states)."""
        return {**self.sim.snapshot(), **_plant_snapshot(self.sim),
                "plant_id": self.plant_id.copy(),
                "integral": self.hold.integral_m_s.copy(), "traj_seed": self.traj_seed.copy(),
                "k": self.k.copy(), "a1": self.a1.copy(), "a2": self.a2.copy(),
                "state": self.state.copy(),
                "rngs": np.array([repr(r.bit_generator.state) for r in self.rngs])}

    def set_state(self, d: dict) -> None:
        self.sim.restore(d)
        _plant_restore(self.sim, d)
        if "plant_id" in d:
            self.plant_id[:] = d["plant_id"]
        self.hold.integral_m_s[:] = d["integral"]
        for i, st in enumerate(d["rngs"]):
            g = np.random.Generator(np.random.PCG64())
            g.bit_generator.state = ast.literal_eval(str(st))
            self.rngs[i] = g
        self.k[:] = d["k"]
        self.a1[:] = d["a1"]
        self.a2[:] = d["a2"]
        self.state[:] = d["state"]
        for i, saved_seed in enumerate(d["traj_seed"]):
            seed = int(saved_seed)
            if self.pool is not None:
                self._install(i, seed, *self.pool[seed - TRAIN_SEED_MIN])
            else:
                self._install(i, seed, training_trajectory(seed, self.wall_fraction))


def _observe_rows(sim, idx) -> np.ndarray:
    """The first observation of the vehicles ``idx`` just reset, the others' sensing
    state untouched: :meth:`Simulator.observe` senses every vehicle, and a second
    sensing within one control period would advance their filters twice.  The
    plant's sensing runs on a copy of the run time cut to those rows (every array
    with one row per vehicle, and the draw), whose rows are then written back."""
    rt = sim.plant
    if rt is None:
        return sim.observe()[idx]
    idx = np.asarray(idx, dtype=np.int64)
    obs = sim.state[idx].copy()
    c = sim.config
    if c.noisy:  # the configuration's own noise, as observe adds it
        r, m = sim._rng, idx.shape[0]
        obs[:, POS] += c.position_noise_m * r.standard_normal((m, 3))
        obs[:, VEL] += c.velocity_noise_m_s * r.standard_normal((m, 3))
        obs[:, ATT] += c.attitude_noise_rad * r.standard_normal((m, 3))
        obs[:, RATES] += c.rate_noise_rad_s * r.standard_normal((m, 3))
    rows = [name for name, v in vars(rt).items()
            if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == rt.n]
    sub = copy.copy(rt)
    for name in rows:
        setattr(sub, name, np.ascontiguousarray(getattr(rt, name)[idx]))
    sub.draw = rt.draw.take(idx)
    sub.n = idx.shape[0]
    sub.sense(obs, (sim.tick - sim._phase[idx]) // c.ticks_per_control)
    for name in rows:
        getattr(rt, name)[idx] = getattr(sub, name)
    return obs


def _plant_parts(sim) -> dict:
    """The objects holding the simulator's plant state (:mod:`agiletrack.core.plant_runtime`):
    the run time, its draw and its gusts, by a key prefix."""
    rt = sim.plant
    if rt is None:
        return {}
    parts = {"plant.rt.": rt, "plant.draw.": rt.draw}
    if getattr(rt, "gusts", None) is not None:
        parts["plant.gusts."] = rt.gusts
    return parts


def _plant_snapshot(sim) -> dict:
    """Every array of the plant's run-time state (filters, bias, radio queue, wind,
    each vehicle's draw): what :meth:`Simulator.snapshot` leaves out."""
    out = {}
    for prefix, obj in _plant_parts(sim).items():
        for name, v in vars(obj).items():
            if isinstance(v, np.ndarray):
                out[prefix + name] = v.copy()
            elif isinstance(v, dict):
                out.update({f"{prefix}{name}.{k}": a.copy() for k, a in v.items()
                            if isinstance(a, np.ndarray)})
    return out


def _plant_restore(sim, d: dict) -> None:
    """Put back a :func:`_plant_snapshot` (arrays written in place: the simulator
    shares some of them)."""
    for prefix, obj in _plant_parts(sim).items():
        for name, v in vars(obj).items():
            if isinstance(v, np.ndarray) and prefix + name in d:
                v[...] = d[prefix + name]
            elif isinstance(v, dict):
                for k, a in v.items():
                    if isinstance(a, np.ndarray) and f"{prefix}{name}.{k}" in d:
                        a[...] = d[f"{prefix}{name}.{k}"]


def _spaces(obs_mode: ObservationMode):
    act = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    obs = gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE[obs_mode],), dtype=np.float32)
    return act, obs


class TrackingEnv(gym.Env):
    """One Crazyflie tracking thesis trajectories (see the module docstring).

    ``reset(options={"trajectory": traj})`` flies a given trajectory instead of a
    drawn one.  ``info``: ``trajectory_seed`` on reset; ``out_of_bounds``,
    ``crashed`` on each step.
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, config: SimConfig | None = None, observation="thesis", reward="thesis",
                 pool_size: int | None = None, box_margin_m: float = 0.0,
                 wall_fraction: float = 0.0, wall_penalty: float = 0.0):
        self.config = config if config is not None else SimConfig()
        self._core = _Core(1, self.config, observation, reward, pool_size,
                           box_margin_m=box_margin_m, wall_fraction=wall_fraction,
                           wall_penalty=wall_penalty)
        self.action_space, self.observation_space = _spaces(self._core.obs_mode)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._core.seed(0, seed)
        trajs = [options["trajectory"]] if options and "trajectory" in options else None
        self._core.reset_vehicles([0], trajs)
        return self._core.observe()[0], {"trajectory_seed": int(self._core.traj_seed[0])}

    def step(self, action):
        reward, term, trunc, outside, crashed, obs = self._core.step(action)
        return (obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]),
                {"out_of_bounds": bool(outside[0]), "crashed": bool(crashed[0])})


class TrackingVectorEnv(VectorEnv):
    """``num_envs`` vehicles in one batched simulator (see the module docstring).

    Same-step autoreset (``metadata["autoreset_mode"]``): a vehicle whose episode
    ends is reset within the same ``step``; the returned observation is its new
    episode's first, and ``info["final_obs"]`` / ``info["_final_obs"]`` hold the
    last observation of the episode that ended.  ``info`` also has
    ``out_of_bounds``, ``crashed`` and ``trajectory_seed`` arrays.
    """

    metadata: ClassVar[dict] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, config: SimConfig | None = None, observation="thesis",
                 reward="thesis", pool_size: int | None = None, parallel: bool | None = None,
                 box_margin_m: float = 0.0, wall_fraction: float = 0.0, wall_penalty: float = 0.0):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ConfigError(f"TrackingVectorEnv.num_envs: must be an integer >= 1, "
                              f"got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.config = config if config is not None else SimConfig()
        self._core = _Core(self.num_envs, self.config, observation, reward, pool_size, parallel,
                           box_margin_m, wall_fraction, wall_penalty)
        self.single_action_space, self.single_observation_space = _spaces(self._core.obs_mode)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
            for i in range(self.num_envs):
                self._core.seed(i, seed + i)
        self._core.reset_vehicles(list(range(self.num_envs)))
        return self._core.observe(), {"trajectory_seed": self._core.traj_seed.copy()}

    def step(self, actions):
        reward, term, trunc, outside, crashed, obs = self._core.step(actions)
        info = {"out_of_bounds": outside, "crashed": crashed}
        done = np.flatnonzero(term | trunc)
        if done.size:
            final = np.zeros_like(obs)
            final[done] = obs[done]
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[done] = True
            info["final_obs"] = final
            info["_final_obs"] = mask
            self._core.reset_vehicles(done)
            self._core.observe(done, obs)  # the new episodes' first observations
        info["trajectory_seed"] = self._core.traj_seed.copy()
        return obs, reward.astype(np.float64), term, trunc, info

    def get_state(self) -> dict:
        return self._core.get_state()

    def set_state(self, state: dict) -> None:
        self._core.set_state(state)


gym.register(id="agiletrack/Tracking-v0", entry_point="agiletrack.learning.env:TrackingEnv")
