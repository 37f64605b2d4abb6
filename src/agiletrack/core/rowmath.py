"""Row-wise products whose result for a row does not depend on the batch it is in.

``x @ m.T`` on a ``(N, k)`` batch goes to BLAS's gemm, which sums a row's products in an
order that depends on the row's place in its block of rows: the same vehicle gave
results 1e-14 apart in a batch of 7 and alone (the `lqr` gain, the Dryden filter's
start). Shards of a Monte Carlo job (:mod:`agiletrack.experiments.cluster`) must give
every vehicle the bits of the whole batch, so products over a batch of vehicles go
through :func:`rows_times`: each output summed over ``k`` in index order, from 0.
"""

from __future__ import annotations

import numpy as np

from agiletrack.core._jit import leaf


@leaf
def _rows_times(x, mt, out):
    n_in, n_out = mt.shape
    for n in range(x.shape[0]):
        for o in range(n_out):
            out[n, o] = 0.0
        for k in range(n_in):
            xk = x[n, k]
            for o in range(n_out):
                out[n, o] += xk * mt[k, o]


def rows_times(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``x @ m.T`` for ``x (N, k)`` and ``m (j, k)``: ``(N, j)``, each row's outputs the
    same bits for any ``N`` (module doc)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    mt = np.ascontiguousarray(np.asarray(m, dtype=np.float64).T)
    if x.ndim != 2 or mt.shape[0] != x.shape[1]:
        raise ValueError(f"rows_times: shapes {x.shape} and {np.shape(m)} do not match")
    out = np.empty((x.shape[0], mt.shape[1]))
    _rows_times(x, mt, out)
    return out
