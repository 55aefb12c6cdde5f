"""Minimum enclosing ball of unit vectors, i.e. the min-norm point of their hull.

For unit vectors ``g_i`` the centre of the minimum enclosing ball equals the
point of minimum norm in their convex hull: ``max_i ||g_i - m||^2 =
1 - 2 min_i g_i.m + ||m||^2`` and minimax duality turns it into
``min_{w in simplex} ||sum_i w_i g_i||``.  Two solvers:

- :func:`meb_center_small`: closed form for at most four vectors in 3-D (the
  seed paper's cases 1 to 4, with the case-2 centre ``(g1 + g2) / 2``), by
  enumerating the faces of the hull;
- :func:`min_norm_point_gram`: Wolfe's algorithm on a Gram matrix, for any
  number of vectors in any dimension (the joint problem and degenerate
  sub-problems with more than four active residuals).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .wolfe import min_norm_point_chol


@jit
def _solve_affine(gram, idx, s, lam):
    """Affine min-norm point of the vectors ``idx[:s]`` from their Gram matrix.

    Solves ``[G 1; 1^T 0] [lam; mu] = [0; 1]`` by Gaussian elimination with
    partial pivoting.  Returns False when the system is singular.

    Parameters
    ----------
    gram : (k, k) float64.  idx : (>= s,) int64.  s : int.
    lam : (>= s,) float64, written with the affine weights.
    """
    n = s + 1
    M = np.zeros((n, n + 1))
    scale = 0.0
    for a in range(s):
        scale = max(scale, gram[idx[a], idx[a]])
    if scale <= 0.0:
        scale = 1.0
    for a in range(s):
        for b in range(s):
            M[a, b] = gram[idx[a], idx[b]] / scale
        M[a, s] = 1.0
        M[s, a] = 1.0
    M[s, n] = 1.0
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(M[r, col]) > abs(M[piv, col]):
                piv = r
        if abs(M[piv, col]) < 1e-14:
            return False
        if piv != col:
            for c in range(n + 1):
                tmp = M[col, c]
                M[col, c] = M[piv, c]
                M[piv, c] = tmp
        for r in range(n):
            if r != col:
                f = M[r, col] / M[col, col]
                if f != 0.0:
                    for c in range(col, n + 1):
                        M[r, c] -= f * M[col, c]
    for a in range(s):
        lam[a] = M[a, n] / M[a, a]
    return True


@jit
def meb_center_small(G, k, out):
    """Closed-form MEB centre of ``k <= 4`` unit vectors in 3-D.

    Enumerates every non-empty subset (a face of the hull), takes the affine
    min-norm point of the subset, keeps it when its weights are non-negative
    (the point lies in the hull) and returns the one of least norm: the
    minimum-norm point of a polytope lies in the relative interior of one of
    its faces.  Singletons give case 1, pairs the midpoint ``(g1 + g2) / 2``
    (case 2), triples the circumcentre (case 3.2), the full set the origin
    when it lies inside the tetrahedron (case 4.2).

    Parameters
    ----------
    G : (>= k, 3) float64 unit vectors.  k : int, 1 <= k <= 4.
    out : (3,) float64, written with the centre.

    Returns
    -------
    float : the norm of the centre.
    """
    gram = np.empty((k, k))
    for a in range(k):
        for b in range(k):
            gram[a, b] = G[a, 0] * G[b, 0] + G[a, 1] * G[b, 1] + G[a, 2] * G[b, 2]
    idx = np.empty(4, dtype=np.int64)
    lam = np.empty(4)
    best = np.inf
    out[0] = G[0, 0]
    out[1] = G[0, 1]
    out[2] = G[0, 2]
    for mask in range(1, 1 << k):
        s = 0
        for a in range(k):
            if mask & (1 << a):
                idx[s] = a
                s += 1
        if s == 1:
            lam[0] = 1.0
        elif s == 2:
            lam[0] = 0.5
            lam[1] = 0.5
        elif not _solve_affine(gram, idx, s, lam):
            continue
        ok = True
        for a in range(s):
            if lam[a] < -1e-12:
                ok = False
        if not ok:
            continue
        m0 = 0.0
        m1 = 0.0
        m2 = 0.0
        for a in range(s):
            m0 += lam[a] * G[idx[a], 0]
            m1 += lam[a] * G[idx[a], 1]
            m2 += lam[a] * G[idx[a], 2]
        nrm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if nrm < best:
            best = nrm
            out[0] = m0
            out[1] = m1
            out[2] = m2
    return best


@jit
def min_norm_point_gram(gram, k, weights, max_iter):
    """Wolfe's min-norm-point algorithm on the convex hull of ``k`` vectors.

    Works on the Gram matrix alone, so the vectors may live in any dimension
    and be stored sparsely (:func:`krot_colmap.kernels.wolfe.min_norm_point_chol`).

    Parameters
    ----------
    gram : (k, k) float64 Gram matrix of the vectors.
    k : int.
    weights : (k,) float64, written: convex weights of the min-norm point.
    max_iter : int, cap on major iterations.

    Returns
    -------
    float : squared norm of the min-norm point.
    """
    return min_norm_point_chol(gram, k, weights, max_iter, np.zeros(k))


@jit
def meb_center(G, k, out):
    """MEB centre of ``k`` unit vectors in 3-D: closed form up to four, Wolfe above.

    Parameters
    ----------
    G : (>= k, 3) float64 unit vectors.  k : int >= 1.
    out : (3,) float64, written.

    Returns
    -------
    float : the norm of the centre.
    """
    if k <= 4:
        return meb_center_small(G, k, out)
    gram = np.empty((k, k))
    for a in range(k):
        for b in range(k):
            gram[a, b] = G[a, 0] * G[b, 0] + G[a, 1] * G[b, 1] + G[a, 2] * G[b, 2]
    w = np.empty(k)
    min_norm_point_gram(gram, k, w, 100 + 10 * k)
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for a in range(k):
        out[0] += w[a] * G[a, 0]
        out[1] += w[a] * G[a, 1]
        out[2] += w[a] * G[a, 2]
    return math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
