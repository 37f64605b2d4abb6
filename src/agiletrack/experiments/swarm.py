"""Multi-vehicle time synchronisation through a shared meeting point (thesis §3.1.3).

Each vehicle flies its own feasible B-spline through the meeting point (the
centre of a virtual circle of 20 cm radius).  Every vehicle knows the others'
control points and absolute knot vectors, so each can predict where and when
the paths come close (:func:`predict_conflicts`).  Priorities go by closeness to
the meeting point (closest first); in priority order each vehicle takes the
earliest integer second at which it can pass the meeting point at least
``min_gap_s`` after the previous one, and stretches its own knot vector to pass
exactly then (:func:`schedule`).  Stretching only slows a trajectory, so it stays
feasible; velocities scale by ``1/s`` and accelerations by ``1/s^2``.

Timing (:func:`compensate_lag`): a tracker passes the point later than its
reference does (``pid``, with no acceleration feed-forward, by 0.07-0.2 s).  By
default each vehicle predicts its own crossing with a closed-loop simulation of
its tracker on the nominal model and re-stretches its own knot vector so that the
predicted *flown* crossing falls on its slot (``timing="tracker"``);
``timing="reference"`` is the thesis-literal plan (the reference crosses on the slot).

Scenario (:func:`make_scenario`): vehicles start on a circle around the meeting
point at directions spread evenly over 180 degrees (plus a seeded jitter) and
radii spread between ``radius_min_m`` and ``radius_max_m`` (so priorities are
distinct), and fly through the meeting point to the mirrored point in x-y.  A
vehicle waits at its start and ends at its end point at its own altitude layer
(:func:`altitude_levels`), so neighbouring end points around the circle are
never at the same height; each path dips or climbs to pass the meeting point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams, nominal_params
from agiletrack.core.plant import plant_record
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import POS
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.trajectory import DEGREE, Trajectory, scale_to_feasible

CIRCLE_RADIUS_M = 0.2  # the virtual circle of §3.1.3
NOMINAL_MARGIN = 1.25  # nominal paths are this much slower than the fastest feasible
MIN_SEPARATION_M = 0.3  # the separation the scenario must keep (issue 6)
SEPARATION_PLAN_M = 0.4  # planned separation: 10 cm of margin for tracking errors
MAX_VEHICLES = 100  # decision: a pass a second (min gap 1 s): 100 vehicles schedule over 100 s


@dataclass(frozen=True)
class SwarmScenario:
    meeting_point_m: np.ndarray  # (3,)
    trajectories: list  # nominal (unscheduled) paths, one per vehicle
    starts_m: np.ndarray  # (N, 3)


def _check_meeting_point(point, box_m=THESIS_BOX_M) -> np.ndarray:
    m = np.asarray(point, dtype=float)
    if m.shape != (3,) or not np.all(np.isfinite(m)):
        raise ConfigError(f"meeting point: must be three finite numbers, got {point!r}")
    lo, hi = (np.asarray(b, dtype=float) for b in box_m)
    if np.any(m <= lo) or np.any(m >= hi):
        raise ConfigError(f"meeting point: {m.tolist()} lies outside the flight box "
                         f"{lo.tolist()}..{hi.tolist()} m")
    return m


def path_through(start_m, meeting_point_m, end_m,
                 params: CrazyflieParams = CRAZYFLIE) -> Trajectory:
    """Rest-to-rest degree-5 B-spline interpolating start, meeting point and end
    (zero velocity and acceleration at both ends), time-scaled to
    ``NOMINAL_MARGIN`` x its fastest feasible duration.  With start, meeting
    point and end on one line in x-y, the path is straight in x-y."""
    from scipy.interpolate import make_interp_spline
    pts = np.stack([np.asarray(start_m, float), np.asarray(meeting_point_m, float),
                    np.asarray(end_m, float)])
    zero = [(1, np.zeros(3)), (2, np.zeros(3))]
    spl = make_interp_spline([0.0, 0.5, 1.0], pts, k=DEGREE, bc_type=(zero, zero))
    unit = Trajectory(spl.t, spl.c)
    fastest, _ = scale_to_feasible(unit.time_scaled(0.1), params)
    return fastest.time_scaled(NOMINAL_MARGIN)


def altitude_levels(n: int) -> int:
    """How many altitude layers keep every two neighbouring end points apart.

    The 2n end points sit around the circle in the order start 0..n-1, end
    0..n-1, each vehicle at its own layer ``i mod k``; neighbours differ for any
    ``k >= 2`` except across the two seams (start n-1 / end 0, end n-1 / start 0),
    which need ``(n - 1) mod k != 0``."""
    return next(k for k in range(2, n + 2) if (n - 1) % k != 0) if n > 1 else 1


def make_scenario(n: int, meeting_point_m=(2.0, 2.0, 1.0), *, radius_min_m: float = 1.0,
                  radius_max_m: float = 1.6, altitude_spread_m: float = 0.5, seed: int = 0,
                  params: CrazyflieParams = CRAZYFLIE) -> SwarmScenario:
    """``n`` vehicles on paths through the meeting point (module docstring)."""
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f"number of vehicles: must be an integer in 1..{MAX_VEHICLES}, "
                          f"got {n!r}")
    m = _check_meeting_point(meeting_point_m)
    if not 0 < radius_min_m <= radius_max_m:
        raise ConfigError(f"radius: need 0 < radius_min ({radius_min_m}) <= radius_max "
                         f"({radius_max_m})")
    rng = np.random.Generator(np.random.PCG64(seed))
    # each path is a line through m, so n paths share 180 degrees of directions
    angles = np.pi * (np.arange(n) + rng.uniform(-0.15, 0.15, n)) / n
    radii = np.linspace(radius_min_m, radius_max_m, n) if n > 1 else np.array([radius_min_m])
    radii = rng.permutation(radii)
    k = altitude_levels(n)
    levels = np.linspace(-altitude_spread_m, altitude_spread_m, k) if k > 1 else np.zeros(1)
    z = m[2] + levels[np.arange(n) % k]
    starts = np.stack([m[0] + radii * np.cos(angles), m[1] + radii * np.sin(angles), z], axis=1)
    ends = np.stack([2 * m[0] - starts[:, 0], 2 * m[1] - starts[:, 1], z], axis=1)
    lo, hi = THESIS_BOX_M
    pts = np.concatenate([starts, ends])
    if np.any(pts <= lo) or np.any(pts >= hi):
        raise ConfigError(f"meeting point {m.tolist()}: the paths (radius up to {radius_max_m} m, "
                         f"altitude +-{altitude_spread_m} m) leave the flight box; move it "
                         "inwards or shrink the radius")
    trajs = [path_through(s0, m, e0, params) for s0, e0 in zip(starts, ends, strict=True)]
    return SwarmScenario(meeting_point_m=m, trajectories=trajs, starts_m=starts)


def scenario_from_ground(ground_xy_m, meeting_point_m=(2.0, 2.0, 1.0), *,
                         altitude_spread_m: float = 0.5, box_m=THESIS_BOX_M,
                         params: CrazyflieParams = CRAZYFLIE) -> SwarmScenario:
    """The pass planned from where the vehicles stand (``fly --swarm``): vehicle ``i``
    climbs above ``ground_xy_m[i]`` (``(N, 2)``) and flies through the meeting point to
    the mirrored point, as :func:`make_scenario` plans its own layout.  Altitude layers go
    by the vehicles' order around the meeting point (the direction of each start from it),
    so the starts of ``make_scenario(n, ...)`` give back its own scenario, bit for bit.

    Refused (:class:`ConfigError`, naming the vehicle) where no synchronised plan exists:
    two starts (hence two end points) closer than ``MIN_SEPARATION_M``, a start closer
    than ``SEPARATION_PLAN_M`` to the meeting point (no pass through it), or a start or
    end point outside ``box_m`` (``(2, 3)``: low and high corners)."""
    m = _check_meeting_point(meeting_point_m, box_m)
    g = np.asarray(ground_xy_m, dtype=float)
    if g.ndim != 2 or g.shape[1] != 2 or not 1 <= g.shape[0] <= MAX_VEHICLES:
        raise ConfigError(f"start layout: expected 1..{MAX_VEHICLES} positions x, y, got "
                          f"shape {g.shape}")
    n = g.shape[0]
    rel = g - m[:2]
    for i in range(n):
        d = float(np.hypot(*rel[i]))
        if d < SEPARATION_PLAN_M:
            raise ConfigError(f"start layout: vehicle {i} stands {d:.2f} m from the meeting "
                              f"point {m[:2].tolist()} (x, y); no pass through it can be "
                              f"planned closer than {SEPARATION_PLAN_M} m")
        for j in range(i):
            dij = float(np.hypot(*(g[i] - g[j])))
            if dij < MIN_SEPARATION_M:
                raise ConfigError(f"start layout: vehicles {j} and {i} stand {dij:.2f} m "
                                  f"apart, less than the separation {MIN_SEPARATION_M} m "
                                  "(they take off and land side by side)")
    rank = np.empty(n, dtype=int)
    rank[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]), kind="stable")] = np.arange(n)
    k = altitude_levels(n)
    levels = (np.linspace(-altitude_spread_m, altitude_spread_m, k) if k > 1
              else np.zeros(1))
    z = m[2] + levels[rank % k]
    starts = np.column_stack([g, z])
    ends = np.column_stack([2 * m[0] - g[:, 0], 2 * m[1] - g[:, 1], z])
    lo, hi = (np.asarray(b, dtype=float) for b in box_m)
    for what, pts in (("start", starts), ("end", ends)):
        for i, p in enumerate(pts):
            if np.any(p < lo) or np.any(p > hi):
                raise ConfigError(f"start layout: vehicle {i}'s {what} point "
                                  f"{np.round(p, 3).tolist()} m lies outside the flight box "
                                  f"{lo.tolist()}..{hi.tolist()} m (the pass ends at the "
                                  "start mirrored through the meeting point)")
    trajs = [path_through(s0, m, e0, params) for s0, e0 in zip(starts, ends, strict=True)]
    return SwarmScenario(meeting_point_m=m, trajectories=trajs, starts_m=starts)


def passing_time(traj: Trajectory, point_m, dt_s: float = 1e-2) -> tuple[float, float]:
    """Time [s] and distance [m] of the trajectory's closest approach to a point
    (sampled, then refined by Brent's method between the neighbouring samples)."""
    from scipy.optimize import minimize_scalar
    point_m = np.asarray(point_m, float)
    t = np.arange(traj.t_start_s, traj.t_end_s + 0.5 * dt_s, dt_s)
    d = np.linalg.norm(traj.evaluate(t) - point_m, axis=1)
    k = int(np.argmin(d))
    lo, hi = t[max(k - 1, 0)], t[min(k + 1, len(t) - 1)]
    if hi <= lo:
        return float(t[k]), float(d[k])
    r = minimize_scalar(lambda x: float(np.sum((traj.evaluate(x)[0] - point_m) ** 2)),
                        bounds=(lo, hi), method="bounded", options={"xatol": 1e-9})
    return float(r.x), float(math.sqrt(max(r.fun, 0.0)))


def predict_conflicts(trajectories, radius_m: float = MIN_SEPARATION_M, dt_s: float = 0.01):
    """Pairs whose planned positions come within ``radius_m`` at the same time:
    list of ``(i, j, time_s, distance_m, where_m (3,))`` at each pair's closest
    approach.  Uses only the shared control points and absolute knots."""
    t_end = max(tr.t_end_s for tr in trajectories)
    t = np.arange(0.0, t_end + 0.5 * dt_s, dt_s)
    pos = np.stack([tr.evaluate(t) for tr in trajectories])  # (N, T, 3)
    out = []
    for i in range(len(trajectories)):
        for j in range(i + 1, len(trajectories)):
            d = np.linalg.norm(pos[i] - pos[j], axis=1)
            k = int(np.argmin(d))
            if d[k] < radius_m:
                out.append((i, j, float(t[k]), float(d[k]), 0.5 * (pos[i, k] + pos[j, k])))
    return out


@dataclass(frozen=True)
class Schedule:
    priority: np.ndarray  # (N,) rank of each vehicle, 0 = first through
    nominal_time_s: np.ndarray  # (N,) time at the meeting point before scheduling
    slot_time_s: np.ndarray  # (N,) planned (integer) time at the meeting point
    scale: np.ndarray  # (N,) knot-vector stretch applied
    trajectories: list  # scheduled trajectories
    reference_time_s: np.ndarray | None = None  # (N,) reference at the point (default: slot)
    predicted_time_s: np.ndarray | None = None  # (N,) predicted flown crossing (tracker timing)


def _min_distance(a: Trajectory, others, dt_s: float = 0.01) -> float:
    """Closest planned approach [m] of ``a`` to any trajectory in ``others`` at equal times."""
    if not others:
        return math.inf
    t_end = max([a.t_end_s] + [o.t_end_s for o in others])
    t = np.arange(0.0, t_end + 0.5 * dt_s, dt_s)
    pa = a.evaluate(t)
    return float(min(np.min(np.linalg.norm(pa - o.evaluate(t), axis=1)) for o in others))


MAX_SLOT_TRIES = 60  # integer seconds a vehicle may wait past its earliest slot


def schedule(trajectories, meeting_point_m, min_gap_s: float = 1.0,
             separation_m: float = SEPARATION_PLAN_M) -> Schedule:
    """Priorities by closeness to the meeting point; in that order each vehicle
    takes the earliest integer-second slot at least ``min_gap_s`` after the one
    before it at which its stretched path keeps ``separation_m`` from every path
    already scheduled (predicted from their control points and absolute knots:
    a slow vehicle can still be near the point one second after another passed),
    and stretches its own knot vector to pass exactly then (module doc)."""
    m = np.asarray(meeting_point_m, float)
    n = len(trajectories)
    t_nom = np.empty(n)
    dist = np.empty(n)
    for i, tr in enumerate(trajectories):
        t_nom[i], d = passing_time(tr, m)
        if d > 1e-6:
            raise ConfigError(f"vehicle {i}: its path misses the meeting point by {d:.3f} m")
        dist[i] = np.linalg.norm(tr.evaluate(tr.t_start_s)[0] - m)
    order = np.lexsort((np.arange(n), dist))  # closest first; ties by index
    if not (min_gap_s >= 0 and math.isfinite(min_gap_s)):
        raise ConfigError(f"min_gap_s: must be finite and >= 0, got {min_gap_s}")
    slot = np.empty(n)
    scale = np.empty(n)
    scheduled: list = [None] * n
    done = []
    for rank_i, i in enumerate(order):
        tr = trajectories[i]
        earliest = math.ceil(t_nom[i] - 1e-9)  # stretching only: never sooner than nominal
        if rank_i > 0:
            earliest = max(earliest, math.ceil(slot[order[rank_i - 1]] + min_gap_s - 1e-9))
        for wait in range(MAX_SLOT_TRIES + 1):
            cand = earliest + wait
            f = (cand - tr.t_start_s) / (t_nom[i] - tr.t_start_s)
            stretched = tr.time_scaled(float(f))
            if _min_distance(stretched, done) >= separation_m:
                break
        else:
            raise ConfigError(f"vehicle {i}: no slot within {MAX_SLOT_TRIES} s keeps "
                             f"{separation_m} m from the others")
        slot[i], scale[i], scheduled[i] = cand, f, stretched
        done.append(stretched)
    rank = np.empty(n, dtype=int)
    rank[order] = np.arange(n)
    return Schedule(priority=rank, nominal_time_s=t_nom, slot_time_s=slot, scale=scale,
                    trajectories=scheduled)


def flown_passing(t_s: np.ndarray, pos_m: np.ndarray, point_m) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and distance [m] of each flown path's closest approach to a point:
    ``pos_m (T, N, 3)`` sampled at ``t_s (T,)``; sub-step time and distance from
    a parabola through the squared distances of the three samples around the minimum."""
    d = np.linalg.norm(pos_m - np.asarray(point_m, float), axis=2)  # (T, N)
    k = np.argmin(d, axis=0)
    cols = np.arange(d.shape[1])
    t_act = t_s[k].astype(float)
    inner = (k > 0) & (k < len(t_s) - 1)
    km, kp = np.clip(k - 1, 0, None), np.clip(k + 1, None, len(t_s) - 1)
    d0, d1, d2 = d[km, cols] ** 2, d[k, cols] ** 2, d[kp, cols] ** 2
    den = d0 - 2 * d1 + d2
    ok = inner & (den > 0)
    dt = t_s[1] - t_s[0] if len(t_s) > 1 else 0.0
    t_act[ok] += 0.5 * dt * (d0[ok] - d2[ok]) / den[ok]
    d_sq = d1.copy()
    d_sq[ok] -= (d2[ok] - d0[ok]) ** 2 / (8.0 * den[ok])
    return t_act, np.sqrt(np.maximum(d_sq, 0.0))


def closest_pair(t_s: np.ndarray, pos_m: np.ndarray):
    """The least distance [m] between two vehicles at equal times, and ``(i, j, t_s)``:
    ``pos_m (T, N, 3)`` sampled at ``t_s (T,)``, NaN where a vehicle has no sample;
    ``(inf, None)`` with fewer than two vehicles."""
    min_sep, pair = math.inf, None
    n = pos_m.shape[1]
    for i in range(n):
        for j in range(i + 1, n):
            dd = np.linalg.norm(pos_m[:, i] - pos_m[:, j], axis=1)
            if np.all(np.isnan(dd)):
                continue
            k = int(np.nanargmin(dd))
            if dd[k] < min_sep:
                min_sep, pair = float(dd[k]), (i, j, float(t_s[k]))
    return min_sep, pair


LAG_TOLERANCE_S = 5e-3  # stop once every predicted crossing is this close to its slot
LAG_ITERATIONS = 4  # predictions at most (pid, 3 vehicles: worst 185, 26, 3 ms: done at the 3rd)


def compensate_lag(controller, sched: Schedule, meeting_point_m, *,
                   config: SimConfig | None = None, iterations: int = LAG_ITERATIONS,
                   params: CrazyflieParams = CRAZYFLIE) -> Schedule:
    """Tracker timing (module doc): each vehicle simulates its own tracker on its
    scheduled reference (one batch, nominal model ``config``), and moves its
    reference's crossing earlier by the predicted lag, re-stretching its own knot
    vector; repeated (the lag depends on the stretch) until every predicted
    crossing is within ``LAG_TOLERANCE_S`` of its slot, or ``iterations``
    predictions were made.  ``predicted_time_s`` is the last prediction, of the
    returned trajectories.  A stretch that would make a path infeasible is not
    taken (that vehicle keeps its last feasible one)."""
    from agiletrack.reference.trajectory import check_feasibility
    m = np.asarray(meeting_point_m, float)
    n = len(sched.trajectories)
    base = sched.trajectories
    t0 = np.array([tr.t_start_s for tr in base])
    t_ref = sched.slot_time_s.astype(float).copy()  # the references' crossing times
    scale = np.ones(n)  # relative to the scheduled trajectories
    trajs = list(base)
    predicted = None
    iterations = max(int(iterations), 1)
    for it in range(iterations):
        res = run_batch(controller, trajs, config, record=list(range(n)))
        rec = res.recording
        predicted, _ = flown_passing(rec["t_s"], rec["state"][:, :, POS], m)
        err = predicted - sched.slot_time_s
        if np.max(np.abs(err)) < LAG_TOLERANCE_S or it == iterations - 1:
            break
        for i in range(n):
            target = t_ref[i] - err[i]
            f = (target - t0[i]) / (sched.slot_time_s[i] - t0[i])
            if not f > 0:
                continue
            cand = base[i].time_scaled(float(f))
            if check_feasibility(cand, params).feasible:
                t_ref[i], scale[i], trajs[i] = target, f, cand
    return Schedule(priority=sched.priority, nominal_time_s=sched.nominal_time_s,
                    slot_time_s=sched.slot_time_s, scale=sched.scale * scale,
                    trajectories=trajs, reference_time_s=t_ref, predicted_time_s=predicted)


TIMINGS = ("tracker", "reference")


def fly(controller, scenario: SwarmScenario, *, min_gap_s: float = 1.0,
        config: SimConfig | None = None, timing: str = "tracker",
        predict_config: SimConfig | None = None, seed: int = 0) -> dict:
    """Schedule and fly the scenario as one batch; per-vehicle report (JSON-able)
    plus the recording for figures under ``"recording"``.  ``timing``: see the
    module doc; the prediction uses ``predict_config`` (default: the nominal
    :class:`SimConfig` running the flight's firmware preset, nominal plant
    included: the vehicles predict on the model their trackers believe in), the
    flight ``config``, its plant model (``config.plant``) drawn per vehicle from
    ``seed``."""
    if timing not in TIMINGS:
        raise ConfigError(f"timing: must be one of {', '.join(TIMINGS)}, got {timing!r}")
    sched = schedule(scenario.trajectories, scenario.meeting_point_m, min_gap_s)
    if predict_config is None and config is not None:
        predict_config = SimConfig(params=nominal_params(config.params),
                                   firmware=config.firmware)
    if timing == "tracker":
        sched = compensate_lag(controller, sched, scenario.meeting_point_m,
                               config=predict_config)
    rep = fly_schedule(controller, scenario, sched, min_gap_s=min_gap_s, config=config,
                       seed=seed)
    rep["timing"] = timing
    return rep


def fly_schedule(controller, scenario: SwarmScenario, sched: Schedule, *,
                 min_gap_s: float = 1.0, config: SimConfig | None = None,
                 seed: int = 0) -> dict:
    """Fly an already computed :class:`Schedule` (see :func:`fly`); ``firmware``
    names the preset flown, ``plant`` the plant model's ``name`` and, off nominal,
    the ``model`` and the ``seed`` its vehicles were drawn from."""
    n = len(sched.trajectories)
    res = run_batch(controller, sched.trajectories, config, seed=seed, record=list(range(n)))
    rec = res.recording
    m = scenario.meeting_point_m
    pos = rec["state"][:, :, POS]  # (T, N, 3)
    t = rec["t_s"]
    t_act, d_pass = flown_passing(t, pos, m)
    t_ref = sched.slot_time_s if sched.reference_time_s is None else sched.reference_time_s
    vehicles = [
        {
            "vehicle": i, "priority": int(sched.priority[i]),
            "start_m": scenario.starts_m[i].tolist(),
            "nominal_time_s": float(sched.nominal_time_s[i]),
            "planned_time_s": float(sched.slot_time_s[i]),
            "reference_time_s": float(t_ref[i]),
            "actual_time_s": float(t_act[i]),
            "timing_error_s": float(abs(t_act[i] - sched.slot_time_s[i])),
            "pass_distance_m": float(d_pass[i]),
            "inside_circle": bool(d_pass[i] <= CIRCLE_RADIUS_M),
            "knot_scale": float(sched.scale[i]),
            "rms_pos_cm": float(res.pos_rms_cm[i]), "crashed": bool(res.crashed[i]),
        }
        for i in range(n)
    ]
    min_sep, pair = closest_pair(t, pos)
    errs = [v["timing_error_s"] for v in vehicles]
    cfg = config if config is not None else SimConfig()
    return {
        "controller": controller.name, "n_vehicles": n,
        "vehicle": cfg.params.vehicle.value,
        "firmware": cfg.firmware.name.value,
        "plant": plant_record(cfg.plant, seed),
        "meeting_point_m": m.tolist(),
        "circle_radius_m": CIRCLE_RADIUS_M, "min_gap_s": min_gap_s,
        "conflicts_before": [{"pair": [a, b], "time_s": tt, "distance_m": dd}
                             for a, b, tt, dd, _ in predict_conflicts(scenario.trajectories)],
        "conflicts_after": [{"pair": [a, b], "time_s": tt, "distance_m": dd}
                            for a, b, tt, dd, _ in predict_conflicts(sched.trajectories)],
        "vehicles": vehicles,
        "mean_timing_error_s": float(np.mean(errs)), "max_timing_error_s": float(np.max(errs)),
        "all_inside_circle": all(v["inside_circle"] for v in vehicles),
        "min_separation_m": min_sep if n > 1 else None,
        "min_separation_pair": None if pair is None else {"pair": list(pair[:2]),
                                                          "time_s": pair[2]},
        "recording": rec,
    }
