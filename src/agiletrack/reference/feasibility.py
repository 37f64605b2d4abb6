"""The feasibility check of thesis §2.3.2 (Eq. 2.25-2.28) and time scaling to
feasibility."""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np

from agiletrack.core.checks import is_real
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.reference.spline import Trajectory

# Feasibility sampling step (non-physical choice): 2 ms is 5x finer than the
# 100 Hz outer loop; peak errors from sampling are ~1e-5 relative.
SAMPLE_DT_S = 2e-3
# Evaluate long trajectories in chunks of this many samples to bound memory.
_CHUNK_SAMPLES = 65536

# scale_to_feasible: relative bracket width at which bisection stops.
_SCALE_REL_TOL = 1e-4
# decision: ten doublings (a trajectory 1024x slower) and no further; the grid of a slower
# one grows with it, and one that is still infeasible there is infeasible at rest too
_SCALE_MAX_DOUBLINGS = 10


class Constraint(enum.Enum):
    """Dynamical constraints of §2.3.2, in reporting order."""

    HORIZONTAL_SPEED = "horizontal_speed"
    CLIMB_RATE = "climb_rate"
    HORIZONTAL_ACCEL = "horizontal_accel"
    THRUST = "thrust"
    YAW_RATE = "yaw_rate"  # a yaw spline's (a constant yaw's is zero)
    FLIGHT_BOX = "flight_box"  # checked where a box is given (the ground: its floor)


# decision: a yaw spline turns at most 150 deg/s: three quarters of fly's yaw-rate clip
# (SafetyEnvelope.max_yawrate_deg_s, 200 deg/s; the rest is the trackers' feedback room,
# hardware.fly.YAW_RATE_SHARE), well inside the firmware step's 720 deg/s
MAX_YAW_RATE_RAD_S = math.radians(150.0)

_UNITS = {Constraint.HORIZONTAL_SPEED: "m/s", Constraint.CLIMB_RATE: "m/s",
          Constraint.HORIZONTAL_ACCEL: "m/s^2", Constraint.THRUST: "N",
          Constraint.YAW_RATE: "rad/s", Constraint.FLIGHT_BOX: "m"}
_CONSTRAINTS = tuple(Constraint)
_AXES = "xyz"


@dataclass(frozen=True)
class Violation:
    """One violated constraint at one time; ``margin = limit - value`` (< 0)."""

    constraint: Constraint
    time_s: float
    value: float
    limit: float
    margin: float
    axis: str | None = None  # the flight box: the coordinate that leaves it

    def __str__(self) -> str:
        if self.constraint is Constraint.FLIGHT_BOX:
            side = "below" if self.value < self.limit else "above"
            what = ("goes below the ground" if self.axis == "z" and side == "below"
                    and self.limit == 0.0 else "leaves the flight box")
            return (f"{what} at t={self.time_s:.3f} s: {self.axis} = {self.value:.3f} m, "
                    f"{side} {self.limit:.3f} m (margin {self.margin:.3f})")
        return (f"{self.constraint.value} exceeds its limit at t={self.time_s:.3f} s: "
                f"{self.value:.3f} > {self.limit:.3f} {_UNITS[self.constraint]} "
                f"(margin {self.margin:.3f})")

    def to_dict(self) -> dict:
        out = {"constraint": self.constraint.value, "time_s": self.time_s,
               "value": self.value, "limit": self.limit, "margin": self.margin}
        if self.axis is not None:
            out["axis"] = self.axis
        return out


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
    peak_yaw_rate_rad_s: float = 0.0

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
                      dt_s: float = SAMPLE_DT_S, window=None, *, margin: float = 0.0,
                      box_m=None) -> FeasibilityReport:
    """Check §2.3.2 / docs/spec.md §3 on a uniform grid (endpoints included, step <= dt),
    over the whole span or only ``window = (t0, t1)`` (a local re-plan).  ``margin``
    (0 <= margin < 1) asks for every limit times ``1 - margin``; ``box_m`` ``(2, 3)``
    [min, max] corners also asks the position to stay inside that box (its floor the
    ground, as the thesis box's is):

    - horizontal speed ``|v_xy| <= v_max`` (Eq. 2.28b);
    - climb rate ``v_z <= v_climb`` (Eq. 2.28a; descent unconstrained);
    - horizontal acceleration ``|a_xy| <= a_max(|v_xy|)`` (Eq. 2.27);
    - thrust ``|m (a + g e_z) + k v|v|| <= T_max`` (Eq. 2.25, drag
      ``k v_i |v_i|`` per inertial axis: an approximation of body-axis drag);
    - a yaw spline's yaw rate ``|psi_dot| <= MAX_YAW_RATE_RAD_S``.
    """
    if not is_real(dt_s) or not math.isfinite(dt_s) or not dt_s > 0:
        raise ConfigError(f"dt_s must be finite and > 0, got {dt_s!r}")
    if not is_real(margin) or not 0.0 <= margin < 1.0:
        raise ConfigError(f"margin: must be in [0, 1), got {margin!r}")
    box = flight_box(box_m)
    t_all = _sample_times(traj, float(dt_s), window)
    m, g, k = params.mass_kg, params.gravity_m_s2, params.drag_k_kg_m
    keep = 1.0 - float(margin)
    limits = (keep * params.max_forward_speed_m_s, keep * params.max_climb_rate_m_s, None,
              keep * params.max_thrust_n, keep * MAX_YAW_RATE_RAD_S)
    peaks = np.full(8, -np.inf)
    first = None
    for lo in range(0, t_all.size, _CHUNK_SAMPLES):
        t = t_all[lo: lo + _CHUNK_SAMPLES]
        v = traj.evaluate(t, 1)
        a = traj.evaluate(t, 2)
        v_h = np.hypot(v[:, 0], v[:, 1])
        a_h = np.hypot(a[:, 0], a[:, 1])
        a_lim = keep * np.asarray(params.a_max_m_s2(v_h), dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(a_lim > 0, a_h / a_lim, np.inf)
        force = m * a + k * v * np.abs(v)
        force[:, 2] += m * g
        thrust = np.linalg.norm(force, axis=1)
        yaw_rate = np.abs(traj.yaw(t, 1))  # zeros for a constant yaw
        chunk_peaks = (v_h.max(), v[:, 2].max(), a_h.max(), ratio.max(),
                       np.linalg.norm(v, axis=1).max(), np.linalg.norm(a, axis=1).max(),
                       thrust.max(), yaw_rate.max())
        peaks = np.maximum(peaks, chunk_peaks)
        if first is None:
            values = (v_h, v[:, 2], a_h, thrust, yaw_rate)
            lims = [np.full(t.size, limits[0]), np.full(t.size, limits[1]), a_lim,
                    np.full(t.size, limits[3]), np.full(t.size, limits[4])]
            bad = np.stack([val > lim for val, lim in zip(values, lims, strict=True)])  # (5, T)
            any_bad = bad.any(axis=0)
            out_at = None
            if box is not None:
                p = traj.evaluate(t, 0)
                outside = (p < box[0]) | (p > box[1])  # (T, 3)
                if outside.any():
                    out_at = int(np.argmax(outside.any(axis=1)))
            if any_bad.any() or out_at is not None:
                i = int(np.argmax(any_bad)) if any_bad.any() else t.size
                if out_at is not None and out_at < i:
                    a = int(np.argmax(outside[out_at]))
                    val = float(p[out_at, a])
                    low = val < box[0, a]
                    lim = float(box[0, a] if low else box[1, a])
                    first = Violation(Constraint.FLIGHT_BOX, float(t[out_at]), val, lim,
                                      val - lim if low else lim - val, _AXES[a])
                else:
                    c = int(np.argmax(bad[:, i]))  # first in Constraint order
                    val, lim = float(values[c][i]), float(lims[c][i])
                    first = Violation(_CONSTRAINTS[c], float(t[i]), val, lim, lim - val)
    return FeasibilityReport(
        feasible=first is None, first_violation=first,
        peak_horizontal_speed_m_s=float(peaks[0]), peak_climb_rate_m_s=float(peaks[1]),
        peak_horizontal_accel_m_s2=float(peaks[2]), peak_accel_ratio=float(peaks[3]),
        peak_speed_m_s=float(peaks[4]), peak_accel_m_s2=float(peaks[5]),
        peak_thrust_n=float(peaks[6]), peak_yaw_rate_rad_s=float(peaks[7]))


def max_margin(params: CrazyflieParams = CRAZYFLIE) -> float:
    """The largest margin any trajectory can keep: hovering takes ``m g`` of the
    thrust limit."""
    return 1.0 - params.mass_kg * params.gravity_m_s2 / params.max_thrust_n


def margin_problem(margin: float, params: CrazyflieParams = CRAZYFLIE) -> str:
    """Why a margin above :func:`max_margin` cannot be met, in words."""
    return (f"leaves {(1.0 - margin) * params.max_thrust_n:.3f} N of thrust, less than "
            f"hovering takes ({params.mass_kg * params.gravity_m_s2:.3f} N); no time scaling "
            f"meets it (at most {max_margin(params):.3f})")


def tightest_limit(rep: FeasibilityReport, params: CrazyflieParams = CRAZYFLIE
                   ) -> tuple[Constraint, float]:
    """The dynamical constraint ``rep``'s trajectory uses most, and its peak use (peak
    value over its limit; for the acceleration, of ``a_max(v)`` where it peaks)."""
    uses = {Constraint.HORIZONTAL_SPEED: rep.peak_horizontal_speed_m_s
            / params.max_forward_speed_m_s,
            Constraint.CLIMB_RATE: rep.peak_climb_rate_m_s / params.max_climb_rate_m_s,
            Constraint.HORIZONTAL_ACCEL: rep.peak_accel_ratio,
            Constraint.THRUST: rep.peak_thrust_n / params.max_thrust_n,
            Constraint.YAW_RATE: rep.peak_yaw_rate_rad_s / MAX_YAW_RATE_RAD_S}
    worst = max(uses, key=uses.get)
    return worst, float(uses[worst])


def flight_box(box_m) -> np.ndarray | None:
    """``box_m`` checked as a flight box, ``(2, 3)`` [min, max] corners [m] (a side may
    be infinite): each max above its min, the floor not below the ground (z = 0)."""
    if box_m is None:
        return None
    box = np.asarray(box_m, dtype=float)
    if box.shape != (2, 3) or np.any(np.isnan(box)) or np.any(box[1] <= box[0]):
        raise ConfigError(f"box: must be [[x0, y0, z0], [x1, y1, z1]] with each max above "
                          f"its min [m] (a side may be infinite), got "
                          f"{box.tolist() if box.size == 6 else box_m!r}")
    if box[0, 2] < 0.0:
        raise ConfigError(f"box: its floor z0 = {box[0, 2]:g} m is below the ground")
    return box


def _slower_bracket(ok, source) -> tuple[float, float]:
    """``(lo, hi)`` with ``ok(hi)`` and not ``ok(lo)``, doubling up from 1 (``ok(1)``
    false) at most ``_SCALE_MAX_DOUBLINGS`` times."""
    lo, hi = 1.0, 2.0
    for _ in range(_SCALE_MAX_DOUBLINGS):
        if ok(hi):
            return lo, hi
        lo, hi = hi, 2.0 * hi
    raise ConfigError(f"{source}: no feasible time scaling up to {hi:g}")


def _bisect(ok, lo: float, hi: float) -> float:
    """The smallest feasible factor in ``(lo, hi]`` (``ok(hi)``, not ``ok(lo)``), to
    ``_SCALE_REL_TOL`` relative."""
    while (hi - lo) > _SCALE_REL_TOL * hi:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def scale_to_margin(traj: Trajectory, margin: float, params: CrazyflieParams = CRAZYFLIE
                    ) -> tuple[Trajectory, float]:
    """The time scaling that brings ``traj`` to within ``margin`` of its tightest limit
    (:func:`check_feasibility` with that margin, to ~1e-4 relative): the smallest factor
    (below 1 speeds a slack trajectory up, above 1 slows it down) at which it is feasible.
    Feasibility is monotone in the factor (:func:`scale_to_feasible`).  Returns
    ``(scaled, factor)``."""

    def ok(s: float) -> bool:
        return check_feasibility(traj.time_scaled(s), params, margin=margin).feasible

    if not is_real(margin) or not 0.0 <= margin < 1.0:  # before max_margin compares it
        raise ConfigError(f"margin: must be in [0, 1), got {margin!r}")
    if margin > max_margin(params):
        raise ConfigError(f"margin {margin:g}: {margin_problem(margin, params)}")
    if ok(1.0):
        lo, hi = 0.5, 1.0
        for _ in range(_SCALE_MAX_DOUBLINGS):
            if not ok(lo):
                break
            lo, hi = 0.5 * lo, lo
        else:
            raise ConfigError(f"{traj.source}: feasible at every time scaling down to {lo:g}")
    else:
        lo, hi = _slower_bracket(ok, traj.source)
    factor = _bisect(ok, lo, hi)
    return traj.time_scaled(factor), factor


def scale_to_feasible(traj: Trajectory, params: CrazyflieParams = CRAZYFLIE
                      ) -> tuple[Trajectory, float]:
    """Smallest time-scale factor >= 1 (to ~1e-4 relative) that makes
    ``traj`` feasible; returns ``(scaled, factor)``, factor 1.0 if already
    feasible.  Feasibility is monotone in the factor: speeds scale 1/s,
    accelerations 1/s^2 and the thrust set is convex in 1/s^2."""

    def ok(s: float) -> bool:
        return check_feasibility(traj.time_scaled(s), params).feasible

    if check_feasibility(traj, params).feasible:
        return traj, 1.0
    factor = _bisect(ok, *_slower_bracket(ok, traj.source))
    return traj.time_scaled(factor), factor
