"""The exact line search of :mod:`line_search` over many residuals, on all threads.

The joint and global steps search along a direction that moves thousands of
observations at once.  Here every full evaluation of ``f(alpha) = max_i
piece_i(alpha)`` is split into contiguous chunks, one per thread, whose partial
maxima are combined in chunk order with the serial scan's tie rule, so the
result is the serial one bit for bit.  The bracketing and the refinement make
the same trials as the serial search.  (An earlier version refined over only
the observations that could be the max on the bracket, serially: on Tower's
joint steps the bound kept 77 % of them, and the mask, the copy and the serial
refinement cost more than they saved, at any thread count.)
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ._jit import jit, pjit
from .line_search import depth_limit, max_piece_in, pair_minimum


@pjit
def _max_piece_chunked(u0, u1, z, w, n, norm, alpha, n_chunks, cf, cs, ci, cq):
    """:func:`line_search._max_piece` over ``n_chunks`` chunks in parallel.

    Parameters
    ----------
    u0, u1 : (>= n, 2), z, w : (>= n,) float64, as in :func:`line_search.max_along`.
    n, norm : ints.  alpha : float.  n_chunks : int >= 1.
    cf, cs : (>= n_chunks,) float64, ci, cq : (>= n_chunks,) int64 scratch.

    Returns
    -------
    (f, slope, i, q) : the max, its slope and piece; ``(inf, inf, -1, 0)`` when
    a depth is not positive.
    """
    size = (n + n_chunks - 1) // n_chunks
    for c in prange(n_chunks):
        cf[c], cs[c], ci[c], cq[c] = max_piece_in(u0, u1, z, w, c * size, min(n, (c + 1) * size), norm, alpha)
    # in chunk order, with the scan's tie rule: the serial result
    best_f = -np.inf
    best_s = 0.0
    best_i = -1
    best_q = 0
    for c in range(n_chunks):
        if ci[c] < 0 and cf[c] == np.inf:
            return np.inf, np.inf, -1, 0
        if cf[c] > best_f or (cf[c] == best_f and cs[c] > best_s):
            best_f = cf[c]
            best_s = cs[c]
            best_i = ci[c]
            best_q = cq[c]
    return best_f, best_s, best_i, best_q


@jit
def line_search_wide(u0, u1, z, w, n, norm, rel_tol, max_iter, n_chunks):
    """:func:`line_search.line_search` (no step hint) with parallel evaluations.

    Parameters
    ----------
    u0, u1, z, w, n, norm, rel_tol, max_iter : as in :func:`line_search.line_search`.
    n_chunks : int >= 1, chunks per full evaluation (the thread count).

    Returns
    -------
    (alpha, f_alpha, evaluations) : the full evaluations are counted.
    """
    cf = np.empty(n_chunks)
    cs = np.empty(n_chunks)
    ci = np.empty(n_chunks, dtype=np.int64)
    cq = np.empty(n_chunks, dtype=np.int64)
    f0, s0, ia, qa = _max_piece_chunked(u0, u1, z, w, n, norm, 0.0, n_chunks, cf, cs, ci, cq)
    evals = 1
    if not (s0 < 0.0) or f0 <= 0.0:
        return 0.0, f0, evals
    alpha_max = depth_limit(z, w, n)
    hi = f0 / (-s0)
    if hi >= alpha_max:
        hi = 0.5 * alpha_max
    lo, flo = 0.0, f0
    fhi, shi, ib, qb = _max_piece_chunked(u0, u1, z, w, n, norm, hi, n_chunks, cf, cs, ci, cq)
    evals += 1
    for _ in range(200):
        if shi >= 0.0:
            break
        lo, flo, ia, qa = hi, fhi, ib, qb
        hi = 2.0 * hi if alpha_max == np.inf else lo + 0.5 * (alpha_max - lo)
        if hi == lo:
            break
        fhi, shi, ib, qb = _max_piece_chunked(u0, u1, z, w, n, norm, hi, n_chunks, cf, cs, ci, cq)
        evals += 1
    if shi < 0.0:
        return (hi, fhi, evals) if fhi < flo else (lo, flo, evals)
    best_a, best_f = (hi, fhi) if fhi < flo else (lo, flo)
    best_a, best_f, more = _refine_chunked(u0, u1, z, w, n, norm, lo, hi, ia, qa, ib, qb, best_a,
                                           best_f, rel_tol, max_iter, n_chunks, cf, cs, ci, cq)  # fmt: skip
    return best_a, best_f, evals + more


@jit
def _refine_chunked(u0, u1, z, w, n, norm, lo, hi, ia, qa, ib, qb, best_a, best_f,
                    rel_tol, max_iter, n_chunks, cf, cs, ci, cq):  # fmt: skip
    """:func:`line_search.refine` with the full evaluations of :func:`_max_piece_chunked`:
    the same candidates in the same order, so the same result bit for bit."""
    evals = 0
    for _ in range(max_iter):
        if hi - lo <= rel_tol * hi or ia < 0 or ib < 0:
            break
        ac, mv = pair_minimum(u0, u1, z, w, norm, ia, qa, ib, qb, lo, hi, rel_tol)
        fc, sc, ic, qc = _max_piece_chunked(u0, u1, z, w, n, norm, ac, n_chunks, cf, cs, ci, cq)
        evals += 1
        if fc < best_f:
            best_a, best_f = ac, fc
        if fc <= mv * (1.0 + 1e-13):
            break  # f reaches its lower bound: the minimum
        if sc < 0.0:
            lo, ia, qa = ac, ic, qc
        else:
            hi, ib, qb = ac, ic, qc
    return best_a, best_f, evals
