"""Saying that the kernels are compiling, and for how long.

The first run after an install or an upgrade compiles numba kernels before it flies
(up to about a minute on 2 cores); later runs load them from the cache
(:mod:`agiletrack.core._jit`).  :mod:`agiletrack.core._jit` registers a listener on
numba's ``numba:compile`` event, which fires only for a real compilation (a cache
miss), never for a load.  The command line calls :func:`announce` so that the first
compilation of a run is said on stderr, and :func:`compiled` gives the count and the
wall time at the end.  This module imports nothing heavy: ``agiletrack --help`` stays
light.
"""

from __future__ import annotations

import time
from collections.abc import Callable

_SAY: list = [None]  # the callback of announce(), or None: the library says nothing
_STATE = {"kernels": 0, "seconds": 0.0, "said": False, "depth": 0, "t0": 0.0}


def announce(say: Callable[[str], None] | None) -> None:
    """From now on, ``say(text)`` once, at the first compilation (``None``: silent)."""
    _SAY[0] = say


def reset() -> None:
    """Forget the compilations counted so far (and that the first was said)."""
    _STATE.update(kernels=0, seconds=0.0, said=False)


def compiled() -> tuple[int, float]:
    """``(kernels, seconds)``: the top-level compilations so far and their wall time [s]
    (a kernel's callees compile inside its own compilation and count with it)."""
    return int(_STATE["kernels"]), float(_STATE["seconds"])


def compile_started(cache_dir: str) -> None:
    """numba began compiling (a cache miss); nested starts count once."""
    if _STATE["depth"] == 0:
        _STATE["t0"] = time.perf_counter()
        say = _SAY[0]
        if say is not None and not _STATE["said"]:
            _STATE["said"] = True
            say("compiling agiletrack's numba kernels (the first run after an install or an "
                f"upgrade: up to about a minute on 2 cores; cached in {cache_dir} for later "
                "runs)")
    _STATE["depth"] += 1


def compile_ended() -> None:
    _STATE["depth"] -= 1
    if _STATE["depth"] == 0:
        _STATE["kernels"] += 1
        _STATE["seconds"] += time.perf_counter() - _STATE["t0"]
