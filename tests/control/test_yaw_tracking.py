"""Every tracker follows a yaw spline (the reference yaw rate fed forward through the
setpoint), and a constant-yaw vehicle flies bit for bit as it did before yaw splines,
also beside a turning one in the same batch."""

import math

import numpy as np
import pytest

from agiletrack.control import CONTROLLERS, make_controller
from agiletrack.control.base import Reference
from agiletrack.core.state import PSI
from agiletrack.core.units import wrap_angle
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.spline import Trajectory
from agiletrack.reference.suites import thesis_trajectory

TRACKERS = ["pid", "lqr", "lqi", "geometric", "cem", "ppo"]


def _yaw_turn(tr: Trajectory, turn_rad: float, hover=False) -> Trajectory:
    """``tr`` (or a hover at its start) turning by ``turn_rad``, at rest at both ends."""
    n = tr.n_control_points
    s = np.linspace(0.0, 1.0, n)
    cp = turn_rad * s * s * (3 - 2 * s)
    cp[:3], cp[-3:] = 0.0, turn_rad
    pos = np.tile(tr.control_points_m[0], (n, 1)) if hover else tr.control_points_m
    return Trajectory(tr.knots_s, pos, yaw_control_points_rad=cp)


def _yaw_error_deg(res, trajs):
    rec = res.recording
    t = rec["t_s"]
    ref = np.stack([tr.yaw(tr.t_start_s + t) for tr in trajs], axis=1)
    return np.degrees(np.abs(wrap_angle(rec["state"][:, :, PSI] - ref)))


@pytest.mark.parametrize("name", TRACKERS)
def test_every_tracker_turns_with_a_yaw_spline_while_hovering(name):
    if name not in CONTROLLERS:
        pytest.skip(f"{name} is not registered")
    tr = _yaw_turn(thesis_trajectory(0), math.pi / 2, hover=True)
    res = run_batch(make_controller(name), [tr], record=[0])
    err = _yaw_error_deg(res, [tr])
    # a quarter turn in the trajectory's ~4.5 s (peak 30 deg/s), followed within 2 deg
    assert err.max() < 2.0, err.max()
    # the run's metrics measure the same yaw error
    assert abs(res.max_yaw_error_deg[0] - err.max()) < 1e-9
    assert abs(res.yaw_rms_deg[0] - np.sqrt(np.mean(err ** 2))) < 1e-9
    assert res.run_metrics(0)["max_yaw_error_deg"] == res.max_yaw_error_deg[0]
    assert not res.crashed.any() and not res.out_of_bounds.any()
    assert res.pos_rms_cm[0] < 3.0  # and the vehicle stays where it hovers


@pytest.mark.slow
@pytest.mark.parametrize("name", TRACKERS)
def test_every_tracker_flies_thesis_trajectories_turning_as_well_as_without(name):
    if name not in CONTROLLERS:
        pytest.skip(f"{name} is not registered")
    base = [thesis_trajectory(s) for s in range(3)]
    turning = [_yaw_turn(tr, math.pi / 2) for tr in base]
    res = run_batch(make_controller(name), turning, record=[0, 1, 2])
    flat = run_batch(make_controller(name), base, record=[0, 1, 2])
    # no run lost to the turn (pid loses some of these fast runs to the box either way)
    assert res.crashed.sum() + res.out_of_bounds.sum() <= \
        flat.crashed.sum() + flat.out_of_bounds.sum()
    # the turn costs position accuracy little, and the yaw is held as well as a constant one
    assert np.mean(res.pos_rms_cm) < 1.25 * np.mean(flat.pos_rms_cm)
    held = np.degrees(np.abs(flat.recording["state"][:, :, PSI])).max()
    assert _yaw_error_deg(res, turning).max() < max(held, 20.0)


def test_a_constant_yaw_vehicle_beside_a_turning_one_flies_as_before_bit_for_bit():
    """Vehicle 0 (constant yaw) in a batch whose vehicle 1 turns flies exactly as in the
    same batch with vehicle 1 not turning (a batch of the same size: the matrix products
    of lqr and lqi round by batch size, ~1e-13, yaw or not)."""
    const, other = thesis_trajectory(4), thesis_trajectory(5)
    turning = _yaw_turn(other, 1.0)
    for name in TRACKERS:
        if name not in CONTROLLERS:
            continue
        before = run_batch(make_controller(name), [const, other], record=[0]).recording
        beside = run_batch(make_controller(name), [const, turning], record=[0]).recording
        assert np.array_equal(before["state"], beside["state"]), name
        assert np.array_equal(before["setpoint"], beside["setpoint"]), name


def test_reference_yaw_rate_and_turning_go_together():
    samples = np.zeros((1, 5, 3))
    with pytest.raises(ValueError, match="go together"):
        Reference.from_samples(0.0, samples, [0.0], yaw_rate_rad_s=[0.1])
