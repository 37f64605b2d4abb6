"""Collision avoidance (thesis §3.2.1): sensor emulator, local re-planner, fields."""

import numpy as np
import pytest

from agiletrack.cli import main
from agiletrack.control import make_controller
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.avoid import (
    AvoidConfig,
    ObstacleField,
    Planner,
    check_field,
    make_field,
    run_trial,
    sense,
    straight_line,
)
from agiletrack.reference.trajectory import check_feasibility


def field(*centers, r=0.05):
    return ObstacleField(np.array(centers, float).reshape(-1, 2), r)


def test_sensor_sees_inside_range_and_field_of_view_only():
    f = field([0.8, 0.0], [1.3, 0.0], [0.5, 0.5], [-0.5, 0.0], [0.9, 0.1])
    seen = set(sense([0, 0], [1, 0], f, 1.0, 20.0))
    # 0: ahead, in range; 1: beyond 1 m; 2: 45 deg off axis; 3: behind;
    # 4: 6.3 deg off axis at 0.9 m: inside the 10 deg half-angle
    assert seen == {0, 4}


def test_sensor_does_not_see_behind_a_nearer_obstacle():
    f = field([0.4, 0.0], [0.9, 0.01])
    assert set(sense([0, 0], [1, 0], f, 1.0, 20.0)) == {0}
    # move the near one aside: now the far one is visible
    f = field([0.4, 0.3], [0.9, 0.01])
    assert 1 in set(sense([0, 0], [1, 0], f, 1.0, 20.0))


def test_replanned_segment_is_feasible_collision_free_and_rejoins():
    cfg = AvoidConfig()
    line = straight_line(cfg)
    f = field([1.75, 1.76])                 # right on the straight line
    pl = Planner(line, f, cfg)
    pl.known = {0}
    t_now = 0.5
    assert pl.update(t_now, line.evaluate(t_now)[0, :2], line.evaluate(t_now, 1)[0, :2])
    new = pl.trajectory
    t = np.arange(0, new.t_end_s, 0.005)
    d = np.linalg.norm(new.evaluate(t)[:, :2] - [1.75, 1.76], axis=1)
    assert d.min() >= cfg.contact_m + cfg.margin_m - 1e-3
    assert check_feasibility(new).feasible
    # the swerve keeps the margin the tracker needs to follow it
    assert check_feasibility(new).peak_accel_ratio <= cfg.replan_accel_ratio + 1e-3
    # unchanged before the obstacle's window and after it: it rejoins the line
    early = t[t < t_now]
    assert np.allclose(new.evaluate(early), line.evaluate(early), atol=1e-6)
    late = t[t > new.t_end_s - 0.5]
    assert np.allclose(new.evaluate(late), line.evaluate(late), atol=1e-6)
    # only added control points moved: the curve before the edit is identical
    assert len(new.control_points_m) > len(line.control_points_m)


def test_fields_are_seeded_keep_start_and_goal_clear_and_refuse_covered_goals():
    cfg = AvoidConfig()
    a, b = make_field(cfg, 3), make_field(cfg, 3)
    assert np.array_equal(a.centers_m, b.centers_m)
    assert len(a.centers_m) == round(1.2 * 3.5 * 3.5)
    assert np.all(np.linalg.norm(a.centers_m, axis=1) > cfg.keepout_m)
    with pytest.raises(ValueError, match="covers the goal"):
        check_field(field([3.5, 3.45]), cfg)
    with pytest.raises(ValueError, match="cannot place"):
        make_field(AvoidConfig(keepout_m=3.5), 0)  # the keep-out zones cover the square


def test_one_trial_reports_what_the_thesis_reports():
    rep = run_trial(make_controller("lqi"), AvoidConfig(), seed=0)
    for key in ("success", "min_clearance_m", "peak_speed_m_s", "peak_accel_m_s2",
                "peak_roll_deg", "peak_pitch_deg", "peak_roll_rate_deg_s",
                "peak_pitch_rate_deg_s", "planner_ms_median", "planner_ms_p99"):
        assert key in rep
    assert rep["success"] and rep["min_clearance_m"] > 0 and rep["replans"] >= 1


def test_knots_do_not_grow_on_a_conflict_already_re_planned():
    cfg = AvoidConfig()
    pl = Planner(straight_line(cfg), field([1.75, 1.76]), cfg)
    pl.known = {0}
    need = cfg.contact_m + cfg.margin_m
    _, t_c = pl._clearance(pl.trajectory, 0.5, pl.known)
    first = pl._replan(0.5, t_c, need)
    assert first is not None and len(first.knots_s) > len(pl.trajectory.knots_s)
    pl.trajectory = first
    again = pl._replan(0.5, t_c, need)  # the knots are there: none is added
    assert again is not None and len(again.knots_s) == len(first.knots_s)


def test_slow_down_keeps_the_flown_span_and_the_path_and_stays_feasible():
    cfg = AvoidConfig()
    line = straight_line(cfg)
    pl = Planner(line, field(), cfg)
    t_free = 1.0
    slow = pl._slow_down(t_free, t_c=3.0)
    assert slow is not None and pl.slowdown == cfg.slow_factor
    t = np.linspace(0.0, t_free, 50)
    assert np.allclose(slow.evaluate_all(t), line.evaluate_all(t), atol=1e-9)  # no jump
    assert slow.t_end_s > line.t_end_s + 0.5  # flown slower ...
    xy = slow.evaluate(np.linspace(t_free, slow.t_end_s, 200))[:, :2]
    assert np.max(np.abs(xy[:, 0] - xy[:, 1])) < 1e-9  # ... on the same straight path
    assert np.allclose(slow.evaluate(slow.t_end_s), line.evaluate(line.t_end_s), atol=1e-9)
    assert check_feasibility(slow).feasible
    # too late: a slow-down cannot start before a conflict 0.1 s ahead
    assert pl._slow_down(t_free, t_c=t_free + 0.1) is None


def test_a_goal_covered_by_an_obstacle_is_refused_before_flying():
    with pytest.raises(ValueError, match="covers the goal"):
        run_trial(make_controller("lqi"), AvoidConfig(), obstacles=field([3.5, 3.45]))


@pytest.mark.parametrize("args, match", [
    (["--trials", "0"], "--trials"),
    (["--density", "-1"], "density_per_m2"),
    (["--density", "nan"], "density_per_m2"),
    (["--density", "1000"], "would cover the whole square"),
    (["--controller", "nope"], "unknown controller"),
])
def test_cli_impossible_scenarios_fail_in_one_line(args, match, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["avoid", *args, "--out", str(tmp_path / "out")])
    assert e.value.code != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def _trial_by_hand(controller, config, seed):
    """The avoidance loop as it was written before it ran on the ClosedLoop: the
    simulator, the reference and the controller stepped by hand."""
    import math

    from agiletrack.control.base import Reference
    from agiletrack.core.sim import ExitStatus, Simulator
    from agiletrack.core.state import POS_XY, VEL_XY
    from agiletrack.experiments.avoid import HOLD_S

    obstacles = make_field(config, seed)
    sim_config = SimConfig()
    traj0 = straight_line(config)
    planner = Planner(traj0, obstacles, config)
    sim = Simulator(1, sim_config)
    start = traj0.evaluate(0.0)
    sim.reset(start)
    controller.reset(1, sim_config, [traj0])
    dt = sim_config.control_dt_s
    n_max = math.ceil((traj0.t_end_s * config.max_slowdown + HOLD_S) / dt)
    obs = sim.observe()
    states = [obs[0].copy()]
    refs = [start[0]]
    for k in range(n_max):
        t = k * dt
        if t >= planner.trajectory.t_end_s + HOLD_S - 1e-9:
            break
        planner.update(t, obs[0, POS_XY], obs[0, VEL_XY])
        tr = planner.trajectory
        ref = Reference.from_samples(t, tr.evaluate_all(t), np.zeros(1))
        obs = sim.step(controller(obs, ref))
        states.append(sim.state[0].copy())
        refs.append(tr.evaluate(t + dt)[0])
        if sim.status[0] != ExitStatus.FLYING:
            break
    return np.array(states), np.array(refs), planner


def test_a_trial_on_the_closed_loop_flies_as_the_loop_written_by_hand():
    cfg = AvoidConfig()
    states, refs, planner = _trial_by_hand(make_controller("lqi"), cfg, seed=2)
    rep = run_trial(make_controller("lqi"), cfg, seed=2, record=True)
    rec = rep["recording"]
    assert np.array_equal(rec["state"], states)
    assert np.array_equal(rec["ref_m"], refs)
    assert np.array_equal(rec["final"].control_points_m, planner.trajectory.control_points_m)
    assert np.array_equal(rec["final"].knots_s, planner.trajectory.knots_s)
    assert rep["replans"] == planner.replans and rep["n_seen"] == len(planner.known)
    assert rep["duration_s"] == (len(states) - 1) * SimConfig().control_dt_s


# ------------------------------------------------------------------ obstacle files
def test_an_obstacle_file_round_trips_a_field_exactly(tmp_path):
    from agiletrack.experiments.avoid import load_obstacles, save_obstacles
    f = make_field(AvoidConfig(), 4)
    save_obstacles(tmp_path / "f.json", f)
    m = load_obstacles(tmp_path / "f.json")
    assert np.array_equal(m.field.centers_m, f.centers_m) and m.field.radius_m == f.radius_m
    assert m.field.radii_m is None and m.start_m == (0.0, 0.0) and m.goal_m == (3.5, 3.5)


@pytest.mark.parametrize("doc, expect", [
    ([], "document: expected a JSON object"),
    ({"format": "x", "version": 1, "obstacles": []}, "format: expected 'agiletrack-obstacles'"),
    ({"format": "agiletrack-obstacles", "version": 2, "obstacles": []}, "version: this"),
    ({"format": "agiletrack-obstacles", "version": 1}, "obstacles: expected a list"),
    ({"format": "agiletrack-obstacles", "version": 1, "obstacles": [], "size": 1},
     "size: unknown field"),
    ({"format": "agiletrack-obstacles", "version": 1,
      "obstacles": [{"center_m": [1, 2], "radius_m": -1}]}, "obstacles[0].radius_m: expected"),
    ({"format": "agiletrack-obstacles", "version": 1,
      "obstacles": [{"center_m": [1, "a"], "radius_m": 0.1}]}, "obstacles[0].center_m"),
    ({"format": "agiletrack-obstacles", "version": 1,
      "obstacles": [{"center": [1, 1], "radius_m": 0.1}]}, "obstacles[0]: expected"),
    ({"format": "agiletrack-obstacles", "version": 1, "obstacles": [], "goal_m": [1, None]},
     "goal_m: expected [x, y]"),
])
def test_a_bad_obstacle_file_is_one_line_naming_the_field(doc, expect, tmp_path):
    import json

    from agiletrack.experiments.avoid import ObstacleFileError, load_obstacles
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ObstacleFileError) as e:
        load_obstacles(p)
    assert str(e.value).startswith(f"{p}: ") and expect in str(e.value)
    assert "\n" not in str(e.value)


def test_per_obstacle_radii_equal_to_the_default_fly_the_same_bits():
    """A field given radius by radius (a file's) takes the per-obstacle path of the
    planner and the collision check; radii all equal to the default give the default
    path's bits."""
    from agiletrack.experiments.avoid import ObstacleField
    cfg = AvoidConfig()
    f = make_field(cfg, 2)
    each = ObstacleField(f.centers_m, f.radius_m, np.full(len(f.centers_m), f.radius_m))
    assert each.excess_m(cfg.obstacle_radius_m) is not None  # the other path
    a = run_trial(make_controller("lqi"), cfg, 2, obstacles=f, record=True)
    b = run_trial(make_controller("lqi"), cfg, 2, obstacles=each, record=True)
    assert np.array_equal(a["recording"]["state"], b["recording"]["state"])
    assert a["min_clearance_m"] == b["min_clearance_m"] and a["replans"] == b["replans"]


def test_a_larger_obstacle_is_cleared_by_its_own_radius():
    """One obstacle on the straight line, 0.15 m radius (three times the default): the
    planner keeps the vehicle off its surface, not off a default-sized disk."""
    from agiletrack.experiments.avoid import ObstacleField
    cfg = AvoidConfig()
    big = ObstacleField(np.array([[1.75, 1.75]]), 0.15, np.array([0.15]))
    r = run_trial(make_controller("lqi"), cfg, 0, obstacles=big, record=True)
    x = r["recording"]["state"][:, 0:2]
    surface = np.linalg.norm(x - big.centers_m[0], axis=1) - 0.15
    assert r["success"] and not r["collided"]
    assert r["min_clearance_m"] == pytest.approx(surface.min() - cfg.vehicle_radius_m)
    assert surface.min() > cfg.vehicle_radius_m
