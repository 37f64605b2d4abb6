"""``fly --avoid``: the aggressive avoidance flight (thesis §3.2.1) through cflib.

The obstacles come from a file (:func:`agiletrack.experiments.avoid.load_obstacles`,
docs/spec.md#obstacle-files) or from motion-capture rigid bodies (their positions when
the flight is set up, each a cylinder of one radius).  The vehicle takes off where it
stands; its first reference is ``avoid``'s straight line from there to the goal at
``avoid``'s altitude (:func:`~agiletrack.experiments.avoid.straight_line`), and on the
trajectory leg ``avoid``'s re-planner (:class:`~agiletrack.experiments.avoid.Planner`)
runs inside every control period: the sensor emulated from the *measured* pose and the
obstacle map (range, field of view, occlusion), the reference re-planned only ahead of
the cycle being flown (its position, velocity and acceleration never jump), the leg
lasting to the re-planned trajectory's end.  Then ``fly``'s hold and landing, at the goal.

Outcome, from the flown data: ``reached_goal`` (within ``GOAL_TOLERANCE_M`` of the goal at
the end of the trajectory leg, the leg flown whole), ``collisions`` (times the measured
centre came closer than ``vehicle_radius_m`` to a cylinder's surface, each contact counted
once), ``min_clearance_m`` (the least such distance less the vehicle radius), the
re-planner's time per call (median, p99, max; wall clock and CPU) and the control periods
missed (a cycle more than 1.5 periods after the one before, or without a new pose).
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core.errors import ConfigError
from agiletrack.core.params import vehicle_params
from agiletrack.core.state import POS
from agiletrack.experiments.avoid import (
    ALTITUDE_M,
    GOAL_M,
    GOAL_TOLERANCE_M,
    AvoidConfig,
    ObstacleField,
    ObstacleMap,
    Planner,
    check_field,
    check_obstacles_in_box,
    straight_line,
)
from agiletrack.hardware.fly import FlightOptions, FlyError, Mode, SafetyEnvelope

LATE_PERIODS = 1.5  # a cycle this many periods after the one before missed its period


def obstacles_from_bodies(positions_m: dict, radius_m: float, source: str) -> ObstacleMap:
    """Cylinders at motion-capture rigid bodies' positions (``name -> (3,)``), one radius."""
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise FlyError(f"--obstacle-radius-m: must be > 0, got {radius_m}")
    c = np.array([np.asarray(p, float)[:2] for p in positions_m.values()]).reshape(-1, 2)
    return ObstacleMap(ObstacleField(c, float(radius_m)), None, None, source)


def plan_avoidance(ground_m, obstacles: ObstacleMap, envelope: SafetyEnvelope,
                   options: FlightOptions, *, goal_xy_m=None,
                   config: AvoidConfig | None = None) -> Planner:
    """The re-planner of the flight from ``ground_m`` (the vehicle's measured position) to
    the goal (``goal_xy_m``, else the file's ``goal_m``, else ``avoid``'s), checked
    before anything is sent: every obstacle inside the geofence, none covering the start
    or the goal, the goal and the first reference inside the geofence."""
    config = config if config is not None else AvoidConfig()
    params = vehicle_params(options.vehicle)
    fence = envelope.geofence
    start = (float(ground_m[0]), float(ground_m[1]))
    goal = tuple(float(v) for v in (goal_xy_m if goal_xy_m is not None
                                    else obstacles.goal_m if obstacles.goal_m is not None
                                    else GOAL_M))
    lo, hi = fence.lo_m, fence.hi_m
    if not (lo[0] <= goal[0] <= hi[0] and lo[1] <= goal[1] <= hi[1]):
        raise FlyError(f"--goal: ({goal[0]:.2f}, {goal[1]:.2f}) m is outside the geofence "
                       f"{list(lo)}..{list(hi)} m")
    if math.hypot(goal[0] - start[0], goal[1] - start[1]) < 2 * GOAL_TOLERANCE_M:
        raise FlyError(f"--goal: ({goal[0]:.2f}, {goal[1]:.2f}) m is where the vehicle stands")
    try:
        check_obstacles_in_box(obstacles.field, lo, hi, obstacles.source)
        check_field(obstacles.field, config, start, goal, obstacles.source)
    except ConfigError as e:
        raise FlyError(str(e)) from None
    traj = straight_line(config, params, start_xy=start, goal_xy=goal, altitude_m=ALTITUDE_M)
    return Planner(traj, obstacles.field, config, params)


def clearance_m(pos_xy_m: np.ndarray, field: ObstacleField, vehicle_radius_m: float
                ) -> np.ndarray:
    """``(T,)``: each position's least distance to a cylinder's surface, less the vehicle
    radius (negative: a collision)."""
    if not field.centers_m.size:
        return np.full(pos_xy_m.shape[0], np.inf)
    return field.surface_distances_m(pos_xy_m).min(axis=1) - vehicle_radius_m


def contacts(clear_m: np.ndarray) -> int:
    """Contacts in a clearance series: each run of negative values counts once."""
    hit = np.asarray(clear_m) < 0
    return int(np.count_nonzero(hit[1:] & ~hit[:-1]) + (1 if hit.size and hit[0] else 0))


def avoid_report(res, planner: Planner, goal_xy, obstacles: ObstacleMap,
                 config: AvoidConfig) -> dict:
    """The avoidance outcome (module docstring) from a :class:`~agiletrack.hardware.fly.
    FlightResult` flown with ``planner``."""
    log = res.log
    dt = 1.0 / res.metrics["loop"]["rate_hz"]
    airborne = log["mode"] != Mode.UNLOCK
    pos = log["x"][:, POS]
    clear = clearance_m(pos[airborne, :2], obstacles.field, config.vehicle_radius_m)
    track_i = list(res.legs).index("track")
    sel = np.flatnonzero((log["leg"] == track_i) & (log["mode"] == Mode.MISSION))
    n_span = math.floor(planner.trajectory.duration_s / dt + 1e-9) + 1
    whole = sel.size >= n_span
    end_err = (float(np.linalg.norm(pos[sel[-1], :2] - np.asarray(goal_xy))) if sel.size
               else math.inf)
    period = np.diff(log["cycle_s"])
    calls = np.asarray(planner.call_ms)
    cpu = np.asarray(planner.call_cpu_ms)

    def stats(a):
        if a.size == 0:
            return {"median": None, "p99": None, "max": None}
        return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
                "max": float(np.max(a))}
    n_coll = contacts(clear)
    reached = bool(whole and end_err < GOAL_TOLERANCE_M)
    return {
        "obstacles": obstacles.source, "n_obstacles": int(obstacles.field.centers_m.shape[0]),
        "goal_m": [float(goal_xy[0]), float(goal_xy[1])],
        "reached_goal": reached, "goal_error_m": None if not sel.size else end_err,
        "collisions": n_coll,
        "min_clearance_m": float(clear.min()) if clear.size and np.isfinite(clear.min())
        else None,
        "success": bool(reached and n_coll == 0 and res.completed),
        "n_seen": len(planner.known), "replans": int(planner.replans),
        "slowdown": float(planner.slowdown),
        "planner_calls": int(calls.size), "planner_ms": stats(calls),
        "planner_cpu_ms": stats(cpu),
        "missed_periods": int(np.count_nonzero(period > LATE_PERIODS * dt)),
        "missed_frames": int(res.metrics["loop"]["missed_frames"]),
        "planner_over_period": int(np.count_nonzero(calls > dt * 1e3)),
    }


def flown_trial(res, planner: Planner, initial, report: dict, obstacles: ObstacleMap,
                config: AvoidConfig) -> dict | None:
    """The flight's trajectory leg as an ``avoid`` trial (what ``avoid``'s figures and
    replay draw), from the flown data; ``None`` if the leg never started."""
    log = res.log
    track_i = list(res.legs).index("track")
    sel = np.flatnonzero((log["leg"] == track_i) & (log["mode"] == Mode.MISSION))
    if sel.size < 2:
        return None
    state = log["x"][sel]
    clear = clearance_m(state[:, :2], obstacles.field, config.vehicle_radius_m)
    t = log["t_s"][sel] - log["t_s"][sel[0]]
    return {
        "name": f"{obstacles.source} (flown)", "success": report["success"],
        "collided": report["collisions"] > 0, "crashed": bool(res.metrics["crashed"]),
        "min_clearance_m": float(clear.min()) if np.isfinite(clear.min()) else math.inf,
        "recording": {"t_s": t, "state": state, "ref_m": log["ref"][sel, 0],
                      "initial": initial, "final": planner.trajectory,
                      "obstacles": obstacles.field, "known": sorted(planner.known),
                      "closest_step": int(np.argmin(clear))},
    }
