"""``agiletrack trajectory``: make, check and plot trajectory files."""

from __future__ import annotations

import os

import click

from agiletrack.cli.options import LibraryChoice, check_seed
from agiletrack.cli.output import emit_json


@click.group()
def trajectory():
    """Make, check and plot trajectory files (agiletrack.bspline/1 JSON, or CSV t,x,y,z)."""


def _wrote(out, traj, rep) -> str:
    return (f"wrote {out}: {traj.duration_s:.2f} s, peak horizontal speed "
            f"{rep.peak_horizontal_speed_m_s:.2f} m/s, peak acceleration "
            f"{rep.peak_horizontal_accel_m_s2:.2f} m/s^2 "
            f"({100 * rep.peak_accel_ratio:.0f} % of a_max(v))")


@trajectory.command("random")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the thesis distribution.")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the trajectory here (JSON); default: trajectory-SEED.json")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def trajectory_random(seed, out, as_json):
    """A random trajectory from the thesis distribution (docs/spec.md §3)."""
    from agiletrack.reference.trajectory import check_feasibility, thesis_trajectory
    check_seed(seed)
    traj = thesis_trajectory(seed)
    out = out or f"trajectory-{seed}.json"
    traj.save(out)
    rep = check_feasibility(traj)
    doc = {"file": out, "seed": seed, "duration_s": traj.duration_s, **rep.to_dict()}
    if as_json:
        emit_json(doc)
    else:
        click.echo(_wrote(out, traj, rep))


@trajectory.command("shape")
@click.argument("name", type=LibraryChoice("agiletrack.reference.trajectory:SHAPES"))
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the trajectory here (JSON); default: NAME.json")
def trajectory_shape(name, out):
    """A shape outside the thesis distribution (generalisation tests)."""
    from agiletrack.reference.trajectory import check_feasibility, shape_trajectory
    traj = shape_trajectory(name)
    out = out or f"{name}.json"
    traj.save(out)
    rep = check_feasibility(traj)
    click.echo(_wrote(out, traj, rep))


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
        emit_json(doc)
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
