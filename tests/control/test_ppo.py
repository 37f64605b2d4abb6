"""The ppo controller: numpy policy files (format, validation) and closed-loop use."""

import itertools
import json

import numpy as np
import pytest
from helpers import cli_error_line, run_cli

from agiletrack.control.ppo import (
    DEFAULT_SHIELD,
    POLICY_FORMAT,
    MLPPolicy,
    PolicyError,
    PPOController,
)
from agiletrack.experiments.runner import run_batch
from agiletrack.learning.env import ACTION_SCALE_DEG, TrackingEnv
from agiletrack.reference.trajectory import thesis_trajectory


def random_policy(observation="feedforward", seed=0, scale=0.1):
    rng = np.random.Generator(np.random.PCG64(seed))
    d = 18 if observation == "feedforward" else 9
    sizes = [d, 8, 8, 2]
    weights = [(scale * rng.normal(size=(b, a)), scale * rng.normal(size=b))
               for a, b in itertools.pairwise(sizes)]
    manifest = {"format": POLICY_FORMAT, "observation": observation, "activation": "tanh",
                "action_scale_deg": ACTION_SCALE_DEG, "n_layers": 3}
    return MLPPolicy(weights, manifest)


def test_policy_file_round_trip_loads_without_pickle(tmp_path):
    pol = random_policy()
    pol.save(tmp_path / "p.npz")
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        assert set(z.files) == {"manifest", "w0", "b0", "w1", "b1", "w2", "b2"}
    back = MLPPolicy.load(tmp_path / "p.npz")
    obs = np.random.Generator(np.random.PCG64(1)).normal(size=(5, 18))
    assert np.array_equal(back(obs), pol(obs))


def test_policy_output_is_the_clipped_affine_tanh_network():
    pol = random_policy(scale=2.0)
    x = np.random.Generator(np.random.PCG64(2)).normal(size=(7, 18))
    (w0, b0), (w1, b1), (w2, b2) = pol.weights
    want = np.clip(np.tanh(np.tanh(x @ w0.T + b0) @ w1.T + b1) @ w2.T + b2, -1, 1)
    assert np.allclose(pol(x), want, rtol=0, atol=1e-12)
    assert np.all(np.abs(pol(x)) <= 1)


@pytest.mark.parametrize("mutate, match", [
    (lambda a: a.pop("manifest"), "manifest: missing"),
    (lambda a: a.__setitem__("manifest", np.array("{")), "manifest: not valid JSON"),
    (lambda a: a.pop("w1"), "w1: missing"),
    (lambda a: a.__setitem__("w0", np.zeros((8, 5))), "w0: shape"),
    (lambda a: a.__setitem__("b2", np.array([np.nan, 0.0])), "b2: not finite"),
    # finite but overflowing: +-1e308 made NaN actions that crashed the vehicle
    (lambda a: a.__setitem__("w1", np.full((8, 8), 1e308)), r"w1: \|value\| up to 1e\+308, "
                                                            "over the 1000 allowed"),
    (lambda a: a.__setitem__("b0", np.full(8, -2e3)), "b0: .*over the 1000 allowed"),
    (lambda a: a.update(w0=np.zeros((600, 18)), b0=np.zeros(600), w1=np.zeros((8, 600))),
     "w0: 600 outputs, over the 512"),
    (lambda a: a["manifest"].__setitem__((), json.dumps({**json.loads(str(a["manifest"])),
                                                         "n_layers": 9})),
     r"n_layers: must be an integer in \[1, 8\]"),
])
def test_a_damaged_policy_file_is_one_clear_error(tmp_path, mutate, match):
    pol = random_policy()
    arrays = {"manifest": np.array(json.dumps(pol.manifest))}
    for j, (w, b) in enumerate(pol.weights):
        arrays[f"w{j}"], arrays[f"b{j}"] = w, b
    mutate(arrays)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(PolicyError, match=match):
        MLPPolicy.load(tmp_path / "bad.npz")


def test_missing_or_non_npz_policy_is_one_clear_error(tmp_path):
    with pytest.raises(PolicyError, match="file: not found"):
        MLPPolicy.load(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"\x80\x04junk")
    with pytest.raises(PolicyError, match=r"not a readable \.npz"):
        MLPPolicy.load(tmp_path / "junk.npz")


def test_a_pickled_object_array_is_refused(tmp_path):
    pol = random_policy()
    arrays = {"manifest": np.array(json.dumps(pol.manifest))}
    for j, (w, b) in enumerate(pol.weights):
        arrays[f"w{j}"], arrays[f"b{j}"] = w, b
    arrays["w0"] = np.array([object()], dtype=object)
    np.savez(tmp_path / "pickled.npz", **arrays)
    with pytest.raises(PolicyError, match="w0: holds Python objects"):
        MLPPolicy.load(tmp_path / "pickled.npz")


def test_an_oversized_policy_is_refused_before_it_is_read(tmp_path, monkeypatch):
    """A 649 kB policy with a 10^6-wide layer took 1.5 GB: sizes are checked from the
    file and the .npy headers before any array is read (a header may claim more than
    the file holds, as a compressed array does)."""
    import zipfile

    from agiletrack.control import ppo
    pol = random_policy()
    pol.save(tmp_path / "p.npz")
    with zipfile.ZipFile(tmp_path / "p.npz", "a") as z, z.open("w9.npy", "w") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (1_000_000, 64)})
    with pytest.raises(PolicyError, match="w9: arrays of over 33554432 bytes"):
        MLPPolicy.load(tmp_path / "p.npz")
    pol.save(tmp_path / "q.npz")
    monkeypatch.setattr(ppo, "POLICY_MAX_FILE_BYTES", 1000)
    with pytest.raises(PolicyError, match=r"file: \d+ bytes, over the 1000"):
        MLPPolicy.load(tmp_path / "q.npz")


def test_a_non_finite_action_flies_level_and_is_counted():
    """A NaN in the state (so in the observation) gives a NaN action: that vehicle
    flies the altitude hold's level command instead, the other its policy's."""
    from agiletrack.control.base import Reference
    from agiletrack.core.sim import SimConfig, Simulator
    trajs = [thesis_trajectory(1), thesis_trajectory(2), thesis_trajectory(3)]
    samples = np.concatenate([t.evaluate_all(0.0) for t in trajs])
    for shield in (None, DEFAULT_SHIELD):  # ppo-raw and ppo
        ctrl = PPOController(random_policy(scale=1.0), shield=shield)
        ctrl.reset(3, SimConfig(), trajs)
        state = Simulator(3, SimConfig(), seed=0).state.copy()
        state[:, 0:3] = samples[:, 0]
        state[1, 3] = np.nan  # vx of vehicle 1: the policy's action is NaN
        state[2, 2] = np.nan  # z of vehicle 2: the altitude hold's thrust is NaN too
        for _ in range(2):
            sp = ctrl(state, Reference.from_samples(0.0, samples, np.zeros(3)))
            assert np.all(np.isfinite(sp))
            assert np.all(sp[1:, :3] == 0.0) and np.any(sp[0, :2] != 0.0)
        assert sp[2, 3] > 0  # hover thrust
        assert ctrl.fallback_steps.tolist() == [0, 2, 2]
        assert np.all(np.isfinite(ctrl._hold.integral_m_s))


@pytest.mark.parametrize("observation", ["thesis", "feedforward"])
def test_controller_sees_exactly_what_the_environment_sees(observation):
    """Closed loop through run_batch == the same policy stepping TrackingEnv."""
    pol = random_policy(observation, seed=5)
    traj = thesis_trajectory(10001)
    env = TrackingEnv(observation=observation)
    obs, _ = env.reset(seed=0, options={"trajectory": traj})
    states = []
    for _ in range(120):
        obs, _, term, trunc, _ = env.step(pol(obs[None, :].astype(np.float64))[0])
        states.append(env._core.state[0].copy())
        if term or trunc:
            break
    ctrl = PPOController(pol, shield=None)  # the environment has no shield
    res = run_batch(ctrl, [traj], record=[0])
    flown = res.recording["state"][1:len(states) + 1, 0]
    # the env's observation is float32, the controller's float64 before the net
    assert np.max(np.abs(flown[:, 0:3] - np.array(states)[:, 0:3])) < 1e-4


def test_shipped_policy_loads_and_flies_the_suite_start():
    ctrl = PPOController()
    assert ctrl.policy.manifest["format"] == POLICY_FORMAT
    res = run_batch(ctrl, [thesis_trajectory(s) for s in range(4)])
    s = res.summary()
    assert s["crashed"] == 0 and s["out_of_bounds"] == 0
    assert s["rms"]["x_cm"] < 10 and s["rms"]["y_cm"] < 10


@pytest.mark.e2e
def test_cli_bad_policy_is_one_line_and_nonzero(tmp_path):
    traj = tmp_path / "t.json"
    thesis_trajectory(3).save(traj)
    (tmp_path / "bad.npz").write_text("nope")
    r = run_cli("track", "--trajectory", traj, "--controller", "ppo", "--policy",
                tmp_path / "bad.npz", "--out", tmp_path / "o", "--no-figure")
    assert "bad.npz" in cli_error_line(r, code=2)
    assert not (tmp_path / "o" / "metrics.json").exists()
    r = run_cli("track", "--trajectory", traj, "--controller", "lqi", "--policy",
                tmp_path / "bad.npz", "--out", tmp_path / "o")
    assert "only the ppo and ppo-raw controllers take a policy" in cli_error_line(r, code=2)



def test_ppo_nominal_flies_the_policy_trained_on_the_nominal_plant():
    from agiletrack.control import make_controller
    from agiletrack.control.ppo import shipped_policy_path
    nominal = make_controller("ppo-nominal")
    assert nominal.name == "ppo-nominal"
    # the nominal policy's record predates the plant field: trained on the nominal plant
    assert "plant" not in nominal.policy.manifest["training"]
    assert shipped_policy_path(nominal=True).name == "ppo_tracking_nominal.npz"
    # current: ppo flies the policy trained under the domain, ppo-nominal the nominal one
    assert shipped_policy_path("current", nominal=True).name == "ppo_tracking_current.npz"
    assert shipped_policy_path("current").name == "ppo_tracking_current_realistic.npz"
    cur = MLPPolicy.load(shipped_policy_path("current"))
    assert cur.manifest["plant"] == "realistic" and cur.manifest["training"]["nominal_steps"] == 0
    assert "plant" not in MLPPolicy.load(shipped_policy_path("current", nominal=True)
                                         ).manifest["training"]


def test_the_shipped_policy_is_the_default_training_run_under_the_realistic_domain():
    from agiletrack.control.ppo import shipped_policy_path
    from agiletrack.learning.train import PPOTrainConfig
    pol = MLPPolicy.load(shipped_policy_path())
    assert pol.manifest["plant"] == "realistic"
    assert pol.manifest["training"]["plant"]["name"] == "realistic"
    # every field of its record is the default configuration's (the command reproduces it);
    # it was trained before the vehicle field, which reads back as the cf21
    default = json.loads(json.dumps(PPOTrainConfig().to_dict()))
    assert pol.manifest["training"] == {k: v for k, v in default.items() if k != "vehicle"}
    assert PPOTrainConfig.from_dict(pol.manifest["training"]) == PPOTrainConfig()
    nominal = MLPPolicy.load(shipped_policy_path(nominal=True))
    assert nominal.weights[0][0].tobytes() != pol.weights[0][0].tobytes()


def test_the_brushless_policy_is_its_default_training_run():
    from agiletrack.control.ppo import PPOController, shipped_policy_path
    from agiletrack.core.errors import ConfigError
    from agiletrack.learning.train import PPOTrainConfig
    path = shipped_policy_path("current", vehicle="cf21-brushless")
    pol = MLPPolicy.load(path)
    assert pol.manifest["vehicle"] == "cf21-brushless" and pol.manifest["firmware"] == "current"
    assert pol.manifest["plant"] == "realistic"
    # `agiletrack train ppo --vehicle cf21-brushless`: the domain from the first step
    assert PPOTrainConfig.from_dict(pol.manifest["training"]) == \
        PPOTrainConfig(vehicle="cf21-brushless")
    with pytest.raises(ConfigError, match="no policy is shipped for the cf21-brushless on thesis"):
        shipped_policy_path("thesis", vehicle="cf21-brushless")
    from agiletrack.core.params import CRAZYFLIE_BRUSHLESS
    from agiletrack.core.sim import SimConfig
    from agiletrack.reference.suites import thesis_trajectory
    ctrl = PPOController()
    ctrl.model_params = CRAZYFLIE_BRUSHLESS
    ctrl.reset(1, SimConfig(params=CRAZYFLIE_BRUSHLESS), [thesis_trajectory(0)])
    assert ctrl.policy.manifest == pol.manifest  # the shipped one of the vehicle flown
