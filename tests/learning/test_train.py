"""PPO training (agiletrack.learning.train): export equals torch, checkpoints, resume, bad files."""

import json
import shutil

import numpy as np
import pytest
from helpers import cli_error_line, run_cli

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import contextlib

from agiletrack.control.ppo import MLPPolicy
from agiletrack.core.plant import NOMINAL, REALISTIC, PlantModel, uniform
from agiletrack.learning.train import (
    CheckpointError,
    PPOTrainConfig,
    RunControl,
    export_policy,
    latest_checkpoint,
    load_model,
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
    out, _ = trained
    model = load_model(latest_checkpoint(out / "a"))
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


def _same_weights(pa, pb) -> bool:
    a, b = MLPPolicy.load(pa), MLPPolicy.load(pb)
    return all(np.array_equal(wa, wb) and np.array_equal(ba, bb)
               for (wa, ba), (wb, bb) in zip(a.weights, b.weights, strict=True))


def test_a_damaged_newest_checkpoint_falls_back_to_the_older_intact_one(trained, tmp_path):
    out, _ = trained
    c = tmp_path / "c"
    shutil.copytree(out / "a", c)
    newest = latest_checkpoint(c)
    raw = bytearray((newest / "learner.npz").read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # one flipped byte: the zip may still open, the hash differs
    (newest / "learner.npz").write_bytes(bytes(raw))
    heard = []
    assert latest_checkpoint(c).name == "step-000000001024"
    rec = train(None, c, resume=True, control=RunControl(warn=heard.append))
    assert len(heard) == 1 and newest.name in heard[0] and "learner.npz" in heard[0]
    assert "checksum" in heard[0] and "step-000000001024" in heard[0]
    assert rec["steps"] == 2048 and _same_weights(out / "a" / "policy.npz", c / "policy.npz")
    # kept aside for a look, out of the pruning's count (which keeps two intact ones)
    assert (c / "checkpoints" / f"damaged-{newest.name}").is_dir()
    assert sorted(p.name for p in (c / "checkpoints").glob("step-*")) == [
        "step-000000001024", "step-000000002048"]
    # nothing intact: one error naming the newest and its problem
    for ck in (c / "checkpoints").glob("step-*"):
        (ck / "env.npz").write_bytes(b"not an npz")
    with pytest.raises(CheckpointError, match=r"step-000000002048: env\.npz: checksum mismatch; "
                                              r"no intact checkpoint"):
        train(None, c, resume=True)
    (latest_checkpoint.__globals__["_checkpoint_dirs"](c)[-1] / "checkpoint.json").unlink()
    with pytest.raises(CheckpointError, match=r"checkpoint\.json missing"):
        train(None, c, resume=True)


class _Payload:
    """Unpickling this writes the marker file: code run from a crafted file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def test_no_file_of_a_run_folder_is_ever_unpickled(trained, tmp_path):
    """A pickled payload in place of each file of a run folder, in turn (and an
    stable-baselines3 model.zip whose data holds one), is never executed: the resume
    and the policy loads fail or pass it over, and the marker is never written."""
    import pickle
    import zipfile

    from agiletrack.core.errors import AgiletrackError
    out, _ = trained
    marker = tmp_path / "ran"
    blob = pickle.dumps(_Payload(marker))
    pickle.loads(blob)  # the payload works ...
    assert marker.exists()
    marker.unlink()  # ... and is never run again below
    src = out / "a"
    files = sorted(p.relative_to(src) for p in src.rglob("*") if p.is_file())
    assert any(f.name == "learner.npz" for f in files)
    for rel in [*files, "checkpoints/step-000000002048/model.zip"]:
        c = tmp_path / "c"
        shutil.rmtree(c, ignore_errors=True)
        shutil.copytree(src, c)
        target = c / rel
        if target.name == "model.zip":  # the old format's attack: SB3's ":serialized:" data
            with zipfile.ZipFile(target, "w") as z:
                z.writestr("data", json.dumps({"policy_class": {":serialized:":
                                                                 blob.hex()}}))
            (target.parent / "checkpoint.json").unlink()
        else:
            target.write_bytes(blob)
        with contextlib.suppress(AgiletrackError):
            train(None, c, resume=True, total_steps=2048)
        for pol in ("policy.npz", "best_policy.npz"):
            with contextlib.suppress(AgiletrackError):
                MLPPolicy.load(c / pol)
        assert not marker.exists(), f"{rel}: the payload ran"


def test_an_edited_curve_is_damage_not_a_configuration_change(trained, tmp_path):
    out, _ = trained
    c = tmp_path / "curve"
    shutil.copytree(out / "a", c)
    newest = latest_checkpoint(c)
    rec = json.loads((newest / "record.json").read_text())
    rec["best"]["x_cm"] = 0.01  # would pick another policy as the best
    (newest / "record.json").write_text(json.dumps(rec))
    heard = []
    train(None, c, resume=True, total_steps=2048, control=RunControl(warn=heard.append))
    assert len(heard) == 1 and "curve, best or counts changed" in heard[0]


def test_an_old_format_checkpoint_is_refused_not_unpickled(trained, tmp_path):
    out, _ = trained
    c = tmp_path / "old"
    shutil.copytree(out / "a", c)
    for ck in (c / "checkpoints").glob("step-*"):
        (ck / "checkpoint.json").unlink()
        (ck / "model.zip").write_bytes(b"PK")
    with pytest.raises(CheckpointError, match=r"older format.*model\.zip.*not loaded"):
        latest_checkpoint(c)


def test_an_edited_configuration_is_refused_unless_overridden(trained, tmp_path):
    out, _ = trained
    c = tmp_path / "edit"
    shutil.copytree(out / "a", c)
    rec_file = latest_checkpoint(c) / "record.json"
    rec = json.loads(rec_file.read_text())
    rec["config"]["reward_scale"] = 0.3
    rec_file.write_text(json.dumps(rec))
    with pytest.raises(CheckpointError, match=r"configuration changed.*reward_scale 0\.1 -> "
                                              r"0\.3.*--override reward_scale"):
        train(None, c, resume=True, total_steps=2560)
    with pytest.raises(ValueError, match="override: nosuch: not a PPOTrainConfig field"):
        train(None, c, resume=True, override=["nosuch"])
    with pytest.raises(ValueError, match="override: a collection of field names"):
        train(None, c, resume=True, override="reward_scale")
    done = train(None, c, resume=True, total_steps=2560, override=["reward_scale"])
    assert done["steps"] == 2560 and done["config"]["reward_scale"] == 0.3
    man = json.loads((latest_checkpoint(c) / "checkpoint.json").read_text())
    assert man["config"]["reward_scale"] == 0.3  # the run's configuration from now on


def test_a_stop_checkpoints_at_the_rollout_start_and_resumes_exactly(trained, tmp_path):
    """stop() (what SIGINT sets) mid-run: a checkpoint where no validation falls
    (rollouts of 512 steps, validations every 1024), no final policy; the resume
    ends where the uninterrupted run did, bit for bit."""
    out, _ = trained
    asked = []

    def stop():
        asked.append(1)
        return len(asked) >= 4  # at the rollout start of step 1536

    rec = train(PPOTrainConfig(**TINY), tmp_path / "s", control=RunControl(stop=stop))
    assert rec["interrupted"] and rec["steps"] == 1536
    assert latest_checkpoint(tmp_path / "s").name == "step-000000001536"
    assert not (tmp_path / "s" / "policy.npz").exists()
    rec = train(None, tmp_path / "s", resume=True)
    assert rec["steps"] == 2048 and "interrupted" not in rec
    assert _same_weights(out / "a" / "policy.npz", tmp_path / "s" / "policy.npz")


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_the_helper_process_changes_nothing_learned_or_recorded(trained, tmp_path):
    """Validations and half the pool in the helper process: the same weights, curve
    (but its wall times), best policy and checkpoints' record as the serial run, also
    interrupted at a validation's own checkpoint (which lacks that row; the resume
    flies it again, to the same row)."""
    out, rec = trained

    def stop_at_the_second_validation(steps, total, record):
        if steps >= 1024:
            raise Interrupt  # just after the checkpoint at 1024, its validation in flight

    with pytest.raises(Interrupt):
        train(PPOTrainConfig(**TINY), tmp_path / "h", progress=stop_at_the_second_validation,
              control=RunControl(helper=True))
    ck = latest_checkpoint(tmp_path / "h")
    assert ck.name == "step-000000001024"
    assert [r["steps"] for r in json.loads((ck / "record.json").read_text())["curve"]] == [0]
    got = train(None, tmp_path / "h", resume=True, control=RunControl(helper=True))
    assert _without_wall(got["curve"]) == _without_wall(rec["curve"])
    assert [r["steps"] for r in got["curve"]] == [0, 1024, 2048]
    assert _same_weights(out / "a" / "policy.npz", tmp_path / "h" / "policy.npz")
    assert _same_weights(out / "a" / "best_policy.npz", tmp_path / "h" / "best_policy.npz")
    best_a = MLPPolicy.load(out / "a" / "best_policy.npz").manifest
    best_h = MLPPolicy.load(tmp_path / "h" / "best_policy.npz").manifest
    assert best_h["steps"] == best_a["steps"]
    assert {k: v for k, v in best_h.items() if k not in ("wall_s", "validation")} == \
        {k: v for k, v in best_a.items() if k not in ("wall_s", "validation")}
    # the helper built half the pool: entry for entry the serial one
    from concurrent.futures import ThreadPoolExecutor

    from agiletrack.learning import env
    with ThreadPoolExecutor(1) as ex:
        split = env.training_pool(6, 0.01, 0.0, executor=ex)
    serial = env.pool_entries(0, 6, 0.01, 0.0)
    for (ta, tab), (tb, tbb) in zip(split, serial, strict=True):
        assert np.array_equal(ta.knots_s, tb.knots_s) and np.array_equal(tab, tbb)
        assert np.array_equal(ta.control_points_m, tb.control_points_m)


def test_update_threads_change_nothing_learned(tmp_path, monkeypatch):
    """An update on two torch threads (minibatches large enough that torch splits them)
    learns the one-thread weights bit for bit; rollouts run ``torch_threads``, and so does
    the process after the run."""
    cfg = PPOTrainConfig(**{**TINY, "n_envs": 64, "n_steps": 32, "n_minibatches": 1,
                            "total_steps": 4096, "eval_every_steps": 4096})
    set_to = []
    real = torch.set_num_threads
    before = torch.get_num_threads()
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (set_to.append(n), real(n))[1])
    train(cfg, tmp_path / "one", control=RunControl(update_threads=1))
    assert set(set_to) <= {1, before}
    set_to.clear()
    train(cfg, tmp_path / "two", control=RunControl(update_threads=2))
    assert set_to.count(2) == 2 + (before == 2)  # each rollout's update (and the restore)
    assert torch.get_num_threads() == before  # the caller's count back
    assert RunControl().threads_for_updates() <= 2  # the measured count, at most
    assert _same_weights(tmp_path / "one" / "policy.npz", tmp_path / "two" / "policy.npz")
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="update_threads"):
            RunControl(update_threads=bad)


def test_checkpoints_by_wall_time_between_validations(tmp_path):
    seen = []

    def look(steps, total, record):
        seen.append(sorted(p.name for p in (tmp_path / "w" / "checkpoints").glob("step-*")))

    train(PPOTrainConfig(**{**TINY, "total_steps": 1536, "eval_every_steps": 100_000}),
          tmp_path / "w", control=RunControl(checkpoint_every_s=1e-6, progress=look))
    # validation (and a checkpoint) only at 0 and at the end; the clock adds one per rollout
    assert "step-000000000512" in seen[2] and "step-000000001024" in seen[3]
    with pytest.raises(ValueError, match="checkpoint_every_s"):
        RunControl(checkpoint_every_s=0.0)


def test_one_run_per_folder(trained, tmp_path):
    from agiletrack.core._io import RunLockedError, run_lock
    out, _ = trained
    c = tmp_path / "busy"
    shutil.copytree(out / "a", c)
    with run_lock(c), pytest.raises(RunLockedError, match=r"busy: in use by another run "
                                                          r"\(process \d+ on "):
        train(None, tmp_path / "elsewhere" / ".." / "busy", resume=True)  # however spelled
    assert not list(tmp_path.glob(".*"))  # the lock file goes with its run
    # a fresh run does not write into another run's folder
    with pytest.raises(CheckpointError, match="holds another training run"):
        train(PPOTrainConfig(**TINY), c)
    # what a killed run left half-written is removed
    (c / "checkpoints" / ".tmp-step-000000003072-999").mkdir()
    (c / ".policy.npz.k2j3.npz").write_bytes(b"half")
    train(None, c, resume=True)
    assert not list(c.rglob(".*"))
    # an earlier run's outputs alone are refused too; overwrite starts afresh without them
    only = tmp_path / "only"
    only.mkdir()
    shutil.copy(out / "a" / "best_policy.npz", only)
    with pytest.raises(CheckpointError, match=r"\(best_policy\.npz\)"):
        train(PPOTrainConfig(**TINY), only)
    (c / "checkpoints" / "step-000000009999").mkdir()  # a step this run never reaches
    rec = train(PPOTrainConfig(**TINY), c, overwrite=True)
    assert [r["steps"] for r in rec["curve"]] == [0, 1024, 2048]
    assert not (c / "checkpoints" / "step-000000009999").exists()
    assert _same_weights(out / "a" / "policy.npz", c / "policy.npz")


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
    r = _cli("train", "ppo", "--out", out, "--steps", "500", *small, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == 512  # whole rollouts, and it says so
    assert "500 steps train as 512, whole rollouts of 8 vehicles x 64 steps" in r.stderr
    assert (tmp_path / "run" / "curve.png").is_file()
    # a fresh run into it is refused, naming the flag, before any work
    line = cli_error_line(_cli("train", "ppo", "--out", out, *small), code=2)
    assert "--out" in line and "holds an earlier training run" in line and "--overwrite" in line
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


@pytest.mark.e2e
def test_cli_sigint_checkpoints_then_resume_finishes(tmp_path):
    """Ctrl-C (SIGINT) mid-run: a checkpoint at the next rollout start, exit 130 and the
    resume command; the resume finishes the run.  A second run on the folder meanwhile
    fails at once, naming the running process."""
    import signal
    import subprocess
    import sys
    import time

    from helpers import cli_env
    out = tmp_path / "run"
    small = ["--n-envs", "8", "--pool-size", "4", "--n-validation", "2",
             "--eval-every", "1000000", "--checkpoint-every-s", "3600"]
    p = subprocess.Popen([sys.executable, "-m", "agiletrack.cli", "train", "ppo", "--out",
                          str(out), "--steps", "1000000", *small], env=cli_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (out / "checkpoints" / "step-000000000000").is_dir():
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()
            time.sleep(0.2)
        r = _cli("train", "ppo", "--out", str(out), "--resume")
        assert "in use by another run (process " in cli_error_line(r, code=2)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=300)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert "interrupted: checkpoint at step" in err and "--resume" in err
    assert "Traceback" not in err
    steps = int(latest_checkpoint(out).name[5:])
    assert steps > 0  # past the step-0 checkpoint: the signal's own
    r = _cli("train", "ppo", "--out", str(out), "--resume", "--steps", str(steps + 512),
             "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == steps + 512


@pytest.mark.e2e
def test_cli_override_errors_are_one_line(tmp_path):
    r = _cli("train", "ppo", "--out", str(tmp_path / "x"), "--override", "reward_scale")
    assert "--override" in cli_error_line(r, code=2)
    r = _cli("train", "ppo", "--out", str(tmp_path / "x"), "--resume", "--override", "nosuch")
    assert "nosuch: not a training configuration field" in cli_error_line(r, code=2)
