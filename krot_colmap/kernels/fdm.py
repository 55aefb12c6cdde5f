"""The fast descent method (FDM) for one 3-variable sub-problem.

Both sub-problems of resection-intersection have the form
``min_x max_i ||A_i x + b_i||_p / (c_i . x + d_i)`` with ``x`` in R^3 (the seed
paper's eq. 1).  FDM repeats: take the epsilon-active pieces (value within a
relative ``eps`` of the max), normalise their negative gradients, move along
the centre of their minimum enclosing ball by an exact line search.  ``eps``
shrinks when the ball's centre is (numerically) the origin or a step brings
no decrease; the loop ends at ``eps_min``.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit, jit_inline
from .kkt import kkt_polish, row_at
from .line_search import line_search
from .meb import meb_center
from .residuals import SURELY_BELOW, norm_value, num_pieces, piece_signs

FDM_EPS_START = 1e-2
FDM_EPS_MIN = 1e-7
FDM_TOL_CENTER = 1e-9
FDM_MAX_ITER = 200
LS_REL_TOL = 1e-10
LS_MAX_ITER = 60
# the KKT Newton polish (:mod:`krot_colmap.kernels.kkt`): on (False only to measure
# plain FDM), and the relative band of values from which it takes its active pieces
POLISH = True
POLISH_BAND = 1e-2


@jit
def max_residual(A, b, c, d, n, x0, x1, x2, norm):
    """Max residual at ``(x0, x1, x2)`` (``inf`` if a depth is not positive)."""
    f = -np.inf
    for i in range(n):
        u0, u1, z = row_at(A, b, c, d, i, x0, x1, x2)
        if z <= 0.0:
            return np.inf
        f = max(f, norm_value(u0, u1, norm) / z)
    return f


@jit
def linear_start(A, b, c, d, n, x, norm):
    """Replace ``x`` by the depth-weighted least-squares point if its max is lower.

    Minimises ``sum_i ||A_i y + b_i||^2 / z_i(x)^2`` (the linear rows scaled to
    pixels at the current depths): a 3x3 solve that lands near the optimum from
    a poor start.  Returns the max residual at the (possibly new) ``x``.
    """
    # normal equations N y = r, N symmetric (scalars: no allocation per point)
    n00 = n01 = n02 = n11 = n12 = n22 = 0.0
    r0 = r1 = r2 = 0.0
    for i in range(n):
        z = c[i, 0] * x[0] + c[i, 1] * x[1] + c[i, 2] * x[2] + d[i]
        w = 1.0 / (z * z) if z > 0.0 else 0.0
        a0, a1, a2 = A[i, 0, 0], A[i, 0, 1], A[i, 0, 2]
        e0, e1, e2 = A[i, 1, 0], A[i, 1, 1], A[i, 1, 2]
        r0 -= w * (a0 * b[i, 0] + e0 * b[i, 1])
        r1 -= w * (a1 * b[i, 0] + e1 * b[i, 1])
        r2 -= w * (a2 * b[i, 0] + e2 * b[i, 1])
        n00 += w * (a0 * a0 + e0 * e0)
        n01 += w * (a0 * a1 + e0 * e1)
        n02 += w * (a0 * a2 + e0 * e2)
        n11 += w * (a1 * a1 + e1 * e1)
        n12 += w * (a1 * a2 + e1 * e2)
        n22 += w * (a2 * a2 + e2 * e2)
    f = max_residual(A, b, c, d, n, x[0], x[1], x[2], norm)
    # Cramer's rule; a singular system keeps the start
    c00 = n11 * n22 - n12 * n12
    c01 = n12 * n02 - n01 * n22
    c02 = n01 * n12 - n11 * n02
    det = n00 * c00 + n01 * c01 + n02 * c02
    scale = abs(n00 * n11 * n22) + 1e-300
    if not abs(det) > 1e-12 * scale:
        return f
    y0 = (r0 * c00 + n01 * (r2 * n12 - r1 * n22) + n02 * (r1 * n12 - r2 * n11)) / det
    y1 = (n00 * (r1 * n22 - r2 * n12) + r0 * c01 + n02 * (r2 * n01 - r1 * n02)) / det
    y2 = (n00 * (r2 * n11 - r1 * n12) + n01 * (r1 * n02 - r2 * n01) + r0 * c02) / det
    f_y = max_residual(A, b, c, d, n, y0, y1, y2, norm)
    if f_y < f:
        x[0] = y0
        x[1] = y1
        x[2] = y2
        return f_y
    return f


@jit
def fdm_solve(A, b, c, d, n, x, norm, eps_start, eps_min, tol_center, max_iter):
    """Minimise the max residual of one sub-problem in place.

    Parameters
    ----------
    A : (>= n, 2, 3) float64.  b : (>= n, 2) float64.
    c : (>= n, 3) float64.  d : (>= n,) float64.
    n : int number of residuals.
    x : (3,) float64 start with every depth ``c_i . x + d_i > 0``; written.
    norm : int norm code.
    eps_start, eps_min : floats, relative active-set tolerance schedule.
    tol_center : float, an MEB centre shorter than this counts as the origin.
    max_iter : int, cap on descent steps.

    Returns
    -------
    (f, iterations) : the final max residual and the number of steps taken.
    """
    if norm == 2:  # a copy of the body with the norm's branches folded
        return _fdm_solve(A, b, c, d, n, x, 2, eps_start, eps_min, tol_center, max_iter)
    return _fdm_solve(A, b, c, d, n, x, norm, eps_start, eps_min, tol_center, max_iter)


@jit_inline
def _fdm_solve(A, b, c, d, n, x, norm, eps_start, eps_min, tol_center, max_iter):
    """The body of :func:`fdm_solve`."""
    P = num_pieces(norm)
    # every array in one allocation (a sub-problem takes about ten steps: an
    # allocation per array weighed a few percent of a triangulation)
    ws = np.empty(3 * n * P + 8 * n)
    G = ws[: 3 * n * P].reshape((n * P, 3))
    o = 3 * n * P
    u0 = ws[o : o + 2 * n].reshape((n, 2))
    u1 = ws[o + 2 * n : o + 4 * n].reshape((n, 2))
    z = ws[o + 4 * n : o + 5 * n]
    w = ws[o + 5 * n : o + 6 * n]
    nv = ws[o + 6 * n : o + 7 * n]  # norm of each residual's numerator
    vz = ws[o + 7 * n : o + 8 * n]  # and its value
    # positions after the previous step and two steps back
    p10, p11, p12 = x[0], x[1], x[2]
    p20, p21, p22 = x[0], x[1], x[2]
    eps = eps_start
    alpha_hint = 0.0
    next_polish = 2  # FDM step count of the next scheduled KKT polish
    polish_steps = 0
    f = 0.0
    steps = 0
    for _ in range(max_iter):
        f = -np.inf
        for i in range(n):
            u0[i, 0] = A[i, 0, 0] * x[0] + A[i, 0, 1] * x[1] + A[i, 0, 2] * x[2] + b[i, 0]
            u0[i, 1] = A[i, 1, 0] * x[0] + A[i, 1, 1] * x[1] + A[i, 1, 2] * x[2] + b[i, 1]
            z[i] = c[i, 0] * x[0] + c[i, 1] * x[1] + c[i, 2] * x[2] + d[i]
        for i in range(n):
            if z[i] <= 0.0:
                return np.inf, steps
            nv[i] = norm_value(u0[i, 0], u0[i, 1], norm)
            vz[i] = nv[i] / z[i]
            f = max(f, vz[i])
        if f <= 0.0:
            break
        thresh = f * (1.0 - eps)
        # a residual this far below the band has no piece in it (no piece exceeds its
        # residual; the margin covers the rounding of a piece's value below)
        skip = thresh * SURELY_BELOW
        k = 0
        for i in range(n):
            if vz[i] < skip:
                continue
            inv = 1.0 / z[i]
            for q in range(P):
                if norm == 2:
                    nu = nv[i]
                    val = nu * inv
                    if val < thresh or nu == 0.0:
                        continue
                    s1 = u0[i, 0] / nu
                    s2 = u0[i, 1] / nu
                else:
                    s1, s2 = piece_signs(norm, q)
                    val = (s1 * u0[i, 0] + s2 * u0[i, 1]) * inv
                    if val < thresh:
                        continue
                g0 = -(s1 * A[i, 0, 0] + s2 * A[i, 1, 0] - val * c[i, 0]) * inv
                g1 = -(s1 * A[i, 0, 1] + s2 * A[i, 1, 1] - val * c[i, 1]) * inv
                g2 = -(s1 * A[i, 0, 2] + s2 * A[i, 1, 2] - val * c[i, 2]) * inv
                gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                if gn == 0.0:
                    continue
                G[k, 0] = g0 / gn
                G[k, 1] = g1 / gn
                G[k, 2] = g2 / gn
                k += 1
        if k == 0:
            break
        mn, m0, m1, m2 = meb_center(G, k)
        if POLISH and (mn <= tol_center or steps == next_polish):
            # the band's pieces hold the origin in their hull, or a scheduled
            # try: solve the KKT system of the largest pieces
            next_polish = 2 * max(steps, 1)
            f_kkt, n_newton = kkt_polish(A, b, c, d, n, x, norm, f, max(eps, POLISH_BAND))
            polish_steps += n_newton
            if f_kkt == f_kkt:  # not nan: a verified optimum
                return f_kkt, steps + polish_steps
        if mn <= tol_center:
            if eps <= eps_min:
                break
            eps = max(eps * 0.1, eps_min)
            continue
        d0 = m0 / mn
        d1 = m1 / mn
        d2 = m2 / mn
        for i in range(n):
            u1[i, 0] = A[i, 0, 0] * d0 + A[i, 0, 1] * d1 + A[i, 0, 2] * d2
            u1[i, 1] = A[i, 1, 0] * d0 + A[i, 1, 1] * d1 + A[i, 1, 2] * d2
            w[i] = c[i, 0] * d0 + c[i, 1] * d1 + c[i, 2] * d2
        alpha, f_new, _ = line_search(
            u0, u1, z, w, n, norm, alpha_hint, LS_REL_TOL, LS_MAX_ITER
        )
        if not (f_new < f * (1.0 - 1e-14)) or alpha <= 0.0:
            if eps <= eps_min:
                break
            eps = max(eps * 0.1, eps_min)
            continue
        x[0] += alpha * d0
        x[1] += alpha * d1
        x[2] += alpha * d2
        alpha_hint = alpha
        f = f_new
        steps += 1
        if steps >= 4:
            # PARTAN: search along x_k - x_{k-2}, the valley the MEB steps zigzag in
            # (from step 4: most sub-problems end in the KKT polish at step 2 or 4)
            v0 = x[0] - p20
            v1 = x[1] - p21
            v2 = x[2] - p22
            vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            if vn > 0.0:
                v0 /= vn
                v1 /= vn
                v2 /= vn
                for i in range(n):
                    u0[i, 0] = A[i, 0, 0] * x[0] + A[i, 0, 1] * x[1] + A[i, 0, 2] * x[2] + b[i, 0]
                    u0[i, 1] = A[i, 1, 0] * x[0] + A[i, 1, 1] * x[1] + A[i, 1, 2] * x[2] + b[i, 1]
                    z[i] = c[i, 0] * x[0] + c[i, 1] * x[1] + c[i, 2] * x[2] + d[i]
                    u1[i, 0] = A[i, 0, 0] * v0 + A[i, 0, 1] * v1 + A[i, 0, 2] * v2
                    u1[i, 1] = A[i, 1, 0] * v0 + A[i, 1, 1] * v1 + A[i, 1, 2] * v2
                    w[i] = c[i, 0] * v0 + c[i, 1] * v1 + c[i, 2] * v2
                beta, f_acc, _ = line_search(
                    u0, u1, z, w, n, norm, vn, LS_REL_TOL, LS_MAX_ITER
                )
                if beta > 0.0 and f_acc < f:
                    x[0] += beta * v0
                    x[1] += beta * v1
                    x[2] += beta * v2
                    f = f_acc
        p20, p21, p22 = p10, p11, p12
        p10, p11, p12 = x[0], x[1], x[2]
    return f, steps + polish_steps
