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
def _dot(G, a, e):
    return G[a, 0] * G[e, 0] + G[a, 1] * G[e, 1] + G[a, 2] * G[e, 2]


@jit
def _triangle(G, a, e, h):
    """Affine min-norm point of rows ``a, e, h`` of ``G`` if it lies in their triangle.

    ``p = g_a + s (g_e - g_a) + t (g_h - g_a)`` minimises ``||p||`` where
    ``[u.u  u.v; u.v  v.v] [s; t] = -[g_a.u; g_a.v]`` (``u, v`` the two edges).
    Returns ``(ok, p0, p1, p2)``; not ok when the weights are negative or the
    triangle is degenerate.
    """
    u0 = G[e, 0] - G[a, 0]
    u1 = G[e, 1] - G[a, 1]
    u2 = G[e, 2] - G[a, 2]
    v0 = G[h, 0] - G[a, 0]
    v1 = G[h, 1] - G[a, 1]
    v2 = G[h, 2] - G[a, 2]
    uu = u0 * u0 + u1 * u1 + u2 * u2
    uv = u0 * v0 + u1 * v1 + u2 * v2
    vv = v0 * v0 + v1 * v1 + v2 * v2
    au = G[a, 0] * u0 + G[a, 1] * u1 + G[a, 2] * u2
    av = G[a, 0] * v0 + G[a, 1] * v1 + G[a, 2] * v2
    det = uu * vv - uv * uv
    if not det > 1e-14 * (uu * vv):
        return False, 0.0, 0.0, 0.0
    s = (-au * vv + av * uv) / det
    t = (-av * uu + au * uv) / det
    if s < -1e-12 or t < -1e-12 or 1.0 - s - t < -1e-12:
        return False, 0.0, 0.0, 0.0
    return True, G[a, 0] + s * u0 + t * v0, G[a, 1] + s * u1 + t * v1, G[a, 2] + s * u2 + t * v2


@jit
def _tetrahedron_holds_origin(G):
    """Whether the origin lies in the tetrahedron of rows 0..3 of ``G``
    (barycentric weights by Cramer's rule; False when it is degenerate)."""
    e00 = G[1, 0] - G[0, 0]
    e01 = G[1, 1] - G[0, 1]
    e02 = G[1, 2] - G[0, 2]
    e10 = G[2, 0] - G[0, 0]
    e11 = G[2, 1] - G[0, 1]
    e12 = G[2, 2] - G[0, 2]
    e20 = G[3, 0] - G[0, 0]
    e21 = G[3, 1] - G[0, 1]
    e22 = G[3, 2] - G[0, 2]
    # columns e0, e1, e2; solve [e0 e1 e2] w = -g0
    c00 = e11 * e22 - e12 * e21
    c01 = e12 * e20 - e10 * e22
    c02 = e10 * e21 - e11 * e20
    det = e00 * c00 + e01 * c01 + e02 * c02
    n0 = math.sqrt(e00 * e00 + e01 * e01 + e02 * e02)
    n1 = math.sqrt(e10 * e10 + e11 * e11 + e12 * e12)
    n2 = math.sqrt(e20 * e20 + e21 * e21 + e22 * e22)
    if not abs(det) > 1e-12 * (n0 * n1 * n2):
        return False
    r0 = -G[0, 0]
    r1 = -G[0, 1]
    r2 = -G[0, 2]
    # w_a = det with column a replaced by r, over det (scalar triple products)
    w0 = (r0 * c00 + r1 * c01 + r2 * c02) / det
    w1 = (e00 * (r1 * e22 - r2 * e21) + e01 * (r2 * e20 - r0 * e22) + e02 * (r0 * e21 - r1 * e20)) / det
    w2 = (e00 * (e11 * r2 - e12 * r1) + e01 * (e12 * r0 - e10 * r2) + e02 * (e10 * r1 - e11 * r0)) / det
    return w0 >= -1e-12 and w1 >= -1e-12 and w2 >= -1e-12 and 1.0 - w0 - w1 - w2 >= -1e-12


@jit
def meb_center_small(G, k):
    """Closed-form MEB centre of ``k <= 4`` unit vectors in 3-D, without allocating.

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

    Returns
    -------
    (norm, m0, m1, m2) : the centre's norm and coordinates.
    """
    if k == 4 and _tetrahedron_holds_origin(G):
        return 0.0, 0.0, 0.0, 0.0
    best = np.inf
    b0 = G[0, 0]
    b1 = G[0, 1]
    b2 = G[0, 2]
    for a in range(k):
        nrm = math.sqrt(_dot(G, a, a))
        if nrm < best:
            best, b0, b1, b2 = nrm, G[a, 0], G[a, 1], G[a, 2]
    for a in range(k):
        for e in range(a + 1, k):
            m0 = 0.5 * (G[a, 0] + G[e, 0])
            m1 = 0.5 * (G[a, 1] + G[e, 1])
            m2 = 0.5 * (G[a, 2] + G[e, 2])
            nrm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
            if nrm < best:
                best, b0, b1, b2 = nrm, m0, m1, m2
    for a in range(k):
        for e in range(a + 1, k):
            for h in range(e + 1, k):
                ok, m0, m1, m2 = _triangle(G, a, e, h)
                if ok:
                    nrm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
                    if nrm < best:
                        best, b0, b1, b2 = nrm, m0, m1, m2
    return best, b0, b1, b2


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
def meb_center(G, k):
    """MEB centre of ``k`` unit vectors in 3-D: closed form up to four, Wolfe above.

    Parameters
    ----------
    G : (>= k, 3) float64 unit vectors.  k : int >= 1.

    Returns
    -------
    (norm, m0, m1, m2) : the centre's norm and coordinates.
    """
    if k <= 4:
        return meb_center_small(G, k)
    gram = np.empty((k, k))
    for a in range(k):
        for b in range(k):
            gram[a, b] = G[a, 0] * G[b, 0] + G[a, 1] * G[b, 1] + G[a, 2] * G[b, 2]
    w = np.empty(k)
    min_norm_point_gram(gram, k, w, 100 + 10 * k)
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for a in range(k):
        m0 += w[a] * G[a, 0]
        m1 += w[a] * G[a, 1]
        m2 += w[a] * G[a, 2]
    return math.sqrt(m0 * m0 + m1 * m1 + m2 * m2), m0, m1, m2
