"""Flatness trackers on a plant that differs from their model: latency, slow motors,
thrust and mass errors (the tuned presets; the thesis-literal ones stay literal)."""

import dataclasses

import numpy as np
import pytest

from agiletrack.control import make_controller
from agiletrack.control.base import Reference
from agiletrack.control.flatness import predict_state, reference_ahead
from agiletrack.control.geometric import GeometricConfig, GeometricController
from agiletrack.control.lqi import LQIController
from agiletrack.control.lqr import LQI_TUNED, LQR_THESIS, LQR_TUNED, LQRController
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.plant import REALISTIC
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.suites import thesis_suite

SUITE = thesis_suite(4)
SLOW_MOTORS = dataclasses.replace(CRAZYFLIE, motor_pole_rad_s=0.5 * CRAZYFLIE.motor_pole_rad_s)
HEAVY_WEAK = dataclasses.replace(CRAZYFLIE, mass_kg=1.05 * CRAZYFLIE.mass_kg,
                                 thrust_coef_n_rpm2=0.95 * CRAZYFLIE.thrust_coef_n_rpm2)


def _uncompensated(name):
    if name == "geometric":
        return GeometricController(GeometricConfig(compensate_latency=False))
    cls, cfg = (LQRController, LQR_TUNED) if name == "lqr" else (LQIController, LQI_TUNED)
    return cls(dataclasses.replace(cfg, compensate_latency=False))


def _rms(ctrl, config=None, trajs=SUITE):
    res = run_batch(ctrl, trajs, config, seed=0)
    return res.pos_rms_cm, res.crashed | res.out_of_bounds


def test_reference_ahead_is_the_trajectory_later():
    tr = SUITE[0]
    t, tau = tr.t_start_s + 1.3, 0.02
    now = tr.evaluate_all(np.array([t]))
    later = tr.evaluate_all(np.array([t + tau]))[0]
    got = reference_ahead(Reference.from_samples(1.3, now, np.zeros(1)), tau)
    assert got.t_s == pytest.approx(1.3 + tau)
    # the series stops at the snap: the error grows with each derivative
    for i, (key, tol) in enumerate((("pos_m", 1e-6), ("vel_m_s", 1e-5), ("acc_m_s2", 1e-3),
                                    ("jerk_m_s3", 5e-2))):
        assert np.allclose(getattr(got, key)[0], later[i], rtol=0, atol=tol), key
    assert reference_ahead(got, 0.0) is got


def test_predict_state_integrates_a_constant_acceleration():
    state = np.zeros((2, 12))
    state[:, 0:3] = [1.0, 2.0, 3.0]
    state[:, 3:6] = [0.5, -1.0, 0.0]
    state[:, 6:12] = 0.1
    a = np.array([[0.0, 0.0, -9.81], [2.0, 0.0, 0.0]])
    got = predict_state(state, a, 0.1)
    assert np.allclose(got[:, 0:3], state[:, 0:3] + 0.1 * state[:, 3:6] + 0.005 * a)
    assert np.allclose(got[:, 3:6], state[:, 3:6] + 0.1 * a)
    assert np.array_equal(got[:, 6:12], state[:, 6:12])
    assert predict_state(state, a, 0.0) is state


@pytest.mark.parametrize("name", ["lqr", "lqi", "geometric"])
def test_a_20_ms_latency_costs_the_compensated_tracker_less_than_2x(name):
    nominal, _ = _rms(make_controller(name))
    late = SimConfig(latency_steps=2)
    compensated, out = _rms(make_controller(name), late)
    plain, _ = _rms(_uncompensated(name), late)
    assert not np.any(out)
    assert np.mean(compensated) < 2.0 * np.mean(nominal)
    # the prediction is what does it: without it the same runs are worse (geometric's
    # gentler loop loses less: 12 % here, 21 % on 100 runs; lqi 3x on 100 runs)
    assert np.mean(plain) > (1.08 if name == "geometric" else 1.2) * np.mean(compensated)


@pytest.mark.parametrize("name", ["lqr", "lqi", "geometric"])
def test_motors_twice_as_slow_stay_in_the_box(name):
    nominal, _ = _rms(make_controller(name))
    slow, out = _rms(make_controller(name), SimConfig(params=SLOW_MOTORS))
    assert not np.any(out)
    assert np.mean(slow) < 1.5 * np.mean(nominal)


def test_the_old_stiff_yaw_loop_diverges_with_slow_motors():
    # what the 45 deg yaw maximum of the tuned presets fixes (yaw gain 9 -> 2 1/s)
    stiff = LQRController(dataclasses.replace(LQR_TUNED, max_yaw_error_rad=np.radians(10.0)))
    assert stiff.K[3, 6] == pytest.approx(9.0)
    assert LQRController("tuned").K[3, 6] == pytest.approx(2.0)
    _, out = _rms(stiff, SimConfig(params=SLOW_MOTORS))
    assert np.any(out)


@pytest.mark.parametrize("name", ["lqr", "lqi", "geometric"])
def test_a_thrust_and_mass_error_is_taken_up_on_z(name):
    # (trajectory 0 ends 1 cm from the wall: geometric leaves the box there, 1 mm out)
    res = run_batch(make_controller(name), SUITE[1:], SimConfig(params=HEAVY_WEAK), seed=0)
    assert not np.any(res.crashed | res.out_of_bounds)
    assert np.mean(res.rms["z_cm"]) < 3.0  # without an integral on z: 6-9 cm


def test_thesis_presets_ignore_the_latency_and_have_no_z_integral():
    assert not LQR_THESIS.compensate_latency and LQR_THESIS.ki_z_1_s3 == 0.0
    assert LQR_THESIS.max_int_error_z_m_s is None
    rng = np.random.Generator(np.random.PCG64(3))
    state = np.zeros((5, 12))
    state[:, 0:6] = rng.normal(0.0, 0.2, (5, 6))
    state[:, 2] += 1.0
    samples = rng.normal(0.0, 0.5, (5, 5, 3))
    samples[:, 0, 2] += 1.0
    ref = Reference.from_samples(0.5, samples, np.zeros(5))
    for name in ("lqr-thesis", "lqi-thesis"):
        out = []
        for cfg in (SimConfig(), SimConfig(latency_steps=3)):
            c = make_controller(name)
            c.reset(5, cfg)
            out.append(c(state, ref))
        assert np.array_equal(out[0], out[1]), name
    # the tuned ones do act on it
    out = []
    for cfg in (SimConfig(), SimConfig(latency_steps=3)):
        c = make_controller("lqi")
        c.reset(5, cfg)
        out.append(c(state, ref))
    assert not np.allclose(out[0], out[1])


def test_bad_compensation_flags_are_refused():
    with pytest.raises(ValueError, match="compensate_latency"):
        dataclasses.replace(LQR_TUNED, compensate_latency=1)
    with pytest.raises(ValueError, match="compensate_latency"):
        GeometricConfig(compensate_latency="yes")
    with pytest.raises(ValueError, match="max_int_error_z_m_s"):
        dataclasses.replace(LQI_TUNED, max_int_error_z_m_s=0.0)
    with pytest.raises(ValueError, match="ki_z_1_s3"):
        GeometricConfig(ki_z_1_s3=-1.0)


@pytest.mark.parametrize(("name", "run"), [("lqi", 330), ("lqr", 70), ("geometric", 70)])
def test_realistic_runs_stay_in_the_box_with_the_filter_and_the_shield(name, run):
    # under the realistic domain (500-run suite, plants from seed 0) these left the box:
    # run 330 ends 0.3 mm from a wall; run 70's plant (a rotor 7 % weak, a 0.8 mm centre
    # of mass offset) flew lqr 6 cm off in x without the state filter
    traj = thesis_suite(1, first_seed=run)
    draw = REALISTIC.draw(500, 0).take(np.array([run]))
    cfg = SimConfig(plant=REALISTIC)
    tuned = run_batch(make_controller(name), traj, cfg, seed=0, plant_draw=draw)
    assert not np.any(tuned.crashed | tuned.out_of_bounds)
    if name == "geometric":
        plain = GeometricController(GeometricConfig(wall_shield=None))
    else:
        cls, base = (LQRController, LQR_TUNED) if name == "lqr" else (LQIController, LQI_TUNED)
        plain = cls(dataclasses.replace(base, state_filter=None, wall_shield=None))
    bare = run_batch(plain, traj, cfg, seed=0, plant_draw=draw)
    assert np.all(bare.out_of_bounds)


def test_the_thesis_presets_have_no_filter_and_no_shield():
    assert LQR_THESIS.state_filter is None and LQR_THESIS.wall_shield is None
    assert LQR_TUNED.state_filter is not None and LQI_TUNED.wall_shield is not None
    with pytest.raises(ValueError, match="state_filter"):
        dataclasses.replace(LQR_TUNED, state_filter="on")
    with pytest.raises(ValueError, match="wall_shield"):
        GeometricConfig(wall_shield=True)
