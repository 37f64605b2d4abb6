"""Where the Monte Carlo work runs: shards of vehicles, in this process or on a Ray
cluster (docs/cluster.md).

A job (a comparison, a robustness study, avoidance trials) is cut into
:class:`ShardTask` s. A shard is one batched simulator call over a range of runs, so
numba's batching stays; every random number a run meets is drawn from the job's seed
and the run's own id (counter-based: :func:`agiletrack.core.rng.vehicle_keys`), and
every tracker's command for a vehicle is independent of the batch it flies in. So the
result does not depend on how the runs are cut, where a shard runs, in which order the
shards finish, or how often one is retried: every figure but the timings is
bit-identical to ``Backend.LOCAL`` with one shard (the tests check it).

:func:`run_shards` runs the tasks:

- ``Backend.LOCAL``: one after another in this process;
- ``Backend.RAY``: each shard a Ray task (``num_cpus=1``, the kernels on one thread).
  Without an address Ray starts embedded on this machine with its cores and stops
  afterwards; with one it joins a running cluster (``ray start --head``) and leaves it
  running. Before any shard, every node with CPUs is asked to import agiletrack (a node
  that cannot is named). A worker that dies has its shard retried
  (``ClusterConfig.max_retries``), a shard that raises fails the job.

With a :class:`ShardStore` every finished shard is written (a temporary file, then a
rename) as it completes, under a fingerprint of the whole job; ``resume`` keeps the
shards of the same job and runs only the missing ones.
"""

from __future__ import annotations

import enum
import hashlib
import json
import os
import pickle
import re
import shutil
import socket
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agiletrack.core._io import atomic_path, write_text
from agiletrack.core.errors import AgiletrackError, ConfigError, MissingExtraError


class Backend(enum.Enum):
    """Where the shards run."""

    LOCAL = "local"  # this process, one shard after another
    RAY = "ray"  # Ray tasks: embedded on this machine, or on a running cluster


BACKEND_NAMES = tuple(b.value for b in Backend)
#: runs per shard on Ray when none is given: measured on our 2-core machine
#: (docs/cluster.md#shard-size-and-scaling): a Ray task costs 0.6 ms, a shard's pass over
#: the control steps about 0.4 s; 100 runs cost 1.09-1.26x one batch, and give tens of
#: workers enough shards
DEFAULT_RAY_SHARD_RUNS = 100
CONNECT_TIMEOUT_S = 5.0  # decision: a head that does not answer a TCP connect in 5 s is down
PROBE_TIMEOUT_S = 120.0  # a node's first import of agiletrack (numba cache loads included)
RAY_DEFAULT_PORT = 6379
SHARD_FOLDER = "shards"  # a report folder's finished shards (the ``store`` of a job)
#: what a node must import before it is given a shard: every job's module (and so numba,
#: scipy and the trackers)
PROBE_IMPORTS = ("agiletrack.experiments.report", "agiletrack.experiments.robustness",
                 "agiletrack.experiments.avoid")


class ClusterError(AgiletrackError):
    """The cluster cannot run the job: a node without agiletrack, a head that went away,
    a shard's task that failed beyond its retries."""


@dataclass(frozen=True, kw_only=True)
class ClusterConfig:
    """Where and how the shards run (validated at construction).

    ================  =====  ======================================================
    backend                  :class:`Backend` (or its name)
    address                  ``HOST:PORT`` of a running Ray head; ``None``: Ray
                             starts embedded on this machine (``ray`` only)
    shard_runs        1      runs per shard; ``None``: the whole batch on
                             ``local``, :data:`DEFAULT_RAY_SHARD_RUNS` on ``ray``
    num_cpus          1      CPUs of an embedded Ray (``None``: this machine's)
    max_retries       1      times a shard whose worker died is run again (>= 0)
    ================  =====  ======================================================
    """

    backend: Backend = Backend.LOCAL
    address: str | None = None
    shard_runs: int | None = None
    num_cpus: int | None = None
    max_retries: int = 3

    def __post_init__(self) -> None:
        b = self.backend
        if not isinstance(b, Backend):
            try:
                b = Backend(b)
            except ValueError:
                raise ConfigError(f"ClusterConfig.backend: must be one of "
                                  f"{', '.join(BACKEND_NAMES)}, got {b!r}") from None
            object.__setattr__(self, "backend", b)
        if self.address is not None:
            if b is not Backend.RAY:
                raise ConfigError("ClusterConfig.address: only with the ray backend")
            parse_address(self.address)
        for name, least in (("shard_runs", 1), ("num_cpus", 1), ("max_retries", 0)):
            v = getattr(self, name)
            if v is None and name != "max_retries":
                continue
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < least:
                raise ConfigError(f"ClusterConfig.{name}: must be an integer >= {least}, "
                                  f"got {v!r}")
        if self.num_cpus is not None and (b is not Backend.RAY or self.address is not None):
            raise ConfigError("ClusterConfig.num_cpus: only for an embedded Ray (the ray "
                              "backend without an address)")

    def shard_size(self, batch: int) -> int:
        """Runs per shard for a batch of ``batch`` runs."""
        if self.shard_runs is not None:
            return min(int(self.shard_runs), batch)
        return batch if self.backend is Backend.LOCAL else min(DEFAULT_RAY_SHARD_RUNS, batch)


LOCAL = ClusterConfig()


def parse_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` as ``(host, port)`` (the port is never guessed: a head started
    with ``ray start --head`` listens on 6379 unless told otherwise)."""
    if not isinstance(address, str) or not address.strip():
        raise ConfigError(f"ClusterConfig.address: must be HOST:PORT, got {address!r}")
    host, sep, port = address.strip().rpartition(":")
    if not sep:
        raise ConfigError(f"ClusterConfig.address: must be HOST:PORT (a Ray head's port, "
                          f"{RAY_DEFAULT_PORT} by default), got {address!r}")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"ClusterConfig.address: must be HOST:PORT with a port in "
                          f"1..65535, got {address!r}")
    return host.strip("[]"), int(port)


def check_reachable(address: str) -> None:
    """:class:`ClusterError` unless something answers a TCP connect at ``address``
    within :data:`CONNECT_TIMEOUT_S` (a Ray head's port)."""
    host, port = parse_address(address)
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ClusterError(f"--address {address}: no Ray head answers there "
                           f"({e.strerror or e}); start one with: ray start --head "
                           f"--port {port}") from None


def split_runs(n: int, size: int) -> list[range]:
    """Runs ``0 .. n-1`` cut into consecutive ranges of ``size`` (the last shorter)."""
    return [range(a, min(a + size, n)) for a in range(0, n, size)]


@dataclass(frozen=True)
class ShardTask:
    """One shard: ``fn(payload, progress)`` returns a dict of arrays, numbers, strings
    and lists (what :class:`ShardStore` can write); ``progress(fraction)``, where not
    ``None``, is called as the shard advances (the local backend's bar). ``fn`` is a
    module-level function (a Ray worker imports it by name); ``runs`` weighs the shard
    in the progress."""

    key: str
    fn: Callable[[Any], dict]
    payload: Any
    runs: int


@dataclass
class ShardRun:
    """What :func:`run_shards` gives: the results in task order and how they came."""

    results: list
    reused: int = 0  # shards taken from the store
    ran: int = 0
    seconds: list = field(default_factory=list)  # each shard's compute time (None if reused)
    nodes: dict = field(default_factory=dict)  # host -> shards it ran
    wall_s: float = 0.0
    backend: str = "local"

    def as_dict(self) -> dict:
        ran = [s for s in self.seconds if s is not None]
        return {"backend": self.backend, "shards": len(self.results), "ran": self.ran,
                "reused": self.reused, "nodes": dict(sorted(self.nodes.items())),
                "shard_s_median": float(np.median(ran)) if ran else None,
                "shard_s_max": float(np.max(ran)) if ran else None,
                "shard_s_total": float(np.sum(ran)),
                "wall_s": self.wall_s}


# ------------------------------------------------------------------ the shard store
_ARRAY = "__array__"
_PICKLE = "__pickle__"
STORE_FORMAT = "agiletrack.shards/1"
_PLAIN = (str, int, float, bool, type(None))


def _encode(obj, arrays: dict):
    if isinstance(obj, np.ndarray):
        name = f"a{len(arrays)}"
        arrays[name] = obj
        return {_ARRAY: name}
    if isinstance(obj, dict):
        if _ARRAY in obj or _PICKLE in obj:
            raise ConfigError(f"ShardStore: a result may not hold the keys {_ARRAY!r}, "
                              f"{_PICKLE!r}")
        return {str(k): _encode(v, arrays) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_encode(v, arrays) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, _PLAIN):
        return obj
    # decision: an object that is not data (a recording's trajectories) is pickled; a
    # store is read back only by --resume of the same job, in a folder the user wrote
    name = f"p{len(arrays)}"
    arrays[name] = np.frombuffer(pickle.dumps(obj), dtype=np.uint8)
    return {_PICKLE: name}


def _decode(obj, arrays):
    if isinstance(obj, dict):
        if set(obj) == {_ARRAY}:
            return arrays[obj[_ARRAY]]
        if set(obj) == {_PICKLE}:
            return pickle.loads(arrays[obj[_PICKLE]].tobytes())
        return {k: _decode(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v, arrays) for v in obj]
    return obj


def job_fingerprint(description: dict, *parts: bytes) -> str:
    """sha256 of a job: its description (JSON) and any bytes that decide its results."""
    h = hashlib.sha256(json.dumps(description, sort_keys=True, default=str).encode())
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()


class ShardStore:
    """Finished shards of one job in ``folder``: ``job.json`` (the job's description and
    fingerprint) and one ``<key>.npz`` per shard (arrays, the rest as JSON, and pickled
    only what is not data), each written to a temporary file and renamed.

    The fingerprint is over the description (JSON, shown in a refusal) and ``inputs``,
    the bytes of whatever else decides the results (a pickled controller, a
    configuration's repr). The description gains the store's format and agiletrack's
    version (a shard of another version may hold other bits), and :func:`run_shards`
    adds the job's cut (:meth:`bind`): a shard is kept only by the same job cut the
    same way."""

    def __init__(self, folder, description: dict, *inputs: bytes):
        import agiletrack
        self.folder = Path(folder)
        self.description = {**description, "format": STORE_FORMAT,
                            "agiletrack": agiletrack.__version__}
        self.fingerprint = job_fingerprint(self.description, *inputs)

    def bind(self, tasks) -> None:
        """Make the cut part of the job: every shard's key and number of runs."""
        cut = [[t.key, t.runs] for t in tasks]
        digest = hashlib.sha256(json.dumps(cut).encode()).hexdigest()
        self.description = {**self.description, "shards": len(cut), "cut": digest[:16]}
        self.fingerprint = job_fingerprint(self.description, self.fingerprint.encode())

    def kept(self, resume: bool) -> bool:
        """Whether the folder's shards are kept: with ``resume``, those of this same job
        (:class:`ConfigError` if it holds another job's). Reads only."""
        job = self.folder / "job.json"
        if resume and job.is_file():
            try:
                old = json.loads(job.read_text())
            except (OSError, ValueError) as e:
                raise ConfigError(f"resume: {job}: unreadable ({e}); run without --resume "
                                  "to start afresh") from None
            if old.get("fingerprint") != self.fingerprint:
                was = old.get("description", {})
                diff = sorted(k for k in set(was) | set(self.description)
                              if was.get(k) != self.description.get(k))
                cut = {"cut", "shards", "shard_runs"}
                if diff and set(diff) <= cut:
                    why = ("it was cut into other shards: give the --shard-runs it had, "
                           f"{was.get('shard_runs')}")
                elif diff:  # the settings that differ (the cut follows from them)
                    why = f"it differs in {', '.join(k for k in diff if k not in cut)}"
                else:
                    why = "its settings or inputs differ"
                raise ConfigError(f"resume: {self.folder} holds the shards of another job "
                                  f"({why}); run without --resume to start afresh")
            return True
        return False

    def start(self) -> None:
        """An empty store for the job: any earlier shards removed; the folder and its
        ``job.json`` made with the first shard saved (a job that fails before any shard
        finishes leaves no folder)."""
        if self.folder.exists():
            shutil.rmtree(self.folder)

    def tidy(self) -> None:
        """Remove the temporary files a killed run left (a shard it was writing)."""
        for p in self.folder.glob(".*"):
            if p.is_file():
                p.unlink(missing_ok=True)

    def _open(self) -> None:
        if not (self.folder / "job.json").is_file():
            self.folder.mkdir(parents=True, exist_ok=True)
            write_text(self.folder / "job.json", json.dumps(
                {"format": STORE_FORMAT, "fingerprint": self.fingerprint,
                 "description": self.description}, indent=1, default=str))

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def load(self, key: str):
        """The stored result of shard ``key``, or ``None``."""
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files if k != "__doc__"}
                doc = json.loads(str(z["__doc__"]))
            return _decode(doc, arrays)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, ImportError,
                AttributeError, pickle.UnpicklingError) as e:
            raise ConfigError(f"resume: {path}: unreadable ({type(e).__name__}: {e}); remove "
                              "it (its shard runs again) or run without --resume") from None

    def save(self, key: str, result: dict) -> None:
        self._open()
        arrays: dict = {}
        doc = _encode(result, arrays)
        with atomic_path(self._path(key)) as tmp, open(tmp, "wb") as f:
            np.savez(f, __doc__=np.array(json.dumps(doc)), **arrays)


# ------------------------------------------------------------------ running the shards
def _run_one(fn, payload, progress=None) -> dict:
    """A shard's work, timed, with where it ran (a Ray task's body)."""
    t0 = time.perf_counter()
    result = fn(payload, progress)
    return {"result": result, "seconds": time.perf_counter() - t0,
            "host": socket.gethostname()}


def _ray_task(fn, payload) -> dict:
    """A Ray worker's shard: its kernels on one thread (each task holds one CPU)."""
    import numba
    import ray
    numba.set_num_threads(1)
    answer = _run_one(fn, payload)
    answer["host"] += f"/{ray.get_runtime_context().get_node_id()[:8]}"  # nodes may share a host
    return answer


def _probe(imports=PROBE_IMPORTS) -> dict:
    """What a node answers before the job: its host and agiletrack's version, once it
    has imported what a shard needs (numba, scipy: a node missing one is named)."""
    import importlib

    import agiletrack
    for name in imports:
        importlib.import_module(name)
    return {"host": socket.gethostname(), "version": agiletrack.__version__}


def run_shards(tasks: list[ShardTask], cluster: ClusterConfig | None = None, *,
               store: ShardStore | None = None, resume: bool = False,
               progress: Callable[[float, int], None] | None = None) -> ShardRun:
    """Run every task (module doc) and return their results in task order.

    ``progress(done_runs, total_runs)`` is called as shards finish (``runs`` weights).
    With ``store``, finished shards are written as they complete; ``resume`` keeps the
    stored shards of the same job (:meth:`ShardStore.kept`).  Nothing is written before
    the backend is ready (Ray connected and its nodes checked).
    """
    cluster = cluster if cluster is not None else LOCAL
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ConfigError("run_shards: two shards share a key")
    t0 = time.perf_counter()
    out = ShardRun(results=[None] * len(tasks), seconds=[None] * len(tasks),
                   backend=cluster.backend.value)
    total = sum(t.runs for t in tasks)
    done = 0.0
    if store is not None:
        store.bind(tasks)
    keep = store is not None and store.kept(resume)
    if keep:
        for i, t in enumerate(tasks):
            r = store.load(t.key)
            if r is not None:
                out.results[i] = r
                out.reused += 1
                done += t.runs
    todo = [i for i, r in enumerate(out.results) if r is None]

    def finish(i: int, answer: dict) -> None:
        nonlocal done
        if store is not None:
            store.save(tasks[i].key, answer["result"])
        out.results[i] = answer["result"]
        out.seconds[i] = answer["seconds"]
        out.nodes[answer["host"]] = out.nodes.get(answer["host"], 0) + 1
        out.ran += 1
        done += tasks[i].runs
        if progress is not None:
            progress(done, total)

    def begin() -> None:
        if store is not None and not keep:
            store.start()
        elif keep:
            store.tidy()
        if progress is not None:
            progress(done, total)

    if not todo:
        begin()
    elif cluster.backend is Backend.LOCAL:
        begin()
        for i in todo:
            sub = None
            if progress is not None:
                def sub(f, base=done, w=tasks[i].runs):
                    progress(base + f * w, total)
            finish(i, _run_one(tasks[i].fn, tasks[i].payload, sub))
    else:
        with ray_session(cluster) as ray:
            begin()
            _run_on_ray(ray, tasks, todo, cluster, finish)
    out.wall_s = time.perf_counter() - t0
    return out


def require_ray():
    """Ray, or :class:`MissingExtraError` naming the extra."""
    try:
        import ray
    except ImportError:
        raise MissingExtraError('the ray backend needs Ray: pip install "agiletrack[cluster]"'
                                ) from None
    return ray


class ray_session:
    """A context: Ray connected (or started embedded) and checked; on exit disconnected,
    and an embedded Ray stopped (no Ray process left behind).

    Decision: while it is open, this process's ``sys.stdout`` is its ``sys.stderr``.
    Ray's driver prints the cluster's events (a worker that died, its shard retried) to
    ``sys.stdout`` from a thread of its own, and a ``--json`` document must be the only
    text on stdout; agiletrack itself writes nothing while a job runs."""

    def __init__(self, cluster: ClusterConfig, probe=PROBE_IMPORTS):
        self.cluster = cluster
        self.probe = tuple(probe)
        self.ray = None
        self._stdout = None

    def __enter__(self):
        import sys
        ray = require_ray()
        c = self.cluster
        if ray.is_initialized():
            raise ClusterError("a Ray session is already open in this process")
        self._stdout, sys.stdout = sys.stdout, sys.stderr
        try:
            return self._start(ray, c)
        except BaseException:
            sys.stdout = self._stdout
            raise

    def _start(self, ray, c):
        opts = {"include_dashboard": False, "log_to_driver": False,
                "logging_level": "ERROR", "configure_logging": True}
        if c.address is not None:
            host, port = parse_address(c.address)
            check_reachable(c.address)
            opts.pop("include_dashboard")
            try:
                ray.init(address=f"{host}:{port}", **opts)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise ClusterError(f"--address {c.address}: Ray could not join that "
                                   f"cluster: {str(e).splitlines()[0]}") from None
        else:
            try:
                ray.init(num_cpus=c.num_cpus or os.cpu_count() or 1, **opts)
            except (ConnectionError, RuntimeError, OSError) as e:  # its daemons did not start
                raise ClusterError(f"Ray could not start on this machine: "
                                   f"{str(e).splitlines()[0]}") from None
        self.ray = ray
        try:
            _check_nodes(ray, self.probe)
        except BaseException:
            ray.shutdown()
            raise
        return ray

    def __exit__(self, *exc):
        import sys
        try:
            self.ray.shutdown()
        finally:
            sys.stdout = self._stdout
        return False


def _check_nodes(ray, imports=PROBE_IMPORTS) -> None:
    """Every alive node with CPUs imports agiletrack, of this version, and ``imports``:
    else one line naming the node."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    import agiletrack

    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU")]
    if not nodes:
        raise ClusterError("the Ray cluster has no node with a CPU to run shards on")
    probe = ray.remote(num_cpus=0, max_retries=0)(_probe)
    refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
        n["NodeID"], soft=False)).remote(tuple(imports)) for n in nodes]
    for n, ref in zip(nodes, refs, strict=True):
        where = f"Ray node {n.get('NodeManagerAddress')} ({n['NodeID'][:12]})"
        try:
            answer = ray.get(ref, timeout=PROBE_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001  (Ray wraps the worker's error in its own types)
            text = str(e)
            missing = re.findall(r"No module named '([\w.]+)'", text)
            if missing:
                top = missing[-1].split(".")[0]
                what = ("agiletrack" if top == "agiletrack" else
                        f"{top}, which agiletrack needs")
                raise ClusterError(f"{where}: cannot import {what} (no module named "
                                   f"{missing[-1]!r} there); install agiletrack[cluster] "
                                   f"{agiletrack.__version__} on every node") from None
            raise ClusterError(f"{where}: did not answer ({text.splitlines()[0]})") from None
        if answer["version"] != agiletrack.__version__:
            raise ClusterError(f"{where} ({answer['host']}): runs agiletrack "
                               f"{answer['version']}, this driver {agiletrack.__version__}; "
                               "install the same version on every node")


def _run_on_ray(ray, tasks, todo, cluster: ClusterConfig, finish) -> None:
    """Tasks ``todo`` (indices of ``tasks``) as Ray tasks; ``finish(i, answer)`` as each
    completes, in any order."""
    remote = ray.remote(num_cpus=1, max_retries=cluster.max_retries,
                        retry_exceptions=False)(_ray_task)
    pending = {remote.remote(tasks[i].fn, tasks[i].payload): i for i in todo}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    answer = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    cause = e.cause if getattr(e, "cause", None) is not None else e
                    if isinstance(cause, AgiletrackError):
                        raise cause from None
                    raise
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.OutOfMemoryError) as e:
                    raise ClusterError(f"shard {i}: its worker died {cluster.max_retries + 1} "
                                       f"times ({type(e).__name__}); giving up") from None
                except (ray.exceptions.ObjectLostError, ray.exceptions.RaySystemError) as e:
                    raise ClusterError(f"shard {i}: the cluster lost it ({type(e).__name__}: "
                                       f"{str(e).splitlines()[0]})") from None
                finish(i, answer)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
