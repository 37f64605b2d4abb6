"""The thesis's RL environment (§4): Gymnasium contract, reward Eq. 4.4, episode end."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agiletrack.rl import OUT_OF_BOX_REWARD, TrackingEnv, thesis_reward
from agiletrack.trajectory import Trajectory


def test_environment_passes_the_gymnasium_checker():
    check_env(TrackingEnv(), skip_render_check=True)


def test_registered_id_makes_the_environment():
    env = gym.make("agiletrack/Tracking-v0")
    obs, _ = env.reset(seed=3)
    assert obs.shape == (9,)


def test_reward_matches_eq_4_4_on_hand_worked_cases():
    z = np.zeros((1, 2))
    assert thesis_reward(z, z, z)[0] == 0.0  # perfect tracking: the maximum, zero
    # 4 cm of x error alone: 2 (exp(-0.027 * 4) - 1)
    r = thesis_reward(np.array([[0.04, 0.0]]), z, z)[0]
    assert r == pytest.approx(2 * (math.exp(-0.108) - 1), rel=1e-12)
    # 50 cm/s of vy error and 600 deg/s of action change
    r = thesis_reward(z, np.array([[0.0, -0.5]]), np.array([[math.radians(600.0), 0.0]]))[0]
    assert r == pytest.approx(2 * (math.exp(-0.0085 * 50) - 1) + 2 * (math.exp(-4 * 600) - 1))
    # never positive, as printed
    rng = np.random.Generator(np.random.PCG64(0))
    assert np.all(thesis_reward(rng.normal(size=(100, 2)), rng.normal(size=(100, 2)),
                                rng.normal(size=(100, 2))) <= 0)


def test_leaving_the_box_gives_minus_100_and_terminates():
    env = TrackingEnv()
    # a reference hugging the x = 0 wall: full pitch backwards leaves the box
    cp = np.tile([0.05, 2.0, 1.0], (6, 1))
    traj = Trajectory(np.r_[np.zeros(6), np.full(6, 5.0)], cp)
    env.reset(seed=0, options={"trajectory": traj})
    for _ in range(200):
        _obs, reward, terminated, truncated, info = env.step(np.array([0.0, -1.0]))
        if terminated:
            break
    assert terminated and not truncated and reward == OUT_OF_BOX_REWARD
    assert info["out_of_bounds"]


def test_the_trajectory_end_truncates():
    env = TrackingEnv()
    cp = np.tile([2.0, 2.0, 1.0], (6, 1))
    traj = Trajectory(np.r_[np.zeros(6), np.full(6, 0.5)], cp)
    env.reset(seed=0, options={"trajectory": traj})
    for k in range(50):
        _, reward, terminated, truncated, _ = env.step(np.zeros(2))
        assert not terminated
        if truncated:
            break
    assert truncated and k + 1 == 50
    assert reward == pytest.approx(0.0, abs=1e-6)  # hovering exactly on the reference


def test_same_seed_same_episode():
    a, b = TrackingEnv(), TrackingEnv()
    oa, ia = a.reset(seed=11)
    ob, ib = b.reset(seed=11)
    assert ia == ib and np.array_equal(oa, ob)
    act = np.array([0.3, -0.2], dtype=np.float32)
    assert np.array_equal(a.step(act)[0], b.step(act)[0])
