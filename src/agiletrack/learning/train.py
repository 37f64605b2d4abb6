"""PPO training of the ``ppo`` tracker (thesis §4) with stable-baselines3.

Needs the ``train`` extra (``pip install "agiletrack[train]"``: torch and
stable-baselines3); everything else in agiletrack runs without them.

The learner sees :class:`~agiletrack.learning.env.TrackingVectorEnv` (the whole batch in
one compiled simulator call) through :class:`SB3VecEnv`, a thin adapter to
stable-baselines3's ``VecEnv`` API.  Every ``eval_every_steps`` the current
actor is exported to numpy and flown by the ``ppo`` controller on a fixed
validation set (thesis trajectories, seeds ``VALIDATION_SEED0 ..``, never the
500-run suite) and on as many wall-stop stress trajectories (seeds from
``VALIDATION_WALL_SEED0``, :func:`~agiletrack.reference.trajectory.wall_stop_suite`; recorded,
not scored); the best score on the first is kept as ``best_policy.npz``.

Checkpoints (``out/checkpoints/step-<n>/``) are written to a temporary folder
and renamed into place; each holds only arrays and JSON, loaded without
executing anything (no pickle, no ``torch.load``, no stable-baselines3 ``.zip``):
``learner.npz`` (the policy and value weights, Adam's moments and step counts),
``learner.json`` (Adam's settings, step and update counts), ``env.npz`` (the
environment's full state: simulator, episode clocks, every vehicle's generator;
the learner's last observation; the torch and numpy RNG states as data),
``record.json`` (the training record, human-readable) and last
``checkpoint.json`` (the format, the SHA-256 of each other file, the run's
configuration and its hash).  ``resume`` continues from the newest intact one at
the start of the next rollout exactly where the run stopped; a damaged newest
checkpoint falls back to the next older intact one (a warning names it); none
intact raises :class:`CheckpointError`, never a silent fresh start.  A
configuration edited in ``record.json`` is refused unless the resume names the
changed fields (``override``).

Work kept (docs/ppo.md#checkpoints-and-resume): a checkpoint at every validation
and at the first rollout start ``checkpoint_every_s`` after the last one, and one
when ``stop()`` turns true (the command line's SIGINT / SIGTERM); a lock file
(:func:`agiletrack.core._io.run_lock`) keeps a second run off the same folder.

Hyperparameters (:class:`PPOTrainConfig`): stable-baselines3's PPO defaults
(clip 0.2 as in the thesis, GAE lambda 0.95, gamma 0.99, 64-64 tanh actor and
critic, Adam 3e-4) except where a field's comment says otherwise.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agiletrack.control.ppo import POLICY_FORMAT, MLPPolicy, PPOController
from agiletrack.core._io import atomic_path, run_lock
from agiletrack.core.checks import is_real, parse_enum
from agiletrack.core.errors import ConfigError, MissingExtraError
from agiletrack.core.params import VehicleName, nominal_params, vehicle_params
from agiletrack.core.plant import (
    NOMINAL,
    REALISTIC,
    PlantModel,
    plant_as_data,
    plant_from_data,
    plant_model,
)
from agiletrack.core.presets import FirmwareName, default_firmware, firmware_preset
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.runner import run_batch
from agiletrack.learning.env import (
    ACTION_SCALE_DEG,
    ObservationMode,
    RewardMode,
    TrackingVectorEnv,
    check_wall_options,
    observation_layout,
    training_pool,
)
from agiletrack.reference.trajectory import thesis_trajectory, wall_stop_suite

VALIDATION_SEED0 = 10_000
VALIDATION_WALL_SEED0 = 30_000  # wall-stop validation: seeds of their own
CHECKPOINT_KEEP = 2
CURVE_COLUMNS = ("steps", "wall_s", "x_cm", "y_cm", "vx_cm_s", "vy_cm_s", "crashed",
                 "out_of_bounds", "wall_failures")


class CheckpointError(ConfigError):
    """A checkpoint that cannot be resumed from (one line: path and problem)."""


def require_torch():
    """Import torch and stable-baselines3, or :class:`MissingExtraError` naming the
    extra to install."""
    try:
        import stable_baselines3
        import torch
    except ImportError as exc:
        raise MissingExtraError(f"training needs the 'train' extra: pip install "
                                f"\"agiletrack[train]\" ({exc.name} is missing)") from None
    return torch, stable_baselines3


# decision: the thread count whose weights were measured equal to one thread's (docs/ppo.md)
UPDATE_THREADS_MAX = 2
MAX_SEED = 2 ** 32 - 1  # stable-baselines3 and numpy's legacy seeding take 32 bits
MAX_N_ENVS = 65_536  # decision: 16x the 4096 batch the simulator is measured at


# each vehicle's curriculum (PPOTrainConfig.nominal_steps): the cf21's 4 M nominal steps
# before the domain gave the shipped policy; on the brushless that curriculum overfits the
# nominal plant (validation under realistic at 1.5 M steps: 1.65 / 1.78 cm, then crashes from
# 2 M on, 8 crashed of 64 at 6 M), while the domain from the first step trains to 1.10 /
# 1.20 cm with none (docs/vehicles.md#the-brushless-policy)
NOMINAL_STEPS = {"cf21": 4_000_000, "cf21-brushless": 0}


@dataclass(frozen=True, kw_only=True)
class PPOTrainConfig:
    """Training settings (validated at construction).

    ====================  ======  ==================================================
    total_steps           1       vehicle-steps (control periods) to train for
    n_envs                1       vehicles in the vector environment
    n_steps               1       rollout length per vehicle (buffer = n_envs x n_steps)
    n_minibatches         1       minibatches per epoch (size = buffer / this)
    n_epochs              1       passes over each rollout
    learning_rate         1       Adam step, decayed linearly to 0
    gamma, gae_lambda     1       discount, GAE lambda (SB3 defaults)
    clip_range            1       PPO clip (thesis Eq. 4.2: 0.2)
    ent_coef, vf_coef     1       entropy / value loss weights (SB3 defaults)
    max_grad_norm         1       gradient clip (SB3 default)
    target_kl             1       stop a rollout's epochs past this KL (None: never)
    normalize_advantage           per-minibatch advantage normalisation (SB3 default: on)
    log_std_init          1       initial log std of the Gaussian policy
    net_arch              1       hidden widths, actor and critic each (tanh)
    reward_scale          1       multiplies the reward the learner sees
    observation, reward           variants of :mod:`agiletrack.learning.env`
    pool_size             1       training trajectories in the pool
    box_margin_m          m       episodes end this far inside the thesis box (0: §4.2's box)
    wall_fraction         1       share of training trajectories moved to stop at a wall
    wall_penalty          1       reward lost per step at a wall (within 1 cm, quadratic)
    eval_every_steps      1       validation (and checkpoint) interval
    n_validation          1       validation trajectories
    seed                  1       seeds environment, policy init and sampling
    torch_threads         1       torch threads of the rollouts, and of an update while
                                  a validation flies beside it (RunControl.update_threads)
    firmware                      preset the vehicles run, in training and validation
                                  (a name of ``agiletrack.core.presets.PRESET_NAMES``;
                                  ``None``: the vehicle's default)
    vehicle                       the vehicle trained on (``cf21``, ``cf21-brushless``)
    plant                         the plant domain of training and validation (a
                                  :class:`~agiletrack.core.plant.PlantModel`, a domain
                                  name or a file), drawn afresh for every episode
    nominal_steps         1       a curriculum: the first this many steps train on the
                                  nominal plant, the rest on ``plant`` (validation
                                  always flies ``plant``); 0: ``plant`` throughout;
                                  ``None``: the vehicle's, NOMINAL_STEPS
    ====================  ======  ==================================================
    """

    total_steps: int = 6_000_000  # decision: the nominal policy's budget (the 5 min goal)
    n_envs: int = 256  # decision: many vehicles, short rollouts (the batch is nearly free)
    n_steps: int = 64
    n_minibatches: int = 4  # decision: 4096-sample minibatches run fast on CPU
    n_epochs: int = 10  # SB3 default (5 learned slower here)
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    normalize_advantage: bool = True  # SB3 default; off is more robust late (docs/ppo.md)
    log_std_init: float = -1.0  # decision: 15 deg of initial exploration, not 40
    net_arch: tuple[int, ...] = (64, 64)
    reward_scale: float = 0.1  # decision: per-step reward ~1, the -100 ~ -10
    observation: str = "feedforward"
    # decision: ``corrected`` pays its fifth term only for a command held past the clip,
    # and policies learned to hold it there (agiletrack.learning.env, docs/ppo.md)
    reward: str = "tracking"
    pool_size: int = 4096
    box_margin_m: float = 0.0
    wall_fraction: float = 0.0
    wall_penalty: float = 0.0
    eval_every_steps: int = 500_000
    n_validation: int = 64
    seed: int = 0
    torch_threads: int = 1  # decision: 2 threads thrash when the other core is busy
    firmware: str | None = None  # None: the vehicle's default (thesis; brushless: current)
    vehicle: str = "cf21"
    # the shipped policy's domain and curriculum (docs/ppo.md#robustness): 4 M nominal steps
    # then 2 M under the domain; on 500 runs, nominal x / y 1.34 / 1.41 cm, realistic 3-D
    # 2.61 cm (1.23x).  3 M + 3 M: 1.59 / 1.40, 2.59 (the domain costs nominal accuracy)
    plant: PlantModel = REALISTIC
    nominal_steps: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "plant", plant_model(self.plant))
        object.__setattr__(self, "vehicle", parse_enum(VehicleName, self.vehicle,
                                                       "PPOTrainConfig.vehicle").value)
        if self.nominal_steps is None:
            object.__setattr__(self, "nominal_steps", NOMINAL_STEPS[self.vehicle])
        for name in ("total_steps", "n_envs", "n_steps", "n_minibatches", "n_epochs", "pool_size",
                     "eval_every_steps", "n_validation", "torch_threads", "nominal_steps"):
            least = 0 if name == "nominal_steps" else 1  # a curriculum may be empty
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < least:
                raise ConfigError(f"PPOTrainConfig.{name}: must be an integer >= {least}, "
                                  f"got {v!r}")
        if (self.n_envs * self.n_steps) % self.n_minibatches:
            raise ConfigError(f"PPOTrainConfig.n_minibatches: must divide n_envs x n_steps = "
                             f"{self.n_envs * self.n_steps}, got {self.n_minibatches}")
        for name in ("learning_rate", "clip_range", "reward_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"PPOTrainConfig.{name}: must be > 0, got {v!r}")
        if not (0 < self.gamma <= 1 and 0 < self.gae_lambda <= 1):
            raise ConfigError("PPOTrainConfig.gamma, gae_lambda: must be in (0, 1]")
        if not self.net_arch or any(not isinstance(w, int) or w < 1 for w in self.net_arch):
            raise ConfigError(f"PPOTrainConfig.net_arch: widths must be integers >= 1, "
                             f"got {self.net_arch!r}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)
                and 0 <= self.seed <= MAX_SEED):
            raise ConfigError(f"PPOTrainConfig.seed: must be an integer in 0..{MAX_SEED} "
                              f"(torch's and numpy's seed range), got {self.seed!r}")
        if self.n_envs > MAX_N_ENVS:
            raise ConfigError(f"PPOTrainConfig.n_envs: must be at most {MAX_N_ENVS:,}, got "
                              f"{self.n_envs:,}")
        parse_enum(ObservationMode, self.observation, "PPOTrainConfig.observation")
        parse_enum(RewardMode, self.reward, "PPOTrainConfig.reward")
        check_wall_options(self.wall_fraction, self.wall_penalty, "PPOTrainConfig.")
        if self.firmware is None:
            object.__setattr__(self, "firmware", default_firmware(self.vehicle).name.value)
        object.__setattr__(self, "firmware", parse_enum(FirmwareName, self.firmware,
                                                        "PPOTrainConfig.firmware").value)
        firmware_preset(self.firmware, self.vehicle)  # the vehicle has that preset

    @property
    def batch_size(self) -> int:
        return self.n_envs * self.n_steps // self.n_minibatches

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["net_arch"] = list(self.net_arch)
        d["plant"] = plant_as_data(self.plant)
        return d

    @property
    def sim_config(self) -> SimConfig:
        """The simulator configuration of training and validation: its firmware preset
        and plant domain."""
        return SimConfig(params=vehicle_params(self.vehicle), firmware=self.firmware,
                         plant=self.plant)

    def training_sim_config(self, steps: int) -> SimConfig:
        """The simulator configuration training flies at ``steps`` (the curriculum:
        the nominal plant before ``nominal_steps``, :attr:`sim_config` from there)."""
        if steps < self.nominal_steps:
            return SimConfig(params=vehicle_params(self.vehicle), firmware=self.firmware,
                             plant=NOMINAL)
        return self.sim_config

    @classmethod
    def from_dict(cls, d: dict) -> PPOTrainConfig:
        # records before these fields (before ``plant``: trained on the nominal plant)
        d = {"wall_fraction": 0.0, "wall_penalty": 0.0, "firmware": "thesis", "vehicle": "cf21",
             "plant": plant_as_data(NOMINAL), "nominal_steps": 0, **d}
        d["net_arch"] = tuple(d["net_arch"])
        if isinstance(d["plant"], dict):
            d["plant"] = plant_from_data(d["plant"], "PPOTrainConfig.plant")
        return cls(**d)


def make_sb3_vec_env(env: TrackingVectorEnv, reward_scale: float = 1.0):
    """Wrap a :class:`TrackingVectorEnv` as a stable-baselines3 ``VecEnv``."""
    require_torch()
    from stable_baselines3.common.vec_env import VecEnv

    class SB3VecEnv(VecEnv):
        """stable-baselines3's ``VecEnv`` API over one batched environment: its
        ``terminal_observation`` and ``TimeLimit.truncated`` infos come from the
        same-step autoreset; rewards are multiplied by ``reward_scale``."""

        def __init__(self):
            self.venv = env
            self.reward_scale = reward_scale
            super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
            self._actions = None

        def reset(self):
            seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
            obs, _ = self.venv.reset(seed=seed)
            self._reset_seeds()
            return obs

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            obs, rew, term, trunc, info = self.venv.step(self._actions)
            done = term | trunc
            infos = [{} for _ in range(self.num_envs)]
            if "final_obs" in info:
                for i in np.flatnonzero(done):
                    infos[i]["terminal_observation"] = info["final_obs"][i]
                    infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            return obs, (rew * self.reward_scale).astype(np.float32), done, infos

        def close(self):
            pass

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self.venv, method_name)(*args, **kwargs)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._get_indices(indices))

    return SB3VecEnv()


def export_policy(model, config: PPOTrainConfig, extra: dict | None = None) -> MLPPolicy:
    """The SB3 model's deterministic actor as an :class:`MLPPolicy`."""
    import torch
    layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    layers.append(model.policy.action_net)
    weights = [(m.weight.detach().cpu().double().numpy().copy(),
                m.bias.detach().cpu().double().numpy().copy()) for m in layers]
    manifest = {"format": POLICY_FORMAT, "observation": config.observation,
                "activation": "tanh", "action_scale_deg": ACTION_SCALE_DEG,
                "n_layers": len(weights),
                "observation_layout": observation_layout(config.observation),
                "action_layout": ["phi_cmd", "theta_cmd"],
                "normalisation": "fixed divisors agiletrack.control.observation.FF_SCALE "
                                 "(feedforward) or none (thesis); no running statistics",
                "firmware": config.firmware,
                "vehicle": config.vehicle,
                # the plant it trained on last (nominal for a run that ended in the curriculum)
                "plant": config.training_sim_config(max(model.num_timesteps - 1, 0)).plant.name,
                "training": config.to_dict()}
    manifest.update(extra or {})
    return MLPPolicy(weights, manifest)


def validation_set(n: int) -> tuple[list, list]:
    """``n`` thesis trajectories and ``n`` wall-stop stress trajectories."""
    return ([thesis_trajectory(VALIDATION_SEED0 + j) for j in range(n)],
            wall_stop_suite(n, VALIDATION_WALL_SEED0)[0])


def validate(policy: MLPPolicy, trajectories, wall_trajectories=(), *,
             sim_config: SimConfig | None = None) -> dict:
    """Validation metrics of ``policy``: mean per-run RMS, crash and OOB counts on
    ``trajectories``; crashes and OOB runs on ``wall_trajectories`` (``wall_failures``);
    flown with ``sim_config`` (default :class:`SimConfig`)."""
    sim_config = sim_config if sim_config is not None else SimConfig()

    def tracker():  # the policy's altitude hold believes in the vehicle's nominal model
        ctrl = PPOController(policy, shield=None)
        ctrl.model_params = nominal_params(sim_config.params)
        return ctrl
    # plants and noise drawn from the validation seed (nothing drawn on a nominal plant)
    res = run_batch(tracker(), trajectories, sim_config, seed=VALIDATION_SEED0)
    s = res.summary()
    row = {"x_cm": s["rms"]["x_cm"], "y_cm": s["rms"]["y_cm"], "vx_cm_s": s["rms"]["vx_cm_s"],
           "vy_cm_s": s["rms"]["vy_cm_s"], "crashed": s["crashed"],
           "out_of_bounds": s["out_of_bounds"]}
    if len(wall_trajectories):
        w = run_batch(tracker(), wall_trajectories, sim_config, seed=VALIDATION_WALL_SEED0)
        row["wall_failures"] = int(np.sum(w.out_of_bounds | w.crashed))
    return row


def _score(row: dict) -> float:
    """Validation score (lower is better): position RMS, failures heavily penalised.

    Wall-stop failures are recorded, not scored: they moved between 8 and 29 of 64
    from one checkpoint to the next of one run, at any RMS (docs/ppo.md), so weighting
    them picked a 4 cm checkpoint over a 1 cm one."""
    return row["x_cm"] + row["y_cm"] + 100.0 * (row["crashed"] + row["out_of_bounds"])


# ------------------------------------------------------------------ checkpoints
CHECKPOINT_FORMAT = "agiletrack.ppo-checkpoint/1"
CHECKPOINT_MANIFEST = "checkpoint.json"  # written last: a checkpoint without it is incomplete
_CHECKSUMMED = ("learner.npz", "learner.json", "env.npz")
CHECKPOINT_EVERY_S = 60.0  # decision: a kill loses at most about a minute of training
_TMP_PREFIX = ".tmp-step-"


class CheckpointWarning(UserWarning):
    """A damaged checkpoint passed over for an older intact one."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def config_sha256(config: dict) -> str:
    """The hash of a training configuration (its JSON with sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def _record_sha256(record: dict) -> str:
    """The hash of a training record but its configuration (curve, best, counts): an
    edit there is damage, an edit of the configuration a question for ``override``."""
    return config_sha256({k: v for k, v in json.loads(json.dumps(record)).items()
                          if k != "config"})


RUN_OUTPUTS = ("best_policy.npz", "policy.npz", "curve.csv", "curve.png")


def earlier_run(out) -> list[str]:
    """What an earlier training run left in ``out`` (``checkpoints/`` and the files of
    :data:`RUN_OUTPUTS`), by name; empty if none."""
    out = Path(out)
    found = ["checkpoints/"] if _checkpoint_dirs(out) else []
    return found + [name for name in RUN_OUTPUTS if (out / name).exists()]


def _checkpoint_dirs(out: Path) -> list[Path]:
    """Every ``step-<n>`` folder under ``out/checkpoints``, oldest first (intact or not)."""
    root = out / "checkpoints"
    if not root.is_dir():
        return []
    return sorted((p for p in root.iterdir() if p.is_dir() and p.name.startswith("step-")
                   and p.name[5:].isdigit()), key=lambda p: int(p.name[5:]))


def checkpoint_problem(path: Path) -> str | None:
    """What makes the checkpoint folder ``path`` unusable, or ``None`` if it is intact:
    its manifest missing or unreadable, a file whose SHA-256 differs from the
    manifest's, a record that does not parse or names another step.  Reads only
    JSON and hashes bytes: nothing in the folder is executed."""
    man = path / CHECKPOINT_MANIFEST
    if not man.is_file():
        if (path / "model.zip").exists():
            return ("an older format (stable-baselines3's model.zip, which only unpickling "
                    "can read; not loaded)")
        return f"{CHECKPOINT_MANIFEST} missing (written last: the checkpoint is incomplete)"
    try:
        m = json.loads(man.read_text())
        files, config, steps = m["files"], m["config"], m["steps"]
        ok = (m["format"] == CHECKPOINT_FORMAT and isinstance(files, dict)
              and isinstance(config, dict) and isinstance(steps, int))
    except (OSError, ValueError, KeyError, TypeError):
        return f"{CHECKPOINT_MANIFEST} unreadable"
    if not ok:
        return f"{CHECKPOINT_MANIFEST}: not a {CHECKPOINT_FORMAT} manifest"
    if m.get("config_sha256") != config_sha256(config):
        return f"{CHECKPOINT_MANIFEST}: its configuration does not match its hash"
    for name in _CHECKSUMMED:
        if not (path / name).is_file():
            return f"{name} missing"
        if _sha256(path / name) != files.get(name):
            return f"{name}: checksum mismatch"
    try:
        record = json.loads((path / "record.json").read_text())
        if not isinstance(record["config"], dict):
            return "record.json: no configuration"
    except (OSError, ValueError, KeyError, TypeError):
        return "record.json unreadable"
    if _record_sha256(record) != m.get("record_sha256"):
        return "record.json: its curve, best or counts changed since it was written"
    return None


def resumable_checkpoint(out) -> tuple[Path, list[str]]:
    """The newest intact checkpoint under ``out`` and one line for each newer damaged
    one passed over; :class:`CheckpointError` where there is none."""
    path, passed = _resumable(out)
    return path, [f"{p}: damaged checkpoint passed over ({why}); resuming from {path.name}"
                  for p, why in passed]


def _resumable(out) -> tuple[Path, list[tuple[Path, str]]]:
    out = Path(out)
    dirs = _checkpoint_dirs(out)
    if not dirs:
        raise CheckpointError(f"{out}: no checkpoint to resume from (looked in "
                              f"{out / 'checkpoints'})")
    passed = []
    for path in reversed(dirs):
        problem = checkpoint_problem(path)
        if problem is None:
            return path, passed
        passed.append((path, problem))
    newest, why = passed[0]
    raise CheckpointError(f"{newest}: {why}; no intact checkpoint to resume from "
                          f"({len(dirs)} in {out / 'checkpoints'}, none intact)")


def latest_checkpoint(out) -> Path:
    """The newest intact checkpoint under ``out``, or :class:`CheckpointError`."""
    return resumable_checkpoint(out)[0]


def _learner_state(model) -> tuple[dict, dict]:
    """The learner's weights and Adam state as arrays, its settings and counters as
    JSON (what stable-baselines3's ``save`` would pickle, as data)."""
    arrays = {f"policy.{k}": v.detach().cpu().numpy().copy()
              for k, v in model.policy.state_dict().items()}
    opt = model.policy.optimizer.state_dict()
    for i, st in opt["state"].items():
        for k, v in st.items():
            arrays[f"optimizer.{int(i)}.{k}"] = np.asarray(v.detach().cpu().numpy()
                                                           if hasattr(v, "detach") else v)
    meta = {"num_timesteps": int(model.num_timesteps), "n_updates": int(model._n_updates),
            "episode_num": int(model._episode_num), "param_groups": opt["param_groups"]}
    return arrays, meta


def _restore_learner(model, arrays: dict, meta: dict) -> None:
    import torch
    model.policy.load_state_dict({k[len("policy."):]: torch.from_numpy(v)
                                  for k, v in arrays.items() if k.startswith("policy.")},
                                 strict=True)
    state: dict = {}
    for k, v in arrays.items():
        if k.startswith("optimizer."):
            _, i, name = k.split(".", 2)
            state.setdefault(int(i), {})[name] = torch.from_numpy(v)
    groups = [{**g, **({"betas": tuple(g["betas"])} if "betas" in g else {})}
              for g in meta["param_groups"]]
    model.policy.optimizer.load_state_dict({"state": state, "param_groups": groups})
    model.num_timesteps = int(meta["num_timesteps"])
    model._n_updates = int(meta["n_updates"])
    model._episode_num = int(meta["episode_num"])


def _save_checkpoint(out: Path, model, venv: TrackingVectorEnv, record: dict) -> Path:
    import torch
    root = out / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step-{model.num_timesteps:012d}"
    tmp = root / f"{_TMP_PREFIX}{model.num_timesteps:012d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    arrays, meta = _learner_state(model)
    np.savez(tmp / "learner.npz", **arrays)
    (tmp / "learner.json").write_text(json.dumps(meta, indent=1))
    state = venv.get_state()
    state["last_obs"] = np.asarray(model._last_obs)
    state["last_episode_starts"] = np.asarray(model._last_episode_starts)
    state["torch_rng"] = torch.get_rng_state().numpy()
    # stable-baselines3 shuffles minibatches with numpy's global generator
    _, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002  (SB3's global)
    state["np_global_keys"] = keys
    state["np_global_rest"] = np.array([pos, has_gauss, cached], dtype=float)
    np.savez(tmp / "env.npz", **state)
    (tmp / "record.json").write_text(json.dumps(record, indent=1))
    manifest = {"format": CHECKPOINT_FORMAT, "steps": int(model.num_timesteps),
                "files": {name: _sha256(tmp / name) for name in _CHECKSUMMED},
                "config": record["config"], "config_sha256": config_sha256(record["config"]),
                "record_sha256": _record_sha256(record)}
    (tmp / CHECKPOINT_MANIFEST).write_text(json.dumps(manifest, indent=1))  # last: complete
    if final.exists():  # the same step again (a resume stopped at once): swap, never a gap
        aside = root / f"{_TMP_PREFIX}old-{final.name}-{os.getpid()}"
        os.replace(final, aside)
        os.replace(tmp, final)
        shutil.rmtree(aside)
    else:
        os.replace(tmp, final)
    for old in _checkpoint_dirs(out)[:-CHECKPOINT_KEEP]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _changed_fields(edited: dict, written: dict) -> list[str]:
    return sorted(k for k in set(edited) | set(written) if edited.get(k) != written.get(k))


def _load_checkpoint(path: Path, venv_factory, model_factory, override=()):
    torch, _ = require_torch()
    manifest = json.loads((path / CHECKPOINT_MANIFEST).read_text())  # checked intact
    record = json.loads((path / "record.json").read_text())
    changed = _changed_fields(record["config"], manifest["config"])
    refused = [k for k in changed if k not in set(override)]
    if refused:
        what = ", ".join(f"{k} {manifest['config'].get(k)!r} -> {record['config'].get(k)!r}"
                         for k in refused)
        raise CheckpointError(f"{path / 'record.json'}: configuration changed since the "
                              f"checkpoint was written ({what}); resume with --override "
                              f"{','.join(refused)} to train on with it")
    try:
        config = PPOTrainConfig.from_dict(record["config"])
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path / 'record.json'}: unusable configuration ({exc})") from None
    venv = venv_factory(config, record["steps"])
    sb3_env = make_sb3_vec_env(venv, config.reward_scale)
    model = model_factory(config, sb3_env)
    try:
        with np.load(path / "learner.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        _restore_learner(model, arrays, json.loads((path / "learner.json").read_text()))
    except Exception as exc:  # noqa: BLE001  (shapes, keys, dtypes: an unusable learner)
        raise CheckpointError(f"{path / 'learner.npz'}: cannot restore the learner "
                              f"({exc})") from None
    try:
        with np.load(path / "env.npz", allow_pickle=False) as z:
            state = {k: z[k] for k in z.files}
        venv.set_state(state)
        model._last_obs = state["last_obs"]
        model._last_episode_starts = state["last_episode_starts"]
        torch.set_rng_state(torch.from_numpy(state["torch_rng"]))
        pos, has_gauss, cached = state["np_global_rest"]
        # restores the global generator stable-baselines3 shuffles with
        np.random.set_state(("MT19937", state["np_global_keys"], int(pos), int(has_gauss),  # noqa: NPY002
                             float(cached)))
    except Exception as exc:  # noqa: BLE001
        raise CheckpointError(f"{path / 'env.npz'}: cannot restore the environment "
                              f"({exc})") from None
    if model.num_timesteps != record["steps"]:
        raise CheckpointError(f"{path}: learner step count {model.num_timesteps} differs from "
                              f"the record's {record['steps']}")
    return model, sb3_env, config, record


def _remove_orphans(out: Path) -> list[Path]:
    """Temporary checkpoint folders and half-written outputs of a killed run (the caller
    holds the folder's lock, so none is another run's)."""
    root = out / "checkpoints"
    orphans = [p for p in root.iterdir() if p.name.startswith(_TMP_PREFIX)] if root.is_dir() \
        else []
    orphans += [p for name in ("best_policy.npz", "policy.npz", "curve.csv", "curve.png")
                for p in out.glob(f".{name}.*")]
    for p in orphans:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    return orphans


def write_curve_csv(rows: list[dict], path) -> None:
    with atomic_path(path, ".csv") as tmp:
        lines = [",".join(CURVE_COLUMNS)]
        # rows of runs recorded before wall-stop validation existed leave that field empty
        lines += [",".join("" if c == "wall_failures" and c not in r
                           else f"{r[c]:.6g}" if isinstance(r[c], float) else str(r[c])
                           for c in CURVE_COLUMNS) for r in rows]
        tmp.write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------ training
@dataclass(frozen=True, kw_only=True)
class RunControl:
    """How a training run reports and keeps its work (none of it changes what it learns).

    ====================  ======  ==================================================
    progress                      ``progress(steps, total, record)`` at every rollout
    stop                          ``stop()`` asked at every rollout start; once true,
                                  the run checkpoints there and returns
    warn                          ``warn(line)``: a damaged checkpoint passed over
    checkpoint_every_s    s       a checkpoint at the first rollout start this long
                                  after the last one (``None``: at validations only)
    helper                        True: validation flights and half the trajectory
                                  pool in a helper process, on the other core, while
                                  the learner goes on; False: all in this process;
                                  None: True for runs of ``HELPER_MIN_STEPS`` or more
                                  (the command line's choice).  The helper is a fresh
                                  interpreter (multiprocessing's spawn), so a script
                                  that asks for it must guard its main
    update_threads        1       torch's threads for an update while no validation
                                  flies beside it (``None``: the cores this process
                                  may run on, at most ``UPDATE_THREADS_MAX``);
                                  rollouts, and updates beside a validation, run
                                  ``PPOTrainConfig.torch_threads``
    ====================  ======  ==================================================

    Two update threads learn what one does, bit for bit, on the machines measured: torch
    splits an update's element-wise layers and products by output rows, and MKL did not
    split the products' sums over the batch (the weight gradients) at two threads (the
    default command's weights, docs/ppo.md).  More threads are not measured, so the
    default stops at two.
    """

    progress: Callable | None = None
    stop: Callable | None = None
    warn: Callable | None = None
    checkpoint_every_s: float | None = CHECKPOINT_EVERY_S
    helper: bool | None = False
    update_threads: int | None = None

    def __post_init__(self) -> None:
        s = self.checkpoint_every_s
        if s is not None and not (is_real(s) and math.isfinite(s) and s > 0):
            raise ConfigError(f"RunControl.checkpoint_every_s: must be > 0 s, got {s!r}")
        n = self.update_threads
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 1):
            raise ConfigError(f"RunControl.update_threads: must be an integer >= 1, got {n!r}")

    def threads_for_updates(self) -> int:
        """The update threads: :attr:`update_threads`, or the cores this process may use,
        at most ``UPDATE_THREADS_MAX``."""
        if self.update_threads is not None:
            return self.update_threads
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
        return min(cores, UPDATE_THREADS_MAX)


def train(config: PPOTrainConfig | None = None, out="runs/ppo", *, resume: bool = False,
          total_steps: int | None = None, progress=None, override=(),
          control: RunControl | None = None, overwrite: bool = False) -> dict:
    """Train (or resume) and return the training record.

    Writes under ``out``: ``checkpoints/``, ``curve.csv`` (validation RMS against
    steps and wall time), ``best_policy.npz`` (best validation score) and
    ``policy.npz`` (the final actor).  ``progress(steps, total, record)`` is called
    after every rollout (for a progress bar; also :attr:`RunControl.progress`).
    Validation flights use one numba thread (restored on return).  ``total_steps``
    overrides the config's (to extend a resumed run).

    Keeping the work (:class:`RunControl`): a checkpoint at every validation and at
    the first rollout start ``checkpoint_every_s`` after the last checkpoint.  Once
    ``stop()`` is true the run checkpoints at that rollout start and returns its
    record with ``"interrupted": True`` (no ``policy.npz``; a resume continues
    exactly).  ``override``: configuration fields a resume may find changed in
    ``record.json``.

    The folder is locked for the run (:func:`agiletrack.core._io.run_lock`): a second
    run on it fails at once; a fresh run refuses a folder holding another run's
    checkpoints or outputs (:func:`earlier_run`), unless ``overwrite``, which removes
    them first; temporary files a killed run left are removed.
    """
    torch, _ = require_torch()
    control = control if control is not None else RunControl()
    if progress is not None:
        control = dataclasses.replace(control, progress=progress)
    if isinstance(override, str):
        raise ConfigError(f"override: a collection of field names, got the string {override!r}")
    known = {f.name for f in dataclasses.fields(PPOTrainConfig)}
    unknown = sorted(set(override) - known)
    if unknown:
        raise ConfigError(f"override: {', '.join(unknown)}: not a PPOTrainConfig field")
    import numba
    out = Path(out)
    with run_lock(out):
        if not resume and overwrite:
            for name in earlier_run(out):
                path = out / name.rstrip("/")
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        left = [] if resume else earlier_run(out)
        if left:
            raise CheckpointError(f"{out}: holds another training run ({', '.join(left)}); "
                                  "resume it, overwrite it, or train into another folder")
        out.mkdir(parents=True, exist_ok=True)
        _remove_orphans(out)
        threads = numba.get_num_threads()
        torch_threads = torch.get_num_threads()
        numba.set_num_threads(1)  # validation flights: no spinning worker threads beside torch
        try:
            return _train(config, out, resume, total_steps, tuple(override), control)
        finally:  # the caller's thread counts back
            numba.set_num_threads(threads)
            torch.set_num_threads(torch_threads)


# ------------------------------------------------------------------ the helper process
# Validation flies a fixed set with a copy of the actor: nothing it does feeds back into the
# learner, so it runs beside it.  The learner collects a validation's row at the first rollout
# start after it is done, and before any checkpoint but the one at its own step: the curve,
# the best policy and every checkpoint are what the serial run writes, except that a
# checkpoint at a validation step holds the curve up to the validation before (a resume from
# it flies that validation again, at the same step, to the same row).
_HELPER: list = [None]  # the helper's executor: made at first use, kept for later runs
# decision: below this a run is a test or a look; the helper's start (a fresh interpreter
# loading the kernels, ~2-8 s on the other core) would cost it more than it saves
HELPER_MIN_STEPS = 1_000_000


def _helper():
    if _HELPER[0] is None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        _HELPER[0] = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_helper_init)
    return _HELPER[0]


def _helper_init() -> None:
    import signal

    import numba
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the learner's: it checkpoints
    numba.set_num_threads(1)


_HELPER_SETS: dict = {}  # n_validation -> validation_set(n_validation), in the helper


def _validate_job(policy: MLPPolicy, n_validation: int, sim_config: SimConfig) -> dict:
    """:func:`validate` on :func:`validation_set` (made once per size), in the helper."""
    sets = _HELPER_SETS.get(n_validation)
    if sets is None:
        sets = _HELPER_SETS[n_validation] = validation_set(n_validation)
    return validate(policy, *sets, sim_config=sim_config)


def _new_model(config: PPOTrainConfig, sb3_env):
    """stable-baselines3's PPO for ``config`` (seeded; its weights are replaced when a
    checkpoint is restored)."""
    torch, _ = require_torch()
    from stable_baselines3 import PPO
    lr0 = config.learning_rate
    return PPO(
        "MlpPolicy", sb3_env, learning_rate=lambda remaining: lr0 * remaining,
        n_steps=config.n_steps, batch_size=config.batch_size, n_epochs=config.n_epochs,
        gamma=config.gamma, gae_lambda=config.gae_lambda, clip_range=config.clip_range,
        ent_coef=config.ent_coef, vf_coef=config.vf_coef,
        max_grad_norm=config.max_grad_norm, target_kl=config.target_kl,
        normalize_advantage=config.normalize_advantage, seed=config.seed,
        device="cpu", verbose=0,
        policy_kwargs={"net_arch": {"pi": list(config.net_arch), "vf": list(config.net_arch)},
                       "activation_fn": torch.nn.Tanh, "log_std_init": config.log_std_init})


def _training_env(cfg: PPOTrainConfig, steps: int) -> TrackingVectorEnv:
    """The vector environment training flies at ``steps`` (the curriculum's plant)."""
    return TrackingVectorEnv(cfg.n_envs, cfg.training_sim_config(steps),
                             observation=cfg.observation,
                             reward=cfg.reward, pool_size=cfg.pool_size, parallel=False,
                             box_margin_m=cfg.box_margin_m,
                             wall_fraction=cfg.wall_fraction,
                             wall_penalty=cfg.wall_penalty)


def load_model(path):
    """The stable-baselines3 PPO model of the checkpoint folder ``path`` (its weights
    and optimiser state restored from data, its environment built and restored),
    checked intact first; :class:`CheckpointError` otherwise."""
    path = Path(path)
    problem = checkpoint_problem(path)
    if problem is not None:
        raise CheckpointError(f"{path}: {problem}")
    return _load_checkpoint(path, _training_env, _new_model)[0]


def _train(config, out: Path, resume: bool, total_steps, override, control: RunControl) -> dict:
    torch, _ = require_torch()
    progress, stop, every_s = control.progress, control.stop, control.checkpoint_every_s
    from concurrent.futures.process import BrokenProcessPool

    from stable_baselines3.common.callbacks import BaseCallback
    chosen: list = []  # [the helper's executor or None], once the configuration is known

    def helper_for(cfg: PPOTrainConfig):
        if not chosen:
            wanted = control.helper
            if wanted is None:
                total = total_steps if total_steps is not None else cfg.total_steps
                wanted = total >= HELPER_MIN_STEPS
            chosen.append(_helper() if wanted else None)
        return chosen[0]

    def venv_factory(cfg: PPOTrainConfig, steps: int) -> TrackingVectorEnv:
        if helper_for(cfg) is not None:  # the pool first, half of it built in the helper
            training_pool(cfg.pool_size, cfg.sim_config.control_dt_s, cfg.wall_fraction,
                          executor=helper_for(cfg))
        return _training_env(cfg, steps)

    if resume:
        path, passed = _resumable(out)
        for damaged, why in passed:
            # moved aside (kept for a look), so that pruning counts intact checkpoints only
            aside = damaged.with_name(f"damaged-{damaged.name}")
            if aside.exists():
                shutil.rmtree(aside)
            os.replace(damaged, aside)
            if control.warn is not None:
                control.warn(f"{damaged}: damaged checkpoint passed over ({why}); resuming "
                             f"from {path.name}; the damaged one moved to {aside.name}")
        model, sb3_env, config, record = _load_checkpoint(path, venv_factory, _new_model,
                                                          override)
        if total_steps is not None:
            config = dataclasses.replace(config, total_steps=total_steps)
        record["config"] = config.to_dict()
        torch.set_num_threads(config.torch_threads)
    else:
        config = config if config is not None else PPOTrainConfig()
        if total_steps is not None:
            config = dataclasses.replace(config, total_steps=total_steps)
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(config.seed)
        sb3_env = make_sb3_vec_env(venv_factory(config, 0), config.reward_scale)
        model = _new_model(config, sb3_env)
        model._last_obs = sb3_env.reset()  # seeded by PPO(seed=...)
        model._last_episode_starts = np.ones(config.n_envs, dtype=bool)
        record = {"config": config.to_dict(), "steps": 0, "wall_s": 0.0, "curve": [],
                  "best": None}
    record.pop("interrupted", None)
    helper = helper_for(config)
    local_sets: list = []  # the validation set, made here only if this process flies it
    wall0 = time.perf_counter() - record["wall_s"]
    last_checkpoint = [time.perf_counter()]
    interrupted = [False]
    pending: list = []  # the validation in flight: (future or None, policy, steps, wall_s)

    def start_validation():
        finish_validation()
        pol = export_policy(model, config)
        fut = None
        if helper is not None:
            try:
                fut = helper.submit(_validate_job, pol, config.n_validation, config.sim_config)
            except BrokenProcessPool:
                _HELPER[0] = None  # the helper is gone (killed): validations fly here
        pending.append((fut, pol, int(model.num_timesteps), time.perf_counter() - wall0))
        if fut is None:
            finish_validation()

    def finish_validation(wait: bool = True):
        if not pending:
            return
        fut, pol, steps, wall_s = pending[0]
        if fut is not None and not wait and not fut.done():
            return
        pending.clear()
        metrics = None
        if fut is not None:
            try:
                metrics = fut.result()
            except BrokenProcessPool:
                _HELPER[0] = None
        if metrics is None:
            if not local_sets:
                local_sets.extend(validation_set(config.n_validation))
            metrics = validate(pol, *local_sets, sim_config=config.sim_config)
        row = {"steps": steps, "wall_s": wall_s, **metrics}
        record["curve"].append(row)
        if record["best"] is None or _score(row) < _score(record["best"]):
            record["best"] = row
            MLPPolicy(pol.weights, {**pol.manifest, "validation": row, "steps": steps,
                                    "wall_s": wall_s}).save(out / "best_policy.npz")
        write_curve_csv(record["curve"], out / "curve.csv")

    def checkpoint():
        record["steps"] = int(model.num_timesteps)
        record["wall_s"] = time.perf_counter() - wall0
        _save_checkpoint(out, model, sb3_env.venv, record)
        last_checkpoint[0] = time.perf_counter()

    def next_phase(steps: int) -> None:
        """The curriculum's switch to the domain, at the first rollout from
        ``nominal_steps``: a new environment under the adapter, reset with seeds of its
        own (``seed + n_envs ..``), every episode starting afresh."""
        sim = config.training_sim_config(steps)
        if sim.plant == sb3_env.venv.config.plant:
            return
        sb3_env.venv = venv_factory(config, steps)
        obs, _ = sb3_env.venv.reset(seed=config.seed + config.n_envs)
        model._last_obs = obs
        model._last_episode_starts = np.ones(config.n_envs, dtype=bool)

    update_threads = control.threads_for_updates()

    class Hooks(BaseCallback):
        def _on_rollout_start(self) -> None:
            torch.set_num_threads(config.torch_threads)
            steps = self.model.num_timesteps
            next_phase(steps)
            finish_validation(wait=False)
            last = (pending[0][2] if pending else record["curve"][-1]["steps"]
                    if record["curve"] else -1)
            saved = False
            if steps - max(last, 0) >= config.eval_every_steps or last < 0:
                start_validation()
                checkpoint()
                saved = True
            elif every_s is not None and time.perf_counter() - last_checkpoint[0] >= every_s:
                finish_validation()
                checkpoint()  # the state at a rollout start: a resume continues exactly
                saved = True
            if progress is not None:
                progress(steps, config.total_steps, record)
            if stop is not None and stop():
                finish_validation()
                if not saved:
                    checkpoint()
                interrupted[0] = True  # _on_step ends the run before its first step counts

        def _on_step(self) -> bool:
            return not interrupted[0]

        def _on_rollout_end(self) -> None:
            # the update that follows takes the other core unless a validation flies there
            beside = pending and pending[0][0] is not None and not pending[0][0].done()
            torch.set_num_threads(config.torch_threads if beside else update_threads)

    remaining = config.total_steps - model.num_timesteps
    if remaining > 0:
        try:
            model.learn(total_timesteps=remaining, callback=Hooks(), reset_num_timesteps=False)
        finally:
            torch.set_num_threads(config.torch_threads)
    if interrupted[0]:
        record["interrupted"] = True
        return record
    start_validation()
    finish_validation()
    # a run that ends past nominal_steps before the switch (it happens at a rollout start)
    # switches now, as an uninterrupted longer run would at its next rollout: the checkpoint
    # holds the environment its step belongs to, which is what a resume builds
    next_phase(int(model.num_timesteps))
    checkpoint()
    final = record["curve"][-1]
    export_policy(model, config, {"validation": final, "steps": final["steps"],
                                  "wall_s": final["wall_s"]}).save(out / "policy.npz")
    if progress is not None:
        progress(model.num_timesteps, config.total_steps, record)
    return record
