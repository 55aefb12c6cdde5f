"""Wolfe's min-norm-point algorithm with an updated Cholesky factor of its corral.

Wolfe (1976) keeps the current support ("corral") ``S`` and the affine
min-norm point of its vectors.  That point solves ``M y = e`` with
``M = e e^T + P_S^T P_S``, ``lam = y / sum(y)``.  Solving it from scratch at
every minor cycle costs ``O(s^3)``.  Here the lower-triangular ``L`` with
``L L^T = M`` is updated instead: adding a vector is one triangular solve
(``O(s^2)``), dropping one is a row removal and Givens rotations
(``O(s^2)``).  ``L`` is stored by rows, so every inner loop runs over
contiguous memory.

Two front ends share the corral logic: :func:`min_norm_point_chol` takes the
vectors' Gram matrix (any dimension), :func:`min_norm_point_sparse` takes joint
gradients (three entries on an image, three on a point) and never forms the
Gram matrix: the scan for the next vector is one dot product each with the
current point ``x = sum lam_a p_a``, and a new corral column is ``O(s)``.
The joint problem's corrals hold hundreds to thousands of vectors.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit, jit_reassoc

DEPENDENT = 1e-12  # relative pivot below which a new vector is affinely dependent
_ZERO = 1e-15  # weights at or below this leave the corral


@jit_reassoc
def _chol_add(L, s, col, diag):
    """Append row ``s`` of ``L`` for a vector with Gram entries ``col[:s]`` against
    the corral and ``diag`` with itself; False if affinely dependent."""
    d = 1.0 + diag
    rr = 0.0
    for a in range(s):
        v = 1.0 + col[a]
        for b in range(a):
            v -= L[a, b] * L[s, b]
        v /= L[a, a]
        L[s, a] = v
        rr += v * v
    rho2 = d - rr
    if not rho2 > DEPENDENT * d:
        return False
    L[s, s] = math.sqrt(rho2)
    return True


@jit_reassoc
def _chol_delete(L, s, pos):
    """Remove row and column ``pos`` of the ``s x s`` factor; ``L[:s-1, :s-1]`` is the new one."""
    for r in range(pos, s - 1):
        for c in range(r + 2):
            L[r, c] = L[r + 1, c]
    # rows pos.. now carry one entry right of the diagonal: rotate it away
    for c in range(pos, s - 1):
        a = L[c, c]
        b = L[c, c + 1]
        h = math.hypot(a, b)
        if h == 0.0:
            continue
        cs = a / h
        sn = b / h
        for r in range(c, s - 1):
            x = L[r, c]
            y = L[r, c + 1]
            L[r, c] = cs * x + sn * y
            L[r, c + 1] = -sn * x + cs * y
        L[c, c + 1] = 0.0


@jit_reassoc
def _affine(L, s, mu, tmp):
    """Affine min-norm weights of the corral into ``mu[:s]`` (``L L^T y = e``)."""
    for a in range(s):
        v = 1.0
        for b in range(a):
            v -= L[a, b] * tmp[b]
        tmp[a] = v / L[a, a]
    total = 0.0
    for a in range(s - 1, -1, -1):  # L^T y = tmp, by columns of L^T (rows of L)
        y = tmp[a] / L[a, a]
        mu[a] = y
        total += y
        for b in range(a):
            tmp[b] -= L[a, b] * y
    for a in range(s):
        mu[a] /= total


@jit
def affine_weights(L, s):
    """``(s,)`` affine min-norm weights of a corral from its factor ``L`` (lower, ``L L^T =
    1 + Gram``, e.g. from LAPACK): where one is not positive, Wolfe's first minor cycle
    drops that vector."""
    mu = np.empty(s)
    _affine(L, s, mu, np.empty(s))
    return mu


@jit
def _drop(L, corral, lam, s, pos):
    """Remove corral entry ``pos`` (factor, indices and weights); returns the new size."""
    _chol_delete(L, s, pos)
    for a in range(pos, s - 1):
        corral[a] = corral[a + 1]
        lam[a] = lam[a + 1]
    return s - 1


@jit
def _minor_cycle(L, corral, s, lam, mu, tmp):
    """Move to the corral's affine min-norm point, dropping vectors whose weight would
    turn negative on the way.  ``lam[:s]`` is a convex combination; returns the new size."""
    for _ in range(s + 2):
        _affine(L, s, mu, tmp)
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
                s = _drop(L, corral, lam, s, a)
        total = 0.0
        for a in range(s):
            lam[a] = max(lam[a], 0.0)
            total += lam[a]
        for a in range(s):
            lam[a] /= total
    return s


@jit
def _in_corral(corral, s, j):
    for a in range(s):  # noqa: SIM110 (a loop numba compiles to a plain scan)
        if corral[a] == j:
            return True
    return False


@jit
def _finish(corral, lam, s, weights):
    for a in range(s):
        weights[corral[a]] = lam[a]


# --- dense front end: the Gram matrix ---------------------------------------


@jit
def _gram_col(gram, corral, s, j, col):
    for a in range(s):
        col[a] = gram[corral[a], j]


@jit
def _gram_scan(gram, corral, lam, s, k, v):
    """``v[j] = <x, p_j>`` for all ``j``, by contiguous rows of ``gram``; returns ``||x||^2``."""
    for j in range(k):
        v[j] = 0.0
    for a in range(s):
        la = lam[a]
        row = corral[a]
        for j in range(k):
            v[j] += la * gram[row, j]
    xx = 0.0
    for a in range(s):
        xx += lam[a] * v[corral[a]]
    return xx


# --- sparse front end: joint gradients (image part, point part) -------------


@jit
def _joint_col(grad, img, pt, corral, s, j, col):
    for a in range(s):
        c = corral[a]
        v = 0.0
        if img[c] == img[j]:
            v += grad[c, 0] * grad[j, 0] + grad[c, 1] * grad[j, 1] + grad[c, 2] * grad[j, 2]
        if pt[c] == pt[j]:
            v += grad[c, 3] * grad[j, 3] + grad[c, 4] * grad[j, 4] + grad[c, 5] * grad[j, 5]
        col[a] = v


@jit
def _joint_diag(grad, j):
    v = 0.0
    for e in range(6):
        v += grad[j, e] * grad[j, e]
    return v


@jit
def _joint_scan(grad, img, pt, corral, lam, s, k, x_img, x_pt, v):
    """``v[j] = <x, p_j>`` for all ``j`` with ``x = sum lam_a p_corral[a]``; returns ``||x||^2``."""
    x_img[:] = 0.0
    x_pt[:] = 0.0
    for a in range(s):
        c = corral[a]
        la = lam[a]
        for e in range(3):
            x_img[img[c], e] += la * grad[c, e]
            x_pt[pt[c], e] += la * grad[c, 3 + e]
    for j in range(k):
        ij = img[j]
        pj = pt[j]
        v[j] = (grad[j, 0] * x_img[ij, 0] + grad[j, 1] * x_img[ij, 1] + grad[j, 2] * x_img[ij, 2]
                + grad[j, 3] * x_pt[pj, 0] + grad[j, 4] * x_pt[pj, 1] + grad[j, 5] * x_pt[pj, 2])
    xx = 0.0
    for a in range(s):
        xx += lam[a] * v[corral[a]]
    return xx


# --- the algorithm, on either front end ---------------------------------------


@jit
def _diag(dense, gram, grad, j):
    return gram[j, j] if dense else _joint_diag(grad, j)


@jit
def _col(dense, gram, grad, img, pt, corral, s, j, col):
    if dense:
        _gram_col(gram, corral, s, j, col)
    else:
        _joint_col(grad, img, pt, corral, s, j, col)


@jit
def _scan(dense, gram, grad, img, pt, corral, lam, s, k, x_img, x_pt, v):
    if dense:
        return _gram_scan(gram, corral, lam, s, k, v)
    return _joint_scan(grad, img, pt, corral, lam, s, k, x_img, x_pt, v)


@jit
def _wolfe(dense, gram, grad, img, pt, n_img, n_pt, k, weights, max_iter, init, init_factor):
    """Wolfe's algorithm on the Gram matrix (``dense``) or on joint gradients."""
    for a in range(k):
        weights[a] = 0.0
    if k == 0:
        return 0.0
    diag_max = 0.0
    first = 0
    for a in range(k):
        d = _diag(dense, gram, grad, a)
        diag_max = max(diag_max, d)
        if d < _diag(dense, gram, grad, first):
            first = a
    tol = 1e-12 * max(diag_max, 1e-300)
    L = np.empty((k + 1, k + 1))
    corral = np.empty(k + 1, dtype=np.int64)
    lam = np.empty(k + 1)
    mu = np.empty(k + 1)
    tmp = np.empty(k + 1)
    col = np.empty(k + 1)
    v = np.empty(k)
    x_img = np.zeros((n_img, 3))
    x_pt = np.zeros((n_pt, 3))
    s = 0
    total = 0.0
    n_init = 0
    for a in range(k):
        if init[a] > 0.0:
            n_init += 1
    factored = n_init > 0 and init_factor.shape[0] == n_init and init_factor.shape[1] == n_init
    for a in range(k):
        if not init[a] > 0.0:
            continue
        if factored:
            for b in range(s + 1):
                L[s, b] = init_factor[s, b]
        else:
            _col(dense, gram, grad, img, pt, corral, s, a, col)
            if not _chol_add(L, s, col, _diag(dense, gram, grad, a)):
                continue  # affinely dependent on the corral so far
        corral[s] = a
        lam[s] = init[a]
        total += init[a]
        s += 1
    if s > 0:
        for a in range(s):
            lam[a] /= total
        s = _minor_cycle(L, corral, s, lam, mu, tmp)
    else:
        _chol_add(L, 0, col, _diag(dense, gram, grad, first))
        corral[0] = first
        lam[0] = 1.0
        s = 1
    for _ in range(max_iter):
        xx = max(_scan(dense, gram, grad, img, pt, corral, lam, s, k, x_img, x_pt, v), 0.0)
        best_j = 0
        for j in range(1, k):
            if v[j] < v[best_j]:
                best_j = j
        if v[best_j] >= xx - tol or s > k or _in_corral(corral, s, best_j):
            break
        _col(dense, gram, grad, img, pt, corral, s, best_j, col)
        if not _chol_add(L, s, col, _diag(dense, gram, grad, best_j)):
            break
        corral[s] = best_j
        lam[s] = 0.0
        s += 1
        s = _minor_cycle(L, corral, s, lam, mu, tmp)
    xx = max(_scan(dense, gram, grad, img, pt, corral, lam, s, k, x_img, x_pt, v), 0.0)
    _finish(corral, lam, s, weights)
    return xx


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
    none = np.empty((0, 6))
    ids = np.empty(0, dtype=np.int64)
    return _wolfe(True, gram, none, ids, ids, 0, 0, k, weights, max_iter, init, np.empty((0, 0)))


@jit
def min_norm_point_sparse(grad, img, pt, n_img, n_pt, weights, max_iter, init, init_factor):
    """Min-norm point of the hull of ``k`` joint gradients, without their Gram matrix.

    Parameters
    ----------
    grad : (k, 6) float64 vectors: entries 0-2 on image ``img[a]``, 3-5 on point ``pt[a]``.
    img : (k,) int64 in ``[0, n_img)``.  pt : (k,) int64 in ``[0, n_pt)``.
    n_img, n_pt : int, sizes of the (compact) image and point index ranges.
    weights : (k,) float64, written: convex weights of the min-norm point.
    max_iter : int, cap on major iterations (vectors added).
    init : (k,) float64 warm-start weights, as in :func:`min_norm_point_chol`.
    init_factor : (s0, s0) float64 lower Cholesky factor of ``1 + Gram`` of the
        vectors with positive ``init`` (in index order), e.g. from LAPACK
        (:func:`joint_gram`); any other shape builds it here, one vector at a time.

    Returns
    -------
    float : squared norm of the min-norm point.
    """
    return _wolfe(False, np.empty((0, 0)), grad, img, pt, n_img, n_pt, grad.shape[0], weights,
                  max_iter, init, init_factor)  # fmt: skip


@jit
def joint_gram(grad, img, pt, corral):
    """``1 + Gram`` of the joint gradients ``corral`` (the matrix Wolfe factors).

    Two vectors' product is not zero only where they share an image or a point, so
    the products are summed over each image's and each point's vectors (the same
    sums, bit for bit, as :func:`_joint_col` column by column).

    Parameters
    ----------
    grad : (k, 6).  img, pt : (k,) int64.  corral : (s,) int64 indices into them.

    Returns
    -------
    (s, s) float64.
    """
    s = corral.shape[0]
    M = np.zeros((s, s))
    _add_group_products(grad, img, corral, 0, M)
    _add_group_products(grad, pt, corral, 3, M)
    for a in range(s):
        for b in range(s):
            M[a, b] = 1.0 + M[a, b]
    return M


@jit
def _add_group_products(grad, key, corral, off, M):
    """``M[a, b] += <grad[c_a, off:off+3], grad[c_b, off:off+3]>`` for every pair of
    corral members ``c_a, c_b`` with the same ``key``."""
    s = corral.shape[0]
    keys = np.empty(s, dtype=np.int64)
    for a in range(s):
        keys[a] = key[corral[a]]
    order = np.argsort(keys, kind="mergesort")
    lo = 0
    while lo < s:
        hi = lo + 1
        while hi < s and keys[order[hi]] == keys[order[lo]]:
            hi += 1
        for x in range(lo, hi):
            a = order[x]
            c = corral[a]
            for y in range(x, hi):
                b = order[y]
                j = corral[b]
                v = (grad[c, off] * grad[j, off] + grad[c, off + 1] * grad[j, off + 1]
                     + grad[c, off + 2] * grad[j, off + 2])
                M[a, b] += v
                if b != a:
                    M[b, a] += v
        lo = hi
