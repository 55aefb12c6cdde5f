"""Errors a joint step may leave unevaluated, with a bound on how far they can drift.

On a large scene a joint step moves nearly every image a little, and with them
nearly every observation (Lund (L)-shaped: 1.5 to 1.7 M of 2.0 M), but only the
errors near the maximum matter to the next step.  Every other error is kept at
its value of a *reference* (an exact evaluation of all) as long as a bound shows
that it cannot have reached a threshold ``theta`` below the max.

The bound.  An error is ``r = ||C u||_p / u3`` (or one of its linear pieces
``s^T C u / u3``) with ``u = R X + t`` and ``C = [[-fx, 0, fx x], [0, -fy, fy y]]``,
so ``|grad_u r| <= (kappa ||C||_F + r) / u3`` with ``kappa`` 1 for the 2-norm
and the max norm and sqrt(2) for the 1-norm.  While a point does not move, its
observation in image ``j`` moves by the path of ``t_j``: after a path of length
``D_j`` (the sum of the image's step lengths) ``u3 >= u3_ref - D_j``.  As long
as ``r`` stays below ``f_ref``, the max at the reference,

    ``|r - r_ref| <= L_j D_j``,  ``L_j = (kappa max ||C||_F + f_ref) / (min u3_ref - D_j)``

over the image's observations (a continuity argument: ``r`` cannot cross a
level that the bound keeps it below).  Observations of points that moved since
the reference are evaluated whenever their image or point moves.

Per image, the observations within a *window* of the max at the reference are
kept sorted by their reference error, largest first: the ones a bound cannot
clear are a short prefix of that list.  Once the bound of an image could reach
below the window's lower end, or its depths could halve, the reference must be
rebuilt (:func:`window_observations` says so).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import jit, pjit


@jit
def drift_kappa(norm):
    """``kappa`` of the norm code: ``max |C^T s| / ||C||_F`` over its pieces' ``s``."""
    return math.sqrt(2.0) if norm == 1 else 1.0


@pjit
def drift_reference(R, focal, uv, obs_point, cam_ptr, cam_obs, t, X, err, window_lo):
    """Per-image constants of the bound and the windows of a reference.

    Parameters
    ----------
    R : (n_images, 3, 3).  focal : (n_images, 2).  uv : (n_obs, 2).
    obs_point : (n_obs,) int64.  cam_ptr, cam_obs : CSR of observations by image.
    t : (n_images, 3), X : (n_points, 3) at the reference.
    err : (n_obs,) float64 exact errors at the reference.
    window_lo : float, the windows hold the observations with ``err >= window_lo``.

    Returns
    -------
    c_max : (n_images,) float64 max ``||C||_F`` over each image's observations.
    depth_min : (n_images,) float64 min depth ``u3`` over them (``inf`` for none).
    win_ptr : (n_images + 1,) int64, win_obs : (w,) int64: image ``j``'s window,
        ``win_obs[win_ptr[j]:win_ptr[j + 1]]``, by decreasing ``err``.
    """
    n_images = cam_ptr.shape[0] - 1
    c_max = np.zeros(n_images)
    depth_min = np.full(n_images, np.inf)
    counts = np.zeros(n_images + 1, dtype=np.int64)
    for j in prange(n_images):
        cm = 0.0
        dm = np.inf
        c = 0
        for q in range(cam_ptr[j], cam_ptr[j + 1]):
            i = cam_obs[q]
            k = obs_point[i]
            a3 = R[j, 2, 0] * X[k, 0] + R[j, 2, 1] * X[k, 1] + R[j, 2, 2] * X[k, 2] + t[j, 2]
            fx = focal[j, 0]
            fy = focal[j, 1]
            x = uv[i, 0]
            y = uv[i, 1]
            cn = math.sqrt(fx * fx * (1.0 + x * x) + fy * fy * (1.0 + y * y))
            if cn > cm:
                cm = cn
            if a3 < dm:
                dm = a3
            if err[i] >= window_lo:
                c += 1
        c_max[j] = cm
        depth_min[j] = dm
        counts[j + 1] = c
    win_ptr = np.cumsum(counts)
    win_obs = np.empty(win_ptr[n_images], dtype=np.int64)
    for j in prange(n_images):
        lo = win_ptr[j]
        n = win_ptr[j + 1] - lo
        if n == 0:
            continue
        obs = np.empty(n, dtype=np.int64)
        key = np.empty(n)
        c = 0
        for q in range(cam_ptr[j], cam_ptr[j + 1]):
            i = cam_obs[q]
            if err[i] >= window_lo:
                obs[c] = i
                key[c] = -err[i]
                c += 1
        order = np.argsort(key, kind="mergesort")
        for c in range(n):
            win_obs[lo + c] = obs[order[c]]
    return c_max, depth_min, win_ptr, win_obs


@jit
def window_observations(win_ptr, win_obs, err_ref, obs_point, pt_dirty, images, drift, c_max,
                        depth_min, kappa, f_ref, window_lo, theta):  # fmt: skip
    """The observations of ``images`` whose bound does not clear ``theta``.

    Parameters
    ----------
    win_ptr, win_obs : the windows (:func:`drift_reference`).
    err_ref : (n_obs,) float64 errors at the reference.
    obs_point : (n_obs,) int64.  pt_dirty : (n_points,) bool, points moved since
        the reference (their observations are left out: they are evaluated anyway).
    images : (a,) int64 images.  drift : (n_images,) float64 path lengths ``D``.
    c_max, depth_min : from :func:`drift_reference`.  kappa : :func:`drift_kappa`.
    f_ref : float, the max at the reference.  window_lo : the windows' lower end.
    theta : float, the threshold.

    Returns
    -------
    (obs, ok) : the observations (each once: an observation has one image) with
    ``err_ref + L D >= theta``; ``ok`` false where the bound of an image could
    reach below its window or its depths could halve (rebuild the reference).
    """
    out = np.empty(16, dtype=np.int64)
    m = 0
    for r in range(images.shape[0]):
        j = images[r]
        d = drift[j]
        room = depth_min[j] - d
        if not (room > 0.5 * depth_min[j]):
            return out[:0].copy(), False
        slack = (kappa * c_max[j] + f_ref) / room * d
        if window_lo + slack >= theta:
            return out[:0].copy(), False
        for q in range(win_ptr[j], win_ptr[j + 1]):
            i = win_obs[q]
            if err_ref[i] + slack < theta:
                break  # the window is sorted: the rest clear theta too
            if pt_dirty[obs_point[i]]:
                continue
            if m == out.shape[0]:
                grown = np.empty(2 * m, dtype=np.int64)
                grown[:m] = out
                out = grown
            out[m] = i
            m += 1
    return out[:m].copy(), True


@jit
def mark_dirty(points, pt_dirty, pt_ptr, pt_obs, dirty_obs, n_dirty):
    """Mark ``points`` as moved; their observations join ``dirty_obs``.

    Parameters
    ----------
    points : (b,) int64.  pt_dirty : (n_points,) bool, updated.
    pt_ptr, pt_obs : CSR of observations by point.
    dirty_obs : (cap,) int64 buffer, ``dirty_obs[:n_dirty]`` in use.
    n_dirty : int.

    Returns
    -------
    int : the new count, or -1 where the buffer is full (nothing is marked then).
    """
    need = n_dirty
    for r in range(points.shape[0]):
        k = points[r]
        if not pt_dirty[k]:
            need += pt_ptr[k + 1] - pt_ptr[k]
    if need > dirty_obs.shape[0]:
        return -1
    for r in range(points.shape[0]):
        k = points[r]
        if pt_dirty[k]:
            continue
        pt_dirty[k] = True
        for e in range(pt_ptr[k], pt_ptr[k + 1]):
            dirty_obs[n_dirty] = pt_obs[e]
            n_dirty += 1
    return n_dirty


@jit
def dirty_moved(dirty_obs, n_dirty, obs_image, obs_point, img_mark, pt_mark, tag, fixed_image):
    """The observations of moved points (``dirty_obs[:n_dirty]``) that this step moves.

    ``img_mark``, ``pt_mark`` equal ``tag`` at the step's images and points
    (:func:`joint.joint_direction`; the gauge image's mark does not count).

    Returns
    -------
    (m,) int64, in the buffer's order.
    """
    out = np.empty(n_dirty, dtype=np.int64)
    m = 0
    for r in range(n_dirty):
        i = dirty_obs[r]
        j = obs_image[i]
        if (img_mark[j] == tag and j != fixed_image) or pt_mark[obs_point[i]] == tag:
            out[m] = i
            m += 1
    return out[:m].copy()


@jit
def moved_count(images, points, cam_ptr, pt_ptr, pt_obs, obs_image, img_mark, tag, fixed_image):
    """``len(moved_observations(...))`` without building the list: the observations
    of ``images`` and those of ``points`` in other images."""
    total = 0
    for r in range(images.shape[0]):
        total += cam_ptr[images[r] + 1] - cam_ptr[images[r]]
    for r in range(points.shape[0]):
        for e in range(pt_ptr[points[r]], pt_ptr[points[r] + 1]):
            j = obs_image[pt_obs[e]]
            if not (img_mark[j] == tag and j != fixed_image):
                total += 1
    return total


@jit
def add_drift(drift, dt, alpha, images):
    """``drift[j] += |alpha dt[j]|`` at ``images`` (before the direction is cleared)."""
    for r in range(images.shape[0]):
        j = images[r]
        drift[j] += abs(alpha) * math.sqrt(dt[j, 0] ** 2 + dt[j, 1] ** 2 + dt[j, 2] ** 2)
