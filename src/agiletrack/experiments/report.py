"""The Monte Carlo comparison (thesis Tables 4.2 / 5.1) and its report folder."""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from agiletrack.control import make_controller
from agiletrack.core._io import write_text
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import nominal_params
from agiletrack.core.plant import plant_record
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.cluster import (
    LOCAL,
    ClusterConfig,
    ShardStore,
    ShardTask,
    run_shards,
    split_runs,
)
from agiletrack.experiments.runner import BatchResult, run_batch
from agiletrack.reference.trajectory import WALL_STOP_MARGIN_M, thesis_suite, wall_stop_suite

# Thesis Tables 4.2 and 5.1 (simulation RMS); velocities converted from m/s to cm/s.
THESIS_RMS = {
    "LQR": {"x_cm": 35.4, "y_cm": 33.1, "vx_cm_s": 114.0, "vy_cm_s": 104.0},
    "LQI": {"x_cm": 21.0, "y_cm": 20.0, "vx_cm_s": 60.0, "vy_cm_s": 65.0},
    "DRL (PPO)": {"x_cm": 2.5, "y_cm": 5.8, "vx_cm_s": 25.0, "vy_cm_s": 16.0},
    "Cross-entropy": {"x_cm": 3.1, "y_cm": 3.6, "vx_cm_s": 10.5, "vy_cm_s": 15.5},
}
TABLE_ROWS = (("x_cm", "|P_x - x| [cm]"), ("y_cm", "|P_y - y| [cm]"),
              ("z_cm", "|P_z - z| [cm]"),  # the thesis printed none: a mass error shows here
              ("vx_cm_s", "|dP_x - u| [cm/s]"), ("vy_cm_s", "|dP_y - v| [cm/s]"),
              ("pos_cm", "3-D position [cm]"))
DEFAULT_N = 50  # runs in the default comparison (about a minute on 2 cores)
REPRESENTATIVE_RUN = 0  # which run of the suite the tracking figure shows
# A comparison of more runs than this per tracker states its estimate and asks for consent
# (the command line's --yes): each tracker's runs fly as one batch, held in memory at once
LARGE_COMPARISON_N = 10_000
# measured on our 2-core dev machine: `agiletrack compare --n 500`, 10 trackers, 104.8 s
# (README); `agiletrack bench`: 10 000 vehicles x 10 s with pid and metrics, peak 622 MiB
_COMPARE_S_PER_RUN = 104.8 / (500 * 10)
_MIB_PER_RUN = 622.0 / 10_000


def comparison_estimate(n: int, n_trackers: int) -> tuple[float, float]:
    """``(seconds, MiB)`` a comparison of ``n`` runs per tracker takes on our machine,
    about: the time grows with runs x trackers, the memory with one tracker's batch."""
    return n * n_trackers * _COMPARE_S_PER_RUN, n * _MIB_PER_RUN


def comparison_table(summaries: dict, thesis: bool = True) -> list[list[str]]:
    """Rows of the side-by-side table: ours (mean over runs), then the thesis's where
    ``thesis`` (its tables are for the thesis suite only, not for the wall-stop one)."""
    printed = THESIS_RMS if thesis else {}
    header = ["RMS (mean over runs)"] + [f"{n} (ours)" for n in summaries] + \
        [f"{n} (thesis)" for n in printed]
    rows = [header]
    for key, label in TABLE_ROWS:
        row = [label] + [f"{s['rms'][key]:.2f}" for s in summaries.values()]
        row += [f"{t[key]:g}" if key in t else "-" for t in printed.values()]
        rows.append(row)
    rows.append(["crashed / out of bounds"] + [f"{s['crashed']} / {s['out_of_bounds']}"
                                               for s in summaries.values()]
                + ["-"] * len(printed))
    return rows


SUITES = ("thesis", "wall-stop")


def suite_title(suite: str, n: int, seeds) -> str:
    """One line naming the runs: ``seeds`` are the thesis seeds flown."""
    what = ("the thesis suite" if suite == "thesis" else
            f"the wall-stop stress suite (thesis runs moved to stop "
            f"{WALL_STOP_MARGIN_M * 1000:g} mm from a wall)")
    return f"{n} runs of {what}, seeds {seeds[0]}..{seeds[-1]}"


def markdown_cell(value) -> str:
    """A table cell's text for a Markdown table: ``|`` escaped (``|P_x - x|`` would
    otherwise end the cell), a line break a space."""
    return str(value).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def markdown_table(rows) -> str:
    """``rows[0]`` the header, the rest the body, as a GitHub-flavoured Markdown table
    (every cell through :func:`markdown_cell`)."""
    lines = ["| " + " | ".join(markdown_cell(c) for c in rows[0]) + " |",
             "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(markdown_cell(c) for c in r) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"


def _markdown(rows, title, thesis: bool, firmware=None, vehicle=None) -> str:
    out = io.StringIO()
    out.write(f"# agiletrack comparison: {title}\n\n")
    if vehicle is not None:
        out.write(f"Vehicle: `{vehicle.vehicle.value}` ({vehicle.title}). ")
    if firmware is not None:
        out.write(f"Firmware preset: `{firmware.name.value}` ({firmware.tag}).\n\n")
    out.write(markdown_table(rows))
    out.write("\nOurs: mean of the per-run RMS."
              + (" Thesis: Tables 4.2 and 5.1 (simulation).\n" if thesis else
                 " The thesis printed no figures for this suite.\n"))
    return out.getvalue()


def _csv(summaries) -> str:
    out = io.StringIO()
    w = csv.writer(out)
    keys = ["x_cm", "y_cm", "z_cm", "vx_cm_s", "vy_cm_s", "vz_cm_s", "pos_cm"]
    w.writerow(["controller", "n_runs", *[f"rms_{k}_mean" for k in keys],
                *[f"rms_{k}_median" for k in keys], *[f"rms_{k}_p95" for k in keys],
                "max_pos_error_cm", "crashed", "out_of_bounds", "control_ms_mean",
                "control_ms_p99"])
    for s in summaries.values():
        st = s["rms_stats"]
        w.writerow([s["controller"], s["n_runs"], *[f"{s['rms'][k]:.4f}" for k in keys],
                    *[f"{st[k]['median']:.4f}" for k in keys],
                    *[f"{st[k]['p95']:.4f}" for k in keys],
                    f"{s['max_pos_error_cm']:.4f}", s["crashed"], s["out_of_bounds"],
                    f"{s['control_ms']['mean']:.5f}", f"{s['control_ms']['p99']:.5f}"])
    return out.getvalue()


# what a comparison's report folder holds (agiletrack.core._io.report_folder)
REPORT_FILES = ("tracking.png", "rms_distribution.png", "summary.md", "summary.csv",
                "metrics.json")


def _compare_shard(payload, progress=None) -> dict:
    """One shard of a comparison: a controller on runs ``first .. first+len(trajs)-1``
    (its plant draws ``draw``, the recorded run ``record`` if it is one of them)."""
    ctrl, trajs, config, seed, draw, first, record = payload
    cb = None if progress is None else (lambda d, t: progress(d / t))
    rec = None if record is None else [record - first]
    r = run_batch(ctrl, trajs, config, seed=seed, record=rec, plant_draw=draw, progress=cb)
    if r.recording is not None:
        r.recording["vehicles"] = r.recording["vehicles"] + first  # the suite's run index
    return r.to_data()


def run_comparison(controllers, n: int = DEFAULT_N, seed: int = 0, out=None,  # noqa: PLR0913
                   config: SimConfig | None = None, progress=None,
                   controller_options: dict | None = None, suite: str = "thesis",
                   figure_run: int = REPRESENTATIVE_RUN, html=None,
                   cluster: ClusterConfig | None = None, store=None,
                   resume: bool = False) -> dict:
    """Fly each controller on runs ``seed .. seed+n-1`` of the thesis suite, or on
    the first ``n`` runs of the wall-stop stress suite from thesis seed ``seed`` on
    (``suite="wall-stop"``, :func:`~agiletrack.reference.trajectory.wall_stop_suite`).

    Writes the report folder ``out`` (if given): ``summary.md``, ``summary.csv``,
    ``metrics.json``, ``tracking.png`` (one row per tracker, run ``figure_run`` of the
    ``n``, default ``REPRESENTATIVE_RUN``), ``rms_distribution.png``; with ``html``, that
    run's interactive replay there (:mod:`agiletrack.experiments.replay`).  The
    document's ``firmware`` names the preset the vehicles ran (``config.firmware``), its
    ``plant`` the plant model's ``name`` and, off nominal, the ``model``
    (``config.plant``, drawn per run from ``seed``: every controller flies the same
    draws).  ``progress(name, done, total)`` is called as runs advance.
    ``controller_options`` maps a name to keyword arguments of its factory
    (``{"ppo": {"policy": path}}``).  Returns the metrics document.

    Where it runs (:mod:`agiletrack.experiments.cluster`): ``cluster`` (default: this
    process, one shard per tracker) cuts each tracker's runs into shards; every figure
    but the timings is the same whatever the cut.  ``store``: a folder where finished
    shards are written as they complete; ``resume`` keeps those of the same job there.
    ``progress(done_runs, total_runs)`` counts runs over every tracker.  The document's
    ``cluster`` says how the shards ran.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ConfigError(f"run_comparison.n: must be a positive integer, got {n!r}")
    names = list(dict.fromkeys(controllers))
    if not names:
        raise ConfigError("run_comparison.controllers: no controller given")
    if suite not in SUITES:
        raise ConfigError(f"run_comparison.suite: must be one of {', '.join(SUITES)}, "
                          f"got {suite!r}")
    opts = controller_options or {}
    cfg = config if config is not None else SimConfig()
    nominal = nominal_params(cfg.params)  # what the trackers believe in
    ctrls = [make_controller(name, model_params=nominal, **opts.get(name, {}))
             for name in names]  # fail before work
    if suite == "thesis":
        trajs, seeds = thesis_suite(n, first_seed=seed), list(range(seed, seed + n))
    else:
        trajs, seeds = wall_stop_suite(n, first_seed=seed)
    if not isinstance(figure_run, (int, np.integer)) or not 0 <= figure_run < n:
        raise ConfigError(f"run_comparison.figure_run: must be a run of the {n}, 0..{n - 1}, "
                          f"got {figure_run!r}")
    rep = int(figure_run)
    cluster = cluster if cluster is not None else LOCAL
    draw = None if cfg.plant.nominal else cfg.plant.draw(n, seed)
    cuts = split_runs(n, cluster.shard_size(n))
    tasks = []
    for name, ctrl in zip(names, ctrls, strict=True):
        for j, s in enumerate(cuts):
            payload = (ctrl, trajs[s.start:s.stop], cfg, seed,
                       None if draw is None else draw.take(s), s.start,
                       rep if rep in s else None)
            tasks.append(ShardTask(f"{name}.{j:04d}", _compare_shard, payload, len(s)))
    shard_store = None
    if store is not None:
        import pickle
        what = {"job": "compare", "controllers": names, "n": n, "seed": seed, "suite": suite,
                "vehicle": cfg.params.vehicle.value, "firmware": cfg.firmware.name.value,
                "plant": plant_record(cfg.plant, seed), "shard_runs": cluster.shard_runs,
                "figure_run": rep}
        shard_store = ShardStore(store, what, repr(cfg).encode(),
                                 *[pickle.dumps(c) for c in ctrls])
    ran = run_shards(tasks, cluster, store=shard_store, resume=resume, progress=progress)
    results, k = {}, 0
    for name in names:
        results[name] = BatchResult.concat(BatchResult.from_data(d)
                                           for d in ran.results[k:k + len(cuts)])
        k += len(cuts)
    summaries = {name: r.summary() for name, r in results.items()}
    doc = {
        "suite": {"name": suite, "n": n, "first_seed": seed, "title": suite_title(suite, n, seeds)},
        "vehicle": cfg.params.vehicle.value,
        "firmware": cfg.firmware.name.value,
        "plant": {"mass_scale": cfg.params.mass_kg / nominal.mass_kg,
                  "drag_scale": cfg.params.drag_k_kg_m / nominal.drag_k_kg_m,
                  **plant_record(cfg.plant, seed)},
        "thesis_rms": THESIS_RMS,
        "cluster": ran.as_dict(),
        "controllers": {
            name: {**summaries[name],
                   "runs": [results[name].run_metrics(i) | {"seed": seeds[i]} for i in range(n)]}
            for name in names},
    }
    table = comparison_table(summaries, thesis=suite == "thesis")
    doc["table"] = table
    figure_title = f"run {rep} of {doc['suite']['title']} (seed {seeds[rep]})"
    if html is not None:
        from agiletrack.experiments.replay import scene_from_recordings, write_replay_html
        write_replay_html(scene_from_recordings({k: r.recording for k, r in results.items()},
                                                figure_title, span_s=trajs[rep].duration_s),
                          html)
    if out is not None:
        from pathlib import Path

        from agiletrack.experiments import (
            figures as plots,  # lazy: matplotlib only when a report is written
        )
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        # figures first: if one fails, no text file claims a complete report
        plots.tracking_figure({k: r.recording for k, r in results.items()},
                              out / "tracking.png",
                              {k: r.run_metrics(rep)["rms"] for k, r in results.items()},
                              title=f"{figure_title}; error panels share one scale",
                              span_s=trajs[rep].duration_s)
        plots.rms_distribution_figure(results, out / "rms_distribution.png")
        write_text(out / "summary.md", _markdown(table, doc["suite"]["title"],
                                                 thesis=suite == "thesis",
                                                 firmware=cfg.firmware, vehicle=nominal))
        write_text(out / "summary.csv", _csv(summaries))
        write_text(out / "metrics.json", json.dumps(doc, indent=1))
    for r in results.values():
        r.recording = None
    return doc
