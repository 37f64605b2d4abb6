"""The identified attitude response and the reduced translational model that
``cem`` plans on and the ``ppo`` wall shield predicts with.

:func:`identify_attitude_response` fits, per roll and pitch, an ARX model of the
firmware stack's closed-loop attitude response (the simulator flying random
commands under altitude hold); :func:`model_step` advances the reduced model
(horizontal position and velocity under altitude hold, attitude by the ARX model)
by one control step, in place; :func:`predict_reduced` rolls it out;
:func:`observer_gain` and :func:`observer_update` estimate the ARX model's angle
history from noisy measured angles (a steady-state Kalman filter on the model).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.core.presets import THESIS, FirmwarePreset
from agiletrack.core.setpoints import AltitudeHold, from_attitude_altitude
from agiletrack.core.sim import SimConfig, Simulator
from agiletrack.core.state import TILT
from agiletrack.core.trig import sin_cos

ARX_ORDER = 4  # past angles and commands in the identified attitude model


def push_newest(hist: np.ndarray, newest: np.ndarray) -> np.ndarray:
    """An ARX history ``(N, 2, ARX_ORDER)`` (newest first) one step on, ``newest (N, 2)``
    in front."""
    out = np.roll(hist, 1, axis=2)
    out[:, :, 0] = newest
    return out


# ------------------------------------------------------------ identification
@functools.lru_cache(maxsize=8)
def identify_attitude_response(params: CrazyflieParams = CRAZYFLIE,
                               firmware: FirmwarePreset = THESIS, control_hz: int = 100,
                               seconds: float = 60.0, seed: int = 12345):
    """ARX model of the firmware stack's closed-loop attitude response per axis, for a
    vehicle ``params`` running ``firmware``.

    ``angle[k+1] = sum_i a[i] angle[k-i] + sum_i b[i] cmd[k-i]`` (i = 0..ARX_ORDER-1,
    radians, control-rate samples), fitted by least squares to the simulator
    flying random piecewise-constant roll/pitch commands (up to 25 deg, held
    0.05-0.4 s) under altitude hold.  Returns ``(a (2, n), b (2, n))`` for roll
    and pitch.
    """
    cfg = SimConfig(params=params, firmware=firmware, control_hz=control_hz)
    sim = Simulator(1, cfg)
    sim.reset(np.array([[0.0, 0.0, 1.0]]))
    hold = AltitudeHold(1, dt_s=cfg.control_dt_s, params=params, firmware=firmware)
    rng = np.random.Generator(np.random.PCG64(seed))
    n_steps = int(seconds * control_hz)
    cmd = np.zeros((n_steps, 2))
    k = 0
    while k < n_steps:
        hold_steps = int(rng.integers(max(1, control_hz // 20), max(2, int(0.4 * control_hz))))
        cmd[k:k + hold_steps] = rng.uniform(-math.radians(25.0), math.radians(25.0), 2)
        k += hold_steps
    ang = np.zeros((n_steps + 1, 2))
    obs = sim.observe()
    for k in range(n_steps):
        ang[k] = obs[0, TILT]
        sp = from_attitude_altitude(cmd[k, 0:1], cmd[k, 1:2], obs, hold, np.ones(1))
        obs = sim.step(sp)
    ang[n_steps] = obs[0, TILT]
    n = ARX_ORDER
    a = np.zeros((2, n))
    b = np.zeros((2, n))
    for axis in range(2):
        rows = []
        target = []
        for k in range(n - 1, n_steps):
            rows.append(np.r_[ang[k - np.arange(n), axis], cmd[k - np.arange(n), axis]])
            target.append(ang[k + 1, axis])
        theta, *_ = np.linalg.lstsq(np.array(rows), np.array(target), rcond=None)
        a[axis], b[axis] = theta[:n], theta[n:]
    return a, b


# ------------------------------------------------------------ observer
_GAINS: dict = {}  # observer_gain's results by its arguments (a pure function)
GAINS_KEPT = 32


def observer_gain(a_arx: np.ndarray, meas_noise_rad: float, model_noise_rad: float) -> np.ndarray:
    """:func:`_observer_gain`, kept for the same arguments (each flatness tracker's
    reset asks for it: two Riccati solutions, 14 ms here; a flight re-plans legs in
    flight).  A copy: the caller may change it."""
    a = np.ascontiguousarray(a_arx, dtype=float)
    key = (a.shape, a.tobytes(), float(meas_noise_rad), float(model_noise_rad))
    gain = _GAINS.get(key)
    if gain is None:
        if len(_GAINS) >= GAINS_KEPT:
            _GAINS.clear()
        gain = _GAINS[key] = _observer_gain(a, meas_noise_rad, model_noise_rad)
    return gain.copy()


def _observer_gain(a_arx: np.ndarray, meas_noise_rad: float, model_noise_rad: float
                   ) -> np.ndarray:
    """Steady-state Kalman gain ``(2, ARX_ORDER)`` of each axis's ARX model for
    angles measured with white noise of std ``meas_noise_rad`` when the model's
    one-step prediction errs by ``model_noise_rad`` (std, white; it stands for
    model mismatch: a slower motor, a heavier vehicle).

    The filter's state is the angle history ``[y_k, ..., y_(k-n+1)]`` (companion
    form of ``a_arx``); the gain corrects all of it from the innovation of the
    newest angle.  ``meas_noise_rad == 0`` gives ``[1, 0, ...]``: the measured angle
    taken as exact (the history then holds the measurements).
    """
    from scipy.linalg import solve_discrete_are

    n = a_arx.shape[1]
    gain = np.zeros((2, n))
    if meas_noise_rad <= 0.0:
        gain[:, 0] = 1.0
        return gain
    q = max(model_noise_rad, 1e-9 * meas_noise_rad) ** 2
    for ax in range(2):
        f = np.zeros((n, n))
        f[0] = a_arx[ax]
        f[1:, :-1] = np.eye(n - 1)
        h = np.zeros((1, n))
        h[0, 0] = 1.0
        qm = np.zeros((n, n))
        qm[0, 0] = q
        p_prior = solve_discrete_are(f.T, h.T, qm, np.array([[meas_noise_rad ** 2]]))
        gain[ax] = (p_prior @ h.T)[:, 0] / (p_prior[0, 0] + meas_noise_rad ** 2)
    return gain


def observer_update(hist_y: np.ndarray, hist_u: np.ndarray, measured: np.ndarray,
                    a_arx: np.ndarray, b_arx: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """One step of the attitude observer: the estimated angle history ``(N, 2, n)``
    (newest first) one control step on.

    ``hist_y`` is the previous estimate, ``hist_u`` the commands in force over the
    past ``n`` steps (newest first: the one of the step just ended), ``measured``
    ``(N, 2)`` the angles observed now; ``gain`` from :func:`observer_gain`.  The
    model predicts the new angle, the innovation ``measured - predicted`` corrects
    the whole history by ``gain``.
    """
    pred = (np.einsum("nai,ai->na", hist_y, a_arx) + np.einsum("nai,ai->na", hist_u, b_arx))
    out = push_newest(hist_y, pred)
    out[:, :, 1:] += gain[None, :, 1:] * (measured - pred)[:, :, None]
    g0 = gain[None, :, 0]
    out[:, :, 0] = (1.0 - g0) * pred + g0 * measured  # a gain of 1: the measurement itself
    return out


# ------------------------------------------------------------ compiled model
# The reduced model's state as one tuple of scalars (kept in registers through a
# rollout; decision: the history shifts and array traffic of an in-place step were
# most of a cem solve's time): x, y, vx, vy [m, m/s], then the roll and pitch angle
# histories and the roll and pitch command histories [rad], newest first, ARX_ORDER each.
S_ROLL, S_PITCH, S_UROLL, S_UPITCH = 4, 8, 12, 16
assert ARX_ORDER == 4


@njit(cache=True, inline="always")
def arx_coefficients(a_arx, b_arx):
    """The ARX model ``a (2, 4)``, ``b (2, 4)`` as one tuple of scalars (roll's a and b,
    then pitch's; loop-invariant registers in a rollout, no array loads)."""
    return (a_arx[0, 0], a_arx[0, 1], a_arx[0, 2], a_arx[0, 3],
            b_arx[0, 0], b_arx[0, 1], b_arx[0, 2], b_arx[0, 3],
            a_arx[1, 0], a_arx[1, 1], a_arx[1, 2], a_arx[1, 3],
            b_arx[1, 0], b_arx[1, 1], b_arx[1, 2], b_arx[1, 3])


@njit(cache=True, inline="always")
def _arx_next(a0, a1, a2, a3, b0, b1, b2, b3, y0, y1, y2, y3, u0, u1, u2, u3):
    """An axis's next angle: ``sum_i a_i y_i + b_i u_i`` (newest first), summed from
    i = 0 up."""
    nxt = 0.0
    nxt += a0 * y0 + b0 * u0
    nxt += a1 * y1 + b1 * u1
    nxt += a2 * y2 + b2 * u2
    nxt += a3 * y3 + b3 * u3
    return nxt


@njit(cache=True, inline="always")
def reduced_step(s, c0, c1, cps, sps, g, drag_c, arx, dt):
    """One control step of the reduced model: the state tuple ``s`` (see above) one
    step on under the roll/pitch command (c0, c1) [rad]; ``arx`` from
    :func:`arx_coefficients`.

    The new command enters the history; the horizontal acceleration under altitude
    hold is ``g b_3h / b_3z - (k/m) v|v|`` at the attitude of the step's start; the
    attitude advances by the ARX model.
    """
    r0, p0 = s[S_ROLL], s[S_PITCH]
    sph, cph = sin_cos(r0)
    sth, cth = sin_cos(p0)
    bz = cph * cth
    vx = s[2]
    vy = s[3]
    ax_ = g * (cph * sth * cps + sph * sps) / bz - drag_c * vx * abs(vx)
    ay_ = g * (cph * sth * sps - sph * cps) / bz - drag_c * vy * abs(vy)
    vx1 = vx + ax_ * dt
    vy1 = vy + ay_ * dt
    u1r, u2r, u3r = s[S_UROLL], s[S_UROLL + 1], s[S_UROLL + 2]
    u1p, u2p, u3p = s[S_UPITCH], s[S_UPITCH + 1], s[S_UPITCH + 2]
    r1, r2 = s[S_ROLL + 1], s[S_ROLL + 2]
    p1, p2 = s[S_PITCH + 1], s[S_PITCH + 2]
    (ar0, ar1, ar2, ar3, br0, br1, br2, br3, ap0, ap1, ap2, ap3, bp0, bp1, bp2, bp3) = arx
    rn = _arx_next(ar0, ar1, ar2, ar3, br0, br1, br2, br3, r0, r1, r2, s[S_ROLL + 3], c0, u1r,
                   u2r, u3r)
    pn = _arx_next(ap0, ap1, ap2, ap3, bp0, bp1, bp2, bp3, p0, p1, p2, s[S_PITCH + 3], c1, u1p,
                   u2p, u3p)
    return (s[0] + vx1 * dt, s[1] + vy1 * dt, vx1, vy1, rn, r0, r1, r2, pn, p0, p1, p2,
            c0, u1r, u2r, u3r, c1, u1p, u2p, u3p)


@njit(cache=True, inline="always")
def pack_reduced(st, y, u):
    """The state tuple of ``st`` = [x, y, vx, vy] and the ``(2, ARX_ORDER)`` angle and
    command histories (newest first)."""
    return (st[0], st[1], st[2], st[3], y[0, 0], y[0, 1], y[0, 2], y[0, 3],
            y[1, 0], y[1, 1], y[1, 2], y[1, 3], u[0, 0], u[0, 1], u[0, 2], u[0, 3],
            u[1, 0], u[1, 1], u[1, 2], u[1, 3])


@njit(cache=True, inline="always")
def unpack_reduced(s, st, y, u):
    """The state tuple written back into ``st``, ``y``, ``u`` (as :func:`pack_reduced`)."""
    for i in range(4):
        st[i] = s[i]
    for i in range(ARX_ORDER):
        y[0, i] = s[S_ROLL + i]
        y[1, i] = s[S_PITCH + i]
        u[0, i] = s[S_UROLL + i]
        u[1, i] = s[S_UPITCH + i]


@njit(cache=True, inline="always")
def model_step(st, y, u, c0, c1, cps, sps, g, drag_c, a_arx, b_arx, dt):
    """:func:`reduced_step` in place: ``st`` = [x, y, vx, vy]; ``y``/``u``
    ``(2, ARX_ORDER)``: angle and command histories, newest first."""
    s = reduced_step(pack_reduced(st, y, u), c0, c1, cps, sps, g, drag_c,
                     arx_coefficients(a_arx, b_arx), dt)
    unpack_reduced(s, st, y, u)


@njit(cache=True)
def predict_reduced(x0, hist_y, hist_u, psi, commands, dt, g, drag_c, a_arx, b_arx):
    """Reduced-model prediction of ``[x, y, vx, vy, phi, theta]`` after each of the
    ``(H, 2)`` roll/pitch commands [rad], from ``x0`` = [x, y, vx, vy] and the
    ``(2, n)`` angle/command histories (newest first).  Returns ``(H, 6)``."""
    st = x0.copy()
    y = hist_y.copy()
    u = hist_u.copy()
    cps = math.cos(psi)
    sps = math.sin(psi)
    out = np.empty((commands.shape[0], 6))
    for j in range(commands.shape[0]):
        model_step(st, y, u, commands[j, 0], commands[j, 1], cps, sps, g, drag_c, a_arx,
                    b_arx, dt)
        out[j, 0:4] = st
        out[j, 4] = y[0, 0]
        out[j, 5] = y[1, 0]
    return out

