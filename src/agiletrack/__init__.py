"""agiletrack: high-speed trajectory tracking for the Crazyflie 2.1.

Layout (a picture of the system): ``params`` -> ``dynamics`` -> ``firmware`` ->
``sim`` -> ``trajectory`` -> ``controllers`` -> ``evaluate`` -> ``cli``.

Importing the package is light: submodules (numba kernels, scipy) load on first
use, and nothing compiles until a kernel is first called.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "CrazyflieParams": "params", "FirmwareGains": "params", "AltitudeGains": "params",
    "CRAZYFLIE": "params",
    "Simulator": "sim", "SimConfig": "sim", "ExitStatus": "sim",
    "Trajectory": "trajectory", "load_trajectory": "trajectory",
    "check_feasibility": "trajectory", "thesis_trajectory": "trajectory",
    "thesis_suite": "trajectory",
    "make_controller": "controllers", "CONTROLLERS": "controllers",
    "run_batch": "evaluate",
}

__all__ = ["__version__", *sorted(_LAZY)]  # noqa: PLE0604


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'agiletrack' has no attribute {name!r}")
    return getattr(importlib.import_module(f"agiletrack.{mod}"), name)
