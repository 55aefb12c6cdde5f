"""Exact step length along a descent direction for the max of the pieces.

Along ``x + alpha d`` every residual reads ``||u0 + alpha u1||_p / (z + alpha w)``
(the seed paper's eq. 28).  Their maximum ``f(alpha)`` is pseudo-convex, hence
unimodal on the interval where every depth ``z + alpha w`` stays positive.  We
bracket the minimum by the sign of the slope of the maximal piece (one
evaluation per trial, not three as in the paper's Algorithm 4) and shrink the
bracket at the intersection of the two tangents at its ends, with a bisection
safeguard.  For linear-fractional pieces (``p = 1``, ``p = inf``) the tangent
intersection lands on the crossing of the two maximal pieces in a few steps.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .residuals import num_pieces, piece_signs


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
    fmax = -np.inf
    smax = 0.0
    P = num_pieces(norm)
    for i in range(n):
        den = z[i] + alpha * w[i]
        if den <= 0.0:
            return np.inf, np.inf
        v1 = u0[i, 0] + alpha * u1[i, 0]
        v2 = u0[i, 1] + alpha * u1[i, 1]
        if norm == 2:
            nv = math.sqrt(v1 * v1 + v2 * v2)
            val = nv / den
            if nv > 0.0:
                dnum = (v1 * u1[i, 0] + v2 * u1[i, 1]) / nv
            else:
                dnum = math.sqrt(u1[i, 0] ** 2 + u1[i, 1] ** 2)
            slope = (dnum - val * w[i]) / den
            if val > fmax or (val == fmax and slope > smax):
                fmax = val
                smax = slope
        else:
            for q in range(P):
                s1, s2 = piece_signs(norm, q)
                val = (s1 * v1 + s2 * v2) / den
                slope = (s1 * u1[i, 0] + s2 * u1[i, 1] - val * w[i]) / den
                if val > fmax or (val == fmax and slope > smax):
                    fmax = val
                    smax = slope
    return fmax, smax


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
    f0, s0 = max_along(u0, u1, z, w, n, norm, 0.0)
    evals = 1
    if not (s0 < 0.0) or f0 <= 0.0:
        return 0.0, f0, evals
    alpha_max = np.inf
    for i in range(n):
        if w[i] < 0.0:
            alpha_max = min(alpha_max, -z[i] / w[i])
    hi = alpha_hint if alpha_hint > 0.0 else f0 / (-s0)
    if hi >= alpha_max:
        hi = 0.5 * alpha_max
    lo, flo, slo = 0.0, f0, s0
    fhi, shi = max_along(u0, u1, z, w, n, norm, hi)
    evals += 1
    for _ in range(200):
        if shi >= 0.0:
            break
        lo, flo, slo = hi, fhi, shi
        if alpha_max == np.inf:
            hi = 2.0 * hi
        else:
            hi = lo + 0.5 * (alpha_max - lo)
        if hi == lo:
            break
        fhi, shi = max_along(u0, u1, z, w, n, norm, hi)
        evals += 1
    if shi < 0.0:
        # slope never turned: the best is as far as we went
        if fhi < flo:
            return hi, fhi, evals
        return lo, flo, evals
    best_a, best_f = lo, flo
    if fhi < best_f:
        best_a, best_f = hi, fhi
    width_prev2 = np.inf
    width_prev1 = hi - lo
    for _ in range(max_iter):
        width = hi - lo
        if width <= rel_tol * hi:
            break
        use_bisect = width > 0.5 * width_prev2
        if math.isfinite(fhi) and not use_bisect:
            # the tangents are only a model (pieces need not be convex): no early exit on it
            ac = (fhi - flo + slo * lo - shi * hi) / (slo - shi)
            if not (lo < ac < hi):
                ac = 0.5 * (lo + hi)
        else:
            ac = 0.5 * (lo + hi)
        fc, sc = max_along(u0, u1, z, w, n, norm, ac)
        evals += 1
        if fc < best_f:
            best_a, best_f = ac, fc
        width_prev2 = width_prev1
        if sc < 0.0:
            lo, flo, slo = ac, fc, sc
        else:
            hi, fhi, shi = ac, fc, sc
        width_prev1 = hi - lo
    return best_a, best_f, evals
