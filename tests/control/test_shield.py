"""The wall shield: a certificate that leaves commands alone away from the walls and
keeps a vehicle that is pushed at a wall inside the box."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agiletrack.control import make_controller
from agiletrack.control.attitude_model import ARX_ORDER, identify_attitude_response
from agiletrack.control.attitude_model import model_step as _model_step
from agiletrack.control.ppo import POLICY_FORMAT, MLPPolicy, PPOController
from agiletrack.control.shield import (
    WallShieldConfig,
    _accel_of,
    _brake_tilt,
    _clearance,
    _corner_clearance,
    _shield_one,
    _tilt_of,
)
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.sim import PARALLEL_MIN_BATCH
from agiletrack.experiments.runner import run_batch
from agiletrack.learning.env import ACTION_SCALE_DEG, OBS_SIZE, ObservationMode
from agiletrack.reference.trajectory import hover_trajectory, wall_stop_suite

G = CRAZYFLIE.gravity_m_s2
LIM = math.radians(ACTION_SCALE_DEG)


def constant_policy(action):
    """A policy file that always commands ``action`` (scaled units, -1..1)."""
    d = OBS_SIZE[ObservationMode.FEEDFORWARD]
    manifest = {"format": POLICY_FORMAT, "observation": "feedforward", "activation": "tanh",
                "action_scale_deg": ACTION_SCALE_DEG, "n_layers": 1}
    return MLPPolicy([(np.zeros((2, d)), np.asarray(action, dtype=float))], manifest)


@settings(max_examples=200, deadline=None)
@given(phi=st.floats(-LIM, LIM), theta=st.floats(-LIM, LIM), psi=st.floats(-math.pi, math.pi))
def test_tilt_of_inverts_accel_of(phi, theta, psi):
    """The braking tilt is the exact attitude for a world acceleration (flatness map)."""
    c, s = math.cos(psi), math.sin(psi)
    ax, ay = _accel_of(phi, theta, c, s, G)
    assert _tilt_of(ax, ay, c, s, G, 2 * LIM) == pytest.approx((phi, theta), abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(phi=st.floats(-LIM, LIM), theta=st.floats(-LIM, LIM), psi=st.floats(-math.pi, math.pi))
def test_accel_of_is_the_reduced_models_acceleration(phi, theta, psi):
    """The shield's acceleration map is the one the model it predicts with integrates."""
    x = np.zeros(4)
    y = np.zeros((2, ARX_ORDER))
    y[:, 0] = (phi, theta)
    u = np.zeros((2, ARX_ORDER))
    a, b = identify_attitude_response(CRAZYFLIE)
    dt = 0.01
    _model_step(x, y, u, 0.0, 0.0, math.cos(psi), math.sin(psi), G, 0.0, a, b, dt)
    ax, ay = _accel_of(phi, theta, math.cos(psi), math.sin(psi), G)
    assert x[2] / dt == pytest.approx(ax, abs=1e-9) and x[3] / dt == pytest.approx(ay, abs=1e-9)


def _wall_case():
    """A vehicle 0.52 m from x = 0 at 1.2 m/s toward it, pitched 15 deg toward it, asked
    for 20 deg: the arguments of the shield's kernels (full braking stops it 18 mm short,
    the command would not)."""
    cfg = WallShieldConfig()
    a, b = identify_attitude_response(CRAZYFLIE)
    hy = np.zeros((2, ARX_ORDER))
    hy[1, :] = math.radians(-15.0)
    hu = hy.copy()
    x0 = np.array([0.52, 2.0, -1.2, 0.0])
    lo, hi = np.array([0.0, 0.0]), np.array([4.0, 4.0])
    need = np.full(4, cfg.margin_m)
    model = (150, 0.01, G, CRAZYFLIE.drag_k_kg_m / CRAZYFLIE.mass_kg, a, b, LIM)
    work = (np.empty(4), np.empty((2, ARX_ORDER)), np.empty((2, ARX_ORDER)))
    return cfg, x0, hy, hu, lo, hi, need, model, work


def test_the_shielded_command_is_the_least_change_that_passes():
    """Bisection: the command sent passes the x = 0 certificate; one step of the search
    less braking does not."""
    cfg, x0, hy, hu, lo, hi, need, model, work = _wall_case()
    cmd = (0.0, math.radians(-20.0))
    n_steps, dt, g, drag_c, a, b, lim = model
    phi, theta = _shield_one(x0, hy, hu, 1.0, 0.0, *cmd, lo, hi, n_steps, dt, g, drag_c, a, b,
                             lim, cfg.margin_m, cfg.travel_fraction, cfg.bisections, 3, *work)
    assert theta > cmd[1]  # braked: pitched back, away from x = 0

    def clearance(p, t):
        return _clearance(0, 1.0, x0, hy, hu, 1.0, 0.0, p, t, 2.0 * g * math.tan(lim), lo, hi,
                          n_steps, dt, g, drag_c, a, b, lim, cfg.travel_fraction, *work)
    assert clearance(*cmd) < need[0] <= clearance(phi, theta)
    assert _corner_clearance(x0, hy, hu, 1.0, 0.0, phi, theta, lo, hi, need, n_steps, dt, g,
                             drag_c, a, b, lim, cfg.travel_fraction, *work) >= 0.0
    # the search's step: 1 / 2^bisections of the way from the command to the backup
    a_cmd = _accel_of(*cmd, 1.0, 0.0, g)[0]
    a_out = _accel_of(phi, theta, 1.0, 0.0, g)[0]
    a_backup = 2.0 * g * math.tan(lim)  # BRAKE_DEMAND g tan(limit), the search's far end
    less = a_out - 2.0 * (a_backup - a_cmd) / 2 ** cfg.bisections
    assert clearance(*_brake_tilt(0, less, *cmd, 1.0, 0.0, g, lim)) < need[0]


def test_shield_changes_nothing_away_from_the_walls():
    """Hover at the box centre: shielded and raw policy fly the same bits."""
    traj = [hover_trajectory((2.0, 2.0, 1.0), 4.0)]
    a = run_batch(make_controller("ppo"), traj, record=[0])
    raw = run_batch(make_controller("ppo-raw"), traj, record=[0])
    np.testing.assert_array_equal(a.recording["state"], raw.recording["state"])


@pytest.mark.parametrize("yaw_rad, start, push", [
    (0.0, (0.6, 2.0, 1.0), (0.0, -0.5)),           # pitch down toward x = 0
    (0.0, (2.0, 3.4, 1.0), (-0.5, 0.0)),           # roll left toward y = 4
    (math.pi / 2, (2.0, 0.6, 1.0), (0.0, -0.5)),   # yawed: body -x is world -y
    (0.7, (3.5, 3.5, 1.0), (0.4, 0.4)),            # yawed, into a corner
    (0.0, (1.5, 2.0, 1.0), (0.0, -1.0)),           # full tilt from 1.5 m: arrives fast
])
def test_a_vehicle_pushed_at_a_wall_stays_inside(yaw_rad, start, push):
    """A policy that commands a constant tilt at a wall leaves the box; shielded it stops
    short of the wall (both walls of a corner), again after every bounce, and the run
    stays in bounds."""
    traj = [hover_trajectory(start, 4.0, yaw_rad=yaw_rad)]
    raw = run_batch(PPOController(constant_policy(push), shield=None), traj)
    assert raw.out_of_bounds[0]
    ctrl = PPOController(constant_policy(push))
    res = run_batch(ctrl, traj, record=[0])
    assert not res.out_of_bounds[0] and not res.crashed[0]
    xy = res.recording["state"][:, 0, 0:2]
    assert xy.min() > 0.0 and xy.max() < 4.0
    assert ctrl.shield.interventions[0] > 0


def test_pushes_into_every_corner_at_any_yaw_stay_inside():
    """A constant 20-deg push along the body diagonal, 8 yaws, from near each corner and
    the centre: every run stays in the box (unshielded, every one leaves)."""
    yaws = np.linspace(-math.pi, math.pi, 9)[:-1]
    starts = [(0.6, 0.6, 1.0), (3.4, 3.4, 1.0), (0.6, 3.4, 1.0), (3.4, 0.6, 1.0), (2.0, 2.0, 1.0)]
    trajs = [hover_trajectory(p, 4.0, yaw_rad=float(y)) for p in starts for y in yaws]
    push = (0.35, 0.35)
    raw = run_batch(PPOController(constant_policy(push), shield=None), trajs)
    assert raw.out_of_bounds.all()
    res = run_batch(PPOController(constant_policy(push)), trajs)
    assert not res.out_of_bounds.any() and not res.crashed.any()


def test_trajectory_outside_the_box_flies_unshielded():
    """The shield guards only trajectories inside its box (here: all at x = 5)."""
    traj = [hover_trajectory((5.0, 2.0, 1.0), 2.0)]
    push = (0.0, 0.5)
    ctrl = PPOController(constant_policy(push))
    a = run_batch(ctrl, traj, record=[0])
    raw = run_batch(PPOController(constant_policy(push), shield=None), traj, record=[0])
    np.testing.assert_array_equal(a.recording["state"], raw.recording["state"])
    assert not ctrl.shield.active[0] and ctrl.shield.interventions[0] == 0


def test_batch_equals_each_vehicle_alone():
    """The shield keeps no state across vehicles: a batch of wall stops flies each
    vehicle's bits exactly as that vehicle alone."""
    trajs = wall_stop_suite(3, 30000)[0]
    batch = run_batch(make_controller("ppo"), trajs, record=[0, 1, 2])
    for i, tr in enumerate(trajs):
        one = run_batch(make_controller("ppo"), [tr], record=[0]).recording["state"][:, 0]
        np.testing.assert_array_equal(batch.recording["state"][:len(one), i], one)


def test_threaded_shield_equals_the_serial_one():
    """A batch of 12 wall stops (the threaded shield kernel) flies each vehicle's bits as
    batches of 4 (the serial kernel) do.  (Interventions are not compared: they count the
    steps a vehicle hovers at its end while the batch's longer runs go on.)"""
    trajs = wall_stop_suite(12, 30000)[0]
    assert len(trajs) >= PARALLEL_MIN_BATCH > 4
    ctrl = make_controller("ppo")
    batch = run_batch(ctrl, trajs, record=list(range(len(trajs))))
    assert ctrl.shield.interventions.sum() > 0  # the shield did act
    for lo in range(0, len(trajs), 4):
        part = make_controller("ppo")
        idx = list(range(lo, min(lo + 4, len(trajs))))
        one = run_batch(part, [trajs[i] for i in idx], record=list(range(len(idx))))
        n = one.recording["state"].shape[0]
        np.testing.assert_array_equal(batch.recording["state"][:n, idx], one.recording["state"])


def test_shield_keeps_wall_stops_in_bounds_where_the_raw_policy_does_not():
    """Validation wall stops (trajectories that end 0.5 mm from a wall): the shipped
    policy alone overshoots some; shielded, none leaves the box, and the RMS
    stays within 0.1 cm of the raw policy's."""
    trajs = wall_stop_suite(32, 30000)[0]
    raw = run_batch(make_controller("ppo-raw"), trajs)
    shielded = run_batch(make_controller("ppo"), trajs)
    assert raw.out_of_bounds.sum() >= 3
    assert shielded.out_of_bounds.sum() == 0 and shielded.crashed.sum() == 0
    for key in ("x_cm", "y_cm"):
        assert abs(shielded.rms[key].mean() - raw.rms[key].mean()) < 0.1


@pytest.mark.parametrize("kwargs, field", [
    ({"margin_m": -0.001}, "margin_m"),
    ({"travel_fraction": float("nan")}, "travel_fraction"),
    ({"horizon_s": 0.0}, "horizon_s"),
    ({"bisections": True}, "bisections"),
    ({"box_xy_m": (0.0, 0.0, -1.0, 4.0)}, "box_xy_m"),
    ({"box_xy_m": (0.0, 0.0, 4.0)}, "box_xy_m"),
    ({"box_xy_m": [0.0, 0.0, 4.0, 4.0]}, "box_xy_m"),
    ({"box_xy_m": (0.0, True, 4.0, 4.0)}, "box_xy_m"),
    ({"margin_m": 2.0}, "margin_m"),
])
def test_bad_shield_config_names_its_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        WallShieldConfig(**kwargs)


def test_reset_needs_one_trajectory_per_vehicle():
    ctrl = PPOController(constant_policy((0.0, 0.0)))
    traj = hover_trajectory((2.0, 2.0, 1.0), 1.0)
    from agiletrack.core.sim import SimConfig
    with pytest.raises(ValueError, match="2 trajectories for 3 vehicles"):
        ctrl.reset(3, SimConfig(), (t for t in [traj, traj]))


def test_policy_refuses_an_observation_of_the_wrong_width():
    pol = constant_policy((0.0, 0.0))
    with pytest.raises(ValueError, match="observation must be"):
        pol(np.zeros((2, OBS_SIZE[ObservationMode.FEEDFORWARD] + 1)))
    with pytest.raises(ValueError, match="observation must be"):
        pol(np.zeros(OBS_SIZE[ObservationMode.FEEDFORWARD]))


def test_policy_refuses_layers_that_do_not_chain():
    d = OBS_SIZE[ObservationMode.FEEDFORWARD]
    manifest = {"format": POLICY_FORMAT, "observation": "feedforward", "activation": "tanh",
                "action_scale_deg": ACTION_SCALE_DEG, "n_layers": 2}
    with pytest.raises(ValueError, match="layer 1"):
        MLPPolicy([(np.zeros((8, d)), np.zeros(8)), (np.zeros((2, 9)), np.zeros(2))], manifest)
    with pytest.raises(ValueError, match="layer 0"):
        MLPPolicy([(np.zeros((8, d)), np.zeros(7)), (np.zeros((2, 8)), np.zeros(2))], manifest)


def test_shield_argument_must_be_a_config_or_none():
    with pytest.raises(TypeError, match="shield"):
        PPOController(constant_policy((0.0, 0.0)), shield="on")


def test_the_shield_estimates_the_attitude_it_predicts_from():
    # measured angles enter the shield's model through the attitude observer: 0.5 deg of
    # noise on them must not make it brake a run it lets pass when they are exact
    from agiletrack.core.plant import PlantModel
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.runner import run_batch
    from agiletrack.reference.suites import thesis_suite
    trajs = thesis_suite(6)
    exact = run_batch(make_controller("ppo"), trajs, SimConfig(), seed=0)
    noisy = run_batch(make_controller("ppo"), trajs,
                      SimConfig(plant=PlantModel(attitude_noise_deg=0.5)), seed=0)
    assert not (noisy.crashed | noisy.out_of_bounds).any()
    assert np.mean(noisy.pos_rms_cm) < 1.3 * np.mean(exact.pos_rms_cm)
    raw = WallShieldConfig(att_noise_deg=0.0)  # the measured angles taken as exact
    shaky = run_batch(make_controller("ppo", shield=raw), trajs,
                      SimConfig(plant=PlantModel(attitude_noise_deg=0.5)), seed=0)
    assert np.mean(shaky.pos_rms_cm) > 3 * np.mean(noisy.pos_rms_cm)


def test_threaded_kernel_blocks_equal_the_serial_rows():
    """The threaded kernel in blocks of 5 rows (a partial last block) gives the serial
    kernel's commands and interventions, row for row, on states near and at the walls."""
    from agiletrack.control.shield import _shield_parallel, _shield_rows
    from agiletrack.core.state import VX, VY, X, Y

    rng = np.random.default_rng(7)
    n = 23
    a_arx, b_arx = identify_attitude_response()
    state = np.zeros((n, 12))
    state[:, X] = rng.uniform(0.05, 3.95, n)
    state[:, Y] = rng.uniform(0.05, 3.95, n)
    state[:, VX] = rng.normal(0.0, 2.0, n)
    state[:, VY] = rng.normal(0.0, 2.0, n)
    hy = rng.normal(0.0, 0.05, (n, 2, ARX_ORDER))
    hu = rng.normal(0.0, 0.05, (n, 2, ARX_ORDER))
    cmd = rng.uniform(-LIM, LIM, (n, 2))
    cfg = WallShieldConfig()
    args = (state, hy, hu, np.ones(n, dtype=bool), np.array([0.0, 0.0]), np.array([4.0, 4.0]),
            150, 0.01, G, 0.1, a_arx, b_arx, LIM, cfg.margin_m, cfg.travel_fraction,
            cfg.bisections, cfg.passes)
    serial, threaded = cmd.copy(), cmd.copy()
    hits_s, hits_t = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    _shield_rows(0, n, serial, *args, hits_s)
    _shield_parallel(5, threaded, *args, hits_t)
    assert hits_s.sum() > 0  # some commands were changed
    np.testing.assert_array_equal(threaded, serial)
    np.testing.assert_array_equal(hits_t, hits_s)
