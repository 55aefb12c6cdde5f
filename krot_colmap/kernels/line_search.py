"""Exact step length along a descent direction for the max of the pieces.

Along ``x + alpha d`` every residual reads ``||u0 + alpha u1||_p / (z + alpha w)``
(the seed paper's eq. 28).  Each piece is quasi-convex in ``alpha``, so their
maximum ``f(alpha)`` is unimodal on the interval where every depth
``z + alpha w`` stays positive.  We bracket the minimum by the sign of the
slope of the maximal piece (one evaluation per trial, not three as in the
paper's Algorithm 4), then use the piecewise structure: the minimum of ``f``
in the bracket ``[lo, hi]`` is either the crossing of the maximal piece at
``lo`` (decreasing) with the maximal piece at ``hi`` (increasing), or the
minimum of one of them.  That candidate is found from the two pieces alone
(safeguarded Newton on their difference, or secant on a slope), and the
minimum of the pair bounds ``f`` from below on the bracket; one full
evaluation there either meets the bound (done: the exact minimum) or names a
new maximal piece that replaces one end.  Typically two or three full
evaluations after bracketing, against about thirty for bisection to 1e-10.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .residuals import SURELY_BELOW, num_pieces, piece_signs


@jit
def max_along(u0, u1, z, w, n, norm, alpha):
    """Value and right slope of ``f(alpha) = max_i piece_i(alpha)``.

    Parameters
    ----------
    u0, u1 : (>= n, 2) float64 numerator at ``alpha = 0`` and its change.
    z, w : (>= n,) float64 depth at ``alpha = 0`` and its change.
    n : int number of residuals.  norm : int norm code.  alpha : float.

    Returns
    -------
    (f, slope) : floats; ``(inf, inf)`` when a depth is not positive.
    """
    fmax, smax, _, _ = _max_piece(u0, u1, z, w, n, norm, alpha)
    return fmax, smax


@jit
def _max_piece(u0, u1, z, w, n, norm, alpha):
    """Like :func:`max_along`, plus the maximal piece ``(i, q)``."""
    return max_piece_in(u0, u1, z, w, 0, n, norm, alpha)


@jit
def max_piece_in(u0, u1, z, w, start, stop, norm, alpha):
    """:func:`_max_piece` over the residuals ``start <= i < stop``; ties go to
    the larger slope, then to the first piece."""
    fmax = -np.inf
    smax = 0.0
    imax = -1
    qmax = 0
    P = num_pieces(norm)
    for i in range(start, stop):
        den = z[i] + alpha * w[i]
        if den <= 0.0:
            return np.inf, np.inf, -1, 0
        if norm == 2 and fmax > 0.0:
            # no square root or division where the squared numerator is surely below
            # (fmax den)^2: that piece cannot be the maximal one (Tower triangulations:
            # 2.5 % less time)
            v1 = u0[i, 0] + alpha * u1[i, 0]
            v2 = u0[i, 1] + alpha * u1[i, 1]
            lim = fmax * den
            if v1 * v1 + v2 * v2 < lim * lim * SURELY_BELOW:
                continue
        for q in range(P):
            # the value first, and the slope (two more divisions) only where the piece
            # can be the maximal one: the numbers of :func:`_piece` where they are used
            val = _piece_value(u0, u1, norm, i, q, alpha, den)
            if val >= fmax:
                slope = _piece_slope(u0, u1, w, norm, i, q, alpha, den, val)
                if val > fmax or slope > smax:
                    fmax = val
                    smax = slope
                    imax = i
                    qmax = q
    return fmax, smax, imax, qmax


@jit
def _piece_value(u0, u1, norm, i, q, alpha, den):
    """The value of piece ``(i, q)`` at ``alpha`` (``den``: its depth there, positive)."""
    v1 = u0[i, 0] + alpha * u1[i, 0]
    v2 = u0[i, 1] + alpha * u1[i, 1]
    if norm == 2:
        return math.sqrt(v1 * v1 + v2 * v2) / den
    s1, s2 = piece_signs(norm, q)
    return (s1 * v1 + s2 * v2) / den


@jit
def _piece_slope(u0, u1, w, norm, i, q, alpha, den, val):
    """The slope of piece ``(i, q)`` at ``alpha``, given its depth ``den`` and value ``val`` there."""
    if norm == 2:
        v1 = u0[i, 0] + alpha * u1[i, 0]
        v2 = u0[i, 1] + alpha * u1[i, 1]
        nv = math.sqrt(v1 * v1 + v2 * v2)
        if nv > 0.0:
            dnum = (v1 * u1[i, 0] + v2 * u1[i, 1]) / nv
        else:
            dnum = math.sqrt(u1[i, 0] ** 2 + u1[i, 1] ** 2)
    else:
        s1, s2 = piece_signs(norm, q)
        dnum = s1 * u1[i, 0] + s2 * u1[i, 1]
    return (dnum - val * w[i]) / den


@jit
def _piece(u0, u1, z, w, norm, i, q, alpha):
    """Value and slope of piece ``(i, q)`` at ``alpha`` (its depth must be positive)."""
    den = z[i] + alpha * w[i]
    val = _piece_value(u0, u1, norm, i, q, alpha, den)
    return val, _piece_slope(u0, u1, w, norm, i, q, alpha, den, val)


@jit
def _crossing(u0, u1, z, w, norm, ia, qa, ib, qb, lo, hi, rel_tol):
    """Root of ``piece_a - piece_b`` in ``[lo, hi]`` (a above b at lo, below at hi).

    Safeguarded Newton on the difference; only the two pieces are evaluated.
    """
    a, b = lo, hi
    x = 0.5 * (lo + hi)
    for _ in range(100):
        va, sa = _piece(u0, u1, z, w, norm, ia, qa, x)
        vb, sb = _piece(u0, u1, z, w, norm, ib, qb, x)
        h = va - vb
        if h > 0.0:
            a = x
        else:
            b = x
        dh = sa - sb
        xn = x - h / dh if dh < 0.0 else 0.5 * (a + b)
        if not (a < xn < b):
            xn = 0.5 * (a + b)
        if abs(xn - x) <= rel_tol * abs(xn) or b - a <= rel_tol * b:
            return xn
        x = xn
    return x


@jit
def _stationary(u0, u1, z, w, norm, i, q, lo, hi, rel_tol):
    """Minimiser of piece ``(i, q)`` in ``[lo, hi]`` (slope < 0 at lo, > 0 at hi): bisection
    with secant steps on its slope."""
    a, b = lo, hi
    _, sa = _piece(u0, u1, z, w, norm, i, q, a)
    _, sb = _piece(u0, u1, z, w, norm, i, q, b)
    x = 0.5 * (a + b)
    for _ in range(200):
        if b - a <= rel_tol * b:
            break
        x = a - sa * (b - a) / (sb - sa) if sb > sa else 0.5 * (a + b)
        if not (a < x < b) or (x - a) < 0.01 * (b - a) or (b - x) < 0.01 * (b - a):
            x = 0.5 * (a + b)
        _, sx = _piece(u0, u1, z, w, norm, i, q, x)
        if sx < 0.0:
            a, sa = x, sx
        else:
            b, sb = x, sx
    return x


@jit
def depth_limit(z, w, n):
    """The largest step keeping every depth ``z + alpha w`` positive (``inf`` if none falls)."""
    alpha_max = np.inf
    for i in range(n):
        # the division only where its quotient can be below the least so far (the
        # margin covers the rounding of the product): the same minimum
        if w[i] < 0.0 and z[i] <= alpha_max * (-w[i]) * (1.0 + 1e-12):
            alpha_max = min(alpha_max, -z[i] / w[i])
    return alpha_max


@jit
def line_search(u0, u1, z, w, n, norm, alpha_hint, rel_tol, max_iter):
    """Minimise ``f(alpha)`` over ``alpha >= 0`` (see :func:`max_along`).

    Parameters
    ----------
    u0, u1, z, w, n, norm : as in :func:`max_along`.
    alpha_hint : float, a first trial step (<= 0: a first-order guess).
    rel_tol : float, stop when the bracket is this narrow relative to its end.
    max_iter : int, cap on evaluations after bracketing.

    Returns
    -------
    (alpha, f_alpha, evaluations)
    """
    f0, s0, ia, qa = _max_piece(u0, u1, z, w, n, norm, 0.0)
    evals = 1
    if not (s0 < 0.0) or f0 <= 0.0:
        return 0.0, f0, evals
    alpha_max = depth_limit(z, w, n)
    hi = alpha_hint if alpha_hint > 0.0 else f0 / (-s0)
    if hi >= alpha_max:
        hi = 0.5 * alpha_max
    lo, flo = 0.0, f0
    fhi, shi, ib, qb = _max_piece(u0, u1, z, w, n, norm, hi)
    evals += 1
    for _ in range(200):
        if shi >= 0.0:
            break
        lo, flo, ia, qa = hi, fhi, ib, qb
        if alpha_max == np.inf:
            hi = 2.0 * hi
        else:
            hi = lo + 0.5 * (alpha_max - lo)
        if hi == lo:
            break
        fhi, shi, ib, qb = _max_piece(u0, u1, z, w, n, norm, hi)
        evals += 1
    if shi < 0.0:
        # slope never turned: the best is as far as we went
        if fhi < flo:
            return hi, fhi, evals
        return lo, flo, evals
    best_a, best_f = lo, flo
    if fhi < best_f:
        best_a, best_f = hi, fhi
    best_a, best_f, more = refine(u0, u1, z, w, n, norm, lo, hi, ia, qa, ib, qb, best_a, best_f,
                                  rel_tol, max_iter)  # fmt: skip
    return best_a, best_f, evals + more


@jit
def pair_minimum(u0, u1, z, w, norm, ia, qa, ib, qb, lo, hi, rel_tol):
    """The next candidate of :func:`refine`: where ``max(piece a, piece b)`` is least
    on ``[lo, hi]``, and that value (a lower bound of ``f`` there).  The same
    computation as inside :func:`refine`, which keeps its own copy inline (the
    triangulation kernel's hot path: calling this from it read 1-2 % slower, also
    with numba's IR inlining); used by the parallel refinement of
    :mod:`wide_line_search`.

    Piece ``a`` is maximal at ``lo`` (decreasing), piece ``b`` at ``hi``
    (increasing).  Returns ``(alpha, value)``; ``(midpoint, -inf)`` when the
    candidate falls outside the open bracket.
    """
    if ia == ib and qa == qb:
        ac = _stationary(u0, u1, z, w, norm, ia, qa, lo, hi, rel_tol)
        mv = _piece(u0, u1, z, w, norm, ia, qa, ac)[0]
    else:
        ac = _crossing(u0, u1, z, w, norm, ia, qa, ib, qb, lo, hi, rel_tol)
        va, sa = _piece(u0, u1, z, w, norm, ia, qa, ac)
        vb, sb = _piece(u0, u1, z, w, norm, ib, qb, ac)
        mv = max(va, vb)
        if sa > 0.0 and sb > 0.0:
            # the decreasing piece turned before the crossing: its own minimum
            ac = _stationary(u0, u1, z, w, norm, ia, qa, lo, ac, rel_tol)
            mv = _piece(u0, u1, z, w, norm, ia, qa, ac)[0]
        elif sa < 0.0 and sb < 0.0:
            ac = _stationary(u0, u1, z, w, norm, ib, qb, ac, hi, rel_tol)
            mv = _piece(u0, u1, z, w, norm, ib, qb, ac)[0]
    if not (lo < ac < hi):
        return 0.5 * (lo + hi), -np.inf
    return ac, mv


@jit
def refine(u0, u1, z, w, n, norm, lo, hi, ia, qa, ib, qb, best_a, best_f, rel_tol, max_iter):
    """The minimum of ``f`` in a bracket ``[lo, hi]`` (see :func:`line_search`).

    Parameters
    ----------
    u0, u1, z, w, n, norm : as in :func:`max_along`.
    lo, hi : floats, the slope of ``f`` is negative at ``lo``, non-negative at ``hi``.
    ia, qa / ib, qb : the maximal pieces at ``lo`` / at ``hi``.
    best_a, best_f : the better end and its value.
    rel_tol, max_iter : as in :func:`line_search`.

    Returns
    -------
    (alpha, f_alpha, evaluations)
    """
    evals = 0
    # the min of a max of smooth unimodal pieces: the crossing of the maximal
    # decreasing piece at lo with the maximal increasing piece at hi, or the
    # minimum of one of them (the maximal pieces at lo and hi come from the
    # bracketing); each candidate costs one full evaluation
    for _ in range(max_iter):
        if hi - lo <= rel_tol * hi or ia < 0 or ib < 0:
            break
        # mv: the minimum over [lo, hi] of max(piece a, piece b), a lower bound of f there
        if ia == ib and qa == qb:
            ac = _stationary(u0, u1, z, w, norm, ia, qa, lo, hi, rel_tol)
            mv = _piece(u0, u1, z, w, norm, ia, qa, ac)[0]
        else:
            ac = _crossing(u0, u1, z, w, norm, ia, qa, ib, qb, lo, hi, rel_tol)
            va, sa = _piece(u0, u1, z, w, norm, ia, qa, ac)
            vb, sb = _piece(u0, u1, z, w, norm, ib, qb, ac)
            mv = max(va, vb)
            if sa > 0.0 and sb > 0.0:
                # the decreasing piece turned before the crossing: its own minimum
                ac = _stationary(u0, u1, z, w, norm, ia, qa, lo, ac, rel_tol)
                mv = _piece(u0, u1, z, w, norm, ia, qa, ac)[0]
            elif sa < 0.0 and sb < 0.0:
                ac = _stationary(u0, u1, z, w, norm, ib, qb, ac, hi, rel_tol)
                mv = _piece(u0, u1, z, w, norm, ib, qb, ac)[0]
        if not (lo < ac < hi):
            ac = 0.5 * (lo + hi)
            mv = -np.inf
        fc, sc, ic, qc = _max_piece(u0, u1, z, w, n, norm, ac)
        evals += 1
        if fc < best_f:
            best_a, best_f = ac, fc
        if fc <= mv * (1.0 + 1e-13):
            break  # f reaches its lower bound: the minimum
        if sc < 0.0:
            lo, ia, qa = ac, ic, qc
        else:
            hi, ib, qb = ac, ic, qc
    return best_a, best_f, evals
