"""Where compiled kernels are cached.

numba's on-disk cache checks the source file of each cached function, not of
the functions it calls in other modules: after an edit to ``core/dynamics.py`` alone,
a cached ``sim`` kernel would keep running the old dynamics next to freshly
compiled ones.  So the cache lives in a folder keyed by a hash of every kernel
module's source: any change to any of them starts a fresh cache.  The folder is
``$NUMBA_CACHE_DIR`` if set, else the user cache directory
(``$XDG_CACHE_HOME`` or ``~/.cache``), under ``agiletrack/numba-<hash>``.

Import this module before any ``@njit(cache=True)`` decorator runs.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import numba
import numba.core.event
from numba import njit

from agiletrack.core import compiling

PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def kernel_modules() -> list[Path]:
    """Every module of the package that compiles a kernel (mentions ``njit`` or
    ``@leaf``), in a fixed order: the sources the cache key covers."""
    return [f for f in sorted(PACKAGE_ROOT.rglob("*.py"))
            if "njit" in (text := f.read_text()) or "@leaf" in text]


def _cache_dir() -> str:
    h = hashlib.sha256()
    for f in kernel_modules():
        h.update(f.relative_to(PACKAGE_ROOT).as_posix().encode())
        h.update(f.read_bytes())
    h.update(numba.__version__.encode())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "agiletrack")
    return os.path.join(base, f"numba-{h.hexdigest()[:16]}")


numba.config.CACHE_DIR = _cache_dir()


class _CompileWatch(numba.core.event.Listener):
    """numba's real compilations (cache misses) to :mod:`agiletrack.core.compiling`."""

    def on_start(self, event) -> None:
        compiling.compile_started(numba.config.CACHE_DIR)

    def on_end(self, event) -> None:
        compiling.compile_ended()


numba.core.event.register("numba:compile", _CompileWatch())


def _leaf_options() -> dict:
    # a private numba option (njit validates options only when it compiles, so ask
    # the target's option table): plain njit where a numba lacks it
    from numba.core.cpu import CPUTargetOptions
    if not hasattr(CPUTargetOptions, "_nrt"):
        return {"cache": True}
    return {"cache": True, "_nrt": False}


_LEAF_OPTIONS = _leaf_options()


def leaf(fn):
    """``@njit(cache=True)`` for a kernel that allocates nothing and keeps no array.

    Compiled without numba's reference counting (``_nrt=False``).  numba counts
    references to every array an inner function receives or slices, with atomic
    instructions that cannot be pruned across its loops: they took about 60 % of
    a physics tick (``perf``: NRT_incref/NRT_decref above the RK4 and sin/cos).
    These kernels only read and write arrays their caller owns for the whole
    call, so there is nothing to count; results are bit-identical (the cached
    bits tests and the shipped policy's reproduction check it).  A kernel that
    allocates fails to compile under this decorator, loudly.
    """
    return njit(**_LEAF_OPTIONS)(fn)


TASKS_PER_THREAD = 8  # a threaded kernel's tasks per thread: balance against its per-task cost


def chunk_size(n: int) -> int:
    """Rows per task of a threaded row kernel over ``n`` rows.

    A threaded kernel (``parallel=True``) counts references to every array it hands
    a called function, with atomic instructions, once per call: called once per row,
    that cost more than the work of a row of the plant's kernels (sensing, radio,
    wind).  So each task runs a whole block of rows through the uncounted serial
    kernel, the row results the same bits whatever the block."""
    return max(1, -(-n // (TASKS_PER_THREAD * numba.get_num_threads())))


def row_kernel(threaded, rows, parallel: bool, n: int):
    """The call of a row-kernel pair over ``n`` rows: ``threaded(chunk, *args)``
    (blocks of :func:`chunk_size` rows a task) or ``rows(0, n, *args)``."""
    if parallel:
        return functools.partial(threaded, chunk_size(n))
    return functools.partial(rows, 0, n)


def row(fn):
    """:func:`leaf` for one row of a row kernel, inlined into its caller: a call
    that hands twenty arrays over costs more than the row's work (each array is
    passed as its whole descriptor)."""
    return njit(**_LEAF_OPTIONS, inline="always")(fn)


def real_time_threads() -> None:
    """One kernel thread for this process: a real-time process (``sitl``, ``fly``) steps
    a few vehicles every 10 ms beside other processes.  A threaded kernel's workers wait
    for each other at every call; on a machine whose cores are taken (the sitl and fly
    on 2 cores) a worker descheduled mid-call stalls the others: the sitl serving 10
    vehicles took both cores, and fly's plan of the pass took 64 s instead of 5 s (the
    figures: docs/hardware.md).  The kernels' results do not depend on the thread count."""
    numba.set_num_threads(1)
