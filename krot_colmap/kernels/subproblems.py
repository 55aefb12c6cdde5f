"""One resection-intersection half-sweep, the independent sub-problems in parallel.

``intersect_points`` re-solves the given points' minimax triangulations with
the translations fixed (every point, or those near the max: ``points_near``),
``resect_translations`` every image's translation with the points fixed.
Sub-problems are independent, so a ``prange`` loop runs them on
all threads; each writes only its own row of the output, so the result does not
depend on the thread count.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ._jit import POINT_BLOCK, jit, pjit, point_blocks
from .fdm import fdm_solve, linear_start, max_residual


@jit
def _fill_point_problem(R, focal, uv, obs_image, t, obs, A, b, c, d):
    """Residual data of one point's triangulation (variable ``X``).

    ``a = R_j X + t_j``: ``A = F (x_n r3^T - R[:2])``, ``b = F (x_n t3 - t[:2])``,
    ``c = r3``, ``d = t3``.

    Parameters
    ----------
    R : (n_images, 3, 3).  focal : (n_images, 2).  uv : (n_obs, 2).
    obs_image : (n_obs,) int64.  t : (n_images, 3).
    obs : (n,) int64 observation indices of the point.
    A : (>= n, 2, 3), b : (>= n, 2), c : (>= n, 3), d : (>= n,), written.
    """
    for r in range(obs.shape[0]):
        i = obs[r]
        j = obs_image[i]
        fx = focal[j, 0]
        fy = focal[j, 1]
        x0 = uv[i, 0]
        x1 = uv[i, 1]
        for col in range(3):
            A[r, 0, col] = fx * (x0 * R[j, 2, col] - R[j, 0, col])
            A[r, 1, col] = fy * (x1 * R[j, 2, col] - R[j, 1, col])
            c[r, col] = R[j, 2, col]
        b[r, 0] = fx * (x0 * t[j, 2] - t[j, 0])
        b[r, 1] = fy * (x1 * t[j, 2] - t[j, 1])
        d[r] = t[j, 2]


@jit
def _fill_camera_problem(R, focal, uv, obs_point, X, j, obs, A, b, c, d):
    """Residual data of one image's resection (variable ``t_j``).

    ``a = t + y`` with ``y = R_j X_k``: ``A = F [[-1, 0, x0], [0, -1, x1]]``,
    ``b = F (x_n y3 - y[:2])``, ``c = e3``, ``d = y3``.

    Parameters
    ----------
    R, focal, uv : as in :func:`_fill_point_problem`.
    obs_point : (n_obs,) int64.  X : (n_points, 3).  j : int image index.
    obs : (n,) int64 observation indices of the image.
    A, b, c, d : written.
    """
    fx = focal[j, 0]
    fy = focal[j, 1]
    for r in range(obs.shape[0]):
        i = obs[r]
        k = obs_point[i]
        y0 = R[j, 0, 0] * X[k, 0] + R[j, 0, 1] * X[k, 1] + R[j, 0, 2] * X[k, 2]
        y1 = R[j, 1, 0] * X[k, 0] + R[j, 1, 1] * X[k, 1] + R[j, 1, 2] * X[k, 2]
        y2 = R[j, 2, 0] * X[k, 0] + R[j, 2, 1] * X[k, 1] + R[j, 2, 2] * X[k, 2]
        x0 = uv[i, 0]
        x1 = uv[i, 1]
        A[r, 0, 0] = -fx
        A[r, 0, 1] = 0.0
        A[r, 0, 2] = fx * x0
        A[r, 1, 0] = 0.0
        A[r, 1, 1] = -fy
        A[r, 1, 2] = fy * x1
        b[r, 0] = fx * (x0 * y2 - y0)
        b[r, 1] = fy * (x1 * y2 - y1)
        c[r, 0] = 0.0
        c[r, 1] = 0.0
        c[r, 2] = 1.0
        d[r] = y2


@pjit
def intersect_points(
    R, focal, uv, obs_image, pt_ptr, pt_obs, t, X, points, norm,
    eps_start, eps_min, tol_center, max_iter, f_out, iters_out, n_threads,
):  # fmt: skip
    """Minimax triangulation of the given points, translations fixed (Int_k).

    Parameters
    ----------
    R : (n_images, 3, 3).  focal : (n_images, 2).  uv : (n_obs, 2).
    obs_image : (n_obs,) int64.
    pt_ptr : (n_points + 1,) int64, pt_obs : (n_obs,) int64: observations of
        point ``k`` are ``pt_obs[pt_ptr[k]:pt_ptr[k + 1]]``.
    t : (n_images, 3) fixed.  X : (n_points, 3) start, written in place at
        ``points`` only.
    points : (m,) int64, the points to solve, each at most once (all of them:
        ``np.arange(n_points)``; :func:`points_near` for those near the max).
    norm : int.  eps_start, eps_min, tol_center, max_iter : FDM settings.
    f_out : (n_points,) float64, written at ``points``: each point's max residual.
    iters_out : (n_points,) int64, written at ``points``: FDM steps per point.
    n_threads : int, the threads to share the points (``numba.get_num_threads()``;
        asking for it inside a kernel would keep numba from caching the kernel).
    """
    m = points.shape[0]
    n_blocks, n_chunks = point_blocks(m, n_threads)
    n_max = 1
    for q in range(m):
        n_max = max(n_max, pt_ptr[points[q] + 1] - pt_ptr[points[q]])
    for ch in prange(n_chunks):
        # the chunk's sub-problems in one buffer, sized for the longest track
        A = np.empty((n_max, 2, 3))
        b = np.empty((n_max, 2))
        c = np.empty((n_max, 3))
        d = np.empty(n_max)
        x = np.empty(3)
        for blk in range(ch, n_blocks, n_chunks):
            for q in range(blk * POINT_BLOCK, min(m, (blk + 1) * POINT_BLOCK)):
                k = points[q]
                lo = pt_ptr[k]
                n = pt_ptr[k + 1] - lo
                _fill_point_problem(R, focal, uv, obs_image, t, pt_obs[lo : lo + n], A, b, c, d)
                x[0] = X[k, 0]
                x[1] = X[k, 1]
                x[2] = X[k, 2]
                linear_start(A, b, c, d, n, x, norm)
                f, it = fdm_solve(A, b, c, d, n, x, norm, eps_start, eps_min, tol_center, max_iter)
                if np.isfinite(f):
                    X[k, 0] = x[0]
                    X[k, 1] = x[1]
                    X[k, 2] = x[2]
                f_out[k] = f
                iters_out[k] = it


@jit
def points_near(err, pt_ptr, pt_obs, lo, near):
    """The points with an error at or above ``lo`` (or not finite), and the others.

    Parameters
    ----------
    err : (n_obs,) float64 errors.
    pt_ptr, pt_obs : CSR by point, as in :func:`intersect_points`.
    lo : float threshold.
    near : bool, which of the two sets to return.

    Returns
    -------
    (m,) int64 ascending point indices: where ``near``, those with some
    ``err >= lo`` or NaN among their observations; else the rest.
    """
    n_points = pt_ptr.shape[0] - 1
    keep = np.zeros(n_points, dtype=np.bool_)
    m = 0
    for k in range(n_points):
        hit = False
        for r in range(pt_ptr[k], pt_ptr[k + 1]):
            if not err[pt_obs[r]] < lo:
                hit = True
                break
        if hit == near:
            keep[k] = True
            m += 1
    out = np.empty(m, dtype=np.int64)
    m = 0
    for k in range(n_points):
        if keep[k]:
            out[m] = k
            m += 1
    return out


@pjit
def resect_translations(
    R, focal, uv, obs_point, cam_ptr, cam_obs, X, t, fixed_image, norm,
    eps_start, eps_min, tol_center, max_iter, err, lo, f_out, iters_out, n_threads,
):  # fmt: skip
    """Minimax translation of every image, points fixed (Res_j).

    An image is resected over its observations with an error at or above ``lo``
    only, and the result kept where every other one stays below the max it
    reaches (then it is the optimum over all of them: the others are inactive
    there); else it is resected over all of them.  An image with none at or
    above ``lo`` keeps its translation.

    Parameters
    ----------
    R, focal, uv : as in :func:`intersect_points`.
    obs_point : (n_obs,) int64.
    cam_ptr : (n_images + 1,) int64, cam_obs : (n_obs,) int64 (CSR by image).
    X : (n_points, 3) fixed.  t : (n_images, 3) start, written in place.
    fixed_image : int, the image whose translation fixes the gauge (skipped;
        -1 for none).
    norm, eps_start, eps_min, tol_center, max_iter : as above.
    err : (n_obs,) float64, the errors at ``(t, X)``.
    lo : float, the threshold (``-inf``: every observation, every image).
    f_out : (n_images,) float64, iters_out : (n_images,) int64, written (the
        max over all of the image's observations, the FDM steps).
    n_threads : int, as in :func:`intersect_points`.
    """
    n_images = cam_ptr.shape[0] - 1
    # one image at a time to each thread in turn (see POINT_BLOCK): on Tower's first
    # sweep after the global steps the second half of the images took 3.3x the first's
    n_chunks = max(1, min(n_threads, n_images))
    for ch in prange(n_chunks):
        for j in range(ch, n_images, n_chunks):
            first = cam_ptr[j]
            n = cam_ptr[j + 1] - first
            if n == 0 or j == fixed_image:
                f_out[j] = np.nan
                iters_out[j] = 0
                continue
            obs = cam_obs[first : first + n]
            m = 0
            f_old = -np.inf
            for r in range(n):
                e = err[obs[r]]
                f_old = max(f_old, e)
                if not e < lo:
                    m += 1
            if m == 0:  # far below the max: nothing to gain
                f_out[j] = f_old
                iters_out[j] = 0
                continue
            A = np.empty((n, 2, 3))
            b = np.empty((n, 2))
            c = np.empty((n, 3))
            d = np.empty(n)
            _fill_camera_problem(R, focal, uv, obs_point, X, j, obs, A, b, c, d)
            x = t[j].copy()
            steps = 0
            done = False
            if m < n:
                near = np.empty(m, dtype=np.int64)
                far = np.empty(n - m, dtype=np.int64)
                q = 0
                for r in range(n):
                    if not err[obs[r]] < lo:
                        near[q] = r
                        q += 1
                    else:
                        far[r - q] = r
                f, steps = fdm_solve(A[near], b[near], c[near], d[near], m, x, norm,
                                     eps_start, eps_min, tol_center, max_iter)  # fmt: skip
                if np.isfinite(f):
                    f_far = max_residual(A[far], b[far], c[far], d[far], n - m, x[0], x[1], x[2], norm)
                    done = f_far < f
                if not done:
                    x[:] = t[j]
            if not done:
                f, it = fdm_solve(A, b, c, d, n, x, norm, eps_start, eps_min, tol_center, max_iter)
                steps += it
            if np.isfinite(f):
                t[j, 0] = x[0]
                t[j, 1] = x[1]
                t[j, 2] = x[2]
            f_out[j] = f
            iters_out[j] = steps
