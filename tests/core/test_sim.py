"""The batched simulator: determinism, batch equivalence, hover, ground, configuration."""

import numpy as np
import pytest

from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.sim import PARALLEL_MIN_BATCH, ExitStatus, SimConfig, Simulator

HOVER = CRAZYFLIE.hover_pwm


def random_setpoints(n, steps, seed):
    rng = np.random.Generator(np.random.PCG64(seed))
    sp = np.zeros((steps, n, 4))
    sp[:, :, 0:2] = rng.uniform(-15, 15, (steps, n, 2))
    sp[:, :, 2] = rng.uniform(-60, 60, (steps, n))
    sp[:, :, 3] = HOVER + rng.uniform(-3000, 3000, (steps, n))
    return sp


def test_batch_equals_each_vehicle_alone_bit_for_bit():
    n, steps = 3 * PARALLEL_MIN_BATCH + 1, 150  # parallel kernel for the batch
    sps = random_setpoints(n, steps, 1)
    batch = Simulator(n)
    start = np.zeros((n, 3))
    start[:, 2] = np.linspace(1.0, 2.0, n)
    batch.reset(start)
    for k in range(steps):
        batch.step(sps[k])
    for i in (0, 5, n - 1):
        one = Simulator(1)  # serial kernel
        one.reset(start[i:i + 1])
        for k in range(steps):
            one.step(sps[k, i:i + 1])
        assert np.array_equal(one.state[0], batch.state[i])
        assert np.array_equal(one.motor_pwm[0], batch.motor_pwm[i])


def test_deterministic_across_runs():
    sps = random_setpoints(16, 100, 2)
    finals = []
    for _ in range(2):
        sim = Simulator(16)
        for k in range(100):
            sim.step(sps[k])
        finals.append(sim.state.copy())
    assert np.array_equal(finals[0], finals[1])


def test_hover_setpoint_holds_position_for_10_s():
    sim = Simulator(1)
    sp = np.array([[0.0, 0.0, 0.0, HOVER]])
    worst = 0.0
    for _ in range(1000):
        obs = sim.step(sp)
        worst = max(worst, np.linalg.norm(obs[0, :3] - [0, 0, 1]))
    assert worst < 1e-3


def test_hard_ground_contact_is_a_crash_and_freezes():
    sim = Simulator(2)
    start = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.002]])
    sim.reset(start)
    sp = np.zeros((2, 4))
    for _ in range(100):
        sim.step(sp)
    assert sim.status[0] == ExitStatus.CRASHED
    assert sim.status[1] == ExitStatus.FLYING  # a 2 mm drop is a landing
    assert sim.state[0, 2] == 0.0 and sim.state[1, 2] == 0.0
    frozen = sim.state[0].copy()
    for _ in range(30):
        sim.step(np.array([[0.0, 0.0, 0.0, 60000.0]] * 2))
    assert np.array_equal(sim.state[0], frozen)
    assert sim.state[1, 2] > 0.0  # the landed one takes off again


def test_observation_noise_is_seeded_and_off_by_default():
    sim = Simulator(4)
    assert np.array_equal(sim.observe(), sim.state)
    cfg = SimConfig(position_noise_m=0.01)
    a = Simulator(4, cfg, seed=5).observe()
    b = Simulator(4, cfg, seed=5).observe()
    c = Simulator(4, cfg, seed=6).observe()
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 0 < np.std(a[:, :3] - Simulator(4).state[:, :3]) < 0.05


def test_latency_delays_setpoints_by_whole_periods():
    sp = np.array([[10.0, 0.0, 0.0, HOVER]])
    late = Simulator(1, SimConfig(latency_steps=2))
    now = Simulator(1)
    late.step(sp)
    late.step(sp)
    assert late.state[0, 6] == 0.0  # nothing applied yet
    late.step(sp)
    now.step(sp)
    assert np.array_equal(late.state[0], now.state[0])


@pytest.mark.parametrize("kwargs, field", [
    ({"physics_hz": 600}, "physics_hz"),
    ({"physics_hz": 250}, "physics_hz"),
    ({"control_hz": 300}, "control_hz"),
    ({"latency_steps": -1}, "latency_steps"),
    ({"position_noise_m": float("nan")}, "position_noise_m"),
    ({"physics_hz": 500.0}, "physics_hz"),
])
def test_invalid_config_fails_early_with_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SimConfig(**kwargs)


def test_invalid_shapes_are_refused():
    with pytest.raises(ValueError, match="vehicles"):
        Simulator(0)
    sim = Simulator(2)
    with pytest.raises(ValueError, match="setpoint"):
        sim.step(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="position_m"):
        sim.reset(np.zeros((2, 2)))
