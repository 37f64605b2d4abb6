"""Training sweeps: a grid or an Optuna search over the PPO training configuration,
through Ray Tune (``agiletrack train ppo --sweep FILE``, docs/cluster.md#sweeps).

A sweep file (TOML) names the search and the fields::

    search = "grid"              # every combination; or "optuna" (Tune's OptunaSearch, TPE)
    trials = 8                   # optuna only: how many trials
    sampler_seed = 0             # optuna only: the sampler's seed
    [fixed]                      # PPOTrainConfig fields every trial shares
    total_steps = 500_000
    plant = "realistic"
    [space]                      # the fields searched
    seed = [0, 1, 2]             # a list: grid values, or optuna's categorical choice
    learning_rate = { low = 1e-4, high = 1e-3, log = true }   # optuna only: a range

Every trial is a normal training run folder (``<out>/trials/<name>/``: checkpoints,
curve, ``best_policy.npz``, ``policy.npz``) scored by its best validation
(:func:`agiletrack.learning.train._score`: x + y RMS, failures penalised); the sweep
writes ``sweep.json`` and ``summary.md`` (one row per trial) and copies the best trial's
best policy to ``<out>/best_policy.npz``, a normal ``--policy`` file.  A trial retried
after its worker died resumes from its own newest checkpoint.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import shutil
import tomllib
from pathlib import Path

from agiletrack.core._io import atomic_path, run_lock, write_text
from agiletrack.core.errors import AgiletrackError, ConfigError, MissingExtraError
from agiletrack.experiments.cluster import PROBE_IMPORTS, ClusterConfig, ClusterError, ray_session
from agiletrack.experiments.report import markdown_table
from agiletrack.learning.train import PPOTrainConfig, _score, earlier_run

SEARCHES = ("grid", "optuna")
SWEEP_KEYS = ("search", "trials", "sampler_seed", "fixed", "space")
RANGE_KEYS = ("low", "high", "log", "int")
#: fields a sweep may not set: each trial's folder and threads are the sweep's
RESERVED = ("torch_threads",)
SWEEP_FILES = ("sweep.json", "summary.md", "best_policy.npz")
TRIAL_FOLDER = "trials"
TUNE_FOLDER = "tune"  # Ray Tune's own experiment state
#: what every node must import before a trial: the shards' modules, training, torch, SB3
SWEEP_IMPORTS = (*PROBE_IMPORTS, "agiletrack.learning.train", "torch", "stable_baselines3")
_VALUE_TYPES = (str, int, float, bool)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A checked sweep file: ``space`` maps a field to a list of values or a range
    ``{"low", "high", "log", "int"}``."""

    search: str
    fixed: dict
    space: dict
    trials: int | None = None
    sampler_seed: int = 0

    def grid(self) -> list[dict]:
        """Every combination of the grid's values (the last field fastest; Tune runs
        them in an order of its own)."""
        names = list(self.space)
        return [dict(zip(names, combo, strict=True))
                for combo in itertools.product(*(self.space[n] for n in names))]

    @property
    def n_trials(self) -> int:
        return len(self.grid()) if self.search == "grid" else int(self.trials)


def _fields() -> dict:
    return {f.name: f for f in dataclasses.fields(PPOTrainConfig)}


def _value(name: str, v):
    return tuple(v) if name == "net_arch" and isinstance(v, list) else v


def load_sweep(path) -> Sweep:
    """Read and check a sweep file: every problem one :class:`ConfigError` naming the
    file and the key, before any training."""
    path = Path(path)
    where = f"{path}"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"{where}: cannot be read ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{where}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not TOML ({e})") from None
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key {', '.join(unknown)} (known: "
                          f"{', '.join(SWEEP_KEYS)})")
    search = data.get("search", "grid")
    if search not in SEARCHES:
        raise ConfigError(f"{where}: search: must be one of {', '.join(SEARCHES)}, got "
                          f"{search!r}")
    fields = _fields()
    fixed, space = data.get("fixed", {}), data.get("space", {})
    for key, table in (("fixed", fixed), ("space", space)):
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: {key}: must be a table of training fields")
        for name in table:
            if name not in fields or name in RESERVED:
                known = ", ".join(sorted(set(fields) - set(RESERVED)))
                raise ConfigError(f"{where}: {key}.{name}: not a training configuration "
                                  f"field (known: {known})")
    for key, table in (("fixed", fixed), ("space", space)):
        for name, v in table.items():
            values = (v if isinstance(v, list) else list(v.values()) if isinstance(v, dict)
                      else [v])
            flat = [w for x in values for w in (x if isinstance(x, list) else [x])]
            if not all(isinstance(w, _VALUE_TYPES) for w in flat):
                raise ConfigError(f"{where}: {key}.{name}: values are numbers, strings, "
                                  f"booleans or lists of them, got {v!r}")
    # a plant file named relative to where the sweep is started: made absolute, so a
    # trial (in a folder of its own, maybe on another node) reads the same file
    for table in (fixed, space):
        if isinstance(table.get("plant"), str) and Path(table["plant"]).suffix:
            table["plant"] = str(Path(table["plant"]).resolve())
        elif isinstance(table.get("plant"), list):
            table["plant"] = [str(Path(v).resolve()) if isinstance(v, str) and Path(v).suffix
                              else v for v in table["plant"]]
    both = sorted(set(fixed) & set(space))
    if both:
        raise ConfigError(f"{where}: {', '.join(both)}: both fixed and searched")
    if not space:
        raise ConfigError(f"{where}: space: no field is searched")
    for name, rng in space.items():
        if isinstance(rng, list):
            if not rng:
                raise ConfigError(f"{where}: space.{name}: an empty list")
            if len({json.dumps(v) for v in rng}) != len(rng):
                raise ConfigError(f"{where}: space.{name}: a value is listed twice")
        elif isinstance(rng, dict):
            if search == "grid":
                raise ConfigError(f"{where}: space.{name}: a grid takes a list of values, "
                                  "not a range (ranges are for search = \"optuna\")")
            bad = sorted(set(rng) - set(RANGE_KEYS))
            if bad or "low" not in rng or "high" not in rng:
                raise ConfigError(f"{where}: space.{name}: a range is {{low, high[, log, "
                                  f"int]}}, got keys {', '.join(sorted(rng))}")
            lo, hi = rng["low"], rng["high"]
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in (lo, hi)) or not lo < hi:
                raise ConfigError(f"{where}: space.{name}: an empty range (low {lo!r}, high "
                                  f"{hi!r}): need low < high")
            if rng.get("log") and lo <= 0:
                raise ConfigError(f"{where}: space.{name}: a log range needs low > 0")
        else:
            raise ConfigError(f"{where}: space.{name}: must be a list of values or a range "
                              f"table, got {rng!r}")
    trials = data.get("trials")
    if search == "optuna":
        if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
            raise ConfigError(f"{where}: trials: optuna needs a number of trials >= 1, got "
                              f"{trials!r}")
    elif trials is not None:
        raise ConfigError(f"{where}: trials: only for search = \"optuna\" (a grid runs every "
                          "combination)")
    seed = data.get("sampler_seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"{where}: sampler_seed: must be an integer >= 0, got {seed!r}")
    sweep = Sweep(search=search, fixed=dict(fixed), space=dict(space), trials=trials,
                  sampler_seed=seed)
    # every grid point is a valid configuration; optuna: both ends of every range and
    # every choice, each with the other fields at their first value (a combination
    # that is still bad fails its own trial, which the table records)
    if search == "grid":
        probes = sweep.grid()
    else:
        first = {n: (r[0] if isinstance(r, list) else _cast(r, r["low"]))
                 for n, r in space.items()}
        probes = [first]
        for n, r in space.items():
            for v in (r if isinstance(r, list) else [_cast(r, r["low"]), _cast(r, r["high"])]):
                probes.append({**first, n: v})
    for point in probes:
        try:
            trial_config(sweep, point)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
    return sweep


def _cast(rng: dict, v):
    return int(v) if rng.get("int") else float(v)


def trial_config(sweep: Sweep, point: dict) -> PPOTrainConfig:
    """The training configuration of one trial (the sweep's fixed fields and the
    point's)."""
    values = {k: _value(k, v) for k, v in {**sweep.fixed, **point}.items()}
    try:
        return PPOTrainConfig(**values)
    except TypeError as e:
        raise ConfigError(f"PPOTrainConfig: {e}") from None


def trial_name(index, point: dict) -> str:
    """A trial's folder name: its number (or the searcher's id) and searched values."""
    parts = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in point.items()]
    text = "_".join(parts).replace("/", "-").replace(" ", "")
    head = f"{index:04d}" if isinstance(index, int) else str(index)
    return f"{head}_{text}"[:120]


def _trainable(config: dict) -> None:
    """One Tune trial: a normal training run in its own folder, resumed from its own
    checkpoint if it was retried; reports its best validation's score."""
    from ray import tune

    from agiletrack.learning.train import train
    point = {k: v for k, v in config.items() if not k.startswith("_")}
    sweep = Sweep(**config["_sweep"])
    # a grid's trials are numbered in the order Tune makes them ("<run>_00003"); a
    # searcher's have ids of their own ("940c151c")
    tag = tune.get_context().get_trial_id().rsplit("_", 1)[-1]
    folder = Path(config["_out"]) / TRIAL_FOLDER / trial_name(
        int(tag) if tag.isdigit() else tag, point)
    try:
        cfg = trial_config(sweep, point)
        resume = bool(earlier_run(folder)) and (folder / "checkpoints").is_dir()
        record = train(None if resume else cfg, folder, resume=resume, overwrite=not resume)
    except AgiletrackError as e:  # this trial's configuration: recorded, not retried
        tune.report({"score": math.inf, "error": str(e), "folder": str(folder)})
        return
    best = record["best"]
    tune.report({"score": _score(best), "x_cm": best["x_cm"], "y_cm": best["y_cm"],
                 "crashed": best["crashed"], "out_of_bounds": best["out_of_bounds"],
                 "best_steps": best["steps"], "wall_s": record["wall_s"],
                 "folder": str(folder)})


def _space(sweep: Sweep) -> dict:
    from ray import tune
    out = {}
    for name, rng in sweep.space.items():
        if sweep.search == "grid":
            out[name] = tune.grid_search(list(rng))
        elif isinstance(rng, list):
            out[name] = tune.choice(list(rng))
        elif rng.get("int"):
            out[name] = (tune.lograndint if rng.get("log") else tune.randint)(
                int(rng["low"]), int(rng["high"]) + 1)
        else:
            out[name] = (tune.loguniform if rng.get("log") else tune.uniform)(
                float(rng["low"]), float(rng["high"]))
    return out


def check_out(out) -> None:
    """A sweep writes into a new or empty folder: :class:`ConfigError` otherwise."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    left = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if left:
        raise ConfigError(f"{out}: holds {', '.join(left[:3])}; a sweep writes into a new "
                          "or empty folder")


def run_sweep(sweep: Sweep, out, cluster: ClusterConfig | None = None) -> dict:
    """Run every trial on Ray (embedded on this machine, or ``cluster.address``), each
    on one CPU; write ``sweep.json``, ``summary.md`` and the best trial's policy as
    ``best_policy.npz`` under ``out``; return the sweep document."""
    cluster = cluster if cluster is not None else ClusterConfig(backend="ray")
    if sweep.search == "optuna":
        try:
            import optuna  # noqa: F401
        except ImportError:
            raise MissingExtraError('search = "optuna" needs Optuna: pip install '
                                    '"agiletrack[cluster]"') from None
    out = Path(out).resolve()
    with run_lock(out):
        check_out(out)
        with ray_session(dataclasses.replace(cluster, backend="ray"), probe=SWEEP_IMPORTS):
            rows = _tune(sweep, out)
        rows.sort(key=lambda r: r["trial"])
        done = [r for r in rows if r["error"] is None]
        if not done:
            raise ClusterError(f"every trial of the sweep failed; the first: {rows[0]['error']}")
        best = min(done, key=lambda r: (r["score"], r["trial"]))
        doc = {"format": "agiletrack.sweep/1", "search": sweep.search,
               "fixed": sweep.fixed, "space": sweep.space, "trials": rows,
               "best": best["trial"], "best_policy": str(out / "best_policy.npz")}
        with atomic_path(out / "best_policy.npz") as tmp:
            shutil.copyfile(Path(best["folder"]) / "best_policy.npz", tmp)
        write_text(out / "summary.md", summary_markdown(doc))
        write_text(out / "sweep.json", json.dumps(doc, indent=1, default=str))
    return doc


def _tune(sweep: Sweep, out: Path) -> list[dict]:
    from ray import tune
    space = _space(sweep)
    common = {"_sweep": dataclasses.asdict(sweep), "_out": str(out)}
    search_alg = None
    if sweep.search == "optuna":
        from ray.tune.search.optuna import OptunaSearch
        search_alg = OptunaSearch(metric="score", mode="min", seed=sweep.sampler_seed)
    space = {**space, **common}
    # decision: Tune's own console output (an experiment box, a TensorBoard hint into
    # the embedded session's temporary folder) is off; agiletrack prints the table
    quiet = {"RAY_AIR_NEW_OUTPUT": "0", "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1"}
    saved = {k: os.environ.get(k) for k in quiet}
    os.environ.update(quiet)
    try:
        return _fit(tune, sweep, space, search_alg, out)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _fit(tune, sweep: Sweep, space: dict, search_alg, out: Path) -> list[dict]:
    tuner = tune.Tuner(
        tune.with_resources(_trainable, {"cpu": 1}), param_space=space,
        tune_config=tune.TuneConfig(metric="score", mode="min", search_alg=search_alg,
                                    num_samples=1 if sweep.search == "grid" else sweep.trials),
        run_config=tune.RunConfig(name="sweep", storage_path=str(out / TUNE_FOLDER),
                                  verbose=0, failure_config=tune.FailureConfig(max_failures=2)))
    results = tuner.fit()
    rows = []
    for r in results:
        if r.error is not None:
            raise r.error
        m = r.metrics
        point = {k: v for k, v in r.config.items() if not k.startswith("_")}
        keys = ("score", "x_cm", "y_cm", "crashed", "out_of_bounds", "best_steps", "wall_s")
        rows.append({"trial": Path(m["folder"]).name, **point,
                     **{k: None if m.get("error") else m.get(k) for k in keys},
                     "error": m.get("error"), "folder": m["folder"]})
    return rows


def table(doc: dict) -> list[list[str]]:
    """The sweep's table, one row per trial (``summary.md``, the command line's)."""
    names = list(doc["space"])
    head = ["trial", *names, "score", "x [cm]", "y [cm]", "crashed / OOB", "best at step",
            "wall [s]"]
    body = []
    for r in doc["trials"]:
        cells = [r["trial"] + (" (best)" if r["trial"] == doc["best"] else ""),
                 *[str(r[n]) for n in names]]
        if r["error"] is not None:
            body.append([*cells, f"failed: {r['error']}", "-", "-", "-", "-", "-"])
            continue
        body.append([*cells, f"{r['score']:.2f}", f"{r['x_cm']:.2f}", f"{r['y_cm']:.2f}",
                     f"{r['crashed']} / {r['out_of_bounds']}", f"{r['best_steps']:,}",
                     f"{r['wall_s']:.0f}"])
    return [head, *body]


def summary_markdown(doc: dict) -> str:
    return (f"# agiletrack training sweep: {doc['search']}, {len(doc['trials'])} trials\n\n"
            "Score: the best validation's x + y RMS [cm], plus 100 per crashed or "
            "out-of-bounds run (lower is better).\n\n" + markdown_table(table(doc)))
