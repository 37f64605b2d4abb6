"""Degree-5 clamped B-spline trajectories (thesis §2.3, docs/spec.md §3 and §7).

A trajectory is the flat output ``P(t) = sum_i P_i B_{i,5}(t)`` (Eq. 2.19) on a
clamped knot vector (Eq. 2.22-2.23) of absolute times in seconds; its
derivatives (Eq. 2.24) give velocity, acceleration, jerk and snap.  Basis
functions (Eq. 2.20-2.21) are evaluated by :class:`scipy.interpolate.BSpline`.
Also here: time scaling, the least-squares fit of samples, and the file document
(docs/spec.md §7, :meth:`Trajectory.to_dict` / :meth:`Trajectory.from_dict`; reading
files is :mod:`agiletrack.reference.files`).

Conventions: SI units, NWU inertial frame (z up), times ``(T,)``, outputs
``(T, 3)``.
"""

from __future__ import annotations

import json
import math

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline

from agiletrack.core.checks import is_int, is_real
from agiletrack.core.errors import ConfigError

FORMAT_TAG = "agiletrack.bspline/1"
DEGREE = 5  # Eq. 2.19 with p = 5: C^4 continuity, snap is continuous

# fit_samples default: about one control point per this many seconds.
FIT_SECONDS_PER_CONTROL_POINT = 0.25
_FIT_MIN_CONTROL_POINTS = DEGREE + 1


# --------------------------------------------------------------------- errors
class TrajectoryError(ConfigError):
    """Bad trajectory input.

    Attributes ``source`` (file name or ``'<memory>'``), ``field`` and
    ``problem``; ``str(err) == f"{source}: {field}: {problem}"``, one line.
    """

    def __init__(self, source, field: str, problem: str):
        self.source = _one_line(str(source))
        self.field = _one_line(str(field))
        self.problem = _one_line(str(problem))
        super().__init__(f"{self.source}: {self.field}: {self.problem}")

    def __reduce__(self):  # picklable across processes
        return (type(self), (self.source, self.field, self.problem))


def _one_line(text: str) -> str:
    return " ".join(text.split())


# ----------------------------------------------------------------- trajectory
def _float_array(value, source, field, what):
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TrajectoryError(source, field,
                              f"{what} must form a rectangular array of numbers") from None
    return arr


def _held(splines: list, order: int, t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Derivative ``order`` of ``splines[0]`` at ``t``, the derivative splines made when
    first used (cached in ``splines``), held outside ``[t0, t1]``: the value clamped to
    the nearer end, every derivative zero."""
    spline = splines[order]
    if spline is None:
        spline = splines[order] = splines[0].derivative(order)
    out = spline(np.clip(t, t0, t1))
    if order > 0:
        out[(t < t0) | (t > t1)] = 0.0
    return out


class Trajectory:
    """Clamped degree-5 B-spline trajectory, Eq. 2.19-2.24.

    ``knots_s`` (M,) absolute times [s], ``control_points_m`` (n, 3) [m],
    ``M == n + degree + 1``; first and last knots repeated ``degree + 1``
    times (Eq. 2.23), interior knots strictly increasing (C^4).  Immutable.

    Yaw: one constant ``yaw_rad``, or a yaw spline, ``yaw_control_points_rad`` (n,)
    [rad] on the same knots and degree (a yaw rate for the trackers to feed forward).
    A yaw spline whose control points are all equal is that constant: such a
    trajectory is a constant-yaw one in every respect (:attr:`turns` is false).
    ``yaw_rad`` is then the yaw at the start.
    """

    __slots__ = (
        "_basis",
        "_splines",
        "_t0",
        "_t1",
        "_yaw_splines",
        "control_points_m",
        "degree",
        "knots_s",
        "source",
        "yaw_control_points_rad",
        "yaw_rad",
    )

    def __init__(self, knots_s, control_points_m, *, degree=DEGREE, yaw_rad=0.0,
                 yaw_control_points_rad=None, source="<memory>"):
        src = str(source)
        if not is_int(degree) or int(degree) != DEGREE:
            raise TrajectoryError(src, "degree", f"must be the integer {DEGREE}, got {degree!r}")
        p = DEGREE

        knots = _float_array(knots_s, src, "knots", "knots")
        if knots.ndim != 1:
            raise TrajectoryError(src, "knots", f"must be a 1-D list, got shape {knots.shape}")
        if not np.all(np.isfinite(knots)):
            raise TrajectoryError(src, "knots", "contains NaN or infinite values")
        if knots.size >= 2 and np.any(np.diff(knots) < 0):
            i = int(np.flatnonzero(np.diff(knots) < 0)[0])
            raise TrajectoryError(src, "knots", f"decreasing at index {i + 1} "
                                  f"({float(knots[i + 1]):g} < {float(knots[i]):g})")

        cp = _float_array(control_points_m, src, "control_points", "control points")
        if cp.ndim != 2 or cp.shape[1] != 3:
            raise TrajectoryError(src, "control_points",
                                  f"must be a list of [x, y, z] points, got shape {cp.shape}")
        if not np.all(np.isfinite(cp)):
            raise TrajectoryError(src, "control_points", "contains NaN or infinite values")
        n = cp.shape[0]
        if n < p + 1:
            raise TrajectoryError(src, "control_points",
                                  f"needs at least {p + 1} points, got {n}")
        if knots.size != n + p + 1:
            raise TrajectoryError(src, "knots", f"has {knots.size} values, expected "
                                  f"len(control_points) + degree + 1 = {n + p + 1}")
        t0, t1 = float(knots[0]), float(knots[-1])
        if not t1 > t0:
            raise TrajectoryError(src, "knots", "duration must be > 0 (last knot > first)")
        if np.any(knots[: p + 1] != t0) or np.any(knots[-(p + 1):] != t1):
            raise TrajectoryError(src, "knots", f"not clamped: first and last value must "
                                  f"each be repeated degree + 1 = {p + 1} times")
        interior = knots[p + 1: -(p + 1)]
        edges = np.concatenate(([t0], interior, [t1]))
        if np.any(np.diff(edges) <= 0):
            raise TrajectoryError(src, "knots", "interior knots must be strictly increasing "
                                  "and strictly inside (first, last); repeated knots lose C^4")

        if not is_real(yaw_rad) or not math.isfinite(float(yaw_rad)):
            raise TrajectoryError(src, "yaw", f"must be a finite number, got {yaw_rad!r}")
        yaw_cp = None
        if yaw_control_points_rad is not None:
            yaw_cp = _float_array(yaw_control_points_rad, src, "yaw", "yaw control points")
            if yaw_cp.shape != (n,) or not np.all(np.isfinite(yaw_cp)):
                raise TrajectoryError(src, "yaw", f"a yaw spline needs {n} finite control "
                                      f"points (one per position control point), got shape "
                                      f"{yaw_cp.shape}")
            yaw_rad = float(yaw_cp[0])  # clamped: the spline starts at its first point
            if np.all(yaw_cp == yaw_cp[0]):
                yaw_cp = None  # a constant: flown exactly as a constant-yaw trajectory
            else:
                yaw_cp.setflags(write=False)

        knots.setflags(write=False)
        cp.setflags(write=False)
        self.knots_s = knots
        self.control_points_m = cp
        self.degree = p
        self.yaw_rad = float(yaw_rad)
        self.yaw_control_points_rad = yaw_cp
        self._yaw_splines = None if yaw_cp is None else [BSpline(knots, yaw_cp, p), None, None]
        self.source = src
        self._t0, self._t1 = t0, t1
        # Eq. 2.24: derivative k is itself a B-spline of degree p - k (made when first used:
        # a pool of thousands of trajectories evaluates some only to order 2)
        self._splines = [BSpline(knots, cp, p), None, None, None, None]
        self._basis = None

    # ---------------------------------------------------------------- props
    @property
    def t_start_s(self) -> float:
        return self._t0

    @property
    def t_end_s(self) -> float:
        return self._t1

    @property
    def duration_s(self) -> float:
        return self._t1 - self._t0

    @property
    def n_control_points(self) -> int:
        return self.control_points_m.shape[0]

    @property
    def turns(self) -> bool:
        """Whether the yaw changes along the trajectory (a yaw spline)."""
        return self.yaw_control_points_rad is not None

    def yaw(self, t_s, order: int = 0) -> np.ndarray:
        """``psi^(order)(t)`` (T,): yaw [rad], yaw rate [rad/s] or yaw acceleration
        [rad/s^2].  Outside the span the yaw holds its end value, its derivatives zero;
        a constant-yaw trajectory gives ``yaw_rad`` and zeros."""
        if not is_int(order) or not 0 <= order <= 2:
            raise ConfigError(f"yaw order must be an integer in 0..2, got {order!r}")
        t = self._times(t_s)
        if self._yaw_splines is None:
            return np.full(t.shape, self.yaw_rad) if order == 0 else np.zeros(t.shape)
        return _held(self._yaw_splines, order, t, self._t0, self._t1)

    def __repr__(self) -> str:
        return (f"Trajectory(n_control_points={self.n_control_points}, "
                f"t=[{self._t0:.3f}, {self._t1:.3f}] s, source={self.source!r})")

    # ----------------------------------------------------------- evaluation
    def _times(self, t_s) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        if t.ndim == 0:
            t = t.reshape(1)
        elif t.ndim != 1:
            raise ConfigError(f"t_s must be a scalar or a 1-D array, got shape {t.shape}")
        if np.isnan(t).any():
            raise ConfigError("t_s contains NaN")
        return t

    def _eval(self, order: int, t: np.ndarray) -> np.ndarray:
        """Outside the span the reference holds its end point: position clamped,
        every derivative zero (a clamped spline's jerk and snap are not zero at
        its ends, and a tracker that feeds them forward must not keep them)."""
        return _held(self._splines, order, t, self._t0, self._t1)

    def evaluate(self, t_s, order: int = 0) -> np.ndarray:
        """``P^(order)(t)`` (Eq. 2.19, 2.24), (T, 3).  Outside the span the
        reference holds: position at the nearer end, derivatives zero.

        order 0..4: position [m], velocity [m/s], acceleration [m/s^2],
        jerk [m/s^3], snap [m/s^4].  A scalar t gives shape (1, 3).
        """
        if not is_int(order) or not 0 <= order <= 4:
            raise ConfigError(f"order must be an integer in 0..4, got {order!r}")
        return self._eval(order, self._times(t_s))

    def evaluate_all(self, t_s) -> np.ndarray:
        """Position..snap stacked: (T, 5, 3), index 1 is order (Eq. 2.24)."""
        t = self._times(t_s)
        out = np.empty((t.shape[0], 5, 3))
        for k in range(5):
            out[:, k, :] = self._eval(k, t)
        return out

    def reference(self, t_s) -> dict:
        """Reference dict: ``pos_m, vel_m_s, acc_m_s2, jerk_m_s3, snap_m_s4``, each (T, 3)."""
        t = self._times(t_s)
        keys = ("pos_m", "vel_m_s", "acc_m_s2", "jerk_m_s3", "snap_m_s4")
        return {key: self._eval(k, t) for k, key in enumerate(keys)}

    def basis_matrix(self, t_s, order: int = 0) -> np.ndarray:
        """``B^(order)_{i,5}(t)`` (Eq. 2.20-2.21, 2.24) as (T, n):
        ``evaluate(t, order) == basis_matrix(t, order) @ control_points_m``."""
        if not is_int(order) or not 0 <= order <= 4:
            raise ConfigError(f"order must be an integer in 0..4, got {order!r}")
        if self._basis is None:
            self._basis = BSpline(self.knots_s, np.eye(self.n_control_points), self.degree)
        t = self._times(t_s)
        out = self._basis(np.clip(t, self._t0, self._t1), nu=order)
        if order > 0:
            out[(t < self._t0) | (t > self._t1)] = 0.0
        return out

    # --------------------------------------------------------- time scaling
    def time_scaled(self, factor) -> Trajectory:
        """Stretch time by ``factor``: knots ``t0 + (u - t0) * factor``, same
        control points; velocity scales 1/factor, acceleration 1/factor^2."""
        if not is_real(factor) or not math.isfinite(float(factor)) or not factor > 0:
            raise ConfigError(f"time-scale factor: must be finite and > 0, got {factor!r}")
        knots = self._t0 + (self.knots_s - self._t0) * float(factor)
        return Trajectory(knots, self.control_points_m, degree=self.degree,
                          yaw_rad=self.yaw_rad, yaw_control_points_rad=self.yaw_control_points_rad,
                          source=self.source)

    # ------------------------------------------------------------- file I/O
    def to_dict(self) -> dict:
        """File document (docs/spec.md §7); floats round-trip bit-exactly through JSON.
        ``yaw``: the constant, or the yaw spline's control points."""
        yaw = (self.yaw_rad if self.yaw_control_points_rad is None else
               [float(v) for v in self.yaw_control_points_rad])
        return {"format": FORMAT_TAG, "degree": self.degree,
                "knots": [float(u) for u in self.knots_s],
                "control_points": [[float(v) for v in row] for row in self.control_points_m],
                "yaw": yaw}

    @classmethod
    def from_dict(cls, d, source="<memory>") -> Trajectory:
        """Build from a file document (docs/spec.md §7); ``yaw`` is optional (default 0):
        a number, or a list of yaw control points [rad], one per position control point
        (a yaw spline on the same knots).  Unknown keys are ignored."""
        src = str(source)
        if not isinstance(d, dict):
            raise TrajectoryError(src, "document", f"must be a JSON object, got {type(d).__name__}")
        for key in ("format", "degree", "knots", "control_points"):
            if key not in d:
                raise TrajectoryError(src, key, "missing")
        if d["format"] != FORMAT_TAG:
            raise TrajectoryError(src, "format", f"expected {FORMAT_TAG!r}, got {d['format']!r}")
        degree = d["degree"]
        if not is_int(degree):
            raise TrajectoryError(src, "degree", f"must be the integer {DEGREE}, got {degree!r}")
        knots = d["knots"]
        if not isinstance(knots, list) or not all(is_real(u) for u in knots):
            raise TrajectoryError(src, "knots", "must be a list of numbers")
        cps = d["control_points"]
        if not isinstance(cps, list) or not all(
                isinstance(row, list) and all(is_real(v) for v in row) for row in cps):
            raise TrajectoryError(src, "control_points", "must be a list of [x, y, z] number lists")
        if any(len(row) != 3 for row in cps):
            i = next(i for i, row in enumerate(cps) if len(row) != 3)
            raise TrajectoryError(src, "control_points",
                                  f"point {i} has {len(cps[i])} coordinates, expected 3")
        yaw = d.get("yaw", 0.0)
        if isinstance(yaw, list):
            if not all(is_real(v) for v in yaw):
                raise TrajectoryError(src, "yaw", "a yaw spline must be a list of numbers")
            return cls(knots, cps, degree=degree, yaw_control_points_rad=yaw, source=src)
        if not is_real(yaw):
            raise TrajectoryError(src, "yaw", f"must be a number or a list of numbers (a yaw "
                                  f"spline), got {yaw!r}")
        return cls(knots, cps, degree=degree, yaw_rad=yaw, source=src)

    def save(self, path) -> None:
        """Write the JSON file atomically (temporary file + rename), creating
        the parent folder if needed."""
        from agiletrack.core._io import write_text
        write_text(path, json.dumps(self.to_dict(), allow_nan=False) + "\n")

    # ---------------------------------------------------------------- fitting
    @classmethod
    def fit_samples(cls, t_s, pos_m, n_control_points=None,
                    source="<memory>") -> Trajectory:
        """Least-squares degree-5 fit of samples (T,), (T, 3) on a clamped
        uniform knot vector (Eq. 2.23).  Default ``n_control_points``: about one
        per 0.25 s, at least 6, at most T // 2 (never more than T)."""
        src = str(source)
        t = _float_array(t_s, src, "t", "times")
        pos = _float_array(pos_m, src, "pos", "positions")
        if t.ndim != 1:
            raise TrajectoryError(src, "t", f"must be 1-D, got shape {t.shape}")
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] != t.shape[0]:
            raise TrajectoryError(src, "pos", f"must have shape ({t.shape[0]}, 3), got {pos.shape}")
        if not np.all(np.isfinite(t)):
            raise TrajectoryError(src, "t", "contains NaN or infinite values")
        if not np.all(np.isfinite(pos)):
            raise TrajectoryError(src, "pos", "contains NaN or infinite values")
        n_samples = t.shape[0]
        if n_samples < _FIT_MIN_CONTROL_POINTS:
            raise TrajectoryError(src, "t", f"needs at least {_FIT_MIN_CONTROL_POINTS} samples, "
                                  f"got {n_samples}")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise TrajectoryError(src, "t", f"must be strictly increasing (sample {bad[0] + 1})")
        duration = float(t[-1] - t[0])
        if n_control_points is None:
            n = round(duration / FIT_SECONDS_PER_CONTROL_POINT) + 1
            n = min(max(n, _FIT_MIN_CONTROL_POINTS), max(n_samples // 2, _FIT_MIN_CONTROL_POINTS))
        else:
            if not is_int(n_control_points):
                raise TrajectoryError(src, "n_control_points",
                                      f"must be an integer, got {n_control_points!r}")
            n = int(n_control_points)
            if not _FIT_MIN_CONTROL_POINTS <= n <= n_samples:
                raise TrajectoryError(src, "n_control_points", f"must be in "
                                      f"{_FIT_MIN_CONTROL_POINTS}..{n_samples}, got {n}")
        knots = _uniform_clamped_knots(float(t[0]), float(t[-1]), n)
        try:
            spline = make_lsq_spline(t, pos, knots, k=DEGREE, axis=0)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise TrajectoryError(src, "t", f"samples cannot be fitted with {n} control "
                                  f"points: {exc}") from None
        return cls(knots, spline.c, degree=DEGREE, source=src)


def _uniform_clamped_knots(t0_s: float, t1_s: float, n_control_points: int) -> np.ndarray:
    """Eq. 2.23: ``degree + 1`` copies of each end, uniform interior knots."""
    n_spans = n_control_points - DEGREE
    interior = t0_s + (t1_s - t0_s) * (np.arange(1, n_spans) / n_spans)
    return np.concatenate((np.full(DEGREE + 1, t0_s), interior, np.full(DEGREE + 1, t1_s)))


# ------------------------------------------------------ interpolation and conversion
# interpolate_waypoints: knot spans per waypoint interval.  decision: three, so that
# position, velocity and acceleration given at every waypoint (3 conditions each) still
# leave the minimum-snap problem its freedom (3T + 2 control points for T waypoints)
INTERP_SPANS_PER_INTERVAL = 3
# dense least-squares systems: beyond this many waypoints a file is a flight's samples,
# for the least-squares fit (``fit="lsq"``), not waypoints
INTERP_MAX_WAYPOINTS = 500
# fit_pieces: the degree-5 fit of a piecewise polynomial must stay within
# this of it everywhere (checked on a dense grid), with the spans per piece doubled from
# POLY_FIT_SPANS up to POLY_FIT_MAX_SPANS until it does
POLY_FIT_TOL_M = 1e-4
POLY_FIT_SPANS = 2
POLY_FIT_MAX_SPANS = 16
_POLY_SAMPLES_PER_SPAN = 12
_POLY_CHECK_PER_SPAN = 40


def _span_knots(breaks_s: np.ndarray, spans: int) -> np.ndarray:
    """A clamped degree-5 knot vector with ``spans`` equal spans in each interval of
    ``breaks_s`` (the breaks themselves are knots): :func:`_dense_grid`'s points, the
    ends repeated."""
    return np.concatenate((np.full(DEGREE, breaks_s[0]), _dense_grid(breaks_s, spans),
                           np.full(DEGREE, breaks_s[-1])))


def _basis(knots: np.ndarray, t: np.ndarray, order: int) -> np.ndarray:
    n = knots.size - DEGREE - 1
    return BSpline(knots, np.eye(n), DEGREE)(t, nu=order)


def _snap_gram(knots: np.ndarray) -> np.ndarray:
    """``Q`` with ``c^T Q c`` = the integral of the squared snap over the span (snap is
    linear on each span: two-point Gauss-Legendre quadrature is exact)."""
    lo, hi = knots[DEGREE:-DEGREE - 1], knots[DEGREE + 1:-DEGREE]
    keep = hi > lo
    lo, hi = lo[keep], hi[keep]
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    g = 1.0 / math.sqrt(3.0)
    t = np.concatenate((mid - g * half, mid + g * half))
    w = np.concatenate((half, half))
    b4 = _basis(knots, t, 4)
    return b4.T @ (w[:, None] * b4)


def _solve_constrained(hess: np.ndarray, grad: np.ndarray, rows: np.ndarray,
                       rhs: np.ndarray, source: str, what: str) -> np.ndarray:
    """``argmin c^T H c / 2 + g^T c`` subject to ``rows @ c = rhs`` (each of the three
    axes a column of ``g`` and ``rhs``), by its KKT system."""
    from scipy.linalg import LinAlgError, solve
    n, m = hess.shape[0], rows.shape[0]
    scale = float(np.abs(hess).max()) or 1.0  # the same minimiser, a conditioned system
    kkt = np.zeros((n + m, n + m))
    kkt[:n, :n] = hess / scale
    kkt[:n, n:] = rows.T
    kkt[n:, :n] = rows
    try:
        sol = solve(kkt, np.vstack((-grad / scale, rhs)), assume_a="sym")
    except (LinAlgError, ValueError) as exc:
        raise TrajectoryError(source, what, f"the conditions cannot all be met ({exc})") from None
    return sol[:n]


def interpolate_waypoints(t_s, pos_m, vel_m_s=None, acc_m_s2=None, *, yaw_rad=None,
                          yaw_rate_rad_s=None, source="<memory>") -> Trajectory:
    """The minimum-snap degree-5 trajectory through every waypoint.

    ``t_s`` (T,) strictly increasing, ``pos_m`` (T, 3); ``vel_m_s`` and ``acc_m_s2``
    (T, 3) or None, NaN where free.  At each end the vehicle is at rest (velocity and
    acceleration zero) in every component whose end velocity is not given; an end
    velocity that is given leaves that end's acceleration free unless it is given too.
    Knots: every waypoint, and ``INTERP_SPANS_PER_INTERVAL`` equal spans between two.
    The snap's squared integral is minimised subject to every condition, which the
    curve meets to rounding.  ``yaw_rad`` (T,) or None: a yaw at every waypoint, met the
    same way by a yaw spline, unwrapped first (a turn through +-pi goes the short way);
    ``yaw_rate_rad_s`` (T,) or None, NaN where free: its yaw rate there.  At each end
    whose yaw rate is not given the yaw is at rest (rate and acceleration zero)."""
    src = str(source)
    t = _float_array(t_s, src, "t", "times")
    pos = _float_array(pos_m, src, "pos", "positions")
    count = t.shape[0] if t.ndim == 1 else 0
    if t.ndim != 1 or count < 2:
        raise TrajectoryError(src, "t", f"needs at least 2 waypoints, got {count}")
    if count > INTERP_MAX_WAYPOINTS:
        raise TrajectoryError(src, "t", f"{count} waypoints: interpolation takes at most "
                              f"{INTERP_MAX_WAYPOINTS}; fit samples by least squares instead "
                              "(--fit lsq)")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise TrajectoryError(src, "t", "times must be finite and strictly increasing")
    if pos.shape != (count, 3) or not np.all(np.isfinite(pos)):
        raise TrajectoryError(src, "pos", f"must be finite, shape ({count}, 3)")
    given = {}
    for order, arr, name in ((1, vel_m_s, "vel"), (2, acc_m_s2, "acc")):
        a = np.full((count, 3), np.nan) if arr is None else _float_array(arr, src, name, name)
        if a.shape != (count, 3) or np.any(np.isinf(a)):
            raise TrajectoryError(src, name, f"must be finite or NaN (free), shape ({count}, 3)")
        given[order] = a.copy()
    for end in (0, -1):  # rest unless told otherwise
        free_v = np.isnan(given[1][end])
        given[2][end][free_v & np.isnan(given[2][end])] = 0.0
        given[1][end][free_v] = 0.0
    knots = _span_knots(t, INTERP_SPANS_PER_INTERVAL)
    rows, rhs = [_basis(knots, t, 0)], [pos]
    for order in (1, 2):  # a row per waypoint with a condition, NaN in its free axes
        at = np.flatnonzero(~np.isnan(given[order]).all(axis=1))
        if at.size:
            rows.append(_basis(knots, t[at], order))
            rhs.append(given[order][at])
    a_all, b_all = np.vstack(rows), np.vstack(rhs)
    q = _snap_gram(knots)
    cp = np.empty((knots.size - DEGREE - 1, 3))
    masks = ~np.isnan(b_all)  # the axes with the same conditions share one solve
    for axes in _groups(masks):
        use = masks[:, axes[0]]
        cp[:, axes] = _solve_constrained(q, np.zeros((q.shape[0], len(axes))), a_all[use],
                                         b_all[np.ix_(use, axes)], src, "t")
    yaw_cp = None
    if yaw_rad is not None:
        yaw = _float_array(yaw_rad, src, "yaw", "yaw")
        if yaw.shape != (count,) or not np.all(np.isfinite(yaw)):
            raise TrajectoryError(src, "yaw", f"must be finite, shape ({count},)")
        rate = (np.full(count, np.nan) if yaw_rate_rad_s is None else
                _float_array(yaw_rate_rad_s, src, "yawrate", "yaw rate").copy())
        if rate.shape != (count,) or np.any(np.isinf(rate)):
            raise TrajectoryError(src, "yawrate", f"must be finite or NaN (free), shape ({count},)")
        rest = [end for end in (0, count - 1) if np.isnan(rate[end])]
        rate[rest] = 0.0
        at = np.flatnonzero(~np.isnan(rate))
        yaw = np.unwrap(yaw)
        if np.all(yaw == yaw[0]) and np.all(rate[at] == 0.0):  # one yaw: that constant
            yaw_cp = np.full(cp.shape[0], yaw[0])
        else:
            a_yaw = np.vstack([_basis(knots, t, 0), _basis(knots, t[at], 1),
                               _basis(knots, t[rest], 2)])
            b_yaw = np.concatenate([yaw, rate[at], np.zeros(len(rest))])[:, None]
            yaw_cp = _solve_constrained(q, np.zeros((q.shape[0], 1)), a_yaw, b_yaw, src,
                                        "yaw")[:, 0]
    return Trajectory(knots, cp, yaw_control_points_rad=yaw_cp, source=src)


def _groups(masks: np.ndarray) -> list[list[int]]:
    groups: list[list[int]] = []
    for axis in range(masks.shape[1]):
        for g in groups:
            if np.array_equal(masks[:, g[0]], masks[:, axis]):
                g.append(axis)
                break
        else:
            groups.append([axis])
    return groups


def evaluate_pieces(breaks_s, coeffs, t_s, order: int = 0) -> np.ndarray:
    """``(T, A)``: derivative ``order`` of the piecewise polynomial ``coeffs`` ``(P, A, K)``
    (ascending powers) at ``t_s``."""
    t = np.clip(np.asarray(t_s, dtype=float), breaks_s[0], breaks_s[-1])
    j = np.clip(np.searchsorted(breaks_s, t, side="right") - 1, 0, coeffs.shape[0] - 1)
    tau = t - breaks_s[j]
    k = coeffs.shape[2]
    out = np.zeros((t.size, coeffs.shape[1]))
    for p in range(order, k):
        scale = math.perm(p, order)
        out += scale * coeffs[j, :, p] * (tau ** (p - order))[:, None]
    return out


def fit_pieces(breaks_s: np.ndarray, coeffs: np.ndarray, *, yaw_rad: float = 0.0,
               source="<memory>") -> tuple[Trajectory, float]:
    """The degree-5 trajectory nearest (least squares on a dense grid) to a piecewise
    polynomial ``coeffs`` ``(P, 3, K)`` (x, y, z), or ``(P, 4, K)`` with the yaw [rad] as
    a fourth axis (a yaw spline; else the constant ``yaw_rad``), meeting its position,
    velocity and acceleration at both ends exactly;
    knots at every break and ``POLY_FIT_SPANS`` (doubled as needed, to
    ``POLY_FIT_MAX_SPANS``) equal spans in each piece, until it stays within
    ``POLY_FIT_TOL_M``.  Returns it and its worst deviation [m] on the check grid."""
    src = str(source)
    ends = np.array([breaks_s[0], breaks_s[-1]])
    spans = POLY_FIT_SPANS
    while True:
        knots = _span_knots(breaks_s, spans)
        grid = _dense_grid(breaks_s, spans * _POLY_SAMPLES_PER_SPAN)
        b = _basis(knots, grid, 0)
        y = evaluate_pieces(breaks_s, coeffs, grid)
        rows = np.vstack([_basis(knots, ends, k) for k in range(3)])
        rhs = np.vstack([evaluate_pieces(breaks_s, coeffs, ends, k) for k in range(3)])
        cp = _solve_constrained(b.T @ b, -(b.T @ y), rows, rhs, src, "coefficients")
        traj = Trajectory(knots, cp[:, :3], yaw_rad=yaw_rad,
                          yaw_control_points_rad=cp[:, 3] if cp.shape[1] == 4 else None,
                          source=src)
        check = _dense_grid(breaks_s, spans * _POLY_CHECK_PER_SPAN)
        worst = float(np.abs(traj.evaluate(check) - evaluate_pieces(breaks_s, coeffs[:, :3],
                                                                    check)).max())
        if worst <= POLY_FIT_TOL_M or spans >= POLY_FIT_MAX_SPANS:
            return traj, worst
        spans *= 2


def _dense_grid(breaks_s: np.ndarray, per_piece: int) -> np.ndarray:
    """``per_piece`` equal steps in each interval of ``breaks_s``, both ends included."""
    frac = np.arange(per_piece) / per_piece
    inner = (breaks_s[:-1, None] + np.diff(breaks_s)[:, None] * frac[None, :]).ravel()
    return np.append(inner, breaks_s[-1])


def to_pieces(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory as polynomial pieces, exactly (each knot span of a degree-5 spline
    is a quintic): ``(durations_s (P,), coeffs (P, A, 6))`` in ascending powers of the
    time since each piece's start, A = 3 (x, y, z) or 4 with a yaw spline (its yaw
    last)."""
    from scipy.interpolate import PPoly
    axes = [traj.control_points_m[:, a] for a in range(3)]
    if traj.turns:
        axes.append(traj.yaw_control_points_rad)
    pps = [PPoly.from_spline(BSpline(traj.knots_s, c, DEGREE)) for c in axes]
    x = pps[0].x
    keep = np.flatnonzero(np.diff(x) > 0)
    coeffs = np.stack([pp.c[::-1, keep].T for pp in pps], axis=1)  # (P, 3, 6)
    return np.diff(x)[keep], coeffs
