"""The Ray backend: embedded on this machine, a worker killed mid-job, an interrupted
driver resumed, and a two-node cluster on loopback addresses (a head and a worker
started with ``ray start``, stopped with ``ray stop`` whatever happens). Every result
is compared bit for bit with the local backend's."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")  # a dependency of Ray's

from helpers import CLI, cli_env, cli_error_line, run_cli
from helpers import comparison_figures as figures

from agiletrack.core.plant import REALISTIC
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.cluster import ClusterConfig
from agiletrack.experiments.report import run_comparison

pytestmark = pytest.mark.e2e  # Ray's own processes, sockets on loopback
RAY = str(Path(sys.executable).parent / "ray")
CFG = SimConfig(plant=REALISTIC)
STEP_TIMEOUT_S = 120.0


def ray_processes() -> list:
    """This machine's Ray daemons (a raylet, the GCS)."""
    out = []
    for p in psutil.process_iter(["name", "cmdline"]):
        text = " ".join(p.info["cmdline"] or []) + " " + (p.info["name"] or "")
        if "raylet" in text or "gcs_server" in text:
            out.append(p)
    return out


@pytest.fixture(scope="module")
def local_doc():
    """The reference: pid and cem on 6 runs of the realistic domain, one process."""
    return run_comparison(["pid", "cem"], n=6, seed=2, config=CFG)


def test_embedded_ray_gives_the_local_figures_and_leaves_no_ray_behind(local_doc):
    assert not ray_processes()
    doc = run_comparison(["pid", "cem"], n=6, seed=2, config=CFG,
                         cluster=ClusterConfig(backend="ray", shard_runs=2))
    assert figures(doc) == figures(local_doc)
    assert doc["cluster"]["backend"] == "ray" and doc["cluster"]["ran"] == 6
    deadline = time.monotonic() + 30
    while ray_processes() and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not ray_processes()


def _compare_args(out, *extra):
    return [*CLI, "compare", "--controllers", "pid,cem", "--n", "6", "--seed", "2",
            "--domain", "realistic", "--shard-runs", "1", "--out", str(out), "--json", *extra]


def test_a_worker_killed_mid_job_has_its_shard_retried(local_doc, tmp_path):
    """SIGKILL to a Ray worker while it runs a shard: Ray runs the shard again, the
    report is complete and the same."""
    proc = subprocess.Popen(_compare_args(tmp_path / "rep", "--backend", "ray"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=cli_env())
    killed = None
    deadline = time.monotonic() + STEP_TIMEOUT_S
    try:
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            for p in psutil.process_iter(["cmdline"]):
                if "ray::_ray_task" in " ".join(p.info["cmdline"] or []):
                    p.send_signal(signal.SIGKILL)
                    killed = p.pid
                    break
            time.sleep(0.05)
        out, err = proc.communicate(timeout=STEP_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "no worker was seen running a shard"
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert figures(doc) == figures(local_doc)
    assert doc["cluster"]["shards"] == doc["cluster"]["ran"] == 12


def _shards(out) -> list:
    """The finished shards in a report folder (not a temporary file being written)."""
    return [p for p in (out / "shards").glob("*.npz") if not p.name.startswith(".")]


def test_an_interrupted_driver_resumes_with_only_the_missing_shards(local_doc, tmp_path):
    """The driver killed (SIGKILL, local backend: nothing to stop it cleanly) once some
    shards are in the report folder; --resume runs only the others."""
    out = tmp_path / "rep"
    proc = subprocess.Popen(_compare_args(out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=cli_env())
    deadline = time.monotonic() + STEP_TIMEOUT_S
    try:
        while len(_shards(out)) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = len(_shards(out))
    assert 3 <= kept < 12
    assert not (out / "metrics.json").exists()
    r = subprocess.run(_compare_args(out, "--resume", "--backend", "ray"), check=False,
                       capture_output=True,
                       text=True, timeout=STEP_TIMEOUT_S, env=cli_env())
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert (doc["cluster"]["reused"], doc["cluster"]["ran"]) == (kept, 12 - kept)
    assert figures(doc) == figures(local_doc)
    assert json.loads((out / "metrics.json").read_text())["suite"]["n"] == 6
    assert not [p for p in (out / "shards").iterdir() if p.name.startswith(".")]  # tidied


# ------------------------------------------------------------------ a two-node cluster
def _free_tcp_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray(*args, env=None):
    e = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", **(env or {}))
    return subprocess.run([RAY, *args], capture_output=True, text=True, timeout=STEP_TIMEOUT_S,
                          env=e, check=False)


@pytest.fixture(scope="module")
def two_nodes():
    """A head and a worker, one CPU each, on loopback; ``ray stop`` afterwards."""
    assert not ray_processes(), "a Ray is already running on this machine"
    port = _free_tcp_port()
    address = f"127.0.0.1:{port}"
    try:
        r = _ray("start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                 "--num-cpus", "1", "--include-dashboard", "false")
        assert r.returncode == 0, r.stderr
        r = _ray("start", "--address", address, "--node-ip-address", "127.0.0.1",
                 "--num-cpus", "1")
        assert r.returncode == 0, r.stderr
        yield address
    finally:
        _ray("stop", "--force")


def test_a_two_node_cluster_gives_the_local_figures(two_nodes, local_doc, tmp_path):
    r = subprocess.run(_compare_args(tmp_path / "rep", "--backend", "ray", "--address",
                                     two_nodes), check=False, capture_output=True, text=True,
                       timeout=STEP_TIMEOUT_S, env=cli_env())
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert figures(doc) == figures(local_doc)
    assert len(doc["cluster"]["nodes"]) == 2  # both nodes ran shards
    assert sum(doc["cluster"]["nodes"].values()) == 12
    assert ray_processes()  # a cluster it joined is left running


def test_a_robustness_study_on_two_nodes_is_the_local_one(two_nodes, tmp_path):
    args = ["robustness", "--controllers", "lqi", "--n", "3", "--perturbations",
            "latency,motor_lag", "--no-figure", "--json"]
    a = json.loads(run_cli(*args, "--out", tmp_path / "a").stdout)
    r = run_cli(*args, "--out", tmp_path / "b", "--backend", "ray", "--address", two_nodes,
                "--shard-runs", "2")
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)
    for d in (a, b):
        d.pop("cluster")
        for t in d["results"].values():
            t.pop("wall_s")
    assert a == b


def test_a_node_without_agiletrack_is_named_before_any_work(two_nodes, tmp_path):
    """A third node whose Python cannot import agiletrack (a site hook hides it): one
    line naming that node, exit 2, no report folder."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import sys\n"
        "class _Hide:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'agiletrack':\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, _Hide())\n")
    r = _ray("start", "--address", two_nodes, "--node-ip-address", "127.0.0.1",
             "--num-cpus", "1", env={"PYTHONPATH": str(hook)})
    assert r.returncode == 0, r.stderr
    res = run_cli("compare", "--controllers", "pid", "--n", "2", "--backend", "ray",
                  "--address", two_nodes, "--out", tmp_path / "rep")
    line = cli_error_line(res, code=2)
    assert "cannot import agiletrack" in line and "Ray node" in line
    assert "agiletrack[cluster]" in line
    assert not (tmp_path / "rep").exists()
