"""The joint min-norm point as non-negative least squares, by block principal pivoting.

The min-norm point ``x = sum lam_a p_a`` of the hull of the vectors ``p_a``
(``lam >= 0``, ``sum lam = 1``) is, with ``lam = y / sum(y)``, the solution of

    min_{y >= 0} ||P y||^2 + (1 - sum y)^2 = ||A y - b||^2,
    A = [P; 1 ... 1],  b = [0; ...; 0; 1]

(Wolfe's matrix ``e e^T + P^T P`` is ``A^T A``).  Block principal pivoting (Kim and
Park, 2011) guesses the free set ``F`` (``y_F > 0``, the others zero), solves the
least-squares problem on ``F`` and exchanges at once every variable that breaks
the optimality conditions (``y_F < 0``, or a negative dual ``g = A^T (A y - b)``
outside ``F``), with a backup rule (one exchange at a time) against cycling.

On joint gradients ``P`` is very sparse (each column has three entries on an
image and three on a point), so each least-squares solve is conjugate gradients
on the normal equations (CGLS), ``O(K)`` a product, where Wolfe's corral needs a
dense factor (``O(K^2)`` memory, ``O(K^3)`` to build, ``O(K^2)`` per update).  The
bands of large scenes hold 1,000-3,000 pieces nearly all in the support, where
the two to six exchanges this takes cost a fraction of the dense factor.

The result is checked, not trusted: the weights returned satisfy the
optimality conditions with the residuals recomputed from them, or the call
reports failure and the caller uses Wolfe's algorithm.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit, jit_reassoc

# a negative dual below this (Wolfe's test ``<x, p_j> >= ||x||^2 - 1e-12`` for unit
# vectors, in NNLS terms) puts a fixed variable back among the free ones
DUAL_TOL = 1e-12
# CGLS stops when the normal-equation residual is this small per free variable:
# CG_LOOSE while the free set is still changing (the signs it needs are seldom
# that close to zero), CG_TOL for the solve whose optimality is checked at the end.
# A joint step's direction needs no tight solve (CG_STEP: the loose solve is the
# last one): its weights are still convex, so its norm still bounds the min-norm
# point's from above, and the certificate stays sound (Lund (L)-shaped bands of
# 2,012-3,456 pieces: 5.1-15.0 ms against 11.1-31.2 ms; the norms agree to 4 digits)
CG_TOL = 1e-13
CG_LOOSE = 1e-8
CG_STEP = CG_LOOSE
# Where a step's loose direction does not descend, the step tries again from a
# solve at CG_RETRY before the tight one.  The loose weights leave some pieces of
# the band rising (Lund (L)-shaped bands of 4,564-5,044 pieces after 120 s, on the
# nine steps of 60 whose loose direction failed: <m, p_a> down to -3 to -27 times
# ||m||^2), where CG_RETRY's bring every piece down at 0.70-0.97 times the rate
# and CG_TOL's at 0.9999-1.0, in 52-113 ms against 149-316 ms.
CG_RETRY = 1e-10
MAX_PIVOTS = 60  # exchanges of the free set before giving up (to Wolfe)
BACKUP = 3  # full exchanges allowed without fewer violations before single ones


@jit_reassoc
def _scatter(g, oi, op, n, v, out):
    """``out = sum_r v[r] p_r`` over the first ``n`` vectors, at the flat offsets ``oi``
    (image part) and ``op`` (point part); returns ``sum v[:n]``."""
    out[:] = 0.0
    total = 0.0
    for r in range(n):
        w = v[r]
        i = oi[r]
        k = op[r]
        out[i] += w * g[r, 0]
        out[i + 1] += w * g[r, 1]
        out[i + 2] += w * g[r, 2]
        out[k] += w * g[r, 3]
        out[k + 1] += w * g[r, 4]
        out[k + 2] += w * g[r, 5]
        total += w
    return total


@jit_reassoc
def _gather(g, oi, op, r, x):
    """``<p_r, x>`` for a flat ``x`` (offsets as in :func:`_scatter`)."""
    i = oi[r]
    k = op[r]
    return (g[r, 0] * x[i] + g[r, 1] * x[i + 1] + g[r, 2] * x[i + 2]
            + g[r, 3] * x[k] + g[r, 4] * x[k + 1] + g[r, 5] * x[k + 2])


@jit_reassoc
def _cgls(grad, oi_all, op_all, free, n_free, y, x, q, tol, max_iter):
    """Least squares ``min ||A_F y_F - b||`` by CGLS from the ``y`` given (in place).

    The free vectors are gathered into contiguous arrays first; ``x`` and ``q``
    hold the image part (``3 n_img`` entries) and then the point part.

    Parameters
    ----------
    grad : (K, 6).  oi_all, op_all : (K,) int64 offsets of each vector's image and
        point parts in ``x`` (:func:`_scatter`).
    free : (K,) int64, its first ``n_free`` entries are the free set.
    y : (K,) float64, read at the free entries as the start, written there.
    x, q : (3 (n_img + n_pt),) float64 scratch; ``x`` ends as ``P_F y_F``.
    tol : float, the stopping residual per free variable.  max_iter : int.

    Returns
    -------
    bool : True if the normal-equation residual fell below ``tol`` per variable.
    """
    g = np.empty((n_free, 6))
    oi = np.empty(n_free, dtype=np.int64)
    op = np.empty(n_free, dtype=np.int64)
    yf = np.empty(n_free)
    sf = np.empty(n_free)
    df = np.empty(n_free)
    for r in range(n_free):
        a = free[r]
        for e in range(6):
            g[r, e] = grad[a, e]
        oi[r] = oi_all[a]
        op[r] = op_all[a]
        yf[r] = y[a]
    n = x.shape[0]
    c = 1.0 - _scatter(g, oi, op, n_free, yf, x)  # the last residual entry; the others are -x
    gamma = 0.0
    for r in range(n_free):
        v = c - _gather(g, oi, op, r, x)
        sf[r] = v
        df[r] = v
        gamma += v * v
    stop = (tol * tol) * n_free
    done = gamma <= stop
    for _ in range(max_iter):
        if done:
            break
        qs = _scatter(g, oi, op, n_free, df, q)
        qq = qs * qs
        for m in range(n):
            qq += q[m] * q[m]
        if not qq > 0.0:
            break
        alpha = gamma / qq
        for m in range(n):
            x[m] += alpha * q[m]
        c -= alpha * qs
        new = 0.0
        for r in range(n_free):
            yf[r] += alpha * df[r]
            v = c - _gather(g, oi, op, r, x)
            sf[r] = v
            new += v * v
        beta = new / gamma
        gamma = new
        for r in range(n_free):
            df[r] = sf[r] + beta * df[r]
        done = gamma <= stop
    for r in range(n_free):
        y[free[r]] = yf[r]
    return done


@jit
def min_norm_point_nnls(grad, img, pt, n_img, n_pt, init, weights, cg_tol):
    """Min-norm point of the hull of ``K`` joint gradients, by block principal pivoting.

    Parameters
    ----------
    grad : (K, 6) float64 vectors: entries 0-2 on image ``img[a]``, 3-5 on point ``pt[a]``.
    img : (K,) int64 in ``[0, n_img)``.  pt : (K,) int64 in ``[0, n_pt)``.
    n_img, n_pt : int, sizes of the compact image and point ranges.
    init : (K,) float64 warm-start weights (zeros for none): the start of the solves.
    weights : (K,) float64, written: the convex weights where the call succeeds.
    cg_tol : float, the last solve's tolerance (``CG_TOL``; at least ``CG_LOOSE``
        makes the loose solve the last one).

    Returns
    -------
    (sq, ok) : ``||x||^2`` of the min-norm point and whether the optimality
        conditions hold (recomputed from the weights); ``ok`` False: use Wolfe.
    """
    K = grad.shape[0]
    for a in range(K):
        weights[a] = 0.0
    if K == 0:
        return 0.0, False
    x = np.zeros(3 * (n_img + n_pt))
    q = np.zeros(3 * (n_img + n_pt))
    y = np.zeros(K)
    bad = np.zeros(K, dtype=np.bool_)  # the variables that break the conditions
    oi = 3 * img  # each vector's offsets in the flat x: image part, then point part
    op = 3 * (n_img + pt)
    is_free = np.ones(K, dtype=np.bool_)  # all free first: the support is nearly all
    free = np.empty(K, dtype=np.int64)
    total = 0.0
    for a in range(K):
        total += max(init[a], 0.0)
    if total > 0.0:
        for a in range(K):
            y[a] = max(init[a], 0.0) / total  # y = lam / (1 + ||x||^2), about lam
    best_bad = K + 1
    backup = BACKUP
    tol = CG_LOOSE
    for _ in range(MAX_PIVOTS):
        n_free = 0
        for a in range(K):
            if is_free[a]:
                free[n_free] = a
                n_free += 1
            else:
                y[a] = 0.0
        if n_free == 0:
            return 0.0, False
        # an unfinished solve still points the exchanges the right way (the first,
        # with every piece free, can be nearly singular); only a finished one ends
        converged = _cgls(grad, oi, op, free, n_free, y, x, q, tol, 2 * n_free + 100)
        sigma = _scatter(grad, oi, op, K, y, x)  # from scratch; y is zero off the free set
        dual_tol = max(DUAL_TOL, 10.0 * tol)  # a loose solve's duals are that uncertain
        n_bad = 0
        last_bad = -1
        for a in range(K):
            if is_free[a]:
                bad[a] = y[a] < 0.0
            else:
                bad[a] = _gather(grad, oi, op, a, x) + sigma - 1.0 < -dual_tol
            if bad[a]:
                n_bad += 1
                last_bad = a
        if n_bad == 0 and tol > cg_tol:
            tol = cg_tol  # the same free set, solved tight and checked again
            continue
        if n_bad == 0:
            if not (converged and sigma > 0.0):
                return 0.0, False
            for r in range(n_free):
                a = free[r]
                weights[a] = y[a] / sigma
            _scatter(grad, oi, op, K, weights, x)
            return np.sum(x * x), True
        if n_bad < best_bad:  # progress: exchange them all
            best_bad = n_bad
            backup = BACKUP
        elif backup > 0:  # no progress: a few more full exchanges
            backup -= 1
        else:  # then one at a time (Murty's rule), against cycling
            is_free[last_bad] = not is_free[last_bad]
            continue
        for a in range(K):
            if bad[a]:
                is_free[a] = not is_free[a]
    return 0.0, False


def min_norm_nnls(grad, img, pt, n_img, n_pt, init, cg_tol=CG_TOL):
    """Python front end of :func:`min_norm_point_nnls`: ``(weights, sq, ok)``."""
    weights = np.empty(grad.shape[0])
    sq, ok = min_norm_point_nnls(grad, img, pt, n_img, n_pt, init, weights, cg_tol)
    return weights, float(sq), bool(ok)

