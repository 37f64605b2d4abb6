"""``fly --swarm`` without sockets or real time: the plan from the ground positions, the
aligned holds, the separation guard, the ready check, and :func:`fly_swarm` driving the
simulator behind the firmware's commander (one per vehicle) on a fake clock."""

from __future__ import annotations

import numpy as np
import pytest
from fly_fakes import DT_S, FakeClock, SimVehicle

from agiletrack.control import make_controller
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.swarm import CIRCLE_RADIUS_M, MIN_SEPARATION_M, make_scenario
from agiletrack.experiments.swarm import fly as swarm_fly
from agiletrack.hardware.fly import FlightOptions, FlyError, Mode, SafetyEnvelope
from agiletrack.hardware.swarm_flight import (
    GUARD_HORIZON_S,
    GUARD_MEASURED_M,
    GUARD_PREDICTED_M,
    align_holds,
    fly_swarm,
    guard_pairs,
    pair_distances,
    plan_pass,
)

OPTS = FlightOptions(hold_s=0.5, transit_speed_m_s=1.0)
ENV = SafetyEnvelope()


def _ground(n: int, seed: int = 0) -> np.ndarray:
    g = np.zeros((n, 3))
    g[:, :2] = make_scenario(n, seed=seed).starts_m[:, :2]
    return g


def _fly(n: int, *, fault_of=None, sleep=None, seed: int = 0):
    """``n`` simulated vehicles on the swarm layout flown by ``fly_swarm``;
    ``fault_of(i, vehicles)`` gives vehicle ``i``'s pose fault (or ``None``)."""
    clock = FakeClock()
    ground = _ground(n, seed)
    vehicles: list = []
    for i in range(n):
        fault = None if fault_of is None else fault_of(i, vehicles)
        vehicles.append(SimVehicle(clock, ground[i], fault=fault))
    firsts = [v.source.open() for v in vehicles]
    plan = plan_pass([f.pos_m for f in firsts], "lqi", OPTS, ENV)
    events: list = []
    res = fly_swarm([v.link for v in vehicles], [v.source for v in vehicles], plan, "lqi",
                    ENV, OPTS, first_poses=firsts, clock=clock,
                    sleep=sleep if sleep is not None else clock.sleep,
                    on_event=lambda i, t, text: events.append((i, t, text)))
    return res, vehicles, events, plan


def _pose_lost(vehicle: int, after_s: float):
    """``_fly``'s ``fault_of``: ``vehicle``'s pose stream stops ``after_s`` after its first
    thrust."""
    def fault_of(i, vehicles):
        if i != vehicle:
            return None
        return lambda since, pos, euler: (None if since is not None and since > after_s
                                          else (pos, euler))
    return fault_of


def test_the_plan_from_the_swarm_layout_is_swarms_own():
    """From the ground below swarm's starts, the pass planned is swarm's: the same
    trajectories, slots and lag-compensated references, bit for bit."""
    ground = _ground(3)
    plan = plan_pass(ground, "lqi", FlightOptions(), ENV)
    rep = swarm_fly(make_controller("lqi"), make_scenario(3), config=SimConfig(firmware="current"))
    assert plan.schedule.slot_time_s.tolist() == [v["planned_time_s"] for v in rep["vehicles"]]
    assert plan.schedule.reference_time_s.tolist() == [v["reference_time_s"]
                                                       for v in rep["vehicles"]]


def test_holds_align_every_trajectory_start_and_every_landing():
    ground = _ground(4, seed=2)
    plan = plan_pass(ground, "lqi", OPTS, ENV)
    before, after = align_holds(ground, plan.trajectories, "lqi", OPTS, SimConfig(
        firmware=OPTS.firmware))
    assert (before, after) == (plan.hold_before_cycles, plan.hold_after_cycles)
    assert min(before) == round(OPTS.hold_s / DT_S) and min(after) == round(OPTS.hold_s / DT_S)
    assert len(set(before)) > 1  # different take-off heights: different holds


@pytest.mark.parametrize("ground, point, expect", [
    ([[2.0, 2.1, 0.0], [3.0, 3.0, 0.0]], (2, 2, 1),
     "vehicle 0 stands 0.10 m from the meeting point"),
    ([[1.0, 1.0, 0.0], [1.1, 1.0, 0.0]], (2, 2, 1), "vehicles 0 and 1 stand 0.10 m apart"),
    ([[0.5, 1.5, 0.0], [3.0, 3.0, 0.0]], (1, 1, 1), "vehicle 1's end point [-1.0, -1.0"),
])
def test_a_layout_with_no_plan_is_one_line(ground, point, expect):
    with pytest.raises(FlyError, match="no synchronised plan") as e:
        plan_pass(np.array(ground), "lqi", OPTS, ENV, meeting_point_m=point)
    assert expect in str(e.value) and "\n" not in str(e.value)


def test_guard_distances_and_trips():
    pos = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]])
    vel = np.array([[1.5, 0.0, 0.0], [-1.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
    now, ahead = pair_distances(pos, vel, GUARD_HORIZON_S)
    assert now[0, 1] == pytest.approx(1.0)
    assert ahead[0, 1] == pytest.approx(1.0 - 3.0 * GUARD_HORIZON_S)  # closing at 3 m/s
    assert ahead[0, 2] == pytest.approx(now[0, 2])  # parting: now is the least
    assert guard_pairs(pos, vel, [True] * 3) == [(0, 1, pytest.approx(1.0),
                                                   pytest.approx(1.0 - 3 * GUARD_HORIZON_S))]
    fast = vel * 2  # they would meet within the horizon
    assert pair_distances(pos, fast, GUARD_HORIZON_S)[1][0, 1] == pytest.approx(0.0)
    assert guard_pairs(pos, vel, [True, False, True]) == []  # only watched pairs
    still = np.zeros((3, 3))
    assert guard_pairs(pos, still, [True] * 3) == []
    close = pos.copy()
    close[1, 0] = GUARD_MEASURED_M - 0.01
    assert [p[:2] for p in guard_pairs(close, still, [True] * 3)] == [(0, 1)]
    assert GUARD_PREDICTED_M < GUARD_MEASURED_M == MIN_SEPARATION_M


def test_three_simulated_vehicles_fly_the_pass_as_swarm_does():
    res, vehicles, events, _plan = _fly(3)
    rep = res.report
    assert res.completed and res.refused is None
    assert not rep["guard"]["tripped"]
    assert rep["all_inside_circle"]
    assert rep["min_separation_m"] > MIN_SEPARATION_M
    assert rep["mean_timing_error_s"] < 0.01  # 1 % of the slots' 1 s spacing
    for v, veh in zip(rep["vehicles"], vehicles, strict=True):
        assert v["completed"] and v["pass_distance_m"] < CIRCLE_RADIUS_M
        assert not veh.crashed and veh.position_m[2] < 0.05  # landed
    # one common cycle for every trajectory start and every landing
    starts = {round(t, 3) for i, t, text in events if text.startswith("track")}
    lands = {round(t, 3) for i, t, text in events if text.startswith("land")}
    assert len(starts) == 1 and len(lands) == 1
    assert rep["recording"]["state"].shape[1] == 3


def test_a_near_miss_stops_both_trajectories_and_they_land_together():
    """Vehicle 0's pose jumps next to vehicle 1 mid-pass (a motion-capture swap): the
    guard brakes both, they hold, and land in the planned landing cycle."""
    t_jump = {}

    def fault_of(i, vehicles):
        if i != 0:
            return None

        def fault(since, pos, euler):
            if since is not None and 6.0 < since < 6.05:  # 50 ms, then right again
                t_jump.setdefault("t", since)
                return vehicles[1].position_m + np.array([0.1, 0.0, 0.0]), euler
            return pos, euler
        return fault
    res, vehicles, events, _plan = _fly(3, fault_of=fault_of)
    rep = res.report
    assert rep["guard"]["tripped"] and not res.completed
    guard = [(i, text) for i, t, text in events if text.startswith("separation guard")]
    assert {i for i, _ in guard} == {0, 1}
    assert all("brake" in text for _, text in guard)
    lands = {round(t, 3) for i, t, text in events if text.startswith("land")}
    assert len(lands) == 1  # every landing in its planned cycle
    assert all(not v.crashed for v in vehicles)
    # the third vehicle stopped too (the plan is off), and every braked vehicle came
    # straight down from where it held, not across the others to its planned end
    assert any(i == 2 and "stopped (separation guard)" in text for i, t, text in events)
    for k in range(3):
        log, legs = res.logs[k], res.legs[k]
        held = log["x"][(log["leg"] == legs.index("brake")) & (log["mode"] == Mode.MISSION)]
        assert np.linalg.norm(vehicles[k].position_m[:2] - held[-1, :2]) < 0.05


def test_a_vehicle_that_leaves_its_mission_stops_the_others():
    res, vehicles, events, _plan = _fly(3, fault_of=_pose_lost(2, after_s=6.0))
    texts = [(i, text) for i, t, text in events]
    assert any(i == 2 and "blind descent" in text for i, text in texts)
    assert {i for i, text in texts if "vehicle 2 left its mission" in text} == {0, 1}
    assert not res.completed
    assert [v["safety_event"] for v in res.report["vehicles"]] == [
        "swarm stopped", "swarm stopped", "pose lost"]
    assert not res.report["guard"]["tripped"]
    assert not vehicles[0].crashed and not vehicles[1].crashed  # 2 came down blind


def test_a_loop_that_cannot_keep_100_hz_refuses_before_take_off():
    clock_box = {}

    def slow_sleep(s):  # every tenth wait oversleeps by 20 ms: periods of 21 ms
        clock_box["n"] = clock_box.get("n", 0) + 1
        clock_box["clock"].sleep(s + (0.020 if clock_box["n"] % 10 == 0 else 0.0))

    clock = FakeClock()
    clock_box["clock"] = clock
    ground = _ground(2)
    vehicles = [SimVehicle(clock, g) for g in ground]
    firsts = [v.source.open() for v in vehicles]
    plan = plan_pass([f.pos_m for f in firsts], "lqi", OPTS, ENV)
    res = fly_swarm([v.link for v in vehicles], [v.source for v in vehicles], plan, "lqi",
                    ENV, OPTS, first_poses=firsts, clock=clock, sleep=slow_sleep)
    assert res.refused is not None and "cannot keep 100 Hz with 2 vehicles" in res.refused
    for v in vehicles:
        assert all(sp[3] == 0 for sp in v.link.setpoints)  # no motor ever ran
        assert v.position_m[2] == pytest.approx(0.0, abs=1e-6)
    for log in res.logs:
        assert not np.any(log["mode"] == Mode.MISSION)


def test_a_vehicle_lost_in_the_take_off_keeps_the_others_off_their_trajectories():
    res, vehicles, events, _plan = _fly(3, fault_of=_pose_lost(1, after_s=0.8))
    assert not any(text.startswith("track") for i, t, text in events)
    assert {i for i, t, text in events if "vehicle 1 left its mission" in text} == {0, 2}
    assert [v["safety_event"] for v in res.report["vehicles"]] == [
        "swarm stopped", "pose lost", "swarm stopped"]
    assert not vehicles[0].crashed and not vehicles[2].crashed
    assert vehicles[0].position_m[2] < 0.05 and vehicles[2].position_m[2] < 0.05
