"""Wall shield: a model-predictive safety filter on roll/pitch commands (used by ``ppo``).

A learned tracker has no notion of the flight box: its reward (Eq. 4.4) is flat at
millimetre scale, so a trajectory that stops a fraction of a millimetre from a wall
(the thesis distribution draws control points on ``[0, 3.5]``, the walls are at 0)
is overshot by a few millimetres and the run ends out of bounds.  The shield keeps
the policy's command unless a short prediction says it cannot be undone in time.

Each control step, for each vehicle and each of the four walls (axis ``j``, low or
high side):

1. the command passes if, on the reduced model of ``cem`` (translational dynamics
   under altitude hold plus the firmware's identified ARX attitude response), one
   control step of it followed by the *backup* -- full tilt away from that wall (a
   world acceleration on ``j`` of ``BRAKE_DEMAND g tan(tilt limit)``, more than any
   tilt within the limit gives, so the clip makes it full tilt; the other axis's
   world acceleration kept) -- keeps every predicted position at least
   ``margin_m + travel_fraction * travel`` from the wall, ``travel`` being how far
   the prediction has moved along ``j`` (the model's error grows with it), until
   the vehicle both moves and accelerates away from the wall;
2. otherwise the command's world acceleration on ``j`` is moved toward the backup's
   by the least fraction that passes (bisection, ``bisections`` halvings); if even
   the backup fails, the backup.

Both walls of an axis are checked: a vehicle that has just stopped short of a wall
and drifts away from it is still guarded against a command that sends it back.

The shield is a certificate, not a tracker: far from the walls (or moving slowly)
every command passes unchanged, bit for bit.  It acts only on vehicles whose
trajectory lies strictly inside the box (its control points, hence the whole curve,
by the convex hull of a B-spline); any other trajectory flies unshielded.

==================  =====  ===========================================================
margin_m            m      fixed clearance the predicted stop must keep from a wall
travel_fraction     1      clearance added per metre of predicted path along the axis
horizon_s           s      longest prediction (a stop from 7 m/s takes about 1.2 s)
box_xy_m            m      walls (x_lo, y_lo, x_hi, y_hi): the thesis's §4.2 box
bisections          1      halvings of the braking fraction search
==================  =====  ===========================================================

Defaults chosen on validation runs only (200 wall-stop trajectories from seed 20000,
64 from 30000, 300 thesis trajectories from 10000; README).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import _jit  # noqa: F401  (kernel cache location; before any @njit)
from ..params import CRAZYFLIE, FIRMWARE, CrazyflieParams, FirmwareGains
from .cem import ARX_ORDER, _model_step, identify_attitude_response

BRAKE_DEMAND = 2.0  # braking demand in units of g tan(tilt limit): saturates the tilt clip


@dataclass(frozen=True, kw_only=True)
class WallShieldConfig:
    """Parameters of the wall shield (units in the module doc's table)."""

    margin_m: float = 0.002
    travel_fraction: float = 0.1
    horizon_s: float = 1.5
    box_xy_m: tuple[float, float, float, float] = (0.0, 0.0, 4.0, 4.0)
    bisections: int = 10

    def __post_init__(self) -> None:
        for name in ("margin_m", "travel_fraction", "horizon_s"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"WallShieldConfig.{name}: must be a finite number, got {v!r}")
        if self.margin_m < 0 or self.travel_fraction < 0:
            raise ValueError("WallShieldConfig.margin_m and travel_fraction: must be >= 0")
        if self.horizon_s <= 0:
            raise ValueError(f"WallShieldConfig.horizon_s: must be > 0, got {self.horizon_s}")
        b = self.bisections
        if not isinstance(b, (int, np.integer)) or isinstance(b, bool) or b < 0:
            raise ValueError(f"WallShieldConfig.bisections: must be an integer >= 0, got {b!r}")
        box = self.box_xy_m
        if (len(box) != 4 or not all(isinstance(v, numbers.Real) and math.isfinite(v) for v in box)
                or not (box[0] < box[2] and box[1] < box[3])):
            raise ValueError("WallShieldConfig.box_xy_m: must be finite (x_lo, y_lo, x_hi, y_hi) "
                             f"with lo < hi, got {box!r}")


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
    """Inverse of :func:`_accel_of` (the flatness attitude), each tilt clipped to ``lim``."""
    fwd = cps * ax + sps * ay
    left = -sps * ax + cps * ay
    theta = math.atan2(fwd, g)
    phi = -math.atan2(left * math.cos(theta), g)
    return min(max(phi, -lim), lim), min(max(theta, -lim), lim)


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
    """Smallest ``distance - kappa * travel`` to the wall of axis ``j`` on side ``away``
    (+1: the low wall, whose inside is +; -1: the high wall) over one step of
    ``(phi, theta)`` then the backup (world acceleration ``a_backup`` on ``j``), until
    the vehicle both moves and accelerates away from that wall (from then on the
    distance only grows) or the horizon ends."""
    st[:] = x0
    y[:, :] = hy
    u[:, :] = hu
    b0, b1 = _brake_tilt(j, a_backup, phi, theta, cps, sps, g, lim)
    worst = math.inf
    travel = 0.0
    for k in range(n_steps):
        before = st[j]
        if k == 0:
            _model_step(st, y, u, phi, theta, cps, sps, g, drag_c, a_arx, b_arx, dt)
        else:
            _model_step(st, y, u, b0, b1, cps, sps, g, drag_c, a_arx, b_arx, dt)
        travel += abs(st[j] - before)
        d = st[j] - lo[j] if away > 0.0 else hi[j] - st[j]
        worst = min(worst, d - kappa * travel)
        v_away = away * st[2 + j]
        if k > 0 and v_away >= 0.0:
            ax, ay = _accel_of(y[0, 0], y[1, 0], cps, sps, g)
            a_away = away * (ax if j == 0 else ay) - drag_c * v_away * v_away
            if a_away >= 0.0:
                break
    return worst


@njit(cache=True)
def _shield_batch(cmd, state, hist_y, hist_u, active, lo, hi, n_steps, dt, g, drag_c, a_arx,
                  b_arx, lim, margin, kappa, bisections, hits):
    """Filter ``cmd (N, 2)`` [rad] in place (module doc); ``hits[i]`` += 1 where vehicle
    ``i``'s command changed."""
    st = np.empty(4)
    y = np.empty_like(hist_y[0])
    u = np.empty_like(hist_u[0])
    x0 = np.empty(4)
    for i in range(cmd.shape[0]):
        if not active[i]:
            continue
        x0[0] = state[i, 0]
        x0[1] = state[i, 1]
        x0[2] = state[i, 3]
        x0[3] = state[i, 4]
        cps = math.cos(state[i, 8])
        sps = math.sin(state[i, 8])
        phi = cmd[i, 0]
        theta = cmd[i, 1]
        changed = False
        for w in range(4):
            j = w // 2
            away = 1.0 if w % 2 == 0 else -1.0
            a_backup = away * BRAKE_DEMAND * g * math.tan(lim)
            if _clearance(j, away, x0, hist_y[i], hist_u[i], cps, sps, phi, theta, a_backup, lo,
                          hi, n_steps, dt, g, drag_c, a_arx, b_arx, lim, kappa, st, y,
                          u) >= margin:
                continue
            changed = True
            best0, best1 = _brake_tilt(j, a_backup, phi, theta, cps, sps, g, lim)
            if _clearance(j, away, x0, hist_y[i], hist_u[i], cps, sps, best0, best1, a_backup,
                          lo, hi, n_steps, dt, g, drag_c, a_arx, b_arx, lim, kappa, st, y,
                          u) >= margin:
                ax, ay = _accel_of(phi, theta, cps, sps, g)
                a_cmd = ax if j == 0 else ay
                s_lo = 0.0
                s_hi = 1.0
                for _ in range(bisections):
                    s = 0.5 * (s_lo + s_hi)
                    t0, t1 = _brake_tilt(j, (1.0 - s) * a_cmd + s * a_backup, phi, theta, cps,
                                         sps, g, lim)
                    if _clearance(j, away, x0, hist_y[i], hist_u[i], cps, sps, t0, t1,
                                  a_backup, lo, hi, n_steps, dt, g, drag_c, a_arx, b_arx, lim,
                                  kappa, st, y, u) >= margin:
                        s_hi = s
                        best0, best1 = t0, t1
                    else:
                        s_lo = s
            phi, theta = best0, best1
        if changed:
            cmd[i, 0] = phi
            cmd[i, 1] = theta
            hits[i] += 1


# ------------------------------------------------------------ object layer
class WallShield:
    """The shield's state for a batch: the ARX histories and which vehicles it guards.

    ``reset`` once per batch, then ``filter`` every control step with the measured
    state and the tracker's commands; ``interventions (N,)`` counts the steps whose
    command it changed."""

    def __init__(self, config: WallShieldConfig | None = None, *,
                 model_params: CrazyflieParams = CRAZYFLIE,
                 model_gains: FirmwareGains = FIRMWARE):
        self.config = config if config is not None else WallShieldConfig()
        self.model_params = model_params
        self.model_gains = model_gains

    def reset(self, n: int, control_hz: int, tilt_limit_rad: float, trajectories) -> None:
        c = self.config
        p = self.model_params
        self.a_arx, self.b_arx = identify_attitude_response(p, self.model_gains, control_hz)
        self._dt = 1.0 / control_hz
        self._n_steps = max(1, round(c.horizon_s * control_hz))
        self._lim = float(tilt_limit_rad)
        self._lo = np.array(c.box_xy_m[0:2], dtype=float)
        self._hi = np.array(c.box_xy_m[2:4], dtype=float)
        self.active = np.array([bool(np.all(tr.control_points_m[:, 0:2] > self._lo)
                                     and np.all(tr.control_points_m[:, 0:2] < self._hi))
                                for tr in trajectories])
        self.hist_y = np.zeros((n, 2, ARX_ORDER))  # measured roll, pitch, newest first
        self.hist_u = np.zeros((n, 2, ARX_ORDER))  # commands sent, newest first
        self.interventions = np.zeros(n, dtype=np.int64)

    def filter(self, state: np.ndarray, cmd_rad: np.ndarray) -> np.ndarray:
        """Shielded copy of ``cmd_rad (N, 2)`` [roll, pitch] for ``state (N, 12)``."""
        c = self.config
        p = self.model_params
        self.hist_y = np.roll(self.hist_y, 1, axis=2)
        self.hist_y[:, :, 0] = state[:, 6:8]
        out = np.array(cmd_rad, dtype=float)
        _shield_batch(out, np.ascontiguousarray(state, dtype=float), self.hist_y, self.hist_u,
                      self.active, self._lo, self._hi, self._n_steps, self._dt, p.gravity_m_s2,
                      p.drag_k_kg_m / p.mass_kg, self.a_arx, self.b_arx, self._lim, c.margin_m,
                      c.travel_fraction, c.bisections, self.interventions)
        self.hist_u = np.roll(self.hist_u, 1, axis=2)
        self.hist_u[:, :, 0] = out
        return out
