"""``agiletrack robustness``: every tracker against the standard perturbation set and
the realistic domain (docs/robustness.md)."""

from __future__ import annotations

import click

from agiletrack.cli.options import (
    TRACKERS,
    LibraryDefault,
    check_seed,
    check_vehicle_firmware,
    cluster_config,
    cluster_options,
    firmware_option,
    option,
    positive_int,
    vehicle_option,
)
from agiletrack.cli.output import LazyProgress, OutputPath, emit_json, print_table

ROBUSTNESS = "agiletrack.experiments.robustness"


class PerturbationNames(click.ParamType):
    """Comma-separated names of the standard set, checked while parsing."""

    name = "text"

    def convert(self, value, param, ctx):
        if isinstance(value, list):
            return value
        from agiletrack.experiments.robustness import PERTURBATION_NAMES
        names = [c.strip() for c in value.split(",") if c.strip()]
        if not names:
            self.fail("no perturbation named", param, ctx)
        for name in names:
            if name not in PERTURBATION_NAMES:
                self.fail(f"unknown perturbation {name!r}; choose from: "
                          f"{', '.join(PERTURBATION_NAMES)}", param, ctx)
        if len(set(names)) != len(names):
            self.fail("a perturbation is named twice", param, ctx)
        return names


@click.command()
@option("--controllers", type=TRACKERS, default=None,
        help="Comma-separated tracker names (default: {}).",
        help_default=LibraryDefault(f"{ROBUSTNESS}:DEFAULT_TRACKERS", ",".join))
@option("--n", "n", type=int, default=LibraryDefault(f"{ROBUSTNESS}:DEFAULT_N"),
        show_default=True, callback=positive_int, help="Runs of the thesis suite per cell.")
@option("--seed", type=int, default=LibraryDefault(f"{ROBUSTNESS}:run_robustness.seed"),
        show_default=True, help="First seed of the suite; the plants are drawn from it.")
@vehicle_option
@firmware_option()
@option("--perturbations", type=PerturbationNames(), default=None,
        help="Comma-separated names of the standard set (default: all: {}).",
        help_default=LibraryDefault(f"{ROBUSTNESS}:PERTURBATION_NAMES", ",".join))
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-robustness",
              show_default=True, help="Report folder.")
@click.option("--no-figure", is_flag=True, help="Skip robustness.png.")
@cluster_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def robustness(controllers, n, seed, vehicle, firmware, perturbations, out, no_figure,
               backend, address, shard_runs, resume, as_json):
    """Trackers against the standard plant perturbations, each at several magnitudes,
    and the realistic domain: RMS, crashed and out-of-bounds runs, the first magnitude
    that leaves the box."""
    from pathlib import Path

    from agiletrack.cli.output import console, resume_note, run_columns, runs_bar
    from agiletrack.core._io import report_folder
    from agiletrack.experiments.cluster import SHARD_FOLDER
    from agiletrack.experiments.robustness import (
        DEFAULT_TRACKERS,
        REALISTIC_ROW,
        REPORT_FILES,
        run_robustness,
        tables,
        write_report,
    )
    check_seed(seed)
    check_vehicle_firmware(vehicle, firmware)
    names = list(DEFAULT_TRACKERS) if controllers is None else controllers
    if not names:
        raise click.BadParameter("no tracker named", param_hint="--controllers")
    cluster = cluster_config(backend, address, shard_runs)
    with report_folder(out, REPORT_FILES, keep=(SHARD_FOLDER,)) as tmp, \
            LazyProgress(*run_columns(), console=console(), transient=True) as bars:
        progress = runs_bar(bars, f"robustness: {len(names)} tracker{'s' * (len(names) != 1)}")
        result = run_robustness(names, n_runs=n, seed=seed, firmware=firmware,
                                progress=progress, perturbations=perturbations,
                                vehicle=vehicle, cluster=cluster,
                                store=Path(out) / SHARD_FOLDER, resume=resume)
        write_report(result, tmp, figure=not no_figure)
    if resume:
        click.echo(resume_note(result.cluster), err=True)
    if as_json:
        emit_json(result.as_dict())
        return
    tab = tables(result)
    title = (f"3-D RMS [cm] over {n} runs ({result.vehicle}, {result.firmware} firmware), "
             "[crashed/out of bounds]")
    print_table(f"realistic domain: {title}", tab[REALISTIC_ROW])
    print_table("first magnitude at which any run crashes or leaves the box",
                tab["first_leaving"])
    for p in result.perturbations:
        print_table(f"{p.name}: {p.description}", tab[p.name])
    click.echo(f"report written to {out}/ (summary.md, robustness.json, shards/"
               + ("" if no_figure else ", robustness.png") + ")")
