"""agiletrack: high-speed trajectory tracking for the Crazyflie 2.1.

Layout (a picture of the system; imports only go down, checked by import-linter):

- ``core``: parameters, units, state layout, dynamics, firmware, simulator;
- ``reference``: B-spline trajectories, their files, feasibility, suites;
- ``control``: the tracker interface, registry and every tracker;
- ``experiments``: closed-loop runner, metrics, report, figures, swarm, avoid;
- ``learning`` (environments, training) and ``hardware`` (wire protocol, sitl, fly);
- ``bench`` (the benchmark), then ``cli`` (the command line).

Importing the package is light: submodules (numba kernels, scipy) load on first
use, and nothing compiles until a kernel is first called.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "CrazyflieParams": "core.params", "FirmwarePreset": "core.presets",
    "AltitudeGains": "core.params",
    "CRAZYFLIE": "core.params",
    "Simulator": "core.sim", "SimConfig": "core.sim", "ExitStatus": "core.sim",
    "Trajectory": "reference.trajectory", "load_trajectory": "reference.trajectory",
    "check_feasibility": "reference.trajectory", "thesis_trajectory": "reference.trajectory",
    "thesis_suite": "reference.trajectory",
    "make_controller": "control", "CONTROLLERS": "control",
    "run_batch": "experiments.runner",
}

__all__ = ["__version__", *sorted(_LAZY)]  # noqa: PLE0604


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'agiletrack' has no attribute {name!r}")
    return getattr(importlib.import_module(f"agiletrack.{mod}"), name)
