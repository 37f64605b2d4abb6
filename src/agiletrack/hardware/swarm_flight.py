"""``fly --swarm``: several Crazyflies through the synchronised pass (thesis §3.1.3).

Plan: exactly as ``agiletrack swarm`` plans it
(:func:`agiletrack.experiments.swarm.scenario_from_ground`, then
:func:`~agiletrack.experiments.swarm.schedule` and, with ``timing="tracker"``,
:func:`~agiletrack.experiments.swarm.compensate_lag` on the vehicles' nominal model),
from the vehicles' measured positions on the ground.  Every vehicle flies ``fly``'s
mission (:class:`~agiletrack.hardware.fly.FlightLoop`: take-off, hold, trajectory, hold,
landing) with its own trackers; the holds are padded (:func:`align_holds`) so that every
trajectory starts in one common cycle (its time 0 is that cycle) and every landing begins
in one common cycle.

Clock: one :class:`~agiletrack.hardware.fly.SlotClock` for all.  Cycle ``k`` starts once a
new pose of every vehicle has come inside the slot's window (or at the window's end, a
missed frame for those without one), then every vehicle's loop runs its period: the
vehicles' reference times are the same ``k dt``.

Ready check (before take-off): the first :data:`READY_CHECK_S` of the flight send zero
thrust (the firmware's unlock) while every cycle does a flight cycle's work (every pose
in, a throwaway tracker's command per vehicle, every setpoint out).  If the loop period's
99th percentile over it exceeds :data:`MAX_PERIOD_P99_S` (15 ms), or a cycle's work (its
start to its last send) exceeds :data:`MAX_WORK_P99_SHARE` of the period at its 99th
percentile, the flight stops there, no motor having run: this machine cannot keep 100 Hz
for that many links.

Separation guard (across vehicles, on top of each one's envelope): every cycle, for each
pair of airborne vehicles of which at least one is on its trajectory, the measured
distance and the distance predicted at constant velocity over :data:`GUARD_HORIZON_S`.
If the measured one falls under :data:`GUARD_MEASURED_M` or the predicted one under
:data:`GUARD_PREDICTED_M`, both vehicles stop their trajectory
(:meth:`~agiletrack.hardware.fly.FlightLoop.brake_and_hold`: brake, hold where they
stopped, land straight down in the common landing cycle), and so does every other vehicle
on its trajectory: the plan is no longer what they fly around.  A vehicle that leaves its
mission (a descent, a blind descent, motors off, a lost link) stops the others the same
way (:meth:`~agiletrack.hardware.fly.FlightLoop.land_now`): before take-off they never take
off, in the take-off or a hold they descend where they are, on the trajectory they brake.
"""

from __future__ import annotations

import concurrent.futures
import math
import time
from dataclasses import dataclass

import numpy as np

from agiletrack.core.sim import SimConfig
from agiletrack.core.state import N_STATE, POS, VEL
from agiletrack.experiments.swarm import (
    CIRCLE_RADIUS_M,
    MIN_SEPARATION_M,
    Schedule,
    SwarmScenario,
    closest_pair,
    compensate_lag,
    flown_passing,
    scenario_from_ground,
    schedule,
)
from agiletrack.hardware.fly import (
    AIRBORNE_MODES,
    SEPARATION_GUARD,
    FlightLog,
    FlightLoop,
    FlightOptions,
    FlyError,
    Mode,
    SafetyEnvelope,
    SlotClock,
    _leg,
    _span_cycles,
    _stats_ms,
    plan_mission,
    throwaway_step,
)

READY_CHECK_S = 1.0  # zero-thrust cycles timed before take-off
READY_SKIP_CYCLES = 5  # the first periods (the links' first packets) are not judged
# the bound: a loop that keeps 100 Hz has its 99th-percentile period under 15 ms
MAX_PERIOD_P99_S = 0.015
# decision: and the check's work (a cycle's start to its last send) leaves a fifth of the
# period free at its 99th percentile: a flight cycle works about 1 ms more than a check
# cycle at 10 vehicles (the trackers' references, the log), and a loop with no headroom
# misses periods at the first hiccup of the machine (docs/hardware.md)
MAX_WORK_P99_SHARE = 0.8
# decision: the guard trips at the scenario's required separation (0.3 m) measured, or at
# 0.2 m predicted 0.3 s ahead at constant velocity (0.3 s: the brake's first 0.15 m at
# 2 m/s, with the attitude loop's lag).  The plan keeps 0.4 m (SEPARATION_PLAN_M); over the
# thesis's scenarios of 3 and 10 vehicles neither bound is reached (docs/hardware.md)
GUARD_MEASURED_M = MIN_SEPARATION_M
GUARD_PREDICTED_M = 0.2
GUARD_HORIZON_S = 0.3
SWARM_STOPPED = "swarm stopped"  # the safety event of a vehicle stopped for another's


@dataclass(frozen=True)
class SwarmFlightPlan:
    """The pass as planned from the vehicles' ground positions."""

    scenario: SwarmScenario
    schedule: Schedule
    hold_before_cycles: tuple  # per vehicle: the hold before its trajectory
    hold_after_cycles: tuple  # ... and after it
    timing: str

    @property
    def trajectories(self) -> list:
        return self.schedule.trajectories


def plan_pass(ground_m, controller: str, options: FlightOptions, envelope: SafetyEnvelope, *,
              meeting_point_m=(2.0, 2.0, 1.0), min_gap_s: float = 1.0,
              timing: str = "tracker") -> SwarmFlightPlan:
    """Plan the pass from ``ground_m`` (``(N, 3)``, the measured positions) as
    ``agiletrack swarm`` does, inside ``envelope``'s geofence, and the holds that
    synchronise the missions (:func:`align_holds`).  A layout with no plan raises
    :class:`~agiletrack.hardware.fly.FlyError` (one line)."""
    from agiletrack.control import make_controller
    from agiletrack.core.errors import ConfigError
    from agiletrack.core.params import vehicle_params
    from agiletrack.experiments.swarm import TIMINGS
    if timing not in TIMINGS:
        raise FlyError(f"--timing: must be one of {', '.join(TIMINGS)}, got {timing!r}")
    ground = np.asarray(ground_m, dtype=float)
    fence = envelope.geofence
    params = vehicle_params(options.vehicle)
    config = SimConfig(params=params, firmware=options.firmware)  # the trackers' belief
    try:
        scenario = scenario_from_ground(ground[:, :2], meeting_point_m,
                                        box_m=(fence.lo_m, fence.hi_m), params=params)
        sched = schedule(scenario.trajectories, scenario.meeting_point_m, min_gap_s)
        if timing == "tracker":
            sched = compensate_lag(make_controller(controller, model_params=params), sched,
                                   scenario.meeting_point_m, config=config, params=params)
    except ConfigError as e:
        raise FlyError(f"no synchronised plan: {e}") from None
    before, after = align_holds(ground, sched.trajectories, controller, options, config)
    return SwarmFlightPlan(scenario, sched, before, after, timing)


def align_holds(ground_m, trajectories, controller: str, options: FlightOptions,
                config: SimConfig) -> tuple[tuple, tuple]:
    """Hold cycles before and after each vehicle's trajectory such that every trajectory
    starts, and every landing begins, in the same cycle: the vehicle with the longest
    take-off holds ``options.hold_s``, the others longer; likewise after the
    trajectories, by their durations."""
    dt = config.control_dt_s
    pre, span = [], []
    for g, tr in zip(ground_m, trajectories, strict=True):
        legs = plan_mission(g, tr, controller, options, config, hold_before_cycles=0,
                            hold_after_cycles=0)
        i = next(j for j, leg in enumerate(legs) if leg.name == "track")
        pre.append(sum(leg.n_cycles for leg in legs[:i]))
        span.append(_span_cycles(tr, dt))
    hold = round(options.hold_s / dt)
    before = tuple(hold + max(pre) - p for p in pre)
    after = tuple(hold + max(span) - s for s in span)
    return before, after


def open_links(uris, make_link, timeout_s: float) -> list:
    """Connect every link at once (each one's own threads); any that fails closes them
    all, sending nothing, and raises its one line (the first URI's that failed)."""
    links = [make_link(u) for u in uris]
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=len(links)) as pool:
            futures = [pool.submit(link.open, timeout_s) for link in links]
            errors = [f.exception() for f in futures]
    except BaseException:  # Ctrl-C while connecting: close what connected
        for link in links:
            link.close(send_stop=False)
        raise
    bad = [e for e in errors if e is not None]
    if bad:
        for link in links:
            link.close(send_stop=False)
        raise bad[0]
    return links


def pair_distances(pos_m: np.ndarray, vel_m_s: np.ndarray, horizon_s: float):
    """Measured and predicted distances of every pair: ``pos_m``, ``vel_m_s`` ``(N, 3)``;
    returns ``(now (N, N), ahead (N, N))``, ``ahead`` the least distance over the next
    ``horizon_s`` at constant velocity (diagonals ``inf``)."""
    r = pos_m[None, :, :] - pos_m[:, None, :]  # (N, N, 3)
    u = vel_m_s[None, :, :] - vel_m_s[:, None, :]
    now = np.linalg.norm(r, axis=2)
    uu = np.einsum("ijk,ijk->ij", u, u)
    t = np.clip(-np.einsum("ijk,ijk->ij", r, u) / np.where(uu > 0, uu, 1.0), 0.0, horizon_s)
    ahead = np.linalg.norm(r + u * t[:, :, None], axis=2)
    n = pos_m.shape[0]
    now[np.arange(n), np.arange(n)] = np.inf
    ahead[np.arange(n), np.arange(n)] = np.inf
    return now, ahead


def guard_pairs(pos_m, vel_m_s, watched, *, measured_m: float = GUARD_MEASURED_M,
                predicted_m: float = GUARD_PREDICTED_M, horizon_s: float = GUARD_HORIZON_S):
    """The pairs ``(i, j, now_m, ahead_m)``, ``i < j``, both ``watched`` (``(N,)`` bool),
    whose measured distance is under ``measured_m`` or predicted one under
    ``predicted_m`` (module docstring)."""
    now, ahead = pair_distances(np.asarray(pos_m, float), np.asarray(vel_m_s, float), horizon_s)
    w = np.asarray(watched, dtype=bool)
    hit = ((now < measured_m) | (ahead < predicted_m)) & w[:, None] & w[None, :]
    i, j = np.nonzero(np.triu(hit, 1))
    return [(int(a), int(b), float(now[a, b]), float(ahead[a, b])) for a, b in zip(i, j,
                                                                                  strict=True)]


@dataclass
class SwarmFlightResult:
    report: dict  # the JSON document
    logs: list  # per vehicle, FlightLog.as_dict()
    events: list  # per vehicle
    legs: list  # per vehicle, the leg names by the log's index
    completed: bool
    refused: str | None = None  # the ready check's refusal (nothing took off)


def fly_swarm(links, sources, plan: SwarmFlightPlan, controller: str,  # noqa: PLR0913
              envelope: SafetyEnvelope, options: FlightOptions, *, first_poses,
              stop_requests=None, on_event=None, clock=time.perf_counter,
              sleep=time.sleep) -> SwarmFlightResult:
    """Fly the planned pass (module docstring): ``links[i]`` sends vehicle ``i``'s
    setpoints, ``sources[i]`` gives its poses, ``first_poses[i]`` is its first.
    ``on_event(i, t_s, text)`` reports each vehicle's events."""
    n = len(links)
    loops = []
    for i in range(n):
        def event(t_s, text, i=i):
            if on_event is not None:
                on_event(i, t_s, text)
        loops.append(FlightLoop(plan.trajectories[i], controller, envelope, options,
                                first_pose=first_poses[i], on_event=event, clock=clock,
                                hold_before_cycles=plan.hold_before_cycles[i],
                                hold_after_cycles=plan.hold_after_cycles[i],
                                unlock_s=READY_CHECK_S))
    starts = {_track_start(lp) for lp in loops}
    if len(starts) != 1:  # align_holds and FlightLoop disagree: a bug
        raise RuntimeError(f"the trajectories would start in different cycles: {starts}")
    dt = loops[0].dt_s
    # a throwaway tracker per vehicle: the ready check times a flight cycle's work
    config = loops[0].config
    probes = [_leg("probe", controller, tr, 0.0, dt, config) for tr in plan.trajectories]
    fresh = []
    for lp, src in zip(loops, sources, strict=True):
        s = src.wait(lp.last_seq, clock() + 10 * envelope.pose_timeout_s)
        if s is None:
            raise FlyError(f"no pose from {src.name} after the set-up")
        lp.take_pose(s)
        fresh.append(s.recv_s)
    slots = SlotClock(max(fresh), dt)
    logs = [FlightLog(lp.n_max) for lp in loops]
    n_check = loops[0].n_unlock - 1  # judged on the cycle before the first take-off
    cycle_s = np.zeros(max(lp.n_max for lp in loops) + 1)  # every cycle's start ...
    work_s = np.zeros_like(cycle_s)  # ... and its work: from its start to the last send
    refused = None
    left_mission: set = set()
    k = 0
    while not all(lp.done for lp in loops):
        slot_s = slots.slot_s(k)
        wait_s = slots.window_open_s(slot_s) - clock()
        if wait_s > 0:
            sleep(wait_s)
        close_s = slots.window_close_s(slot_s)
        samples = [src.wait(lp.last_seq, close_s) if not lp.done else None
                   for lp, src in zip(loops, sources, strict=True)]
        t_cycle = clock()
        got = [s.recv_s for s in samples if s is not None]
        slots.update(k, slot_s, max(got) if got else None, t_cycle)
        stops = stop_requests() if stop_requests is not None else 0
        for lp, s in zip(loops, samples, strict=True):
            if s is not None:
                lp.take_pose(s)
        cycle_s[min(k, cycle_s.size - 1)] = t_cycle
        if k <= n_check:
            for lp, probe in zip(loops, probes, strict=True):
                throwaway_step(probe, lp.state)
            if k == n_check:
                refused = _ready_verdict(cycle_s[READY_SKIP_CYCLES:k + 1],
                                         work_s[READY_SKIP_CYCLES:k], dt, n, config.control_hz)
                if refused is not None:  # said once, by the caller
                    for lp in loops:
                        lp.abort("the ready check refused the flight")
        _guard(loops, left_mission)
        for i, (lp, link, log) in enumerate(zip(loops, links, logs, strict=True)):
            if lp.done:  # landed: zero thrust until all are down (no watchdog lock)
                link.send(0.0, 0.0, 0.0, 0)
                continue
            if link.lost.is_set():
                lp.link_lost(link.lost_reason)
                lp.finish(link_lost=True)
                continue
            if log.full:
                lp.log_full()
                lp.finish(link_lost=False)
                continue
            c = lp.step(None, t_cycle, stops, fresh=samples[i] is not None)
            link.send(c.roll_deg, c.pitch_deg, c.yawrate_deg_s, c.thrust_pwm)
            log.record(c, t_cycle, clock())
            if lp.done:
                lp.finish(link_lost=False)
        work_s[min(k, work_s.size - 1)] = clock() - t_cycle
        k += 1
    results = [lp.result(log.as_dict(), setpoints_sent=link.sent, missed_frames=slots.missed,
                         resyncs=slots.resyncs)
               for lp, log, link in zip(loops, logs, links, strict=True)]
    report = swarm_report(plan, controller, loops, results, options)
    periods = np.diff(cycle_s[:min(k, cycle_s.size)])
    report["loop"] = {"rate_hz": config.control_hz, "cycles": k, "vehicles": n,
                      "period_ms": _stats_ms(periods),
                      "ready_check_period_ms": _stats_ms(periods[READY_SKIP_CYCLES:n_check]),
                      "work_ms": _stats_ms(work_s[n_check + 1:min(k, work_s.size)]),
                      "ready_check_work_ms": _stats_ms(work_s[READY_SKIP_CYCLES:n_check]),
                      "missed_frames": int(slots.missed), "resyncs": int(slots.resyncs)}
    report["refused"] = refused
    return SwarmFlightResult(report, [r.log for r in results], [r.events for r in results],
                             [r.legs for r in results], bool(report["completed"]), refused)


def _ready_verdict(cycle_s, work_s, dt: float, n: int, rate_hz) -> str | None:
    """The ready check's refusal (module docstring), or ``None``."""
    p99 = float(np.percentile(np.diff(cycle_s), 99))
    w99 = float(np.percentile(work_s, 99))
    why = None
    if p99 > MAX_PERIOD_P99_S:
        why = (f"the loop period's p99 was {p99 * 1e3:.1f} ms (at most "
               f"{MAX_PERIOD_P99_S * 1e3:g} ms)")
    elif w99 > MAX_WORK_P99_SHARE * dt:
        why = (f"a cycle's work took {w99 * 1e3:.1f} ms at its p99, more than "
               f"{100 * MAX_WORK_P99_SHARE:.0f} % of the {dt * 1e3:g} ms period")
    if why is None:
        return None
    return (f"cannot keep {rate_hz:g} Hz with {n} vehicles here: {why} over {READY_CHECK_S:g} "
            "s of zero thrust; nothing took off (fly fewer vehicles, or from a faster "
            "machine)")


def _track_start(loop: FlightLoop) -> int:
    """The cycle in which ``loop``'s trajectory leg starts."""
    return loop.n_unlock + sum(leg.n_cycles for leg in loop.legs[:loop.track_index])


def _left(lp: FlightLoop) -> bool:
    """The vehicle left its mission: a descent, a blind descent, motors off or a lost link
    (ended), before completing it; not a vehicle stopped for the swarm, still flying it."""
    if lp.completed:
        return False
    return lp.done or lp.mode in (Mode.DESCENT, Mode.BLIND, Mode.STOP)


def _guard(loops, left_mission: set) -> None:
    """The separation guard and the stop of the others (module docstring)."""
    for i, lp in enumerate(loops):
        if i in left_mission or not _left(lp):
            continue
        left_mission.add(i)
        why = f"vehicle {i} left its mission ({lp.safety_event or lp.mode.label})"
        for j, other in enumerate(loops):
            if j != i:
                other.land_now(why, SWARM_STOPPED)
    tracking = np.array([lp.tracking for lp in loops])
    if not tracking.any():
        return
    airborne = np.array([lp.mode in AIRBORNE_MODES and not lp.done for lp in loops])
    pos = np.stack([lp.state[POS] for lp in loops])
    vel = np.stack([lp.state[VEL] for lp in loops])
    for i, j, now, ahead in guard_pairs(pos, vel, airborne):
        if not (tracking[i] or tracking[j]):
            continue
        why = (f"separation guard: vehicles {i} and {j} {now:.2f} m apart, {ahead:.2f} m "
               f"predicted within {GUARD_HORIZON_S:g} s")
        loops[i].brake_and_hold(why)
        loops[j].brake_and_hold(why)
        for k, other in enumerate(loops):  # the plan is no longer what the others fly
            if k not in (i, j):
                other.brake_and_hold(f"vehicles {i} and {j} stopped (separation guard)",
                                     flag=SWARM_STOPPED)


def swarm_report(plan: SwarmFlightPlan, controller: str, loops, results, options) -> dict:
    """The flight's document (``swarm``'s keys, from the flown data) and, under
    ``"recording"``, the tracked segment as ``swarm``'s figures draw it."""
    n = len(loops)
    m = plan.scenario.meeting_point_m
    k0 = _track_start(loops[0])
    span = max(_span_cycles(tr, loops[0].dt_s) for tr in plan.trajectories)
    dt = loops[0].dt_s
    rows = np.arange(k0, k0 + span)
    state = np.full((span, n, N_STATE), np.nan)
    ref = np.full((span, n, 3), np.nan)
    for i, r in enumerate(results):
        log = r.log
        have = rows[rows < log["t_s"].shape[0]]
        state[:have.size, i] = log["x"][have]
        ref[:have.size, i] = log["ref"][have, 0]
    t = np.arange(span) * dt
    vehicles = []
    for i, (lp, r) in enumerate(zip(loops, results, strict=True)):
        log = r.log
        sel = np.flatnonzero((log["leg"] == lp.track_index) & (log["mode"] == Mode.MISSION))
        # the crossing of a trajectory flown whole (a stopped one has none)
        if sel.size >= _span_cycles(plan.trajectories[i], dt):
            t_i = (sel - k0) * dt
            ta, da = flown_passing(t_i, log["x"][sel][:, None, POS], m)
            t_act, d_pass = float(ta[0]), float(da[0])
        else:
            t_act = d_pass = math.nan
        slot = float(plan.schedule.slot_time_s[i])
        met = r.metrics
        vehicles.append({
            "vehicle": i, "priority": int(plan.schedule.priority[i]),
            "start_m": plan.scenario.starts_m[i].tolist(),
            "planned_time_s": slot,
            "reference_time_s": float(plan.schedule.reference_time_s[i]
                                      if plan.schedule.reference_time_s is not None else slot),
            "predicted_time_s": (float(plan.schedule.predicted_time_s[i])
                                 if plan.schedule.predicted_time_s is not None else None),
            "actual_time_s": None if math.isnan(t_act) else t_act,
            "timing_error_s": None if math.isnan(t_act) else abs(t_act - slot),
            "pass_distance_m": None if math.isnan(d_pass) else d_pass,
            "inside_circle": bool(d_pass <= CIRCLE_RADIUS_M) if not math.isnan(d_pass) else False,
            "knot_scale": float(plan.schedule.scale[i]),
            "rms_pos_cm": met["rms"]["pos_cm"], "rms": met["rms"],
            "crashed": met["crashed"], "completed": met["completed"],
            "safety_event": met["safety_event"], "setpoints_sent": met["setpoints_sent"],
            "events": r.events,
        })
    # the closest two vehicles came over the whole flight, at equal cycles (a log that
    # ended early: NaN after its end); the log's row k is cycle k, of time k dt
    whole = np.full((max(r.log["t_s"].shape[0] for r in results), n, 3), np.nan)
    for i, r in enumerate(results):
        whole[:r.log["t_s"].shape[0], i] = r.log["x"][:, POS]
    min_sep, pair = closest_pair(np.arange(whole.shape[0]) * dt, whole)
    errs = [v["timing_error_s"] for v in vehicles if v["timing_error_s"] is not None]
    return {
        "controller": controller, "n_vehicles": n, "timing": plan.timing,
        "vehicle": options.vehicle.value, "firmware": options.firmware.name.value,
        "meeting_point_m": m.tolist(), "circle_radius_m": CIRCLE_RADIUS_M,
        "track_start_s": k0 * dt,
        "vehicles": vehicles,
        "mean_timing_error_s": float(np.mean(errs)) if len(errs) == n else None,
        "max_timing_error_s": float(np.max(errs)) if len(errs) == n else None,
        "all_inside_circle": all(v["inside_circle"] for v in vehicles),
        "min_separation_m": min_sep if pair is not None else None,
        "min_separation_pair": None if pair is None else {"pair": list(pair[:2]),
                                                          "time_s": pair[2]},
        "guard": {"measured_m": GUARD_MEASURED_M, "predicted_m": GUARD_PREDICTED_M,
                  "horizon_s": GUARD_HORIZON_S,
                  "tripped": any(lp.safety_event == SEPARATION_GUARD for lp in loops)},
        "completed": all(v["completed"] for v in vehicles),
        "recording": {"t_s": t, "state": state, "ref_pos_m": ref},
    }


__all__ = ["GUARD_HORIZON_S", "GUARD_MEASURED_M", "GUARD_PREDICTED_M", "MAX_PERIOD_P99_S",
           "READY_CHECK_S", "SwarmFlightPlan", "SwarmFlightResult", "align_holds",
           "fly_swarm", "guard_pairs", "open_links", "pair_distances",
           "plan_pass"]
