"""Time synchronisation through a meeting point (thesis §3.1.3)."""

import dataclasses

import numpy as np
import pytest

from agiletrack.cli import main
from agiletrack.control import make_controller
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.swarm import (
    CIRCLE_RADIUS_M,
    LAG_TOLERANCE_S,
    MIN_SEPARATION_M,
    altitude_levels,
    compensate_lag,
    flown_passing,
    fly,
    make_scenario,
    passing_time,
    path_through,
    predict_conflicts,
    schedule,
)
from agiletrack.reference.trajectory import check_feasibility


def test_knot_scaling_keeps_the_shape_and_scales_derivatives():
    tr = path_through([1.0, 1.0, 1.2], [2.0, 2.0, 1.0], [3.0, 3.0, 1.2])
    s = 1.7
    st = tr.time_scaled(s)
    tau = np.linspace(0, tr.duration_s, 57)
    assert np.allclose(st.evaluate(s * tau), tr.evaluate(tau), atol=1e-12)
    assert np.allclose(st.evaluate(s * tau, 1), tr.evaluate(tau, 1) / s, atol=1e-12)
    assert np.allclose(st.evaluate(s * tau, 2), tr.evaluate(tau, 2) / s ** 2, atol=1e-12)
    assert check_feasibility(st).feasible  # slower stays feasible


def test_path_passes_the_meeting_point_and_is_straight_in_xy():
    m = np.array([2.0, 2.0, 1.0])
    tr = path_through([1.0, 1.5, 1.4], m, [3.0, 2.5, 1.4])
    t, d = passing_time(tr, m)
    assert d < 1e-7 and t == pytest.approx(0.5 * tr.duration_s, abs=1e-6)  # Brent tolerance
    xy = tr.evaluate(np.linspace(0, tr.duration_s, 200))[:, :2]
    # collinear: cross product with the direction vanishes
    direction = np.array([2.0, 1.0]) / np.sqrt(5.0)
    rel = xy - m[:2]
    assert np.max(np.abs(rel[:, 0] * direction[1] - rel[:, 1] * direction[0])) < 1e-9


def test_priorities_and_slots_on_a_hand_made_case():
    m = np.array([2.0, 2.0, 1.0])
    # three vehicles at 1.5, 0.8 and 1.2 m from the point: priorities 2, 0, 1
    trajs = [path_through([0.5, 2.0, 1.5], m, [3.5, 2.0, 1.5]),
             path_through([2.0, 1.2, 0.5], m, [2.0, 2.8, 0.5]),
             path_through([2.0 + 1.2 / np.sqrt(2), 2.0 + 1.2 / np.sqrt(2), 1.0], m,
                          [2.0 - 1.2 / np.sqrt(2), 2.0 - 1.2 / np.sqrt(2), 1.0])]
    sch = schedule(trajs, m)
    assert list(sch.priority) == [2, 0, 1]
    order = np.argsort(sch.priority)
    slots = sch.slot_time_s[order]
    assert np.all(slots == np.round(slots))                 # integer seconds
    assert np.all(np.diff(slots) >= 1.0)                    # at least 1 s apart, by priority
    assert np.all(sch.slot_time_s >= sch.nominal_time_s)    # only stretched, never sped up
    assert np.all(sch.scale >= 1.0)
    for tr, slot in zip(sch.trajectories, sch.slot_time_s, strict=True):
        t, d = passing_time(tr, m)
        assert d < 1e-6 and t == pytest.approx(slot, abs=1e-6)
        assert check_feasibility(tr).feasible
    assert predict_conflicts(trajs)            # they would meet...
    assert not predict_conflicts(sch.trajectories)  # ...and no longer do


@pytest.mark.parametrize("n", [2, 3, 4, 5, 9, 10])
def test_altitude_layers_separate_neighbouring_end_points(n):
    k = altitude_levels(n)
    assert k >= 2 and (n - 1) % k != 0


@pytest.mark.parametrize("n, name", [(3, "lqi"), (3, "geometric"), (3, "pid"), (10, "lqi"),
                                     pytest.param(10, "pid", marks=pytest.mark.slow)])
def test_swarm_meets_the_timing_circle_and_separation_goals(n, name):
    rep = fly(make_controller(name), make_scenario(n))
    assert rep["mean_timing_error_s"] < 0.05
    assert all(v["pass_distance_m"] < CIRCLE_RADIUS_M for v in rep["vehicles"])
    assert rep["min_separation_m"] > MIN_SEPARATION_M
    assert not any(v["crashed"] for v in rep["vehicles"])


@pytest.mark.parametrize("kwargs, match", [
    ({"n": 0}, "number of vehicles"),
    ({"n": 3, "meeting_point_m": (5.0, 2.0, 1.0)}, "outside the flight box"),
    ({"n": 3, "meeting_point_m": (0.5, 2.0, 1.0)}, "leave the flight box"),
    ({"n": 3, "meeting_point_m": (2.0, np.nan, 1.0)}, "finite"),
])
def test_impossible_scenarios_give_a_clear_error(kwargs, match):
    n = kwargs.pop("n")
    with pytest.raises(ValueError, match=match):
        make_scenario(n, **kwargs)


def test_flown_passing_interpolates_between_samples():
    t = np.arange(0.0, 2.0, 0.01)
    x = 1.0 * (t - 1.234)  # 1 m/s past the origin at t = 1.234 s, 5 cm to the side
    pos = np.stack([x, np.full_like(t, 0.05), np.zeros_like(t)], axis=1)[:, None, :]
    t_pass, d = flown_passing(t, pos, [0.0, 0.0, 0.0])
    assert t_pass[0] == pytest.approx(1.234, abs=1e-9) and d[0] == pytest.approx(0.05, abs=1e-9)


def test_pid_lags_its_reference_and_tracker_timing_puts_it_on_the_slot():
    sc = make_scenario(3)
    sch = schedule(sc.trajectories, sc.meeting_point_m)
    ctrl = make_controller("pid")
    late = fly(ctrl, sc, timing="reference")  # thesis-literal: the reference is on the slot
    assert late["mean_timing_error_s"] > 0.05  # pid: no acceleration feed-forward
    assert all(v["actual_time_s"] > v["planned_time_s"] for v in late["vehicles"])
    comp = compensate_lag(ctrl, sch, sc.meeting_point_m)
    assert np.array_equal(comp.slot_time_s, sch.slot_time_s)  # same slots, earlier references
    assert np.all(comp.reference_time_s < comp.slot_time_s)
    assert np.max(np.abs(comp.predicted_time_s - comp.slot_time_s)) < LAG_TOLERANCE_S
    for tr, t_ref in zip(comp.trajectories, comp.reference_time_s, strict=True):
        t, d = passing_time(tr, sc.meeting_point_m)
        assert d < 1e-6 and t == pytest.approx(t_ref, abs=1e-6)
        assert check_feasibility(tr).feasible


def test_tracker_timing_holds_on_a_plant_the_prediction_does_not_know():
    # predicted on the nominal model, flown with mass +10 % and body drag x1.5
    plant = dataclasses.replace(CRAZYFLIE, mass_kg=1.1 * CRAZYFLIE.mass_kg,
                                effective_area_m2=1.5 * CRAZYFLIE.effective_area_m2)
    rep = fly(make_controller("pid"), make_scenario(3), config=SimConfig(params=plant))
    assert rep["timing"] == "tracker" and rep["mean_timing_error_s"] < 0.05
    assert rep["all_inside_circle"] and rep["min_separation_m"] > MIN_SEPARATION_M


def test_unknown_timing_is_refused():
    with pytest.raises(ValueError, match="timing"):
        fly(make_controller("lqi"), make_scenario(1), timing="sooner")


@pytest.mark.parametrize("args, match", [
    (["--n", "0"], "--n"),
    (["--meeting-point", "5,2,1"], "outside the flight box"),
    (["--meeting-point", "0.5,2,1"], "leave the flight box"),
    (["--meeting-point", "2,2"], "X,Y,Z"),
    (["--controller", "nope"], "unknown controller"),
    (["--mass-scale", "0"], "--mass-scale"),
])
def test_cli_impossible_scenarios_fail_in_one_line(args, match, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["swarm", *args, "--out", str(tmp_path / "out")])
    assert e.value.code != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("n, seed", [(1, 0), (2, 3), (3, 0), (5, 1), (10, 0), (10, 2)])
def test_planning_from_the_ground_gives_swarms_own_scenario_bit_for_bit(n, seed):
    """``fly --swarm`` plans from where the vehicles stand: below swarm's starts, the
    starts (altitude layers included) and every trajectory are swarm's own."""
    from agiletrack.experiments.swarm import scenario_from_ground
    a = make_scenario(n, seed=seed)
    b = scenario_from_ground(a.starts_m[::-1, :2][::-1])  # the order is the vehicles'
    assert np.array_equal(a.starts_m, b.starts_m)
    for x, y in zip(a.trajectories, b.trajectories, strict=True):
        assert np.array_equal(x.knots_s, y.knots_s)
        assert np.array_equal(x.control_points_m, y.control_points_m)


def test_altitude_layers_follow_the_order_around_the_meeting_point():
    from agiletrack.experiments.swarm import scenario_from_ground
    a = make_scenario(4, seed=1)
    perm = [2, 0, 3, 1]
    b = scenario_from_ground(a.starts_m[perm, :2])
    assert np.array_equal(b.starts_m, a.starts_m[perm])  # each vehicle keeps its layer
