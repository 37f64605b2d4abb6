"""Tests of agiletrack.reference.trajectory: B-spline evaluation, file I/O, feasibility,
time scaling and the thesis distribution."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agiletrack.core.params import CRAZYFLIE
from agiletrack.reference.trajectory import (
    DEGREE,
    FORMAT_TAG,
    THESIS_ALTITUDE_M,
    THESIS_WAYPOINT_SPAN_M,
    Constraint,
    FeasibilityReport,
    Trajectory,
    TrajectoryError,
    Violation,
    check_feasibility,
    load_trajectory,
    scale_to_feasible,
    thesis_suite,
    thesis_trajectory,
)


# ------------------------------------------------------------------ helpers
def random_trajectory(seed: int, n_cp: int = 9, uniform: bool = False) -> Trajectory:
    rng = np.random.Generator(np.random.PCG64(seed))
    t0 = rng.uniform(-2.0, 2.0)
    duration = rng.uniform(1.0, 6.0)
    n_int = n_cp - DEGREE - 1
    if uniform:
        interior = t0 + duration * np.arange(1, n_int + 1) / (n_int + 1)
    else:
        interior = np.sort(t0 + duration * rng.uniform(0.05, 0.95, n_int))
    knots = np.r_[[t0] * (DEGREE + 1), interior, [t0 + duration] * (DEGREE + 1)]
    cp = rng.uniform(-2.0, 2.0, size=(n_cp, 3))
    return Trajectory(knots, cp)


def rest_to_rest(p0, p1, duration_s: float) -> Trajectory:
    """Straight line p0 -> p1 starting and ending at rest (ends repeated 3x)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    s = np.r_[0, 0, 0, 0.25, 0.5, 0.75, 1, 1, 1][:, None]
    cp = p0 + s * (p1 - p0)
    n = cp.shape[0]
    interior = duration_s * np.arange(1, n - DEGREE) / (n - DEGREE)
    knots = np.r_[[0.0] * 6, interior, [duration_s] * 6]
    return Trajectory(knots, cp)


def valid_doc() -> dict:
    return thesis_trajectory(3).to_dict()


def assert_error(exc: TrajectoryError, field: str, source: str | None = None) -> None:
    text = str(exc)
    assert "\n" not in text
    assert exc.field == field, text
    assert text == f"{exc.source}: {exc.field}: {exc.problem}"
    assert f": {field}: " in text
    if source is not None:
        assert exc.source == source


# ------------------------------------------------------------ B-spline math
@pytest.mark.parametrize("seed", range(5))
def test_partition_of_unity_and_basis_matches_evaluate(seed):
    traj = random_trajectory(seed, n_cp=6 + seed, uniform=seed % 2 == 0)
    t = np.linspace(traj.t_start_s, traj.t_end_s, 401)
    b = traj.basis_matrix(t)
    assert b.shape == (t.size, traj.n_control_points)
    assert np.all(b >= -1e-15)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(b @ traj.control_points_m, traj.evaluate(t), atol=1e-12)
    for k in range(1, 5):
        np.testing.assert_allclose(traj.basis_matrix(t, k).sum(axis=1), 0.0,
                                   atol=1e-8 * np.abs(traj.basis_matrix(t, k)).max())


@settings(max_examples=25, deadline=None, database=None)
@given(seed=st.integers(0, 2**32 - 1), n_cp=st.integers(6, 14))
def test_derivatives_match_central_differences(seed, n_cp):
    traj = random_trajectory(seed, n_cp=n_cp)
    h = 1e-5 * traj.duration_s
    rng = np.random.Generator(np.random.PCG64(seed))
    t = rng.uniform(traj.t_start_s + 2 * h, traj.t_end_s - 2 * h, 50)
    for k in range(1, 5):
        fd = (traj.evaluate(t + h, k - 1) - traj.evaluate(t - h, k - 1)) / (2 * h)
        exact = traj.evaluate(t, k)
        scale = np.abs(traj.evaluate(np.linspace(traj.t_start_s, traj.t_end_s, 200), k)).max()
        np.testing.assert_allclose(fd, exact, atol=1e-4 * scale + 1e-9)


def test_clamped_ends_equal_end_control_points():
    for seed in range(5):
        traj = random_trajectory(seed)
        cp = traj.control_points_m
        np.testing.assert_allclose(traj.evaluate(traj.t_start_s)[0], cp[0], atol=1e-12)
        np.testing.assert_allclose(traj.evaluate(traj.t_end_s)[0], cp[-1], atol=1e-12)
        # clamped-end tangent: P'(t0) = p (P1 - P0) / (u_{p+1} - u_1)
        u = traj.knots_s
        v0 = DEGREE * (cp[1] - cp[0]) / (u[DEGREE + 1] - u[1])
        np.testing.assert_allclose(traj.evaluate(traj.t_start_s, 1)[0], v0, rtol=1e-10)


def test_evaluate_shapes_clamping_and_reference():
    traj = random_trajectory(7)
    assert traj.evaluate(0.3).shape == (1, 3)
    assert traj.evaluate(np.array([0.1, 0.2, 0.3]), 2).shape == (3, 3)
    np.testing.assert_array_equal(traj.evaluate(traj.t_start_s - 5.0),
                                  traj.evaluate(traj.t_start_s))
    np.testing.assert_array_equal(traj.evaluate(traj.t_end_s + 5.0),
                                  traj.evaluate(traj.t_end_s))
    # outside the span the reference holds still: every derivative is zero,
    # although jerk and snap of a clamped spline are not zero at its ends
    assert np.any(traj.evaluate(traj.t_end_s, 3) != 0.0)
    for order in range(1, 5):
        assert np.all(traj.evaluate(traj.t_end_s + 1e-9, order) == 0.0)
        assert np.all(traj.evaluate(traj.t_start_s - 1.0, order) == 0.0)
        assert np.all(traj.evaluate_all(traj.t_end_s + 2.0)[:, order] == 0.0)
    t = np.linspace(traj.t_start_s, traj.t_end_s, 17)
    ref = traj.reference(t)
    allv = traj.evaluate_all(t)
    assert allv.shape == (17, 5, 3)
    for k, key in enumerate(("pos_m", "vel_m_s", "acc_m_s2", "jerk_m_s3", "snap_m_s4")):
        assert ref[key].shape == (17, 3)
        np.testing.assert_array_equal(ref[key], traj.evaluate(t, k))
        np.testing.assert_array_equal(allv[:, k], ref[key])
    for bad in (5, -1, 1.0):
        with pytest.raises(ValueError, match=r"order must be an integer in 0\.\.4"):
            traj.evaluate(t, bad)
    with pytest.raises(ValueError, match="t_s contains NaN"):
        traj.evaluate(np.nan)
    assert traj.duration_s == pytest.approx(traj.t_end_s - traj.t_start_s)


def test_trajectory_is_immutable():
    traj = random_trajectory(1)
    with pytest.raises(ValueError, match="read-only"):
        traj.knots_s[0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        traj.control_points_m[0, 0] = 0.0


# ------------------------------------------------------------- time scaling
@pytest.mark.parametrize("factor", [0.5, 1.7, 3.0])
def test_time_scaling_keeps_shape_and_scales_derivatives(factor):
    traj = random_trajectory(11)
    scaled = traj.time_scaled(factor)
    assert scaled.t_start_s == traj.t_start_s
    assert scaled.duration_s == pytest.approx(factor * traj.duration_s, rel=1e-12)
    np.testing.assert_array_equal(scaled.control_points_m, traj.control_points_m)
    tau = np.linspace(0.0, traj.duration_s, 101)
    t_orig = traj.t_start_s + tau
    t_new = traj.t_start_s + factor * tau
    for k in range(5):
        np.testing.assert_allclose(scaled.evaluate(t_new, k),
                                   traj.evaluate(t_orig, k) / factor**k,
                                   rtol=1e-9, atol=1e-9 * np.abs(traj.evaluate(t_orig, k)).max())


@pytest.mark.parametrize("factor", [0.0, -1.0, math.nan, math.inf])
def test_time_scaling_rejects_bad_factor(factor):
    with pytest.raises(ValueError, match="time-scale factor: must be finite and > 0"):
        random_trajectory(0).time_scaled(factor)


# -------------------------------------------------------------- feasibility
def test_fast_horizontal_move_is_infeasible_in_acceleration():
    traj = rest_to_rest([0, 0, 1], [3, 0, 1], 0.8)
    rep = check_feasibility(traj)
    assert not rep.feasible
    v = rep.first_violation
    assert v.constraint is Constraint.HORIZONTAL_ACCEL
    assert traj.t_start_s <= v.time_s <= traj.t_end_s
    assert v.margin < 0 and v.value > v.limit
    assert v.margin == pytest.approx(v.limit - v.value)
    v_h = np.hypot(*traj.evaluate(v.time_s, 1)[0, :2])
    assert v.limit == pytest.approx(CRAZYFLIE.a_max_m_s2(v_h))
    assert rep.peak_accel_ratio > 1.0
    assert rep.peak_horizontal_accel_m_s2 > v.limit
    assert "horizontal_accel exceeds its limit at t=" in str(v)


def test_first_violation_is_the_earliest():
    # hover still for 2 s, then a fast move: the violation comes after the hover,
    # and every constraint holds at every earlier sample
    cp = np.r_[[[0, 0, 1]] * 6, [[1, 0, 1], [2, 0, 1], [3, 0, 1]], [[3, 0, 1]] * 3].astype(float)
    knots = np.r_[[0.0] * 6, [0.5, 1.0, 1.5, 2.0, 2.2, 2.4], [2.6] * 6]
    traj = Trajectory(knots, cp)
    rep = check_feasibility(traj, dt_s=1e-3)
    v = rep.first_violation
    assert v is not None and v.time_s > 1.5
    t_before = np.linspace(traj.t_start_s, v.time_s, 2000)[:-1]
    vel, acc = traj.evaluate(t_before, 1), traj.evaluate(t_before, 2)
    v_h = np.hypot(vel[:, 0], vel[:, 1])
    assert np.all(v_h <= CRAZYFLIE.max_forward_speed_m_s)
    assert np.all(np.hypot(acc[:, 0], acc[:, 1]) <= CRAZYFLIE.a_max_m_s2(v_h) + 1e-3)


def test_fast_climb_violates_thrust_and_climb_rate_but_descent_is_free():
    fast_up = rest_to_rest([0, 0, 0.5], [0, 0, 2.5], 0.6)
    assert check_feasibility(fast_up).first_violation.constraint is Constraint.THRUST
    assert check_feasibility(fast_up).peak_thrust_n > CRAZYFLIE.max_thrust_n
    # steady climb from t=0 (linear control points: non-zero start velocity)
    cp = np.linspace([0, 0, 0], [0, 0, 30], 8)
    knots = np.r_[[0.0] * 6, [10 / 3, 20 / 3], [10.0] * 6]
    up = Trajectory(knots, cp)
    rep_up = check_feasibility(up)
    assert rep_up.first_violation.constraint is Constraint.CLIMB_RATE
    assert rep_up.peak_climb_rate_m_s > CRAZYFLIE.max_climb_rate_m_s
    down = Trajectory(knots, cp[::-1])
    rep_down = check_feasibility(down)
    assert rep_down.feasible, rep_down.first_violation
    assert rep_down.peak_speed_m_s > CRAZYFLIE.max_climb_rate_m_s  # fast, but descending


def test_simultaneous_violations_report_constraint_order():
    # already at 10 m/s at t=0: speed and acceleration both fail at sample 0
    cp = np.c_[np.linspace(0, 50, 6), np.zeros(6), np.ones(6)]
    traj = Trajectory([0.0] * 6 + [5.0] * 6, cp)
    v = check_feasibility(traj).first_violation
    assert v.constraint is Constraint.HORIZONTAL_SPEED
    assert v.time_s == 0.0
    assert v.limit == pytest.approx(CRAZYFLIE.max_forward_speed_m_s)


def test_scale_to_feasible_is_minimal():
    traj = rest_to_rest([0, 0, 1], [3, 2, 1.5], 0.8)
    assert not check_feasibility(traj).feasible
    scaled, factor = scale_to_feasible(traj)
    assert factor > 1.0
    assert check_feasibility(scaled).feasible
    assert scaled.duration_s == pytest.approx(factor * traj.duration_s)
    assert not check_feasibility(traj.time_scaled(factor * 0.99)).feasible
    # already feasible: untouched
    same, one = scale_to_feasible(scaled)
    assert one == 1.0 and same is scaled


def test_report_to_dict_is_json():
    rep = check_feasibility(rest_to_rest([0, 0, 1], [3, 0, 1], 0.8))
    d = rep.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["feasible"] is False
    assert back["first_violation"]["constraint"] == "horizontal_accel"
    assert set(back) == {"feasible", "first_violation", "peak_horizontal_speed_m_s",
                         "peak_climb_rate_m_s", "peak_horizontal_accel_m_s2",
                         "peak_accel_ratio", "peak_speed_m_s", "peak_accel_m_s2",
                         "peak_thrust_n", "peak_yaw_rate_rad_s"}
    assert isinstance(rep, FeasibilityReport)


def test_violation_str():
    v = Violation(Constraint.HORIZONTAL_ACCEL, 2.34, 7.9, 7.05, 7.05 - 7.9)
    assert str(v) == ("horizontal_accel exceeds its limit at t=2.340 s: "
                      "7.900 > 7.050 m/s^2 (margin -0.850)")


def test_check_feasibility_rejects_bad_dt():
    with pytest.raises(ValueError, match="dt_s must be finite and > 0"):
        check_feasibility(random_trajectory(0), dt_s=0.0)


# ------------------------------------------------------ thesis distribution
def test_thesis_trajectory_reproducible_and_seeds_differ():
    a, b = thesis_trajectory(42), thesis_trajectory(42)
    assert np.array_equal(a.knots_s, b.knots_s)
    assert np.array_equal(a.control_points_m, b.control_points_m)
    c = thesis_trajectory(43)
    assert not np.array_equal(a.control_points_m, c.control_points_m)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        thesis_trajectory(-1)


@pytest.mark.parametrize("seed", [0, 1, 2, 17, 499])
def test_thesis_trajectory_properties(seed):
    traj = thesis_trajectory(seed)
    rep = check_feasibility(traj)
    assert rep.feasible
    assert 0.5 - 1e-3 <= rep.peak_accel_ratio <= 0.95 + 1e-3
    t = np.linspace(traj.t_start_s, traj.t_end_s, 1001)
    pos = traj.evaluate(t)
    np.testing.assert_allclose(pos[:, 2], THESIS_ALTITUDE_M, atol=1e-12)
    assert np.all(pos[:, :2] >= -1e-12) and np.all(pos[:, :2] <= THESIS_WAYPOINT_SPAN_M + 1e-12)
    for k in (1, 2):  # at rest, no acceleration at both ends
        ends = traj.evaluate(np.array([traj.t_start_s, traj.t_end_s]), k)
        np.testing.assert_allclose(ends, 0.0, atol=1e-9)
    assert np.all(traj.evaluate(t, 1)[:, 2] == 0.0)
    assert traj.knots_s[0] == 0.0


def test_thesis_suite():
    suite = thesis_suite(5, first_seed=10)
    assert len(suite) == 5
    for i, traj in enumerate(suite):
        assert np.array_equal(traj.knots_s, thesis_trajectory(10 + i).knots_s)
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        thesis_suite(0)


def test_thesis_ratio_targets_spread():
    ratios = [check_feasibility(tr).peak_accel_ratio for tr in thesis_suite(30)]
    assert min(ratios) < 0.65 and max(ratios) > 0.8


# --------------------------------------------------------------- file I/O
def test_json_round_trip_bit_exact(tmp_path):
    traj = thesis_trajectory(5)
    path = tmp_path / "traj.json"
    traj.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["traj.json"]  # no temp file left
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT_TAG and doc["degree"] == 5
    back = load_trajectory(path)
    assert np.array_equal(back.knots_s, traj.knots_s)
    assert np.array_equal(back.control_points_m, traj.control_points_m)
    assert back.yaw_rad == traj.yaw_rad
    assert back.source == str(path)
    again = Trajectory.from_dict(traj.to_dict())
    assert np.array_equal(again.control_points_m, traj.control_points_m)


def test_save_overwrites_atomically(tmp_path):
    path = tmp_path / "t.json"
    thesis_trajectory(1).save(path)
    thesis_trajectory(2).save(str(path))
    assert np.array_equal(load_trajectory(path).knots_s, thesis_trajectory(2).knots_s)
    assert len(list(tmp_path.iterdir())) == 1


def test_csv_fit_within_a_millimetre(tmp_path):
    truth = thesis_trajectory(8)
    t = np.linspace(truth.t_start_s, truth.t_end_s, 400)
    ref = truth.reference(t)
    pos, vel, acc = ref["pos_m"], ref["vel_m_s"], ref["acc_m_s2"]
    lines = ["t,x,y,z,vx,vy,vz,ax,ay,az"]
    lines += [",".join(repr(float(v)) for v in (ti, *p, *v_, *a))
              for ti, p, v_, a in zip(t, pos, vel, acc, strict=True)]
    path = tmp_path / "samples.csv"
    path.write_text("\n".join(lines) + "\n")
    fit = load_trajectory(path)
    assert fit.degree == DEGREE
    assert fit.t_start_s == truth.t_start_s and fit.t_end_s == truth.t_end_s
    dense = np.linspace(truth.t_start_s, truth.t_end_s, 2000)
    assert np.abs(fit.evaluate(dense) - truth.evaluate(dense)).max() < 1e-3
    # uniform interior knots
    interior = fit.knots_s[DEGREE + 1: -(DEGREE + 1)]
    np.testing.assert_allclose(np.diff(np.r_[fit.t_start_s, interior, fit.t_end_s]),
                               fit.duration_s / (fit.n_control_points - DEGREE), rtol=1e-9)


def test_fit_samples_exact_for_a_spline_in_the_space():
    truth = random_trajectory(3, n_cp=10, uniform=True)
    t = np.linspace(truth.t_start_s, truth.t_end_s, 300)
    fit = Trajectory.fit_samples(t, truth.evaluate(t), n_control_points=10)
    np.testing.assert_allclose(fit.control_points_m, truth.control_points_m, atol=1e-8)
    with pytest.raises(TrajectoryError) as ei:
        Trajectory.fit_samples(t[::-1], truth.evaluate(t))
    assert_error(ei.value, "t")
    with pytest.raises(TrajectoryError) as ei:
        Trajectory.fit_samples(t, truth.evaluate(t), n_control_points=3)
    assert_error(ei.value, "n_control_points")


def test_csv_minimal_header_and_bad_csv(tmp_path):
    path = tmp_path / "a.csv"
    t = np.linspace(0, 2, 50)
    body = "\n".join(f"{ti},{np.sin(ti)},{np.cos(ti)},1.0" for ti in t)
    path.write_text("t,x,y,z\n" + body + "\n")
    assert load_trajectory(path).duration_s == pytest.approx(2.0)
    cases = {
        "t,x,y\n0,0,0\n": "header",
        "t,x,y,z,w\n0,0,0,0,0\n": "header",
        "t,x,y,z\n0,0,0,abc\n" + body: "z",
        "t,x,y,z,vx\n" + "\n".join(f"{ti},0,0,1,nan" for ti in t): "vx",
        "t,x,y,z\n" + "\n".join(f"{-ti},0,0,1" for ti in t): "t",
        "": "header",
    }
    for text, field in cases.items():
        path.write_text(text)
        with pytest.raises(TrajectoryError) as ei:
            load_trajectory(path)
        assert_error(ei.value, field, source=str(path))


def _bad_docs():
    base = valid_doc()
    n = len(base["control_points"])

    def mod(**kw):
        d = json.loads(json.dumps(base))
        d.update(kw)
        return d

    knots = base["knots"]
    yield "format", mod(format="agiletrack.bspline/2")
    yield "knots", mod(knots=knots[:-1])  # len(knots) != len(cp) + degree + 1
    yield "knots", mod(knots=[*knots[:7], knots[8], knots[7], *knots[9:]])  # decreasing
    yield "knots", mod(knots=[0.0] * 5 + [0.5 * knots[6]] + knots[6:])  # start repeated 5x
    yield "knots", mod(knots=[0.0] * 6 + knots[6:-1] + [knots[-1] + 1.0])  # end not clamped
    yield "knots", mod(knots=[0.0] * 16)  # zero duration
    yield "knots", mod(knots="0,1,2")
    yield "control_points", mod(control_points=[p[:2] for p in base["control_points"]])
    yield "control_points", mod(control_points=[[*p, 0.0]
                                                for p in base["control_points"]])
    yield "control_points", mod(control_points=base["control_points"][0])
    yield "control_points", mod(control_points=[[0, 0, "a"]] * n)
    yield "degree", mod(degree=3)
    yield "degree", mod(degree=5.0)
    yield "degree", mod(degree=True)
    yield "yaw", mod(yaw="north")
    for key in ("format", "degree", "knots", "control_points"):
        d = mod()
        del d[key]
        yield key, d


@pytest.mark.parametrize("field,doc", list(_bad_docs()))
def test_bad_documents_name_their_field(tmp_path, field, doc):
    with pytest.raises(TrajectoryError) as ei:
        Trajectory.from_dict(doc, source="x.json")
    assert_error(ei.value, field, source="x.json")
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(path)
    assert_error(ei.value, field, source=str(path))


@pytest.mark.parametrize("token,field", [
    ("NaN", "knots"), ("Infinity", "knots"), ("-Infinity", "knots"), ("1e999", "knots"),
    ("NaN", "control_points"), ("Infinity", "control_points"), ("NaN", "yaw"),
])
def test_nan_and_infinity_tokens_are_refused(tmp_path, token, field):
    doc = valid_doc()
    text = json.dumps(doc)
    if field == "knots":
        text = text.replace('"knots": [0.0', f'"knots": [{token}', 1)
    elif field == "control_points":
        first = json.dumps(doc["control_points"][4][0])
        text = text.replace(first, token, 1)
    else:
        text = text.replace('"yaw": 0.0', f'"yaw": {token}')
    assert token in text
    path = tmp_path / "t.json"
    path.write_text(text)
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(path)
    assert_error(ei.value, field, source=str(path))


def test_file_level_errors(tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(missing)
    assert_error(ei.value, "file", source=str(missing))
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "agiletrack.bspline/1",\n "knots": [0, 1,, 2]}')
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(bad)
    assert_error(ei.value, "json", source=str(bad))
    assert "line 2" in ei.value.problem
    top = tmp_path / "list.json"
    top.write_text("[1, 2, 3]")
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(top)
    assert_error(ei.value, "document")
    txt = tmp_path / "t.txt"
    txt.write_text("{}")
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(txt)
    assert_error(ei.value, "file", source=str(txt))
    folder = tmp_path / "folder.json"
    folder.mkdir()
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(folder)
    assert_error(ei.value, "file", source=str(folder))
    binary = tmp_path / "b.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TrajectoryError) as ei:
        load_trajectory(binary)
    assert_error(ei.value, "file", source=str(binary))


def test_constructor_errors_and_error_object():
    good = thesis_trajectory(0)
    k, cp = good.knots_s, good.control_points_m
    with pytest.raises(TrajectoryError) as ei:
        Trajectory(k, cp[:, :2])
    assert_error(ei.value, "control_points", source="<memory>")
    with pytest.raises(TrajectoryError) as ei:
        Trajectory(k[::-1], cp)
    assert_error(ei.value, "knots")
    with pytest.raises(TrajectoryError) as ei:
        Trajectory(k, cp, yaw_rad=math.inf)
    assert_error(ei.value, "yaw")
    with pytest.raises(TrajectoryError) as ei:
        Trajectory(k, cp, degree=4)
    assert_error(ei.value, "degree")
    with pytest.raises(TrajectoryError) as ei:
        Trajectory(k[:12], cp[:5])  # fewer than degree + 1 control points
    assert_error(ei.value, "control_points")
    k2 = k.copy()
    k2[7] = k2[6]  # repeated interior knot
    with pytest.raises(TrajectoryError) as ei:
        Trajectory(k2, cp)
    assert_error(ei.value, "knots")
    err = TrajectoryError("f.json", "knots", "bad\nthing")
    assert str(err) == "f.json: knots: bad thing"
    assert isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert (back.source, back.field, back.problem) == (err.source, err.field, err.problem)


@pytest.mark.parametrize("name", ["circle", "figure8", "climb"])
def test_shapes_start_and_end_at_rest_feasible_and_inside_the_box(name):
    from agiletrack.reference.trajectory import shape_trajectory
    traj = shape_trajectory(name)
    rep = check_feasibility(traj)
    assert rep.feasible and 0.6 < rep.peak_accel_ratio < 0.95
    for t in (traj.t_start_s, traj.t_end_s):
        assert np.allclose(traj.evaluate(t, 1), 0.0, atol=1e-5)  # least-squares fit: ~3 um/s
    pos = traj.evaluate(np.linspace(traj.t_start_s, traj.t_end_s, 500))
    assert np.all(pos > 0.3) and np.all(pos[:, :2] < 3.7)


def test_unknown_shape_is_a_clear_error():
    from agiletrack.reference.trajectory import shape_trajectory
    with pytest.raises(ValueError, match="unknown 'spiral'; choose from: circle"):
        shape_trajectory("spiral")


def test_wall_stop_variant_stops_at_the_wall_and_stays_inside():
    from agiletrack.reference.trajectory import wall_stop_suite, wall_stop_variant
    trajs, seeds = wall_stop_suite(12, first_seed=0)
    assert seeds == sorted(set(seeds)) and len(trajs) == 12
    for tr, seed in zip(trajs, seeds, strict=True):
        orig = thesis_trajectory(seed)
        shift = tr.control_points_m - orig.control_points_m
        assert np.allclose(shift, shift[0]) and np.count_nonzero(shift[0]) == 1  # one axis
        ax = int(np.flatnonzero(shift[0])[0])
        assert abs(tr.control_points_m[-1, ax] - 0.0005) < 1e-12
        t = np.linspace(tr.t_start_s, tr.t_end_s, 2001)
        assert tr.evaluate(t)[:, ax].min() >= 0.0005 - 1e-12  # convex hull: never closer
        assert np.array_equal(tr.knots_s, orig.knots_s)
    skipped = [s for s in range(seeds[-1]) if s not in seeds]
    for s in skipped[:5]:  # an end that is not the lowest point on its axis has no variant
        assert wall_stop_variant(thesis_trajectory(s), 0.0005) is None
    with pytest.raises(ValueError, match="margin_m"):
        wall_stop_variant(trajs[0], 0.0)


def test_trajectory_module_is_the_face_of_the_reference_modules():
    from agiletrack.reference import feasibility, files, spline, suites, trajectory
    for name in trajectory.__all__:
        homes = [m for m in (spline, files, feasibility, suites) if hasattr(m, name)]
        assert homes, name
        assert all(getattr(m, name) is getattr(trajectory, name) for m in homes), name
    import agiletrack
    assert agiletrack.thesis_suite is suites.thesis_suite
    assert agiletrack.Trajectory is spline.Trajectory
    assert agiletrack.load_trajectory is files.load_trajectory
    assert agiletrack.check_feasibility is feasibility.check_feasibility
