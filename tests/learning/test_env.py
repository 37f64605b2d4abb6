"""The thesis's RL environment (§4): Gymnasium contract, reward Eq. 4.4, episode end."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agiletrack.learning.env import OUT_OF_BOX_REWARD, TrackingEnv, thesis_reward
from agiletrack.reference.trajectory import Trajectory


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
    for k in range(50):  # noqa: B007  (k is the step count checked after the loop)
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


# ---------------------------------------------------------------- variants, vector env
from agiletrack.core.sim import Simulator
from agiletrack.learning.env import (
    ACTION_SCALE_DEG,
    BOX_CENTRE_XY_M,
    FF_SCALE,
    TRAIN_SEED_MIN,
    WALL_SCALE_M,
    TrackingVectorEnv,
    corrected_reward,
    lookahead_steps,
)


def test_feedforward_variant_passes_the_checker():
    check_env(TrackingEnv(observation="feedforward", reward="corrected", pool_size=4),
              skip_render_check=True)


def test_corrected_reward_is_the_printed_one_plus_ten_and_positive():
    z = np.zeros((1, 2))
    assert corrected_reward(z, z, z)[0] == 10.0  # perfect tracking: the maximum
    r = corrected_reward(np.array([[0.04, 0.0]]), z, z)[0]  # 4 cm of x error alone
    assert r == pytest.approx(10 + 2 * (math.exp(-0.108) - 1), rel=1e-12)
    rng = np.random.Generator(np.random.PCG64(1))
    p, v, a = rng.normal(size=(50, 2)), rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    # one kernel: the corrected reward is the printed one plus ten, to the bit
    assert np.array_equal(corrected_reward(p, v, a), thesis_reward(p, v, a) + 10.0)
    assert np.all(corrected_reward(p, v, a) >= 0)


def test_tracking_reward_ignores_the_action_change_and_pays_no_hold_bonus():
    from agiletrack.learning.env import tracking_reward
    z = np.zeros((1, 2))
    assert tracking_reward(z, z, z)[0] == 8.0  # the four tracking terms at their maximum
    # the corrected reward pays 2 for an action that does not change at all (one held
    # past the clip): the tracking reward pays the same for any action change
    held, moved = z, np.array([[0.5, -0.2]])
    e = np.array([[0.03, -0.01]])
    assert corrected_reward(e, e, held)[0] - corrected_reward(e, e, moved)[0] > 1.99
    assert tracking_reward(e, e, held)[0] == tracking_reward(e, e, moved)[0]
    # ... which is the corrected reward less its fifth term (here e^-123, nothing)
    assert tracking_reward(e, e, held)[0] == pytest.approx(
        corrected_reward(e, e, moved)[0], abs=1e-12)


def test_the_printed_and_corrected_rewards_keep_their_bits():
    """The reward kernel got a third mode (tracking); the other two must give the bits
    they gave before it (hashes taken with that kernel), so the policies trained on them
    and their records stay reproducible."""
    import hashlib
    rng = np.random.Generator(np.random.PCG64(2026))
    p, v = rng.normal(scale=0.05, size=(4000, 2)), rng.normal(scale=0.2, size=(4000, 2))
    a = rng.normal(scale=0.02, size=(4000, 2))
    a[::7] = 0.0  # unchanged actions: the fifth term's bonus
    for fn, want in ((thesis_reward, "1ef16f9c684af17f"), (corrected_reward, "02468ec1ca88ee78")):
        assert hashlib.sha256(fn(p, v, a).tobytes()).hexdigest()[:16] == want


def test_reward_functions_are_the_step_kernel_looped():
    from agiletrack.learning.env import ALPHA, corrected_reward, step_reward, tracking_reward
    rng = np.random.Generator(np.random.PCG64(8))
    p, v, a = rng.normal(size=(3000, 2)), rng.normal(size=(3000, 2)), rng.normal(size=(3000, 2))
    for mode, fn in ((0, thesis_reward), (1, corrected_reward), (2, tracking_reward)):
        want = [step_reward(*p[i], *v[i], *a[i], mode, ALPHA) for i in range(3000)]
        assert np.array_equal(fn(p, v, a).view(np.uint64), np.array(want).view(np.uint64))
    with pytest.raises(ValueError, match="reward"):
        thesis_reward(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)))


def test_unknown_variants_fail_at_construction():
    with pytest.raises(ValueError, match="observation: unknown variant 'nope'"):
        TrackingEnv(observation="nope")
    with pytest.raises(ValueError, match="reward: unknown variant"):
        TrackingVectorEnv(2, reward="nope")
    with pytest.raises(ValueError, match="num_envs"):
        TrackingVectorEnv(0)


def test_training_trajectories_avoid_the_suite_and_validation_seeds():
    env = TrackingEnv()
    for s in range(5):
        _, info = env.reset(seed=s)
        assert info["trajectory_seed"] >= TRAIN_SEED_MIN


@pytest.mark.parametrize("observation", ["thesis", "feedforward"])
def test_vector_vehicle_k_equals_the_single_env_with_seed_plus_k(observation):
    n, seed = 4, 21
    venv = TrackingVectorEnv(n, observation=observation, reward="corrected", pool_size=6)
    singles = [TrackingEnv(observation=observation, reward="corrected", pool_size=6)
               for _ in range(n)]
    ov, iv = venv.reset(seed=seed)
    for k, e in enumerate(singles):
        o, info = e.reset(seed=seed + k)
        assert np.array_equal(ov[k], o) and info["trajectory_seed"] == iv["trajectory_seed"][k]
    rng = np.random.Generator(np.random.PCG64(0))
    episodes = 0
    for t in range(500):
        # hard pushes in changing directions: vehicles leave the box and autoreset
        act = np.clip(rng.normal(0.0, 0.3, (n, 2)) + (0.9 if (t // 120) % 2 else -0.9), -1, 1)
        act = act.astype(np.float32)
        ov, rv, tv, trv, info = venv.step(act)
        for k, e in enumerate(singles):
            o, r, te, tr, _ = e.step(act[k])
            if te or tr:
                episodes += 1
                assert info["_final_obs"][k] and np.array_equal(info["final_obs"][k], o)
                o, _ = e.reset()
            assert np.array_equal(ov[k], o), (t, k)
            assert r == rv[k] and te == tv[k] and tr == trv[k]
    assert episodes >= n  # the comparison crossed autoresets


def test_vector_env_contract():
    venv = TrackingVectorEnv(3, observation="feedforward", pool_size=3)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, 18) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs)
    obs, rew, term, trunc, _ = venv.step(venv.action_space.sample())
    assert rew.shape == term.shape == trunc.shape == (3,)
    from agiletrack.learning.env import observation_layout
    assert len(observation_layout("feedforward")) == obs.shape[1]
    assert len(observation_layout("thesis")) == TrackingEnv().observation_space.shape[0]


def test_environment_state_round_trip_continues_exactly():
    a = TrackingVectorEnv(3, observation="feedforward", reward="corrected", pool_size=5)
    a.reset(seed=4)
    act = np.full((3, 2), 0.2, dtype=np.float32)
    for _ in range(30):
        a.step(act)
    snap = a.get_state()
    b = TrackingVectorEnv(3, observation="feedforward", reward="corrected", pool_size=5)
    b.set_state(snap)
    for _ in range(200):
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb)


def test_simulator_vehicle_reset_mid_run_equals_a_fresh_simulator():
    # vehicle 1 reset after an odd number of ticks is in the fresh firmware phase
    sim = Simulator(2)
    fresh = Simulator(1)
    sp = np.array([[5.0, -3.0, 10.0, 47000.0]] * 2)
    for _ in range(3):
        sim.step(sp)
    sim.reset_vehicles([1], np.array([[1.0, 2.0, 1.0]]))
    fresh.reset(np.array([[1.0, 2.0, 1.0]]))
    for _ in range(40):
        x = sim.step(sp)
        y = fresh.step(sp[:1])
        assert np.array_equal(x[1], y[0])


def numpy_observation(observation, state, now, ahead, a1, a2):
    """The observation layouts of agiletrack.learning.env's module doc, written out in numpy."""
    ep = now[:, 0, 0:2] - state[:, 0:2]
    ev = now[:, 1, 0:2] - state[:, 3:5]
    if observation == "thesis":
        return np.concatenate([ep, ev, a1 - a2, state[:, 0:3]], axis=1).astype(np.float32)
    c, s = np.cos(state[:, 8]), np.sin(state[:, 8])

    def yaw_frame(v):
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)

    feats = np.concatenate(
        [yaw_frame(ep), yaw_frame(ev), yaw_frame(now[:, 2])]
        + [yaw_frame(ahead[:, j]) for j in range(ahead.shape[1])]
        + [state[:, 6:8], state[:, 9:11], a1 / math.radians(ACTION_SCALE_DEG),
           state[:, 0:2] - BOX_CENTRE_XY_M], axis=1)
    out = feats / FF_SCALE
    if observation == "feedforward-wall":  # distance to the nearer wall per axis, capped
        d = np.minimum(state[:, 0:2] - 0.0, 4.0 - state[:, 0:2])
        out = np.concatenate([out, np.minimum(d / WALL_SCALE_M, 1.0)], axis=1)
    return out.astype(np.float32)


@pytest.mark.parametrize("observation, reward", [("feedforward", "corrected"),
                                                 ("feedforward", "tracking"),
                                                 ("feedforward-wall", "corrected"),
                                                 ("thesis", "thesis")])
def test_compiled_step_equals_the_numpy_reference_functions(observation, reward):
    """The environment's compiled observation / reward / setpoint loops against the
    module doc's layouts in numpy, the reward functions and AltitudeHold +
    from_attitude_altitude: the same kernels, so the same bits."""
    from agiletrack.core.setpoints import AltitudeHold, from_attitude_altitude
    venv = TrackingVectorEnv(8, observation=observation, reward=reward, pool_size=8)
    venv.reset(seed=2)
    c = venv._core
    hold = AltitudeHold(8, dt_s=c.config.control_dt_s)
    from agiletrack.learning.env import tracking_reward
    fn = {"thesis": thesis_reward, "corrected": corrected_reward,
          "tracking": tracking_reward}[reward]
    rng = np.random.Generator(np.random.PCG64(5))
    rows = np.arange(8)
    for _ in range(150):
        now = c.table[rows, c.k]
        ahead = np.stack([c.table[rows, c.k + a, 2] for a in lookahead_steps(0.01)], axis=1)
        assert np.array_equal(c.observe(), numpy_observation(observation, c.state, now, ahead,
                                                             c.a1, c.a2))
        act = rng.uniform(-0.4, 0.4, (8, 2))
        a = np.clip(act, -1, 1) * c.scale_rad
        sp_ref = from_attitude_altitude(a[:, 0], a[:, 1], c.state, hold, now[:, 0, 2],
                                        now[:, 1, 2], now[:, 2, 2])
        a1_before = c.a1.copy()
        _, rew, term, _, _ = venv.step(act)
        assert np.array_equal(c.sim.setpoint, sp_ref)
        now = c.table[rows, np.minimum(c.k, c.table.shape[1] - 1)]
        want = fn(now[:, 0, 0:2] - c.state[:, 0:2], now[:, 1, 0:2] - c.state[:, 3:5],
                  (c.a1 - a1_before) / c.config.control_dt_s)
        ok = ~term & (c.k > 0)  # vehicles that did not just reset
        assert np.array_equal(rew[ok], want[ok])


def test_box_margin_ends_episodes_inside_the_thesis_box():
    cp = np.tile([0.03, 2.0, 1.0], (6, 1))  # hovering 3 cm from the x = 0 wall
    traj = Trajectory(np.r_[np.zeros(6), np.full(6, 2.0)], cp)
    for margin, ends in ((0.0, False), (0.05, True)):
        env = TrackingEnv(box_margin_m=margin)
        env.reset(seed=0, options={"trajectory": traj})
        _, reward, terminated, _, info = env.step(np.zeros(2))
        assert terminated == ends and info["out_of_bounds"] == ends
        assert (reward == OUT_OF_BOX_REWARD) == ends
    with pytest.raises(ValueError, match="box_margin_m"):
        TrackingVectorEnv(2, box_margin_m=-1.0)


def test_wall_observation_sees_millimetres_at_a_wall():
    env = TrackingEnv(observation="feedforward-wall", reward="corrected")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (20,) and env.observation_space.contains(obs)
    c = env._core
    for x, want in ((0.002, 0.002 / WALL_SCALE_M), (3.99, 0.01 / WALL_SCALE_M), (2.0, 1.0)):
        c.state[0, 0] = x
        assert abs(c.observe()[0, 18] - want) < 1e-6
    from agiletrack.learning.env import observation_layout
    assert observation_layout("feedforward-wall")[-2:] == ["x_wall_m/0.05", "y_wall_m/0.05"]


def test_training_trajectories_wall_fraction():
    from agiletrack.learning.env import WALL_STOP_TRAIN_MAX_M, training_trajectory
    from agiletrack.reference.trajectory import thesis_trajectory
    seeds = range(1_000_000, 1_000_040)
    for s in seeds[:5]:  # no wall share: exactly the thesis trajectory
        assert np.array_equal(training_trajectory(s).control_points_m,
                              thesis_trajectory(s).control_points_m)
    moved = 0
    for s in seeds:
        a, b = training_trajectory(s, 1.0), training_trajectory(s, 1.0)
        assert np.array_equal(a.control_points_m, b.control_points_m)  # fixed per seed
        shift = a.control_points_m - thesis_trajectory(s).control_points_m
        if np.any(shift):
            moved += 1
            end = a.control_points_m[-1, :2]
            assert 0.0 < end.min() <= WALL_STOP_TRAIN_MAX_M
    assert 5 <= moved < len(seeds)  # only where the end is the lowest point on its axis


def test_wall_penalty_hand_worked():
    """corrected reward with zero errors is 10; 4 mm from x = 0 with wall_penalty 20 it
    loses 20 (1 - 0.4)^2 = 7.2; a wall farther than 1 cm costs nothing."""
    from agiletrack.learning.env import ALPHA, THESIS_BOX_M, WALL_PENALTY_DIST_M, _reward_row
    state = np.zeros((3, 12))
    state[:, 0:3] = [[0.004, 2.0, 1.0], [2.0, 3.995, 1.0], [2.0, 2.0, 1.0]]
    table = np.zeros((3, 1, 3, 3))
    table[:, 0, 0] = state[:, 0:3]
    rew, out = np.empty(3), np.empty(3, dtype=np.bool_)
    args = (True, state, table, np.zeros(3, np.int64), np.zeros((3, 2)), np.zeros((3, 2)), 0.01,
            ALPHA)
    for w, want in ((20.0, [10.0 - 7.2, 10.0 - 20.0 * 0.5 ** 2, 10.0]), (0.0, [10.0] * 3)):
        for i in range(3):
            _reward_row(i, *args, w, WALL_PENALTY_DIST_M, THESIS_BOX_M, rew, out)
        assert np.allclose(rew, want) and not out.any()


def test_threaded_and_serial_environments_give_the_same_bits():
    """The two-pass step threaded (the simulator's prange and the env rows) equals
    the one-thread step, across autoresets."""
    envs = [TrackingVectorEnv(16, observation=obs, reward="corrected", pool_size=8,
                              parallel=par) for par in (False, True) for obs in
            ("feedforward", "feedforward-wall")]
    outs = [e.reset(seed=7)[0] for e in envs]
    assert np.array_equal(outs[0], outs[2]) and np.array_equal(outs[1], outs[3])
    rng = np.random.Generator(np.random.PCG64(1))
    ended = 0
    for _ in range(700):  # past the first episode ends
        act = rng.uniform(-0.5, 0.5, (16, 2)).astype(np.float32)
        res = [e.step(act) for e in envs]
        for a, b in ((res[0], res[2]), (res[1], res[3])):
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
            assert np.array_equal(a[2], b[2]) and np.array_equal(a[3], b[3])
        ended += int(np.sum(res[0][2] | res[0][3]))
    assert ended > 0  # autoresets were crossed


def test_observe_table_checks_rows_and_out():
    from agiletrack.learning.env import observe_table
    venv = TrackingVectorEnv(2, observation="feedforward", pool_size=2)
    venv.reset(seed=0)
    c = venv._core
    args = (c.obs_mode, c.state, c.table, c.k, c.a1, c.a2, 0.01)
    with pytest.raises(ValueError, match="rows needs"):
        observe_table(*args, rows=[0])
    out = np.zeros((2, 18), dtype=np.float32)
    with pytest.raises(ValueError, match=r"0\.\.1"):
        observe_table(*args, rows=[2], out=out)
    with pytest.raises(ValueError, match="float32"):
        observe_table(*args, out=np.zeros((2, 18)))
    assert np.array_equal(observe_table(*args, rows=[1], out=out)[1], observe_table(*args)[1])


# ---------------------------------------------------------------- domain randomisation
import dataclasses

from agiletrack.core.plant import REALISTIC, PlantModel
from agiletrack.core.sim import SimConfig
from agiletrack.learning.env import PLANT_SEED

# the realistic domain with one fixed latency: every simulator's radio queue alike
DOMAIN = dataclasses.replace(REALISTIC, latency_s=0.012)


def test_domain_vector_vehicle_k_equals_the_single_env_with_seed_plus_k():
    """Per-episode plants and counter-based sensing: vehicle k of a batch, across its
    autoresets, is the single environment seeded seed + k (a reset mid-batch leaves
    the other vehicles' sensing filters as they were)."""
    n, seed, cfg = 3, 5, SimConfig(plant=DOMAIN)
    venv = TrackingVectorEnv(n, cfg, observation="feedforward", reward="corrected",
                             pool_size=6)
    singles = [TrackingEnv(cfg, observation="feedforward", reward="corrected", pool_size=6)
               for _ in range(n)]
    ov, _ = venv.reset(seed=seed)
    for k, e in enumerate(singles):
        assert np.array_equal(ov[k], e.reset(seed=seed + k)[0])
    rng = np.random.Generator(np.random.PCG64(1))
    episodes = 0
    for t in range(400):
        act = np.clip(rng.normal(0.0, 0.3, (n, 2)) + (0.9 if (t // 100) % 2 else -0.9), -1, 1)
        act = act.astype(np.float32)
        ov, rv, tv, trv, _ = venv.step(act)
        for k, e in enumerate(singles):
            o, r, te, tr, _ = e.step(act[k])
            if te or tr:
                episodes += 1
                o, _ = e.reset()
            assert np.array_equal(ov[k], o), (t, k)
            assert r == rv[k] and te == tv[k] and tr == trv[k]
    assert episodes >= n


def test_each_episode_draws_a_fresh_plant_from_the_vehicles_generator():
    cfg = SimConfig(plant=REALISTIC)
    venv = TrackingVectorEnv(2, cfg, observation="feedforward", reward="corrected", pool_size=4)
    venv.reset(seed=3)
    core = venv._core
    draw = core.sim.plant.draw
    ids0 = core.plant_id.copy()
    assert np.array_equal(draw.ids, ids0) and ids0[0] != ids0[1]
    mass0 = draw["added_mass_kg"].copy()
    want = REALISTIC.draw(2, PLANT_SEED, ids0)
    assert np.array_equal(mass0, want["added_mass_kg"])
    assert np.array_equal(draw.motor_lag, want.motor_lag)
    push = np.array([[1.0, 0.0], [0.0, 0.0]], dtype=np.float32)  # vehicle 0 leaves the box
    for _ in range(400):
        _, _, term, _, _ = venv.step(push)
        if term[0]:
            break
    assert term[0]
    assert core.plant_id[0] != ids0[0] and core.plant_id[1] == ids0[1]
    assert draw["added_mass_kg"][0] != mass0[0] and draw["added_mass_kg"][1] == mass0[1]
    # the same seed: the same plants
    again = TrackingVectorEnv(2, cfg, observation="feedforward", reward="corrected",
                              pool_size=4)
    again.reset(seed=3)
    assert np.array_equal(again._core.plant_id, ids0)


def test_nominal_environment_draws_no_plant():
    venv = TrackingVectorEnv(2, observation="feedforward", reward="corrected", pool_size=4)
    venv.reset(seed=3)
    assert venv._core.sim.plant is None and not venv._core.plant_id.any()


def test_reward_and_box_read_the_true_state_the_observation_the_sensed_one():
    """15 cm of position noise 10 cm from a wall: the observation is far off (and
    often beyond the wall), the reward and the episode end are not (hovering on the
    reference)."""
    cfg = SimConfig(plant=PlantModel(position_noise_m=0.15))
    env = TrackingEnv(cfg, observation="feedforward", reward="corrected")
    cp = np.tile([2.0, 0.1, 1.0], (6, 1))  # 10 cm from the y = 0 wall
    traj = Trajectory(np.r_[np.zeros(6), np.full(6, 0.5)], cp)
    env.reset(seed=0, options={"trajectory": traj})
    errs = []
    for _ in range(49):
        obs, reward, terminated, _, _ = env.step(np.zeros(2))
        assert not terminated
        assert reward == pytest.approx(10.0, abs=1e-6)  # the true state sits on the reference
        errs.append(abs(obs[1]) * FF_SCALE[1])
    assert max(errs) > 0.1  # what the policy sees is noisy, past the wall


@pytest.mark.parametrize("plant", [REALISTIC, DOMAIN])
def test_domain_environment_state_round_trip_continues_exactly(plant):
    cfg = SimConfig(plant=plant)
    a = TrackingVectorEnv(3, cfg, observation="feedforward", reward="corrected", pool_size=5)
    a.reset(seed=4)
    rng = np.random.Generator(np.random.PCG64(2))
    for _ in range(150):  # past autoresets
        a.step(rng.uniform(-0.6, 0.6, (3, 2)).astype(np.float32))
    snap = a.get_state()
    b = TrackingVectorEnv(3, cfg, observation="feedforward", reward="corrected", pool_size=5)
    b.set_state(snap)
    for _ in range(200):
        act = rng.uniform(-0.6, 0.6, (3, 2)).astype(np.float32)
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb)
