"""Wall shield: a model-predictive safety filter on roll/pitch commands (used by ``ppo``).

A learned tracker has no notion of the flight box: its reward (Eq. 4.4) is flat at
millimetre scale, so a trajectory that stops a fraction of a millimetre from a wall
(the thesis distribution draws control points on ``[0, 3.5]``, the walls are at 0)
is overshot by a few millimetres and the run ends out of bounds.  The shield keeps
the policy's command unless a short prediction says it cannot be undone in time.

Each control step, for each vehicle and each of the four walls (axis ``j``, low or
high side):

1. the command passes if, on the reduced model of ``cem`` (translational dynamics
   under altitude hold plus the firmware's identified ARX attitude response, yaw held
   at its measured value), one control step of it followed by the *backup* -- full
   tilt away from that wall (a world acceleration on ``j`` of ``BRAKE_DEMAND g
   tan(tilt limit)``, more than any tilt within the limit gives, so the clip makes it
   full tilt; the other axis's world acceleration kept, exactly at zero yaw, changed by
   the clip under yaw) --
   keeps every predicted position at least ``margin_m + travel_fraction * path`` from
   the wall (``path``: the distance the prediction has travelled along ``j``; the
   model's error grows with it), until the vehicle both moves and accelerates away
   from the wall; a prediction that does not get there within ``horizon_s`` fails.
   A vehicle already closer than ``margin_m`` needs only to come no closer (the first
   predicted steps do not depend on the command, so any approach then gets the backup);
2. otherwise the command's world acceleration on ``j`` is moved toward the backup's
   by the least fraction that passes (bisection, ``bisections`` halvings); if even
   the backup fails, the backup;
3. the *corner* the velocity points to is checked the same way with the backup full
   tilt against the velocity (both axes braking together, a world acceleration of
   ``g tan(tilt limit)``; the prediction ends as a wall's does, once the vehicle moves
   and accelerates away from both walls; it fails if the vehicle still moves toward the
   corner at the horizon's end), and corrected the same way toward that backup: two walls that each
   pass alone may not both be escaped at once within one tilt limit.

These checks are gone through up to ``passes`` times, until none changes the command
(one wall's correction can undo another's at a corner or under yaw); if a wall still
fails after that, the command is full tilt away from every failing wall.  Both walls of an
axis are checked: a vehicle that has just stopped short of a wall and drifts away from it is
still guarded against a command that sends it back.

The shield is a certificate, not a tracker: far from the walls (or moving slowly)
every command passes unchanged, bit for bit.  It acts only on vehicles whose
trajectory lies strictly inside the box (its control points, hence the whole curve,
by the convex hull of a B-spline); any other trajectory flies unshielded.  Its
limits: the model holds yaw (the trackers command zero yaw rate, yet yaw drifts in
hard manoeuvres) and altitude (near the motors' tilt limit it cannot be held), so in
those cases the prediction, and the shield, can be wrong by centimetres: a tracker
that commands its full tilt limit at a corner can still leave (docs/ppo.md).  The corner
check follows the velocity's direction, so a vehicle moving along a wall (or drifting
at mm/s beside one) can get a full-tilt correction along that wall.

==================  =====  ===========================================================
margin_m            m      fixed clearance the predicted stop must keep from a wall
travel_fraction     1      clearance added per metre of predicted path along the axis
horizon_s           s      longest prediction (a stop from 7 m/s takes about 1.2 s)
box_xy_m            m      walls (x_lo, y_lo, x_hi, y_hi): the thesis's §4.2 box
bisections          1      halvings of the braking fraction search
passes              1      rounds over the checks before the all-walls backup
==================  =====  ===========================================================

Defaults chosen on validation runs only (200 wall-stop trajectories from seed 20000,
64 from 30000, 300 thesis trajectories from 10000; docs/ppo.md).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from agiletrack.control.attitude_model import (
    ARX_ORDER,
    identify_attitude_response,
    model_step,
    observer_gain,
    observer_update,
    push_newest,
)
from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import row_kernel
from agiletrack.core.errors import ConfigError
from agiletrack.core.frames import to_yaw_frame
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.core.presets import THESIS, FirmwarePreset
from agiletrack.core.sim import PARALLEL_MIN_BATCH
from agiletrack.core.state import PSI, TILT, VX, VY, X, Y

BRAKE_DEMAND = 2.0  # braking demand in units of g tan(tilt limit): saturates the tilt clip
MAX_TILT_RAD = math.radians(60.0)  # tilt limits the backup accepts (tan and 1/b_3z stay finite)


@dataclass(frozen=True, kw_only=True)
class WallShieldConfig:
    """Parameters of the wall shield (units in the module doc's table)."""

    margin_m: float = 0.002
    travel_fraction: float = 0.1
    horizon_s: float = 1.5
    box_xy_m: tuple[float, float, float, float] = (0.0, 0.0, 4.0, 4.0)
    bisections: int = 10
    passes: int = 3
    # the attitude observer of cem (control.attitude_model): the ARX model amplifies the
    # measured angles' noise about 7x, so its history is estimated, not measured
    att_noise_deg: float = 0.3
    att_model_error_deg: float = 0.03

    def __post_init__(self) -> None:
        for name in ("att_noise_deg", "att_model_error_deg"):
            v = getattr(self, name)
            if (not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v)
                    or v < 0):
                raise ConfigError(f"WallShieldConfig.{name}: must be a finite number >= 0, "
                                  f"got {v!r}")
        for name in ("margin_m", "travel_fraction", "horizon_s"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(f"WallShieldConfig.{name}: must be a finite number, got {v!r}")
        if self.margin_m < 0 or self.travel_fraction < 0:
            raise ConfigError("WallShieldConfig.margin_m and travel_fraction: must be >= 0")
        if self.horizon_s <= 0:
            raise ConfigError(f"WallShieldConfig.horizon_s: must be > 0, got {self.horizon_s}")
        for name, low in (("bisections", 0), ("passes", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
                raise ConfigError(f"WallShieldConfig.{name}: must be an integer >= {low}, "
                                  f"got {v!r}")
        box = self.box_xy_m
        if (not isinstance(box, tuple) or len(box) != 4
                or not all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                           and math.isfinite(v) for v in box)
                or not (box[0] < box[2] and box[1] < box[3])):
            raise ConfigError("WallShieldConfig.box_xy_m: must be a tuple of four finite numbers "
                             f"(x_lo, y_lo, x_hi, y_hi) with lo < hi, got {box!r}")
        if 2.0 * self.margin_m >= min(box[2] - box[0], box[3] - box[1]):
            raise ConfigError(f"WallShieldConfig.margin_m: {self.margin_m} m leaves no room "
                             f"inside the box {box!r}")


# ------------------------------------------------------------ compiled core
@njit(cache=True, inline="always")
def _accel_of(phi, theta, cps, sps, g):
    """World horizontal acceleration of a tilt under altitude hold (the reduced model's)."""
    cph = math.cos(phi)
    sph = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    bz = cph * cth
    return g * (cph * sth * cps + sph * sps) / bz, g * (cph * sth * sps - sph * cps) / bz


@njit(cache=True, inline="always")
def _tilt_of(ax, ay, cps, sps, g, lim):
    """Inverse of :func:`_accel_of` (the flatness attitude), tilts clipped to ``lim``:
    pitch first, then the roll that gives the sideways acceleration at that pitch."""
    fwd, left = to_yaw_frame(cps, sps, ax, ay)
    theta = min(max(math.atan2(fwd, g), -lim), lim)
    phi = -math.atan2(left * math.cos(theta), g)
    return min(max(phi, -lim), lim), theta


@njit(cache=True, inline="always")
def _brake_tilt(j, a_brake, phi, theta, cps, sps, g, lim):
    """Tilt giving world acceleration ``a_brake`` on axis ``j``, the other axis as
    ``(phi, theta)`` gives."""
    ax, ay = _accel_of(phi, theta, cps, sps, g)
    if j == 0:
        return _tilt_of(a_brake, ay, cps, sps, g, lim)
    return _tilt_of(ax, a_brake, cps, sps, g, lim)


@njit(cache=True)
def _clearance(j, away, x0, hy, hu, cps, sps, phi, theta, a_backup, lo, hi, n_steps, dt, g,
               drag_c, a_arx, b_arx, lim, kappa, st, y, u):
    """Smallest ``distance - kappa * path`` to the wall of axis ``j`` on side ``away``
    (+1: the low wall, whose inside is +; -1: the high wall) over one step of
    ``(phi, theta)`` then the backup (world acceleration ``a_backup`` on ``j``), until
    the vehicle both moves and accelerates away from that wall once the commands before
    the backup have left the model's history (from then on the distance only grows);
    ``-inf`` if that does not happen within the horizon or the prediction is not finite."""
    st[:] = x0
    y[:, :] = hy
    u[:, :] = hu
    b0, b1 = _brake_tilt(j, a_backup, phi, theta, cps, sps, g, lim)
    worst = math.inf
    path = 0.0
    for k in range(n_steps):
        before = st[j]
        if k == 0:
            model_step(st, y, u, phi, theta, cps, sps, g, drag_c, a_arx, b_arx, dt)
        else:
            model_step(st, y, u, b0, b1, cps, sps, g, drag_c, a_arx, b_arx, dt)
        path += abs(st[j] - before)
        d = st[j] - lo[j] if away > 0.0 else hi[j] - st[j]
        worst = min(worst, d - kappa * path)
        if not math.isfinite(worst):
            return -math.inf
        v_away = away * st[2 + j]
        if k >= u.shape[1] and v_away >= 0.0:
            ax, ay = _accel_of(y[0, 0], y[1, 0], cps, sps, g)
            if away * (ax if j == 0 else ay) - drag_c * v_away * v_away >= 0.0:
                return worst
    return -math.inf


@njit(cache=True)
def _corner_clearance(x0, hy, hu, cps, sps, phi, theta, lo, hi, need, n_steps, dt, g, drag_c,
                      a_arx, b_arx, lim, kappa, st, y, u):
    """The corner the velocity points to: smallest ``distance - kappa * path - need`` to
    its two walls over the horizon, one step of ``(phi, theta)`` then full tilt against
    the velocity of the start (a world acceleration of ``g tan(lim)``: both axes brake
    together), until the vehicle both moves and accelerates away from both walls (as
    :func:`_clearance` does for one); ``-inf`` if the vehicle still moves toward the
    corner at the horizon's end or the prediction is not finite."""
    speed = math.sqrt(x0[2] * x0[2] + x0[3] * x0[3])
    if speed == 0.0:
        return math.inf
    ux = -x0[2] / speed
    uy = -x0[3] / speed
    a_full = g * math.tan(lim)
    b0, b1 = _tilt_of(a_full * ux, a_full * uy, cps, sps, g, lim)
    wx = 0 if x0[2] < 0.0 else 1  # need[] index of the x wall ahead (0: low, 1: high)
    wy = 2 if x0[3] < 0.0 else 3
    away_x = 1.0 if wx == 0 else -1.0  # the direction away from each wall ahead
    away_y = 1.0 if wy == 2 else -1.0
    st[:] = x0
    y[:, :] = hy
    u[:, :] = hu
    worst = math.inf
    path0 = 0.0
    path1 = 0.0
    for k in range(n_steps):
        p0 = st[0]
        p1 = st[1]
        if k == 0:
            model_step(st, y, u, phi, theta, cps, sps, g, drag_c, a_arx, b_arx, dt)
        else:
            model_step(st, y, u, b0, b1, cps, sps, g, drag_c, a_arx, b_arx, dt)
        path0 += abs(st[0] - p0)
        path1 += abs(st[1] - p1)
        dx = st[0] - lo[0] if wx == 0 else hi[0] - st[0]
        dy = st[1] - lo[1] if wy == 2 else hi[1] - st[1]
        worst = min(worst, dx - kappa * path0 - need[wx], dy - kappa * path1 - need[wy])
        if not math.isfinite(worst):
            return -math.inf
        # moving and accelerating away from both walls once the commands before the
        # backup have left the history: from then on neither distance shrinks (the wall
        # checks' test, per axis), so the rest of the horizon changes nothing
        vx = away_x * st[2]
        vy = away_y * st[3]
        if k >= u.shape[1] and vx >= 0.0 and vy >= 0.0:
            ax, ay = _accel_of(y[0, 0], y[1, 0], cps, sps, g)
            if (away_x * ax - drag_c * vx * vx >= 0.0
                    and away_y * ay - drag_c * vy * vy >= 0.0):
                return worst
    if st[2] * ux + st[3] * uy < 0.0:  # (a prediction not finite has returned above)
        return -math.inf  # still moving on toward the corner at the end
    return worst


CORNER = 4  # check index of the corner (0..3: the walls x-low, x-high, y-low, y-high)


@njit(cache=True)
def _slack(w, x0, hy, hu, cps, sps, phi, theta, lo, hi, need, n_steps, dt, g, drag_c, a_arx,
           b_arx, lim, kappa, st, y, u):
    """Check ``w`` of one step of ``(phi, theta)``: >= 0 passes.  A wall (``w`` 0..3):
    :func:`_clearance` minus ``need[w]``; ``CORNER``: :func:`_corner_clearance`."""
    if w == CORNER:
        return _corner_clearance(x0, hy, hu, cps, sps, phi, theta, lo, hi, need, n_steps, dt, g,
                                 drag_c, a_arx, b_arx, lim, kappa, st, y, u)
    away = 1.0 if w % 2 == 0 else -1.0
    return _clearance(w // 2, away, x0, hy, hu, cps, sps, phi, theta,
                      away * BRAKE_DEMAND * g * math.tan(lim), lo, hi, n_steps, dt, g, drag_c,
                      a_arx, b_arx, lim, kappa, st, y, u) - need[w]


@njit(cache=True, inline="always")
def _blend(w, s, phi, theta, ax, ay, tx, ty, cps, sps, g, lim):
    """The command a fraction ``s`` of the way (in world acceleration) from ``(ax, ay)``,
    that of ``(phi, theta)``, to the backup's ``(tx, ty)``: on the wall's axis only for
    a wall, on both for ``CORNER``."""
    if w == CORNER:
        return _tilt_of((1.0 - s) * ax + s * tx, (1.0 - s) * ay + s * ty, cps, sps, g, lim)
    if w // 2 == 0:
        return _brake_tilt(0, (1.0 - s) * ax + s * tx, phi, theta, cps, sps, g, lim)
    return _brake_tilt(1, (1.0 - s) * ay + s * ty, phi, theta, cps, sps, g, lim)


@njit(cache=True)
def _least_change(w, tx, ty, x0, hy, hu, cps, sps, phi, theta, lo, hi, need, n_steps, dt, g,
                  drag_c, a_arx, b_arx, lim, kappa, bisections, st, y, u):
    """The least move of ``(phi, theta)`` toward backup acceleration ``(tx, ty)`` that
    passes check ``w`` (bisection); the backup itself where nothing passes."""
    ax, ay = _accel_of(phi, theta, cps, sps, g)
    best0, best1 = _blend(w, 1.0, phi, theta, ax, ay, tx, ty, cps, sps, g, lim)
    if _slack(w, x0, hy, hu, cps, sps, best0, best1, lo, hi, need, n_steps, dt, g, drag_c,
              a_arx, b_arx, lim, kappa, st, y, u) < 0.0:
        return best0, best1
    s_lo = 0.0
    s_hi = 1.0
    for _ in range(bisections):
        s = 0.5 * (s_lo + s_hi)
        t0, t1 = _blend(w, s, phi, theta, ax, ay, tx, ty, cps, sps, g, lim)
        if _slack(w, x0, hy, hu, cps, sps, t0, t1, lo, hi, need, n_steps, dt, g, drag_c, a_arx,
                  b_arx, lim, kappa, st, y, u) >= 0.0:
            s_hi = s
            best0, best1 = t0, t1
        else:
            s_lo = s
    return best0, best1


@njit(cache=True)
def _shield_one(x0, hy, hu, cps, sps, phi, theta, lo, hi, n_steps, dt, g, drag_c, a_arx, b_arx,
                lim, margin, kappa, bisections, passes, st, y, u):
    """The shielded command of one vehicle (module doc): ``(phi, theta)`` [rad]."""
    a_full = BRAKE_DEMAND * g * math.tan(lim)
    need = np.empty(4)
    for w in range(4):
        j = w // 2
        d = x0[j] - lo[j] if w % 2 == 0 else hi[j] - x0[j]
        need[w] = min(margin, d)  # already closer than the margin: no closer than now
    for _ in range(passes):
        moved = False
        for w in range(CORNER + 1):
            if _slack(w, x0, hy, hu, cps, sps, phi, theta, lo, hi, need, n_steps, dt, g, drag_c,
                      a_arx, b_arx, lim, kappa, st, y, u) >= 0.0:
                continue
            moved = True
            if w == CORNER:  # full tilt against the velocity (not zero: the check failed)
                a_v = g * math.tan(lim) / math.sqrt(x0[2] * x0[2] + x0[3] * x0[3])
                tx = -x0[2] * a_v
                ty = -x0[3] * a_v
            else:
                away = 1.0 if w % 2 == 0 else -1.0
                tx = away * a_full if w // 2 == 0 else 0.0  # only the wall's axis is used
                ty = away * a_full if w // 2 == 1 else 0.0
            phi, theta = _least_change(w, tx, ty, x0, hy, hu, cps, sps, phi, theta, lo, hi,
                                       need, n_steps, dt, g, drag_c, a_arx, b_arx, lim, kappa,
                                       bisections, st, y, u)
        if not moved:
            return phi, theta
    # still failing after the passes (a corner): full tilt away from every failing wall
    ax, ay = _accel_of(phi, theta, cps, sps, g)
    failing = False
    for w in range(4):
        if _slack(w, x0, hy, hu, cps, sps, phi, theta, lo, hi, need, n_steps, dt, g, drag_c,
                  a_arx, b_arx, lim, kappa, st, y, u) < 0.0:
            failing = True
            away = 1.0 if w % 2 == 0 else -1.0
            if w // 2 == 0:
                ax = away * a_full
            else:
                ay = away * a_full
    if failing:
        return _tilt_of(ax, ay, cps, sps, g, lim)
    return phi, theta


@njit(cache=True)
def _shield_rows(lo_row, hi_row, cmd, state, hist_y, hist_u, active, lo, hi, n_steps, dt, g,
                 drag_c, a_arx, b_arx, lim, margin, kappa, bisections, passes, hits):
    """Filter rows ``lo_row .. hi_row - 1`` of ``cmd (N, 2)`` [rad] in place (module doc);
    ``hits[i]`` += 1 where vehicle ``i``'s command changed."""
    st = np.empty(4)
    y = np.empty_like(hist_y[0])
    u = np.empty_like(hist_u[0])
    x0 = np.empty(4)
    for i in range(lo_row, hi_row):
        if not active[i]:
            continue
        x0[0] = state[i, X]
        x0[1] = state[i, Y]
        x0[2] = state[i, VX]
        x0[3] = state[i, VY]
        phi, theta = _shield_one(x0, hist_y[i], hist_u[i], math.cos(state[i, PSI]),
                                 math.sin(state[i, PSI]), cmd[i, 0], cmd[i, 1], lo, hi, n_steps,
                                 dt, g, drag_c, a_arx, b_arx, lim, margin, kappa, bisections,
                                 passes, st, y, u)
        if phi != cmd[i, 0] or theta != cmd[i, 1]:
            cmd[i, 0] = phi
            cmd[i, 1] = theta
            hits[i] += 1


@njit(cache=True, parallel=True)
def _shield_parallel(chunk, cmd, state, hist_y, hist_u, active, lo, hi, n_steps, dt, g, drag_c,
                     a_arx, b_arx, lim, margin, kappa, bisections, passes, hits):
    """:func:`_shield_rows` over the batch in blocks of ``chunk`` rows a task (each
    vehicle's rows only: the same bits as the serial kernel)."""
    n = cmd.shape[0]
    for b in prange((n + chunk - 1) // chunk):
        _shield_rows(b * chunk, min(n, (b + 1) * chunk), cmd, state, hist_y, hist_u, active,
                     lo, hi, n_steps, dt, g, drag_c, a_arx, b_arx, lim, margin, kappa,
                     bisections, passes, hits)


# ------------------------------------------------------------ object layer
class WallShield:
    """The shield's state for a batch: the ARX histories and which vehicles it guards.

    ``reset`` once per batch, then ``filter`` every control step with the measured
    state and the tracker's commands; ``interventions (N,)`` counts the steps whose
    command it changed (every call: in :func:`~agiletrack.experiments.runner.run_batch` that
    includes the steps a vehicle hovers at its end while longer runs of the batch
    go on)."""

    def __init__(self, config: WallShieldConfig | None = None, *,
                 model_params: CrazyflieParams = CRAZYFLIE):
        self.config = config if config is not None else WallShieldConfig()
        self.model_params = model_params

    def reset(self, n: int, control_hz: int, tilt_limit_rad: float, trajectories,
              firmware: FirmwarePreset = THESIS) -> None:
        """``trajectories``: the ``n`` references (a vehicle is guarded where its control
        points lie strictly inside the box); ``tilt_limit_rad``: the tracker's tilt clip,
        the backup's tilt; ``firmware``: the preset the vehicles fly (its identified
        attitude response is the prediction's)."""
        c = self.config
        p = self.model_params
        trajectories = list(trajectories)
        if len(trajectories) != n:
            raise ConfigError(f"WallShield.reset: {len(trajectories)} trajectories "
                              f"for {n} vehicles")
        if not 0.0 < tilt_limit_rad < MAX_TILT_RAD:
            raise ConfigError(f"WallShield.reset: tilt limit must be in (0, "
                             f"{math.degrees(MAX_TILT_RAD):g}) deg, got "
                             f"{math.degrees(tilt_limit_rad):g}")
        self.a_arx, self.b_arx = identify_attitude_response(p, firmware, control_hz)
        self._dt = 1.0 / control_hz
        # at least one step past the history, or the backup never enters the prediction
        self._n_steps = max(ARX_ORDER + 2, round(c.horizon_s * control_hz))
        self._lim = float(tilt_limit_rad)
        self._lo = np.array(c.box_xy_m[0:2], dtype=float)
        self._hi = np.array(c.box_xy_m[2:4], dtype=float)
        self.active = np.array([bool(np.all(tr.control_points_m[:, 0:2] > self._lo)
                                     and np.all(tr.control_points_m[:, 0:2] < self._hi))
                                for tr in trajectories], dtype=bool)
        self.gain = observer_gain(self.a_arx, math.radians(c.att_noise_deg),
                                  math.radians(c.att_model_error_deg))
        self.hist_y = np.zeros((n, 2, ARX_ORDER))  # estimated roll, pitch, newest first
        self.hist_u = np.zeros((n, 2, ARX_ORDER))  # commands sent, newest first
        self.interventions = np.zeros(n, dtype=np.int64)

    def filter(self, state: np.ndarray, cmd_rad: np.ndarray) -> np.ndarray:
        """Shielded copy of ``cmd_rad (N, 2)`` [roll, pitch] for ``state (N, 12)``."""
        c = self.config
        p = self.model_params
        self.hist_y = observer_update(self.hist_y, self.hist_u, state[:, TILT], self.a_arx,
                                      self.b_arx, self.gain)
        out = np.array(cmd_rad, dtype=float)
        n = out.shape[0]
        kern = row_kernel(_shield_parallel, _shield_rows, n >= PARALLEL_MIN_BATCH, n)
        kern(out, np.ascontiguousarray(state, dtype=float), self.hist_y, self.hist_u,
             self.active, self._lo, self._hi, self._n_steps, self._dt, p.gravity_m_s2,
             p.drag_k_kg_m / p.mass_kg, self.a_arx, self.b_arx, self._lim, c.margin_m,
             c.travel_fraction, c.bisections, c.passes, self.interventions)
        self.hist_u = push_newest(self.hist_u, out)
        return out

    def filter_thrust_attitude(self, state: np.ndarray, thrust_n, phi_rad, theta_rad):
        """A flatness tracker's command ``(thrust, roll, pitch)`` (each ``(N,)``) through
        :meth:`filter`: the shielded roll and pitch, the thrust scaled where they
        changed so that its vertical part is kept (the shield's model holds altitude)."""
        cmd = np.stack([phi_rad, theta_rad], axis=1)
        out = self.filter(state, cmd)
        changed = np.any(out != cmd, axis=1)
        scale = (np.cos(phi_rad) * np.cos(theta_rad)) / (np.cos(out[:, 0]) * np.cos(out[:, 1]))
        return np.where(changed, thrust_n * scale, thrust_n), out[:, 0], out[:, 1]


def check_shield_field(owner: str, value) -> None:
    """A tracker configuration's ``wall_shield`` field: a :class:`WallShieldConfig` or
    ``None``, else :class:`~agiletrack.core.errors.ConfigError` naming ``owner``'s field."""
    if not isinstance(value, (WallShieldConfig, type(None))):
        raise ConfigError(f"{owner}.wall_shield: must be a WallShieldConfig or None, "
                          f"got {value!r}")


def tracker_shield(config: WallShieldConfig | None, model_params, n: int, sim_config,
                   tilt_limit_deg: float, trajectories) -> WallShield | None:
    """The wall shield of a flatness tracker (``lqr``, ``lqi``, ``geometric``) reset for
    ``n`` vehicles flying ``sim_config``, braking at the tracker's ``tilt_limit_deg``;
    ``None`` where the tracker has none (``config`` None) or is reset without the
    trajectories the shield needs to know which vehicles to guard."""
    if config is None or trajectories is None:
        return None
    shield = WallShield(config, model_params=model_params)
    shield.reset(n, sim_config.control_hz, math.radians(tilt_limit_deg), trajectories,
                 sim_config.firmware)
    return shield
