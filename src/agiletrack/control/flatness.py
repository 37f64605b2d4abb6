"""Differential-flatness pieces shared by the LQR, LQI and geometric trackers (thesis §3.1).

- :func:`f_p`: Eq. 3.4, the acceleration ``u_p = R_b^i(psi, theta, phi) [0, 0, T/m]``.
- :func:`f_p_inverse`: Eq. 3.7, 3.9, 3.10, ``u_p -> (T, phi, theta)`` for a yaw ``psi``.
- :func:`yaw_rate_command`: Eq. 3.11, ``r = psi_dot cos(theta) cos(phi) - theta_dot sin(phi)``.
- :func:`clip_tilt`: a thrust direction clipped to a tilt limit, its vertical part kept
  (compiled: :func:`tilt_clip_scale` per vehicle).
- :func:`lqr_gain`: the continuous algebraic Riccati equation (scipy) and its gain.
- :func:`bryson`: Bryson's rule, ``diag(1 / max_i^2)``.
- :func:`preset_lead`: the feed-forward lead for the firmware preset flown, from the
  preset's attitude step response (:func:`inner_loop_t63_s`).
- :func:`reference_ahead`, :func:`predict_state`: latency compensation, the reference
  and the observed state carried forward by the link's expected latency (the
  setpoint computed now acts that much later).

All functions are batch-first: ``(N, 3)`` accelerations, ``(N,)`` angles.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf
from agiletrack.core.errors import ConfigError
from agiletrack.core.frames import yaw_frame
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams, VehicleName
from agiletrack.core.presets import THESIS, FirmwarePreset
from agiletrack.core.response import step_response
from agiletrack.core.state import PHI, POS, PSI, THETA, VEL


def f_p(thrust_n, phi_rad, theta_rad, psi_rad, mass_kg: float) -> np.ndarray:
    """Eq. 3.4: ``(N, 3)`` acceleration produced by thrust ``T`` at attitude (phi, theta, psi)
    (the third column of ``R_b^o`` = third row of Eq. 2.2's ``R_o^b``, times ``T/m``)."""
    cph, sph = np.cos(phi_rad), np.sin(phi_rad)
    cth, sth = np.cos(theta_rad), np.sin(theta_rad)
    cps, sps = np.cos(psi_rad), np.sin(psi_rad)
    b3 = np.stack([cph * sth * cps + sph * sps, cph * sth * sps - sph * cps, cph * cth], axis=-1)
    return b3 * (np.asarray(thrust_n, dtype=float) / mass_kg)[..., None]


def f_p_inverse(u_p, psi_rad, mass_kg: float):
    """Eq. 3.7, 3.9, 3.10: ``(T, phi, theta)`` that produce acceleration ``u_p`` (``(N, 3)``,
    gravity included, i.e. ``u_p = a + g e_z``) at yaw ``psi``.

    ``z = R(psi)^T u_p m / T`` (Eq. 3.8, the yaw rotation taking ``u_p`` into the yaw-aligned
    frame); ``phi = asin(-z_2)``, ``theta = atan2(z_1, z_3)`` (the quadrant-safe form of Eq. 3.10).
    """
    u_p = np.asarray(u_p, dtype=float)
    norm = np.linalg.norm(u_p, axis=-1)
    thrust = mass_kg * norm
    safe = np.where(norm > 0, norm, 1.0)
    fwd, left = yaw_frame(psi_rad, u_p[..., 0], u_p[..., 1])
    z1 = fwd / safe
    z2 = left / safe
    z3 = u_p[..., 2] / safe
    phi = np.arcsin(np.clip(-z2, -1.0, 1.0))
    theta = np.arctan2(z1, z3)
    return thrust, phi, theta


def yaw_rate_command(psi_dot_rad_s, phi_rad, theta_rad, theta_dot_rad_s=0.0) -> np.ndarray:
    """Eq. 3.11: body yaw rate ``r`` that realises the Euler yaw rate ``psi_dot``."""
    return (psi_dot_rad_s * np.cos(theta_rad) * np.cos(phi_rad)
            - theta_dot_rad_s * np.sin(phi_rad))


@leaf
def tilt_clip_scale(ux, uy, uz, tan_limit):
    """The factor (<= 1) on the horizontal part ``(ux, uy)`` of a thrust direction with
    vertical part ``uz`` > 0 that brings its tilt to at most ``atan(tan_limit)``."""
    return min(tan_limit * uz / max(math.hypot(ux, uy), 1e-12), 1.0)


@leaf
def _clip_tilt_all(u, tan_limit, saturated):
    for i in range(u.shape[0]):
        scale = tilt_clip_scale(u[i, 0], u[i, 1], u[i, 2], tan_limit)
        saturated[i] = scale < 1.0
        u[i, 0] *= scale
        u[i, 1] *= scale


def clip_tilt(u, tilt_limit_deg: float) -> np.ndarray:
    """Clip the thrust directions ``u (N, 3)`` (float64, vertical part > 0) in place to
    ``tilt_limit_deg``, keeping each vertical part; returns which were clipped ``(N,)``."""
    if not (isinstance(u, np.ndarray) and u.ndim == 2 and u.shape[1] == 3
            and u.dtype == np.float64):
        raise ConfigError(f"clip_tilt: u must be a float64 (N, 3) array, got {u!r:.60}")
    saturated = np.empty(u.shape[0], dtype=bool)
    _clip_tilt_all(u, math.tan(math.radians(tilt_limit_deg)), saturated)
    return saturated


def bryson(max_values) -> np.ndarray:
    """Bryson's rule: ``diag(1 / max_i^2)`` for the largest acceptable value of each entry."""
    m = np.asarray(max_values, dtype=float)
    if np.any(~np.isfinite(m)) or np.any(m <= 0):
        raise ConfigError(f"Bryson's rule needs finite positive maxima, got {m.tolist()}")
    return np.diag(1.0 / m ** 2)


def lqr_gain(A, B, Q, R):
    """``K = R^-1 B^T P`` with ``P`` solving ``A^T P + P A - P B R^-1 B^T P + Q = 0``.

    Returns ``(K, P)``.
    """
    from scipy.linalg import solve_continuous_are
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    return K, P


def riccati_residual(A, B, Q, R, P) -> float:
    """Max-abs residual of the continuous algebraic Riccati equation, relative to ``|Q|``."""
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    return float(np.max(np.abs(res)) / max(np.max(np.abs(Q)), 1e-300))


# ------------------------------------------------------------ the inner loop's lead
@functools.lru_cache(maxsize=16)
def inner_loop_t63_s(firmware: FirmwarePreset, params: CrazyflieParams = CRAZYFLIE) -> float:
    """The preset's closed-loop attitude time constant: the time a 5 deg roll and a
    5 deg pitch step from hover take to reach 63 % (mean of the two,
    :func:`~agiletrack.core.response.step_response`, on the model ``params``)."""
    t = [step_response(firmware, axis, 5.0, duration_s=1.5, params=params).crossing_s(0.63)
         for axis in ("roll", "pitch")]
    return 0.5 * (t[0] + t[1])


def preset_lead(lead_s: float, lead2_s2: float, firmware: FirmwarePreset,
                params: CrazyflieParams = CRAZYFLIE) -> tuple[float, float]:
    """The feed-forward lead on jerk (``tau_1`` [s]) and snap (``tau_2`` [s^2]) for a
    tracker flying ``firmware``, from leads tuned on the ``thesis`` preset.

    The lead inverts the attitude loop's lag, so it scales with that loop's time
    constant (:func:`inner_loop_t63_s`): ``tau_1`` by the ratio ``r`` of the preset's
    to the thesis's, ``tau_2`` by ``r^2``.  On ``thesis`` ``r`` is exactly 1, so the
    tuned figures stay bit for bit.  Another vehicle's ratio is to the thesis on the
    ``cf21`` (where the leads were tuned; it has no ``thesis`` preset of its own)."""
    if firmware == THESIS:
        return lead_s, lead2_s2
    tuned_on = params if params.vehicle is VehicleName.CF21 else CRAZYFLIE
    r = inner_loop_t63_s(firmware, params) / inner_loop_t63_s(THESIS, tuned_on)
    return lead_s * r, lead2_s2 * r * r


# ------------------------------------------------------------ latency compensation
def reference_ahead(ref, tau_s: float):
    """The :class:`~agiletrack.control.base.Reference` ``tau_s`` later, by the Taylor
    series of the flat outputs through the snap (a B-spline piece is a polynomial, and
    over a latency of tens of milliseconds the crackle term is below a micrometre).
    ``tau_s == 0`` returns ``ref`` itself."""
    if tau_s == 0.0:
        return ref
    t = tau_s
    p, v, a, j, s = ref.pos_m, ref.vel_m_s, ref.acc_m_s2, ref.jerk_m_s3, ref.snap_m_s4
    yaw = ref.yaw_rad  # a turning vehicle's yaw goes on at its rate
    if ref.turning is not None:
        yaw = np.where(ref.turning, yaw + t * ref.yaw_rate_rad_s, yaw)
    return dataclasses.replace(
        ref, t_s=ref.t_s + t, yaw_rad=yaw,
        pos_m=p + t * (v + t / 2 * (a + t / 3 * (j + t / 4 * s))),
        vel_m_s=v + t * (a + t / 2 * (j + t / 3 * s)),
        acc_m_s2=a + t * (j + t / 2 * s),
        jerk_m_s3=j + t * s)


def predict_state(state, accel_m_s2, tau_s: float) -> np.ndarray:
    """The observed state ``(N, 12)`` carried ``tau_s`` forward at the constant
    acceleration ``accel_m_s2`` ``(N, 3)``: position and velocity advanced, the rest
    as observed.  ``tau_s == 0`` returns ``state`` itself."""
    if tau_s == 0.0:
        return state
    out = np.array(state, dtype=float)
    out[:, POS] += tau_s * (state[:, VEL] + 0.5 * tau_s * accel_m_s2)
    out[:, VEL] += tau_s * accel_m_s2
    return out


def acceleration_estimate(state, specific_thrust_m_s2, gravity_m_s2: float) -> np.ndarray:
    """The vehicle's acceleration ``(N, 3)`` under the specific thrust (``T/m``, ``(N,)``)
    last commanded, along the observed thrust axis (Eq. 3.4), gravity included."""
    a = f_p(specific_thrust_m_s2, state[:, PHI], state[:, THETA], state[:, PSI], 1.0)
    a[:, 2] -= gravity_m_s2
    return a
