"""The robustness benchmark: every tracker against a standard named set of plant
perturbations, each at several magnitudes, and the ``realistic`` domain
(docs/robustness.md).

A :class:`Perturbation` is one :class:`~agiletrack.core.plant.PlantModel` field (or a
small group) swept over magnitudes that start at the nominal plant (``0``, or ``1``
for a factor) and run from typical to harsh.  :data:`STANDARD_SET` is the named set;
:func:`run_robustness` flies every tracker on the first ``n_runs`` runs of the thesis
suite under every (perturbation, magnitude) and under the realistic domain, and
gives per cell the mean 3-D / x / y / z position RMS and the crashed and
out-of-bounds counts, and per (tracker, perturbation) the first magnitude at which
any run leaves the box (:func:`first_leaving`).

How the work is batched (the result does not depend on it: each vehicle's plant
and noise are drawn from the seed and its own id, counter-based, and every
tracker's commands for a vehicle are independent of the batch it flies in):

- every block (a perturbation at one magnitude) is ``model.draw(n_runs, seed)``, so
  run ``i`` meets the same draws in every block (common random numbers across
  magnitudes); the nominal block is flown once and shared by every perturbation;
- blocks that share the latency a tracker plans for
  (:attr:`~agiletrack.core.sim.SimConfig.expected_latency_s`, one value per batch)
  and the plant's non-drawn settings (the velocity estimate, ...) fly in one batch
  (:meth:`~agiletrack.core.plant.PlantDraw.concat`).  Decision: the latency sweep
  *tells* the tracker the latency (each latency magnitude is its own batch whose
  ``SimConfig.plant`` is that model): a known latency is what a tracker is expected
  to compensate by predicting forward;
- each batch is split by trajectory duration into :data:`SPAN_GROUPS` batches, so
  that the short runs are not stepped to the end of the longest.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agiletrack.control import make_controller
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import vehicle_params
from agiletrack.core.plant import _SHARED_SETTINGS, NOMINAL, REALISTIC, PlantDraw, PlantModel
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.cluster import (
    LOCAL,
    ClusterConfig,
    ShardStore,
    ShardTask,
    run_shards,
    split_runs,
)
from agiletrack.experiments.report import markdown_table
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.files import trajectory_text
from agiletrack.reference.suites import thesis_suite

#: the trackers :func:`run_robustness` flies when none is named (the command line's
#: default): the tuned ones and pid; the thesis-literal variants and ppo-raw on request
DEFAULT_TRACKERS = ("pid", "lqr", "lqi", "geometric", "cem", "ppo")
DEFAULT_N = 100
SPAN_GROUPS = 2  # batches per plant group, by trajectory duration (see module doc)
REALISTIC_ROW = "realistic"
METRIC_KEYS = ("pos_cm", "x_cm", "y_cm", "z_cm")


@dataclass(frozen=True)
class Perturbation:
    """A named sweep: ``fields(magnitude)`` gives the :class:`PlantModel` fields
    that differ from nominal at that magnitude (in ``unit``); ``magnitudes[0]`` is
    the nominal plant."""

    name: str
    description: str
    unit: str
    magnitudes: tuple[float, ...]
    fields: Callable[[float], dict] = field(repr=False, compare=False)

    def model(self, magnitude: float) -> PlantModel:
        """The plant at ``magnitude``: :data:`NOMINAL` at the first magnitude."""
        if magnitude == self.magnitudes[0]:
            return NOMINAL
        return dataclasses.replace(NOMINAL, name=f"{self.name}={magnitude:g}",
                                   **self.fields(magnitude))


def _mm(m: float) -> dict:
    # position noise with the velocity differenced from the noisy positions, as fly
    # estimates it (a motion-capture lab): the two come together on a real vehicle
    return {"position_noise_m": m / 1000.0, "velocity_from_position": True}


#: the standard set (docs/robustness.md gives each range's reasoning)
STANDARD_SET: tuple[Perturbation, ...] = (
    Perturbation("latency", "setpoint latency, declared to the tracker", "ms",
                 (0.0, 10.0, 20.0, 40.0), lambda m: {"latency_s": m / 1000.0}),
    Perturbation("attitude_noise", "white noise on the observed roll, pitch, yaw", "deg",
                 (0.0, 0.1, 0.5, 1.0), lambda m: {"attitude_noise_deg": m}),
    Perturbation("attitude_bias", "slowly drifting attitude bias (5 s Gauss-Markov), "
                 "stationary std", "deg", (0.0, 0.25, 0.5, 1.0),
                 lambda m: {"attitude_bias_deg": m}),
    Perturbation("gyro_noise", "white noise on the observed body rates", "deg/s",
                 (0.0, 1.0, 3.0, 10.0), lambda m: {"gyro_noise_deg_s": m}),
    Perturbation("mocap_noise", "position noise, velocity differenced from the noisy "
                 "positions (0: true state)", "mm", (0.0, 0.5, 1.0, 3.0), _mm),
    Perturbation("motor_lag", "motor time constant x this", "x", (1.0, 1.5, 2.0, 3.0),
                 lambda m: {"motor_lag_scale": m}),
    Perturbation("motor_spread", "std of each rotor's thrust factor", "1",
                 (0.0, 0.03, 0.05, 0.1), lambda m: {"motor_thrust_spread": m}),
    Perturbation("battery_sag", "full-command thrust lost per second of flight", "1/s",
                 (0.0, 0.01, 0.02, 0.05), lambda m: {"battery_sag_per_s": m}),
    Perturbation("added_mass", "mass added to the 34 g vehicle", "g", (0.0, 2.0, 5.0, 10.0),
                 lambda m: {"added_mass_kg": m / 1000.0}),
    Perturbation("turbulence", "Dryden turbulence std per axis", "m/s",
                 (0.0, 0.2, 0.5, 1.0), lambda m: {"turbulence_std_m_s": m}),
)

PERTURBATIONS = {p.name: p for p in STANDARD_SET}
PERTURBATION_NAMES = tuple(PERTURBATIONS)


def first_leaving(magnitudes, failures) -> float | None:
    """The first magnitude (in sweep order) at which any run crashed or left the box
    (``failures[j]``: crashed + out-of-bounds runs at ``magnitudes[j]``), or ``None``."""
    for m, f in zip(magnitudes, failures, strict=True):
        if f > 0:
            return m
    return None


@dataclass
class RobustnessResult:
    """Per tracker x perturbation x magnitude (``cells[tracker][perturbation]``: one
    dict per magnitude with ``magnitude``, ``pos_cm``, ``x_cm``, ``y_cm``, ``z_cm``
    (means over runs of the per-run RMS), ``crashed``, ``out_of_bounds``), the
    realistic domain and the nominal plant per tracker (``realistic[tracker]``,
    ``nominal[tracker]``: the same metrics), each tracker's compute time [s] (the sum of
    its shards' times: the wall time on one process), and how the shards ran
    (``cluster``, :meth:`agiletrack.experiments.cluster.ShardRun.as_dict`)."""

    trackers: list[str]
    perturbations: list[Perturbation]
    n_runs: int
    seed: int
    firmware: str
    vehicle: str
    cells: dict
    nominal: dict
    realistic: dict
    wall_s: dict
    cluster: dict = field(default_factory=dict)

    def first_leaving(self, tracker: str, perturbation: str) -> float | None:
        rows = self.cells[tracker][perturbation]
        return first_leaving([r["magnitude"] for r in rows],
                             [r["crashed"] + r["out_of_bounds"] for r in rows])

    def as_dict(self) -> dict:
        """The JSON document (``robustness.json``, ``--json``)."""
        return {
            "format": "agiletrack.robustness/1",
            "suite": {"name": "thesis", "n": self.n_runs, "first_seed": self.seed},
            "seed": self.seed,
            "vehicle": self.vehicle,
            "firmware": self.firmware,
            "trackers": list(self.trackers),
            "perturbations": [{"name": p.name, "description": p.description, "unit": p.unit,
                               "magnitudes": list(p.magnitudes)} for p in self.perturbations],
            "realistic_domain": REALISTIC_ROW,
            "results": {
                t: {"nominal": self.nominal[t], "realistic": self.realistic[t],
                    "perturbations": {
                        p.name: {"cells": self.cells[t][p.name],
                                 "first_leaving": self.first_leaving(t, p.name)}
                        for p in self.perturbations},
                    "wall_s": self.wall_s[t]}
                for t in self.trackers},
            "cluster": self.cluster,
        }


def _metrics(pos, xyz, crashed, oob) -> dict:
    return {"pos_cm": float(np.mean(pos)), "x_cm": float(np.mean(xyz[:, 0])),
            "y_cm": float(np.mean(xyz[:, 1])), "z_cm": float(np.mean(xyz[:, 2])),
            "crashed": int(np.sum(crashed)), "out_of_bounds": int(np.sum(oob))}


def _group_key(model: PlantModel) -> tuple:
    """Blocks with the same key fly in one batch (module doc)."""
    return (round(model.expected_latency_s, 9),
            tuple(getattr(model, s) for s in _SHARED_SETTINGS))


def check_perturbations(names) -> list[Perturbation]:
    """The perturbations named (a name of :data:`PERTURBATIONS` or a
    :class:`Perturbation` each, no name twice)."""
    out = []
    for name in names:
        p = name if isinstance(name, Perturbation) else PERTURBATIONS.get(name)
        if p is None:
            raise ConfigError(f"run_robustness.perturbations: unknown {name!r}; choose from: "
                              f"{', '.join(PERTURBATION_NAMES)}")
        if p.name in [q.name for q in out]:
            raise ConfigError(f"run_robustness.perturbations: {p.name!r} named twice")
        out.append(p)
    if not out:
        raise ConfigError("run_robustness.perturbations: none given")
    return out


def _shard(payload, progress=None) -> dict:
    """One shard of the study: a tracker on a batch's vehicles (their plants ``draw``)."""
    ctrl, trajs, config, seed, draw = payload
    cb = None if progress is None else (lambda d, t: progress(d / t))
    # no metric reads a vehicle past its span: cem skips those solves
    r = run_batch(ctrl, trajs, config, seed=seed, plant_draw=draw, progress=cb,
                  skip_finished=True)
    return {"pos": r.pos_rms_cm, "xyz": np.stack([r.rms["x_cm"], r.rms["y_cm"],
                                                  r.rms["z_cm"]], axis=1),
            "crashed": r.crashed, "oob": r.out_of_bounds}


def run_robustness(trackers=DEFAULT_TRACKERS, n_runs: int = DEFAULT_N, seed: int = 0,  # noqa: PLR0913
                   firmware=None, progress=None, perturbations=None,
                   trajectories=None, vehicle="cf21", cluster: ClusterConfig | None = None,
                   store=None, resume: bool = False) -> RobustnessResult:
    """Fly each tracker on runs ``seed .. seed + n_runs - 1`` of the thesis suite under
    every magnitude of every perturbation (``perturbations``: :class:`Perturbation`
    objects or names; default :data:`STANDARD_SET`) and under the realistic domain
    (:data:`~agiletrack.core.plant.REALISTIC`), the vehicles running the
    ``firmware`` preset (``None``: the vehicle's default, ``thesis`` for the ``cf21``),
    the vehicle ``vehicle`` (a name of :data:`~agiletrack.core.params.VEHICLE_NAMES`;
    the trackers believe in its nominal model).  Plants are drawn from ``seed``
    (module doc).

    ``progress(done_runs, total_runs)``, if given, is called as the work advances (a
    run is one vehicle's flight, over every tracker and block).  ``trajectories``
    replaces the suite (a list of ``n_runs`` trajectories; tests).  Bad input raises
    :class:`~agiletrack.core.errors.ConfigError` before any flight.

    ``cluster``, ``store``, ``resume``: where the shards run and where finished ones are
    kept (:func:`agiletrack.experiments.report.run_comparison`); a shard is a slice of
    one batch below (default: the whole batch), and the result does not depend on it.
    """
    if not isinstance(n_runs, (int, np.integer)) or isinstance(n_runs, bool) or n_runs < 1:
        raise ConfigError(f"run_robustness.n_runs: must be a positive integer, got {n_runs!r}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"run_robustness.seed: must be an integer >= 0, got {seed!r}")
    names = list(dict.fromkeys(trackers))
    if not names:
        raise ConfigError("run_robustness.trackers: no tracker given")
    perts = (list(STANDARD_SET) if perturbations is None
             else check_perturbations(perturbations))
    base = SimConfig(params=vehicle_params(vehicle), firmware=firmware)
    ctrls = {name: make_controller(name, model_params=base.params)
             for name in names}  # unknown names fail here
    if trajectories is None:
        trajs = thesis_suite(n_runs, first_seed=seed)
    else:
        trajs = list(trajectories)
        if len(trajs) != n_runs:
            raise ConfigError(f"run_robustness.trajectories: {len(trajs)} for n_runs={n_runs}")

    # blocks: the nominal plant once, each perturbation's other magnitudes, realistic
    blocks: dict[str, PlantModel] = {"nominal": NOMINAL}
    for p in perts:
        for m in p.magnitudes[1:]:
            blocks[f"{p.name}={m!r}"] = p.model(m)
    blocks[REALISTIC_ROW] = REALISTIC
    # every latency must be whole physics ticks: refuse before any flight
    groups: dict[tuple, list[str]] = {}
    for key, model in blocks.items():
        model.check_ticks(base.physics_hz)
        groups.setdefault(_group_key(model), []).append(key)
    draws = {key: model.draw(n_runs, seed) for key, model in blocks.items()}
    durations = np.array([tr.duration_s for tr in trajs])
    order = np.argsort(durations, kind="stable")
    spans = [s for s in np.array_split(order, min(SPAN_GROUPS, n_runs)) if s.size]
    cluster = cluster if cluster is not None else LOCAL

    # the batches (a group of blocks over a span of runs), each cut into shards
    batches = []  # per shard: (tracker, keys, each vehicle's block index, each one's run)
    tasks = []
    for name, ctrl in ctrls.items():
        for g, keys in enumerate(groups.values()):
            config = dataclasses.replace(base, plant=blocks[keys[0]], physics_hz=None)
            for j, s in enumerate(spans):
                draw = PlantDraw.concat([draws[k].take(s) for k in keys])
                batch = [trajs[i] for i in s] * len(keys)
                block_of = np.repeat(np.arange(len(keys)), s.size)  # vehicle v: block, run
                run_of = np.tile(s, len(keys))
                for c, cut in enumerate(split_runs(len(batch), cluster.shard_size(len(batch)))):
                    batches.append((name, keys, block_of[cut.start:cut.stop],
                                    run_of[cut.start:cut.stop]))
                    payload = (ctrl, batch[cut.start:cut.stop], config, seed, draw.take(cut))
                    tasks.append(ShardTask(f"{name}.{g:02d}.{j:02d}.{c:04d}", _shard, payload,
                                           len(cut)))
    shard_store = None
    if store is not None:
        import pickle
        what = {"job": "robustness", "trackers": names, "n_runs": n_runs, "seed": seed,
                "vehicle": base.params.vehicle.value, "firmware": base.firmware.name.value,
                "blocks": list(blocks), "shard_runs": cluster.shard_runs}
        shard_store = ShardStore(
            store, what, repr(base).encode(), repr(blocks).encode(),
            # the trajectories as their files (a pickle would hold their evaluation caches)
            *[trajectory_text(t, "bspline").encode() for t in trajs],
            *[pickle.dumps(c) for c in ctrls.values()])
    ran = run_shards(tasks, cluster, store=shard_store, resume=resume, progress=progress)

    out = {name: {key: {"pos": np.empty(n_runs), "xyz": np.empty((n_runs, 3)),
                        "crashed": np.empty(n_runs, bool), "oob": np.empty(n_runs, bool)}
                  for key in blocks} for name in names}
    wall = dict.fromkeys(names, 0.0)
    for (name, keys, block_of, run_of), res, sec in zip(batches, ran.results, ran.seconds,
                                                        strict=True):
        wall[name] += 0.0 if sec is None else sec
        for b, key in enumerate(keys):
            mine = block_of == b
            for field_name in ("pos", "xyz", "crashed", "oob"):
                out[name][key][field_name][run_of[mine]] = np.asarray(res[field_name])[mine]
    per_run = {name: {k: _metrics(o["pos"], o["xyz"], o["crashed"], o["oob"])
                      for k, o in out[name].items()} for name in names}

    cells = {name: {p.name: [{"magnitude": m, **per_run[name][
        "nominal" if j == 0 else f"{p.name}={m!r}"]} for j, m in enumerate(p.magnitudes)]
        for p in perts} for name in names}
    return RobustnessResult(
        trackers=names, perturbations=perts, n_runs=n_runs, seed=seed,
        firmware=base.firmware.name.value, vehicle=base.params.vehicle.value, cells=cells,
        nominal={n: per_run[n]["nominal"] for n in names},
        realistic={n: per_run[n][REALISTIC_ROW] for n in names}, wall_s=wall,
        cluster=ran.as_dict())


# ----------------------------------------------------------------- the report
def _cell(c: dict) -> str:
    bad = c["crashed"] + c["out_of_bounds"]
    return f"{c['pos_cm']:.3g}" + (f" [{c['crashed']}/{c['out_of_bounds']}]" if bad else "")


def _mag(m: float, unit: str) -> str:
    return f"{m:g} {unit}" if unit not in ("1", "x") else (f"x{m:g}" if unit == "x" else f"{m:g}")


def tables(result: RobustnessResult) -> dict:
    """Rows (``rows[0]`` the header) of the report's tables: ``"realistic"`` (nominal,
    realistic and their ratio per tracker), one per perturbation (a row per
    magnitude, a column per tracker: 3-D RMS cm, ``[crashed/out-of-bounds]`` where
    any), and ``"first_leaving"``."""
    t = result.trackers
    out = {REALISTIC_ROW: [["3-D position RMS [cm]", *t]]}
    nom, real = result.nominal, result.realistic
    out[REALISTIC_ROW] += [
        ["nominal", *[_cell(nom[n]) for n in t]],
        ["realistic", *[_cell(real[n]) for n in t]],
        ["realistic / nominal", *[f"{real[n]['pos_cm'] / nom[n]['pos_cm']:.2f}"
                                  if nom[n]["pos_cm"] > 0 else "-" for n in t]]]
    for p in result.perturbations:
        rows = [[f"{p.name} [{p.unit}]", *t]]
        for j, m in enumerate(p.magnitudes):
            rows.append([_mag(m, p.unit) + (" (nominal)" if j == 0 else ""),
                         *[_cell(result.cells[n][p.name][j]) for n in t]])
        out[p.name] = rows
    fl = [["first magnitude leaving the box", *t]]
    for p in result.perturbations:
        row = [p.name]
        for n in t:
            m = result.first_leaving(n, p.name)
            row.append("-" if m is None else _mag(m, p.unit))
        fl.append(row)
    out["first_leaving"] = fl
    return out


def summary_markdown(result: RobustnessResult) -> str:
    tab = tables(result)
    out = [f"# agiletrack robustness: {result.n_runs} runs of the thesis suite, seeds "
           f"{result.seed}..{result.seed + result.n_runs - 1}\n",
           f"Vehicle: `{result.vehicle}`. Firmware preset: `{result.firmware}`. Cells: mean "
           "over runs of the 3-D position "
           "RMS [cm]; `[c/o]`: crashed / out-of-bounds runs where any. Plants drawn from seed "
           f"{result.seed}; the latency sweep declares its latency to the tracker.\n",
           "## Realistic domain\n", markdown_table(tab[REALISTIC_ROW]),
           "\n## First magnitude at which any run crashes or leaves the box\n",
           markdown_table(tab["first_leaving"])]
    for p in result.perturbations:
        out += [f"\n## {p.name}: {p.description}\n", markdown_table(tab[p.name])]
    out += ["\n## Wall time [s]\n",
            markdown_table([["tracker", "wall [s]"]]
                      + [[n, f"{result.wall_s[n]:.0f}"] for n in result.trackers])]
    return "\n".join(out)


def robustness_figure(result: RobustnessResult, path) -> None:
    """One panel per perturbation: 3-D RMS (log) against magnitude, one line per
    tracker, runs that crashed or left the box marked and counted; a last panel
    nominal against realistic."""
    import textwrap

    from agiletrack.experiments.figures import _plt, _save
    plt = _plt()
    from matplotlib.ticker import FuncFormatter, LogLocator
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")

    def log_axis(ax):
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 3.0, 5.0)))
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _pos: ""))
        ax.tick_params(axis="y", labelsize=8)
    perts = result.perturbations
    n_panels = len(perts) + 1
    cols = min(4, n_panels)
    rows = math.ceil(n_panels / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows + 0.8), squeeze=False)
    colors = plt.get_cmap("tab10")
    handles = {}
    for i, p in enumerate(perts):
        ax = axes.flat[i]
        for k, n in enumerate(result.trackers):
            cells = result.cells[n][p.name]
            x = np.array(p.magnitudes)
            y = np.array([max(c["pos_cm"], 1e-3) for c in cells])
            bad = np.array([c["crashed"] + c["out_of_bounds"] for c in cells])
            (h,) = ax.plot(x, y, "o-", color=colors(k % 10), ms=4, lw=1.4, label=n)
            handles[n] = h
            if np.any(bad):
                ax.plot(x[bad > 0], y[bad > 0], "o", ms=10, mfc="none", mec="red", mew=1.6)
                for xi, yi, b in zip(x[bad > 0], y[bad > 0], bad[bad > 0], strict=True):
                    ax.annotate(str(int(b)), (xi, yi), xytext=(5, 4),
                                textcoords="offset points", fontsize=7, color="red")
        log_axis(ax)
        ax.margins(x=0.1)  # room for the failure counts at the ends
        ax.set_xticks(p.magnitudes)
        ax.set_xticklabels([f"{m:g}" for m in p.magnitudes], fontsize=8)
        ax.set_xlabel(f"{p.name} [{p.unit}]", fontsize=9)
        ax.set_title(textwrap.fill(p.description, 48), fontsize=8.5)
        ax.grid(True, which="both", alpha=0.3)
        if i % cols == 0:
            ax.set_ylabel("3-D position RMS [cm]", fontsize=9)
    ax = axes.flat[len(perts)]
    for k, n in enumerate(result.trackers):
        vals = [result.nominal[n], result.realistic[n]]
        y = [max(v["pos_cm"], 1e-3) for v in vals]
        ax.plot([0, 1], y, "o-", color=colors(k % 10), ms=4, lw=1.4)
        for xi, v, yi in zip([0, 1], vals, y, strict=True):
            b = v["crashed"] + v["out_of_bounds"]
            if b:
                ax.plot([xi], [yi], "o", ms=10, mfc="none", mec="red", mew=1.6)
                ax.annotate(str(b), (xi, yi), xytext=(5, 4), textcoords="offset points",
                            fontsize=7, color="red")
    log_axis(ax)
    ax.set_xticks([0, 1])
    ax.set_xticklabels(["nominal", "realistic"], fontsize=8)
    ax.set_xlim(-0.3, 1.3)
    ax.set_title("the realistic domain", fontsize=8.5)
    ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[n_panels:]:
        ax.axis("off")
    (ring,) = axes.flat[0].plot([], [], "o", ms=10, mfc="none", mec="red", mew=1.6)
    fig.legend([*handles.values(), ring],
               [*handles, "runs crashed / out of bounds (count)"],
               loc="lower center", ncol=len(handles) + 1, fontsize=9, frameon=False)
    fig.suptitle(f"robustness: 3-D position RMS, mean of {result.n_runs} runs of the thesis "
                 f"suite, {result.vehicle}, {result.firmware} firmware", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    _save(fig, path)
    plt.close(fig)


REPORT_FILES = ("robustness.png", "summary.md", "robustness.json")  # a report folder holds


def write_report(result: RobustnessResult, out, figure: bool = True) -> None:
    """The report folder: ``robustness.png`` (first: if it fails, no text file claims
    a complete report), ``summary.md``, ``robustness.json``; each written atomically."""
    import json
    from pathlib import Path

    from agiletrack.core._io import write_text
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if figure:
        robustness_figure(result, out / "robustness.png")
    write_text(out / "summary.md", summary_markdown(result))
    write_text(out / "robustness.json", json.dumps(result.as_dict(), indent=1))
