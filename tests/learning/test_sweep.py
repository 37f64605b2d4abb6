"""Training sweeps (agiletrack.learning.sweep): the sweep file's checks, and a small
grid on an embedded Ray whose trials are normal run folders and whose best policy
flies as a --policy file."""

import csv
import json

import numpy as np
import pytest

from agiletrack.core.errors import ConfigError
from agiletrack.learning.sweep import load_sweep

TINY_FIXED = """
[fixed]
total_steps = 1024
n_envs = 8
n_steps = 64
n_minibatches = 2
n_epochs = 1
pool_size = 4
eval_every_steps = 512
n_validation = 2
nominal_steps = 0
"""


def write(tmp_path, text, name="sweep.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_grid_is_every_combination_in_the_file_order(tmp_path):
    s = load_sweep(write(tmp_path, TINY_FIXED + "[space]\nseed = [0, 1]\n"
                                               "learning_rate = [3e-4, 1e-3, 3e-3]\n"))
    assert s.search == "grid" and s.n_trials == 6
    assert s.grid()[:2] == [{"seed": 0, "learning_rate": 3e-4}, {"seed": 0, "learning_rate": 1e-3}]


def test_an_optuna_search_takes_ranges_and_choices(tmp_path):
    s = load_sweep(write(tmp_path, 'search = "optuna"\ntrials = 5\nsampler_seed = 3\n'
                         + TINY_FIXED.replace("n_epochs = 1\n", "")
                         + "[space]\nlearning_rate = { low = 1e-4, high = 1e-3, "
                         "log = true }\nn_epochs = { low = 1, high = 4, int = true }\n"
                         "seed = [0, 1]\n"))
    assert (s.search, s.n_trials, s.sampler_seed) == ("optuna", 5, 3)


@pytest.mark.parametrize("text, problem", [
    ("foo = 1\n[space]\nseed = [0]\n", "unknown key foo"),
    ('search = "random"\n[space]\nseed = [0]\n', "search: must be one of grid, optuna"),
    ("[space]\nseed = []\n", "space.seed: an empty list"),
    ("[space]\nseed = [1, 1]\n", "space.seed: a value is listed twice"),
    ("[space]\nlrate = [1e-3]\n", "space.lrate: not a training configuration field"),
    ("[fixed]\nbogus = 2\n[space]\nseed = [0]\n", "fixed.bogus: not a training"),
    ("[fixed]\ntorch_threads = 2\n[space]\nseed = [0]\n", "fixed.torch_threads: not a"),
    ("[fixed]\nseed = 2\n[space]\nseed = [0]\n", "seed: both fixed and searched"),
    ("[fixed]\nseed = 2\n", "space: no field is searched"),
    ("[space]\nlearning_rate = { low = 1e-3, high = 1e-4 }\n", "a grid takes a list"),
    ('search = "optuna"\ntrials = 2\n[space]\nlearning_rate = { low = 1e-3, high = 1e-4 }\n',
     r"space.learning_rate: an empty range \(low 0.001, high 0.0001\)"),
    ('search = "optuna"\ntrials = 2\n[space]\nlearning_rate = { low = 0.0, high = 1e-4, '
     'log = true }\n', "a log range needs low > 0"),
    ('search = "optuna"\ntrials = 2\n[space]\nlearning_rate = { lo = 1, high = 2 }\n',
     "a range is"),
    ('search = "optuna"\n[space]\nseed = [0, 1]\n', "trials: optuna needs a number"),
    ("trials = 3\n[space]\nseed = [0, 1]\n", "trials: only for search"),
    ("[space]\nlearning_rate = [-1.0]\n", "PPOTrainConfig.learning_rate: must be > 0"),
    ("[space]\nseed = 3\n", "space.seed: must be a list of values or a range"),
    ("[space\n", "not TOML"),
    ("[space]\nseed = [1979-05-27]\n", "space.seed: values are numbers, strings"),
    ('search = "optuna"\ntrials = 2\n[space]\nobservation = ["feedforward", "bogus"]\n',
     "PPOTrainConfig.observation"),  # a later choice, checked with the others at their first
])
def test_a_bad_sweep_file_is_one_error_naming_the_file_and_key(tmp_path, text, problem):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match=problem) as e:
        load_sweep(p)
    assert str(e.value).startswith(str(p))


def test_a_file_that_is_not_utf8_is_one_error(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_bytes(b"[space]\nseed = [0]\n# \xff\n")
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_sweep(p)


def test_a_plant_file_is_made_absolute_where_the_sweep_starts(tmp_path, monkeypatch):
    (tmp_path / "p.toml").write_text('format = "agiletrack.plant/1"\nname = "mine"\n')
    monkeypatch.chdir(tmp_path)
    s = load_sweep(write(tmp_path, '[fixed]\nplant = "p.toml"\n[space]\nseed = [0]\n'))
    assert s.fixed["plant"] == str(tmp_path / "p.toml")


def test_a_missing_sweep_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot be read"):
        load_sweep(tmp_path / "nope.toml")


@pytest.mark.slow
def test_a_grid_sweep_on_ray_writes_run_folders_a_table_and_the_best_policy(tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("torch")
    from agiletrack.control import make_controller
    from agiletrack.learning.sweep import run_sweep
    from agiletrack.learning.train import _score
    s = load_sweep(write(tmp_path, TINY_FIXED + "[space]\nseed = [0, 1]\n"))
    doc = run_sweep(s, tmp_path / "out")
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == ["best_policy.npz", "summary.md",
                                                     "sweep.json", "trials", "tune"]
    rows = doc["trials"]
    assert [r["seed"] for r in rows] == [0, 1]
    for r in rows:  # each trial a normal run folder, scored by its best validation
        folder = out / "trials" / r["trial"]
        assert {"best_policy.npz", "policy.npz", "curve.csv", "checkpoints"} <= {
            p.name for p in folder.iterdir()}
        with (folder / "curve.csv").open() as f:
            curve = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
        assert r["score"] == pytest.approx(min(_score(row) for row in curve), rel=1e-4)
    best = min(rows, key=lambda r: r["score"])
    assert doc["best"] == best["trial"]
    assert (out / "best_policy.npz").read_bytes() == (
        out / "trials" / best["trial"] / "best_policy.npz").read_bytes()
    ctrl = make_controller("ppo", policy=out / "best_policy.npz")  # a normal --policy file
    assert ctrl is not None
    assert json.loads((out / "sweep.json").read_text())["best"] == doc["best"]
    assert np.isfinite([r["x_cm"] for r in rows]).all()
    with pytest.raises(ConfigError, match="a sweep writes into a new or empty folder"):
        run_sweep(s, out)


@pytest.mark.slow
def test_an_optuna_search_on_ray_samples_inside_its_ranges(tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("optuna")
    pytest.importorskip("torch")
    from agiletrack.learning.sweep import run_sweep
    s = load_sweep(write(tmp_path, 'search = "optuna"\ntrials = 2\nsampler_seed = 1\n'
                         + TINY_FIXED + "[space]\nlearning_rate = { low = 1e-4, high = 1e-3, "
                         "log = true }\nseed = [0, 1]\n"))
    doc = run_sweep(s, tmp_path / "out")
    rows = doc["trials"]
    assert len(rows) == 2
    for r in rows:
        assert 1e-4 <= r["learning_rate"] <= 1e-3 and r["seed"] in (0, 1)
        assert (tmp_path / "out" / "trials" / r["trial"] / "best_policy.npz").is_file()
    assert (tmp_path / "out" / "best_policy.npz").is_file()
    assert "| trial |" in (tmp_path / "out" / "summary.md").read_text()
