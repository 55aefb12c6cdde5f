"""Wolfe's min-norm-point algorithm with an updated Cholesky factor of its corral.

Wolfe (1976) keeps the current support ("corral") ``S`` and the affine
min-norm point of its vectors.  That point solves ``M y = e`` with
``M = e e^T + P_S^T P_S``, ``lam = y / sum(y)``.  Solving it from scratch at
every minor cycle costs ``O(s^3)``.  Here the upper-triangular ``R`` with
``R^T R = M`` is updated instead: adding a vector is one triangular solve
(``O(s^2)``), dropping one is a column removal and Givens rotations
(``O(s^2)``).  The joint problem's corrals hold hundreds of vectors, where
this is the difference between milliseconds and tens of milliseconds per call.

Everything works on the Gram matrix of the vectors, so they may live in any
dimension and be stored sparsely.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit

_DEPENDENT = 1e-12  # relative pivot below which a new vector is affinely dependent
_ZERO = 1e-15  # weights at or below this leave the corral


@jit
def _chol_add(R, s, gram, corral, j):
    """Append vector ``j`` as column ``s`` of ``R``; False if affinely dependent."""
    diag = 1.0 + gram[j, j]
    rr = 0.0
    for a in range(s):
        v = 1.0 + gram[corral[a], j]
        for b in range(a):
            v -= R[b, a] * R[b, s]
        v /= R[a, a]
        R[a, s] = v
        rr += v * v
    rho2 = diag - rr
    if not rho2 > _DEPENDENT * diag:
        return False
    R[s, s] = math.sqrt(rho2)
    return True


@jit
def _chol_delete(R, s, pos):
    """Remove column ``pos`` of the ``s x s`` factor; ``R[:s-1, :s-1]`` is the new one."""
    for c in range(pos, s - 1):
        for r in range(c + 2):
            R[r, c] = R[r, c + 1]
    for c in range(pos, s - 1):
        a = R[c, c]
        b = R[c + 1, c]
        h = math.hypot(a, b)
        if h == 0.0:
            continue
        cs = a / h
        sn = b / h
        for cc in range(c, s - 1):
            x = R[c, cc]
            y = R[c + 1, cc]
            R[c, cc] = cs * x + sn * y
            R[c + 1, cc] = -sn * x + cs * y


@jit
def _affine(R, s, mu, tmp):
    """Affine min-norm weights of the corral into ``mu[:s]`` (``R^T R y = e``)."""
    for a in range(s):
        v = 1.0
        for b in range(a):
            v -= R[b, a] * tmp[b]
        tmp[a] = v / R[a, a]
    total = 0.0
    for a in range(s - 1, -1, -1):
        v = tmp[a]
        for b in range(a + 1, s):
            v -= R[a, b] * mu[b]
        mu[a] = v / R[a, a]
        total += mu[a]
    for a in range(s):
        mu[a] /= total


@jit
def _quad(gram, corral, lam, s):
    """``||sum_a lam_a p_corral[a]||^2`` from the Gram matrix."""
    xx = 0.0
    for a in range(s):
        row = 0.0
        for b in range(s):
            row += lam[b] * gram[corral[a], corral[b]]
        xx += lam[a] * row
    return xx


@jit
def _drop(R, corral, lam, s, pos):
    """Remove corral entry ``pos`` (factor, indices and weights); returns the new size."""
    _chol_delete(R, s, pos)
    for a in range(pos, s - 1):
        corral[a] = corral[a + 1]
        lam[a] = lam[a + 1]
    return s - 1


@jit
def _minor_cycle(R, gram, corral, s, lam, mu, tmp):
    """Move to the corral's affine min-norm point, dropping vectors whose weight would
    turn negative on the way.  ``lam[:s]`` is a convex combination; returns the new size."""
    for _ in range(s + 2):
        _affine(R, s, mu, tmp)
        all_pos = True
        for a in range(s):
            if mu[a] <= _ZERO:
                all_pos = False
        if all_pos:
            for a in range(s):
                lam[a] = mu[a]
            return s
        theta = 1.0
        for a in range(s):
            if mu[a] <= _ZERO:
                denom = lam[a] - mu[a]
                if denom > 0.0:
                    theta = min(theta, lam[a] / denom)
        for a in range(s):
            lam[a] = theta * mu[a] + (1.0 - theta) * lam[a]
        for a in range(s - 1, -1, -1):
            if lam[a] <= _ZERO and s > 1:
                s = _drop(R, corral, lam, s, a)
        total = 0.0
        for a in range(s):
            lam[a] = max(lam[a], 0.0)
            total += lam[a]
        for a in range(s):
            lam[a] /= total
    return s


@jit
def min_norm_point_chol(gram, k, weights, max_iter, init):
    """Min-norm point of the hull of ``k`` vectors given by their Gram matrix.

    Parameters
    ----------
    gram : (k, k) float64 Gram matrix.
    k : int.
    weights : (k,) float64, written: convex weights of the min-norm point.
    max_iter : int, cap on major iterations (vectors added).
    init : (k,) float64 warm-start weights; the vectors with positive weight
        form the first corral; all zeros for the cold start from the shortest.

    Returns
    -------
    float : squared norm of the min-norm point.
    """
    for a in range(k):
        weights[a] = 0.0
    if k == 0:
        return 0.0
    diag_max = 0.0
    first = 0
    for a in range(k):
        diag_max = max(diag_max, gram[a, a])
        if gram[a, a] < gram[first, first]:
            first = a
    tol = 1e-12 * max(diag_max, 1e-300)
    R = np.empty((k + 1, k + 1))
    corral = np.empty(k + 1, dtype=np.int64)
    lam = np.empty(k + 1)
    mu = np.empty(k + 1)
    tmp = np.empty(k + 1)
    s = 0
    total = 0.0
    for a in range(k):
        if init[a] > 0.0 and _chol_add(R, s, gram, corral, a):
            corral[s] = a
            lam[s] = init[a]
            total += init[a]
            s += 1
    if s > 0:
        for a in range(s):
            lam[a] /= total
        s = _minor_cycle(R, gram, corral, s, lam, mu, tmp)
    else:
        _chol_add(R, 0, gram, corral, first)
        corral[0] = first
        lam[0] = 1.0
        s = 1
    xx = _quad(gram, corral, lam, s)
    for _ in range(max_iter):
        best_j = -1
        best_v = np.inf
        for j in range(k):
            v = 0.0
            for a in range(s):
                v += lam[a] * gram[corral[a], j]
            if v < best_v:
                best_v = v
                best_j = j
        if best_v >= xx - tol or s > k:
            break
        in_corral = False
        for a in range(s):
            if corral[a] == best_j:
                in_corral = True
        if in_corral or not _chol_add(R, s, gram, corral, best_j):
            break
        corral[s] = best_j
        lam[s] = 0.0
        s += 1
        s = _minor_cycle(R, gram, corral, s, lam, mu, tmp)
        xx = max(_quad(gram, corral, lam, s), 0.0)
    for a in range(s):
        weights[corral[a]] = lam[a]
    return xx
