"""``agiletrack swarm`` (a time-synchronised pass of several vehicles) and
``agiletrack avoid`` (collision avoidance in an obstacle field)."""

from __future__ import annotations

import json

import click

from agiletrack.cli.options import (
    TRACKER,
    LibraryChoice,
    LibraryDefault,
    check_seed,
    cluster_config,
    cluster_options,
    comma_separated,
    firmware_option,
    html_option,
    option,
    parse_floats,
    plant_choice,
    plant_config,
    plant_options,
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

SWARM_FILES = ("report.json", "top_view.png", "xyz.png")  # what a report folder holds
AVOID_FILES = ("report.json", "avoid.png", "avoid_trials.png")

SWARM = "agiletrack.experiments.swarm"
AVOID = "agiletrack.experiments.avoid"


def _point(value: str, hint: str):
    pt = parse_floats(value, 3)
    if pt is None:
        raise click.BadParameter(f"must be X,Y,Z in metres, got {value!r}", param_hint=hint)
    return pt


@click.command()
@click.option("--n", "n", type=int, default=3, show_default=True, help="Number of vehicles.")
@click.option("--controller", type=TRACKER, default="lqi", show_default=True, help="Tracker name.")
@option("--meeting-point", type=str,
        default=LibraryDefault(f"{SWARM}:make_scenario.meeting_point_m", comma_separated),
        show_default=True, help="Centre of the 20 cm circle, X,Y,Z [m].")
@option("--seed", type=int, default=LibraryDefault(f"{SWARM}:make_scenario.seed"),
        show_default=True, help="Seed of the start layout and of the plant's draws (with "
        "--plant or --domain).")
@option("--min-gap", type=float, default=LibraryDefault(f"{SWARM}:fly.min_gap_s"),
        show_default=True, help="Least time between two passes [s].")
@option("--timing", type=LibraryChoice(f"{SWARM}:TIMINGS"),
        default=LibraryDefault(f"{SWARM}:fly.timing"),
        show_default=True, help="Put each vehicle's predicted flown crossing on its slot "
        "(tracker), or its reference's crossing, as the thesis does (reference).")
@click.option("--mass-scale", type=float, default=1.0, show_default=True,
              help="Flown plant mass = nominal x this (the timing prediction keeps the nominal).")
@click.option("--drag-scale", type=float, default=1.0, show_default=True,
              help="Flown plant body drag = nominal x this (prediction: nominal).")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-swarm",
              show_default=True, help="Folder for report.json and the figures.")
@html_option("every vehicle's flight")
@vehicle_option
@firmware_option(help_text="Firmware preset every vehicle runs, in the flight and in the "
                           "timing prediction.")
@plant_options(extra="The vehicles fly it; the timing prediction keeps the nominal plant "
                     "(the model the trackers believe in).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def swarm(n, controller, meeting_point, seed, min_gap, timing, mass_scale, drag_scale, out,
          html_file, vehicle, firmware, plant_file, domain, as_json):
    """Time-synchronised pass of N vehicles through a 20 cm circle (thesis §3.1.3)."""
    from pathlib import Path

    from agiletrack.control import make_controller
    from agiletrack.core._io import report_folder, write_text
    from agiletrack.experiments import figures as plots
    from agiletrack.experiments.swarm import fly, make_scenario
    check_seed(seed)
    model = plant_choice(plant_file, domain)
    plant = plant_config(mass_scale, drag_scale, firmware, model, vehicle)
    ctrl = make_controller(controller, model_params=vehicle_model(vehicle))
    scenario = make_scenario(n, _point(meeting_point, "--meeting-point"), seed=seed)
    with report_folder(out, SWARM_FILES) as tmp:
        report = fly(ctrl, scenario, min_gap_s=min_gap, timing=timing, config=plant, seed=seed)
        plots.swarm_figures(report, tmp / "top_view.png", tmp / "xyz.png")
        doc = {k: v for k, v in report.items() if k != "recording"}
        write_text(tmp / "report.json", json.dumps(doc, indent=1))
    if html_file:
        from agiletrack.experiments.replay import scene_from_swarm, write_replay_html
        write_replay_html(scene_from_swarm(report), html_file)
    if as_json:
        emit_json(doc)
        return
    rows = [["vehicle", "priority", "planned [s]", "reference [s]", "actual [s]", "error [s]",
             "pass [cm]", "in circle", "knot scale"]]
    rows += [[v["vehicle"], v["priority"], f"{v['planned_time_s']:.0f}",
              f"{v['reference_time_s']:.3f}", f"{v['actual_time_s']:.3f}",
              f"{v['timing_error_s']:.3f}",
              f"{100 * v['pass_distance_m']:.1f}", "yes" if v["inside_circle"] else "NO",
              f"{v['knot_scale']:.2f}"] for v in doc["vehicles"]]
    print_table(f"{controller}: {n} vehicles through {doc['meeting_point_m']} "
                f"({timing} timing, {vehicle}, {doc['firmware']} firmware, "
                f"{doc['plant']['name']} plant)", rows)
    sep = doc["min_separation_m"]
    click.echo(f"mean timing error {doc['mean_timing_error_s']:.3f} s (max "
               f"{doc['max_timing_error_s']:.3f} s); every pass in the circle: "
               f"{'yes' if doc['all_inside_circle'] else 'NO'}; minimum separation "
               f"{'-' if sep is None else f'{sep:.2f} m'}; conflicts predicted before / after "
               f"scheduling: {len(doc['conflicts_before'])} / {len(doc['conflicts_after'])}")
    outp = Path(out)
    click.echo(f"wrote {outp / 'report.json'}, {outp / 'top_view.png'}, {outp / 'xyz.png'}"
               + (f", {html_file}" if html_file else ""))


@click.command()
@click.option("--trials", type=int, default=10, show_default=True, help="Seeded obstacle fields.")
@click.option("--controller", type=TRACKER, default="lqi", show_default=True, help="Tracker name.")
@option("--density", type=float, default=LibraryDefault(f"{AVOID}:AvoidConfig.density_per_m2"),
        show_default=True, help="Obstacles per m^2 between start and goal.")
@option("--seed", type=int, default=LibraryDefault(f"{AVOID}:run_trials.first_seed"),
        show_default=True, help="First seed (trial i: seed + i, its field and its plant's "
        "draw).")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-avoid",
              show_default=True, help="Folder for report.json and the figures.")
@click.option("--show", "show", type=int, default=None,
              help="The trial (its seed) avoid.png draws; default: the first that failed, "
                   "else the first.")
@html_option("that trial")
@click.option("--save-fields", "fields_dir", type=OutputPath(folder=True), default=None,
              help="Also write every trial's obstacle field to this folder, "
                   "field-SEED.json (fly --avoid's and sitl --obstacles' file).")
@vehicle_option
@firmware_option()
@plant_options
@cluster_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def avoid(trials, controller, density, seed, out, show, html_file, fields_dir, vehicle,
          firmware, plant_file, domain, backend, address, shard_runs, resume, as_json):
    """Collision avoidance through a random obstacle field with a 1 m, 20 deg sensor (§3.2.1)."""
    from pathlib import Path

    from agiletrack.cli.output import console
    from agiletrack.control import make_controller
    from agiletrack.core._io import report_folder, write_text
    from agiletrack.experiments import figures as plots
    from agiletrack.experiments.avoid import AvoidConfig, run_trials
    from agiletrack.experiments.cluster import SHARD_FOLDER
    check_seed(seed)
    if show is not None and not seed <= show < seed + trials:
        raise click.BadParameter(f"must be a trial's seed, {seed}..{seed + trials - 1}, got "
                                 f"{show}", param_hint="--show")
    model = plant_choice(plant_file, domain)
    cfg = AvoidConfig(density_per_m2=density)
    sim_config = vehicle_config(vehicle, firmware, plant=model)
    belief = vehicle_model(vehicle)
    cluster = cluster_config(backend, address, shard_runs)
    with report_folder(out, AVOID_FILES, keep=(SHARD_FOLDER,)) as tmp:
        with LazyProgress(*run_columns("trials"), console=console(), transient=True) as bars:
            progress = runs_bar(bars, f"avoid x {trials} trials")
            doc = run_trials(lambda: make_controller(controller, model_params=belief), trials,
                             cfg,
                             first_seed=seed, progress=progress, sim_config=sim_config,
                             record=True, cluster=cluster, store=Path(out) / SHARD_FOLDER,
                             resume=resume)
        doc["controller"] = controller
        if resume:
            click.echo(resume_note(doc["cluster"]), err=True)
        recorded = [dict(r) for r in doc["runs"]]
        for r in doc["runs"]:
            r.pop("recording")
        write_text(tmp / "report.json", json.dumps(doc, indent=1))
        failed = [r["seed"] for r in recorded if not r["success"]]
        pick = show if show is not None else (failed[0] if failed else seed)
        plots.avoid_figure(recorded[pick - seed], tmp / "avoid.png", cfg)
        plots.avoid_trials_figure(recorded, tmp / "avoid_trials.png")
    if html_file:
        from agiletrack.experiments.replay import scene_from_avoid, write_replay_html
        write_replay_html(scene_from_avoid(recorded[pick - seed], controller), html_file)
    if fields_dir is not None:
        from agiletrack.experiments.avoid import save_obstacles
        for r in recorded:
            save_obstacles(Path(fields_dir) / f"field-{r['seed']}.json",
                           r["recording"]["obstacles"])
    if as_json:
        emit_json(doc)
        return
    ok_v, ok_a = doc["success_peak_speed_m_s"], doc["success_peak_accel_m_s2"]
    ok = "-" if ok_v is None else f"{ok_v:.2f} m/s, {ok_a:.1f} m/s^2"
    click.echo(f"{controller} ({vehicle}, {doc['firmware']} firmware, {doc['plant']['name']} "
               f"plant): "
               f"success "
               f"{100 * doc['success_rate']:.0f} % of {trials} "
               f"({doc['collisions']} collisions, {doc['crashes']} crashes); peak speed "
               f"{doc['peak_speed_m_s']:.2f} m/s, peak acceleration {doc['peak_accel_m_s2']:.1f} "
               f"m/s^2 ({ok} over the successful trials; thesis flight: 3.74 m/s, 7.8 m/s^2); "
               f"re-planner over all "
               f"{doc['planner_calls']} calls: median / p99 / max "
               f"{doc['planner_ms_all_median']:.3f}"
               f" / {doc['planner_ms_all_p99']:.2f} / {doc['planner_ms_max']:.2f} ms wall clock, "
               f"{doc['planner_cpu_ms_all_median']:.3f} / {doc['planner_cpu_ms_all_p99']:.2f} / "
               f"{doc['planner_cpu_ms_all_max']:.2f} ms CPU")
    outp = Path(out)
    click.echo(f"wrote {outp / 'report.json'}, {outp / 'avoid.png'} (seed {pick}), "
               f"{outp / 'avoid_trials.png'}" + (f", {html_file}" if html_file else "")
               + (f", {trials} fields in {fields_dir}" if fields_dir else ""))
