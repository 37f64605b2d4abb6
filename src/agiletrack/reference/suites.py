"""The trajectories the experiments fly: the thesis Monte Carlo distribution
(docs/spec.md §3, "thesis" suite), its wall-stop stress variant, shapes outside the
distribution, and hovering at a point."""

from __future__ import annotations

import numpy as np
from numba import njit

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.checks import is_int, is_real
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.reference.feasibility import check_feasibility, scale_to_feasible
from agiletrack.reference.spline import DEGREE, Trajectory, _uniform_clamped_knots

# Thesis distribution (docs/spec.md §3).  Geometry choices of the thesis, not physics.
THESIS_ALTITUDE_M = 1.0
# waypoints uniform in [0, this]^2 m, inside the flight box core.arena.THESIS_BOX_M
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


# --------------------------------------------------------- thesis distribution
@njit(cache=True)
def _bisect_time_scale(a_h, v_h2, a0, c, target, lo, hi, steps):
    """The bisection of :func:`thesis_trajectory`: ``steps`` halvings of ``[lo, hi]``
    toward the factor ``s`` where ``max(a_h / (a0 s^2 - c v_h2))`` (infinite where a
    denominator is <= 0) falls to ``target``; returns ``hi``.  Compiled for the pool of
    thousands of trajectories training draws (the numpy loop was a quarter of one's time
    under the profiler)."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ratio = -np.inf
        for i in range(a_h.size):
            den = a0 * mid * mid - c * v_h2[i]
            if den <= 0.0:
                ratio = np.inf
                break
            ratio = max(ratio, a_h[i] / den)
        if ratio > target:
            lo = mid
        else:
            hi = mid
    return hi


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
    a0 = float(params.a_max_m_s2(0.0))
    c = params.drag_k_kg_m / params.mass_kg
    # scaled by s: a_h / s^2 over a0 - c v_h^2 / s^2  ==  a_h / (a0 s^2 - c v_h^2)
    lo, hi = _THESIS_FACTOR_BRACKET
    hi = _bisect_time_scale(a_h, v_h2, a0, c, target, lo, hi, _THESIS_BISECTION_STEPS)
    traj = nominal.time_scaled(float(hi))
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


# the waypoint square's gap to the far walls of the flight box (0.5 m): a larger margin
# would push a curve that spans the square out through them
_WALL_STOP_MARGIN_MAX_M = float(min(THESIS_BOX_M[1, 0], THESIS_BOX_M[1, 1])
                                - THESIS_WAYPOINT_SPAN_M)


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
        raise ConfigError(f"margin_m: must be in (0, {_WALL_STOP_MARGIN_MAX_M}) m, "
                          f"got {margin_m!r}")
    cp = traj.control_points_m
    end = cp[-1]
    ax = int(np.argmin(end[:2]))
    if end[ax] > cp[:, ax].min():
        return None
    moved = cp.copy()
    moved[:, ax] += float(margin_m) - end[ax]
    return Trajectory(traj.knots_s, moved, yaw_rad=traj.yaw_rad,
                      yaw_control_points_rad=traj.yaw_control_points_rad,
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

    - ``circle``: two laps of a 1.2 m radius circle about the flight box's centre
      (2, 2) at 1 m;
    - ``figure8``: one lemniscate (Gerono) 3 m wide, 1.5 m tall, at 1 m;
    - ``climb``: one lap of a 1.2 m radius helix rising from 0.5 to 1.7 m.

    Each starts and ends at rest (a quintic ramp of the path parameter), is
    fitted as a degree-5 B-spline, time-scaled to its fastest feasible timing
    and then slowed by ``SHAPE_SLOWDOWN``.
    """
    tau = np.linspace(0.0, 1.0, _SHAPE_SAMPLES)
    s = _smoothstep5(tau)
    c = 0.5 * (THESIS_BOX_M[0, 0:2] + THESIS_BOX_M[1, 0:2])  # the box's centre in x-y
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
