"""``agiletrack bench``: the performance benchmark (SPEC §7).

Simulator throughput is counted in vehicle-steps (physics ticks x vehicles) per
second, physics + firmware stack, stepped one control period (5 ticks at the
default 500 Hz / 100 Hz) per compiled call, as a closed loop drives it.  Each
figure is the median of ``repeats`` timed blocks after a warm-up call.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

from .params import CRAZYFLIE
from .sim import SimConfig, Simulator

# control periods per timed block, per batch size (about 0.1-0.3 s each)
BLOCK_STEPS = {1: 1000, 64: 400, 4096: 40}


def _setpoints(n: int) -> np.ndarray:
    """A varied, flyable setpoint per vehicle: small tilts around hover."""
    rng = np.random.Generator(np.random.PCG64(0))
    sp = np.zeros((n, 4))
    sp[:, 0:2] = rng.uniform(-5.0, 5.0, (n, 2))
    sp[:, 3] = CRAZYFLIE.hover_pwm
    return sp


def sim_steps_per_s(batch: int, repeats: int = 5, config: SimConfig | None = None) -> dict:
    config = config if config is not None else SimConfig()
    sim = Simulator(batch, config)
    sp = _setpoints(batch)
    steps = BLOCK_STEPS.get(batch, max(10, 400_000 // (batch * config.ticks_per_control)))
    sim.step(sp)  # warm-up: compile or load the cached kernel
    rates = []
    for _ in range(repeats):
        sim.reset()
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.step(sp)
        rates.append(steps * config.ticks_per_control * batch / (time.perf_counter() - t0))
    return {"median": statistics.median(rates), "min": min(rates), "max": max(rates)}


def compare_seconds(n: int = 500, controllers=None) -> dict:
    """Wall seconds of the comparison on ``n`` runs for the given controllers."""
    from .controllers import CONTROLLERS
    from .report import run_comparison
    names = list(controllers) if controllers else sorted(CONTROLLERS)
    t0 = time.perf_counter()
    run_comparison(names, n=n)
    return {"seconds": time.perf_counter() - t0, "controllers": names, "n": n}


def machine() -> dict:
    import numba
    return {"cpu_count": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "numba": numba.__version__,
            "numba_threads": numba.get_num_threads(), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(),
            "system": platform.system()}


def run_bench(*, quick: bool = False, progress=None) -> dict:
    """All benchmark figures as one JSON-able document.

    ``quick`` skips the 500-run comparison.  ``progress(label)`` is called
    before each part.
    """
    out = {"sim_steps_per_s": {}, "sim_steps_per_s_spread": {}}
    for batch in (1, 64, 4096):
        if progress:
            progress(f"simulator, batch {batch}")
        r = sim_steps_per_s(batch)
        out["sim_steps_per_s"][str(batch)] = r["median"]
        out["sim_steps_per_s_spread"][str(batch)] = r
    cfg = SimConfig()
    out["flight_10s_batch1_ms"] = 1e3 * 10.0 * cfg.physics_hz / out["sim_steps_per_s"]["1"]
    out["cem_solve_ms"] = None  # the cem controller is not implemented yet
    out["env_steps_per_s"] = None  # the RL environment is not implemented yet
    if quick:
        out["compare_500_s"] = None
    else:
        if progress:
            progress("compare --n 500")
        c = compare_seconds(500)
        out["compare_500_s"] = c["seconds"]
        out["compare_500_controllers"] = c["controllers"]
    out["physics_hz"] = cfg.physics_hz
    out["control_hz"] = cfg.control_hz
    out["machine"] = machine()
    return out
