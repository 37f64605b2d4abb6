"""The tracking policy's observation (thesis Eq. 4.3 and the feedforward layouts),
shared by the ``ppo`` tracker and the learning environments: one implementation,
the compiled :func:`observe_row`.

Layouts (``ObservationMode``), each ``(N, d)`` float32:

- ``thesis`` (Eq. 4.3, 9 values, SI): ``[P_x - x, P_y - y, dP_x - vx, dP_y - vy,
  A(t-1) - A(t-2) (2, rad), x, y, z]``.
- ``feedforward`` (18 values, scaled by ``FF_SCALE``): position error (2),
  velocity error (2), reference acceleration now, 0.1 s and 0.2 s ahead (6) — these
  in the vehicle's yaw frame — roll and pitch (2), roll and pitch rates (2),
  previous action (2), horizontal position from the box centre (2, world frame:
  where the walls are).  The look-ahead is what the attitude loop's 0.24 s lag
  asks for.
- ``feedforward-wall`` (20 values): ``feedforward`` plus the distance to the
  nearer x wall and to the nearer y wall of the box, over ``WALL_SCALE_M`` (5 cm)
  and capped at 1.

The action a policy answers with is ``[phi_cmd, theta_cmd]`` in ``[-1, 1]`` times
``ACTION_SCALE_DEG``.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf
from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.checks import parse_enum
from agiletrack.core.errors import ConfigError
from agiletrack.core.frames import to_yaw_frame
from agiletrack.core.state import PHI, PSI, THETA, VX, VY, P, Q, X, Y, Z

ACTION_SCALE_DEG = 40.0  # action 1.0 commands this tilt
LOOKAHEAD_S = (0.1, 0.2)  # feedforward observation: reference acceleration this far ahead
#: feedforward observation divisors: pos err [m], vel err [m/s], acc [m/s^2],
#: tilt [rad], rates [rad/s], previous action [1], position from the box centre [m]
FF_SCALE = np.array([0.1, 0.1, 0.5, 0.5, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 0.5, 0.5, 5.0, 5.0,
                     1.0, 1.0, 2.0, 2.0])
BOX_CENTRE_XY_M = 0.5 * (THESIS_BOX_M[0, 0:2] + THESIS_BOX_M[1, 0:2])
WALL_SCALE_M = 0.05  # feedforward-wall: wall distances over this, capped at 1
FF_WALL_SCALE = np.concatenate([FF_SCALE, [WALL_SCALE_M, WALL_SCALE_M]])


class ObservationMode(enum.Enum):
    THESIS = "thesis"
    FEEDFORWARD = "feedforward"
    FEEDFORWARD_WALL = "feedforward-wall"



_FEATURES = {
    ObservationMode.THESIS: ("ex_m", "ey_m", "evx_m_s", "evy_m_s", "dphi_cmd_rad",
                             "dtheta_cmd_rad", "x_m", "y_m", "z_m"),
    ObservationMode.FEEDFORWARD: (
        "ex_m", "ey_m", "evx_m_s", "evy_m_s", "ax_ref_m_s2", "ay_ref_m_s2",
        *(f"{a}_ref+{t:g}s_m_s2" for t in LOOKAHEAD_S for a in ("ax", "ay")),
        "phi_rad", "theta_rad", "p_rad_s", "q_rad_s", "prev_phi_cmd", "prev_theta_cmd",
        "x-centre_m", "y-centre_m"),
}
_FEATURES[ObservationMode.FEEDFORWARD_WALL] = (*_FEATURES[ObservationMode.FEEDFORWARD],
                                               "x_wall_m", "y_wall_m")
_SCALES = {ObservationMode.FEEDFORWARD: FF_SCALE, ObservationMode.FEEDFORWARD_WALL: FF_WALL_SCALE}
OBS_SIZE = {mode: len(names) for mode, names in _FEATURES.items()}


def observation_flags(mode: ObservationMode) -> tuple:
    """The observation kernel's (feedforward, wall, divisors) for ``mode``."""
    return (mode is not ObservationMode.THESIS, mode is ObservationMode.FEEDFORWARD_WALL,
            _SCALES.get(mode, FF_SCALE))


def observation_layout(mode) -> list[str]:
    """Names of the observation's entries, each with its divisor (feedforward)."""
    mode = parse_enum(ObservationMode, mode, "observation")
    if mode is ObservationMode.THESIS:
        return list(_FEATURES[mode])
    return [f"{name}/{scale:g}" for name, scale in zip(_FEATURES[mode], _SCALES[mode],
                                                        strict=True)]


def reference_table(traj, dt_s: float, n_steps: int) -> np.ndarray:
    """Position, velocity, acceleration ``(n_steps, 3, 3)`` at ``t_start + k dt``
    (held still past the span's end, as the trajectory defines it)."""
    return traj.evaluate_all(traj.t_start_s + np.arange(n_steps) * dt_s)[:, 0:3]


def lookahead_steps(control_dt_s: float) -> tuple[int, ...]:
    return tuple(round(s / control_dt_s) for s in LOOKAHEAD_S)


def episode_table(traj, control_dt_s: float) -> np.ndarray:
    """:func:`reference_table` over ``traj``'s span plus the look-ahead: the rows an
    episode (or a ``ppo`` flight) of it reads."""
    n_steps = math.floor(traj.duration_s / control_dt_s + 1e-9)
    return reference_table(traj, control_dt_s, n_steps + max(lookahead_steps(control_dt_s)) + 1)


def observe_table(mode: ObservationMode, state, table, k, a1, a2, control_dt_s: float,
                  rows=None, out=None) -> np.ndarray:
    """The policy's observation ``(N, d)`` float32 (the module doc's layouts), for the
    environments and the ``ppo`` controller alike.

    ``state (N, 12)``; ``table (N, T, 3, 3)`` each vehicle's reference rows
    (pos, vel, acc; :func:`episode_table`, padded with its last row); ``k (N,)`` int
    the current row; ``a1``/``a2 (N, 2)`` the previous two actions [rad].  With
    ``rows`` (ints) only those rows of ``out`` (given, or a new array) are written."""
    if out is None:
        if rows is not None:
            raise ConfigError("observe_table: rows needs the out array it fills")
        out = np.empty((state.shape[0], OBS_SIZE[mode]), dtype=np.float32)
    if out.shape != (state.shape[0], OBS_SIZE[mode]) or out.dtype != np.float32:
        raise ConfigError(f"observe_table: out must be float32 ({state.shape[0]}, "
                         f"{OBS_SIZE[mode]}), got {out.dtype} {out.shape}")
    if rows is None:
        rows = np.arange(state.shape[0])
    else:
        rows = np.asarray(rows, dtype=np.int64)
        if rows.size and (rows.min() < 0 or rows.max() >= state.shape[0]):
            raise ConfigError(f"observe_table: rows must lie in 0..{state.shape[0] - 1}")
    ahead = np.array(lookahead_steps(control_dt_s), dtype=np.int64)
    feedforward, wall, scale = observation_flags(mode)
    observe_rows(feedforward, wall, rows, state, table, k, ahead, a1, a2,
                 math.radians(ACTION_SCALE_DEG), scale, BOX_CENTRE_XY_M, THESIS_BOX_M, out)
    return out


# ------------------------------------------------------------ compiled kernels
@leaf
def wall_distance(state, i, j, box):
    """Vehicle ``i``'s distance to the nearer wall of ``box (2, 3)`` along axis ``j``."""
    return min(state[i, X + j] - box[0, j], box[1, j] - state[i, X + j])


@leaf
def observe_row(i, feedforward, wall, state, table, k, ahead, a1, a2, scale_rad, ff_scale,
                 centre, box, out):
    kk = k[i]
    ex = table[i, kk, 0, 0] - state[i, X]
    ey = table[i, kk, 0, 1] - state[i, Y]
    evx = table[i, kk, 1, 0] - state[i, VX]
    evy = table[i, kk, 1, 1] - state[i, VY]
    if not feedforward:
        out[i, 0] = ex
        out[i, 1] = ey
        out[i, 2] = evx
        out[i, 3] = evy
        out[i, 4] = a1[i, 0] - a2[i, 0]
        out[i, 5] = a1[i, 1] - a2[i, 1]
        out[i, 6] = state[i, X]
        out[i, 7] = state[i, Y]
        out[i, 8] = state[i, Z]
        return
    c = math.cos(state[i, PSI])
    s = math.sin(state[i, PSI])
    fwd, left = to_yaw_frame(c, s, ex, ey)
    out[i, 0] = fwd / ff_scale[0]
    out[i, 1] = left / ff_scale[1]
    fwd, left = to_yaw_frame(c, s, evx, evy)
    out[i, 2] = fwd / ff_scale[2]
    out[i, 3] = left / ff_scale[3]
    fwd, left = to_yaw_frame(c, s, table[i, kk, 2, 0], table[i, kk, 2, 1])
    out[i, 4] = fwd / ff_scale[4]
    out[i, 5] = left / ff_scale[5]
    for j in range(ahead.shape[0]):
        fwd, left = to_yaw_frame(c, s, table[i, kk + ahead[j], 2, 0], table[i, kk + ahead[j], 2, 1])
        out[i, 6 + 2 * j] = fwd / ff_scale[6 + 2 * j]
        out[i, 7 + 2 * j] = left / ff_scale[7 + 2 * j]
    m = 6 + 2 * ahead.shape[0]
    out[i, m] = state[i, PHI] / ff_scale[m]
    out[i, m + 1] = state[i, THETA] / ff_scale[m + 1]
    out[i, m + 2] = state[i, P] / ff_scale[m + 2]
    out[i, m + 3] = state[i, Q] / ff_scale[m + 3]
    out[i, m + 4] = (a1[i, 0] / scale_rad) / ff_scale[m + 4]
    out[i, m + 5] = (a1[i, 1] / scale_rad) / ff_scale[m + 5]
    out[i, m + 6] = (state[i, X] - centre[0]) / ff_scale[m + 6]
    out[i, m + 7] = (state[i, Y] - centre[1]) / ff_scale[m + 7]
    if wall:
        for j in range(2):
            out[i, m + 8 + j] = min(wall_distance(state, i, j, box) / ff_scale[m + 8 + j], 1.0)


@leaf
def observe_rows(feedforward, wall, rows, state, table, k, ahead, a1, a2, scale_rad, ff_scale,
                 centre, box, out):
    for r in range(rows.shape[0]):
        observe_row(rows[r], feedforward, wall, state, table, k, ahead, a1, a2, scale_rad,
                     ff_scale, centre, box, out)

