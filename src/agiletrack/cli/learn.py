"""``agiletrack train``: train a learning tracker (the ``train`` extra)."""

from __future__ import annotations

import sys

import click

from agiletrack.cli.errors import EXIT_ABORTED
from agiletrack.cli.options import (
    LibraryChoice,
    LibraryDefault,
    firmware_option,
    grouped,
    option,
    plant_choice,
    plant_options,
    vehicle_option,
)
from agiletrack.cli.output import LazyProgress, OutputPath, emit_json, print_table

TRAIN_CONFIG = "agiletrack.learning.train:PPOTrainConfig"


def _documented(field: str, show=None) -> LibraryDefault:
    """The training configuration's default for ``field``, for the help text (the
    option itself stays unset, so that the configuration applies its own)."""
    return LibraryDefault(f"{TRAIN_CONFIG}.{field}", show)


@click.group()
def train():
    """Train a learning tracker (needs the 'train' extra: torch, stable-baselines3)."""


@train.command("ppo")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-train",
              show_default=True, help="Folder for checkpoints, curve and policies.")
@option("--steps", type=int, default=None, help="Total vehicle-steps (default {}).",
        help_default=_documented("total_steps", grouped))
@click.option("--resume", is_flag=True,
              help="Continue from the newest intact checkpoint in --out (a damaged newer one "
                   "is passed over with a warning).")
@click.option("--overwrite", is_flag=True,
              help="Train afresh into an --out that holds an earlier run, removing its "
                   "checkpoints, policies and curve first (without it such an --out is "
                   "refused).")
@click.option("--override", default=None, metavar="FIELD[,FIELD]",
              help="With --resume: configuration fields edited in the checkpoint's "
                   "record.json to train on with (any other change is refused).")
@option("--checkpoint-every-s", type=click.FloatRange(min=0.0, min_open=True), default=None,
        help="Also checkpoint this often, in seconds of wall time (default {}); Ctrl-C or "
             "SIGTERM checkpoints and stops.",
        help_default=LibraryDefault("agiletrack.learning.train:CHECKPOINT_EVERY_S"))
@option("--observation", type=LibraryChoice("agiletrack.learning.env:ObservationMode", sort=True),
        default=None, help="Observation variant (default {}).",
        help_default=_documented("observation"))
@option("--reward", type=LibraryChoice("agiletrack.learning.env:RewardMode", sort=True),
        default=None, help="Reward variant (default {}).", help_default=_documented("reward"))
@option("--n-envs", type=int, default=None,
        help="Vehicles in the vector environment (default {}).",
        help_default=_documented("n_envs", grouped))
@option("--eval-every", type=int, default=None,
        help="Validation and checkpoint interval in steps (default {}).",
        help_default=_documented("eval_every_steps", grouped))
@option("--pool-size", type=int, default=None,
        help="Training trajectories in the pool (default {}).",
        help_default=_documented("pool_size", grouped))
@option("--n-validation", type=int, default=None,
        help="Validation trajectories (default {}).",
        help_default=_documented("n_validation", grouped))
@click.option("--no-advantage-norm", is_flag=True,
              help="Skip per-minibatch advantage normalisation (no late degradation; docs/ppo.md).")
@click.option("--wall-fraction", type=click.FloatRange(0.0, 1.0), default=None,
              help="Share of training trajectories moved to stop at a wall (docs/ppo.md).")
@click.option("--wall-penalty", type=click.FloatRange(0.0), default=None,
              help="Reward lost per step at an x/y wall, fading out 1 cm from it (docs/ppo.md).")
@option("--nominal-steps", type=int, default=None,
        help="A curriculum: train this many steps on the nominal plant before the domain "
             "(default {}).",
        help_default=LibraryDefault("agiletrack.learning.train:NOMINAL_STEPS",
                                    lambda d: f"{grouped(d['cf21'])}; 0 for cf21-brushless"))
@option("--seed", type=int, default=None, help="Seed (default {}).",
        help_default=_documented("seed"))
@vehicle_option(unset=True, help_text="The vehicle trained on (cf21 or cf21-brushless); the "
                                       "policy's manifest records it")
@firmware_option(default_ref=f"{TRAIN_CONFIG}.firmware", documented=True,
                 help_text="Firmware preset the vehicles run in training and validation; "
                           "the policy's manifest records it")
@plant_options(extra="Training and validation fly it, each episode its own draw (domain "
                     "randomisation); the policy's manifest records it.",
               default_help="the training configuration's, {}",
               help_default=_documented("plant", lambda m: m.name))
@click.option("--sweep", "sweep_file", type=click.Path(dir_okay=False), default=None,
              help="A sweep file (TOML: a grid or an Optuna search over the configuration's "
                   "fields; docs/cluster.md): every trial a run folder under --out/trials, "
                   "run on Ray (the 'cluster' extra).")
@click.option("--address", default=None, metavar="HOST:PORT",
              help="With --sweep: a running Ray head to join; default: Ray starts on this "
                   "machine.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document at the end.")
def train_ppo(out, steps, resume, overwrite, override, checkpoint_every_s, observation, reward,
              n_envs,
              eval_every, pool_size, n_validation, no_advantage_norm, wall_fraction,
              wall_penalty, nominal_steps, seed, vehicle, firmware, plant_file, domain,
              sweep_file, address, as_json):
    """PPO on the thesis trajectory distribution (thesis §4), with validation curve and
    checkpoints; writes best_policy.npz, policy.npz, curve.csv and curve.png.  With
    --sweep, a search over training runs on Ray."""
    import dataclasses
    import signal
    from pathlib import Path

    if sweep_file is not None:
        ctx = click.get_current_context()
        given = [p for p in ctx.command.params
                 if p.name not in ("out", "sweep_file", "address", "as_json")
                 and ctx.get_parameter_source(p.name).name != "DEFAULT"]
        runs = [p.opts[0] for p in given if p.name in _RUN_FLAGS]
        if runs:
            raise click.BadParameter(f"{', '.join(runs)}: not for a sweep (it writes into a "
                                     "new or empty --out; each trial checkpoints and resumes "
                                     "on its own)", param_hint="--sweep")
        if given:
            fields = ", ".join(f"{p.opts[0]} as {_SWEEP_FIELD.get(p.name, p.name)}"
                               for p in given)
            raise click.BadParameter(f"a sweep takes its configuration from the file; put "
                                     f"{fields} under its [fixed] table", param_hint="--sweep")
        _sweep(sweep_file, out, address, as_json)
        return
    if address is not None:
        raise click.BadParameter("only with --sweep", param_hint="--address")

    from agiletrack.learning.train import (
        PPOTrainConfig,
        RunControl,
        earlier_run,
        require_torch,
        resumable_checkpoint,
    )
    from agiletrack.learning.train import train as run_training
    plant = plant_choice(plant_file, domain, unset=None)
    given = {k: v for k, v in (("observation", observation), ("reward", reward),
                               ("n_envs", n_envs), ("eval_every_steps", eval_every),
                               ("pool_size", pool_size), ("n_validation", n_validation),
                               ("normalize_advantage", False if no_advantage_norm else None),
                               ("wall_fraction", wall_fraction), ("wall_penalty", wall_penalty),
                               ("nominal_steps", nominal_steps), ("seed", seed),
                               ("vehicle", vehicle), ("firmware", firmware),
                               ("plant", plant))
             if v is not None}
    if resume and overwrite:
        raise click.BadParameter("--resume continues the run that --overwrite would remove",
                                 param_hint="--overwrite")
    left = [] if resume or overwrite else earlier_run(out)
    if left:
        raise click.BadParameter(f"{out} holds an earlier training run ({', '.join(left)}); "
                                 "--resume it, --overwrite it, or train into another folder",
                                 param_hint="--out")
    if resume and given:
        raise click.BadParameter("a resumed run keeps its configuration; only --steps may "
                                 "change", param_hint="--resume")
    fields = [f.strip() for f in override.split(",") if f.strip()] if override else []
    if fields and not resume:
        raise click.BadParameter("only a resumed run can override its configuration",
                                 param_hint="--override")
    known = {f.name for f in dataclasses.fields(PPOTrainConfig)}
    if set(fields) - known:
        raise click.BadParameter(f"{', '.join(sorted(set(fields) - known))}: not a training "
                                 f"configuration field ({', '.join(sorted(known))})",
                                 param_hint="--override")
    control = RunControl(helper=None, **({} if checkpoint_every_s is None
                                         else {"checkpoint_every_s": checkpoint_every_s}))
    if resume:
        if steps is not None:
            PPOTrainConfig(total_steps=steps)  # the configuration checks --steps now
        cfg = None
        resumable_checkpoint(out)  # none intact: one line before anything starts
    else:
        cfg = PPOTrainConfig(**given, **({} if steps is None else {"total_steps": steps}))
        cfg.sim_config  # noqa: B018  (its SimConfig checks the plant's latency ticks, now)
    require_torch()
    if cfg is not None:  # stable-baselines3 learns in whole rollouts: say what it rounds to
        rollout = cfg.n_envs * cfg.n_steps
        whole = -(-cfg.total_steps // rollout) * rollout
        if whole != cfg.total_steps:
            click.echo(f"agiletrack: note: {cfg.total_steps:,} steps train as {whole:,}, whole "
                       f"rollouts of {cfg.n_envs} vehicles x {cfg.n_steps} steps", err=True)
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from agiletrack.cli.output import console
    with LazyProgress(TextColumn("ppo"), BarColumn(), TextColumn("{task.completed:,.0f} steps"),
                      TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[val]}"),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=console()) as bars:
        state = {}

        def progress(done, total, record):
            import time
            now = time.perf_counter()
            if "t0" not in state:
                state["t0"], state["s0"] = now, done
                state["task"] = bars.bar.add_task("ppo", total=None, rate="", val="")
            rate = (done - state["s0"]) / max(now - state["t0"], 1e-9)
            last = record["curve"][-1] if record["curve"] else None
            val = "" if last is None else f"val x {last['x_cm']:.2f} y {last['y_cm']:.2f} cm"
            bars.bar.update(state["task"], total=total, completed=done,
                            rate=f"{rate:,.0f} steps/s", val=val)
        signals: list[int] = []

        def on_signal(signum, frame):
            if signals:  # the second: stop now, losing the rollout under way
                raise KeyboardInterrupt
            signals.append(signum)
            click.echo(f"agiletrack: {signal.Signals(signum).name}: checkpointing at the next "
                       "rollout start, then stopping (again to stop at once)", err=True)

        control = dataclasses.replace(
            control, progress=progress, stop=lambda: bool(signals),
            warn=lambda line: click.echo(f"agiletrack: warning: {line}", err=True))
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            record = run_training(cfg, out, resume=resume,
                                  total_steps=steps if resume else None, override=fields,
                                  control=control, overwrite=overwrite)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    from agiletrack.experiments import figures as plots
    outp = Path(out)
    if record.get("interrupted"):
        click.echo(f"agiletrack: interrupted: checkpoint at step {record['steps']:,} in "
                   f"{outp / 'checkpoints'}; continue with: agiletrack train ppo --out {out} "
                   "--resume", err=True)
        if as_json:
            emit_json(record)
        sys.exit(EXIT_ABORTED if signals[0] == signal.SIGINT else 128 + signals[0])
    done = PPOTrainConfig.from_dict(record["config"])  # older records: their defaults
    plots.training_curve_figure(record["curve"], outp / "curve.png", domain=done.plant.name,
                                domain_from_steps=0 if done.plant.nominal else done.nominal_steps,
                                best_steps=record["best"]["steps"] if record["best"] else None)
    if as_json:
        emit_json(record)
        return
    best = record["best"]
    print_table(f"ppo: {record['steps']:,} steps in {record['wall_s']:.0f} s ({done.vehicle}, "
                f"{done.firmware} "
                f"firmware, {done.plant.name} plant)", [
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


# train ppo's flags as a sweep file's [fixed] keys (the rest are the field's own name)
_SWEEP_FIELD = {"steps": "total_steps", "eval_every": "eval_every_steps",
                "no_advantage_norm": "normalize_advantage = false", "plant_file": "plant",
                "domain": "plant"}
_RUN_FLAGS = ("resume", "overwrite", "override", "checkpoint_every_s")  # a run's, not a config's


def _sweep(sweep_file, out, address, as_json) -> None:
    """``train ppo --sweep``: check the file, Ray and torch, then run every trial."""
    from agiletrack.cli.options import cluster_config
    from agiletrack.learning.sweep import check_out, load_sweep, run_sweep, table
    from agiletrack.learning.train import require_torch
    sweep = load_sweep(sweep_file)
    check_out(out)
    require_torch()
    cluster = cluster_config("ray", address, None)
    click.echo(f"agiletrack: sweep: {sweep.search}, {sweep.n_trials} trials on Ray, one CPU "
               "each", err=True)
    doc = run_sweep(sweep, out, cluster)
    if as_json:
        emit_json(doc)
        return
    print_table(f"training sweep ({doc['search']}): best validation per trial", table(doc))
    click.echo(f"best trial {doc['best']}: its policy is {doc['best_policy']} (fly it with "
               f"--policy); wrote sweep.json, summary.md, trials/ in {out}")
