"""The lower envelope of parabolas (Felzenszwalb and Huttenlocher), compiled: the 1-D step of
the exact distance transforms of the relative DP (`relative.transition`) and of the pose
margins (`margin`)."""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["envelope_1d"]


@numba.njit(cache=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def envelope_1d(f, queries, out, arg, v, z):
    """Lower envelope of ``f[q] + (x - q)^2`` (finite f) at sorted `queries`."""
    n = f.shape[0]
    k = -1
    for q in range(n):
        if not np.isfinite(f[q]):
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -np.inf
            z[1] = np.inf
            continue
        while True:
            p = v[k]
            s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
            if s <= z[k] and k > 0:
                k -= 1
                continue
            if s <= z[k]:  # k == 0: the new parabola dominates the first one
                v[0] = q
                z[0] = -np.inf
                z[1] = np.inf
                break
            k += 1
            v[k] = q
            z[k] = s
            z[k + 1] = np.inf
            break
    m = queries.shape[0]
    if k < 0:
        for j in range(m):
            out[j] = np.inf
            arg[j] = -1
        return
    j0 = 0
    for j in range(m):
        x = queries[j]
        while z[j0 + 1] < x:
            j0 += 1
        p = v[j0]
        out[j] = (x - p) * (x - p) + f[p]
        arg[j] = p
