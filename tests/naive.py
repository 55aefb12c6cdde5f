"""Slow, obviously-correct reference versions of the numba kernels (no numba).

Everything here is written for clarity, not speed: plain loops, brute-force
enumeration, dense scans and general-purpose optimisers.  The kernel tests in
``test_kernels.py`` compare the production kernels against these.

Norm codes follow :mod:`krot_colmap.kernels.residuals`: ``2`` (Euclidean),
``1`` (Manhattan), ``0`` (maximum norm).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.optimize import linprog, minimize

# ---------------------------------------------------------------------------
# residuals
# ---------------------------------------------------------------------------


def pnorm(v, norm):
    """``||v||_p`` of a 2-vector for the norm code (2, 1 or 0 = inf)."""
    v = np.asarray(v, dtype=np.float64)
    if norm == 2:
        return float(math.sqrt(v[0] ** 2 + v[1] ** 2))
    if norm == 1:
        return float(abs(v[0]) + abs(v[1]))
    if norm == 0:
        return float(max(abs(v[0]), abs(v[1])))
    raise ValueError(f"unknown norm code {norm!r}")


def residual(R_j, focal_j, uv_i, t_j, X_k, norm):
    """Pixel error of one observation; ``inf`` when the depth is not positive.

    ``a = R_j X_k + t_j``, ``e = || diag(fx, fy) (x_n - a[:2] / a[2]) ||_p``.
    """
    a = np.asarray(R_j) @ np.asarray(X_k) + np.asarray(t_j)
    if not a[2] > 0.0:
        return math.inf
    proj = a[:2] / a[2]
    diff = np.array([focal_j[0] * (uv_i[0] - proj[0]), focal_j[1] * (uv_i[1] - proj[1])])
    return pnorm(diff, norm)


def reprojection_errors(R, focal, uv, obs_image, obs_point, t, X, norm):
    """(n_obs,) pixel errors, one plain loop over the observations."""
    n_obs = len(uv)
    out = np.empty(n_obs)
    for i in range(n_obs):
        j = int(obs_image[i])
        k = int(obs_point[i])
        out[i] = residual(R[j], focal[j], uv[i], t[j], X[k], norm)
    return out


def piece_sign_patterns(norm):
    """All sign patterns ``(s1, s2)`` whose pieces ``s . v`` give ``||v||_p``.

    ``||v||_1 = max over (+-1, +-1)`` and ``||v||_inf = max over the four
    signed unit vectors``.  For ``p = 2`` there is one (smooth) piece, returned
    as ``None``.
    """
    if norm == 2:
        return [None]
    if norm == 1:
        return [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)]
    return [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]


def piece_value(R_j, focal_j, uv_i, t_j, X_k, signs):
    """Value of one smooth piece ``s . F (x_n - a12 / a3)`` (``signs=None``: the 2-norm)."""
    a = np.asarray(R_j) @ np.asarray(X_k) + np.asarray(t_j)
    diff = np.array([focal_j[0] * (uv_i[0] - a[0] / a[2]), focal_j[1] * (uv_i[1] - a[1] / a[2])])
    if signs is None:
        return float(np.hypot(diff[0], diff[1]))
    return float(signs[0] * diff[0] + signs[1] * diff[1])


def central_gradient(fun, x, h):
    """Central finite-difference gradient of ``fun`` at ``x`` with step ``h``."""
    x = np.asarray(x, dtype=np.float64)
    g = np.empty(x.size)
    for e in range(x.size):
        xp = x.copy()
        xm = x.copy()
        xp[e] += h
        xm[e] -= h
        g[e] = (fun(xp) - fun(xm)) / (2.0 * h)
    return g


# ---------------------------------------------------------------------------
# minimum enclosing ball / minimum-norm point
# ---------------------------------------------------------------------------


def _circumcentre(P):
    """Centre of the smallest sphere through the rows of ``P`` with the centre in
    their affine hull, or ``None`` when the rows are affinely dependent."""
    P = np.asarray(P, dtype=np.float64)
    s = P.shape[0]
    if s == 1:
        return P[0].copy()
    p0 = P[0]
    D = P[1:] - p0  # (s-1, dim)
    # centre c = p0 + D^T mu with ||c - p_i|| = ||c - p0||:  2 D (c - p0) = |D_i|^2
    M = 2.0 * D @ D.T
    rhs = np.sum(D * D, axis=1)
    if np.linalg.matrix_rank(M, tol=1e-10 * max(np.abs(M).max(), 1e-300)) < s - 1:
        return None
    mu = np.linalg.solve(M, rhs)
    return p0 + D.T @ mu


def meb_center_bruteforce(G, tol=1e-10):
    """Centre of the minimum enclosing ball of the rows of ``G`` (k, 3).

    Enumerates every subset of 1 to 4 points, takes the smallest ball through
    them with the centre in their affine hull, keeps the balls that enclose all
    points, and returns the centre of the smallest.  The MEB is unique and is
    such a ball for its (at most four, affinely independent) support points.
    Knows nothing about unit vectors or min-norm points.
    """
    G = np.asarray(G, dtype=np.float64)
    k = G.shape[0]
    best_r = math.inf
    best_c = None
    for s in range(1, min(4, k) + 1):
        for sub in itertools.combinations(range(k), s):
            c = _circumcentre(G[list(sub)])
            if c is None:
                continue
            r = float(np.linalg.norm(G[sub[0]] - c))
            if np.all(np.linalg.norm(G - c, axis=1) <= r + tol) and r < best_r:
                best_r = r
                best_c = c
    return best_c


def _affine_min_norm(V):
    """Affine weights (sum 1) of the min-norm point of the affine hull of the rows
    of ``V``; ``None`` when the rows are affinely dependent."""
    s = V.shape[0]
    gram = V @ V.T
    K = np.zeros((s + 1, s + 1))
    K[:s, :s] = gram
    K[:s, s] = 1.0
    K[s, :s] = 1.0
    rhs = np.zeros(s + 1)
    rhs[s] = 1.0
    # affinely independent  <=>  the differences to the first row are independent
    D = V[1:] - V[0]
    if s > 1 and np.linalg.matrix_rank(D, tol=1e-10 * max(np.abs(V).max(), 1e-300)) < s - 1:
        return None
    sol = np.linalg.solve(K, rhs)
    return sol[:s]


def min_norm_point_bruteforce(V):
    """Point of minimum norm in the convex hull of the rows of ``V`` (k, D).

    Exact enumeration: the min-norm point lies in the relative interior of a
    face spanned by at most ``D + 1`` affinely independent rows, where it is the
    affine min-norm point with non-negative weights.  Returns ``(point, norm)``.
    """
    V = np.asarray(V, dtype=np.float64)
    k, dim = V.shape
    best_n = math.inf
    best_p = None
    for s in range(1, min(k, dim + 1) + 1):
        for sub in itertools.combinations(range(k), s):
            lam = _affine_min_norm(V[list(sub)])
            if lam is None or np.any(lam < -1e-12):
                continue
            p = V[list(sub)].T @ lam
            n = float(np.linalg.norm(p))
            if n < best_n:
                best_n = n
                best_p = p
    return best_p, best_n


def min_norm_point_slsqp(V, starts=8, seed=0):
    """Same as :func:`min_norm_point_bruteforce` by SLSQP over the simplex
    (several starts); an independent check for the enumeration."""
    V = np.asarray(V, dtype=np.float64)
    k = V.shape[0]
    rng = np.random.default_rng(seed)
    best = None
    for s in range(starts):
        w0 = np.full(k, 1.0 / k) if s == 0 else rng.dirichlet(np.ones(k))
        res = minimize(
            lambda w: float(np.sum((V.T @ w) ** 2)),
            w0,
            jac=lambda w: 2.0 * V @ (V.T @ w),
            method="SLSQP",
            bounds=[(0.0, 1.0)] * k,
            constraints=[{"type": "eq", "fun": lambda w: np.sum(w) - 1.0}],
            options={"ftol": 1e-16, "maxiter": 1000},
        )
        if best is None or res.fun < best.fun:
            best = res
    p = V.T @ best.x
    return p, float(np.linalg.norm(p))


# ---------------------------------------------------------------------------
# line search
# ---------------------------------------------------------------------------


def line_values(u0, u1, z, w, norm, alphas):
    """``f(alpha) = max_i ||u0_i + alpha u1_i||_p / (z_i + alpha w_i)`` on a grid;
    ``inf`` where a depth is not positive."""
    alphas = np.asarray(alphas, dtype=np.float64)
    v1 = u0[:, 0][None, :] + alphas[:, None] * u1[:, 0][None, :]
    v2 = u0[:, 1][None, :] + alphas[:, None] * u1[:, 1][None, :]
    den = z[None, :] + alphas[:, None] * w[None, :]
    if norm == 2:
        num = np.hypot(v1, v2)
    elif norm == 1:
        num = np.abs(v1) + np.abs(v2)
    else:
        num = np.maximum(np.abs(v1), np.abs(v2))
    with np.errstate(divide="ignore", invalid="ignore"):
        val = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), np.inf)
    return val.max(axis=1)


def alpha_limit(z, w):
    """Largest step keeping every depth positive (``inf`` when none decreases)."""
    lim = math.inf
    for zi, wi in zip(z, w, strict=True):
        if wi < 0.0:
            lim = min(lim, -zi / wi)
    return lim


def line_min_dense(u0, u1, z, w, norm, alpha_max_scan, n_grid=200_000, n_geom=20_000, rounds=4):
    """Minimum of ``f`` over ``[0, alpha_max]`` by dense scanning.

    ``alpha_max`` is the depth limit (:func:`alpha_limit`) when finite, else
    ``alpha_max_scan``.  A uniform grid of ``n_grid`` points and a geometric
    grid of ``n_geom`` points (for minima close to 0), then ``rounds`` finer
    uniform scans around the best point.  Returns ``(alpha, f)``, ``f`` being
    the value at ``alpha`` (so ``f`` is attained: an upper bound on the minimum).
    """
    u0 = np.asarray(u0, dtype=np.float64)
    u1 = np.asarray(u1, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    amax = alpha_limit(z, w)
    if not math.isfinite(amax):
        amax = float(alpha_max_scan)
    grid = np.concatenate(
        [
            np.linspace(0.0, amax, n_grid),
            np.geomspace(amax * 1e-12, amax, n_geom),
        ]
    )
    f = line_values(u0, u1, z, w, norm, grid)
    b = int(np.argmin(f))
    a_best, f_best = float(grid[b]), float(f[b])
    # neighbourhood: the nearest grid points on either side
    srt = np.sort(grid)
    pos = int(np.searchsorted(srt, a_best))
    lo = float(srt[max(pos - 2, 0)])
    hi = float(srt[min(pos + 2, len(srt) - 1)])
    for _ in range(rounds):
        fine = np.linspace(lo, hi, 20_001)
        ff = line_values(u0, u1, z, w, norm, fine)
        b = int(np.argmin(ff))
        if ff[b] <= f_best:
            a_best, f_best = float(fine[b]), float(ff[b])
        step = fine[1] - fine[0]
        lo = max(a_best - 2 * step, 0.0)
        hi = min(a_best + 2 * step, amax)
    return a_best, f_best


# ---------------------------------------------------------------------------
# 3-variable sub-problem  min_x max_i ||A_i x + b_i||_p / (c_i . x + d_i)
# ---------------------------------------------------------------------------


def subproblem_values(A, b, c, d, norm, x):
    """(n,) residuals ``||A_i x + b_i||_p / (c_i . x + d_i)`` by a plain loop;
    ``inf`` where the depth is not positive."""
    n = len(d)
    out = np.empty(n)
    for i in range(n):
        den = float(c[i] @ x + d[i])
        out[i] = pnorm(A[i] @ x + b[i], norm) / den if den > 0.0 else math.inf
    return out


def subproblem_max(A, b, c, d, norm, x):
    """``max_i`` of :func:`subproblem_values`."""
    return float(subproblem_values(A, b, c, d, norm, x).max())


def _piece_directions(norm, n_dirs=128):
    """Rows ``s`` with ``max_s s . v``: exactly ``||v||_p`` for ``p`` = 1, inf; for
    ``p = 2`` the inscribed polygonal norm ``<= ||v||_2`` (``n_dirs`` directions),
    which is at least ``cos(pi / n_dirs) ||v||_2``."""
    if norm == 2:
        th = 2.0 * np.pi * np.arange(n_dirs) / n_dirs
        return np.stack([np.cos(th), np.sin(th)], axis=1)
    return np.asarray(piece_sign_patterns(norm), dtype=np.float64)


def _level_feasible(A, b, c, d, S, gamma, depth_min):
    """Is there an ``x`` with ``s . (A_i x + b_i) <= gamma (c_i . x + d_i)`` for
    every row ``s`` of ``S`` and every ``i``, and ``c_i . x + d_i >= depth_min``?
    A linear program (HiGHS).  Returns ``(feasible, x)``."""
    rows = []
    rhs = []
    for i in range(len(d)):
        for s in S:
            rows.append(s @ A[i] - gamma * c[i])
            rhs.append(gamma * d[i] - s @ b[i])
        rows.append(-c[i])
        rhs.append(d[i] - depth_min)
    res = linprog(
        np.zeros(3),
        A_ub=np.asarray(rows),
        b_ub=np.asarray(rhs),
        bounds=[(None, None)] * 3,
        method="highs",
    )
    return res.status == 0, (res.x if res.status == 0 else None)


def _level_bisection(A, b, c, d, S, x0, rel_tol):
    """Bisection on the level ``gamma`` of ``max_i max_s s.(A_i x + b_i) / z_i``
    (its sub-level sets are polyhedra).  Returns ``(lo, x_hi)``: no ``x`` reaches
    a level below ``lo`` (up to the LP tolerances), ``x_hi`` reaches ``lo (1 + rel_tol)``."""
    z0 = c @ x0 + d
    depth_min = 1e-9 * float(np.min(z0))
    hi = float(np.max(((A @ x0 + b) @ S.T).max(axis=1) / z0))
    x_hi = np.array(x0, dtype=np.float64)
    lo = 0.0
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        ok, x = _level_feasible(A, b, c, d, S, mid, depth_min)
        if ok:
            hi = mid
            x_hi = x
        else:
            lo = mid
    return lo, x_hi


def _polish_slsqp(A, b, c, d, norm, x_start):
    """Epigraph form ``min gamma  s.t.  gamma^2 z_i^2 >= ||u_i||_2^2, z_i > 0``
    (smooth) by SLSQP from ``x_start``, then Nelder-Mead on the max itself."""
    x_start = np.asarray(x_start, dtype=np.float64)
    best_f = subproblem_max(A, b, c, d, norm, x_start)
    best_x = x_start.copy()
    zscale = float(np.median(np.abs(c @ x_start + d)))
    xscale = max(float(np.linalg.norm(x_start)), 1.0)

    def cons(v):
        x, g = v[:3], v[3]
        u = A @ x + b
        z = c @ x + d
        return np.concatenate([(g * z) ** 2 - np.sum(u * u, axis=1), z - 1e-6 * zscale, [g]])

    res = minimize(
        lambda v: v[3],
        np.concatenate([x_start, [best_f]]),
        jac=lambda v: np.array([0.0, 0.0, 0.0, 1.0]),
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": cons}],
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    x = res.x[:3]
    if np.all(c @ x + d > 0):
        f = subproblem_max(A, b, c, d, norm, x)
        if f < best_f:
            best_f, best_x = f, x.copy()
    res = minimize(
        lambda x: subproblem_max(A, b, c, d, norm, x),
        best_x,
        method="Nelder-Mead",
        options={"xatol": 1e-12 * xscale, "fatol": 1e-13 * best_f, "maxiter": 1500},
    )
    if res.fun < best_f:
        best_f, best_x = float(res.fun), res.x.copy()
    return best_f, best_x


def subproblem_min(A, b, c, d, norm, x0):
    """Minimax of a 3-variable sub-problem by a slow but reliable method.

    ``min_x max_i ||A_i x + b_i||_p / (c_i . x + d_i)`` with positive depths.
    ``p`` = 1, inf: the residuals are maxima of linear-fractional pieces, so
    bisection on the level with an LP feasibility test is exact.  ``p = 2``: the
    same bisection with the inscribed 128-gon norm (a certified lower bound,
    within a factor ``cos(pi / 128)`` of the optimum), then SLSQP on the smooth
    epigraph form and Nelder-Mead from that point.  ``x0``: any point with
    positive depths.

    Returns
    -------
    (f_min, x_min, lower) : the least max found, where, and a certified lower
        bound on the optimum (up to LP tolerances).
    """
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    x0 = np.asarray(x0, dtype=np.float64)
    S = _piece_directions(norm)
    lower, x_lp = _level_bisection(A, b, c, d, S, x0, 1e-9 if norm != 2 else 1e-7)
    f_lp = subproblem_max(A, b, c, d, norm, x_lp)
    if norm != 2:
        return f_lp, x_lp, lower
    f_min, x_min = _polish_slsqp(A, b, c, d, norm, x_lp)
    if f_lp < f_min:
        f_min, x_min = f_lp, x_lp
    return f_min, x_min, lower
