"""The observations near the maximum error, kept from one joint step to the next.

Every joint step needs the maximum error and the observations within a band of
it; a scan of all the errors is serial numpy work (Tower's 170 k errors: about
90 us a step for two maxima and the band, a seventh of a joint step at 2
threads).  A step changes only the errors of the
observations it moves, so a *pool* of the observations at or above a threshold
below the band is kept instead: after a step the moved ones leave it and those
of them still at or above the threshold come back.  Every error outside the pool
lies below the threshold, so while the pool's maximum band stays above the
threshold the pool gives the same maximum and band as the full scan.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit


@jit
def screen_positions(err, obs, thresh):
    """Positions ``r`` (ascending) of the observations with ``err[obs[r]] >= thresh``.

    Parameters
    ----------
    err : (n_obs,) float64 errors.  obs : (m,) int64 observations.  thresh : float.

    Returns
    -------
    (k,) int64 positions into ``obs``.
    """
    k = 0
    for r in range(obs.shape[0]):
        if err[obs[r]] >= thresh:
            k += 1
    out = np.empty(k, dtype=np.int64)
    k = 0
    for r in range(obs.shape[0]):
        if err[obs[r]] >= thresh:
            out[k] = r
            k += 1
    return out


@jit
def stamp(obs, mark, tag):
    """``mark[obs] = tag``.  obs : (m,) int64.  mark : (n_obs,) int32.  tag : int."""
    for r in range(obs.shape[0]):
        mark[obs[r]] = tag


@jit
def stamped_max(obs, values, mark, tag):
    """The max of ``values[r]`` over the ``r`` with ``mark[obs[r]] == tag``, and their count.

    Parameters
    ----------
    obs : (m,) int64 observations.  values : (m,) float64, one per entry of ``obs``.
    mark : (n_obs,) int32 (:func:`stamp`).  tag : int.

    Returns
    -------
    (max, count) : ``-inf`` for none; NaN where one of them is NaN (as numpy's max).
    """
    best = -np.inf
    count = 0
    nan = False
    for r in range(obs.shape[0]):
        if mark[obs[r]] == tag:
            count += 1
            v = values[r]
            if v > best:
                best = v
            elif math.isnan(v):
                nan = True
    if nan:
        best = np.nan
    return best, count


@jit
def pool_band(pool, err, eps, thresh):
    """Maximum and band ``err >= f (1 - eps)`` from the pool, if the pool holds them.

    Parameters
    ----------
    pool : (m,) int64 sorted observations, every other error below ``thresh``.
    err : (n_obs,) float64 errors.  eps : float, the band's relative width.
    thresh : float, the pool's threshold.

    Returns
    -------
    (f, band, ok) : the maximum, the sorted observations of the band, and
    whether they are exact (``f (1 - eps) >= thresh``); when not, the full scan
    is needed and ``band`` is empty.
    """
    f = -np.inf
    for r in range(pool.shape[0]):
        e = err[pool[r]]
        if e > f:
            f = e
    lo = f * (1.0 - eps)
    if not (lo >= thresh):
        return f, np.empty(0, dtype=np.int64), False
    return f, pool[screen_positions(err, pool, lo)], True


@jit
def pool_update(pool, moved, err, thresh, mark, tag):
    """The pool after a step that changed the errors of ``moved``.

    Parameters
    ----------
    pool : (m,) int64 sorted.  moved : (q,) int64 distinct observations whose
        errors changed.  err : (n_obs,) float64, the new errors.
    thresh : float, the pool's threshold.
    mark : (n_obs,) int64 scratch; equal to ``tag`` at no observation outside
        ``moved`` (the marks :func:`joint.moved_observations` leaves with the same
        tag qualify: it marks some of ``moved``).
    tag : int.

    Returns
    -------
    (m',) int64 sorted: the unmoved pool entries and the moved observations at
    or above ``thresh``.
    """
    n_in = 0
    for r in range(moved.shape[0]):
        mark[moved[r]] = tag
        if err[moved[r]] >= thresh:
            n_in += 1
    back = np.empty(n_in, dtype=np.int64)  # the moved ones that stay or join
    k = 0
    for r in range(moved.shape[0]):
        if err[moved[r]] >= thresh:
            back[k] = moved[r]
            k += 1
    back.sort()
    # merge with the unmoved entries (unchanged, so still at or above thresh; sorted)
    out = np.empty(pool.shape[0] + n_in, dtype=np.int64)
    k = 0
    b = 0
    for r in range(pool.shape[0]):
        i = pool[r]
        if mark[i] == tag:
            continue
        while b < n_in and back[b] < i:
            out[k] = back[b]
            k += 1
            b += 1
        out[k] = i
        k += 1
    while b < n_in:
        out[k] = back[b]
        k += 1
        b += 1
    return out[:k].copy()
