"""Yaw splines (agiletrack.reference.spline.Trajectory): evaluation, the file formats
that carry a yaw, and the bad input that names its row or field."""

import math

import numpy as np
import pytest
from scipy.interpolate import BSpline

from agiletrack.reference.files import load_trajectory, save_trajectory
from agiletrack.reference.spline import Trajectory, TrajectoryError, interpolate_waypoints
from agiletrack.reference.suites import thesis_trajectory


def _turning(seed=0, turn_rad=2.0):
    tr = thesis_trajectory(seed)
    n = tr.n_control_points
    return Trajectory(tr.knots_s, tr.control_points_m,
                      yaw_control_points_rad=np.linspace(0.3, 0.3 + turn_rad, n))


def _loaded(path):
    got = load_trajectory(path)
    return got[0] if isinstance(got, tuple) else got


def test_a_yaw_spline_evaluates_as_a_b_spline_and_holds_outside_its_span():
    y = _turning()
    spl = BSpline(y.knots_s, y.yaw_control_points_rad, 5)
    t = np.linspace(y.t_start_s, y.t_end_s, 301)
    assert y.turns and y.yaw_rad == 0.3  # the yaw at the start
    assert np.array_equal(y.yaw(t), spl(t))
    for order in (1, 2):
        assert np.allclose(y.yaw(t, order), spl.derivative(order)(t), rtol=0, atol=1e-12)
    # numerically: the rate is the yaw's derivative
    h = 1e-6
    mid = t[1:-1]
    assert np.allclose((y.yaw(mid + h) - y.yaw(mid - h)) / (2 * h), y.yaw(mid, 1), atol=1e-6)
    outside = np.array([y.t_start_s - 1.0, y.t_end_s + 1.0])
    assert np.array_equal(y.yaw(outside), [0.3, 2.3]) and not y.yaw(outside, 1).any()
    # time scaling stretches the yaw with the path
    s = y.time_scaled(2.0)
    assert np.allclose(s.yaw(s.t_start_s + 2 * (t - t[0]), 1), y.yaw(t, 1) / 2, atol=1e-12)


def test_equal_yaw_control_points_are_a_constant_yaw_trajectory():
    tr = thesis_trajectory(1)
    c = Trajectory(tr.knots_s, tr.control_points_m,
                   yaw_control_points_rad=np.full(tr.n_control_points, -0.7))
    assert not c.turns and c.yaw_rad == -0.7 and c.yaw_control_points_rad is None
    assert c.to_dict()["yaw"] == -0.7  # written as the constant it is
    t = np.linspace(tr.t_start_s, tr.t_end_s, 11)
    assert np.array_equal(c.yaw(t), np.full(11, -0.7)) and not c.yaw(t, 1).any()


def test_bad_yaw_splines_name_the_yaw_field():
    tr = thesis_trajectory(0)
    n = tr.n_control_points
    for bad in (np.zeros(n - 1), np.full(n, np.nan), np.zeros((n, 2))):
        with pytest.raises(TrajectoryError, match="yaw: a yaw spline needs"):
            Trajectory(tr.knots_s, tr.control_points_m, yaw_control_points_rad=bad)
    d = tr.to_dict()
    d["yaw"] = [0.0, "north"] + [0.0] * (n - 2)
    with pytest.raises(TrajectoryError, match="yaw: a yaw spline must be a list of numbers"):
        Trajectory.from_dict(d)
    d["yaw"] = "north"
    with pytest.raises(TrajectoryError, match="yaw: must be a number or a list"):
        Trajectory.from_dict(d)


@pytest.mark.parametrize(("name", "fmt", "tol_rad", "tol_rate"), [
    ("y.json", None, 0.0, 0.0), ("y.csv", "poly", 1e-12, 1e-11),
    ("y.csv", "waypoints", 1e-5, 1e-3)])
def test_every_format_carries_a_yaw_spline(tmp_path, name, fmt, tol_rad, tol_rate):
    y = _turning(3)
    save_trajectory(y, tmp_path / name, fmt)
    z = _loaded(tmp_path / name)
    t = np.linspace(y.t_start_s, y.t_end_s, 400)
    assert z.turns
    assert np.abs(z.yaw(t) - y.yaw(t)).max() <= tol_rad
    assert np.abs(z.yaw(t, 1) - y.yaw(t, 1)).max() <= tol_rate
    assert np.abs(z.evaluate(t) - y.evaluate(t)).max() < 1e-5


def test_a_waypoint_yaw_is_met_at_every_waypoint_the_short_way_at_rest_at_the_ends(tmp_path):
    p = tmp_path / "w.csv"
    p.write_text("t,x,y,z,yaw\n0,1,1,1,0\n2,2,1,1,1.0\n4,2,2,1,3.0\n6,1,2,1,-3.0\n")
    z = _loaded(p)
    # -3.0 after 3.0 is a turn of 2 pi - 6 the short way (through pi), not 6 rad back
    assert np.allclose(z.yaw([0, 2, 4, 6]), [0.0, 1.0, 3.0, 2 * math.pi - 3.0], atol=1e-9)
    assert np.allclose(z.yaw([0, 6], 1), 0.0, atol=1e-9)
    assert np.allclose(z.yaw([0, 6], 2), 0.0, atol=1e-7)
    # a given yaw rate is honoured
    p.write_text("t,x,y,z,yaw,yawrate\n0,1,1,1,0,\n2,2,1,1,1.0,0.8\n4,2,2,1,2.0,\n")
    z = _loaded(p)
    assert abs(z.yaw(2.0, 1)[0] - 0.8) < 1e-9 and abs(z.yaw(4.0, 1)[0]) < 1e-9
    # one yaw throughout: the constant-yaw trajectory (pi and -pi are one heading)
    p.write_text("t,x,y,z,yaw\n0,1,1,1,0.5\n2,2,1,1,0.5\n4,2,2,1,0.5\n")
    z = _loaded(p)
    assert not z.turns and z.yaw_rad == 0.5
    p.write_text(f"t,x,y,z,yaw\n0,1,1,1,{math.pi!r}\n2,2,1,1,{-math.pi!r}\n")
    z = _loaded(p)
    assert not z.turns and z.yaw_rad == math.pi


@pytest.mark.parametrize(("text", "match"), [
    ("t,x,y,z,yaw\n0,1,1,1,0\n2,2,1,1,\n", "yaw: row 3: blank"),
    ("t,x,y,z,yaw\n0,1,1,1,0\n2,2,1,1,45\n", "yaw: row 3: 45 is more than 2 pi"),
    ("t,x,y,z,yawrate\n0,1,1,1,0\n2,2,1,1,0\n", "yawrate: needs a yaw column"),
])
def test_bad_waypoint_yaws_name_the_field_and_row(tmp_path, text, match):
    p = tmp_path / "w.csv"
    p.write_text(text)
    with pytest.raises(TrajectoryError, match=match):
        load_trajectory(p)


def test_a_constant_yaw_other_than_zero_survives_the_waypoint_format(tmp_path):
    tr = thesis_trajectory(6)
    c = Trajectory(tr.knots_s, tr.control_points_m, yaw_rad=1.0)
    save_trajectory(c, tmp_path / "c.csv", "waypoints")
    assert (tmp_path / "c.csv").read_text().splitlines()[0].endswith(",az,yaw")
    z = _loaded(tmp_path / "c.csv")
    assert not z.turns and z.yaw_rad == 1.0
    save_trajectory(thesis_trajectory(6), tmp_path / "z.csv", "waypoints")  # yaw 0: no column
    assert (tmp_path / "z.csv").read_text().splitlines()[0].endswith(",az")


def test_a_least_squares_fit_refuses_a_yaw(tmp_path):
    p = tmp_path / "w.csv"
    p.write_text("t,x,y,z,yaw\n" + "".join(f"{k},{1 + 0.1 * k},1,1,{0.1 * k}\n"
                                            for k in range(20)))
    with pytest.raises(TrajectoryError, match="yaw: a least-squares fit takes positions only"):
        load_trajectory(p, fit="lsq")


def test_a_polynomial_yaw_that_jumps_between_pieces_is_refused_naming_the_row(tmp_path):
    one = ",".join(["1"] + ["0"] * 7)

    def row(yaw0, yaw1):
        return f"1.0,{one},{one},{one},{yaw0},{yaw1},0,0,0,0,0,0"
    header = "duration," + ",".join(f"{a}^{k}" for a in ["x", "y", "z", "yaw"] for k in range(8))
    p = tmp_path / "p.csv"
    p.write_text(header + "\n" + row(0.0, 0.5) + "\n" + row(0.9, 0.0) + "\n")
    with pytest.raises(TrajectoryError, match=r"row 3: does not join the piece before: yaw "
                                              r"jumps by 0\.4"):
        load_trajectory(p)
    # a yaw that joins in value but not in rate (0.5 rad/s, then 0)
    p.write_text(header + "\n" + row(0.0, 0.5) + "\n" + row(0.5, 0.0) + "\n")
    with pytest.raises(TrajectoryError, match=r"row 3: does not join the piece before: yaw "
                                              r"rate jumps by 0\.5"):
        load_trajectory(p)
    # a yaw that joins (0.5 and 0.5 rad/s at the end of the first piece) turns
    p.write_text(header + "\n" + row(0.0, 0.5) + "\n" + row(0.5, 0.5) + "\n")
    z = _loaded(p)
    assert z.turns and np.allclose(z.yaw([z.t_start_s, z.t_end_s]), [0.0, 1.0], atol=1e-6)
    # a file that wraps its yaw by a whole turn between pieces continues it
    p.write_text(header + "\n" + row(0.0, 0.5) + "\n" + row(0.5 - 2 * math.pi, 0.5) + "\n")
    w = _loaded(p)
    assert w.turns and np.allclose(w.yaw(np.linspace(0, 2, 50)), z.yaw(np.linspace(0, 2, 50)),
                                   atol=1e-6)


def test_interpolation_takes_yaw_arrays_of_the_waypoints_shape():
    t = np.array([0.0, 1.0, 2.0])
    pos = np.array([[1.0, 1, 1], [1.5, 1, 1], [2, 1, 1]])
    with pytest.raises(TrajectoryError, match="yaw: must be finite, shape"):
        interpolate_waypoints(t, pos, yaw_rad=[0.0, 1.0])


def test_a_yaw_spline_that_turns_too_fast_is_infeasible_and_scaling_slows_it():
    from agiletrack.reference.feasibility import (
        MAX_YAW_RATE_RAD_S,
        Constraint,
        check_feasibility,
        scale_to_margin,
    )
    fast = _turning(2, turn_rad=math.radians(2000.0))  # degrees taken for radians, say
    rep = check_feasibility(fast)
    assert not rep.feasible and rep.first_violation.constraint is Constraint.YAW_RATE
    assert rep.peak_yaw_rate_rad_s > MAX_YAW_RATE_RAD_S
    slow, _ = scale_to_margin(fast, 0.1)
    rep = check_feasibility(slow)
    assert rep.feasible and rep.peak_yaw_rate_rad_s <= 0.9 * MAX_YAW_RATE_RAD_S + 1e-9
    flat = check_feasibility(thesis_trajectory(2))
    assert flat.peak_yaw_rate_rad_s == 0.0 and "peak_yaw_rate_rad_s" in flat.to_dict()
