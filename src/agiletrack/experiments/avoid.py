"""Aggressive collision avoidance with a short-range sensor (thesis §3.2.1).

A vehicle flies from (0, 0) to (3.5, 3.5) m at 1 m altitude through a random
field of vertical cylinders (default 1.2 per m^2), seeing them only through a
sensor emulator (:func:`sense`: 1 m range, 20 deg field of view along the
direction of flight, nearer obstacles hiding farther ones).  The initial
reference is a straight-line degree-5 B-spline; at 100 Hz a local re-planner
(:class:`Planner`) checks the reference ahead against every obstacle seen so
far and, where it passes too close, *adds* control points there (knot
insertion, which leaves the curve unchanged) and *moves only those* sideways,
away from the obstacle, by the least amount that clears every known obstacle
and keeps the whole trajectory feasible.  B-spline local support makes the
modified segment rejoin the original path; the part of the reference the
vehicle is flying now (up to ``freeze_s`` ahead) is never touched, so the
tracker sees a continuous reference.

Collision: the vehicle's centre closer than ``vehicle_radius_m +
obstacle_radius`` to a cylinder's axis.  A trial succeeds when the vehicle ends
within ``GOAL_TOLERANCE_M`` of the goal without a collision or a crash.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BSpline

from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.core.plant import plant_record
from agiletrack.core.sim import ExitStatus, SimConfig
from agiletrack.core.state import N_STATE, PHI, POS_XY, THETA, VEL, VEL_XY, P, Q
from agiletrack.experiments.runner import ClosedLoop
from agiletrack.reference.trajectory import DEGREE, Trajectory, check_feasibility

START_M = (0.0, 0.0)
GOAL_M = (3.5, 3.5)
ALTITUDE_M = 1.0
GOAL_TOLERANCE_M = 0.1  # success: within this of the goal at the end
HOLD_S = 1.0  # simulated hover after the reference ends
PLANNER_FEASIBILITY_DT_S = 5e-3  # the re-planner checks its segment on a 5 ms grid (speed)
CANDIDATE_STEPS = 30  # sideways move sizes searched per side: 1..30 x replan_step_m
PLATEAU_MIN_RAMP = 0.5  # the plateau's ramps are at least this x window_s
SLOW_KNOT_SPACING_S = 0.1  # knots a slow-down adds ahead: it starts 0.5 s ahead


@dataclass(frozen=True, kw_only=True)
class AvoidConfig:
    """Scenario and planner settings.

    ======================  ======  ==============================================
    density_per_m2          1/m^2   obstacle density in the start-goal square (1.2)
    obstacle_radius_m       m       cylinder radius (0.05)
    vehicle_radius_m        m       Crazyflie radius with propellers (0.07)
    keepout_m               m       no obstacle this close to start or goal (0.4)
    sensor_range_m          m       sensor range (1.0, §3.2.1)
    sensor_fov_deg          deg     full field of view (20, §3.2.1)
    margin_m                m       planned clearance beyond the contact distance
    freeze_s                s       reference this far ahead is never modified
    window_s                s       half-width of the re-planned segment
    insert_spacing_s        s       spacing of the control points added there
    peak_accel_ratio        1       initial line: peak acceleration / a_max(v)
    look_ahead_s            s       the sensor points at the reference this far ahead
    replan_accel_ratio      1       a re-planned segment's acceleration / a_max(v)
    replan_step_m           m       step of the sideways move searched
    plateau_fallback        -       where the bump cannot clear, try a plateau
    slow_factor             1       stretch of the reference ahead where no move fits
    max_slowdown            1       most the reference may be slowed in all
    ======================  ======  ==============================================
    """

    density_per_m2: float = 1.2
    obstacle_radius_m: float = 0.05
    vehicle_radius_m: float = 0.07
    keepout_m: float = 0.4
    sensor_range_m: float = 1.0
    sensor_fov_deg: float = 20.0
    margin_m: float = 0.08
    freeze_s: float = 0.0
    window_s: float = 0.9
    insert_spacing_s: float = 0.3
    peak_accel_ratio: float = 0.5
    look_ahead_s: float = 0.8
    replan_accel_ratio: float = 0.85
    replan_step_m: float = 0.04
    plateau_fallback: bool = True
    slow_factor: float = 2.0
    max_slowdown: float = 4.0

    def __post_init__(self) -> None:
        for name in ("density_per_m2", "obstacle_radius_m", "vehicle_radius_m", "keepout_m",
                     "sensor_range_m", "sensor_fov_deg", "margin_m", "freeze_s", "window_s",
                     "insert_spacing_s", "peak_accel_ratio", "look_ahead_s",
                     "replan_accel_ratio", "replan_step_m", "slow_factor", "max_slowdown"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"AvoidConfig.{name}: must be finite and >= 0, got {v}")
        if not 0 < self.peak_accel_ratio <= 1:
            raise ConfigError(f"AvoidConfig.peak_accel_ratio: must be in (0, 1], got "
                             f"{self.peak_accel_ratio}")
        if not 0 < self.replan_accel_ratio <= 1:
            raise ConfigError(f"AvoidConfig.replan_accel_ratio: must be in (0, 1], got "
                             f"{self.replan_accel_ratio}")
        if not (self.slow_factor >= 1 and self.max_slowdown >= 1):
            raise ConfigError(f"AvoidConfig.slow_factor, max_slowdown: must be >= 1, got "
                             f"{self.slow_factor}, {self.max_slowdown}")
        if not self.replan_step_m > 0:
            raise ConfigError(f"AvoidConfig.replan_step_m: must be > 0, got {self.replan_step_m}")
        if not 0 < self.sensor_fov_deg < 360:
            raise ConfigError(f"AvoidConfig.sensor_fov_deg: must be in (0, 360), got "
                             f"{self.sensor_fov_deg}")

    @property
    def contact_m(self) -> float:
        return self.vehicle_radius_m + self.obstacle_radius_m


@dataclass(frozen=True)
class ObstacleField:
    """Vertical cylinders, floor to ceiling: axes ``centers_m`` ``(M, 2)`` [m] (x, y),
    radius ``radius_m`` [m]; where the radii differ, ``radii_m`` ``(M,)`` holds each one's
    and ``radius_m`` is the largest (a field read from a file, :func:`load_obstacles`)."""

    centers_m: np.ndarray  # (M, 2)
    radius_m: float
    radii_m: np.ndarray | None = None  # (M,), where the radii differ

    @property
    def radii(self):
        """Each obstacle's radius: ``radius_m`` (a float) or ``radii_m`` ``(M,)``."""
        return self.radius_m if self.radii_m is None else self.radii_m

    @property
    def each_radius_m(self) -> np.ndarray:
        """Each obstacle's radius as an array ``(M,)`` (read-only)."""
        return np.broadcast_to(np.asarray(self.radii, dtype=float), (self.centers_m.shape[0],))

    def excess_m(self, radius_m: float) -> np.ndarray | None:
        """Each radius less ``radius_m`` ``(M,)`` (the planner's contact distance is for
        obstacles of ``radius_m``), or ``None`` where every one is ``radius_m``."""
        if self.radii_m is None and self.radius_m == radius_m:
            return None
        return self.each_radius_m - radius_m

    def surface_distances_m(self, pos_xy_m) -> np.ndarray:
        """Horizontal distance [m] from each of ``pos_xy_m`` ``(T, 2)`` to each cylinder's
        surface ``(T, M)``."""
        p = np.asarray(pos_xy_m, dtype=float)
        return (np.linalg.norm(p[:, None, :] - self.centers_m[None, :, :], axis=2)
                - self.each_radius_m)


def make_field(config: AvoidConfig, seed: int) -> ObstacleField:
    """``round(density x area)`` cylinders uniform in the start-goal square, none
    within ``keepout_m`` of start or goal (rejection sampling, seeded)."""
    lo = np.array(START_M)
    hi = np.array(GOAL_M)
    area = float(np.prod(hi - lo))
    if config.density_per_m2 * math.pi * config.obstacle_radius_m ** 2 > 1.0:
        raise ConfigError(f"AvoidConfig.density_per_m2: {config.density_per_m2} obstacles per "
                         f"m^2 of radius {config.obstacle_radius_m} m would cover the whole "
                         "square")
    n = round(config.density_per_m2 * area)
    rng = np.random.Generator(np.random.PCG64(seed))
    pts = []
    tries = 0
    clear = config.keepout_m + config.obstacle_radius_m
    while len(pts) < n:
        tries += 1
        if tries > 1000 * max(n, 1):
            raise ConfigError(f"obstacle field: cannot place {n} obstacles (density "
                             f"{config.density_per_m2}/m^2) outside the start and goal zones")
        p = rng.uniform(lo, hi)
        if np.linalg.norm(p - lo) < clear or np.linalg.norm(p - hi) < clear:
            continue
        pts.append(p)
    return ObstacleField(np.array(pts).reshape(-1, 2), config.obstacle_radius_m)


def check_field(obstacles: ObstacleField, config: AvoidConfig, start_xy=START_M,
                goal_xy=GOAL_M, source: str = "obstacle field") -> None:
    """Refuse fields whose obstacles cover the start or the goal (a vehicle there would
    touch one: closer than ``vehicle_radius_m`` to its surface)."""
    for name, p in (("start", start_xy), ("goal", goal_xy)):
        if obstacles.centers_m.size:
            excess = obstacles.excess_m(config.obstacle_radius_m)
            d = np.linalg.norm(obstacles.centers_m - np.asarray(p), axis=1)
            if excess is not None:
                d = d - excess
            hit = np.flatnonzero(d < config.contact_m)
            if hit.size:
                c = obstacles.centers_m[hit[0]]
                raise ConfigError(f"{source}: obstacle {int(hit[0])} at "
                                  f"({c[0]:.2f}, {c[1]:.2f}) m covers the {name} "
                                  f"({float(p[0]):.2f}, {float(p[1]):.2f}) m")


def sense(pos_xy, heading_xy, obstacles: ObstacleField, range_m: float, fov_deg: float):
    """Indices of the obstacles the sensor sees from ``pos_xy`` looking along
    ``heading_xy``: within range (surface), inside the field of view (some part of
    the disk), and not hidden by a nearer obstacle (the ray to the centre does not
    cross a nearer disk)."""
    c = obstacles.centers_m
    if c.size == 0:
        return np.zeros(0, dtype=int)
    r = obstacles.radii
    h = np.asarray(heading_xy, float)
    hn = np.linalg.norm(h)
    if hn < 1e-9:
        return np.zeros(0, dtype=int)
    h = h / hn
    rel = c - np.asarray(pos_xy, float)
    dist = np.linalg.norm(rel, axis=1)
    ang = np.arccos(np.clip((rel @ h) / np.maximum(dist, 1e-12), -1.0, 1.0))
    half = np.arcsin(np.clip(r / np.maximum(dist, r), 0.0, 1.0))
    cand = np.flatnonzero((dist - r <= range_m) & (ang <= math.radians(fov_deg) / 2 + half))
    seen = []
    for i in cand:
        u = rel[i] / dist[i]
        hidden = False
        for j in cand:
            if j == i or dist[j] >= dist[i]:
                continue
            along = rel[j] @ u
            if along > 0 and np.linalg.norm(rel[j] - along * u) < (r if np.ndim(r) == 0
                                                                   else r[j]):
                hidden = True
                break
        if not hidden:
            seen.append(int(i))
    return np.array(seen, dtype=int)


def straight_line(config: AvoidConfig, params: CrazyflieParams = CRAZYFLIE,
                  n_inner: int = 10, start_xy=START_M, goal_xy=GOAL_M,
                  altitude_m: float = ALTITUDE_M) -> Trajectory:
    """Rest-to-rest degree-5 B-spline from start to goal at ``altitude_m``, time-scaled
    so its peak horizontal acceleration is ``peak_accel_ratio`` of ``a_max(v)``."""
    a = np.array([*start_xy, altitude_m], dtype=float)
    b = np.array([*goal_xy, altitude_m], dtype=float)
    fr = np.r_[np.zeros(3), np.linspace(0, 1, n_inner + 2)[1:-1], np.ones(3)]
    cp = a + fr[:, None] * (b - a)
    n_int = len(cp) - DEGREE - 1
    knots = np.r_[np.zeros(DEGREE + 1), np.arange(1, n_int + 1) / (n_int + 1), np.ones(DEGREE + 1)]
    unit = Trajectory(knots, cp)
    lo, hi = 0.05, 100.0
    for _ in range(60):  # the ratio falls monotonically as the trajectory is stretched
        mid = math.sqrt(lo * hi)
        ratio = check_feasibility(unit.time_scaled(mid), params).peak_accel_ratio
        if ratio > config.peak_accel_ratio:
            lo = mid
        else:
            hi = mid
    return unit.time_scaled(hi)


@dataclass
class Planner:
    """Local re-planner (module docstring).  ``update`` is called at 100 Hz."""

    trajectory: Trajectory
    obstacles: ObstacleField
    config: AvoidConfig = field(default_factory=AvoidConfig)
    params: CrazyflieParams = CRAZYFLIE
    known: set = field(default_factory=set)
    replans: int = 0
    slowdown: float = 1.0  # product of the slow-downs applied so far
    _last_clearance: tuple = (np.zeros(1), np.full(1, np.inf))
    _stage: int = 0  # next fallback: 0 bump, 1 plateau, 2 slow-down
    _failed_with: set = field(default_factory=set)  # the known obstacles of the last failure
    call_ms: list = field(default_factory=list)  # wall clock per call
    call_cpu_ms: list = field(default_factory=list)  # this thread's CPU time per call

    def _spline(self) -> BSpline:
        tr = self.trajectory
        return BSpline(tr.knots_s, tr.control_points_m, tr.degree)

    def _clearance(self, traj: Trajectory, t0: float, idx, t1: float | None = None
                   ) -> tuple[float, float]:
        """Least distance [m] from the reference between ``t0`` and ``t1`` (default:
        its end) to the known obstacles' axes, and when."""
        t = np.arange(t0, traj.t_end_s if t1 is None else min(t1, traj.t_end_s), 0.01)
        if t.size == 0 or len(idx) == 0:
            return math.inf, math.nan
        p = traj.evaluate(t)[:, 0:2]
        c = self.obstacles.centers_m[list(idx)]
        d = np.linalg.norm(p[:, None, :] - c[None, :, :], axis=2)  # (T, M)
        excess = self.obstacles.excess_m(self.config.obstacle_radius_m)
        if excess is not None:  # a larger obstacle is nearer by its extra radius
            d = d - excess[list(idx)][None, :]
        k = np.unravel_index(int(np.argmin(d)), d.shape)
        self._last_clearance = (t, d.min(axis=1))  # for the re-planner's conflict stretch
        return float(d[k]), float(t[k[0]])

    def update(self, t_s: float, pos_xy, vel_xy) -> bool:
        """Sense, and re-plan if the reference ahead passes too close to a known
        obstacle: the bump (:meth:`_replan`); where it finds no move, the next call
        the plateau, and the one after a slow-down (:meth:`_slow_down`).  Returns
        whether the reference changed."""
        t0, c0 = time.perf_counter(), time.thread_time()
        c = self.config
        # the sensor looks where the vehicle is going: along the planned path ahead
        heading = self.trajectory.evaluate(t_s + c.look_ahead_s)[0, 0:2] - np.asarray(pos_xy)
        if np.linalg.norm(heading) < 0.02:
            heading = np.asarray(vel_xy, float)
        for i in sense(pos_xy, heading, self.obstacles, c.sensor_range_m, c.sensor_fov_deg):
            self.known.add(int(i))
        changed = False
        need = c.contact_m + c.margin_m
        t_free = t_s + c.freeze_s
        # one search per call, each call the next fallback (the next call is 10 ms later):
        # the bump, then the plateau, then a slow-down; back to the bump on a change
        d, t_c = self._clearance(self.trajectory, t_free, self.known)
        if d < need:
            if self.known != self._failed_with:
                self._stage = 0
            if self._stage < 2:
                new = self._replan(t_free, t_c, need, plateau=self._stage == 1)
            elif self.slowdown * c.slow_factor <= c.max_slowdown + 1e-9:
                new = self._slow_down(t_free, t_c)
            else:
                new = None
            if new is not None:
                self.replans += self._stage < 2
                self.trajectory, changed, self._stage = new, True, 0
            else:
                self._failed_with = set(self.known)
                self._stage = ((self._stage + 1) % 3 if c.plateau_fallback
                               else 2 * (self._stage == 0))
        self.call_ms.append((time.perf_counter() - t0) * 1e3)
        self.call_cpu_ms.append((time.thread_time() - c0) * 1e3)
        return changed

    def _slow_down(self, t_free: float, t_c: float) -> Trajectory | None:
        """Stretch the reference ahead by ``slow_factor``: slower, a sideways move
        is gentler and comes sooner.  Knots are added ``SLOW_KNOT_SPACING_S`` apart
        after ``t_free`` (the curve is unchanged); every knot past the ``DEGREE``-th
        of them moves away from it by the factor, so the span being flown is
        untouched and the path keeps its shape, flown slower after a smooth
        transition.  ``None`` if the slow-down would start after the conflict at
        ``t_c`` or leave the segment infeasible."""
        c = self.config
        tr = self.trajectory
        spl = self._spline()
        for j in range(1, DEGREE + 1):
            u = t_free + j * SLOW_KNOT_SPACING_S
            if u < tr.t_end_s and np.min(np.abs(spl.t - u)) > 0.3 * SLOW_KNOT_SPACING_S:
                spl = spl.insert_knot(float(u))
        knots = spl.t.copy()
        i = int(np.searchsorted(knots, t_free, side="right")) - 1  # span being flown
        pivot = i + DEGREE  # the last knot that span depends on
        if pivot >= len(knots) - DEGREE - 1 or knots[pivot] >= t_c:
            return None
        t_a = knots[pivot]
        knots[pivot + 1:] = t_a + (knots[pivot + 1:] - t_a) * c.slow_factor
        cand = Trajectory(knots, spl.c, yaw_rad=tr.yaw_rad)
        if not check_feasibility(cand, self.params, dt_s=PLANNER_FEASIBILITY_DT_S,
                                 window=(t_free, knots[pivot + DEGREE + 1])).feasible:
            return None
        self.slowdown *= c.slow_factor
        return cand

    def _replan(self, t_free: float, t_c: float, need: float, plateau: bool = False
                ) -> Trajectory | None:
        c = self.config
        tr = self.trajectory
        spl = self._spline()
        lo = max(t_free, t_c - c.window_s)
        hi = min(tr.t_end_s - 1e-3, t_c + c.window_s)
        # add control points over the conflict window (knot insertion keeps the curve)
        for u in np.arange(lo, hi, c.insert_spacing_s):
            if np.min(np.abs(spl.t - u)) > 0.3 * c.insert_spacing_s:
                spl = spl.insert_knot(float(u))
        knots = spl.t
        n = len(knots) - DEGREE - 1
        # movable: control points whose support lies inside (t_free, end) and meets the window
        j = np.arange(n)
        sup_lo, sup_hi = knots[j], knots[j + DEGREE + 1]
        movable = j[(sup_lo >= t_free) & (sup_hi <= tr.t_end_s) & (sup_hi > lo) & (sup_lo < hi)]
        if movable.size == 0:
            return None
        basis_m = BSpline(knots, np.eye(n)[:, movable], DEGREE)  # movable basis functions only
        b_c = basis_m(np.array([t_c]))[0]
        w = b_c / max(b_c.max(), 1e-12)
        w = np.sqrt(np.clip(w, 0.0, 1.0))  # wider bump than the basis itself
        p_c = spl(t_c)[0:2]
        v_c = spl.derivative(1)(t_c)[0:2]
        tangent = v_c / max(np.linalg.norm(v_c), 1e-9)
        normal = np.array([-tangent[1], tangent[0]])
        near = self.obstacles.centers_m[list(self.known)]
        excess = self.obstacles.excess_m(c.obstacle_radius_m)
        # each obstacle's own clearance from its axis: need plus its extra radius
        need_each = need if excess is None else need + excess[list(self.known)]
        k = int(np.argmin(np.linalg.norm(near - p_c, axis=1)))
        away = -1.0 if (near[k] - p_c) @ normal > 0 else 1.0
        seg_lo, seg_hi = float(sup_lo[movable].min()), float(sup_hi[movable].max())
        t_seg = np.arange(seg_lo, seg_hi, 0.01)
        if not plateau:
            return self._search(spl, movable, w, basis_m(t_seg) @ w, t_seg, normal, away,
                                near, need_each, (seg_lo, seg_hi))
        # fallback: a plateau over the whole conflict stretch, fitted by the movable
        # control points (least squares), with smooth ramps of window_s on either side
        t, d_t = self._last_clearance  # the reference ahead, as update() checked it
        close = d_t < need
        i = int(np.clip(np.searchsorted(t, t_c), 0, len(t) - 1))
        i_in, i_out = i, i
        while i_in > 0 and close[i_in - 1]:
            i_in -= 1
        while i_out < len(t) - 1 and close[i_out + 1]:
            i_out += 1
        ramp = PLATEAU_MIN_RAMP * c.window_s
        t_in = float(np.clip(t[i_in], min(lo + ramp, t_c), t_c))
        t_out = float(np.clip(t[i_out], t_c, max(hi - ramp, t_c)))
        g = _plateau(t_seg, lo, t_in, t_out, hi)
        w = np.linalg.lstsq(basis_m(t_seg), g, rcond=None)[0]
        return self._search(spl, movable, w, basis_m(t_seg) @ w, t_seg, normal, away, near,
                            need_each, (seg_lo, seg_hi))

    def _search(self, spl, movable, w, bump, t_seg, normal, away, near, need,  # noqa: PLR0913
                window):
        """The least sideways move ``delta x w`` of the movable control points, on
        the side away from the nearest obstacle first, that clears every known
        obstacle and keeps the segment feasible; ``None`` if there is none."""
        c = self.config
        # only the re-planned segment changes (local support): check it alone, every
        # move size at once: |p + off n - c|^2 = |p - c|^2 + 2 off (p - c).n + off^2
        # (a sample and obstacle with e1^2 - e0 + need^2 <= 0 stay clear for any move)
        rel = spl(t_seg)[:, None, 0:2] - near[None, :, :]  # (T, M, 2)
        e0 = np.einsum("tmk,tmk->tm", rel, rel)
        e1 = rel @ normal  # (T, M)
        ti, mi = np.nonzero(e1 * e1 - e0 + need * need > 0)  # need: a float or (M,)
        e0, e1, b = e0[ti, mi], e1[ti, mi], bump[ti]  # (K,): the pairs a move can hit
        if np.ndim(need):
            need = need[mi]  # each pair's own
        sizes = np.arange(1, CANDIDATE_STEPS + 1) * c.replan_step_m
        for side in (away, -away):
            off = side * sizes[:, None] * b[None, :]  # (D, K)
            d2 = e0[None] + 2.0 * off * e1[None] + off ** 2
            ok = (d2.min(axis=1, initial=np.inf) >= need * need if np.ndim(need) == 0
                  else np.all(d2 >= need * need, axis=1))
            clear = np.flatnonzero(ok)
            if clear.size == 0:
                continue
            # the least clearing move; farther out on this side only gets less feasible
            cp = spl.c.copy()
            cp[movable, 0:2] += (side * sizes[clear[0]] * w)[:, None] * normal
            cand = Trajectory(spl.t, cp, yaw_rad=self.trajectory.yaw_rad)
            rep = check_feasibility(cand, self.params, dt_s=PLANNER_FEASIBILITY_DT_S,
                                    window=window)
            if rep.feasible and rep.peak_accel_ratio <= c.replan_accel_ratio:
                return cand
        return None


def _plateau(t, lo, t_in, t_out, hi):
    """1 on [t_in, t_out], 0 outside (lo, hi), quintic smooth-step ramps between."""
    def step(x):
        x = np.clip(x, 0.0, 1.0)
        return x ** 3 * (10 - 15 * x + 6 * x * x)
    up = step((t - lo) / (t_in - lo)) if t_in > lo else (t >= lo).astype(float)
    down = step((hi - t) / (hi - t_out)) if hi > t_out else (t <= hi).astype(float)
    return np.minimum(up, down)


def run_trial(controller, config: AvoidConfig = AvoidConfig(), seed: int = 0,
              obstacles: ObstacleField | None = None, sim_config: SimConfig | None = None,
              record: bool = False) -> dict:
    """One avoidance flight: field, sensor, planner and tracker at the control rate
    (a :class:`~agiletrack.experiments.runner.ClosedLoop` of one vehicle, its
    reference re-planned before every step).  The vehicle's plant
    (``sim_config.plant``) is drawn from ``seed``, as the field is."""
    obstacles = make_field(config, seed) if obstacles is None else obstacles
    check_field(obstacles, config)
    sim_config = sim_config if sim_config is not None else SimConfig()
    traj0 = straight_line(config)
    planner = Planner(traj0, obstacles, config)
    excess = obstacles.excess_m(config.obstacle_radius_m)
    loop = ClosedLoop(controller, sim_config, seed=seed)
    obs = loop.reset([traj0])
    sim = loop.sim
    dt = loop.dt_s
    # the planner may slow the reference down: fly until its (moving) end + HOLD_S
    n_max = math.ceil((traj0.t_end_s * config.max_slowdown + HOLD_S) / dt)
    states = np.empty((n_max + 1, N_STATE))
    refs = np.empty((n_max + 1, 3))
    states[0] = obs[0]
    refs[0] = traj0.evaluate(traj0.t_start_s)[0]
    min_clear, closest = math.inf, 0  # and the step of ``states`` where it was
    for k in range(n_max):
        t = k * dt
        if t >= planner.trajectory.t_end_s + HOLD_S - 1e-9:
            states = states[:k + 1]
            refs = refs[:k + 1]
            break
        planner.update(t, obs[0, POS_XY], obs[0, VEL_XY])
        tr = planner.trajectory
        loop.step(t, tr.evaluate_all(t))
        obs = loop.obs
        x = sim.state[0]
        states[k + 1] = x
        refs[k + 1] = tr.evaluate(t + dt)[0]
        if obstacles.centers_m.size:
            axis = np.linalg.norm(obstacles.centers_m - x[POS_XY], axis=1)
            if excess is not None:
                axis = axis - excess
            d = np.min(axis) - config.contact_m
            if d < min_clear:
                min_clear, closest = float(d), k + 1
        if sim.status[0] != ExitStatus.FLYING or k == n_max - 1:
            states = states[:k + 2]
            refs = refs[:k + 2]
            break
    crashed = bool(sim.status[0] != ExitStatus.FLYING)
    collided = min_clear < 0.0
    end_err = float(np.linalg.norm(states[-1, POS_XY] - np.array(GOAL_M)))
    v = states[:, VEL]
    acc = np.diff(v, axis=0) / dt
    calls = np.array(planner.call_ms)
    cpu = np.array(planner.call_cpu_ms)
    out = {
        "seed": seed, "success": bool(not crashed and not collided and end_err < GOAL_TOLERANCE_M),
        "collided": collided, "crashed": crashed, "goal_error_m": end_err,
        "min_clearance_m": min_clear, "n_obstacles": len(obstacles.centers_m),
        "n_seen": len(planner.known), "replans": planner.replans,
        "slowdown": planner.slowdown, "duration_s": float((len(states) - 1) * dt),
        "peak_speed_m_s": float(np.max(np.linalg.norm(v[:, 0:2], axis=1))),  # horizontal
        "peak_accel_m_s2": float(np.max(np.linalg.norm(acc[:, 0:2], axis=1))) if len(acc) else 0.0,
        "peak_roll_deg": float(np.degrees(np.max(np.abs(states[:, PHI])))),
        "peak_pitch_deg": float(np.degrees(np.max(np.abs(states[:, THETA])))),
        "peak_roll_rate_deg_s": float(np.degrees(np.max(np.abs(states[:, P])))),
        "peak_pitch_rate_deg_s": float(np.degrees(np.max(np.abs(states[:, Q])))),
        "planner_ms_median": float(np.median(calls)),
        "planner_ms_p99": float(np.percentile(calls, 99)),
        "planner_ms_max": float(np.max(calls)),
        "planner_cpu_ms_median": float(np.median(cpu)),
        "planner_cpu_ms_p99": float(np.percentile(cpu, 99)),
        "planner_cpu_ms_max": float(np.max(cpu)),
        "planner_calls_ms": calls, "planner_calls_cpu_ms": cpu,  # per call (run_trials pools them)
    }
    if record:
        out["recording"] = {"t_s": np.arange(len(states)) * dt, "state": states, "ref_m": refs,
                            "initial": traj0, "final": planner.trajectory,
                            "obstacles": obstacles, "known": sorted(planner.known),
                            "closest_step": closest}
    return out


def _trials_shard(payload, progress=None) -> dict:
    """Trials of seeds ``seeds`` in their fields (one shard of :func:`run_trials`)."""
    factory, config, seeds, fields, sim_config, record = payload
    runs = []
    for j, (s, f) in enumerate(zip(seeds, fields, strict=True)):
        runs.append(run_trial(factory(), config, s, obstacles=f, sim_config=sim_config,
                              record=record))
        if progress is not None:
            progress((j + 1) / len(seeds))
    return {"runs": runs}


def run_trials(controller_factory, trials: int, config: AvoidConfig = AvoidConfig(),  # noqa: PLR0913
               first_seed: int = 0, progress=None, sim_config: SimConfig | None = None,
               record: bool = False, cluster=None, store=None, resume: bool = False) -> dict:
    """``trials`` seeded fields; per-trial reports and the success rate.  Every trial
    flies ``sim_config`` (default :class:`SimConfig`); ``firmware`` names its preset,
    ``plant`` its plant model's ``name`` and, off nominal, the ``model`` (trial ``i``'s
    vehicle drawn from its seed, ``first_seed + i``).  ``record``: every run keeps its
    ``recording`` (:func:`run_trial`; not JSON, for figures).

    ``cluster``, ``store``, ``resume``: where the trials run, cut into shards of
    consecutive seeds, and where finished shards are kept
    (:func:`agiletrack.experiments.report.run_comparison`); each trial is its own
    flight, so nothing but the planner's timings depends on the cut.
    ``progress(done, trials)`` counts trials."""
    import pickle

    from agiletrack.experiments.cluster import LOCAL, ShardStore, ShardTask, run_shards, split_runs
    if not isinstance(trials, (int, np.integer)) or trials < 1:
        raise ConfigError(f"run_trials.trials: must be a positive integer, got {trials!r}")
    # every field made and checked before any flight (each trial flies the one made here)
    fields = [make_field(config, first_seed + i) for i in range(int(trials))]
    for f in fields:
        check_field(f, config)
    cluster = cluster if cluster is not None else LOCAL
    cfg = sim_config if sim_config is not None else SimConfig()
    cuts = split_runs(int(trials), cluster.shard_size(int(trials)))
    tasks = [ShardTask(f"trials.{j:04d}", _trials_shard,
                       (controller_factory, config, [first_seed + i for i in s],
                        fields[s.start:s.stop], sim_config, record), len(s))
             for j, s in enumerate(cuts)]
    shard_store = None
    if store is not None:
        what = {"job": "avoid", "trials": int(trials), "first_seed": first_seed,
                "vehicle": cfg.params.vehicle.value, "firmware": cfg.firmware.name.value,
                "record": bool(record), "shard_runs": cluster.shard_runs}
        shard_store = ShardStore(store, what, repr(config).encode(), repr(cfg).encode(),
                                 pickle.dumps(controller_factory()))
    ran = run_shards(tasks, cluster, store=shard_store, resume=resume, progress=progress)
    runs = [r for res in ran.results for r in res["runs"]]
    succ = [r["success"] for r in runs]
    calls_p99 = max(r["planner_ms_p99"] for r in runs)
    # every call of every trial, pooled (and dropped from the per-trial reports)
    wall = np.concatenate([r.pop("planner_calls_ms") for r in runs])
    cpu = np.concatenate([r.pop("planner_calls_cpu_ms") for r in runs])
    return {"trials": trials, "first_seed": first_seed,
            "vehicle": cfg.params.vehicle.value,
            "firmware": cfg.firmware.name.value,
            "plant": plant_record(cfg.plant),
            "success_rate": float(np.mean(succ)),
            "collisions": int(sum(r["collided"] for r in runs)),
            "crashes": int(sum(r["crashed"] for r in runs)),
            "peak_speed_m_s": float(max(r["peak_speed_m_s"] for r in runs)),
            "peak_accel_m_s2": float(max(r["peak_accel_m_s2"] for r in runs)),
            "planner_ms_median": float(np.median([r["planner_ms_median"] for r in runs])),
            "planner_ms_p99_worst": float(calls_p99),
            "planner_ms_max": float(max(r["planner_ms_max"] for r in runs)),
            "planner_calls": int(wall.size),
            "planner_ms_all_median": float(np.median(wall)),
            "planner_ms_all_p99": float(np.percentile(wall, 99)),
            "planner_cpu_ms_all_median": float(np.median(cpu)),
            "planner_cpu_ms_all_p99": float(np.percentile(cpu, 99)),
            "planner_cpu_ms_all_max": float(np.max(cpu)),
            "slowed_trials": int(sum(r["slowdown"] > 1 for r in runs)),
            "success_peak_speed_m_s": max((r["peak_speed_m_s"] for r in runs if r["success"]),
                                          default=None),
            "success_peak_accel_m_s2": max((r["peak_accel_m_s2"] for r in runs if r["success"]),
                                           default=None),
            "median_peak_speed_m_s": float(np.median([r["peak_speed_m_s"] for r in runs])),
            "median_peak_accel_m_s2": float(np.median([r["peak_accel_m_s2"] for r in runs])),
            "cluster": ran.as_dict(),
            "runs": runs}


# ------------------------------------------------------------------ obstacle files
OBSTACLES_FORMAT = "agiletrack-obstacles"
OBSTACLES_VERSION = 1


class ObstacleFileError(ConfigError):
    """A bad obstacle file: ``str(err) == f"{source}: {field}: {problem}"``, one line."""

    def __init__(self, source, field: str, problem: str):
        self.source, self.field, self.problem = str(source), field, problem
        super().__init__(f"{source}: {field}: {problem}")

    def __reduce__(self):
        return (type(self), (self.source, self.field, self.problem))


@dataclass(frozen=True)
class ObstacleMap:
    """An obstacle file's content: the field, and the start and goal it was made for
    (``None`` where the file names none)."""

    field: ObstacleField
    start_m: tuple | None = None  # (x, y)
    goal_m: tuple | None = None  # (x, y)
    source: str = "<memory>"


def obstacles_document(obstacles: ObstacleField, start_m=None, goal_m=None) -> dict:
    """The obstacle file's JSON document (docs/spec.md#obstacle-files)."""
    radii = obstacles.each_radius_m
    doc = {"format": OBSTACLES_FORMAT, "version": OBSTACLES_VERSION,
           "obstacles": [{"center_m": [float(c[0]), float(c[1])], "radius_m": float(r)}
                         for c, r in zip(obstacles.centers_m, radii, strict=True)]}
    if start_m is not None:
        doc["start_m"] = [float(v) for v in start_m]
    if goal_m is not None:
        doc["goal_m"] = [float(v) for v in goal_m]
    return doc


def save_obstacles(path, obstacles: ObstacleField, start_m=START_M, goal_m=GOAL_M) -> None:
    """Write an obstacle file (atomically)."""
    import json

    from agiletrack.core._io import write_text
    write_text(path, json.dumps(obstacles_document(obstacles, start_m, goal_m), indent=1))


def _xy(value, source, field) -> tuple:
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            or not all(math.isfinite(v) for v in value)):
        raise ObstacleFileError(source, field, f"expected [x, y], two finite numbers in "
                                               f"metres, got {value!r}")
    return float(value[0]), float(value[1])


def parse_obstacles(doc, source: str = "<memory>") -> ObstacleMap:
    """An obstacle file's document, checked field by field (one line per problem)."""
    if not isinstance(doc, dict):
        raise ObstacleFileError(source, "document", "expected a JSON object")
    if doc.get("format") != OBSTACLES_FORMAT:
        raise ObstacleFileError(source, "format", f"expected {OBSTACLES_FORMAT!r}, got "
                                                  f"{doc.get('format')!r}")
    if doc.get("version") != OBSTACLES_VERSION:
        raise ObstacleFileError(source, "version", f"this agiletrack reads version "
                                                   f"{OBSTACLES_VERSION}, got "
                                                   f"{doc.get('version')!r}")
    unknown = sorted(set(doc) - {"format", "version", "obstacles", "start_m", "goal_m"})
    if unknown:
        raise ObstacleFileError(source, unknown[0], "unknown field (fields: format, version, "
                                                    "obstacles, start_m, goal_m)")
    items = doc.get("obstacles")
    if not isinstance(items, list):
        raise ObstacleFileError(source, "obstacles", "expected a list of {center_m, radius_m}")
    centers, radii = [], []
    for i, o in enumerate(items):
        where = f"obstacles[{i}]"
        if not isinstance(o, dict) or set(o) != {"center_m", "radius_m"}:
            raise ObstacleFileError(source, where, "expected {\"center_m\": [x, y], "
                                                   "\"radius_m\": r}")
        centers.append(_xy(o["center_m"], source, f"{where}.center_m"))
        r = o["radius_m"]
        if (not isinstance(r, (int, float)) or isinstance(r, bool) or not math.isfinite(r)
                or not r > 0):
            raise ObstacleFileError(source, f"{where}.radius_m",
                                    f"expected a radius > 0 m, got {r!r}")
        radii.append(float(r))
    c = np.array(centers, dtype=float).reshape(-1, 2)
    r = np.array(radii, dtype=float)
    uniform = r.size == 0 or bool(np.all(r == r[0]))
    field_ = ObstacleField(c, float(r.max()) if r.size else AvoidConfig().obstacle_radius_m,
                           None if uniform else r)
    start = _xy(doc["start_m"], source, "start_m") if "start_m" in doc else None
    goal = _xy(doc["goal_m"], source, "goal_m") if "goal_m" in doc else None
    return ObstacleMap(field_, start, goal, str(source))


def load_obstacles(path) -> ObstacleMap:
    """Read an obstacle file (docs/spec.md#obstacle-files)."""
    import json
    try:
        text = open(path, encoding="utf-8").read()  # noqa: SIM115
    except UnicodeDecodeError:
        raise ObstacleFileError(path, "file", "not UTF-8 text") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ObstacleFileError(path, "file", f"not JSON: {e.msg} at line {e.lineno}, "
                                              f"column {e.colno}") from None
    return parse_obstacles(doc, str(path))


def check_obstacles_in_box(obstacles: ObstacleField, lo_m, hi_m, source: str) -> None:
    """Every cylinder wholly inside the box's x, y faces."""
    if not obstacles.centers_m.size:
        return
    r = obstacles.each_radius_m
    lo, hi = np.asarray(lo_m, float)[:2], np.asarray(hi_m, float)[:2]
    out = np.flatnonzero(np.any(obstacles.centers_m - r[:, None] < lo, axis=1)
                         | np.any(obstacles.centers_m + r[:, None] > hi, axis=1))
    if out.size:
        c = obstacles.centers_m[out[0]]
        raise ConfigError(f"{source}: obstacle {int(out[0])} at ({c[0]:.2f}, {c[1]:.2f}) m, "
                          f"radius {float(r[out[0]]):.2f} m, is not inside the geofence "
                          f"x, y {lo.tolist()}..{hi.tolist()} m")
