"""The wall shield: a certificate that leaves commands alone away from the walls and
keeps a vehicle that is pushed at a wall inside the box."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agiletrack.controllers import make_controller
from agiletrack.controllers.ppo import POLICY_FORMAT, MLPPolicy, PPOController
from agiletrack.controllers.shield import WallShieldConfig, _accel_of, _tilt_of
from agiletrack.evaluate import run_batch
from agiletrack.params import CRAZYFLIE
from agiletrack.rl import ACTION_SCALE_DEG, OBS_SIZE, ObservationMode
from agiletrack.trajectory import hover_trajectory, wall_stop_suite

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
])
def test_bad_shield_config_names_its_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        WallShieldConfig(**kwargs)


def test_shield_argument_must_be_a_config_or_none():
    with pytest.raises(TypeError, match="shield"):
        PPOController(constant_policy((0.0, 0.0)), shield="on")
