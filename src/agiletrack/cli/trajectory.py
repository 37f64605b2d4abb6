"""``agiletrack trajectory``: make, check and plot trajectory files."""

from __future__ import annotations

import math
import os

import click

from agiletrack.cli.options import (
    LibraryChoice,
    check_seed,
    parse_floats,
    vehicle_model,
    vehicle_option,
)
from agiletrack.cli.output import OutputPath, emit_json


@click.group()
def trajectory():
    """Make, check, convert, time-scale and plot trajectory files: agiletrack.bspline/1
    JSON, waypoint CSV (t,x,y,z[,vx,vy,vz][,ax,ay,az][,yaw[,yawrate]]) or
    uav_trajectories / Crazyswarm polynomial CSV (duration,x^0..yaw^7)."""


def _floats_option(text, n: int, flag: str, what: str):
    if text is None:
        return None
    v = parse_floats(text, n)
    if v is None or not all(math.isfinite(a) for a in v):
        raise click.BadParameter(f"expected {what}, got {text!r}", param_hint=flag)
    return v


def _box_option(text: str):
    """``--box``: thesis (default), none (the ground only) or six numbers."""
    import numpy as np

    from agiletrack.core.arena import THESIS_BOX_M
    if text == "thesis":
        return THESIS_BOX_M
    if text == "none":
        return np.array([[-np.inf, -np.inf, 0.0], [np.inf, np.inf, np.inf]])
    from agiletrack.core.errors import ConfigError
    from agiletrack.reference.feasibility import flight_box
    v = _floats_option(text, 6, "--box", "thesis, none or X0,Y0,Z0,X1,Y1,Z1 [m]")
    try:
        return flight_box(np.array(v, dtype=float).reshape(2, 3))
    except ConfigError as exc:
        raise click.BadParameter(str(exc).removeprefix("box: "), param_hint="--box") from None


def _wrote(out, traj, rep) -> str:
    return (f"wrote {out}: {traj.duration_s:.2f} s, peak horizontal speed "
            f"{rep.peak_horizontal_speed_m_s:.2f} m/s, peak acceleration "
            f"{rep.peak_horizontal_accel_m_s2:.2f} m/s^2 "
            f"({100 * rep.peak_accel_ratio:.0f} % of a_max(v))")


@trajectory.command("random")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the thesis distribution.")
@click.option("--out", "out", type=OutputPath(), default=None,
              help="Write the trajectory here (JSON); default: trajectory-SEED.json")
@vehicle_option(help_text="The vehicle whose limits the draw is time-scaled to: cf21 (the "
                          "suite's) or cf21-brushless.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_random(seed, out, vehicle, as_json):
    """A random trajectory from the thesis distribution (docs/spec.md §3)."""
    from agiletrack.reference.trajectory import check_feasibility, thesis_trajectory
    check_seed(seed)
    params = vehicle_model(vehicle)
    traj = thesis_trajectory(seed, params)
    out = out or f"trajectory-{seed}.json"
    traj.save(out)
    rep = check_feasibility(traj, params)
    doc = {"file": out, "seed": seed, "duration_s": traj.duration_s, **rep.to_dict()}
    if as_json:
        emit_json(doc)
    else:
        click.echo(_wrote(out, traj, rep))


@trajectory.command("shape")
@click.argument("name", type=LibraryChoice("agiletrack.reference.trajectory:SHAPES"))
@click.option("--out", "out", type=OutputPath(), default=None,
              help="Write the trajectory here (JSON); default: NAME.json")
@vehicle_option(help_text="The vehicle whose limits the shape is timed to: cf21 or "
                          "cf21-brushless.")
def trajectory_shape(name, out, vehicle):
    """A shape outside the thesis distribution (generalisation tests)."""
    from agiletrack.reference.trajectory import check_feasibility, shape_trajectory
    params = vehicle_model(vehicle)
    traj = shape_trajectory(name, params)
    out = out or f"{name}.json"
    traj.save(out)
    rep = check_feasibility(traj, params)
    click.echo(_wrote(out, traj, rep))


@trajectory.command("check")
@click.argument("file", type=str)
@click.option("--box", "box_text", default="thesis", show_default=True,
              help="The flight box the path must stay in: thesis (0..4 x 0..4 x 0..2 m), "
                   "none (the ground only) or X0,Y0,Z0,X1,Y1,Z1 [m].")
@vehicle_option(help_text="The vehicle whose limits apply: cf21 or cf21-brushless.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_check(file, box_text, vehicle, as_json):
    """Check a trajectory's feasibility (speed, climb, acceleration, thrust) and that it
    stays in the flight box and above the ground; exit 1 naming the first violation."""
    from agiletrack.reference.trajectory import check_feasibility, load_trajectory
    box = _box_option(box_text)
    traj = load_trajectory(file)
    rep = check_feasibility(traj, vehicle_model(vehicle), box_m=box)
    doc = {"file": file, "vehicle": vehicle, "duration_s": traj.duration_s,
           "box_m": [[v if math.isfinite(v) else None for v in row] for row in box.tolist()],
           **rep.to_dict()}
    if as_json:
        emit_json(doc)
    elif rep.feasible:
        click.echo(f"{file}: feasible ({traj.duration_s:.2f} s, peak acceleration "
                   f"{100 * rep.peak_accel_ratio:.0f} % of a_max(v))")
    if not rep.feasible:
        from agiletrack.reference.feasibility import Constraint
        hint = ("" if rep.first_violation.constraint is Constraint.FLIGHT_BOX
                else "; `agiletrack trajectory scale` slows it down")
        click.echo(f"{file}: infeasible: {rep.first_violation}{hint}", err=True)
        return 1
    return 0


@trajectory.command("convert")
@click.argument("file", type=str)
@click.option("--out", "out", type=OutputPath(), required=True,
              help="The file to write; its format from --to, else from its extension "
                   "(.json: agiletrack.bspline/1, .csv: polynomial pieces).")
@click.option("--to", "to", type=click.Choice(["bspline", "poly", "waypoints"]), default=None,
              help="Output format: bspline (JSON), poly (uav_trajectories CSV, relative to "
                   "the take-off point), waypoints (CSV of t,x..az and yaw,yawrate, every "
                   "--dt).")
@click.option("--offset", "offset_text", default=None, metavar="X,Y,Z",
              help="Move the trajectory by this [m] (a polynomial file read: its take-off "
                   "point lands at (2, 2, 1) m plus this).")
@click.option("--time-scale", "time_scale", type=click.FloatRange(min=0, min_open=True),
              default=None, help="Stretch time by this factor (2: twice as slow).")
@click.option("--fit", "fit", type=click.Choice(["interpolate", "lsq"]), default="interpolate",
              show_default=True, help="Waypoint CSV input: through every waypoint "
              "(minimum snap), or a least-squares fit that misses them (printed).")
@click.option("--control-points", "n_cp", type=click.IntRange(min=6), default=None,
              help="With --fit lsq: control points (default about one per 0.25 s).")
@click.option("--dt", "dt_s", type=click.FloatRange(min=0, min_open=True), default=None,
              help="--to waypoints: a row every this many seconds (default 0.1).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_convert(file, out, to, offset_text, time_scale, fit, n_cp, dt_s, as_json):
    """Convert a trajectory between agiletrack.bspline/1, waypoint CSV and the
    uav_trajectories (Crazyswarm) polynomial CSV."""
    from agiletrack.reference.files import WAYPOINTS_DT_S, read_trajectory, save_trajectory
    from agiletrack.reference.files import trajectory_file_format as file_format
    offset = _floats_option(offset_text, 3, "--offset", "X,Y,Z [m]")
    if n_cp is not None and fit != "lsq":
        raise click.BadParameter("only with --fit lsq", param_hint="--control-points")
    try:
        fmt = file_format(out, to)
    except ValueError as exc:
        raise click.BadParameter(str(exc).split(": ", 1)[-1], param_hint="--out") from None
    if dt_s is not None and fmt.value != "waypoints":
        raise click.BadParameter("only with --to waypoints", param_hint="--dt")
    traj, info = read_trajectory(file, fit=fit, n_control_points=n_cp, offset_m=offset)
    if time_scale is not None:
        traj = traj.time_scaled(time_scale)
    save_trajectory(traj, out, fmt, dt_s=dt_s if dt_s is not None else WAYPOINTS_DT_S)
    doc = {"file": file, "out": out, "from": info["format"], "to": fmt.value,
           "rows": info["rows"], "duration_s": traj.duration_s,
           "max_deviation_m": info["max_deviation_m"]}
    if fit == "lsq" and info["format"] == "waypoints":
        doc.update(worst_row=info["worst_row"], worst_t_s=info["worst_t_s"])
        click.echo(f"{file}: warning: a least-squares fit misses the waypoints by up to "
                   f"{100 * info['max_deviation_m']:.2f} cm (row {info['worst_row']}, "
                   f"t={info['worst_t_s']:.3f} s); without --fit lsq the curve passes "
                   "through every one", err=True)
    if as_json:
        emit_json(doc)
    else:
        dev = info["max_deviation_m"]
        how = (f"; within {1000 * dev:.3f} mm of the file's "
               f"{'polynomials' if info['format'] == 'poly' else 'waypoints'}"
               if info["format"] != "bspline" else "")
        click.echo(f"wrote {out} ({fmt.value}): {traj.duration_s:.2f} s{how}")


@trajectory.command("scale")
@click.argument("file", type=str)
@click.option("--out", "out", type=OutputPath(), required=True,
              help="The time-scaled trajectory (format by extension, as convert).")
@click.option("--margin", type=click.FloatRange(min=0, max=1, max_open=True), default=0.1,
              show_default=True, help="Keep every limit's use at most 1 - margin "
              "(0.1: 90 % of the speed, climb, acceleration and thrust limits).")
@vehicle_option(help_text="The vehicle whose limits apply: cf21 or cf21-brushless.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_scale(file, out, margin, vehicle, as_json):
    """Time-scale a trajectory to a feasibility margin: slower if it is too fast, faster
    if it has room to spare."""
    from agiletrack.reference.feasibility import (
        check_feasibility,
        margin_problem,
        max_margin,
        scale_to_margin,
        tightest_limit,
    )
    params = vehicle_model(vehicle)
    if margin > max_margin(params):
        raise click.BadParameter(margin_problem(margin, params), param_hint="--margin")
    from agiletrack.reference.files import save_trajectory
    from agiletrack.reference.files import trajectory_file_format as file_format
    from agiletrack.reference.trajectory import load_trajectory
    try:
        fmt = file_format(out)
    except ValueError as exc:
        raise click.BadParameter(str(exc).split(": ", 1)[-1], param_hint="--out") from None
    traj = load_trajectory(file)
    scaled, factor = scale_to_margin(traj, margin, params)
    save_trajectory(scaled, out, fmt)
    rep = check_feasibility(scaled, params)
    which, use = tightest_limit(rep, params)
    doc = {"file": file, "out": out, "margin": margin, "factor": factor,
           "duration_s": scaled.duration_s, "tightest": which.value, "tightest_use": use,
           **rep.to_dict()}
    if as_json:
        emit_json(doc)
    else:
        click.echo(f"wrote {out}: time x {factor:.4f}, {traj.duration_s:.2f} -> "
                   f"{scaled.duration_s:.2f} s; its tightest limit, {which.value}, used to "
                   f"{100 * use:.1f} %")


@trajectory.command("show")
@click.argument("file", type=str)
@click.option("--out", type=OutputPath(), default=None,
              help="PNG to write; default: FILE with .png")
@vehicle_option(help_text="The vehicle whose limits apply: cf21 or cf21-brushless.")
def trajectory_show(file, out, vehicle):
    """Plot a trajectory: top view, speed and acceleration against the limits (PNG)."""
    from agiletrack.experiments import figures as plots
    from agiletrack.reference.files import read_trajectory
    traj, info = read_trajectory(file)
    out = out or os.path.splitext(file)[0] + ".png"
    plots.trajectory_figure(traj, vehicle_model(vehicle), out, waypoints_m=info.get("waypoints_m"),
                            title=f"{file} ({info['format']}, {traj.duration_s:.2f} s)")
    click.echo(f"wrote {out}")
