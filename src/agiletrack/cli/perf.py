"""``agiletrack bench``: the performance benchmark."""

from __future__ import annotations

import json

import click

from agiletrack.cli.output import OutputPath, console, emit_json, print_table


@click.command()
@click.option("--quick", is_flag=True, help="Skip the 500-run comparison and memory runs.")
@click.option("--cem-tradeoff", is_flag=True,
              help="Instead: sweep cem's samples and horizon (RMS against solve time).")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-bench",
              show_default=True, help="Folder for the --cem-tradeoff table and figure.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def bench(quick, cem_tradeoff, out, as_json):
    """Performance benchmark: simulator vehicle-steps/s, cem solve time, comparison wall time."""
    con = console()
    if cem_tradeoff:
        _bench_cem_tradeoff(out, as_json, con)
        return
    from agiletrack.bench import run_bench
    doc = run_bench(quick=quick, progress=lambda label: con.print(f"[dim]bench: {label}[/dim]"))
    if as_json:
        emit_json(doc)
        return
    rows = [["figure", "value"]]
    for b, v in doc["sim_steps_per_s"].items():
        rows.append([f"simulator, batch {b} [vehicle-steps/s]", f"{v:,.0f}"])
    rows.append(["10 s flight, batch 1 [ms]", f"{doc['flight_10s_batch1_ms']:.1f}"])
    for name, v in doc["firmware_steps_per_s_64"].items():
        rows.append([f"firmware {name}, batch 64 [vehicle-steps/s] (10 s flight of 64 [ms])",
                     f"{v:,.0f} ({doc['firmware_flight_10s_batch64_ms'][name]:.0f})"])
    po = doc["plant_overhead_4096"]
    rows.append([f"plant model, everything on, batch {po['batch']} [vehicle-steps/s] "
                 "(slowdown against nominal)",
                 f"{po['everything_steps_per_s']:,.0f} ({po['slowdown']:.2f}x)"])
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
    print_table(f"agiletrack bench ({m['cpu_count']} CPUs, python {m['python']}, "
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
        emit_json(rows)
        return
    table = [["samples", "horizon", "x [cm]", "y [cm]", "vx [cm/s]", "vy [cm/s]",
              "solve ms median", "solve ms p99"]]
    table += [[r["samples"], r["horizon_steps"], f"{r['x_cm']:.2f}", f"{r['y_cm']:.2f}",
               f"{r['vx_cm_s']:.1f}", f"{r['vy_cm_s']:.1f}", f"{r['solve_ms_median']:.3f}",
               f"{r['solve_ms_p99']:.3f}"] for r in rows]
    print_table("cem: RMS against solve time", table)
    click.echo(f"wrote {outp / 'cem_tradeoff.json'}, {outp / 'cem_tradeoff.png'}")
