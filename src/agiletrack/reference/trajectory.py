"""Degree-5 clamped B-spline trajectories (thesis §2.3, docs/spec.md §3 and §7).

A trajectory is the flat output ``P(t) = sum_i P_i B_{i,5}(t)`` (Eq. 2.19) on a
clamped knot vector (Eq. 2.22-2.23) of absolute times in seconds; its
derivatives (Eq. 2.24) give velocity, acceleration, jerk and snap.  Basis
functions (Eq. 2.20-2.21) are evaluated by :class:`scipy.interpolate.BSpline`.

Also here: the trajectory file format (docs/spec.md §7), the feasibility check of
§2.3.2 (Eq. 2.26-2.28), time scaling, and the thesis Monte Carlo distribution
(docs/spec.md §3, "thesis" suite).

Conventions: SI units, NWU inertial frame (z up), times ``(T,)``, outputs
``(T, 3)``.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline

from agiletrack.core.checks import is_int, is_real
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams

__all__ = [
    "DEGREE",
    "FORMAT_TAG",
    "SAMPLE_DT_S",
    "THESIS_ALTITUDE_M",
    "THESIS_NOMINAL_DURATION_S",
    "THESIS_N_WAYPOINTS",
    "THESIS_RATIO_RANGE",
    "THESIS_WAYPOINT_SPAN_M",
    "WALL_STOP_MARGIN_M",
    "Constraint",
    "FeasibilityReport",
    "Trajectory",
    "TrajectoryError",
    "Violation",
    "check_feasibility",
    "hover_trajectory",
    "load_trajectory",
    "scale_to_feasible",
    "thesis_suite",
    "thesis_trajectory",
    "wall_stop_suite",
    "wall_stop_variant",
]

FORMAT_TAG = "agiletrack.bspline/1"
DEGREE = 5  # Eq. 2.19 with p = 5: C^4 continuity, snap is continuous

# Feasibility sampling step (non-physical choice): 2 ms is 5x finer than the
# 100 Hz outer loop; peak errors from sampling are ~1e-5 relative.
SAMPLE_DT_S = 2e-3
# Evaluate long trajectories in chunks of this many samples to bound memory.
_CHUNK_SAMPLES = 65536

# fit_samples default: about one control point per this many seconds.
FIT_SECONDS_PER_CONTROL_POINT = 0.25
_FIT_MIN_CONTROL_POINTS = DEGREE + 1

# scale_to_feasible: relative bracket width at which bisection stops.
_SCALE_REL_TOL = 1e-4
_SCALE_MAX_DOUBLINGS = 64

# Thesis distribution (docs/spec.md §3).  Geometry choices of the thesis, not physics.
THESIS_ALTITUDE_M = 1.0
# waypoints uniform in [0, this]^2 m (the flight box is core.arena.THESIS_BOX_M, 0..4 m)
THESIS_WAYPOINT_SPAN_M = 3.5
THESIS_N_WAYPOINTS = 6
THESIS_RATIO_RANGE = (0.50, 0.95)  # target peak a_h / a_max(v_h)
# Knot span before scaling; only a reference, the final duration comes from
# the time scaling (factor bracket below is relative to it).
THESIS_NOMINAL_DURATION_S = 5.0
_THESIS_END_REPEATS = 3  # first/last waypoint repeated: v = a = 0 at the ends
# Bisection on the scale factor: fixed power-of-two bracket and a fixed
# iteration count, so midpoints are exact binary fractions and the result is
# bit-identical everywhere.
_THESIS_FACTOR_BRACKET = (1.0 / 64.0, 64.0)
_THESIS_BISECTION_STEPS = 48
_THESIS_RATIO_SAMPLES = 4097  # fixed grid on the nominal span
_THESIS_RATIO_TOL = 1e-3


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


class Trajectory:
    """Clamped degree-5 B-spline trajectory, Eq. 2.19-2.24.

    ``knots_s`` (M,) absolute times [s], ``control_points_m`` (n, 3) [m],
    ``M == n + degree + 1``; first and last knots repeated ``degree + 1``
    times (Eq. 2.23), interior knots strictly increasing (C^4).  Immutable.
    """

    __slots__ = (
        "_basis",
        "_splines",
        "_t0",
        "_t1",
        "control_points_m",
        "degree",
        "knots_s",
        "source",
        "yaw_rad",
    )

    def __init__(self, knots_s, control_points_m, *, degree=DEGREE, yaw_rad=0.0,
                 source="<memory>"):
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

        knots.setflags(write=False)
        cp.setflags(write=False)
        self.knots_s = knots
        self.control_points_m = cp
        self.degree = p
        self.yaw_rad = float(yaw_rad)
        self.source = src
        self._t0, self._t1 = t0, t1
        spline = BSpline(knots, cp, p)
        # Eq. 2.24: derivative k is itself a B-spline of degree p - k.
        self._splines = (spline,) + tuple(spline.derivative(k) for k in range(1, 5))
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
        out = self._splines[order](np.clip(t, self._t0, self._t1))
        if order > 0:
            out[(t < self._t0) | (t > self._t1)] = 0.0
        return out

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
            raise ConfigError(f"time-scale factor must be finite and > 0, got {factor!r}")
        knots = self._t0 + (self.knots_s - self._t0) * float(factor)
        return Trajectory(knots, self.control_points_m, degree=self.degree,
                          yaw_rad=self.yaw_rad, source=self.source)

    # ------------------------------------------------------------- file I/O
    def to_dict(self) -> dict:
        """File document (docs/spec.md §7); floats round-trip bit-exactly through JSON."""
        return {"format": FORMAT_TAG, "degree": self.degree,
                "knots": [float(u) for u in self.knots_s],
                "control_points": [[float(v) for v in row] for row in self.control_points_m],
                "yaw": self.yaw_rad}

    @classmethod
    def from_dict(cls, d, source="<memory>") -> Trajectory:
        """Build from a file document (docs/spec.md §7); ``yaw`` is optional (default 0).
        Unknown keys are ignored."""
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
        if not is_real(yaw):
            raise TrajectoryError(src, "yaw", f"must be a number, got {yaw!r}")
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


# ---------------------------------------------------------------- file loading
_CSV_REQUIRED = ("t", "x", "y", "z")
_CSV_OPTIONAL = ("vx", "vy", "vz", "ax", "ay", "az")


def load_trajectory(path) -> Trajectory:
    """Read a ``*.json`` file (docs/spec.md §7) or fit a ``*.csv`` of samples
    (header ``t,x,y,z`` [+ ``vx,vy,vz,ax,ay,az``], positions are fitted)."""
    src = str(path)
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in (".json", ".csv"):
        raise TrajectoryError(src, "file", f"unsupported extension {p.suffix!r} "
                              "(expected .json or .csv)")
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise TrajectoryError(src, "file", "no such file") from None
    except IsADirectoryError:
        raise TrajectoryError(src, "file", "is a directory") from None
    except PermissionError:
        raise TrajectoryError(src, "file", "permission denied") from None
    except OSError as exc:
        raise TrajectoryError(src, "file", f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise TrajectoryError(src, "file", "not UTF-8 text") from None
    if ext == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise TrajectoryError(src, "json", f"invalid JSON at line {exc.lineno} column "
                                  f"{exc.colno}: {exc.msg}") from None
        except RecursionError:
            raise TrajectoryError(src, "json", "nested too deeply") from None
        return Trajectory.from_dict(doc, source=src)
    return _load_csv(text, src)


def _load_csv(text: str, src: str) -> Trajectory:
    rows = [row for row in csv.reader(io.StringIO(text)) if any(c.strip() for c in row)]
    if not rows:
        raise TrajectoryError(src, "header", "file is empty")
    header = [c.strip().lower() for c in rows[0]]
    for name in header:
        if name not in _CSV_REQUIRED + _CSV_OPTIONAL:
            raise TrajectoryError(src, "header", f"unknown column {name!r} (allowed: "
                                  f"{','.join(_CSV_REQUIRED + _CSV_OPTIONAL)})")
        if header.count(name) > 1:
            raise TrajectoryError(src, "header", f"duplicate column {name!r}")
    for name in _CSV_REQUIRED:
        if name not in header:
            raise TrajectoryError(src, "header", f"missing column {name!r} "
                                  "(need t,x,y,z)")
    data = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:]):
        line = r + 2
        if len(row) != len(header):
            raise TrajectoryError(src, f"row {line}", f"has {len(row)} values, "
                                  f"expected {len(header)}")
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise TrajectoryError(src, header[j], f"row {line}: not a number: "
                                      f"{cell.strip()!r}") from None
            if not math.isfinite(v):
                raise TrajectoryError(src, header[j], f"row {line}: NaN or infinite value")
            data[r, j] = v
    col = {name: j for j, name in enumerate(header)}
    t = data[:, col["t"]]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise TrajectoryError(src, "t", f"row {bad[0] + 3}: times must be strictly increasing")
    pos = data[:, [col["x"], col["y"], col["z"]]]
    return Trajectory.fit_samples(t, pos, source=src)


# ----------------------------------------------------------------- feasibility
class Constraint(enum.Enum):
    """Dynamical constraints of §2.3.2, in reporting order."""

    HORIZONTAL_SPEED = "horizontal_speed"
    CLIMB_RATE = "climb_rate"
    HORIZONTAL_ACCEL = "horizontal_accel"
    THRUST = "thrust"


_UNITS = {Constraint.HORIZONTAL_SPEED: "m/s", Constraint.CLIMB_RATE: "m/s",
          Constraint.HORIZONTAL_ACCEL: "m/s^2", Constraint.THRUST: "N"}
_CONSTRAINTS = tuple(Constraint)


@dataclass(frozen=True)
class Violation:
    """One violated constraint at one time; ``margin = limit - value`` (< 0)."""

    constraint: Constraint
    time_s: float
    value: float
    limit: float
    margin: float

    def __str__(self) -> str:
        return (f"{self.constraint.value} exceeds its limit at t={self.time_s:.3f} s: "
                f"{self.value:.3f} > {self.limit:.3f} {_UNITS[self.constraint]} "
                f"(margin {self.margin:.3f})")

    def to_dict(self) -> dict:
        return {"constraint": self.constraint.value, "time_s": self.time_s,
                "value": self.value, "limit": self.limit, "margin": self.margin}


def _json_float(x: float):
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class FeasibilityReport:
    """Result of :func:`check_feasibility`; peaks over all samples.

    ``peak_accel_ratio`` is max of ``a_h / a_max(v_h)`` (Eq. 2.27); it is
    ``inf`` where ``a_max(v_h) <= 0`` (beyond the Eq. 2.28b speed).
    """

    feasible: bool
    first_violation: Violation | None
    peak_horizontal_speed_m_s: float
    peak_climb_rate_m_s: float
    peak_horizontal_accel_m_s2: float
    peak_accel_ratio: float
    peak_speed_m_s: float
    peak_accel_m_s2: float
    peak_thrust_n: float

    def to_dict(self) -> dict:
        """JSON-able dict (Enum as its value, non-finite floats as ``None``)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Violation):
                v = v.to_dict()
            elif isinstance(v, float):
                v = _json_float(v)
            out[f.name] = v
        return out


def _sample_times(traj: Trajectory, dt_s: float, window=None) -> np.ndarray:
    t0, t1 = traj.t_start_s, traj.t_end_s
    if window is not None:
        t0, t1 = max(t0, float(window[0])), min(t1, float(window[1]))
        if t1 <= t0:
            return np.array([t0])
    n = math.ceil((t1 - t0) / dt_s - 1e-9) + 1
    return np.linspace(t0, t1, max(n, 2))


def check_feasibility(traj: Trajectory, params: CrazyflieParams = CRAZYFLIE,
                      dt_s: float = SAMPLE_DT_S, window=None) -> FeasibilityReport:
    """Check §2.3.2 / docs/spec.md §3 on a uniform grid (endpoints included, step <= dt),
    over the whole span or only ``window = (t0, t1)`` (a local re-plan):

    - horizontal speed ``|v_xy| <= v_max`` (Eq. 2.28b);
    - climb rate ``v_z <= v_climb`` (Eq. 2.28a; descent unconstrained);
    - horizontal acceleration ``|a_xy| <= a_max(|v_xy|)`` (Eq. 2.27);
    - thrust ``|m (a + g e_z) + k v|v|| <= T_max`` (Eq. 2.25, drag
      ``k v_i |v_i|`` per inertial axis: an approximation of body-axis drag).
    """
    if not is_real(dt_s) or not math.isfinite(dt_s) or not dt_s > 0:
        raise ConfigError(f"dt_s must be finite and > 0, got {dt_s!r}")
    t_all = _sample_times(traj, float(dt_s), window)
    m, g, k = params.mass_kg, params.gravity_m_s2, params.drag_k_kg_m
    limits = (params.max_forward_speed_m_s, params.max_climb_rate_m_s, None, params.max_thrust_n)
    peaks = np.full(7, -np.inf)
    first = None
    for lo in range(0, t_all.size, _CHUNK_SAMPLES):
        t = t_all[lo: lo + _CHUNK_SAMPLES]
        v = traj.evaluate(t, 1)
        a = traj.evaluate(t, 2)
        v_h = np.hypot(v[:, 0], v[:, 1])
        a_h = np.hypot(a[:, 0], a[:, 1])
        a_lim = np.asarray(params.a_max_m_s2(v_h), dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(a_lim > 0, a_h / a_lim, np.inf)
        force = m * a + k * v * np.abs(v)
        force[:, 2] += m * g
        thrust = np.linalg.norm(force, axis=1)
        chunk_peaks = (v_h.max(), v[:, 2].max(), a_h.max(), ratio.max(),
                       np.linalg.norm(v, axis=1).max(), np.linalg.norm(a, axis=1).max(),
                       thrust.max())
        peaks = np.maximum(peaks, chunk_peaks)
        if first is None:
            values = (v_h, v[:, 2], a_h, thrust)
            lims = [np.full(t.size, limits[0]), np.full(t.size, limits[1]), a_lim,
                    np.full(t.size, limits[3])]
            bad = np.stack([val > lim for val, lim in zip(values, lims)])  # (4, T)
            any_bad = bad.any(axis=0)
            if any_bad.any():
                i = int(np.argmax(any_bad))
                c = int(np.argmax(bad[:, i]))  # first in Constraint order
                val, lim = float(values[c][i]), float(lims[c][i])
                first = Violation(_CONSTRAINTS[c], float(t[i]), val, lim, lim - val)
    return FeasibilityReport(
        feasible=first is None, first_violation=first,
        peak_horizontal_speed_m_s=float(peaks[0]), peak_climb_rate_m_s=float(peaks[1]),
        peak_horizontal_accel_m_s2=float(peaks[2]), peak_accel_ratio=float(peaks[3]),
        peak_speed_m_s=float(peaks[4]), peak_accel_m_s2=float(peaks[5]),
        peak_thrust_n=float(peaks[6]))


def scale_to_feasible(traj: Trajectory, params: CrazyflieParams = CRAZYFLIE
                      ) -> tuple[Trajectory, float]:
    """Smallest time-scale factor >= 1 (to ~1e-4 relative) that makes
    ``traj`` feasible; returns ``(scaled, factor)``, factor 1.0 if already
    feasible.  Feasibility is monotone in the factor: speeds scale 1/s,
    accelerations 1/s^2 and the thrust set is convex in 1/s^2."""
    if check_feasibility(traj, params).feasible:
        return traj, 1.0
    lo, hi = 1.0, 2.0
    for _ in range(_SCALE_MAX_DOUBLINGS):
        cand = traj.time_scaled(hi)
        if check_feasibility(cand, params).feasible:
            break
        lo, hi = hi, 2.0 * hi
    else:
        raise ConfigError(f"{traj.source}: no feasible time scaling up to {hi:g}")
    best = cand
    while (hi - lo) > _SCALE_REL_TOL * hi:
        mid = 0.5 * (lo + hi)
        cand = traj.time_scaled(mid)
        if check_feasibility(cand, params).feasible:
            hi, best = mid, cand
        else:
            lo = mid
    return best, hi


# --------------------------------------------------------- thesis distribution
def _thesis_shape(seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Control points, nominal knots and target ratio of the thesis distribution."""
    rng = np.random.Generator(np.random.PCG64(seed))
    xy = rng.uniform(0.0, THESIS_WAYPOINT_SPAN_M, size=(THESIS_N_WAYPOINTS, 2))
    rows = ([xy[0]] * _THESIS_END_REPEATS + list(xy[1:-1])
            + [xy[-1]] * _THESIS_END_REPEATS)
    cp = np.column_stack((np.array(rows), np.full(len(rows), THESIS_ALTITUDE_M)))
    knots = _uniform_clamped_knots(0.0, THESIS_NOMINAL_DURATION_S, cp.shape[0])
    ratio_target = rng.uniform(*THESIS_RATIO_RANGE)
    return cp, knots, float(ratio_target)


def thesis_trajectory(seed: int, params: CrazyflieParams = CRAZYFLIE) -> Trajectory:
    """One trajectory of the thesis suite (docs/spec.md §3): 2-D at 1.0 m, waypoints
    uniform in [0, 3.5]^2, at rest at both ends, time-scaled so that the peak of
    ``a_h / a_max(v_h)`` (Eq. 2.27) equals a target drawn in [0.50, 0.95].
    Bit-identical for a given seed (fixed-bracket, fixed-step bisection)."""
    if not is_int(seed) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    cp, knots, target = _thesis_shape(int(seed))
    nominal = Trajectory(knots, cp, source=f"thesis:{int(seed)}")
    tau = np.linspace(0.0, THESIS_NOMINAL_DURATION_S, _THESIS_RATIO_SAMPLES)
    v = nominal.evaluate(tau, 1)
    a = nominal.evaluate(tau, 2)
    v_h2 = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]
    a_h = np.hypot(a[:, 0], a[:, 1])
    a0 = params.a_max_m_s2(0.0)
    c = params.drag_k_kg_m / params.mass_kg

    def ratio(s: float) -> float:
        # scaled by s: a_h / s^2 over a0 - c v_h^2 / s^2  ==  a_h / (a0 s^2 - c v_h^2)
        den = a0 * s * s - c * v_h2
        if np.any(den <= 0):
            return math.inf
        return float(np.max(a_h / den))

    lo, hi = _THESIS_FACTOR_BRACKET
    for _ in range(_THESIS_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if ratio(mid) > target:
            lo = mid
        else:
            hi = mid
    traj = nominal.time_scaled(hi)
    report = check_feasibility(traj, params)
    if not report.feasible or abs(report.peak_accel_ratio - target) > _THESIS_RATIO_TOL:
        raise RuntimeError(f"thesis_trajectory({seed}): scaling failed (target ratio "
                           f"{target:.4f}, got {report.peak_accel_ratio:.4f}, "
                           f"feasible={report.feasible})")
    return traj


def thesis_suite(n: int = 500, first_seed: int = 0,
                 params: CrazyflieParams = CRAZYFLIE) -> list[Trajectory]:
    """The Monte Carlo suite: ``thesis_trajectory(s)`` for seeds
    ``first_seed .. first_seed + n - 1`` (docs/spec.md §3)."""
    if not is_int(n) or n < 1:
        raise ConfigError(f"n must be an integer >= 1, got {n!r}")
    return [thesis_trajectory(first_seed + i, params) for i in range(int(n))]


# the waypoint square's gap to the far walls of the 0..4 m box: a larger margin would
# push a curve that spans the square out through them
_WALL_STOP_MARGIN_MAX_M = 0.5


def wall_stop_variant(traj: Trajectory, margin_m: float) -> Trajectory | None:
    """``traj`` moved along x or y so that it comes to rest ``margin_m`` from the
    nearer of the walls x = 0, y = 0 (the thesis box's lower walls, which the
    distribution's waypoints can touch), or ``None`` where its end is not its lowest
    control point on that axis (moving it would take another part closer; by the
    convex-hull property the moved curve stays >= ``margin_m`` from that wall).

    The wall-stop stress case: a reference that stops at a wall leaves a tracker no
    room to overshoot its last point (run 330 of the suite stops 0.34 mm from y = 0).
    """
    if not (is_real(margin_m) and 0.0 < margin_m < _WALL_STOP_MARGIN_MAX_M):
        raise ConfigError(f"margin_m: must be in (0, {_WALL_STOP_MARGIN_MAX_M}) m, got {margin_m!r}")
    cp = traj.control_points_m
    end = cp[-1]
    ax = int(np.argmin(end[:2]))
    if end[ax] > cp[:, ax].min():
        return None
    moved = cp.copy()
    moved[:, ax] += float(margin_m) - end[ax]
    return Trajectory(traj.knots_s, moved, yaw_rad=traj.yaw_rad,
                      source=f"{traj.source}+wall-stop")


WALL_STOP_MARGIN_M = 0.0005  # decision: the stress suite stops 0.5 mm from a wall


def wall_stop_suite(n: int = 500, first_seed: int = 0,
                    params: CrazyflieParams = CRAZYFLIE) -> tuple[list[Trajectory], list[int]]:
    """Stress suite: the first ``n`` thesis trajectories from ``first_seed`` on that
    have a :func:`wall_stop_variant`, each moved to stop ``WALL_STOP_MARGIN_M`` from a
    wall.  Returns the trajectories and their thesis seeds."""
    if not is_int(n) or n < 1:
        raise ConfigError(f"n must be an integer >= 1, got {n!r}")
    trajs, seeds = [], []
    seed = int(first_seed)
    while len(trajs) < n:
        v = wall_stop_variant(thesis_trajectory(seed, params), WALL_STOP_MARGIN_M)
        if v is not None:
            trajs.append(v)
            seeds.append(seed)
        seed += 1
    return trajs, seeds


# ------------------------------------------------- shapes outside the distribution
SHAPES = ("circle", "figure8", "climb")
SHAPE_SLOWDOWN = 1.15  # shapes fly 15 % slower than their fastest feasible timing
_SHAPE_SAMPLES = 801


def hover_trajectory(point_m=(1.0, 1.0, 1.0), duration_s: float = 10.0,
                     yaw_rad: float = 0.0) -> Trajectory:
    """Holding one point ``(3,)`` [m] for ``duration_s``: every control point equal."""
    cp = np.tile(np.asarray(point_m, dtype=float), (DEGREE + 1, 1))
    knots = np.r_[np.zeros(DEGREE + 1), np.full(DEGREE + 1, float(duration_s))]
    return Trajectory(knots, cp, yaw_rad=yaw_rad)


def _smoothstep5(tau: np.ndarray) -> np.ndarray:
    """Quintic ramp 0 -> 1 with zero velocity and acceleration at both ends."""
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)


def shape_trajectory(name: str, params: CrazyflieParams = CRAZYFLIE) -> Trajectory:
    """A trajectory outside the thesis distribution, for generalisation tests:

    - ``circle``: two laps of a 1.2 m radius circle about (2, 2) at 1 m;
    - ``figure8``: one lemniscate (Gerono) 3 m wide, 1.5 m tall, at 1 m;
    - ``climb``: one lap of a 1.2 m radius helix rising from 0.5 to 1.7 m.

    Each starts and ends at rest (a quintic ramp of the path parameter), is
    fitted as a degree-5 B-spline, time-scaled to its fastest feasible timing
    and then slowed by ``SHAPE_SLOWDOWN``.
    """
    tau = np.linspace(0.0, 1.0, _SHAPE_SAMPLES)
    s = _smoothstep5(tau)
    c = np.array([2.0, 2.0])
    if name == "circle":
        th = 2.0 * np.pi * 2.0 * s
        xy = c + 1.2 * np.column_stack([np.cos(th), np.sin(th)])
        z = np.full_like(th, THESIS_ALTITUDE_M)
    elif name == "figure8":
        th = 2.0 * np.pi * s
        xy = c + np.column_stack([1.5 * np.sin(th), 0.75 * np.sin(2.0 * th)])
        z = np.full_like(th, THESIS_ALTITUDE_M)
    elif name == "climb":
        th = 2.0 * np.pi * s
        xy = c + 1.2 * np.column_stack([np.cos(th), np.sin(th)])
        z = 0.5 + 1.2 * s
    else:
        raise ConfigError(f"shape: unknown {name!r}; choose from: {', '.join(SHAPES)}")
    pos = np.column_stack([xy, z])
    traj = Trajectory.fit_samples(2.0 * tau, pos, n_control_points=40, source=name)
    fastest, _ = scale_to_feasible(traj, params)
    return fastest.time_scaled(SHAPE_SLOWDOWN)
