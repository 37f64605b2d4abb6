"""Trajectory files (agiletrack.reference.files): waypoint interpolation, the
uav_trajectories polynomial CSV both ways, conversions, the flight-box check and time
scaling to a margin."""

import json

import numpy as np
import pytest

from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.reference.feasibility import (
    Constraint,
    check_feasibility,
    max_margin,
    scale_to_margin,
    tightest_limit,
)
from agiletrack.reference.files import (
    POLY_ORIGIN_M,
    read_trajectory,
    save_trajectory,
    trajectory_text,
)
from agiletrack.reference.spline import TrajectoryError, evaluate_pieces, to_pieces
from agiletrack.reference.trajectory import load_trajectory, shape_trajectory, thesis_trajectory

# 8 waypoints, t = 0..7 s: the example the issue measured (a 6-point fit missed them by 9.6 cm)
WAYPOINTS = np.array([[1.0, 1.0, 1.0], [1.5, 1.2, 1.1], [2.0, 1.8, 1.2], [2.4, 2.5, 1.2],
                      [2.2, 3.0, 1.1], [1.6, 3.1, 1.0], [1.1, 2.6, 1.0], [1.0, 2.0, 1.0]])


def _write_waypoints(path, extra_cols=(), extra=None):
    header = ["t", "x", "y", "z", *extra_cols]
    lines = [",".join(header)]
    for k, p in enumerate(WAYPOINTS):
        cells = [str(float(k)), *(repr(float(v)) for v in p)]
        if extra is not None:
            cells += ["" if np.isnan(v) else repr(float(v)) for v in extra[k]]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")


def test_waypoints_are_interpolated_through_every_one_at_rest_at_both_ends(tmp_path):
    path = tmp_path / "w.csv"
    _write_waypoints(path)
    traj, info = read_trajectory(path)
    t = np.arange(8.0)
    assert np.abs(traj.evaluate(t) - WAYPOINTS).max() < 1e-9  # the issue asks 1 mm
    assert info["max_deviation_m"] < 1e-9 and info["rows"] == 8
    for end in (0.0, 7.0):
        assert np.abs(traj.evaluate(end, 1)).max() < 1e-9
        assert np.abs(traj.evaluate(end, 2)).max() < 1e-9
    # between the waypoints the curve moves (it is not a polyline of rests)
    assert np.linalg.norm(traj.evaluate(3.0, 1)) > 0.1
    # the least-squares fit is still there, and says how far it misses
    fit, finfo = read_trajectory(path, fit="lsq")
    miss = np.linalg.norm(fit.evaluate(t) - WAYPOINTS, axis=1)
    assert finfo["max_deviation_m"] == pytest.approx(miss.max())
    assert finfo["worst_row"] == int(np.argmax(miss)) + 2 and finfo["max_deviation_m"] > 0.01


def test_given_velocities_and_accelerations_are_honoured(tmp_path):
    vel = np.full((8, 3), np.nan)
    vel[3] = [0.4, np.nan, 0.0]  # y free at waypoint 3
    vel[7] = [0.3, -0.2, 0.0]  # not at rest at the end
    acc = np.full((8, 3), np.nan)
    acc[5] = [0.0, 0.5, 0.0]
    path = tmp_path / "wv.csv"
    _write_waypoints(path, ("vx", "vy", "vz", "ax", "ay", "az"), np.hstack((vel, acc)))
    traj = load_trajectory(path)
    assert np.abs(traj.evaluate(np.arange(8.0)) - WAYPOINTS).max() < 1e-9
    v3 = traj.evaluate(3.0, 1)[0]
    assert v3[0] == pytest.approx(0.4, abs=1e-9) and v3[2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(traj.evaluate(7.0, 1)[0], [0.3, -0.2, 0.0], atol=1e-9)
    np.testing.assert_allclose(traj.evaluate(5.0, 2)[0], [0.0, 0.5, 0.0], atol=1e-8)
    np.testing.assert_allclose(traj.evaluate(0.0, 1)[0], 0.0, atol=1e-9)  # start: at rest
    # a given end velocity leaves that end's acceleration free
    assert np.linalg.norm(traj.evaluate(7.0, 2)) > 1e-3
    with pytest.raises(TrajectoryError, match="least-squares fit takes positions only"):
        read_trajectory(path, fit="lsq")


# A file as uav_trajectories writes them (np.savetxt "%.6f", "# " header) and as they are
# published (a trailing comma, "Duration", spaces after commas): both must read the same.
def _poly_rows(traj):
    dur, coeffs = to_pieces(traj)
    rows = []
    for d, piece in zip(dur, coeffs, strict=True):
        c = piece.copy()
        c[:, 0] -= POLY_ORIGIN_M
        cells = [d]
        for axis in range(3):
            cells += [*c[axis], 0.0, 0.0]
        cells += [0.0] * 8
        rows.append(cells)
    return rows


HEADER = ",".join(["duration"] + [f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(8)])


def test_a_polynomial_file_as_published_reads_within_its_rounding(tmp_path):
    truth = thesis_trajectory(5)
    rows = _poly_rows(truth)
    styles = {
        "savetxt.csv": "# " + HEADER + "\n" + "\n".join(",".join(f"{v:.6f}" for v in r)
                                                       for r in rows) + "\n",
        "published.csv": HEADER.replace("duration", "Duration") + ",\n" + "\n".join(
            ", ".join(f"{v:.6f}" for v in r) + "," for r in rows) + "\n",
    }
    grid = np.linspace(truth.t_start_s, truth.t_end_s, 3001)
    for name, text in styles.items():
        path = tmp_path / name
        path.write_text(text)
        traj, info = read_trajectory(path)
        assert info["format"] == "poly" and info["rows"] == len(rows)
        assert traj.duration_s == pytest.approx(truth.duration_s, abs=1e-5)
        # the rounding to 1e-6 of the coefficients moves the curve by micrometres
        assert np.abs(traj.evaluate(grid - truth.t_start_s) - truth.evaluate(grid)).max() < 1e-4
        assert info["max_deviation_m"] < 1e-4


def test_polynomials_round_trip_exactly_and_take_the_offset(tmp_path):
    truth = shape_trajectory("figure8")
    path = tmp_path / "f8.csv"
    save_trajectory(truth, path)  # .csv: polynomial pieces, relative to the take-off point
    first = [float(v) for v in path.read_text().splitlines()[1].split(",")]
    np.testing.assert_allclose([first[1], first[9], first[17]],
                               truth.evaluate(truth.t_start_s)[0] - POLY_ORIGIN_M, atol=1e-12)
    back = load_trajectory(path)
    grid = np.linspace(0.0, truth.duration_s, 2001)
    assert np.abs(back.evaluate(grid) - truth.evaluate(grid + truth.t_start_s)).max() < 1e-9
    moved = load_trajectory(path, offset_m=[0.5, -0.5, 0.25])
    np.testing.assert_allclose(moved.evaluate(grid) - back.evaluate(grid),
                               np.tile([0.5, -0.5, 0.25], (grid.size, 1)), atol=1e-12)
    # pieces of a degree-5 spline are exact quintics
    dur, coeffs = to_pieces(truth)
    breaks = np.concatenate(([truth.t_start_s], truth.t_start_s + np.cumsum(dur)))
    assert np.abs(evaluate_pieces(breaks, coeffs, grid + truth.t_start_s)
                  - truth.evaluate(grid + truth.t_start_s)).max() < 1e-12
    # waypoints written every 0.1 s with velocity and acceleration come back to micrometres
    wpath = tmp_path / "f8-waypoints.csv"
    save_trajectory(truth, wpath, "waypoints")
    again = load_trajectory(wpath)
    assert np.abs(again.evaluate(grid + truth.t_start_s)
                  - truth.evaluate(grid + truth.t_start_s)).max() < 1e-4
    # the JSON document is the same bits
    jpath = tmp_path / "f8.json"
    save_trajectory(truth, jpath)
    assert json.loads(jpath.read_text()) == truth.to_dict()
    assert trajectory_text(truth, "bspline") == jpath.read_text()


@pytest.mark.parametrize(("text", "where", "what"), [
    ("duration,x^0,x^1,y^0,y^1,z^0,z^1,yaw^0\n1,0,0,0,0,0,0,0\n", "header", "expected"),
    ("duration,x^0,y^0,z^0,yaw^0\n1,0,0,0,0,0\n", "row 2", "has 6 values"),
    ("duration,x^0,y^0,z^0,yaw^0\n0,0,0,0,0\n", "row 2", "duration must be > 0"),
    ("duration,x^0,y^0,z^0,yaw^0\n1,0,0,0,0\n-2,0,0,0,0\n", "row 3", "duration must be > 0"),
    ("duration,x^0,x^1,y^0,y^1,z^0,z^1,yaw^0,yaw^1\n1,0,1,0,0,0,0,0,0\n1,0.5,1,0,0,0,0,0,0\n",
     "row 3", "position jumps by 0.5"),
    ("duration,x^0,x^1,y^0,y^1,z^0,z^1,yaw^0,yaw^1\n1,0,1,0,0,0,0,0,0\n1,1,3,0,0,0,0,0,0\n",
     "row 3", "velocity jumps by 2"),
    # a yaw that jumps between pieces (a yaw that turns smoothly is a yaw spline: test_yaw.py)
    ("duration,x^0,x^1,y^0,y^1,z^0,z^1,yaw^0,yaw^1\n1,0,0,0,0,0,0,0,0.5\n1,0,0,0,0,0,0,0.9,0\n",
     "row 3", "yaw jumps by 0.4"),
    ("duration,x^0,y^0,z^0,yaw^0\n1,0,abc,0,0\n", "row 2", "y^0: not a number"),
    ("duration,x^0,y^0,z^0,yaw^0\n", "row 2", "no polynomial piece"),
])
def test_bad_polynomial_files_name_the_row(tmp_path, text, where, what):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(path)
    assert ei.value.field == where and what in ei.value.problem, str(ei.value)
    assert "\n" not in str(ei.value)


def test_the_flight_box_and_the_ground_are_checked():
    circle = shape_trajectory("circle")
    assert check_feasibility(circle, box_m=THESIS_BOX_M).feasible
    low = load_trajectory_moved(circle, [0.0, 0.0, -(circle.evaluate(circle.t_start_s)[0, 2]
                                                    + 0.2)])
    rep = check_feasibility(low, box_m=THESIS_BOX_M)
    v = rep.first_violation
    assert not rep.feasible and v.constraint is Constraint.FLIGHT_BOX and v.axis == "z"
    assert v.value == pytest.approx(-0.2) and v.limit == 0.0
    assert "below the ground" in str(v) and v.time_s == circle.t_start_s
    assert check_feasibility(low).feasible  # without a box: the dynamics only
    out = load_trajectory_moved(circle, [3.0, 0.0, 0.0])
    v = check_feasibility(out, box_m=THESIS_BOX_M).first_violation
    assert v.axis == "x" and v.limit == 4.0 and "leaves the flight box" in str(v)
    assert v.margin < 0 and v.to_dict()["axis"] == "x"
    with pytest.raises(ValueError, match="below the ground"):  # a box under the floor
        check_feasibility(circle, box_m=[[0.0, 0.0, -1.0], [4.0, 4.0, 2.0]])
    with pytest.raises(ValueError, match="each max above its min"):
        check_feasibility(circle, box_m=[[0.0, 0.0, 0.0], [4.0, 0.0, 2.0]])


def load_trajectory_moved(traj, offset):
    from agiletrack.reference.spline import Trajectory
    return Trajectory(traj.knots_s, traj.control_points_m + np.asarray(offset), source="moved")


def test_scaling_to_a_margin_reaches_it_from_either_side():
    fast = thesis_trajectory(4)
    for margin in (0.0, 0.1):
        scaled, factor = scale_to_margin(fast, margin)
        which, use = tightest_limit(check_feasibility(scaled))
        assert use == pytest.approx(1.0 - margin, abs=2e-3), (margin, which, use)
        assert check_feasibility(scaled, margin=margin).feasible
        assert scaled.duration_s == pytest.approx(factor * fast.duration_s)
    slow = fast.time_scaled(3.0)  # room to spare: sped up to the margin
    scaled, factor = scale_to_margin(slow, 0.1)
    assert factor < 1.0
    assert tightest_limit(check_feasibility(scaled))[1] == pytest.approx(0.9, abs=2e-3)
    with pytest.raises(ValueError, match="less than hovering takes"):
        scale_to_margin(fast, max_margin() + 0.01)
