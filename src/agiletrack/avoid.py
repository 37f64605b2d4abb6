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

from .controllers.base import Reference
from .params import CRAZYFLIE, CrazyflieParams
from .sim import ExitStatus, SimConfig, Simulator
from .trajectory import DEGREE, Trajectory, check_feasibility

START_M = (0.0, 0.0)
GOAL_M = (3.5, 3.5)
ALTITUDE_M = 1.0
GOAL_TOLERANCE_M = 0.1  # success: within this of the goal at the end
HOLD_S = 1.0  # simulated hover after the reference ends
PLANNER_FEASIBILITY_DT_S = 5e-3  # the re-planner checks its segment on a 5 ms grid (speed)
MAX_REPLANS_PER_CALL = 1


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

    def __post_init__(self) -> None:
        for name in ("density_per_m2", "obstacle_radius_m", "vehicle_radius_m", "keepout_m",
                     "sensor_range_m", "sensor_fov_deg", "margin_m", "freeze_s", "window_s",
                     "insert_spacing_s", "peak_accel_ratio", "look_ahead_s"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"AvoidConfig.{name}: must be finite and >= 0, got {v}")
        if not 0 < self.peak_accel_ratio <= 1:
            raise ValueError(f"AvoidConfig.peak_accel_ratio: must be in (0, 1], got "
                             f"{self.peak_accel_ratio}")
        if not 0 < self.sensor_fov_deg < 360:
            raise ValueError(f"AvoidConfig.sensor_fov_deg: must be in (0, 360), got "
                             f"{self.sensor_fov_deg}")

    @property
    def contact_m(self) -> float:
        return self.vehicle_radius_m + self.obstacle_radius_m


@dataclass(frozen=True)
class ObstacleField:
    centers_m: np.ndarray  # (M, 2)
    radius_m: float


def make_field(config: AvoidConfig, seed: int) -> ObstacleField:
    """``round(density x area)`` cylinders uniform in the start-goal square, none
    within ``keepout_m`` of start or goal (rejection sampling, seeded)."""
    lo = np.array(START_M)
    hi = np.array(GOAL_M)
    area = float(np.prod(hi - lo))
    n = round(config.density_per_m2 * area)
    rng = np.random.Generator(np.random.PCG64(seed))
    pts = []
    tries = 0
    clear = config.keepout_m + config.obstacle_radius_m
    while len(pts) < n:
        tries += 1
        if tries > 1000 * max(n, 1):
            raise ValueError(f"obstacle field: cannot place {n} obstacles (density "
                             f"{config.density_per_m2}/m^2) outside the start and goal zones")
        p = rng.uniform(lo, hi)
        if np.linalg.norm(p - lo) < clear or np.linalg.norm(p - hi) < clear:
            continue
        pts.append(p)
    return ObstacleField(np.array(pts).reshape(-1, 2), config.obstacle_radius_m)


def check_field(obstacles: ObstacleField, config: AvoidConfig) -> None:
    """Refuse fields whose obstacles cover the start or the goal."""
    for name, p in (("start", START_M), ("goal", GOAL_M)):
        if obstacles.centers_m.size:
            d = np.linalg.norm(obstacles.centers_m - np.asarray(p), axis=1)
            if np.any(d < config.contact_m):
                raise ValueError(f"obstacle field: an obstacle covers the {name} {list(p)} m")


def sense(pos_xy, heading_xy, obstacles: ObstacleField, range_m: float, fov_deg: float):
    """Indices of the obstacles the sensor sees from ``pos_xy`` looking along
    ``heading_xy``: within range (surface), inside the field of view (some part of
    the disk), and not hidden by a nearer obstacle (the ray to the centre does not
    cross a nearer disk)."""
    c = obstacles.centers_m
    if c.size == 0:
        return np.zeros(0, dtype=int)
    r = obstacles.radius_m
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
            if along > 0 and np.linalg.norm(rel[j] - along * u) < r:
                hidden = True
                break
        if not hidden:
            seen.append(int(i))
    return np.array(seen, dtype=int)


def straight_line(config: AvoidConfig, params: CrazyflieParams = CRAZYFLIE,
                  n_inner: int = 10) -> Trajectory:
    """Rest-to-rest degree-5 B-spline from start to goal, time-scaled so its peak
    horizontal acceleration is ``peak_accel_ratio`` of ``a_max(v)``."""
    a = np.array([*START_M, ALTITUDE_M])
    b = np.array([*GOAL_M, ALTITUDE_M])
    fr = np.r_[np.zeros(3), np.linspace(0, 1, n_inner + 2)[1:-1], np.ones(3)]
    cp = a + fr[:, None] * (b - a)
    n_int = len(cp) - DEGREE - 1
    knots = np.r_[np.zeros(DEGREE + 1), np.arange(1, n_int + 1) / (n_int + 1), np.ones(DEGREE + 1)]
    unit = Trajectory(knots, cp)
    lo, hi = 0.05, 100.0
    for _ in range(60):  # the ratio falls monotonically as the trajectory is stretched
        mid = math.sqrt(lo * hi)
        if check_feasibility(unit.time_scaled(mid), params).peak_accel_ratio > config.peak_accel_ratio:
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
    call_ms: list = field(default_factory=list)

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
        k = np.unravel_index(int(np.argmin(d)), d.shape)
        return float(d[k]), float(t[k[0]])

    def update(self, t_s: float, pos_xy, vel_xy) -> bool:
        """Sense, and re-plan if the reference ahead passes too close to a known
        obstacle.  Returns whether the reference changed."""
        t0 = time.perf_counter()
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
        for _ in range(MAX_REPLANS_PER_CALL):  # the next call (10 ms later) takes the rest
            d, t_c = self._clearance(self.trajectory, t_free, self.known)
            if d >= need:
                break
            new = self._replan(t_free, t_c, need)
            if new is None:
                break
            self.trajectory = new
            self.replans += 1
            changed = True
        self.call_ms.append((time.perf_counter() - t0) * 1e3)
        return changed

    def _replan(self, t_free: float, t_c: float, need: float) -> Trajectory | None:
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
        idx = list(self.known)
        seg_lo, seg_hi = float(sup_lo[movable].min()), float(sup_hi[movable].max())
        near = self.obstacles.centers_m[idx]
        k = int(np.argmin(np.linalg.norm(near - p_c, axis=1)))
        away = -1.0 if (near[k] - p_c) @ normal > 0 else 1.0
        t_seg = np.arange(seg_lo, seg_hi, 0.01)
        basis_seg = basis_m(t_seg)  # (T, M)
        base_xy = spl(t_seg)[:, 0:2]
        bump = basis_seg @ w  # lateral profile of a unit move
        for side in (away, -away):
            for delta in np.arange(0.04, 1.21, 0.04):
                # only the re-planned segment changes (local support): check it alone
                xy = base_xy + (side * delta * bump)[:, None] * normal
                d = np.min(np.linalg.norm(xy[:, None, :] - near[None, :, :], axis=2))
                if d < need:
                    continue
                cp = spl.c.copy()
                cp[movable, 0:2] += (side * delta * w)[:, None] * normal
                cand = Trajectory(knots, cp, yaw_rad=tr.yaw_rad)
                if check_feasibility(cand, self.params, dt_s=PLANNER_FEASIBILITY_DT_S,
                                     window=(seg_lo, seg_hi)).feasible:
                    return cand
                break  # farther out on this side only gets less feasible
        return None


def run_trial(controller, config: AvoidConfig = AvoidConfig(), seed: int = 0,
              obstacles: ObstacleField | None = None, sim_config: SimConfig | None = None,
              record: bool = False) -> dict:
    """One avoidance flight: field, sensor, planner and tracker at the control rate."""
    obstacles = make_field(config, seed) if obstacles is None else obstacles
    check_field(obstacles, config)
    sim_config = sim_config if sim_config is not None else SimConfig()
    traj0 = straight_line(config)
    planner = Planner(traj0, obstacles, config)
    sim = Simulator(1, sim_config)
    start = traj0.evaluate(0.0)
    sim.reset(start)
    controller.reset(1, sim_config, [traj0])
    dt = sim_config.control_dt_s
    n_steps = math.ceil((traj0.t_end_s + HOLD_S) / dt)
    obs = sim.observe()
    states = np.empty((n_steps + 1, 12))
    refs = np.empty((n_steps + 1, 3))
    states[0] = obs[0]
    refs[0] = start[0]
    min_clear = math.inf
    for k in range(n_steps):
        t = k * dt
        planner.update(t, obs[0, 0:2], obs[0, 3:5])
        tr = planner.trajectory
        r = tr.evaluate_all(t)
        ref = Reference(t_s=t, pos_m=r[:, 0], vel_m_s=r[:, 1], acc_m_s2=r[:, 2],
                        jerk_m_s3=r[:, 3], snap_m_s4=r[:, 4], yaw_rad=np.zeros(1))
        obs = sim.step(controller(obs, ref))
        x = sim.state[0]
        states[k + 1] = x
        refs[k + 1] = tr.evaluate(t + dt)[0]
        if obstacles.centers_m.size:
            d = np.min(np.linalg.norm(obstacles.centers_m - x[0:2], axis=1)) - config.contact_m
            min_clear = min(min_clear, float(d))
        if sim.status[0] != ExitStatus.FLYING:
            states = states[:k + 2]
            refs = refs[:k + 2]
            break
    crashed = bool(sim.status[0] != ExitStatus.FLYING)
    collided = min_clear < 0.0
    end_err = float(np.linalg.norm(states[-1, 0:2] - np.array(GOAL_M)))
    v = states[:, 3:6]
    acc = np.diff(v, axis=0) / dt
    calls = np.array(planner.call_ms)
    out = {
        "seed": seed, "success": bool(not crashed and not collided and end_err < GOAL_TOLERANCE_M),
        "collided": collided, "crashed": crashed, "goal_error_m": end_err,
        "min_clearance_m": min_clear, "n_obstacles": len(obstacles.centers_m),
        "n_seen": len(planner.known), "replans": planner.replans,
        "peak_speed_m_s": float(np.max(np.linalg.norm(v[:, 0:2], axis=1))),
        "peak_accel_m_s2": float(np.max(np.linalg.norm(acc[:, 0:2], axis=1))) if len(acc) else 0.0,
        "peak_roll_deg": float(np.degrees(np.max(np.abs(states[:, 6])))),
        "peak_pitch_deg": float(np.degrees(np.max(np.abs(states[:, 7])))),
        "peak_roll_rate_deg_s": float(np.degrees(np.max(np.abs(states[:, 9])))),
        "peak_pitch_rate_deg_s": float(np.degrees(np.max(np.abs(states[:, 10])))),
        "planner_ms_median": float(np.median(calls)), "planner_ms_p99": float(np.percentile(calls, 99)),
        "planner_ms_max": float(np.max(calls)),
    }
    if record:
        out["recording"] = {"t_s": np.arange(len(states)) * dt, "state": states, "ref_m": refs,
                            "initial": traj0, "final": planner.trajectory,
                            "obstacles": obstacles, "known": sorted(planner.known)}
    return out


def run_trials(controller_factory, trials: int, config: AvoidConfig = AvoidConfig(),
               first_seed: int = 0, progress=None) -> dict:
    """``trials`` seeded fields; per-trial reports and the success rate."""
    if not isinstance(trials, (int, np.integer)) or trials < 1:
        raise ValueError(f"--trials: must be a positive integer, got {trials!r}")
    runs = []
    for i in range(trials):
        runs.append(run_trial(controller_factory(), config, first_seed + i))
        if progress:
            progress(i + 1, trials)
    succ = [r["success"] for r in runs]
    calls_p99 = max(r["planner_ms_p99"] for r in runs)
    return {"trials": trials, "first_seed": first_seed, "success_rate": float(np.mean(succ)),
            "collisions": int(sum(r["collided"] for r in runs)),
            "crashes": int(sum(r["crashed"] for r in runs)),
            "peak_speed_m_s": float(max(r["peak_speed_m_s"] for r in runs)),
            "peak_accel_m_s2": float(max(r["peak_accel_m_s2"] for r in runs)),
            "planner_ms_median": float(np.median([r["planner_ms_median"] for r in runs])),
            "planner_ms_p99_worst": float(calls_p99),
            "planner_ms_max": float(max(r["planner_ms_max"] for r in runs)),
            "runs": runs}
