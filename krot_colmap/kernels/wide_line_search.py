"""The exact line search of :mod:`line_search` over many residuals, on all threads.

The joint and global steps search along a direction that moves thousands of
observations at once.  Here every full evaluation of ``f(alpha) = max_i
piece_i(alpha)`` is split into contiguous chunks, one per thread, whose partial
maxima are combined in chunk order with the serial scan's tie rule, so the
result is the serial one bit for bit.  Once the minimum is bracketed in
``[lo, hi]``, only the observations that can be the max somewhere on the
bracket are kept (:func:`_keep_mask`), and the bracket is refined over those
alone by the serial :func:`refine`.  The bound behind that choice is loose: on
Tower's joint steps it keeps a median 7,168 of 8,424 moved observations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import jit, pjit
from .line_search import depth_limit, max_piece_in, refine
from .residuals import norm_value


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
def _lower_on(u0, u1, z, w, norm, i, lo, hi):
    """A lower bound of observation ``i``'s value on ``[lo, hi]``: the distance
    from the origin to its segment ``u0 + alpha u1`` (in the 2-norm, which is
    at most the 1-norm and sqrt(2) times the max-norm) over its largest depth."""
    a0 = u0[i, 0] + lo * u1[i, 0]
    a1 = u0[i, 1] + lo * u1[i, 1]
    uu = u1[i, 0] * u1[i, 0] + u1[i, 1] * u1[i, 1]
    s = 0.0
    if uu > 0.0:
        s = min(max(-(a0 * u1[i, 0] + a1 * u1[i, 1]) / uu, 0.0), hi - lo)
    d0 = a0 + s * u1[i, 0]
    d1 = a1 + s * u1[i, 1]
    dist = math.sqrt(d0 * d0 + d1 * d1)
    if norm == 0:
        dist *= 0.7071067811865475
    return dist / max(z[i] + lo * w[i], z[i] + hi * w[i])


@pjit
def _keep_mask(u0, u1, z, w, n, norm, lo, hi, bound, keep):
    """Mark the observations that can be the max somewhere on ``[lo, hi]``.

    ``bound`` is a lower bound of ``min f`` on the bracket.  An observation's
    value there is at most (the norm is convex) its larger end value over its
    smallest depth; below ``bound`` it is never the max on the bracket.

    Parameters
    ----------
    u0, u1, z, w, n, norm : as in :func:`_max_piece_chunked`.
    lo, hi : floats, the bracket (every depth positive on it).
    bound : float.  keep : (>= n,) bool, written.
    """
    for i in prange(n):
        zl = z[i] + lo * w[i]
        zh = z[i] + hi * w[i]
        nl = norm_value(u0[i, 0] + lo * u1[i, 0], u0[i, 1] + lo * u1[i, 1], norm)
        nh = norm_value(u0[i, 0] + hi * u1[i, 0], u0[i, 1] + hi * u1[i, 1], norm)
        keep[i] = max(nl, nh) * (1.0 + 1e-12) / min(zl, zh) >= bound


@jit
def _compact(u0, u1, z, w, n, keep, ia, ib):
    """The kept rows of ``u0, u1, z, w`` as new arrays, and where ``ia, ib`` went."""
    keep[ia] = True
    keep[ib] = True
    m = 0
    for i in range(n):
        m += keep[i]
    v0 = np.empty((m, 2))
    v1 = np.empty((m, 2))
    zz = np.empty(m)
    ww = np.empty(m)
    ja = -1
    jb = -1
    r = 0
    for i in range(n):
        if not keep[i]:
            continue
        if i == ia:
            ja = r
        if i == ib:
            jb = r
        v0[r, 0] = u0[i, 0]
        v0[r, 1] = u0[i, 1]
        v1[r, 0] = u1[i, 0]
        v1[r, 1] = u1[i, 1]
        zz[r] = z[i]
        ww[r] = w[i]
        r += 1
    return v0, v1, zz, ww, m, ja, jb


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
    if ia < 0 or ib < 0:
        return best_a, best_f, evals
    # min f on the bracket is at least the maximal pieces' own minima there
    bound = max(_lower_on(u0, u1, z, w, norm, ia, lo, hi), _lower_on(u0, u1, z, w, norm, ib, lo, hi))
    keep = np.empty(n, dtype=np.bool_)
    _keep_mask(u0, u1, z, w, n, norm, lo, hi, bound * (1.0 - 1e-12), keep)
    v0, v1, zz, ww, m, ja, jb = _compact(u0, u1, z, w, n, keep, ia, ib)
    best_a, best_f, more = refine(v0, v1, zz, ww, m, norm, lo, hi, ja, qa, jb, qb, best_a, best_f,
                                  rel_tol, max_iter)  # fmt: skip
    return best_a, best_f, evals + more
