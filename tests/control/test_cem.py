"""The cross-entropy tracker (thesis §5): configuration, determinism, optimiser,
reduced model, hover, robustness."""

import dataclasses
import math

import numpy as np
import pytest

from agiletrack.control import make_controller
from agiletrack.control.attitude_model import ARX_ORDER, identify_attitude_response, predict_reduced
from agiletrack.control.cem import CEMConfig, CEMController, CEMModel
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.setpoints import AltitudeHold, from_attitude_altitude
from agiletrack.core.sim import SimConfig, Simulator
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.trajectory import hover_trajectory, thesis_suite, thesis_trajectory


@pytest.mark.parametrize("kwargs, field", [
    ({"elites": 48}, "elites"),
    ({"elites": 60}, "elites"),
    ({"horizon_steps": 0}, "horizon_steps"),
    ({"std_init_deg": -1.0}, "std_init_deg"),
    ({"std_floor_deg": -0.1}, "std_floor_deg"),
    ({"samples": 1}, "samples"),
    ({"iterations": 0}, "iterations"),
    ({"n_knots": 1}, "n_knots"),
    ({"smoothing": 0.0}, "smoothing"),
    ({"model": "fast"}, "model"),
    ({"samples": 10.5}, "samples"),
])
def test_invalid_config_is_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CEMConfig(**kwargs)


def test_holds_a_hover_reference_within_1_mm():
    res = run_batch(make_controller("cem"), [hover_trajectory()], record=[0])
    err = res.recording["state"][:, 0, :3] - res.recording["ref_pos_m"][:, 0]
    assert np.max(np.linalg.norm(err, axis=1)) < 1e-3


def test_same_seed_same_commands_and_batch_equals_alone():
    trajs = thesis_suite(3, first_seed=20000)
    a = run_batch(CEMController(), trajs, record=[0, 1, 2])
    b = run_batch(CEMController(), trajs, record=[0, 1, 2])
    assert np.array_equal(a.recording["setpoint"], b.recording["setpoint"])
    alone = run_batch(CEMController(), trajs[1:2], record=[0])
    n = alone.recording["setpoint"].shape[0]
    assert np.array_equal(alone.recording["setpoint"][:, 0], a.recording["setpoint"][:n, 1])
    other = run_batch(CEMController(CEMConfig(seed=1)), trajs[:1], record=[0])
    assert not np.array_equal(other.recording["setpoint"][:, 0],
                              a.recording["setpoint"][:other.recording["setpoint"].shape[0], 0])


def test_cost_decreases_over_iterations_on_a_fixed_problem():
    trajs = thesis_suite(4, first_seed=20010)
    ctrl = CEMController(CEMConfig(iterations=6))
    ctrl.reset(4, SimConfig(), trajs)
    state = np.zeros((4, 12))
    for i, tr in enumerate(trajs):
        state[i, 0:3] = tr.evaluate(tr.t_start_s)[0] + [0.15, -0.1, 0.0]  # 18 cm off
    ctrl.solve(state)
    trace = ctrl.trace
    assert np.all(np.diff(trace, axis=1) <= 0)          # never rises (elitism)
    assert np.all(trace[:, -1] < 0.9 * trace[:, 0])     # and really improves


def _fly_random_commands(seconds=1.0, seed=3):
    """The simulator under random smooth roll/pitch commands from hover."""
    cfg = SimConfig()
    sim = Simulator(1, cfg)
    hold = AltitudeHold(1, dt_s=cfg.control_dt_s)
    rng = np.random.Generator(np.random.PCG64(seed))
    n = int(seconds * cfg.control_hz)
    knots = rng.uniform(-math.radians(20), math.radians(20), (6, 2))
    cmd = np.stack([np.interp(np.arange(n), np.linspace(0, n - 1, 6), knots[:, ax])
                    for ax in range(2)], axis=1)
    obs = sim.observe()
    states = []
    for k in range(n):
        obs = sim.step(from_attitude_altitude(cmd[k, 0:1], cmd[k, 1:2], obs, hold, np.ones(1)))
        states.append(obs[0].copy())
    return cmd, np.array(states)


# stated accuracy of the reduced model: one second of random commands up to 20 deg
REDUCED_1S_POSITION_ERROR_M = 0.10
REDUCED_1S_VELOCITY_ERROR_M_S = 0.15


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_reduced_model_one_second_prediction_matches_the_simulator(seed):
    cmd, states = _fly_random_commands(1.0, seed)
    a, b = identify_attitude_response()
    p = CRAZYFLIE
    pred = predict_reduced(np.zeros(4), np.zeros((2, ARX_ORDER)), np.zeros((2, ARX_ORDER)), 0.0,
                           cmd, 0.01, p.gravity_m_s2, p.drag_k_kg_m / p.mass_kg, a, b)
    pos_err = np.abs(pred[:, 0:2] - states[:, 0:2]).max()
    vel_err = np.abs(pred[:, 2:4] - states[:, 3:5]).max()
    moved = np.abs(states[-1, 0:2]).max()
    assert moved > 0.1                       # a real manoeuvre, not a hover
    assert pos_err < REDUCED_1S_POSITION_ERROR_M
    assert vel_err < REDUCED_1S_VELOCITY_ERROR_M_S


def test_identified_attitude_model_is_stable_with_unit_order_gain():
    a, b = identify_attitude_response()
    for ax in range(2):
        roots = np.roots(np.r_[1.0, -a[ax]])
        assert np.all(np.abs(roots) < 1.0)
        dc = b[ax].sum() / (1.0 - a[ax].sum())
        assert 0.8 < dc < 1.3


@pytest.mark.slow
def test_full_model_tracks_too():
    trajs = thesis_suite(2, first_seed=20020)
    res = run_batch(CEMController(CEMConfig(model=CEMModel.FULL, samples=16, elites=3)), trajs)
    assert np.all(res.pos_rms_cm < 10.0) and not res.crashed.any()


def test_compensator_keeps_rms_within_twice_nominal_under_model_error():
    trajs = thesis_suite(6, first_seed=20030)
    nominal = run_batch(CEMController(), trajs).summary()["rms"]["pos_cm"]
    plant = dataclasses.replace(CRAZYFLIE, mass_kg=1.1 * CRAZYFLIE.mass_kg,
                                effective_area_m2=1.5 * CRAZYFLIE.effective_area_m2)
    off = run_batch(CEMController(), trajs, SimConfig(params=plant)).summary()["rms"]["pos_cm"]
    assert off < 2.0 * nominal, (off, nominal)


def test_flight_box_constraint_keeps_a_wall_hugging_run_inside():
    from agiletrack.reference.trajectory import thesis_trajectory
    traj = thesis_trajectory(330)  # its reference passes 0.3 mm from the x = 0 wall
    # on the nominal motor's model with the measured angles taken as exact, which crosses
    # the wall unconstrained (the default's slower model and observer happen not to on
    # this reference)
    cfg = CEMConfig(model_motor_pole_scale=1.0, att_noise_deg=0.0)
    inside = run_batch(CEMController(cfg), [traj])
    free = run_batch(CEMController(dataclasses.replace(cfg, box_weight=0.0)), [traj])
    assert not run_batch(CEMController(), [traj]).out_of_bounds[0]
    assert not inside.out_of_bounds[0]
    assert free.out_of_bounds[0]  # without the constraint the same optimiser crosses it


def test_box_must_leave_room_inside_the_margin():
    with pytest.raises(ValueError, match="box_xy_m"):
        CEMConfig(box_xy_m=(0.0, 0.0, 0.01, 4.0))


# ------------------------------------------------------------ robustness
def test_attitude_observer_estimates_angles_better_than_they_are_measured():
    from agiletrack.control.attitude_model import observer_gain, observer_update, push_newest
    cmd, states = _fly_random_commands(2.0, seed=7)
    true = np.vstack([np.zeros((1, 2)), states[:-1, 6:8]])  # angle when cmd[k] is sent
    noise = math.radians(0.5)
    rng = np.random.Generator(np.random.PCG64(1))
    meas = true + noise * rng.standard_normal(true.shape)
    a, b = identify_attitude_response()
    exact = observer_gain(a, 0.0, 0.0)
    assert np.array_equal(exact, np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]))
    gain = observer_gain(a, noise, math.radians(0.03))
    hy = np.zeros((1, 2, ARX_ORDER))
    hu = np.zeros((1, 2, ARX_ORDER))
    hy0 = hy.copy()
    est, raw = [], []
    for k in range(cmd.shape[0]):
        hy = observer_update(hy, hu, meas[k][None], a, b, gain)
        hy0 = observer_update(hy0, hu, meas[k][None], a, b, exact)
        hu = push_newest(hu, cmd[k][None])
        est.append(hy[0, :, 0])
        raw.append(hy0[0, :, 0])
    err = np.array(est)[20:] - true[20:]
    assert np.array_equal(np.array(raw), meas)  # zero noise: the measurement taken as it is
    assert np.sqrt(np.mean(err ** 2)) < 0.75 * noise  # the filtered angle (0.67 of it here)


def test_half_degree_attitude_noise_costs_little_and_never_leaves_the_box():
    trajs = thesis_suite(3, first_seed=20040)
    nominal = run_batch(CEMController(), trajs).summary()["rms"]["pos_cm"]
    cfg = SimConfig(attitude_noise_rad=math.radians(0.5))
    noisy = run_batch(CEMController(), trajs, cfg, seed=0)
    assert not noisy.out_of_bounds.any() and not noisy.crashed.any()
    assert noisy.summary()["rms"]["pos_cm"] < 3.0 * nominal  # 2.6x on these three
    # taking the measured angles as exact (the observer off) is what breaks it
    raw = run_batch(CEMController(CEMConfig(att_noise_deg=0.0)), trajs, cfg, seed=0)
    assert raw.summary()["rms"]["pos_cm"] > 3.0 * noisy.summary()["rms"]["pos_cm"]


class _IgnoresLatency(CEMController):
    """cem told the link has no latency (it then plans from the state measured now)."""

    def reset(self, n, config, trajectories=None):
        super().reset(n, dataclasses.replace(config, latency_steps=0), trajectories)


def test_declared_latency_is_predicted_through():
    trajs = thesis_suite(3, first_seed=20040)
    cfg = SimConfig(latency_steps=3)
    ctrl = CEMController()
    ctrl.reset(3, cfg, trajs)
    assert ctrl.delay_steps == 3
    late = run_batch(CEMController(), trajs, cfg).summary()["rms"]["pos_cm"]
    blind = run_batch(_IgnoresLatency(), trajs, cfg).summary()["rms"]["pos_cm"]
    assert late < blind, (late, blind)  # 4.05 against 4.88 cm on these three


SLOW_MOTOR_SEEDS = (0, 6, 9)  # suite references where a model of the nominal motor fails


def test_twice_the_motor_lag_neither_crashes_nor_leaves_the_box():
    # a model identified on a motor that slow (the option's documented setting for it)
    trajs = [thesis_trajectory(s) for s in SLOW_MOTOR_SEEDS]
    plant = dataclasses.replace(CRAZYFLIE, motor_pole_rad_s=0.5 * CRAZYFLIE.motor_pole_rad_s)
    res = run_batch(CEMController(CEMConfig(model_motor_pole_scale=0.55)), trajs,
                    SimConfig(params=plant))
    assert not res.crashed.any() and not res.out_of_bounds.any()
    # the same planner on a model of the nominal motor does not survive it
    fast = run_batch(CEMController(CEMConfig(model_motor_pole_scale=1.0)), trajs,
                     SimConfig(params=plant))
    assert (fast.crashed | fast.out_of_bounds).any()


@pytest.mark.parametrize("n_plans", [1, 5, 64, 70])
def test_side_by_side_rollouts_equal_one_at_a_time(n_plans):
    """The vectorised rollouts (``_costs_reduced``, plans in lanes, blocks of LANE_BLOCK)
    give each plan the cost of its own rollout on ``predict_reduced``, bit for bit, for
    a batch below, at and across the lane block."""
    from agiletrack.control.cem import LANE_BLOCK, N_LANE_ROWS, _costs_reduced

    rng = np.random.default_rng(4)
    a_arx, b_arx = identify_attitude_response()
    H, K = 40, 8
    plans = rng.normal(0.0, 0.05, (n_plans, K, 2))
    x0 = np.array([2.0, 3.9, 0.5, 0.8])  # heading for the y wall: the box term counts
    # a history the model could have made (a random one excites its fast modes)
    hu = np.full((2, ARX_ORDER), 0.02)
    hy = np.full((2, ARX_ORDER), 0.02 * b_arx[0].sum() / (1.0 - a_arx[0].sum()))
    ref = np.column_stack([2.0 + 0.01 * np.arange(H), np.full(H, 2.0),
                           np.full(H, 1.0), np.zeros(H)])
    box = np.array([1000.0, 0.01, 0.01, 3.99, 3.99])
    spacing, dt, g, drag_c, w_v, w_du, w_gap = (H - 1) / (K - 1), 0.01, 9.81, 0.1, 0.1, 0.01, 0.2
    u_prev = np.array([0.01, -0.02])
    cost = np.empty(n_plans)
    _costs_reduced(plans, x0, hy, hu, 0.3, ref, spacing, dt, g, drag_c, a_arx, b_arx, w_v,
                   w_du, w_gap, u_prev, box, cost, np.empty((2 * H + 2) * LANE_BLOCK),
                   np.empty(N_LANE_ROWS * LANE_BLOCK))

    def one(plan):  # the same sums in the same order, one plan, in Python floats
        cmds = []
        for j in range(H):
            pos = j / spacing
            i = int(pos)
            if i >= K - 1:
                cmds.append(plan[K - 1])
            else:
                f = pos - i
                cmds.append(plan[i] + f * (plan[i + 1] - plan[i]))
        cmds = np.array(cmds)
        pred = predict_reduced(x0, hy, hu, 0.3, cmds, dt, g, drag_c, a_arx, b_arx)
        c, last, angles = 0.0, u_prev, np.concatenate([[hy[:, 0]], pred[:-1, 4:6]])
        for j in range(H):
            du = cmds[j] - last
            c += w_du * (du[0] * du[0] + du[1] * du[1])
            gap = cmds[j] - angles[j]
            c += w_gap * (gap[0] * gap[0] + gap[1] * gap[1])
            last = cmds[j]
            px, py = pred[j, 0:2]
            e = ref[j] - pred[j, 0:4]
            d = [max(box[1] - px, 0.0), max(px - box[3], 0.0), max(box[2] - py, 0.0),
                 max(py - box[4], 0.0)]
            out = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]
            c += (0.5 * (e[0] * e[0] + e[1] * e[1] + w_v * (e[2] * e[2] + e[3] * e[3]))
                  + box[0] * out)
        return c

    expected = np.array([one(p) for p in plans])
    np.testing.assert_array_equal(cost, expected)
    assert np.all(np.isfinite(cost)) and (n_plans == 1 or np.ptp(cost) > 0)
