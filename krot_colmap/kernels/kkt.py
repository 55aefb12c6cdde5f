"""Active-set Newton polish of one 3-variable sub-problem (after FDM).

FDM is a first-order method: near the optimum it zigzags between the active
pieces and needs tens of steps to pin the optimum down to ``eps_min``.  Once it
has found the active pieces (their MEB centre is the origin), the optimum is
the solution of the KKT system of those pieces,

    sum_k lam_k grad r_k(x) = 0,   r_k(x) = gamma,   sum_k lam_k = 1,

``4 + m`` equations in ``(x, gamma, lam)`` for ``m <= 4`` pieces, which Newton's
method solves in a few steps.  The active set changes as soon as an iterate
shows it wrong (a clearly negative multiplier leaves, a piece above gamma
joins), and a Newton step that grows instead of shrinking ends the try, as does
a ``gamma`` outside ``[0, 2 f]`` (the optimum lies in ``[0, f]``, ``f`` the max at
the start: on Tower's triangulations this halved the Newton steps of failed
tries).  The result is accepted only if every multiplier
is non-negative, every other piece lies below ``gamma`` and the max did not
rise: then ``x`` is a KKT point of the max of pseudo-convex pieces, hence its
global minimum.  Otherwise the caller goes on with FDM.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .residuals import SURELY_BELOW, num_pieces, piece_signs

MAX_ACTIVE = 4
NEWTON_MAX_ITER = 12
# a Newton step shorter than STEP_TOL (relative to 1 + |x|) means converged;
# so does one whose successor, predicted from the quadratic rate, is that short
STEP_TOL = 1e-12
# a step over DIVERGE times the last on the same active set: Newton diverges
DIVERGE = 2.0
# before convergence a multiplier below -EARLY_DROP drops its piece, and once
# the step is under ADD_BAND (relative) a piece above gamma joins the set
EARLY_DROP = 1e-2
ADD_BAND = 1e-4


@jit
def row_at(A, b, c, d, i, x0, x1, x2):
    """Numerator ``u = A_i x + b_i`` (two entries) and depth ``z = c_i . x + d_i`` of row ``i``
    at ``x = (x0, x1, x2)``."""
    u0 = A[i, 0, 0] * x0 + A[i, 0, 1] * x1 + A[i, 0, 2] * x2 + b[i, 0]
    u1 = A[i, 1, 0] * x0 + A[i, 1, 1] * x1 + A[i, 1, 2] * x2 + b[i, 1]
    z = c[i, 0] * x0 + c[i, 1] * x1 + c[i, 2] * x2 + d[i]
    return u0, u1, z


@jit
def _piece_parts(A, b, c, d, x, norm, i, q):
    """Value ``r`` of piece ``(i, q)`` at ``x`` and what its derivatives need:
    ``(r, s1, s2, nu, z)`` with ``nu = s . u``.  ``r`` is ``inf`` behind the
    camera and ``-inf`` where the piece is not smooth (``u = 0``, 2-norm)."""
    u0, u1, z = row_at(A, b, c, d, i, x[0], x[1], x[2])
    if z <= 0.0:
        return np.inf, 0.0, 0.0, 0.0, z
    if norm == 2:
        nu = math.sqrt(u0 * u0 + u1 * u1)
        if nu == 0.0:
            return -np.inf, 0.0, 0.0, 0.0, z
        s1 = u0 / nu
        s2 = u1 / nu
    else:
        s1, s2 = piece_signs(norm, q)
        nu = s1 * u0 + s2 * u1
    return nu / z, s1, s2, nu, z


@jit
def _piece(A, b, c, d, x, norm, i, q, g, H):
    """Value of piece ``(i, q)`` at ``x``; its gradient ``g`` (3,) and Hessian ``H`` (3, 3).

    ``r = n(u) / z`` with ``u = A_i x + b_i``, ``z = c_i . x + d_i``:
    ``grad r = (A^T s - r c) / z`` and
    ``hess r = hess n / z - (grad r c^T + c grad r^T) / z``, where
    ``hess n = A^T (I - s s^T) A / ||u||`` for the 2-norm and 0 for the
    linear pieces of the 1- and max-norms.  Returns ``-inf`` where the piece is
    not smooth (``u = 0``) and ``inf`` behind the camera.
    """
    r, s1, s2, nu, z = _piece_parts(A, b, c, d, x, norm, i, q)
    if not (r > -np.inf and r < np.inf):
        return r
    iz = 1.0 / z
    for a in range(3):
        g[a] = (s1 * A[i, 0, a] + s2 * A[i, 1, a] - r * c[i, a]) * iz
    for a in range(3):
        for e in range(3):
            H[a, e] = -(g[a] * c[i, e] + c[i, a] * g[e]) * iz
    if norm == 2:
        # A^T (I - s s^T) A = w w^T with w = A^T (-s2, s1) (the 2x2 projector's rank 1)
        inz = iz / nu
        for a in range(3):
            wa = -s2 * A[i, 0, a] + s1 * A[i, 1, a]
            for e in range(3):
                we = -s2 * A[i, 0, e] + s1 * A[i, 1, e]
                H[a, e] += wa * we * inz
    return r


@jit
def _solve_small(M, v, N):
    """Solve ``M[:N, :N] y = v[:N]`` in place (``v`` becomes ``y``); False if singular."""
    for col in range(N):
        piv = col
        big = abs(M[col, col])
        for row in range(col + 1, N):
            if abs(M[row, col]) > big:
                big = abs(M[row, col])
                piv = row
        if not big > 1e-300:
            return False
        if piv != col:
            for e in range(N):
                tmp = M[col, e]
                M[col, e] = M[piv, e]
                M[piv, e] = tmp
            tmp = v[col]
            v[col] = v[piv]
            v[piv] = tmp
        for row in range(col + 1, N):
            fac = M[row, col] / M[col, col]
            if fac != 0.0:
                for e in range(col, N):
                    M[row, e] -= fac * M[col, e]
                v[row] -= fac * v[col]
    for col in range(N - 1, -1, -1):
        s = v[col]
        for e in range(col + 1, N):
            s -= M[col, e] * v[e]
        v[col] = s / M[col, col]
    return True


@jit
def _below(A, b, c, d, x, i, lim):
    """Whether row ``i``'s 2-norm residual at ``x`` is surely below ``lim > 0``
    (its square against ``(lim z)^2``, with a margin for rounding; False behind the camera)."""
    u0, u1, z = row_at(A, b, c, d, i, x[0], x[1], x[2])
    if not z > 0.0:
        return False
    e = lim * z
    return u0 * u0 + u1 * u1 < e * e * SURELY_BELOW


@jit
def _max_outside(A, b, c, d, n, x, norm, act, m, P):
    """The pieces at ``x`` against the active set ``act[:m]``.

    Returns ``(f_all, f_in_min, f_out, arg)``: the max over every piece, the
    min over the active ones, the max over the others and the piece attaining
    it (index ``i * P + q``, -1 if none).
    """
    f_all = -np.inf
    f_in_min = np.inf
    f_out = -np.inf
    arg = -1
    for i in range(n):
        for q in range(P):
            inside = False
            for k in range(m):
                inside = inside or act[k] == i * P + q
            if not inside and norm == 2 and f_out > 0.0 and _below(A, b, c, d, x, i, f_out):
                continue  # below the others' max so far: changes none of the three
            v = _piece_parts(A, b, c, d, x, norm, i, q)[0]
            f_all = max(f_all, v)
            if inside:
                f_in_min = min(f_in_min, v)
            elif v > f_out:
                f_out = v
                arg = i * P + q
    return f_all, f_in_min, f_out, arg


@jit
def _add(act, lam, m, piece):
    """Append ``piece`` to the active set ``act[:m]`` with multiplier 0; returns the new size."""
    act[m] = piece
    lam[m] = 0.0
    return m + 1


@jit
def _drop(act, lam, m, k):
    """Remove entry ``k`` of the active set ``act[:m]``, renormalise the
    multipliers to sum 1; returns the new size."""
    for e in range(k, m - 1):
        act[e] = act[e + 1]
        lam[e] = lam[e + 1]
    m -= 1
    s = 0.0
    for e in range(m):
        s += lam[e]
    for e in range(m):
        lam[e] /= s
    return m


@jit
def kkt_polish(A, b, c, d, n, x, norm, f, band):
    """Newton on the KKT system of the pieces within ``band`` of the max.

    Parameters
    ----------
    A : (>= n, 2, 3), b : (>= n, 2), c : (>= n, 3), d : (>= n,) float64: the
        sub-problem (as in :func:`krot_colmap.kernels.fdm.fdm_solve`).
    n : int number of residuals.
    x : (3,) float64 current point with max ``f``; overwritten on success only.
    norm : int norm code.
    f : float, the max at ``x``.
    band : float, pieces with value >= ``f * (1 - band)`` start as the active set.

    Returns
    -------
    (f_new, newton_steps) : the verified max at the new ``x``, or ``nan`` when
    the polish failed (``x`` unchanged), and the Newton steps taken.
    """
    P = num_pieces(norm)
    # every float array in one allocation (the polish runs once or twice per
    # sub-problem, and an allocation costs about as much as a Newton step's solve)
    na = MAX_ACTIVE
    nm = 4 + MAX_ACTIVE
    ws = np.empty(12 + 3 + 6 * na + nm * nm + nm)
    g = ws[0:3]
    H = ws[3:12].reshape((3, 3))
    xn = ws[12:15]
    o = 15
    val = ws[o : o + na]
    lam = ws[o + na : o + 2 * na]
    r = ws[o + 2 * na : o + 3 * na]
    G = ws[o + 3 * na : o + 6 * na].reshape((na, 3))
    o += 6 * na
    M = ws[o : o + nm * nm].reshape((nm, nm))
    v = ws[o + nm * nm : o + nm * nm + nm]
    # active set: the (at most MAX_ACTIVE) largest pieces within the band
    act = np.full(MAX_ACTIVE, -1, dtype=np.int64)
    val[:] = -np.inf
    thresh = f * (1.0 - band)
    for i in range(n):
        if norm == 2 and _below(A, b, c, d, x, i, max(thresh, val[MAX_ACTIVE - 1])):
            continue
        for q in range(P):
            pv = _piece_parts(A, b, c, d, x, norm, i, q)[0]
            if pv < thresh or pv <= val[MAX_ACTIVE - 1]:
                continue
            pos = MAX_ACTIVE - 1
            while pos > 0 and val[pos - 1] < pv:
                act[pos] = act[pos - 1]
                val[pos] = val[pos - 1]
                pos -= 1
            act[pos] = i * P + q
            val[pos] = pv
    m = 0
    while m < MAX_ACTIVE and act[m] >= 0:
        m += 1
    if m < 2:
        return np.nan, 0
    xn[0] = x[0]
    xn[1] = x[1]
    xn[2] = x[2]
    gam = val[0]
    lam[:] = 1.0 / m
    steps = 0
    prev = np.inf  # last step length on the current active set
    while steps < NEWTON_MAX_ITER:
        N = 4 + m
        for e in range(N):
            for e2 in range(N):
                M[e, e2] = 0.0
        for e in range(3):
            v[e] = 0.0
        for k in range(m):
            rk = _piece(A, b, c, d, xn, norm, act[k] // P, act[k] % P, g, H)
            if not (rk > -np.inf and rk < np.inf):
                return np.nan, steps
            r[k] = rk
            for a in range(3):
                G[k, a] = g[a]
                v[a] -= lam[k] * g[a]
                for e in range(3):
                    M[a, e] += lam[k] * H[a, e]
        for k in range(m):
            for a in range(3):
                M[a, 4 + k] = G[k, a]
                M[4 + k, a] = G[k, a]
            M[4 + k, 3] = -1.0
            v[4 + k] = gam - r[k]
        # row 3: sum of multiplier changes keeps sum(lam) = 1
        s = 0.0
        for k in range(m):
            M[3, 4 + k] = 1.0
            s += lam[k]
        v[3] = 1.0 - s
        if not _solve_small(M, v, N):
            return np.nan, steps
        step = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        steps += 1
        if step > DIVERGE * prev:
            # moving away instead of converging: no KKT point of this set near here
            return np.nan, steps
        # Newton's next step, predicted from the quadratic rate of the last two
        nxt = step * step * step / (prev * prev) if prev < np.inf else np.inf
        prev = step
        for a in range(3):
            xn[a] += v[a]
        gam += v[3]
        if not (0.0 <= gam <= 2.0 * f):
            # the max of the pieces at the optimum lies in [0, f]: far out of it, Newton is lost
            return np.nan, steps
        for k in range(m):
            lam[k] += v[4 + k]
        worst = 0
        for k in range(1, m):
            if lam[k] < lam[worst]:
                worst = k
        scale = 1.0 + math.sqrt(xn[0] * xn[0] + xn[1] * xn[1] + xn[2] * xn[2])
        if step > STEP_TOL * scale and not (step < 1e-6 * scale and nxt <= STEP_TOL * scale):
            # not converged yet; the active set changes as soon as the iterate
            # shows it wrong: a clearly negative multiplier leaves, a piece
            # above gamma joins
            if m > 2 and lam[worst] < -EARLY_DROP:
                m = _drop(act, lam, m, worst)
                prev = np.inf
            elif m < MAX_ACTIVE and step <= ADD_BAND * scale:
                f_all, f_in, f_out, arg = _max_outside(A, b, c, d, n, xn, norm, act, m, P)
                if f_out > gam * (1.0 + 1e-9):
                    m = _add(act, lam, m, arg)
                    prev = np.inf
            continue
        f_all, f_in, f_out, arg = _max_outside(A, b, c, d, n, xn, norm, act, m, P)
        if step > STEP_TOL * scale and not (f_in >= gam * (1.0 - 1e-10) and f_all <= gam * (1.0 + 1e-10)):
            # predicted converged, but the pieces do not meet at gamma yet
            continue
        # converged on this active set: multipliers must be non-negative
        if lam[worst] < -1e-12:
            if m <= 2:
                return np.nan, steps
            m = _drop(act, lam, m, worst)
            prev = np.inf
            continue
        # every other piece must lie below gamma
        if f_out > gam * (1.0 + 1e-12):
            if m == MAX_ACTIVE:
                return np.nan, steps
            m = _add(act, lam, m, arg)
            prev = np.inf
            continue
        if not f_all <= f:
            # no lower than the start: the start was the optimum to rounding
            return (f, steps) if f_all <= f * (1.0 + 1e-12) else (np.nan, steps)
        x[0] = xn[0]
        x[1] = xn[1]
        x[2] = xn[2]
        return f_all, steps
    return np.nan, steps
