"""What the command line says when something goes wrong, and with which exit code.

Bad input is an :class:`~agiletrack.core.errors.AgiletrackError` (the library's
deliberate errors), an :class:`OSError` (a file that cannot be read or written) or
one of click's usage errors: one line ``agiletrack: error: ...``, exit
:data:`EXIT_BAD_INPUT`.  The library's messages name the field they are about
(``"SimConfig.physics_hz: must ..."``); :data:`FIELD_FLAGS` maps the fields that a
flag sets to that flag, so that the user reads the flag (:func:`user_message`).

Anything else escaping a command is a bug: Python's traceback, then
:data:`BUG_REPORT` on one line, exit :data:`EXIT_BUG`.
"""

from __future__ import annotations

EXIT_BAD_INPUT = 2
EXIT_BUG = 3  # 1 is taken: an infeasible trajectory (trajectory check), a flight ended early (fly)
EXIT_ABORTED = 130  # Ctrl-C, as a shell reports SIGINT
BUG_REPORT = ("agiletrack: internal error: this is a bug in agiletrack; please report it "
              "with the traceback above")

# The field (or, where the library names it in words, the name) that a library
# message begins with -> the flag that sets it: the fields that a flag's value reaches
# unchecked (a flag whose choices or range click checks never gets this far).
FIELD_FLAGS = {
    # track
    "SimConfig.physics_hz": "--physics-hz",
    "SimConfig.control_hz": "--control-hz",
    # compare and swarm: the plant is the nominal vehicle scaled by these factors
    "CrazyflieParams.mass_kg": "--mass-scale",
    "CrazyflieParams.effective_area_m2": "--drag-scale",
    "CrazyflieParams.max_thrust_n": "--mass-scale",  # too heavy to hover
    # compare
    "run_comparison.n": "--n",
    "run_comparison.controllers": "--controllers",
    "run_comparison.figure_run": "--run",
    # swarm (experiments.swarm names its inputs in words)
    "number of vehicles": "--n",
    "meeting point": "--meeting-point",
    "min_gap_s": "--min-gap",
    # avoid
    "AvoidConfig.density_per_m2": "--density",
    "run_trials.trials": "--trials",
    # firmware step (core.response.step_response names its arguments)
    "amplitude": "--amplitude",
    "duration_s": "--duration",
    # train ppo
    "PPOTrainConfig.total_steps": "--steps",
    "PPOTrainConfig.n_envs": "--n-envs",
    "PPOTrainConfig.eval_every_steps": "--eval-every",
    "PPOTrainConfig.pool_size": "--pool-size",
    "PPOTrainConfig.n_validation": "--n-validation",
    "PPOTrainConfig.wall_fraction": "--wall-fraction",
    "PPOTrainConfig.wall_penalty": "--wall-penalty",
    "PPOTrainConfig.nominal_steps": "--nominal-steps",
    "PPOTrainConfig.seed": "--seed",
    "RunControl.checkpoint_every_s": "--checkpoint-every-s",
    # trajectory convert / scale (the reference layer names its arguments in words)
    "time-scale factor": "--time-scale",
    "dt": "--dt",
    "margin": "--margin",
    # --backend ray (experiments.cluster)
    "ClusterConfig.address": "--address",
    "ClusterConfig.shard_runs": "--shard-runs",
    "resume": "--resume",
    # train ppo: a preset the vehicle has no build of
    "firmware": "--firmware",
}


def one_line(text: str) -> str:
    return text.replace("\n", " ")


def user_message(exc: BaseException) -> str:
    """The error line's text for a deliberate error: the library's message, with the
    flag in front where the message names a field that a flag sets
    (``--physics-hz (SimConfig.physics_hz): must be ...``; the field left out where
    it is the flag in words: ``--meeting-point: ...``)."""
    text = one_line(str(exc))
    field, sep, problem = text.partition(": ")
    flag = FIELD_FLAGS.get(field) if sep else None
    if flag is None:
        return text
    if field.replace(" ", "-") == flag.removeprefix("--"):
        return f"{flag}: {problem}"
    return f"{flag} ({field}): {problem}"
