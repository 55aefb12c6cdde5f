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

The tight solves (the certificate's, and a step's retries) are deflated: their
start's weights, split by groups of images near each other in space, span the
slow part of their error, which is solved exactly on that span while conjugate
gradients work on the rest (``DEFLATE_GROUPS``).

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
# A joint step's direction needs no tight solve (CG_STEP): its weights are still
# convex, so its norm still bounds the min-norm point's from above, and the
# certificate stays sound.  Its last solve runs at CG_STEP, one digit below CG_LOOSE
# and so deflated (below): from a Lund (L)-shaped state after 200 s, 90 s of the
# solve took 885 and 1,051 steps with 326 and 395 retries (below) at 1e-8, and
# certified after 1,272 steps in 73.8 s and 73.2 s, with 12 retries, at 1e-9.  Where
# that solve's NNLS path fails the step takes the loose solve's, not Wolfe's
# algorithm (its dense factor: 1,251 MB peak and no certificate in 312 s once)
CG_TOL = 1e-13
CG_LOOSE = 1e-8
CG_STEP = 1e-9
# CG_STEP pays near the optimum, where loose directions often fail to descend.  Far
# from it they descend and cost a fraction (no deflated solve): a solve's step
# solves start at the first of STEP_TOLS, looser still (its exchanges then run at
# that tolerance too), and go one digit tighter at each retry of a step whose
# direction does not descend.  Lund (L)-shaped scene from the default start, 110 s
# caps alternating in one process: within 0.1 % of the optimum after 90.7 and
# 97.8 s at CG_STEP throughout, 77.0 and 78.3 s from CG_LOOSE, 72.9 and 70.4 s from
# 1e-7 (79.1 s from 1e-6); at CG_LOOSE none of its first 80 s of steps retried,
# then 8-30 % of them
STEP_TOLS = (1e-7, CG_LOOSE, CG_STEP)
# Where a step's loose direction does not descend, the step tries again from a
# solve at CG_RETRY before the tight one.  The loose weights leave some pieces of
# the band rising (Lund (L)-shaped bands of 4,564-5,044 pieces after 120 s, on the
# nine steps of 60 whose loose direction failed: <m, p_a> down to -3 to -27 times
# ||m||^2), where CG_RETRY's bring every piece down at 0.70-0.97 times the rate
# and CG_TOL's at 0.9999-1.0, in 52-113 ms against 149-316 ms.
CG_RETRY = 1e-10
# The tight solves (below CG_LOOSE) are deflated (Saad et al., 2000): conjugate
# gradients run orthogonal to the span of the start's weights split by groups of
# images (near each other in space, :func:`group_images`), and that span is solved
# exactly.  The start comes from the loose solve or the last step, and its errors
# left are smooth modulations of those weights across the scene, the normal
# matrix's smallest eigenvalues, which undeflated conjugate gradients converge on
# slowest (Lund (L)-shaped bands of 4,742-4,777 pieces after 200 s: 1,256-1,406
# iterations to 1e-10 from the last step's weights, 489-598 with 8 groups;
# 1,971-2,000 to 1e-13, 1,161-1,172)
DEFLATE_GROUPS = 8
# The loose solves (CG_LOOSE and looser) run undeflated for this many iterations
# and, where unfinished, deflated from there: from a warm start near the optimum
# they finish first (Lund (L)-shaped bands after 200 s: 17-135 iterations a call,
# 3-6 solves), but further from it they run long (bands of 3,050-3,375 pieces after
# 45 s, 40 calls: 659 iterations a call at CG_LOOSE undeflated, 162 plain and 217
# deflated this way, 20.7 ms a call against 30.5 ms; at CG_STEP 791 and 518)
PLAIN_FIRST = 60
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
def _small_cholesky(E, m):
    """In place lower Cholesky factor of the ``m x m`` top left of ``E``; a pivot not
    clearly positive (an empty or dependent group) gets its row and column zeroed
    and a unit diagonal.  Returns the mask of the columns kept."""
    keep = np.ones(m, dtype=np.bool_)
    for j in range(m):
        d = E[j, j]
        for k in range(j):
            d -= E[j, k] * E[j, k]
        if not d > 1e-12 * max(E[j, j], 1e-300):
            keep[j] = False
            for k in range(m):
                E[j, k] = 0.0
            E[j, j] = 1.0
            for i in range(j + 1, m):
                E[i, j] = 0.0
            continue
        E[j, j] = np.sqrt(d)
        for i in range(j + 1, m):
            v = E[i, j]
            for k in range(j):
                v -= E[i, k] * E[j, k]
            E[i, j] = v / E[j, j]
    return keep


@jit_reassoc
def _small_solve(L, m, v):
    """``v = (L L^T)^{-1} v`` in place for the factor of :func:`_small_cholesky`."""
    for i in range(m):
        a = v[i]
        for k in range(i):
            a -= L[i, k] * v[k]
        v[i] = a / L[i, i]
    for i in range(m - 1, -1, -1):
        a = v[i]
        for k in range(i + 1, m):
            a -= L[k, i] * v[k]
        v[i] = a / L[i, i]


@jit_reassoc
def _cgls(grad, oi_all, op_all, free, n_free, y, x, q, tol, max_iter, group, n_groups):
    """Least squares ``min ||A_F y_F - b||`` by CGLS from the ``y`` given (in place).

    The free vectors are gathered into contiguous arrays first; ``x`` and ``q``
    hold the image part (``3 n_img`` entries) and then the point part.  With
    ``n_groups`` > 0 the iteration is deflated by the columns ``z_g`` = the start's
    ``y`` on the free vectors of group ``g`` (zero elsewhere): the start is first
    corrected by the exact solve on their span, and every search direction is kept
    conjugate to it (Saad, Yeung, Erhel and Guyomarc'h, 2000, on the normal equations).

    Parameters
    ----------
    grad : (K, 6).  oi_all, op_all : (K,) int64 offsets of each vector's image and
        point parts in ``x`` (:func:`_scatter`).
    free : (K,) int64, its first ``n_free`` entries are the free set.
    y : (K,) float64, read at the free entries as the start, written there.
    x, q : (3 (n_img + n_pt),) float64 scratch; ``x`` ends as ``P_F y_F``.
    tol : float, the stopping residual per free variable.  max_iter : int.
    group : (K,) int64 in ``[0, n_groups)``, each vector's group; read only where
        ``n_groups`` > 0 (0: no deflation).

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
    m = n_groups
    gf = np.zeros(n_free, dtype=np.int64)
    z0 = np.empty(0)
    W = np.empty((0, 0))  # N z_g, the normal matrix times the deflation columns
    L = np.empty((0, 0))
    mu = np.empty(m)
    if m > 0:
        for r in range(n_free):
            gf[r] = group[free[r]]
        z0 = yf.copy()
        W = np.empty((m, n_free))  # by rows: W^T s is m contiguous dot products
        zc = np.empty(n_free)
        for h in range(m):
            for r in range(n_free):
                zc[r] = z0[r] if gf[r] == h else 0.0
            zs = _scatter(g, oi, op, n_free, zc, q)
            for r in range(n_free):
                W[h, r] = zs + _gather(g, oi, op, r, q)
        L = np.zeros((m, m))
        for r in range(n_free):
            for h in range(m):
                L[gf[r], h] += z0[r] * W[h, r]
        keep = _small_cholesky(L, m)
        for h in range(m):
            if not keep[h]:  # out of the span: its column no longer projects
                for r in range(n_free):
                    W[h, r] = 0.0
        # the start corrected on the span: y += Z E^-1 Z^T s (s: the start's residual)
        c = 1.0 - _scatter(g, oi, op, n_free, yf, x)
        mu[:] = 0.0
        for r in range(n_free):
            mu[gf[r]] += z0[r] * (c - _gather(g, oi, op, r, x))
        for h in range(m):
            if not keep[h]:
                mu[h] = 0.0
        _small_solve(L, m, mu)
        for r in range(n_free):
            yf[r] += mu[gf[r]] * z0[r]
    c = 1.0 - _scatter(g, oi, op, n_free, yf, x)  # the last residual entry; the others are -x
    gamma = 0.0
    for r in range(n_free):
        v = c - _gather(g, oi, op, r, x)
        sf[r] = v
        df[r] = v
        gamma += v * v
    if m > 0:
        _deflate(W, z0, gf, L, m, sf, df, mu)
    stop = (tol * tol) * n_free
    done = gamma <= stop
    for _ in range(max_iter):
        if done:
            break
        qs = _scatter(g, oi, op, n_free, df, q)
        qq = qs * qs
        for k in range(n):
            qq += q[k] * q[k]
        if not qq > 0.0:
            break
        alpha = gamma / qq
        for k in range(n):
            x[k] += alpha * q[k]
        c -= alpha * qs
        new = 0.0
        for r in range(n_free):
            yf[r] += alpha * df[r]
            v = c - _gather(g, oi, op, r, x)
            sf[r] = v
            new += v * v
        beta = new / gamma
        if m > 0:  # the deflated iteration: the new direction conjugate to the span
            _project(W, L, m, sf, mu)
            for r in range(n_free):
                df[r] = sf[r] + beta * df[r] - mu[gf[r]] * z0[r]
        else:
            for r in range(n_free):
                df[r] = sf[r] + beta * df[r]
        gamma = new
        done = gamma <= stop
    for r in range(n_free):
        y[free[r]] = yf[r]
    return done


@jit_reassoc
def _project(W, L, m, s, mu):
    """``mu = E^-1 W^T s``: the coefficients of the deflation columns to take off a direction."""
    for h in range(m):
        a = 0.0
        for r in range(s.shape[0]):
            a += W[h, r] * s[r]
        mu[h] = a
    _small_solve(L, m, mu)


@jit_reassoc
def _deflate(W, z0, gf, L, m, s, d, mu):
    """``d -= Z E^-1 W^T s``: the search direction made conjugate to the deflation span."""
    _project(W, L, m, s, mu)
    for r in range(s.shape[0]):
        d[r] -= mu[gf[r]] * z0[r]


@jit
def min_norm_point_nnls(grad, img, pt, n_img, n_pt, init, weights, cg_tol, group):
    """Min-norm point of the hull of ``K`` joint gradients, by block principal pivoting.

    Parameters
    ----------
    grad : (K, 6) float64 vectors: entries 0-2 on image ``img[a]``, 3-5 on point ``pt[a]``.
    img : (K,) int64 in ``[0, n_img)``.  pt : (K,) int64 in ``[0, n_pt)``.
    n_img, n_pt : int, sizes of the compact image and point ranges.
    init : (K,) float64 warm-start weights (zeros for none): the start of the solves.
    weights : (K,) float64, written: the convex weights where the call succeeds.
    cg_tol : float, the last solve's tolerance (``CG_TOL``; at least ``CG_LOOSE``
        makes the loose solve the last one, and above it the exchanges' solves
        stop at ``cg_tol`` too).
    group : (K,) int64 each vector's group of images (:func:`group_images`), or an
        empty array: the solves tighter than ``CG_LOOSE`` are deflated by the groups,
        the others once they run past ``PLAIN_FIRST`` iterations.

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
    n_deflate = 0
    for a in range(group.shape[0]):
        n_deflate = max(n_deflate, group[a] + 1)
    best_bad = K + 1
    backup = BACKUP
    tol = max(CG_LOOSE, cg_tol)  # the exchanges' solves: at the last one's tolerance where looser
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
        n_groups = n_deflate if tol < CG_LOOSE else 0
        converged = False
        if n_groups == 0 and n_deflate > 0:  # a loose solve: deflated only once it runs long
            converged = _cgls(grad, oi, op, free, n_free, y, x, q, tol, PLAIN_FIRST, group, 0)
            n_groups = n_deflate
        if not converged:
            converged = _cgls(grad, oi, op, free, n_free, y, x, q, tol, 2 * n_free + 100, group, n_groups)
        if not converged and n_groups > 0:  # the deflated solve stalled: on from there without
            converged = _cgls(grad, oi, op, free, n_free, y, x, q, tol, 2 * n_free + 100, group, 0)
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


def min_norm_nnls(grad, img, pt, n_img, n_pt, init, cg_tol=CG_TOL, group=None):
    """Python front end of :func:`min_norm_point_nnls`: ``(weights, sq, ok)``."""
    weights = np.empty(grad.shape[0])
    group = np.empty(0, dtype=np.int64) if group is None else np.ascontiguousarray(group, dtype=np.int64)
    sq, ok = min_norm_point_nnls(grad, img, pt, n_img, n_pt, init, weights, cg_tol, group)
    return weights, float(sq), bool(ok)


def group_images(centres, n_groups=DEFLATE_GROUPS):
    """Images split into ``n_groups`` (a power of two) of neighbours in space.

    Recursive bisection at the median along each part's widest axis.

    Parameters
    ----------
    centres : (n_images, 3) float64 camera centres.

    Returns
    -------
    (n_images,) int64 group of each image, in ``[0, n_groups)``.
    """
    centres = np.asarray(centres, dtype=np.float64)
    label = np.zeros(centres.shape[0], dtype=np.int64)
    for _ in range(max(0, int(n_groups).bit_length() - 1)):
        new = 2 * label
        for part in np.unique(label):
            idx = np.flatnonzero(label == part)
            if idx.size < 2:
                continue
            c = centres[idx]
            axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
            order = np.argsort(c[:, axis], kind="stable")
            new[idx[order[idx.size // 2:]]] += 1
        label = new
    return label
