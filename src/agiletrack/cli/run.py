"""``agiletrack track`` (one trajectory, one tracker) and ``agiletrack compare``
(the Monte Carlo comparison)."""

from __future__ import annotations

import json

import click

from agiletrack.cli.options import (
    TRACKER,
    TRACKERS,
    LibraryChoice,
    LibraryDefault,
    check_seed,
    cluster_config,
    cluster_options,
    firmware_option,
    html_option,
    load_checked,
    option,
    plant_choice,
    plant_config,
    plant_options,
    plant_record,
    policy_option,
    vehicle_config,
    vehicle_model,
    vehicle_option,
)
from agiletrack.cli.output import (
    LazyProgress,
    OutputPath,
    emit_json,
    print_table,
    resume_note,
    run_columns,
    runs_bar,
)

SIM_CONFIG = "agiletrack.core.sim:SimConfig"
PRESETS = "agiletrack.core.presets:PRESETS"
COMPARISON = "agiletrack.experiments.report:run_comparison"


def _main_loop_rates(presets: dict) -> str:
    return ", ".join(f"{p.main_loop_hz} Hz for {name}" for name, p in presets.items())


TRACK_FILES = ("metrics.json", "tracking.png")  # what a track report folder holds


@click.command()
@click.option("--trajectory", "traj_file", required=True, help="Trajectory file (JSON or CSV).")
@click.option("--controller", type=TRACKER, default="pid", show_default=True, help="Tracker name.")
@click.option("--log", "log_file", type=OutputPath(), default=None,
              help="Write a CSV log, one row per physics step.")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-track",
              show_default=True, help="Folder for metrics.json and tracking.png.")
@click.option("--no-figure", is_flag=True, help="Skip the PNG.")
@html_option("the flight")
@click.option("--allow-infeasible", is_flag=True, help="Fly an infeasible trajectory anyway.")
@vehicle_option
@firmware_option()
@option("--physics-hz", type=int, default=None,
        help="Physics (RK4) rate [Hz], a multiple of the firmware's main loop (default: "
             "that loop's rate: {}).",
        help_default=LibraryDefault(PRESETS, _main_loop_rates))
@option("--control-hz", type=int, default=LibraryDefault(f"{SIM_CONFIG}.control_hz"),
        show_default=True)
@click.option("--policy", type=str, default=None,
              help="ppo or ppo-raw only: a policy .npz of your own (default: the shipped one).")
@plant_options
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the plant's draw and of its sensing noise (with --plant or "
                   "--domain; the nominal plant draws nothing).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def track(traj_file, controller, log_file, out, no_figure, html_file, allow_infeasible,
          vehicle, firmware, physics_hz, control_hz, policy, plant_file, domain, seed, as_json):
    """Fly one trajectory with one controller: metrics, a tracking figure, a log."""
    from pathlib import Path

    from agiletrack.control import make_controller
    from agiletrack.core._io import report_folder, write_text
    from agiletrack.experiments.runner import run_batch, write_log_csv
    check_seed(seed)
    plant = plant_choice(plant_file, domain)
    cfg = vehicle_config(vehicle, firmware, physics_hz=physics_hz, control_hz=control_hz,
                         plant=plant)
    ctrl = make_controller(controller, model_params=vehicle_model(vehicle),
                           **policy_option(controller, policy))
    traj, _ = load_checked(traj_file, allow_infeasible, cfg.params)
    with report_folder(out, TRACK_FILES) as tmp:
        res = run_batch(ctrl, [traj], cfg, seed=seed, record=[0], log=log_file is not None)
        doc = res.run_metrics(0)
        doc["trajectory"] = traj_file
        doc["vehicle"] = vehicle
        doc["firmware"] = cfg.firmware.name.value
        doc["plant"] = plant_record(cfg.plant, seed)
        if hasattr(ctrl, "fallback_steps"):  # ppo: steps flown level for a non-finite action
            doc["policy_fallback_steps"] = int(ctrl.fallback_steps[0])
        write_text(tmp / "metrics.json", json.dumps(doc, indent=1))
        if not no_figure:
            from agiletrack.experiments import figures as plots
            plots.tracking_figure({controller: res.recording}, tmp / "tracking.png",
                                  {controller: doc["rms"]}, title=f"{traj_file}: {controller}",
                                  span_s=traj.duration_s)
    outp = Path(out)
    if log_file:
        write_log_csv(res.log, log_file, cfg.params, trajectory=traj)
    if html_file:
        from agiletrack.experiments.replay import scene_from_recordings, write_replay_html
        write_replay_html(scene_from_recordings({controller: res.recording},
                                                f"{traj_file}: {controller}",
                                                span_s=traj.duration_s), html_file)
    if as_json:
        emit_json(doc)
        return
    r = doc["rms"]
    rows = [["metric", "value"]] + [[k, f"{v:.3f}"] for k, v in r.items()] + [
        ["max_pos_error_cm", f"{doc['max_pos_error_cm']:.3f}"],
        ["yaw RMS / max [deg]", f"{doc['yaw_rms_deg']:.2f} / {doc['max_yaw_error_deg']:.2f}"],
        ["crashed", str(doc["crashed"])], ["out_of_bounds", str(doc["out_of_bounds"])],
        ["ref_peak_accel_m_s2", f"{doc['ref_peak_accel_m_s2']:.3f}"],
        ["ref_peak_speed_m_s", f"{doc['ref_peak_speed_m_s']:.3f}"],
        ["control_ms mean / p99",
         f"{doc['control_ms']['mean']:.4f} / {doc['control_ms']['p99']:.4f}"]]
    print_table(f"{controller} on {traj_file} ({vehicle}, {doc['firmware']} firmware, "
                f"{doc['plant']['name']} plant)", rows)
    click.echo(f"wrote {outp / 'metrics.json'}"
               + ("" if no_figure else f", {outp / 'tracking.png'}")
               + (f", {log_file}" if log_file else "")
               + (f", {html_file}" if html_file else ""))


@click.command()
@click.option("--controllers", type=TRACKERS, default=None,
              help="Comma-separated tracker names (default: all available).")
@option("--n", "n", type=int, default=None,
        help="Runs of the suite (default {}; 500 for the thesis protocol).",
        help_default=LibraryDefault("agiletrack.experiments.report:DEFAULT_N"))
@option("--seed", type=int, default=LibraryDefault(f"{COMPARISON}.seed"), show_default=True,
        help="First seed of the suite; also the seed of the plant's draws and sensing noise "
             "(with --plant or --domain).")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-report",
              show_default=True, help="Report folder.")
@click.option("--mass-scale", type=float, default=1.0, show_default=True,
              help="Plant mass = nominal x this (trackers keep the nominal model).")
@click.option("--drag-scale", type=float, default=1.0, show_default=True,
              help="Plant body drag = nominal x this (trackers keep the nominal model).")
@click.option("--policy", type=str, default=None,
              help="Policy .npz for ppo and ppo-raw (default: the shipped one).")
@option("--suite", type=LibraryChoice("agiletrack.experiments.report:SUITES"),
        default=LibraryDefault(f"{COMPARISON}.suite"), show_default=True,
        help="thesis: the Monte Carlo suite; wall-stop: its runs that can be moved to "
             "stop 0.5 mm from a wall (stress).")
@click.option("--run", "figure_run", type=click.IntRange(min=0), default=0, show_default=True,
              help="The run (0..N-1 of the suite) tracking.png draws.")
@html_option("that run, every tracker")
@vehicle_option
@firmware_option()
@plant_options
@cluster_options
@option("--yes", is_flag=True, help="Run a comparison above {} runs per tracker (its time "
        "and memory are printed, and it is refused without this).",
        help_default=LibraryDefault("agiletrack.experiments.report:LARGE_COMPARISON_N",
                                    lambda v: f"{v:,}"))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def compare(controllers, n, seed, out, mass_scale, drag_scale, policy, suite, figure_run,
            html_file, vehicle, firmware, plant_file, domain, backend, address, shard_runs,
            resume, yes, as_json):
    """Monte Carlo comparison of trackers on the thesis suite (Tables 4.2 / 5.1), or on
    the wall-stop stress suite; on this machine or a Ray cluster (--backend ray)."""
    from pathlib import Path

    from agiletrack.cli.output import console
    from agiletrack.control import CONTROLLERS, POLICY_TRACKERS
    from agiletrack.core._io import report_folder
    from agiletrack.experiments.cluster import SHARD_FOLDER
    from agiletrack.experiments.report import (
        DEFAULT_N,
        LARGE_COMPARISON_N,
        REPORT_FILES,
        comparison_estimate,
        run_comparison,
    )
    names = sorted(CONTROLLERS) if controllers is None else controllers
    check_seed(seed)
    if n is not None and n > LARGE_COMPARISON_N:
        seconds, mib = comparison_estimate(n, len(names))
        say = (f"{n:,} runs x {len(names)} trackers: about {seconds / 60:,.0f} min and "
               f"{mib / 1024:,.1f} GiB on a 2-core machine like ours")
        if not yes:
            raise click.BadParameter(f"{say}, more than {LARGE_COMPARISON_N:,} runs per "
                                     "tracker; add --yes to run it", param_hint="--n")
        click.echo(f"agiletrack: note: {say}", err=True)
    takers = [name for name in names if name in POLICY_TRACKERS]
    if policy is not None and not takers:
        raise click.BadParameter(f"only the {' and '.join(POLICY_TRACKERS)} trackers take a "
                                 "policy; add one to --controllers", param_hint="--policy")
    n = DEFAULT_N if n is None else n
    config = plant_config(mass_scale, drag_scale, firmware, plant_choice(plant_file, domain),
                          vehicle)
    cluster = cluster_config(backend, address, shard_runs)
    with report_folder(out, REPORT_FILES, keep=(SHARD_FOLDER,)) as tmp, \
            LazyProgress(*run_columns(), console=console(), transient=True) as bars:
        progress = runs_bar(bars, f"{len(names)} tracker{'s' * (len(names) != 1)} x {n} runs")
        doc = run_comparison(names, n=n, seed=seed, out=tmp, progress=progress, config=config,
                             controller_options={name: policy_option(name, policy)
                                                 for name in takers},
                             suite=suite, figure_run=figure_run, html=html_file,
                             cluster=cluster, store=Path(out) / SHARD_FOLDER, resume=resume)
    if resume:
        click.echo(resume_note(doc["cluster"]), err=True)
    if as_json:
        emit_json(doc)
        return
    plant = doc["plant"].get("name", "nominal")
    print_table(f"RMS over {doc['suite']['title']} ({doc['vehicle']}, {doc['firmware']} "
                f"firmware, {plant} plant)", doc["table"])
    click.echo(f"report written to {out}/ (summary.md, summary.csv, metrics.json, shards/, "
               "tracking.png, rms_distribution.png)" + (f"; {html_file}" if html_file else ""))
