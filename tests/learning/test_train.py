"""PPO training (agiletrack.learning.train): export equals torch, checkpoints, resume, bad files."""

import json
import shutil

import numpy as np
import pytest
from helpers import cli_error_line, run_cli

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from agiletrack.control.ppo import MLPPolicy
from agiletrack.core.plant import NOMINAL, REALISTIC, PlantModel, uniform
from agiletrack.learning.train import (
    CheckpointError,
    PPOTrainConfig,
    export_policy,
    latest_checkpoint,
    train,
)

TINY = {"total_steps": 2048, "n_envs": 8, "n_steps": 64, "n_minibatches": 2, "n_epochs": 2,
        "pool_size": 4, "eval_every_steps": 1024, "n_validation": 2, "torch_threads": 1,
        "plant": "realistic",  # domain randomisation: resume must continue it exactly
        "nominal_steps": 512}  # the curriculum's switch to the domain: at the second rollout


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    rec = train(PPOTrainConfig(**TINY), out / "a")
    return out, rec


def test_short_run_writes_checkpoints_curve_and_policies(trained):
    out, rec = trained
    a = out / "a"
    assert rec["steps"] == 2048
    assert (a / "policy.npz").is_file() and (a / "best_policy.npz").is_file()
    lines = (a / "curve.csv").read_text().splitlines()
    assert lines[0].startswith("steps,wall_s,x_cm") and len(lines) == 1 + len(rec["curve"])
    ck = latest_checkpoint(a)
    assert ck.name == "step-000000002048"
    assert json.loads((ck / "record.json").read_text())["steps"] == 2048
    pol = MLPPolicy.load(a / "policy.npz")
    assert pol.manifest["steps"] == 2048 and pol.manifest["training"]["n_envs"] == 8
    # trained under its domain, and the manifest says so
    assert pol.manifest["plant"] == "realistic"
    assert PPOTrainConfig.from_dict(pol.manifest["training"]).plant == REALISTIC
    # the last checkpoints hold the domain's environment, switched to at 512 (the one at 0,
    # the nominal one, is pruned: test_resume_before_the_curriculum_switch_continues_exactly)
    cks = sorted((a / "checkpoints").glob("step-*"))
    assert [c.name for c in cks] == ["step-000000001024", "step-000000002048"]
    with np.load(cks[-1] / "env.npz") as z:
        assert any(k.startswith("plant.draw.") for k in z.files)


def test_the_curriculum_trains_on_the_nominal_plant_first():
    cfg = PPOTrainConfig(**TINY)
    assert cfg.training_sim_config(0).plant == NOMINAL
    assert cfg.training_sim_config(511).plant == NOMINAL
    assert cfg.training_sim_config(512).plant == REALISTIC == cfg.sim_config.plant
    assert PPOTrainConfig(nominal_steps=0).training_sim_config(0).plant == REALISTIC
    # the default: 4 M nominal steps of 6 M, then the realistic domain (the shipped policy)
    assert PPOTrainConfig().training_sim_config(3_999_999).plant == NOMINAL
    assert PPOTrainConfig().training_sim_config(4_000_000).plant == REALISTIC
    with pytest.raises(ValueError, match="nominal_steps"):
        PPOTrainConfig(nominal_steps=-1)
    # a record from before the field had no curriculum
    old = {k: v for k, v in cfg.to_dict().items() if k != "nominal_steps"}
    assert PPOTrainConfig.from_dict(old).nominal_steps == 0


def test_numpy_inference_equals_the_torch_policy(trained):
    from stable_baselines3 import PPO
    out, _ = trained
    model = PPO.load(latest_checkpoint(out / "a") / "model.zip", device="cpu")
    pol = export_policy(model, PPOTrainConfig(**TINY))
    obs = np.random.Generator(np.random.PCG64(3)).normal(size=(64, 18)).astype(np.float32)
    with torch.no_grad():
        mean = model.policy.get_distribution(torch.as_tensor(obs)).distribution.mean.numpy()
    assert np.max(np.abs(pol(obs) - np.clip(mean, -1, 1))) < 1e-6
    act, _ = model.predict(obs, deterministic=True)
    assert np.max(np.abs(pol(obs) - act)) < 1e-6


class Interrupt(Exception):
    pass


def test_resume_picks_up_the_step_count_and_continues_exactly(trained, tmp_path):
    out, _ = trained

    def stop_half_way(steps, total, record):
        if steps >= 1024:
            raise Interrupt  # as Ctrl-C would, just after the checkpoint at 1024

    with pytest.raises(Interrupt):
        train(PPOTrainConfig(**TINY), tmp_path / "b", progress=stop_half_way)
    assert latest_checkpoint(tmp_path / "b").name == "step-000000001024"
    rec = train(None, tmp_path / "b", resume=True)
    assert rec["steps"] == 2048
    a = MLPPolicy.load(out / "a" / "policy.npz")
    b = MLPPolicy.load(tmp_path / "b" / "policy.npz")
    # interrupted == uninterrupted
    for (wa, ba), (wb, bb) in zip(a.weights, b.weights, strict=True):
        assert np.array_equal(wa, wb) and np.array_equal(ba, bb)


def test_resume_before_the_curriculum_switch_continues_exactly(trained, tmp_path):
    out, _ = trained

    def stop_at_once(steps, total, record):
        raise Interrupt  # just after the checkpoint at 0, before the switch at 512

    with pytest.raises(Interrupt):
        train(PPOTrainConfig(**TINY), tmp_path / "b0", progress=stop_at_once)
    ck = latest_checkpoint(tmp_path / "b0")
    assert ck.name == "step-000000000000"
    with np.load(ck / "env.npz") as z:  # the nominal environment: no plant state
        assert not any(k.startswith("plant.") for k in z.files)
    train(None, tmp_path / "b0", resume=True)  # builds it, then switches at 512
    a = MLPPolicy.load(out / "a" / "policy.npz")
    b = MLPPolicy.load(tmp_path / "b0" / "policy.npz")
    for (wa, ba), (wb, bb) in zip(a.weights, b.weights, strict=True):
        assert np.array_equal(wa, wb) and np.array_equal(ba, bb)


def test_a_run_ending_at_the_switch_resumes_under_the_domain(tmp_path):
    # 512 steps is one rollout: the run ends where the domain starts, before any rollout
    # under it; its last checkpoint must hold the domain's environment, which a resume builds
    rec = train(PPOTrainConfig(**{**TINY, "total_steps": 512}), tmp_path / "e")
    assert rec["steps"] == 512
    assert MLPPolicy.load(tmp_path / "e" / "policy.npz").manifest["plant"] == "nominal"
    with np.load(latest_checkpoint(tmp_path / "e") / "env.npz") as z:
        assert any(k.startswith("plant.draw.") for k in z.files)
    rec = train(None, tmp_path / "e", resume=True, total_steps=1024)
    assert rec["steps"] == 1024
    assert MLPPolicy.load(tmp_path / "e" / "policy.npz").manifest["plant"] == "realistic"


def test_resume_without_a_checkpoint_is_an_error_not_a_fresh_start(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint to resume from"):
        train(None, tmp_path / "empty", resume=True)
    assert not (tmp_path / "empty" / "policy.npz").exists()


def test_a_corrupted_checkpoint_is_a_clear_error(trained, tmp_path):
    out, _ = trained
    c = tmp_path / "c"
    shutil.copytree(out / "a", c)
    ck = latest_checkpoint(c)
    (ck / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match=r"model\.zip: cannot load the model"):
        train(None, c, resume=True)
    (ck / "record.json").write_text("{")
    with pytest.raises(CheckpointError, match=r"record\.json: unreadable"):
        train(None, c, resume=True)


def test_config_is_validated():
    with pytest.raises(ValueError, match="n_minibatches: must divide"):
        PPOTrainConfig(n_envs=8, n_steps=10, n_minibatches=7)
    with pytest.raises(ValueError, match="n_envs"):
        PPOTrainConfig(n_envs=0)


def _cli(*args):
    return run_cli(*args, timeout_s=600.0)  # a short training run, then its resume


@pytest.mark.e2e
def test_cli_train_then_resume(tmp_path):
    out = str(tmp_path / "run")
    small = ["--n-envs", "8", "--pool-size", "4", "--n-validation", "2", "--eval-every", "512"]
    r = _cli("train", "ppo", "--out", out, "--steps", "512", *small, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == 512
    assert (tmp_path / "run" / "curve.png").is_file()
    r = _cli("train", "ppo", "--out", out, "--resume", "--steps", "1024", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == 1024


@pytest.mark.e2e
def test_cli_resume_errors_are_one_line(tmp_path):
    r = _cli("train", "ppo", "--out", str(tmp_path / "none"), "--resume")
    assert "no checkpoint to resume from" in cli_error_line(r, code=2)
    r = _cli("train", "ppo", "--out", str(tmp_path / "none"), "--resume", "--n-envs", "8")
    assert "keeps its configuration" in cli_error_line(r, code=2)


def test_the_plant_domain_is_a_config_field_that_round_trips():
    cfg = PPOTrainConfig()
    assert cfg.plant == REALISTIC and cfg.sim_config.plant == REALISTIC  # the shipped policy's
    assert PPOTrainConfig(plant="realistic").sim_config.plant == REALISTIC
    own = PlantModel(name="mine", latency_s=uniform(0.0, 0.02), attitude_noise_deg=0.3)
    d = PPOTrainConfig(**{**TINY, "plant": own}).to_dict()
    back = PPOTrainConfig.from_dict(json.loads(json.dumps(d)))  # JSON, as records are
    assert back.plant == own and back == PPOTrainConfig(**{**TINY, "plant": own})
    # a record from before the field trained on the nominal plant
    old = {k: v for k, v in d.items() if k != "plant"}
    assert PPOTrainConfig.from_dict(old).plant == NOMINAL
    with pytest.raises(ValueError, match="unknown"):
        PPOTrainConfig(plant="no-such-domain")
