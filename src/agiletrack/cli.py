"""The ``agiletrack`` command line: parses, calls library functions, prints.

Every verb that prints results accepts ``--json`` and then prints exactly one
JSON document on stdout.  Errors: one line on stderr, non-zero exit (2 for bad
input, 1 for an infeasible trajectory in ``trajectory check``), no traceback
(set ``AGILETRACK_DEBUG=1`` to see one for an unexpected error).
"""

from __future__ import annotations

import json
import os
import sys

import click


def _emit_json(doc) -> None:
    click.echo(json.dumps(doc, indent=1, default=_json_default))


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _console():
    from rich.console import Console
    return Console(stderr=True)


def _print_table(title, rows, console=None) -> None:
    from rich.table import Table
    console = console or __import__("rich.console", fromlist=["Console"]).Console()
    t = Table(title=title)
    for i, h in enumerate(rows[0]):
        t.add_column(h, justify="left" if i == 0 else "right")
    for r in rows[1:]:
        t.add_row(*[str(c) for c in r])
    console.print(t)


def _positive_int(ctx, param, value):
    if value is not None and value < 1:
        raise click.BadParameter(f"must be a positive integer, got {value}")
    return value


def _policy_option(controller: str, policy) -> dict:
    """``--policy`` becomes the ppo factories' argument; for other trackers it is an error."""
    from agiletrack.control import POLICY_TRACKERS
    if policy is None:
        return {}
    if controller not in POLICY_TRACKERS:
        raise click.BadParameter(f"only the {' and '.join(POLICY_TRACKERS)} controllers take a "
                                 f"policy, not {controller!r}", param_hint="--policy")
    return {"policy": policy}


def _load_checked(path: str, allow_infeasible: bool):
    """Load a trajectory file; refuse it if infeasible unless allowed."""
    from agiletrack.reference.trajectory import TrajectoryError, check_feasibility, load_trajectory
    traj = load_trajectory(path)
    rep = check_feasibility(traj)
    if not rep.feasible and not allow_infeasible:
        raise TrajectoryError(path, "trajectory",
                              f"infeasible: {rep.first_violation} "
                              "(time-scale it, or pass --allow-infeasible)")
    return traj, rep


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="agiletrack")
def cli():
    """High-speed trajectory tracking for the Crazyflie 2.1: simulator, firmware
    attitude stack, B-spline trajectories, trackers and their comparison."""


# ---------------------------------------------------------------- limits
@cli.command()
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def limits(as_json):
    """The vehicle's derived limits (thesis §2.1, §2.3.2), computed from the parameters."""
    from agiletrack.core.params import CRAZYFLIE as p
    doc = {
        "hover_rpm": p.hover_rpm, "hover_pwm": p.hover_pwm,
        "weight_n": p.weight_n, "max_thrust_n": p.max_thrust_n,
        "motor_max_thrust_n": p.motor_max_thrust_n,
        "max_forward_speed_m_s": p.max_forward_speed_m_s,
        "max_climb_rate_m_s": p.max_climb_rate_m_s,
        "max_climb_rate_thesis_printed_m_s": 2.96,
        "a_max_at_rest_m_s2": p.a_max_m_s2(0.0), "a_max_at_0_7_m_s_m_s2": p.a_max_m_s2(0.7),
    }
    if as_json:
        _emit_json(doc)
        return
    rows = [["limit", "value", "unit"],
            ["hover RPM (per motor)", f"{doc['hover_rpm']:.0f}", "rpm"],
            ["hover PWM (per motor)", f"{doc['hover_pwm']:.0f}", "pwm"],
            ["weight", f"{doc['weight_n']:.4f}", "N"],
            ["T_max (Table 2.2, feasibility)", f"{doc['max_thrust_n']:.5f}", "N"],
            ["motor thrust at full PWM", f"{doc['motor_max_thrust_n']:.4f}", "N"],
            ["max forward speed (Eq. 2.28b)", f"{doc['max_forward_speed_m_s']:.2f}", "m/s"],
            ["max climb rate (Eq. 2.28a)*", f"{doc['max_climb_rate_m_s']:.2f}", "m/s"],
            ["a_max at rest (Fig. 2.5)", f"{doc['a_max_at_rest_m_s2']:.2f}", "m/s^2"],
            ["a_max at 0.7 m/s", f"{doc['a_max_at_0_7_m_s_m_s2']:.2f}", "m/s^2"]]
    _print_table("Crazyflie 2.1 derived limits", rows)
    click.echo("* the thesis prints 2.96 m/s; Table 2.2 gives 4.19 m/s through Eq. 2.28a.")


# ---------------------------------------------------------------- trajectory
@cli.group()
def trajectory():
    """Make, check and plot trajectory files (agiletrack.bspline/1 JSON, or CSV t,x,y,z)."""


@trajectory.command("random")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the thesis distribution.")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the trajectory here (JSON); default: trajectory-SEED.json")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_random(seed, out, as_json):
    """A random trajectory from the thesis distribution (docs/spec.md §3)."""
    from agiletrack.reference.trajectory import check_feasibility, thesis_trajectory
    if seed < 0:
        raise click.BadParameter(f"must be >= 0, got {seed}", param_hint="--seed")
    traj = thesis_trajectory(seed)
    out = out or f"trajectory-{seed}.json"
    traj.save(out)
    rep = check_feasibility(traj)
    doc = {"file": out, "seed": seed, "duration_s": traj.duration_s, **rep.to_dict()}
    if as_json:
        _emit_json(doc)
    else:
        click.echo(f"wrote {out}: {traj.duration_s:.2f} s, peak horizontal speed "
                   f"{rep.peak_horizontal_speed_m_s:.2f} m/s, peak acceleration "
                   f"{rep.peak_horizontal_accel_m_s2:.2f} m/s^2 "
                   f"({100 * rep.peak_accel_ratio:.0f} % of a_max(v))")


@trajectory.command("shape")
@click.argument("name", type=click.Choice(["circle", "figure8", "climb"]))
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the trajectory here (JSON); default: NAME.json")
def trajectory_shape(name, out):
    """A shape outside the thesis distribution (generalisation tests)."""
    from agiletrack.reference.trajectory import check_feasibility, shape_trajectory
    traj = shape_trajectory(name)
    out = out or f"{name}.json"
    traj.save(out)
    rep = check_feasibility(traj)
    click.echo(f"wrote {out}: {traj.duration_s:.2f} s, peak horizontal speed "
               f"{rep.peak_horizontal_speed_m_s:.2f} m/s, peak acceleration "
               f"{rep.peak_horizontal_accel_m_s2:.2f} m/s^2 "
               f"({100 * rep.peak_accel_ratio:.0f} % of a_max(v))")


@trajectory.command("check")
@click.argument("file", type=str)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_check(file, as_json):
    """Check a trajectory's feasibility; exit 1 naming the first violated constraint."""
    from agiletrack.reference.trajectory import check_feasibility, load_trajectory
    traj = load_trajectory(file)
    rep = check_feasibility(traj)
    doc = {"file": file, "duration_s": traj.duration_s, **rep.to_dict()}
    if as_json:
        _emit_json(doc)
    elif rep.feasible:
        click.echo(f"{file}: feasible ({traj.duration_s:.2f} s, peak acceleration "
                   f"{100 * rep.peak_accel_ratio:.0f} % of a_max(v))")
    if not rep.feasible:
        click.echo(f"{file}: infeasible: {rep.first_violation}", err=True)
        return 1
    return 0


@trajectory.command("show")
@click.argument("file", type=str)
@click.option("--out", type=click.Path(dir_okay=False), default=None,
              help="PNG to write; default: FILE with .png")
def trajectory_show(file, out):
    """Plot a trajectory: top view, speed and acceleration against the limits (PNG)."""
    from agiletrack.core.params import CRAZYFLIE
    from agiletrack.experiments import figures as plots
    from agiletrack.reference.trajectory import load_trajectory
    traj = load_trajectory(file)
    out = out or os.path.splitext(file)[0] + ".png"
    plots.trajectory_figure(traj, CRAZYFLIE, out)
    click.echo(f"wrote {out}")


# ---------------------------------------------------------------- track
def _plant_config(mass_scale: float, drag_scale: float):
    """SimConfig whose plant differs from the nominal vehicle by the given factors."""
    import dataclasses

    from agiletrack.core.params import CRAZYFLIE
    from agiletrack.core.sim import SimConfig
    for name, v in (("--mass-scale", mass_scale), ("--drag-scale", drag_scale)):
        if not (v > 0 and v < float("inf")):
            raise click.BadParameter(f"must be a positive number, got {v}", param_hint=name)
    plant = dataclasses.replace(CRAZYFLIE, mass_kg=CRAZYFLIE.mass_kg * mass_scale,
                                effective_area_m2=CRAZYFLIE.effective_area_m2 * drag_scale)
    return SimConfig(params=plant)


def _sim_config(physics_hz, control_hz):
    from agiletrack.core.sim import SimConfig
    return SimConfig(physics_hz=physics_hz, control_hz=control_hz)


@cli.command()
@click.option("--trajectory", "traj_file", required=True, help="Trajectory file (JSON or CSV).")
@click.option("--controller", default="pid", show_default=True, help="Tracker name.")
@click.option("--log", "log_file", type=click.Path(dir_okay=False), default=None,
              help="Write a CSV log, one row per physics step.")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-track",
              show_default=True, help="Folder for metrics.json and tracking.png.")
@click.option("--no-figure", is_flag=True, help="Skip the PNG.")
@click.option("--allow-infeasible", is_flag=True, help="Fly an infeasible trajectory anyway.")
@click.option("--physics-hz", type=int, default=500, show_default=True)
@click.option("--control-hz", type=int, default=100, show_default=True)
@click.option("--policy", type=str, default=None,
              help="ppo or ppo-raw only: a policy .npz of your own (default: the shipped one).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def track(traj_file, controller, log_file, out, no_figure, allow_infeasible, physics_hz,
          control_hz, policy, as_json):
    """Fly one trajectory with one controller: metrics, a tracking figure, a log."""
    from pathlib import Path

    from agiletrack.control import make_controller
    from agiletrack.core._io import write_text
    from agiletrack.experiments.runner import run_batch, write_log_csv
    ctrl = make_controller(controller, **_policy_option(controller, policy))
    cfg = _sim_config(physics_hz, control_hz)
    traj, _ = _load_checked(traj_file, allow_infeasible)
    res = run_batch(ctrl, [traj], cfg, record=[0], log=log_file is not None)
    doc = res.run_metrics(0)
    doc["trajectory"] = traj_file
    outp = Path(out)
    write_text(outp / "metrics.json", json.dumps(doc, indent=1))
    if not no_figure:
        from agiletrack.experiments import figures as plots
        plots.tracking_figure({controller: res.recording}, outp / "tracking.png")
    if log_file:
        write_log_csv(res.log, log_file, cfg.params)
    if as_json:
        _emit_json(doc)
        return
    r = doc["rms"]
    rows = [["metric", "value"]] + [[k, f"{v:.3f}"] for k, v in r.items()] + [
        ["max_pos_error_cm", f"{doc['max_pos_error_cm']:.3f}"],
        ["crashed", str(doc["crashed"])], ["out_of_bounds", str(doc["out_of_bounds"])],
        ["ref_peak_accel_m_s2", f"{doc['ref_peak_accel_m_s2']:.3f}"],
        ["ref_peak_speed_m_s", f"{doc['ref_peak_speed_m_s']:.3f}"],
        ["control_ms mean / p99", f"{doc['control_ms']['mean']:.4f} / {doc['control_ms']['p99']:.4f}"]]
    _print_table(f"{controller} on {traj_file}", rows)
    click.echo(f"wrote {outp / 'metrics.json'}" + ("" if no_figure else f", {outp / 'tracking.png'}")
               + (f", {log_file}" if log_file else ""))


# ---------------------------------------------------------------- compare
@cli.command()
@click.option("--controllers", default=None,
              help="Comma-separated tracker names (default: all available).")
@click.option("--n", "n", type=int, default=None, callback=_positive_int,
              help="Runs of the suite (default 50; 500 for the thesis protocol).")
@click.option("--seed", type=int, default=0, show_default=True, help="First seed of the suite.")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-report",
              show_default=True, help="Report folder.")
@click.option("--mass-scale", type=float, default=1.0, show_default=True,
              help="Plant mass = nominal x this (trackers keep the nominal model).")
@click.option("--drag-scale", type=float, default=1.0, show_default=True,
              help="Plant body drag = nominal x this (trackers keep the nominal model).")
@click.option("--policy", type=str, default=None,
              help="Policy .npz for ppo and ppo-raw (default: the shipped one).")
@click.option("--suite", type=click.Choice(["thesis", "wall-stop"]), default="thesis",
              show_default=True,
              help="thesis: the Monte Carlo suite; wall-stop: its runs that can be moved to "
                   "stop 0.5 mm from a wall (stress).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def compare(controllers, n, seed, out, mass_scale, drag_scale, policy, suite, as_json):
    """Monte Carlo comparison of trackers on the thesis suite (Tables 4.2 / 5.1), or on
    the wall-stop stress suite."""
    from agiletrack.control import CONTROLLERS, POLICY_TRACKERS
    from agiletrack.experiments.report import DEFAULT_N, run_comparison
    names = list(dict.fromkeys(c.strip() for c in controllers.split(",") if c.strip())) \
        if controllers is not None else sorted(CONTROLLERS)  # duplicates dropped, order kept
    if not names:
        raise click.BadParameter("no controller given", param_hint="--controllers")
    for name in names:
        if name not in CONTROLLERS:
            raise click.BadParameter(f"unknown controller {name!r}; choose from: "
                                     f"{', '.join(sorted(CONTROLLERS))}", param_hint="--controllers")
    if seed < 0:
        raise click.BadParameter(f"must be >= 0, got {seed}", param_hint="--seed")
    takers = [name for name in names if name in POLICY_TRACKERS]
    if policy is not None and not takers:
        raise click.BadParameter(f"only the {' and '.join(POLICY_TRACKERS)} trackers take a "
                                 "policy; add one to --controllers", param_hint="--policy")
    n = n or DEFAULT_N
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
    with Progress(TextColumn("{task.description}"), BarColumn(), TimeRemainingColumn(),
                  console=_console(), transient=True) as bar:
        tasks = {}

        def progress(name, done, total):
            if name not in tasks:
                tasks[name] = bar.add_task(f"{name} x {n} runs", total=total)
            bar.update(tasks[name], completed=done)
        doc = run_comparison(names, n=n, seed=seed, out=out, progress=progress,
                             config=_plant_config(mass_scale, drag_scale),
                             controller_options={name: _policy_option(name, policy)
                                                 for name in takers},
                             suite=suite)
    if as_json:
        _emit_json(doc)
        return
    _print_table(f"RMS over {doc['suite']['title']}", doc["table"])
    click.echo(f"report written to {out}/ (summary.md, summary.csv, metrics.json, "
               "tracking.png, rms_distribution.png)")


# ---------------------------------------------------------------- swarm
def _point(value: str, hint: str):
    try:
        pt = [float(v) for v in value.split(",")]
    except ValueError:
        pt = []
    if len(pt) != 3:
        raise click.BadParameter(f"must be X,Y,Z in metres, got {value!r}", param_hint=hint)
    return pt


@cli.command()
@click.option("--n", "n", type=int, default=3, show_default=True, help="Number of vehicles.")
@click.option("--controller", default="lqi", show_default=True, help="Tracker name.")
@click.option("--meeting-point", default="2.0,2.0,1.0", show_default=True,
              help="Centre of the 20 cm circle, X,Y,Z [m].")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the start layout.")
@click.option("--min-gap", type=float, default=1.0, show_default=True,
              help="Least time between two passes [s].")
@click.option("--timing", type=click.Choice(["tracker", "reference"]), default="tracker",
              show_default=True, help="Put each vehicle's predicted flown crossing on its slot "
              "(tracker), or its reference's crossing, as the thesis does (reference).")
@click.option("--mass-scale", type=float, default=1.0, show_default=True,
              help="Flown plant mass = nominal x this (the timing prediction keeps the nominal).")
@click.option("--drag-scale", type=float, default=1.0, show_default=True,
              help="Flown plant body drag = nominal x this (prediction: nominal).")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-swarm",
              show_default=True, help="Folder for report.json and the figures.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def swarm(n, controller, meeting_point, seed, min_gap, timing, mass_scale, drag_scale, out,
          as_json):
    """Time-synchronised pass of N vehicles through a 20 cm circle (thesis §3.1.3)."""
    from pathlib import Path

    from agiletrack.control import make_controller
    from agiletrack.core._io import write_text
    from agiletrack.experiments import figures as plots
    from agiletrack.experiments.swarm import fly, make_scenario
    if n < 1:
        raise click.BadParameter(f"must be >= 1, got {n}", param_hint="--n")
    if seed < 0:
        raise click.BadParameter(f"must be >= 0, got {seed}", param_hint="--seed")
    ctrl = make_controller(controller)
    scenario = make_scenario(n, _point(meeting_point, "--meeting-point"), seed=seed)
    plant = _plant_config(mass_scale, drag_scale)
    report = fly(ctrl, scenario, min_gap_s=min_gap, timing=timing, config=plant)
    outp = Path(out)
    plots.swarm_figures(report, outp / "top_view.png", outp / "xyz.png")
    doc = {k: v for k, v in report.items() if k != "recording"}
    write_text(outp / "report.json", json.dumps(doc, indent=1))
    if as_json:
        _emit_json(doc)
        return
    rows = [["vehicle", "priority", "planned [s]", "reference [s]", "actual [s]", "error [s]",
             "pass [cm]", "in circle", "knot scale"]]
    for v in doc["vehicles"]:
        rows.append([v["vehicle"], v["priority"], f"{v['planned_time_s']:.0f}",
                     f"{v['reference_time_s']:.3f}", f"{v['actual_time_s']:.3f}",
                     f"{v['timing_error_s']:.3f}",
                     f"{100 * v['pass_distance_m']:.1f}", "yes" if v["inside_circle"] else "NO",
                     f"{v['knot_scale']:.2f}"])
    _print_table(f"{controller}: {n} vehicles through {doc['meeting_point_m']} "
                 f"({timing} timing)", rows)
    sep = doc["min_separation_m"]
    click.echo(f"mean timing error {doc['mean_timing_error_s']:.3f} s (max "
               f"{doc['max_timing_error_s']:.3f} s); every pass in the circle: "
               f"{'yes' if doc['all_inside_circle'] else 'NO'}; minimum separation "
               f"{'-' if sep is None else f'{sep:.2f} m'}; conflicts predicted before / after "
               f"scheduling: {len(doc['conflicts_before'])} / {len(doc['conflicts_after'])}")
    click.echo(f"wrote {outp / 'report.json'}, {outp / 'top_view.png'}, {outp / 'xyz.png'}")


# ---------------------------------------------------------------- avoid
@cli.command()
@click.option("--trials", type=int, default=10, show_default=True, help="Seeded obstacle fields.")
@click.option("--controller", default="lqi", show_default=True, help="Tracker name.")
@click.option("--density", type=float, default=1.2, show_default=True,
              help="Obstacles per m^2 between start and goal.")
@click.option("--seed", type=int, default=0, show_default=True, help="First seed.")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-avoid",
              show_default=True, help="Folder for report.json and the figure.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def avoid(trials, controller, density, seed, out, as_json):
    """Collision avoidance through a random obstacle field with a 1 m, 20 deg sensor (§3.2.1)."""
    from pathlib import Path

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from agiletrack.control import make_controller
    from agiletrack.core._io import write_text
    from agiletrack.experiments import figures as plots
    from agiletrack.experiments.avoid import AvoidConfig, run_trial, run_trials
    if trials < 1:
        raise click.BadParameter(f"must be a positive integer, got {trials}", param_hint="--trials")
    if seed < 0:
        raise click.BadParameter(f"must be >= 0, got {seed}", param_hint="--seed")
    make_controller(controller)  # unknown names fail before any work
    cfg = AvoidConfig(density_per_m2=density)
    with Progress(TextColumn("{task.description}"), BarColumn(), TimeRemainingColumn(),
                  console=_console(), transient=True) as bar:
        task = bar.add_task(f"avoid x {trials} trials", total=trials)
        doc = run_trials(lambda: make_controller(controller), trials, cfg, first_seed=seed,
                         progress=lambda d, t: bar.update(task, completed=d))
    doc["controller"] = controller
    outp = Path(out)
    write_text(outp / "report.json", json.dumps(doc, indent=1))
    shown = run_trial(make_controller(controller), cfg, seed, record=True)
    plots.avoid_figure(shown, outp / "avoid.png")
    if as_json:
        _emit_json(doc)
        return
    ok_v, ok_a = doc["success_peak_speed_m_s"], doc["success_peak_accel_m_s2"]
    ok = "-" if ok_v is None else f"{ok_v:.2f} m/s, {ok_a:.1f} m/s^2"
    click.echo(f"{controller}: success {100 * doc['success_rate']:.0f} % of {trials} "
               f"({doc['collisions']} collisions, {doc['crashes']} crashes); peak speed "
               f"{doc['peak_speed_m_s']:.2f} m/s, peak acceleration {doc['peak_accel_m_s2']:.1f} "
               f"m/s^2 ({ok} over the successful trials; thesis flight: 3.74 m/s, 7.8 m/s^2); "
               f"re-planner over all "
               f"{doc['planner_calls']} calls: median / p99 / max {doc['planner_ms_all_median']:.3f}"
               f" / {doc['planner_ms_all_p99']:.2f} / {doc['planner_ms_max']:.2f} ms wall clock, "
               f"{doc['planner_cpu_ms_all_median']:.3f} / {doc['planner_cpu_ms_all_p99']:.2f} / "
               f"{doc['planner_cpu_ms_all_max']:.2f} ms CPU")
    click.echo(f"wrote {outp / 'report.json'}, {outp / 'avoid.png'}")


# ---------------------------------------------------------------- train
@cli.group()
def train():
    """Train a learning tracker (needs the 'train' extra: torch, stable-baselines3)."""


@train.command("ppo")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-train",
              show_default=True, help="Folder for checkpoints, curve and policies.")
@click.option("--steps", type=int, default=None, callback=_positive_int,
              help="Total vehicle-steps (default 6 000 000).")
@click.option("--resume", is_flag=True, help="Continue from the newest checkpoint in --out.")
@click.option("--observation", type=click.Choice(["feedforward", "feedforward-wall", "thesis"]),
              default=None,
              help="Observation variant (default feedforward).")
@click.option("--reward", type=click.Choice(["corrected", "thesis"]), default=None,
              help="Reward variant (default corrected).")
@click.option("--n-envs", type=int, default=None, callback=_positive_int,
              help="Vehicles in the vector environment (default 256).")
@click.option("--eval-every", type=int, default=None, callback=_positive_int,
              help="Validation and checkpoint interval in steps (default 500 000).")
@click.option("--pool-size", type=int, default=None, callback=_positive_int,
              help="Training trajectories in the pool (default 4096).")
@click.option("--n-validation", type=int, default=None, callback=_positive_int,
              help="Validation trajectories (default 64).")
@click.option("--no-advantage-norm", is_flag=True,
              help="Skip per-minibatch advantage normalisation (no late degradation; README).")
@click.option("--wall-fraction", type=click.FloatRange(0.0, 1.0), default=None,
              help="Share of training trajectories moved to stop at a wall (README).")
@click.option("--wall-penalty", type=click.FloatRange(0.0), default=None,
              help="Reward lost per step at an x/y wall, fading out 1 cm from it (README).")
@click.option("--seed", type=int, default=None, help="Seed (default 0).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document at the end.")
def train_ppo(out, steps, resume, observation, reward, n_envs, eval_every, pool_size,
              n_validation, no_advantage_norm, wall_fraction, wall_penalty, seed, as_json):
    """PPO on the thesis trajectory distribution (thesis §4), with validation curve and
    checkpoints; writes best_policy.npz, policy.npz, curve.csv and curve.png."""
    from pathlib import Path

    from agiletrack.learning.train import PPOTrainConfig, latest_checkpoint, require_torch
    from agiletrack.learning.train import train as run_training
    given = {k: v for k, v in (("observation", observation), ("reward", reward),
                               ("n_envs", n_envs), ("eval_every_steps", eval_every),
                               ("pool_size", pool_size), ("n_validation", n_validation),
                               ("normalize_advantage", False if no_advantage_norm else None),
                               ("wall_fraction", wall_fraction), ("wall_penalty", wall_penalty),
                               ("seed", seed))
             if v is not None}
    if resume and given:
        raise click.BadParameter("a resumed run keeps its configuration; only --steps may "
                                 "change", param_hint="--resume")
    cfg = None if resume else PPOTrainConfig(**given)
    if resume:
        latest_checkpoint(out)  # no checkpoint: one line before anything starts
    require_torch()
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    con = _console()
    with Progress(TextColumn("ppo"), BarColumn(), TextColumn("{task.completed:,.0f} steps"),
                  TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[val]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=con) as bar:
        task = bar.add_task("ppo", total=None, rate="", val="")
        state = {}

        def progress(done, total, record):
            import time
            now = time.perf_counter()
            if "t0" not in state:
                state["t0"], state["s0"] = now, done
            rate = (done - state["s0"]) / max(now - state["t0"], 1e-9)
            last = record["curve"][-1] if record["curve"] else None
            val = "" if last is None else f"val x {last['x_cm']:.2f} y {last['y_cm']:.2f} cm"
            bar.update(task, total=total, completed=done, rate=f"{rate:,.0f} steps/s", val=val)
        record = run_training(cfg, out, resume=resume, total_steps=steps, progress=progress)
    from agiletrack.experiments import figures as plots
    outp = Path(out)
    plots.training_curve_figure(record["curve"], outp / "curve.png")
    if as_json:
        _emit_json(record)
        return
    best = record["best"]
    _print_table(f"ppo: {record['steps']:,} steps in {record['wall_s']:.0f} s", [
        ["validation (mean RMS)", "x [cm]", "y [cm]", "vx [cm/s]", "vy [cm/s]", "crash/OOB",
         "wall-stop failures"],
        ["final"] + [f"{record['curve'][-1][k]:.2f}" for k in ("x_cm", "y_cm", "vx_cm_s",
                                                                "vy_cm_s")]
        + [f"{record['curve'][-1]['crashed']}/{record['curve'][-1]['out_of_bounds']}",
           str(record['curve'][-1].get('wall_failures', '-'))],
        [f"best (step {best['steps']:,})"] + [f"{best[k]:.2f}" for k in ("x_cm", "y_cm",
                                                                        "vx_cm_s", "vy_cm_s")]
        + [f"{best['crashed']}/{best['out_of_bounds']}", str(best.get('wall_failures', '-'))]])
    click.echo(f"wrote {outp / 'best_policy.npz'}, {outp / 'policy.npz'}, {outp / 'curve.csv'}, "
               f"{outp / 'curve.png'}, {outp / 'checkpoints'}/")


# ---------------------------------------------------------------- bench
@cli.command()
@click.option("--quick", is_flag=True, help="Skip the 500-run comparison and memory runs.")
@click.option("--cem-tradeoff", is_flag=True,
              help="Instead: sweep cem's samples and horizon (RMS against solve time).")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-bench",
              show_default=True, help="Folder for the --cem-tradeoff table and figure.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def bench(quick, cem_tradeoff, out, as_json):
    """Performance benchmark: simulator vehicle-steps/s, cem solve time, comparison wall time."""
    con = _console()
    if cem_tradeoff:
        _bench_cem_tradeoff(out, as_json, con)
        return
    from agiletrack.bench import run_bench
    doc = run_bench(quick=quick, progress=lambda label: con.print(f"[dim]bench: {label}[/dim]"))
    if as_json:
        _emit_json(doc)
        return
    rows = [["figure", "value"]]
    for b, v in doc["sim_steps_per_s"].items():
        rows.append([f"simulator, batch {b} [vehicle-steps/s]", f"{v:,.0f}"])
    rows.append(["10 s flight, batch 1 [ms]", f"{doc['flight_10s_batch1_ms']:.1f}"])
    cem = doc["cem_solve_ms"]
    rows.append(["cem solve, one vehicle, one core [ms] median / p99",
                 f"{cem['median']:.3f} / {cem['p99']:.3f}"])
    for key, v in doc["env_steps_per_s"].items():
        batch, mode = key.split("_")
        sp = doc["env_steps_per_s_spread"][key]
        rows.append([f"RL vector env, batch {batch}, {mode} [vehicle-steps/s] median (min-max)",
                     f"{v:,.0f} ({sp['min']:,.0f}-{sp['max']:,.0f})"])
    ppo = doc["ppo_train_steps_per_s"]
    rows.append(["PPO training end to end [vehicle-steps/s]",
                 "- (needs the train extra)" if ppo is None else f"{ppo['median']:,.0f}"])
    rows.append(["compare --n 500 [s]", "-" if doc["compare_500_s"] is None
                 else f"{doc['compare_500_s']:.1f}"])
    mem = doc["memory_10k_vehicles_10s_peak_mib"]
    rows.append(["10 000 vehicles x 10 s, peak memory [MiB]", "-" if mem is None else f"{mem:.0f}"])
    m = doc["machine"]
    _print_table(f"agiletrack bench ({m['cpu_count']} CPUs, python {m['python']}, "
                 f"numpy {m['numpy']}, numba {m['numba']})", rows)


def _bench_cem_tradeoff(out, as_json, con) -> None:
    from pathlib import Path

    from agiletrack.bench import cem_tradeoff
    from agiletrack.core._io import write_text
    from agiletrack.experiments import figures as plots
    rows = cem_tradeoff(progress=lambda label: con.print(f"[dim]bench: {label}[/dim]"))
    outp = Path(out)
    write_text(outp / "cem_tradeoff.json", json.dumps(rows, indent=1))
    plots.cem_tradeoff_figure(rows, outp / "cem_tradeoff.png")
    if as_json:
        _emit_json(rows)
        return
    table = [["samples", "horizon", "x [cm]", "y [cm]", "vx [cm/s]", "vy [cm/s]",
              "solve ms median", "solve ms p99"]]
    for r in rows:
        table.append([r["samples"], r["horizon_steps"], f"{r['x_cm']:.2f}", f"{r['y_cm']:.2f}",
                      f"{r['vx_cm_s']:.1f}", f"{r['vy_cm_s']:.1f}", f"{r['solve_ms_median']:.3f}",
                      f"{r['solve_ms_p99']:.3f}"])
    _print_table("cem: RMS against solve time", table)
    click.echo(f"wrote {outp / 'cem_tradeoff.json'}, {outp / 'cem_tradeoff.png'}")


# ---------------------------------------------------------------- sitl, fly
def _xy(value: str, hint: str):
    try:
        v = [float(a) for a in value.split(",")]
    except ValueError:
        v = []
    if len(v) != 2 or not all(abs(a) < float("inf") for a in v):
        raise click.BadParameter(f"expected x,y in metres, got {value!r}", param_hint=hint)
    return v


@cli.command()
@click.option("--port", type=click.IntRange(1, 64535), default=19850, show_default=True,
              help="UDP port of vehicle 0 (vehicle i: PORT + i; pose stream: +1000).")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option("--n", type=int, default=1, show_default=True, callback=_positive_int,
              help="Number of vehicles, on consecutive ports.")
@click.option("--start", "start_xy", default="0,0", show_default=True,
              help="x,y [m] of vehicle 0 on the ground; vehicle i is SPACING further along +y.")
@click.option("--spacing-m", type=float, default=0.5, show_default=True)
@click.option("--duration-s", type=float, default=None,
              help="Stop after this many seconds (default: run until Ctrl-C or SIGTERM).")
@click.option("--pose-loss-after-s", type=float, default=None,
              help="Fault injection: stop the pose stream this long after the first thrust.")
@click.option("--pose-offset-after-s", type=float, default=None,
              help="Fault injection: shift the streamed position by --pose-offset-m then.")
@click.option("--pose-offset-m", default="0,0,0", show_default=True, help="dx,dy,dz [m].")
@click.option("--summary", "summary_file", type=click.Path(dir_okay=False), default=None,
              help="Write the session summary (events, setpoints, timing) as JSON on exit.")
@click.option("--log", "log_file", type=click.Path(dir_okay=False), default=None,
              help="Write vehicle 0's per-physics-step log (track's CSV format; the last "
                   "10 min at most) on exit.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON document.")
def sitl(port, host, n, start_xy, spacing_m, duration_s, pose_loss_after_s, pose_offset_after_s,
         pose_offset_m, summary_file, log_file, as_json):
    """Virtual Crazyflies that cflib connects to over UDP (udp://HOST:PORT), in real time."""
    import signal

    from agiletrack.core._io import write_text
    from agiletrack.hardware.sitl import POSE_PORT_OFFSET, VirtualCrazyflies
    start = _xy(start_xy, "--start")
    try:
        offset = [float(a) for a in pose_offset_m.split(",")]
    except ValueError:
        offset = []
    if len(offset) != 3:
        raise click.BadParameter(f"expected dx,dy,dz in metres, got {pose_offset_m!r}",
                                 param_hint="--pose-offset-m")
    for name, v in (("--duration-s", duration_s), ("--pose-loss-after-s", pose_loss_after_s),
                    ("--pose-offset-after-s", pose_offset_after_s)):
        if v is not None and not (0 <= v < float("inf")):
            raise click.BadParameter(f"must be a number >= 0, got {v}", param_hint=name)
    out = sys.stderr if as_json else sys.stdout

    def say(text):
        out.write(text + "\n")
        out.flush()

    srv = VirtualCrazyflies(n, host=host, port=port, start_m=start, spacing_m=spacing_m,
                            pose_loss_after_s=pose_loss_after_s,
                            pose_offset_after_s=pose_offset_after_s, pose_offset_m=offset,
                            log=log_file is not None,
                            on_event=lambda i, t, text: say(f"t={t:8.3f} s  vehicle {i}: {text}"))
    stop = []
    handler = lambda signum, frame: stop.append(signum)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def ready(uris):
        for i, u in enumerate(uris):
            say(f"vehicle {i}: {u} (pose stream: udp port {port + i + POSE_PORT_OFFSET})")
        say("ready")

    try:
        summary = srv.serve(duration_s=duration_s, should_stop=lambda: bool(stop),
                            on_ready=ready)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        srv.close()
    if summary_file:
        write_text(summary_file, json.dumps(summary, indent=1))
    if log_file:
        srv.write_log(log_file)
    if as_json:
        _emit_json(summary)
    else:
        say(f"stopped after {summary['t_s']:.2f} s"
            + (f"; wrote {summary_file}" if summary_file else "")
            + (f", {log_file}" if log_file else ""))


@cli.command()
@click.option("--uri", required=True,
              help="cflib URI: radio://0/80/2M/E7E7E7E7E7, or udp://127.0.0.1:19850 (sitl).")
@click.option("--trajectory", "traj_file", required=True, help="Trajectory file (JSON or CSV).")
@click.option("--controller", default="lqi", show_default=True, help="Tracker for the trajectory.")
@click.option("--mocap", default=None,
              help="Motion capture TYPE:HOST (motioncapture's names: vicon, optitrack, "
                   "qualisys, ...); default for udp:// URIs: the sitl's pose stream.")
@click.option("--body", default=None, help="Rigid-body name in the motion capture.")
@click.option("--geofence", default="0,0,0,4,4,2", show_default=True,
              help="xmin,ymin,zmin,xmax,ymax,zmax [m]: leaving it starts a controlled descent.")
@click.option("--max-tilt-deg", type=float, default=45.0, show_default=True,
              help="Roll and pitch setpoints are each clipped to this.")
@click.option("--max-thrust-pwm", type=float, default=60000.0, show_default=True)
@click.option("--pose-timeout-s", type=float, default=0.1, show_default=True,
              help="No new pose for this long: blind descent.")
@click.option("--descent-speed-m-s", type=float, default=0.3, show_default=True)
@click.option("--hold-s", type=float, default=2.0, show_default=True,
              help="Hover before and after the trajectory.")
@click.option("--transit-controller", default="lqi", show_default=True,
              help="Tracker for take-off, move, landing and descents.")
@click.option("--transit-speed-m-s", type=float, default=0.75, show_default=True,
              help="Peak speed of the take-off, move and landing legs.")
@click.option("--velocity-tau-s", type=float, default=0.0, show_default=True,
              help="Time constant of the velocity low-pass filter.")
@click.option("--connect-timeout-s", type=float, default=5.0, show_default=True)
@click.option("--dry-run", is_flag=True, help="Run everything but send zero thrust.")
@click.option("--allow-infeasible", is_flag=True, help="Fly an infeasible trajectory anyway.")
@click.option("--log", "log_file", type=click.Path(dir_okay=False), default=None,
              help="Write a CSV log (track's columns), one row per control cycle.")
@click.option("--out", type=click.Path(file_okay=False), default="agiletrack-fly",
              show_default=True, help="Folder for metrics.json.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def fly(uri, traj_file, controller, mocap, body, geofence, max_tilt_deg, max_thrust_pwm,
        pose_timeout_s, descent_speed_m_s, hold_s, transit_controller, transit_speed_m_s,
        velocity_tau_s, connect_timeout_s, dry_run, allow_infeasible, log_file, out, as_json):
    """Fly a trajectory on a Crazyflie (or the sitl) through cflib: take off, track, land."""
    import signal
    from pathlib import Path

    from agiletrack.control import CONTROLLERS
    from agiletrack.core._io import write_text
    from agiletrack.core.sim import SimConfig
    from agiletrack.hardware import fly as fl
    for hint, name in (("--controller", controller), ("--transit-controller", transit_controller)):
        if name not in CONTROLLERS:
            raise click.BadParameter(f"unknown controller {name!r}; choose from: "
                                     f"{', '.join(sorted(CONTROLLERS))}", param_hint=hint)
    if not (hold_s >= 0 and hold_s < float("inf")):
        raise click.BadParameter(f"must be >= 0, got {hold_s}", param_hint="--hold-s")
    if not (connect_timeout_s > 0 and connect_timeout_s < float("inf")):
        raise click.BadParameter(f"must be > 0, got {connect_timeout_s}",
                                 param_hint="--connect-timeout-s")
    traj, _ = _load_checked(traj_file, allow_infeasible)
    env = fl.SafetyEnvelope(geofence=fl.Geofence.parse(geofence), max_tilt_deg=max_tilt_deg,
                            max_thrust_pwm=max_thrust_pwm, pose_timeout_s=pose_timeout_s,
                            descent_speed_m_s=descent_speed_m_s)
    if not (transit_speed_m_s > 0 and transit_speed_m_s < float("inf")):
        raise click.BadParameter(f"must be > 0, got {transit_speed_m_s}",
                                 param_hint="--transit-speed-m-s")
    opts = fl.FlightOptions(hold_s=hold_s, transit_controller=transit_controller,
                            transit_speed_m_s=transit_speed_m_s,
                            velocity_tau_s=velocity_tau_s, dry_run=dry_run)
    fl.PoseEstimator(velocity_tau_s)  # validates the time constant
    fl.check_trajectory_in_fence(traj, env.geofence, SimConfig().control_dt_s)
    err = sys.stderr

    def say(text):
        err.write(text + "\n")
        err.flush()

    source = link = None
    try:
        first = None
        if mocap is not None:
            kind, host = fl.parse_mocap(mocap)
            if not body:
                raise click.BadParameter("--mocap needs --body NAME", param_hint="--body")
            source = fl.MocapPoseSource(kind, host, body)
            first = source.open(connect_timeout_s)
        else:
            source = fl.SitlPoseSource(*fl.sitl_pose_address(uri))
        link = fl.CflibLink(uri)
        link.open(connect_timeout_s)
        say(f"connected to {uri}; pose from {source.name}")
        if first is None:
            first = source.open(connect_timeout_s)
        stops = []
        old = signal.signal(signal.SIGINT, lambda signum, frame: stops.append(signum))
        try:
            res = fl.fly(link, source, traj, controller, env, opts, first_pose=first,
                         stop_requests=lambda: len(stops),
                         on_event=lambda t, text: say(f"t={t:7.2f} s  {text}"))
        finally:
            signal.signal(signal.SIGINT, old)
    except KeyboardInterrupt:
        raise click.Abort() from None
    finally:
        if link is not None:
            link.close()
        if source is not None:
            source.close()
    doc = res.metrics
    doc["trajectory"] = traj_file
    doc["uri"] = uri
    doc["events"] = res.events
    outp = Path(out)
    write_text(outp / "metrics.json", json.dumps(doc, indent=1))
    if log_file:
        fl.write_flight_log(res.log, log_file)
    if as_json:
        _emit_json(doc)
    else:
        r = doc["rms"]
        lp = doc["loop"]

        def f3(v):
            return "n/a" if v is None else f"{v:.3f}"
        rows = [["metric", "value"]] + [[k, f3(v)] for k, v in r.items()] + [
            ["max_pos_error_cm", f3(doc["max_pos_error_cm"])],
            ["crashed", str(doc["crashed"])], ["out_of_bounds", str(doc["out_of_bounds"])],
            ["ref_peak_accel_m_s2", f"{doc['ref_peak_accel_m_s2']:.3f}"],
            ["ref_peak_speed_m_s", f"{doc['ref_peak_speed_m_s']:.3f}"],
            ["control_ms mean / p99",
             f"{doc['control_ms']['mean']:.4f} / {doc['control_ms']['p99']:.4f}"],
            ["loop period ms median / p99",
             f"{lp['period_ms']['median']:.2f} / {lp['period_ms']['p99']:.2f}"],
            ["pose to setpoint ms median / p99",
             f"{lp['pose_to_setpoint_ms']['median']:.2f} / {lp['pose_to_setpoint_ms']['p99']:.2f}"],
            ["missed frames", str(lp["missed_frames"])]]
        _print_table(f"{controller} on {traj_file} via {uri}" + (" (dry run)" if dry_run else ""),
                     rows)
        click.echo(f"wrote {outp / 'metrics.json'}" + (f", {log_file}" if log_file else ""))
    if not res.completed:
        say(f"agiletrack: flight ended early: {res.safety_event}")
        sys.exit(1)


# ---------------------------------------------------------------- entry point
def main(argv=None) -> None:
    """Console entry point: one-line errors, never a traceback."""
    from agiletrack.reference.trajectory import TrajectoryError
    try:
        rv = cli.main(args=argv, prog_name="agiletrack", standalone_mode=False)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.exceptions.Abort:
        click.echo("agiletrack: aborted", err=True)
        sys.exit(130)
    except click.ClickException as e:
        click.echo(f"agiletrack: error: {e.format_message()}".replace("\n", " "), err=True)
        sys.exit(2)
    except (TrajectoryError, ValueError, OSError, ImportError) as e:
        click.echo(f"agiletrack: error: {e}".replace("\n", " "), err=True)
        sys.exit(2)
    except Exception as e:
        if os.environ.get("AGILETRACK_DEBUG"):
            raise
        click.echo(f"agiletrack: internal error: {type(e).__name__}: {e} "
                   "(set AGILETRACK_DEBUG=1 for the traceback)".replace("\n", " "), err=True)
        sys.exit(3)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
