"""Shards (agiletrack.experiments.cluster) in this process: however the runs are cut,
every figure but the timings is the same; finished shards are kept and a resumed job
runs only the missing ones. The Ray backend is tested in test_cluster_ray.py."""


import numpy as np
import pytest
from helpers import comparison_figures as figures

from agiletrack.control import CONTROLLERS
from agiletrack.core._io import report_folder
from agiletrack.core.errors import ConfigError
from agiletrack.core.plant import REALISTIC
from agiletrack.core.sim import SimConfig
from agiletrack.experiments import cluster as C
from agiletrack.experiments.avoid import AvoidConfig, run_trials
from agiletrack.experiments.report import run_comparison
from agiletrack.experiments.robustness import STANDARD_SET, run_robustness

REALISTIC_CFG = SimConfig(plant=REALISTIC)  # every run's own plant and noise draws


@pytest.fixture(scope="module")
def whole():
    """pid and cem on 7 runs of the realistic domain, one batch per tracker."""
    return run_comparison(["pid", "cem"], n=7, seed=4, config=REALISTIC_CFG, figure_run=5)


@pytest.mark.parametrize("shard_runs", [1, 3, 7])
def test_a_comparison_cut_into_shards_is_the_whole_batch_bit_for_bit(whole, shard_runs):
    doc = run_comparison(["pid", "cem"], n=7, seed=4, config=REALISTIC_CFG, figure_run=5,
                         cluster=C.ClusterConfig(shard_runs=shard_runs))
    assert figures(doc) == figures(whole)
    assert doc["cluster"]["shards"] == 2 * -(-7 // shard_runs)
    assert doc["cluster"]["ran"] == doc["cluster"]["shards"]


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_tracker_flies_a_vehicle_alone_as_in_the_whole_batch(name):
    """Shards of 1 (a vehicle alone) and of 3 (a vehicle's place in a block of rows:
    BLAS's gemm summed those differently, 1e-14 apart, before core.rowmath)."""
    whole = run_comparison([name], n=4, seed=9, config=REALISTIC_CFG)
    for shard_runs in (1, 3):
        doc = run_comparison([name], n=4, seed=9, config=REALISTIC_CFG,
                             cluster=C.ClusterConfig(shard_runs=shard_runs))
        assert figures(doc) == figures(whole), shard_runs


def test_the_recorded_run_comes_from_its_shard(whole, tmp_path):
    """The figure's run (5) lies in the third shard of 2: its recording is that run's."""
    a = run_comparison(["pid"], n=7, seed=4, config=REALISTIC_CFG, figure_run=5, out=tmp_path / "a",
                       cluster=C.ClusterConfig(shard_runs=2))
    b = run_comparison(["pid"], n=7, seed=4, config=REALISTIC_CFG, figure_run=5, out=tmp_path / "b")
    assert figures(a) == figures(b)
    # the tracking figure draws the same flight
    assert (tmp_path / "a" / "tracking.png").stat().st_size > 0


def test_a_resumed_comparison_runs_only_the_missing_shards(whole, tmp_path):
    store = tmp_path / "shards"
    kw = {"n": 7, "seed": 4, "config": REALISTIC_CFG, "figure_run": 5, "store": store,
          "cluster": C.ClusterConfig(shard_runs=3)}
    first = run_comparison(["pid", "cem"], **kw)
    files = sorted(p.name for p in store.glob("*.npz"))
    assert files == [f"{t}.{j:04d}.npz" for t in ("cem", "pid") for j in range(3)]
    (store / "cem.0001.npz").unlink()  # as if the driver was stopped before that shard
    (store / "pid.0002.npz").unlink()
    again = run_comparison(["pid", "cem"], **kw, resume=True)
    assert (again["cluster"]["ran"], again["cluster"]["reused"]) == (2, 4)
    assert figures(again) == figures(first) == figures(whole)
    # without --resume the store starts afresh
    fresh = run_comparison(["pid", "cem"], **kw)
    assert (fresh["cluster"]["ran"], fresh["cluster"]["reused"]) == (6, 0)


@pytest.mark.parametrize("change, field", [
    ({"n": 8}, "n"), ({"seed": 5}, "seed"), ({"config": SimConfig()}, "plant"),
    ({"cluster": C.ClusterConfig(shard_runs=2)},
     "cut into other shards: .*--shard-runs it had, 3")])
def test_resume_refuses_the_shards_of_another_job(tmp_path, change, field):
    kw = {"n": 7, "seed": 4, "config": REALISTIC_CFG, "store": tmp_path / "s",
          "cluster": C.ClusterConfig(shard_runs=3)}
    run_comparison(["pid"], **kw)
    before = sorted(p.name for p in (tmp_path / "s").iterdir())
    with pytest.raises(ConfigError, match=f"resume: .* another job .*{field}"):
        run_comparison(["pid"], **(kw | change), resume=True)
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == before


def test_a_robustness_study_resumed_with_another_cut_is_refused(tmp_path):
    """Shards are ranges of a batch: resumed with another --shard-runs, the stored ones
    would land on the wrong runs (the same count of shards is not enough)."""
    from agiletrack.reference.suites import thesis_suite
    kw = {"trackers": ["pid"], "n_runs": 4, "seed": 1, "perturbations": ["latency"],
          "trajectories": thesis_suite(4, first_seed=1), "store": tmp_path / "s"}
    run_robustness(**kw, cluster=C.ClusterConfig(shard_runs=3))
    with pytest.raises(ConfigError, match="cut into other shards: give the --shard-runs it had, 3"):
        run_robustness(**kw, cluster=C.ClusterConfig(shard_runs=2), resume=True)
    again = run_robustness(**kw, cluster=C.ClusterConfig(shard_runs=3), resume=True)
    assert again.cluster["ran"] == 0 and again.cluster["reused"] == again.cluster["shards"]


def test_resume_tells_two_policies_apart_by_their_bits(tmp_path):
    """A policy is the controller's state: the same command with another policy file is
    another job."""
    from pathlib import Path

    import agiletrack
    shipped = Path(agiletrack.__file__).parent / "policies"
    kw = {"n": 1, "store": tmp_path / "s"}
    run_comparison(["ppo"], **kw,
                   controller_options={"ppo": {"policy": shipped / "ppo_tracking.npz"}})
    with pytest.raises(ConfigError, match=r"another job .*inputs differ"):
        run_comparison(["ppo"], **kw, resume=True, controller_options={
            "ppo": {"policy": shipped / "ppo_tracking_nominal.npz"}})


def test_robustness_cut_into_shards_is_the_whole_batch_bit_for_bit(tmp_path):
    from agiletrack.reference.suites import thesis_suite
    trajs = thesis_suite(3, first_seed=7)
    perts = [p for p in STANDARD_SET if p.name in ("latency", "mocap_noise")]
    kw = {"trackers": ["lqi"], "n_runs": 3, "seed": 7, "perturbations": perts,
          "trajectories": trajs}
    a = run_robustness(**kw).as_dict()
    b = run_robustness(**kw, cluster=C.ClusterConfig(shard_runs=2),
                       store=tmp_path / "s").as_dict()
    assert b["cluster"]["shards"] > a["cluster"]["shards"]
    for d in (a, b):
        d.pop("cluster")
        for t in d["results"].values():
            t.pop("wall_s")
    assert a == b


def test_avoid_trials_cut_into_shards_are_the_same_trials(tmp_path):
    from agiletrack.control import make_controller

    def planner_free(doc):
        doc = {k: v for k, v in doc.items() if "planner" not in k and k != "cluster"}
        doc["runs"] = [{k: v for k, v in r.items() if "planner" not in k} for r in doc["runs"]]
        return doc
    cfg = AvoidConfig()
    a = run_trials(lambda: make_controller("lqi"), 3, cfg, first_seed=2, record=True)
    b = run_trials(lambda: make_controller("lqi"), 3, cfg, first_seed=2, record=True,
                   cluster=C.ClusterConfig(shard_runs=2), store=tmp_path / "s")
    again = run_trials(lambda: make_controller("lqi"), 3, cfg, first_seed=2, record=True,
                       cluster=C.ClusterConfig(shard_runs=2), store=tmp_path / "s",
                       resume=True)
    assert again["cluster"]["reused"] == 2 and again["cluster"]["ran"] == 0
    ra, rb, rc = (planner_free(d) for d in (a, b, again))
    for d in (ra, rb, rc):  # recordings: compared as arrays below
        d["recs"] = [r.pop("recording") for r in d["runs"]]
    assert ra["runs"] == rb["runs"] == rc["runs"]
    for x, y in zip(ra["recs"], rc["recs"], strict=True):
        assert np.array_equal(x["state"], y["state"])
        assert x["obstacles"].centers_m.tolist() == y["obstacles"].centers_m.tolist()


# ------------------------------------------------------------------ the parts
def test_the_store_writes_arrays_and_data_and_reads_them_back(tmp_path):
    s = C.ShardStore(tmp_path / "s", {"job": "t"}, b"f0")
    assert not s.kept(resume=True)  # nothing there yet
    s.start()
    value = {"a": np.arange(5.0), "b": [1, 2.5, "x", None, True], "c": {"d": np.int64(3)},
             "e": (np.zeros((2, 3), dtype=bool), 4), "f": slice(1, 3)}
    s.save("k.0000", value)
    back = s.load("k.0000")
    assert np.array_equal(back["a"], value["a"]) and back["a"].dtype == np.float64
    assert back["b"] == [1, 2.5, "x", None, True] and back["c"] == {"d": 3}
    assert back["e"][0].dtype == bool and back["e"][1] == 4
    assert back["f"] == slice(1, 3)  # not data: pickled
    assert s.load("k.0001") is None
    assert not list((tmp_path / "s").glob(".*"))  # no temporary file left
    with pytest.raises(ConfigError, match="may not hold"):
        s.save("k.0002", {"__array__": 1})
    assert C.ShardStore(tmp_path / "s", {"job": "t"}, b"f0").kept(resume=True)
    (tmp_path / "s" / "k.0003.npz").write_bytes(b"not a zip")  # a damaged file
    with pytest.raises(ConfigError, match=r"k\.0003\.npz: unreadable .*remove it"):
        s.load("k.0003")
    with pytest.raises(ConfigError, match="another job"):
        C.ShardStore(tmp_path / "s", {"job": "u"}, b"f1").kept(resume=True)


@pytest.mark.parametrize("kwargs, field", [
    ({"backend": "slurm"}, "ClusterConfig.backend"),
    ({"address": "127.0.0.1:6379"}, "ClusterConfig.address"),  # the local backend
    ({"backend": "ray", "address": "host:notaport"}, "ClusterConfig.address"),
    ({"backend": "ray", "address": "host:70000"}, "ClusterConfig.address"),
    ({"backend": "ray", "address": " "}, "ClusterConfig.address"),
    ({"shard_runs": 0}, "ClusterConfig.shard_runs"),
    ({"shard_runs": 1.5}, "ClusterConfig.shard_runs"),
    ({"max_retries": -1}, "ClusterConfig.max_retries"),
    ({"num_cpus": 2}, "ClusterConfig.num_cpus"),  # only for an embedded Ray
])
def test_cluster_config_refuses_bad_fields(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        C.ClusterConfig(**kwargs)


def test_shard_sizes_and_cuts():
    assert [list(r) for r in C.split_runs(5, 2)] == [[0, 1], [2, 3], [4]]
    assert C.ClusterConfig().shard_size(500) == 500  # local: the whole batch
    assert C.ClusterConfig(backend="ray").shard_size(500) == C.DEFAULT_RAY_SHARD_RUNS
    assert C.ClusterConfig(backend="ray").shard_size(30) == 30
    assert C.ClusterConfig(shard_runs=64).shard_size(10) == 10
    with pytest.raises(ConfigError, match="must be HOST:PORT"):
        C.parse_address("head")  # no port guessed
    assert C.parse_address("10.0.0.2:6380") == ("10.0.0.2", 6380)


def test_an_address_nobody_answers_is_one_error_before_any_work():
    import socket
    with socket.socket() as s:  # a port with nothing listening: bound, never listened on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(C.ClusterError, match=f"--address 127.0.0.1:{port}: no Ray head"):
            C.check_reachable(f"127.0.0.1:{port}")


def test_the_report_folder_keeps_the_shards_across_the_swap(tmp_path):
    target = tmp_path / "rep"
    with report_folder(target, ("a.txt",), keep=("shards",)) as tmp:
        (target / "shards").mkdir(parents=True)  # written into the target as the job runs
        (target / "shards" / "x.npz").write_bytes(b"1")
        (tmp / "a.txt").write_text("report")
    assert sorted(p.name for p in target.iterdir()) == ["a.txt", "shards"]
    assert (target / "shards" / "x.npz").read_bytes() == b"1"
    with report_folder(target, ("a.txt",), keep=("shards",)) as tmp:  # a folder kept is allowed
        (tmp / "a.txt").write_text("again")
    assert (target / "shards" / "x.npz").is_file()
    with pytest.raises(ConfigError, match="shards"), report_folder(target, ("a.txt",)):
        pass  # without keep, the folder is not this report's


def test_two_shards_with_one_key_are_refused():
    t = C.ShardTask("k", lambda p, progress=None: {}, None, 1)
    with pytest.raises(ConfigError, match="share a key"):
        C.run_shards([t, t])


def test_the_ray_backend_without_ray_names_the_extra(monkeypatch):
    import builtins

    from agiletrack.core.errors import MissingExtraError
    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(MissingExtraError, match=r"agiletrack\[cluster\]"):
        C.require_ray()
