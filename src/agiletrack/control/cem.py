"""``cem``: receding-horizon cross-entropy tracker (thesis §5, Fig. 5.1).

Each control step, for every vehicle, the cross-entropy method searches a
horizon of roll/pitch commands that minimises Eq. 5.1 summed over the horizon,

``J = 1/2 sum_k [(x_d - x)^2 + (y_d - y)^2 + w_v ((vx_d - vx)^2 + (vy_d - vy)^2)]
      + w_du sum_k |u_k - u_(k-1)|^2``

on rollouts of a vehicle model, evaluated for all samples in compiled code:

1. the plan is ``n_knots`` roll/pitch knots, linear in between, over
   ``horizon_steps`` control steps; it is warm-started from the previous plan
   shifted by one step (the first plan: the flatness attitude of the reference);
2. ``iterations`` rounds: ``samples`` Gaussian plans around the mean (sample 0
   is the mean itself, sample 1 the best plan so far, so the best cost never
   rises), clipped to the tilt limit, rolled out; the ``elites`` best give the
   new mean and standard deviation (floored at ``std_floor_deg``); the best plan
   found is kept;
3. the first command of the plan, plus the feedback compensator's correction
   (Fig. 5.1: PI on the measured position error, in attitude units), is sent;
   altitude by the altitude PID (thesis §5.1).

Models (``CEMConfig.model``):

- ``REDUCED`` (default): translational dynamics with body drag at 100 Hz under
  altitude hold (``a_h = g * horizontal part of b_3 / b_3z - (k/m) v|v|``) plus
  the closed-loop attitude response of the firmware stack *identified* from the
  simulator as an ARX model per axis (:func:`identify_attitude_response`).
- ``FULL``: the simulator itself (rigid body, motors, firmware stack at its
  rates) from a shadow copy of the vehicle's motor and firmware state that the
  controller propagates with its own commands.  Accurate, about 20x slower.

Randomness: a counter-based generator (splitmix64 of seed, step, iteration,
sample, index; the same numbers for every vehicle of a step), so the same seed
gives the same commands whatever the batch, its order, the thread count or the
machine.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from agiletrack.control.attitude_model import (
    ARX_ORDER,
    S_PITCH,
    S_ROLL,
    arx_coefficients,
    identify_attitude_response,
    model_step,
    observer_gain,
    observer_update,
    pack_reduced,
    push_newest,
    reduced_step,
)
from agiletrack.control.base import Controller, Reference, yaw_hold
from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core import dynamics as dyn
from agiletrack.core import firmware as fwm
from agiletrack.core.errors import ConfigError
from agiletrack.core.frames import yaw_frame
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.core.rng import box_muller_at
from agiletrack.core.setpoints import AltitudeHold, from_attitude_altitude
from agiletrack.core.sim import SimConfig, Simulator, loop_dividers, tick_once
from agiletrack.core.state import PHI, POS_XY, PSI, THETA, TILT, VX, VY, X, Y


class CEMModel(enum.Enum):
    REDUCED = "reduced"
    FULL = "full"


@dataclass(frozen=True, kw_only=True)
class CEMConfig:
    """Every parameter of the cross-entropy tracker.

    Defaults chosen by sweeps on validation seeds 10000..10029 (docs/cem.md): one
    parameter at a time around a first guess, then combinations.  The velocity
    weight is the one departure from Eq. 5.1: equal weights (w_v = 1) give
    1.26 / 1.63 cm there, w_v = 0.1 gives 0.53 / 0.68 cm (and 2.2 / 2.6 cm/s).

    =====================  ======  ================================================
    horizon_steps          1       control steps looked ahead (0.4 s at 100 Hz)
    n_knots                1       roll/pitch knots over the horizon (linear between)
    samples                1       plans sampled per iteration
    elites                 1       best plans kept per iteration (< samples)
    iterations             1       cross-entropy rounds per control step
    std_init_deg           deg     sampling standard deviation at each step's start
    std_floor_deg          deg     variance floor
    smoothing              1       new mean = s * elite mean + (1 - s) * old mean
    vel_weight             s^2     w_v, weight of velocity errors (Eq. 5.1: 1; 0.1)
    smooth_weight          1/rad^2 w_du, weight of command changes between steps
    gap_weight             1/rad^2 weight of the gap between a command and the attitude
                                   it is sent at (aggressive setpoints: a margin for
                                   a slower or saturating inner loop than the model's)
    tilt_limit_deg         deg     commands are clipped here
    comp_kp_rad_per_m      rad/m   compensator: proportional gain on position error
    comp_ki_rad_per_m_s    rad/(m s) compensator: integral gain
    comp_limit_deg         deg     compensator output clamp (and its integral's)
    comp_zone_m            m       the integral runs only while |error| < this
    att_noise_deg          deg     attitude observer: the measured angles' noise it is
                                   designed for (0: take the measured angles as exact)
    att_model_error_deg    deg     attitude observer: the model's one-step error (std)
    model_motor_pole_scale 1       the attitude model is identified on the vehicle with
                                   its motor pole times this (< 1: a slower motor than
                                   nominal; a model slower than the plant costs a little
                                   accuracy, a faster one destabilises the loop; 0.55 for
                                   motors twice as slow as the thesis's)
    box_xy_m               m       flight box (x_lo, y_lo, x_hi, y_hi): the thesis's §4.2
    box_margin_m           m       predicted positions closer than this to a wall cost
    box_weight             1/m^2   weight of the squared excursion past that inner box
                                   (a state constraint as a penalty; 0 disables it)
    model                  -       CEMModel.REDUCED or CEMModel.FULL
    seed                   1       seed of the sampling
    =====================  ======  ================================================
    """

    horizon_steps: int = 40
    n_knots: int = 8
    samples: int = 48
    elites: int = 6
    iterations: int = 3
    std_init_deg: float = 8.0
    std_floor_deg: float = 0.3
    smoothing: float = 0.9
    vel_weight: float = 0.1
    smooth_weight: float = 0.0
    gap_weight: float = 0.0
    tilt_limit_deg: float = 45.0
    comp_kp_rad_per_m: float = 0.0
    # 2.0 with att_noise_deg 0.7 (before: 1.0 and 0.3), on validation runs 10000..10039
    # (docs/cem.md#robustness), 3-D position RMS [cm]: nominal 1.055 -> 1.060, realistic
    # 1.98 -> 1.77, 0.5 deg attitude noise 1.68 -> 1.21, 20 ms latency 1.50 -> 1.53, motors
    # 1.5x slower 1.58 -> 2.30 (the observer leans on its model, which is then wrong)
    comp_ki_rad_per_m_s: float = 2.0
    comp_limit_deg: float = 5.0
    comp_zone_m: float = 0.1
    att_noise_deg: float = 0.7  # see comp_ki_rad_per_m_s
    att_model_error_deg: float = 0.03
    # 0.8 (a motor lag 1.25x nominal, the middle of the realistic domain's 0.8-1.5x): on 40
    # runs 0.8 / 0.55 gave nominal 0.96 / 1.10 cm, 20 ms latency 1.40 / 3.17, realistic
    # 1.76 / 2.96, 0.5 deg attitude noise 1.52 / 2.89 [1 out of the box]; only twice the
    # motor lag needs 0.55 (2.19 cm; 51.4 [19 failed] at 0.8)
    model_motor_pole_scale: float = 0.8
    box_xy_m: tuple[float, float, float, float] = (0.0, 0.0, 4.0, 4.0)
    box_margin_m: float = 0.01
    box_weight: float = 1000.0
    model: CEMModel = CEMModel.REDUCED
    seed: int = 0

    def __post_init__(self) -> None:
        ints = ("horizon_steps", "n_knots", "samples", "elites", "iterations", "seed")
        for name in ints:
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                raise ConfigError(f"CEMConfig.{name}: must be an integer, got {v!r}")
        if self.horizon_steps < 1:
            raise ConfigError(f"CEMConfig.horizon_steps: must be >= 1, got {self.horizon_steps}")
        if not 2 <= self.n_knots <= self.horizon_steps + 1:
            raise ConfigError(f"CEMConfig.n_knots: must be in 2..horizon_steps+1, "
                              f"got {self.n_knots}")
        if self.samples < 2:
            raise ConfigError(f"CEMConfig.samples: must be >= 2, got {self.samples}")
        if not 1 <= self.elites < self.samples:
            raise ConfigError(f"CEMConfig.elites: must be >= 1 and < samples ({self.samples}), "
                             f"got {self.elites}")
        if self.iterations < 1:
            raise ConfigError(f"CEMConfig.iterations: must be >= 1, got {self.iterations}")
        if self.seed < 0:
            raise ConfigError(f"CEMConfig.seed: must be >= 0, got {self.seed}")
        box = self.box_xy_m
        if (len(box) != 4 or not all(math.isfinite(v) for v in box)
                or box[2] - box[0] <= 2 * self.box_margin_m
                or box[3] - box[1] <= 2 * self.box_margin_m):
            raise ConfigError(f"CEMConfig.box_xy_m: must be (x_lo, y_lo, x_hi, y_hi) with room "
                             f"inside the margin, got {box!r}")
        for f in dataclasses.fields(self):
            if f.name in ints or f.name in ("model", "box_xy_m"):
                continue
            v = getattr(self, f.name)
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"CEMConfig.{f.name}: must be finite and >= 0, got {v}")
        if self.std_init_deg <= 0:
            raise ConfigError(f"CEMConfig.std_init_deg: must be > 0, got {self.std_init_deg}")
        if not 0 < self.smoothing <= 1:
            raise ConfigError(f"CEMConfig.smoothing: must be in (0, 1], got {self.smoothing}")
        if not 0 < self.tilt_limit_deg < 90:
            raise ConfigError(f"CEMConfig.tilt_limit_deg: must be in (0, 90), "
                              f"got {self.tilt_limit_deg}")
        if not 0 < self.model_motor_pole_scale <= 1:
            raise ConfigError(f"CEMConfig.model_motor_pole_scale: must be in (0, 1], "
                              f"got {self.model_motor_pole_scale}")
        if not isinstance(self.model, CEMModel):
            raise ConfigError(f"CEMConfig.model: must be a CEMModel, got {self.model!r}")


# ------------------------------------------------------------ compiled core
@njit(cache=True, inline="always")
def _stage_cost_at(rx, ry, rvx, rvy, px, py, vx, vy, w_v, bw, b_xlo, b_ylo, b_xhi, b_yhi):
    """Eq. 5.1 at one horizon step, reference ``(rx, ry, rvx, rvy)`` (velocity errors
    weighted by ``w_v``), plus the flight-box penalty ``bw * (distance past the inner
    box)^2``."""
    ex = rx - px
    ey = ry - py
    evx = rvx - vx
    evy = rvy - vy
    d0 = max(b_xlo - px, 0.0)
    d1 = max(px - b_xhi, 0.0)
    d2 = max(b_ylo - py, 0.0)
    d3 = max(py - b_yhi, 0.0)
    out = d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
    return 0.5 * (ex * ex + ey * ey + w_v * (evx * evx + evy * evy)) + bw * out


@njit(cache=True, inline="always")
def _stage_cost(ref, j, px, py, vx, vy, w_v, box):
    """:func:`_stage_cost_at` at horizon step ``j`` of ``ref (H, 4)``, the box
    ``box = (weight, x_lo, y_lo, x_hi, y_hi)``."""
    return _stage_cost_at(ref[j, 0], ref[j, 1], ref[j, 2], ref[j, 3], px, py, vx, vy, w_v,
                          box[0], box[1], box[2], box[3], box[4])


@njit(cache=True, inline="always")
def _plan_at(plans, smp, j, spacing):
    """Linear interpolation of the knot plan ``plans[smp] (K, 2)`` at horizon step ``j``
    (indexed in place: no array view)."""
    pos = j / spacing
    i = int(pos)
    last = plans.shape[1] - 1
    if i >= last:
        return plans[smp, last, 0], plans[smp, last, 1]
    f = pos - i
    return (plans[smp, i, 0] + f * (plans[smp, i + 1, 0] - plans[smp, i, 0]),
            plans[smp, i, 1] + f * (plans[smp, i + 1, 1] - plans[smp, i, 1]))


# The reduced model's rollouts run side by side, LANE_BLOCK plans at a time: lane ``i``'s
# row ``r`` of the state is ``lanes[r * LANE_BLOCK + i]`` (the 20 of reduced_step's state
# tuple, then the cost), its command at horizon step ``j`` and axis ``a`` is
# ``cmd[(2 * j + a) * LANE_BLOCK + i]`` (j = 0: the command in force).  Decision: a stride
# known when the kernel compiles is what lets the vectoriser prove the lanes independent
# (with the batch's own size as the stride it gave up, and the rollouts ran one at a time).
LANE_BLOCK = 64
N_LANE_ROWS = 21
_COST_ROW = N_LANE_ROWS - 1  # the last row of lanes: the cost


@njit(cache=True, inline="always")
def _load_lane(lanes, i):
    """Lane ``i`` of ``lanes``: the state tuple and the cost."""
    L = LANE_BLOCK
    return ((lanes[i], lanes[L + i], lanes[2 * L + i], lanes[3 * L + i], lanes[4 * L + i],
             lanes[5 * L + i], lanes[6 * L + i], lanes[7 * L + i], lanes[8 * L + i],
             lanes[9 * L + i], lanes[10 * L + i], lanes[11 * L + i], lanes[12 * L + i],
             lanes[13 * L + i], lanes[14 * L + i], lanes[15 * L + i], lanes[16 * L + i],
             lanes[17 * L + i], lanes[18 * L + i], lanes[19 * L + i]), lanes[_COST_ROW * L + i])


@njit(cache=True, inline="always")
def _store_lane(lanes, i, s, c):
    """The state tuple ``s`` and cost ``c`` into lane ``i`` of ``lanes``."""
    L = LANE_BLOCK
    (lanes[i], lanes[L + i], lanes[2 * L + i], lanes[3 * L + i], lanes[4 * L + i],
     lanes[5 * L + i], lanes[6 * L + i], lanes[7 * L + i], lanes[8 * L + i],
     lanes[9 * L + i], lanes[10 * L + i], lanes[11 * L + i], lanes[12 * L + i],
     lanes[13 * L + i], lanes[14 * L + i], lanes[15 * L + i], lanes[16 * L + i],
     lanes[17 * L + i], lanes[18 * L + i], lanes[19 * L + i]) = s
    lanes[_COST_ROW * L + i] = c


@njit(cache=True, error_model="numpy")
def _costs_reduced(plans, x0, hist_y, hist_u, psi, ref, spacing, dt, g, drag_c, a_arx, b_arx,
                   w_v, w_du, w_gap, u_prev, box, cost, cmd, lanes):
    """Eq. 5.1 summed over the horizon for every plan ``plans (S, K, 2)`` on the reduced
    model, plus ``w_gap`` times the squared gap between each command and the attitude
    it is sent at: into ``cost (S,)``.

    Per block of LANE_BLOCK plans the horizon step is the outer loop and the plans the
    inner one, every loop-invariant in a register, so that the rollouts run side by side
    in vector lanes; every plan gets the same operations in the same order as alone (the
    same bits).  Scratch: ``cmd ((2 H + 2) LANE_BLOCK,)``, ``lanes (N_LANE_ROWS
    LANE_BLOCK,)`` (layout above).  No rollout stops early: the elites are those of whole
    rollouts either way."""
    S = plans.shape[0]
    H = ref.shape[0]
    L = LANE_BLOCK
    s0 = pack_reduced(x0, hist_y, hist_u)
    cps = math.cos(psi)
    sps = math.sin(psi)
    arx = arx_coefficients(a_arx, b_arx)
    bw, b_xlo, b_ylo, b_xhi, b_yhi = box[0], box[1], box[2], box[3], box[4]
    gap = w_gap > 0.0
    for first in range(0, S, L):
        n = min(L, S - first)
        for i in range(n):
            cmd[i] = u_prev[0]
            cmd[L + i] = u_prev[1]
            for j in range(H):
                c0, c1 = _plan_at(plans, first + i, j, spacing)
                cmd[(2 * j + 2) * L + i] = c0
                cmd[(2 * j + 3) * L + i] = c1
            _store_lane(lanes, i, s0, 0.0)
        for j in range(H):
            rx, ry, rvx, rvy = ref[j, 0], ref[j, 1], ref[j, 2], ref[j, 3]
            o = 2 * j * L
            for i in range(n):
                c0 = cmd[o + 2 * L + i]
                c1 = cmd[o + 3 * L + i]
                du0 = c0 - cmd[o + i]
                du1 = c1 - cmd[o + L + i]
                s, c = _load_lane(lanes, i)
                c += w_du * (du0 * du0 + du1 * du1)
                if gap:
                    g0 = c0 - s[S_ROLL]
                    g1 = c1 - s[S_PITCH]
                    c += w_gap * (g0 * g0 + g1 * g1)
                s = reduced_step(s, c0, c1, cps, sps, g, drag_c, arx, dt)
                c += _stage_cost_at(rx, ry, rvx, rvy, s[0], s[1], s[2], s[3], w_v, bw, b_xlo,
                                    b_ylo, b_xhi, b_yhi)
                _store_lane(lanes, i, s, c)
        for i in range(n):
            cost[first + i] = lanes[_COST_ROW * L + i]


@njit(cache=True)
def _cost_full(plans, smp, X0, fw0, sp_alt, ref, spacing, n_ticks, dt, att_div, rate_div, tick0,
               P, G, w_v, w_du, w_gap, u_prev, bound, s, f, sp, work, box):
    """Eq. 5.1 summed over the horizon on the simulator itself for plan ``plans[smp]``;
    the partial sum as soon as it exceeds ``bound`` (:func:`_solve_one`'s pruning)."""
    H = ref.shape[0]
    for i in range(X0.shape[0]):
        s[i] = X0[i]
    for i in range(fw0.shape[0]):
        f[i] = fw0[i]
    sp[2] = sp_alt[2]
    sp[3] = sp_alt[3]
    cost = 0.0
    lu0, lu1 = u_prev[0], u_prev[1]
    tick = tick0
    pwm = f[fwm.FW_PWM1:fwm.FW_PWM4 + 1]
    for j in range(H):
        c0, c1 = _plan_at(plans, smp, j, spacing)
        du0 = c0 - lu0
        du1 = c1 - lu1
        cost += w_du * (du0 * du0 + du1 * du1)
        if w_gap > 0.0:
            g0 = c0 - s[PHI]
            g1 = c1 - s[THETA]
            cost += w_gap * (g0 * g0 + g1 * g1)
        lu0, lu1 = c0, c1
        sp[0] = c0 * fwm.RAD2DEG
        sp[1] = c1 * fwm.RAD2DEG
        for _ in range(n_ticks):
            tick_once(s, f, pwm, sp, tick, dt, att_div, rate_div, P, G, work)
            tick += 1
        cost += _stage_cost(ref, j, s[X], s[Y], s[VX], s[VY], w_v, box)
        if cost > bound:
            return cost
    return cost


@njit(cache=True)
def _solve_one(v, mean, x0, hist_y, hist_u, psi, ref, u_prev, X0, fw0, sp_alt, tick0,
               ints, reals, a_arx, b_arx, P, G, noise, costs_out, trace):
    """Cross-entropy rounds for vehicle ``v``; updates ``mean[v]`` in place.  ``noise``:
    the step's standard normals (:func:`_noise_table`), the same for every vehicle."""
    S = ints[0]
    E = ints[1]
    iters = ints[2]
    full = ints[3] == 1
    n_ticks = ints[4]
    att_div = ints[5]
    rate_div = ints[6]
    spacing = reals[0]
    dt = reals[1]
    g = reals[2]
    drag_c = reals[3]
    w_v = reals[4]
    w_du = reals[5]
    std0 = reals[6]
    std_floor = reals[7]
    lim = reals[8]
    alpha = reals[9]
    dt_phys = reals[10]
    box = reals[11:16]
    w_gap = reals[16]
    K = mean.shape[1]
    m = mean[v]
    std = np.full((K, 2), std0)
    plans = np.empty((S, K, 2))
    cost = np.empty(S)
    s = np.empty(dyn.N_INTEGRATED)
    f = np.empty(fwm.N_FW)
    sp = np.empty(4)
    work = np.empty((5, dyn.N_INTEGRATED))
    best = np.empty((K, 2))
    best_cost = np.inf
    cmd = np.empty((2 * ref.shape[0] + 2) * LANE_BLOCK)
    lanes = np.empty(N_LANE_ROWS * LANE_BLOCK)
    # Pruning of the full model's rollouts (branch and bound): a rollout whose partial
    # cost already exceeds the E-th smallest complete cost of this round cannot be an
    # elite (every term of the cost is >= 0, and a float sum of non-negative terms never
    # falls), so it stops there.  The elites, their costs and their order are those of
    # whole rollouts.  The reduced model's rollouts run whole, side by side.
    top = np.empty(E)  # the E smallest complete costs of the round, ascending
    for it in range(iters):
        for e in range(E):
            top[e] = np.inf
        for smp in range(S):
            for k in range(K):
                for ax in range(2):
                    if smp == 0:
                        val = m[k, ax]
                    elif smp == 1 and it > 0:
                        val = best[k, ax]  # elitism: the best plan so far competes again
                    else:
                        idx = ((it * S + smp) * K + k) * 2 + ax
                        val = m[k, ax] + std[k, ax] * noise[idx]
                    plans[smp, k, ax] = min(max(val, -lim), lim)
            if not full:
                continue
            cost[smp] = _cost_full(plans, smp, X0, fw0, sp_alt, ref, spacing, n_ticks,
                                   dt_phys, att_div, rate_div, tick0, P, G, w_v, w_du,
                                   w_gap, u_prev, top[E - 1], s, f, sp, work, box)
            c_new = cost[smp]
            if c_new < top[E - 1]:  # complete (a pruned one exceeds top[E - 1]): insert
                e = E - 1
                while e > 0 and top[e - 1] > c_new:
                    top[e] = top[e - 1]
                    e -= 1
                top[e] = c_new
        if not full:
            _costs_reduced(plans, x0, hist_y, hist_u, psi, ref, spacing, dt, g, drag_c, a_arx,
                           b_arx, w_v, w_du, w_gap, u_prev, box, cost, cmd, lanes)
        order = np.argsort(cost)
        if cost[order[0]] < best_cost:
            best_cost = cost[order[0]]
            for k in range(K):
                for ax in range(2):
                    best[k, ax] = plans[order[0], k, ax]
        trace[v, it] = cost[order[0]]
        for k in range(K):
            for ax in range(2):
                mu = 0.0
                for e in range(E):
                    mu += plans[order[e], k, ax]
                mu /= E
                var = 0.0
                for e in range(E):
                    d = plans[order[e], k, ax] - mu
                    var += d * d
                sd = math.sqrt(var / E)
                m[k, ax] = alpha * mu + (1.0 - alpha) * m[k, ax]
                std[k, ax] = max(sd, std_floor)
    for k in range(K):  # the plan kept (and warm-started from) is the best one found
        for ax in range(2):
            m[k, ax] = best[k, ax]
    costs_out[v] = best_cost


@njit(cache=True, parallel=True)
def _solve_batch_parallel(rows, mean, x0, hist_y, hist_u, psi, ref, u_prev, X0, fw0, sp_alt,
                          tick0, ints, reals, a_arx, b_arx, P, G, noise, costs_out, trace):
    for j in prange(rows.shape[0]):  # the vehicles solved (Reference.active)
        v = rows[j]
        _solve_one(v, mean, x0[v], hist_y[v], hist_u[v], psi[v], ref[v], u_prev[v], X0[v],
                   fw0[v], sp_alt[v], tick0, ints, reals, a_arx, b_arx, P, G, noise,
                   costs_out, trace)


@njit(cache=True)
def _solve_batch_serial(rows, mean, x0, hist_y, hist_u, psi, ref, u_prev, X0, fw0, sp_alt,
                        tick0, ints, reals, a_arx, b_arx, P, G, noise, costs_out, trace):
    for j in range(rows.shape[0]):
        v = rows[j]
        _solve_one(v, mean, x0[v], hist_y[v], hist_u[v], psi[v], ref[v], u_prev[v], X0[v],
                   fw0[v], sp_alt[v], tick0, ints, reals, a_arx, b_arx, P, G, noise,
                   costs_out, trace)


@njit(cache=True)
def _predict_batch(x0, hist_y, hist_u, psi, commands, dt, g, drag_c, a_arx, b_arx):
    """Every vehicle's reduced model ``x0 (N, 4)`` and histories ``(N, 2, n)`` advanced,
    in place, through its ``commands (N, d, 2)`` (oldest first)."""
    for v in range(x0.shape[0]):
        cps = math.cos(psi[v])
        sps = math.sin(psi[v])
        for j in range(commands.shape[1]):
            model_step(x0[v], hist_y[v], hist_u[v], commands[v, j, 0], commands[v, j, 1], cps,
                       sps, g, drag_c, a_arx, b_arx, dt)


def _step_keys(seed: int, step: int, n: int) -> np.ndarray:
    """Sampling key of a control step, the same for every vehicle (common random
    numbers), so a vehicle's commands do not depend on its place in the batch."""
    key = (seed * 0x100000001B3 + step * 0x9E3779B97F4A7C15 + 0x51ED27) % (1 << 64)
    return np.full(n, key, dtype=np.uint64)


@njit(cache=True)
def _noise_table(key, n):
    """The ``n`` standard normals ``box_muller_at(key, 0 .. n-1)`` of a step's key: drawn once
    per step and shared by every vehicle (they all use the same key)."""
    out = np.empty(n)
    for i in range(n):
        out[i] = box_muller_at(key, i)
    return out


# The tuned configuration per firmware preset, where it differs from CEMConfig()
# (validation seeds 10000..10239; docs/cem.md).  current: its inner loop follows the
# sampled plans' step-to-step changes (up to the tilt limit) where the thesis's slow
# one filters them; on some references the rate PIDs saturate and the roll enters a
# limit cycle that ends on the ground.  A weight on command changes removes it.
CEM_TUNED = {"current": dataclasses.replace(CEMConfig(), smooth_weight=0.1)}


# ------------------------------------------------------------ controller
class CEMController(Controller):
    """See the module docstring.  ``model_params`` is the vehicle the optimiser
    believes in (nominal by default), independent of the simulated plant."""

    name = "cem"
    PARALLEL_MIN_BATCH = 4

    def __init__(self, config: CEMConfig | None = None, *,
                 model_params: CrazyflieParams = CRAZYFLIE):
        self._tuned = config is None  # the tuned configuration of the preset flown, at reset
        self.config = config if config is not None else CEMConfig()
        self.model_params = model_params

    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        if trajectories is None:
            raise ConfigError("cem needs the trajectories to look ahead (pass them to reset)")
        if self._tuned:
            self.config = CEM_TUNED.get(config.firmware.name.value, CEMConfig())
        c = self.config
        p = self.model_params
        self.n = n
        self.sim_config = config
        self.dt_s = config.control_dt_s
        # the attitude model of the firmware it flies (identified per preset)
        self.firmware = config.firmware
        # (on a motor slower than believed: the margin for a slower real one)
        slow = dataclasses.replace(p, motor_pole_rad_s=c.model_motor_pole_scale
                                   * p.motor_pole_rad_s)
        self.a_arx, self.b_arx = identify_attitude_response(slow, self.firmware, config.control_hz)
        H = c.horizon_steps
        # reference (pos x, y, vel x, y) at every control step, padded by the horizon
        self.trajs = list(trajectories)
        longest = max(tr.duration_s for tr in self.trajs)
        self.n_ref = math.floor(longest / self.dt_s + 1e-9) + H + 2
        self.ref_table = np.empty((n, self.n_ref, 4))
        self.ff_table = np.empty((n, self.n_ref, 2))
        k = np.arange(self.n_ref) * self.dt_s
        g = p.gravity_m_s2
        drag_c = p.drag_k_kg_m / p.mass_kg
        for i, tr in enumerate(self.trajs):
            r = tr.evaluate_all(tr.t_start_s + k)
            self.ref_table[i, :, 0:2] = r[:, 0, 0:2]
            self.ref_table[i, :, 2:4] = r[:, 1, 0:2]
            # flatness attitude of the reference (first plan and new knots)
            acc = r[:, 2, 0:2] + drag_c * r[:, 1, 0:2] * np.abs(r[:, 1, 0:2])
            # the reference's own yaw along it (a yaw spline), else its constant
            yaw = tr.yaw(tr.t_start_s + k) if tr.turns else tr.yaw_rad
            fwd, left = yaw_frame(yaw, acc[:, 0], acc[:, 1])
            self.ff_table[i, :, 1] = np.arctan2(fwd, g)
            self.ff_table[i, :, 0] = -np.arctan2(left * np.cos(self.ff_table[i, :, 1]), g)
        self.spacing = H / (c.n_knots - 1)
        self.knot_steps = np.arange(c.n_knots) * self.spacing
        # the latency the link declares, in whole control steps: the plan starts from the
        # state predicted for when its first command takes effect
        self.delay_steps = math.floor(config.expected_latency_s / self.dt_s + 0.5)
        self.mean = np.empty((n, c.n_knots, 2))
        for i in range(n):
            self.mean[i] = self._ff_knots(i, self.delay_steps)
        nA = ARX_ORDER
        # attitude observer: estimated angle history and the commands in force (newest first)
        self.obs_gain = observer_gain(self.a_arx, math.radians(c.att_noise_deg),
                                      math.radians(c.att_model_error_deg))
        self.hist_y = np.zeros((n, 2, nA))
        self.hist_u = np.zeros((n, 2, nA))
        # commands sent but not yet in force (oldest first), the hover setpoint's at start
        self.pending = np.zeros((n, self.delay_steps, 2))
        self.u_prev = np.zeros((n, 2))
        self.integral_m_s = np.zeros((n, 2))
        self.hold = AltitudeHold(n, dt_s=self.dt_s, params=p, firmware=self.firmware)
        self.step_index = 0
        self.last_costs = np.zeros(n)
        self.trace = np.zeros((n, c.iterations))
        P = dyn.pack_params(p)
        self._P = P
        self._G = fwm.pack_firmware(self.firmware)
        att_div, loop_div = loop_dividers(config)
        self._ints = np.array([c.samples, c.elites, c.iterations,
                               1 if c.model is CEMModel.FULL else 0,
                               config.ticks_per_control,
                               att_div, loop_div], dtype=np.int64)
        self._reals = np.array([self.spacing, self.dt_s, p.gravity_m_s2, drag_c, c.vel_weight,
                                c.smooth_weight, math.radians(c.std_init_deg),
                                math.radians(c.std_floor_deg), math.radians(c.tilt_limit_deg),
                                c.smoothing, config.dt_s, c.box_weight,
                                c.box_xy_m[0] + c.box_margin_m, c.box_xy_m[1] + c.box_margin_m,
                                c.box_xy_m[2] - c.box_margin_m, c.box_xy_m[3] - c.box_margin_m,
                                c.gap_weight])
        # shadow state of the vehicle for the FULL model (motors, firmware integrators)
        self._full = c.model is CEMModel.FULL
        self._no_full = (np.zeros((n, dyn.N_INTEGRATED)), np.zeros((n, fwm.N_FW)), np.zeros((n, 4)))
        self._shadow = Simulator(n, SimConfig(params=p, firmware=self.firmware,
                                              physics_hz=config.physics_hz,
                                              control_hz=config.control_hz))
        self._shadow.reset(np.stack([tr.evaluate(tr.t_start_s)[0] for tr in self.trajs]),
                           np.array([tr.yaw_rad for tr in self.trajs]))

    def _ff_knots(self, i, step):
        idx = np.minimum(step + np.round(self.knot_steps).astype(int), self.n_ref - 1)
        return self.ff_table[i, idx].copy()

    def _shift(self):
        """Warm start: the previous plan one step later; the new last knot from the
        flatness attitude of the reference."""
        c = self.config
        K = c.n_knots
        old = self.mean
        pos = (self.knot_steps + 1.0) / self.spacing
        i0 = np.minimum(np.floor(pos).astype(int), K - 1)
        i1 = np.minimum(i0 + 1, K - 1)
        f = (pos - i0)[None, :, None]
        new = old[:, i0] + f * (old[:, i1] - old[:, i0])
        tail = np.minimum(self.step_index + self.delay_steps + int(round(self.knot_steps[-1])),  # noqa: RUF046 (numpy float)
                          self.n_ref - 1)
        new[:, K - 1] = self.ff_table[:, tail]
        self.mean = new

    def solve(self, state: np.ndarray, active=None) -> np.ndarray:
        """One cross-entropy solve for every vehicle from the observed state (``active``
        ``(N,)`` bool: only those; the others keep their shifted plan); returns the first
        command of each plan (``(N, 2)`` roll, pitch [rad])."""
        c = self.config
        H = c.horizon_steps
        k = self.step_index
        d = self.delay_steps
        # model state: the observer's angle history (newest first), from the measured angles
        self.hist_y = observer_update(self.hist_y, self.hist_u, state[:, TILT], self.a_arx,
                                      self.b_arx, self.obs_gain)
        idx = np.minimum(k + 1 + d + np.arange(H), self.n_ref - 1)
        ref = np.ascontiguousarray(self.ref_table[:, idx])
        x0 = np.ascontiguousarray(state[:, [X, Y, VX, VY]])
        psi = np.ascontiguousarray(state[:, PSI])
        hist_y, hist_u = self.hist_y, self.hist_u
        if d > 0:  # predicted through the commands already sent, to when the plan's first acts
            hist_y, hist_u = hist_y.copy(), hist_u.copy()
            _predict_batch(x0, hist_y, hist_u, psi, self.pending, self.dt_s,
                           self._reals[2], self._reals[3], self.a_arx, self.b_arx)
        if self._full:  # the full model starts from the shadow motor and firmware state
            X0 = np.concatenate([state, self._shadow.motor_pwm], axis=1)
            fw0 = self._shadow.firmware_state.copy()
            sp_alt = self._shadow.setpoint.copy()
        else:  # unused by the reduced model: allocated once at reset
            X0, fw0, sp_alt = self._no_full
        keys = _step_keys(c.seed, k, 1)
        noise = _noise_table(keys[0], c.iterations * c.samples * c.n_knots * 2)
        rows = (np.arange(self.n, dtype=np.int64) if active is None
                else np.flatnonzero(active).astype(np.int64))
        kern = _solve_batch_parallel if rows.shape[0] >= self.PARALLEL_MIN_BATCH \
            else _solve_batch_serial
        kern(rows, self.mean, x0, hist_y, hist_u, psi, ref, self.u_prev, X0, fw0, sp_alt,
             self._shadow.tick, self._ints, self._reals, self.a_arx, self.b_arx, self._P,
             self._G, noise, self.last_costs, self.trace)
        return self.mean[:, 0].copy()

    def __call__(self, state: np.ndarray, ref: Reference) -> np.ndarray:
        c = self.config
        if self.step_index > 0:
            self._shift()
        u = self.solve(state, ref.active)
        # Fig. 5.1 compensator: PI on the measured position error, in the yaw frame
        e = ref.pos_m[:, 0:2] - state[:, POS_XY]
        lim = math.radians(c.comp_limit_deg)
        if c.comp_ki_rad_per_m_s > 0:
            # anti-windup: integrate only near the reference, and never past the clamp
            i_lim = lim / c.comp_ki_rad_per_m_s
            grow = np.abs(e) < c.comp_zone_m
            self.integral_m_s = np.where(
                grow, np.clip(self.integral_m_s + e * self.dt_s, -i_lim, i_lim), self.integral_m_s)
        corr = c.comp_kp_rad_per_m * e + c.comp_ki_rad_per_m_s * self.integral_m_s
        fwd, left = yaw_frame(state[:, PSI], corr[:, 0], corr[:, 1])
        tilt = math.radians(c.tilt_limit_deg)
        phi = np.clip(u[:, 0] + np.clip(-left, -lim, lim), -tilt, tilt)
        theta = np.clip(u[:, 1] + np.clip(fwd, -lim, lim), -tilt, tilt)
        cmd = np.stack([phi, theta], axis=1)
        if self.delay_steps > 0:  # the command that takes effect now: sent d steps ago
            in_force = self.pending[:, 0].copy()
            self.pending = np.concatenate([self.pending[:, 1:], cmd[:, None]], axis=1)
        else:
            in_force = cmd
        self.hist_u = push_newest(self.hist_u, in_force)
        self.u_prev = cmd
        # altitude hold: its tilt compensation on the estimated attitude
        est = state.copy()
        est[:, TILT] = self.hist_y[:, :, 0]
        sp = from_attitude_altitude(phi, theta, est, self.hold, ref.pos_m[:, 2],
                                    ref.vel_m_s[:, 2], ref.acc_m_s2[:, 2],
                                    yaw_hold(ref, state[:, PSI]))
        if self._full:
            self._shadow.set_state(state)
            self._shadow.step(sp)
        self.step_index += 1
        return sp
