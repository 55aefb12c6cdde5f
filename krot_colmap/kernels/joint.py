"""Joint descent over all translations and points, and the optimality certificate.

Block coordinate descent on a max function can stall where neither block alone
can improve.  The joint step applies the same minimum-enclosing-ball idea to the
whole problem: the epsilon-active pieces of the global maximum, their joint
normalised negative gradients (each touches one image and one point, six
entries), the min-norm point of their hull (non-negative least squares by block
principal pivoting on large bands, :mod:`.nnls`; Wolfe's algorithm on the sparse
Gram matrix on small ones and where that fails), and an exact line search over
every observation the step moves.

The same min-norm point is the certificate: if zero lies in the hull of the
normalised gradients of pieces that are all >= (1 - eps) * max, then for any
other solution some of those pieces does not decrease (pseudo-convexity), so
the optimum is at least (1 - eps) * max.  Its residual ``||m||`` is reported.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import jit, pjit
from .nnls import CG_TOL, min_norm_point_nnls
from .residuals import num_pieces, piece_signs, project_numerator
from .wide_line_search import line_search_wide
from .wolfe import DEPENDENT, affine_weights, joint_gram, min_norm_point_sparse


@jit
def active_gradients(R, focal, uv, obs_image, obs_point, t, X, norm, cand, thresh,
                     fixed_image):  # fmt: skip
    """Normalised negative joint gradients of the pieces at or above ``thresh``.

    Parameters
    ----------
    R : (n_images, 3, 3).  focal : (n_images, 2).  uv : (n_obs, 2).
    obs_image, obs_point : (n_obs,) int64.  t : (n_images, 3).  X : (n_points, 3).
    norm : int.  cand : (n_cand,) int64 candidate observations.
    thresh : float, pieces below it are left out.
    fixed_image : int, image whose translation is held (its t-gradient is 0).

    Returns
    -------
    obs : (K,) int64 observation of each piece.
    grad : (K, 6) float64 unit vectors ``(d/dt_j, d/dX_k)``, negative gradients.
    value : (K,) float64 piece values.
    """
    P = num_pieces(norm)
    n_c = cand.shape[0]
    obs = np.empty(n_c * P, dtype=np.int64)
    grad = np.empty((n_c * P, 6))
    value = np.empty(n_c * P)
    K = 0
    for r in range(n_c):
        i = cand[r]
        j = obs_image[i]
        k = obs_point[i]
        u1, u2, a3 = project_numerator(R[j], focal[j], uv[i], X[k], t[j])
        if a3 <= 0.0:
            continue
        for q in range(P):
            if norm == 2:
                nu = math.sqrt(u1 * u1 + u2 * u2)
                if nu == 0.0:
                    continue
                s1 = u1 / nu
                s2 = u2 / nu
                val = nu / a3
            else:
                s1, s2 = piece_signs(norm, q)
                val = (s1 * u1 + s2 * u2) / a3
            if val < thresh:
                continue
            # d val / d a, with u = F (x_n a3 - a12)
            fx = focal[j, 0]
            fy = focal[j, 1]
            ga0 = -s1 * fx / a3
            ga1 = -s2 * fy / a3
            ga2 = (s1 * fx * uv[i, 0] + s2 * fy * uv[i, 1] - val) / a3
            g = np.empty(6)
            if j == fixed_image:
                g[0] = 0.0
                g[1] = 0.0
                g[2] = 0.0
            else:
                g[0] = -ga0
                g[1] = -ga1
                g[2] = -ga2
            for col in range(3):
                g[3 + col] = -(R[j, 0, col] * ga0 + R[j, 1, col] * ga1 + R[j, 2, col] * ga2)
            gn = 0.0
            for e in range(6):
                gn += g[e] * g[e]
            gn = math.sqrt(gn)
            if gn == 0.0:
                continue
            for e in range(6):
                grad[K, e] = g[e] / gn
            obs[K] = i
            value[K] = val
            K += 1
    return obs[:K].copy(), grad[:K].copy(), value[:K].copy()


# a band of at least this many pieces goes to the non-negative least-squares path
# first (:mod:`.nnls`), Wolfe's corral only where that fails
NNLS_MIN = 160
# a warm corral at least this large is factored by LAPACK (one blocked Cholesky)
# instead of one triangular solve per vector (500k synthetic, development runs:
# a warm call took 491 ms at 1,678 vectors before, 62-91 ms at 1,429-1,503 after)
FACTOR_MIN = 64
# pieces new to a warm start join its first corral at this fraction of the mean
# warm weight, inside the one LAPACK factor, instead of one O(s^2) update each as
# Wolfe's scan finds them (Lund (L)-shaped, six calls of 1,202-1,243 pieces:
# 46-66 ms against 78-131 ms; those that do not belong leave in the first minor cycle)
NEW_WEIGHT = 1e-3
_NO_FACTOR = np.empty((0, 0))
_NO_GROUPS = np.empty(0, dtype=np.int64)


def _corral_factor(grad, img, pt, corral):
    """Lower Cholesky factor of ``1 + Gram`` of ``corral``, or None where Wolfe's own
    pivot test would call one of its vectors dependent."""
    M = joint_gram(grad, img, pt, corral)
    try:
        low = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.diag(low) ** 2 > DEPENDENT * np.diag(M)):
        return None
    return low


# a first corral from which more than this many vectors would leave (a negative
# affine weight) loses them all at once, with one new LAPACK factor, instead of one
# minor cycle and one O(s^2) deletion each (Lund (L)-shaped call of 1,208 pieces,
# 116 leaving: 110-114 ms against 144-148 ms; below some 40 the deletions are cheaper)
PRUNE_MIN = 48


def _prune(grad, img, pt, corral, low):
    """Drop the vectors of ``corral`` whose affine min-norm weight is not positive, while
    more than :data:`PRUNE_MIN` of them are; returns the corral and its factor."""
    for _ in range(2):
        out = affine_weights(low, corral.size) <= 0.0
        if out.sum() <= PRUNE_MIN:
            break
        kept = corral[~out]
        low_kept = _corral_factor(grad, img, pt, kept)
        if low_kept is None:
            break
        corral, low = kept, low_kept
    return corral, low


def joint_min_norm(obs, grad, obs_image, obs_point, max_iter, init, cg_tol=CG_TOL, fallback=True,
                   image_group=None):  # fmt: skip
    """Min-norm point of the hull of sparse joint gradients (no Gram matrix is formed).

    Parameters
    ----------
    obs : (K,) int64.  grad : (K, 6) unit vectors from :func:`active_gradients`.
    obs_image, obs_point : (n_obs,) int64.  max_iter : int.
    init : (K,) float64 warm-start weights (e.g. the last step's), zeros for none.
    cg_tol : float, the NNLS path's last solve tolerance (:mod:`.nnls`; ``CG_STEP``
        for a step's direction).
    fallback : bool, Wolfe's algorithm where the NNLS path fails.  Its dense factor
        takes ``8 K^2`` bytes: a band of 5,010 pieces added 650 MB to a Lund
        (L)-shaped solve's peak and took 8 s.
    image_group : (n_images,) int64 group of each image (:func:`.nnls.group_images`):
        the NNLS path's tight solves are deflated by them; None for no deflation.

    Returns
    -------
    weights : (K,) float64 convex weights.
    norm_m : float, the norm of the min-norm point (the certificate residual);
        ``inf`` (and zero weights) where the NNLS path failed without ``fallback``.
    """
    if obs.size >= NNLS_MIN:
        groups = _NO_GROUPS if image_group is None else image_group
        weights, sq, ok = _joint_nnls(obs, grad, obs_image, obs_point, init, cg_tol, groups)
        if ok:
            return weights, math.sqrt(max(sq, 0.0))
        if not fallback:
            return np.zeros(obs.size), math.inf
    factor = _NO_FACTOR
    warm = np.flatnonzero(init > 0.0)
    if warm.size >= FACTOR_MIN:
        img = obs_image[obs]
        pt = obs_point[obs]
        low = None
        if warm.size < init.size:
            corral = np.arange(init.size)
            low = _corral_factor(grad, img, pt, corral)
            if low is not None:
                init = np.where(init > 0.0, init, NEW_WEIGHT * init[warm].mean())
        if low is None:
            corral = warm
            low = _corral_factor(grad, img, pt, corral)
        if low is not None:
            kept, factor = _prune(grad, img, pt, corral, low)
            if kept.size < corral.size:
                pruned = np.zeros(init.size)
                pruned[kept] = init[kept]
                init = pruned
    weights, sq = _joint_min_norm(obs, grad, obs_image, obs_point, max_iter, init, factor)
    return weights, math.sqrt(max(sq, 0.0))


@jit
def _compact_ids(obs, obs_image, obs_point):
    """The images and points of ``obs`` renumbered from 0: ``(img, pt, n_img, n_pt)``."""
    K = obs.shape[0]
    img_g = np.empty(K, dtype=np.int64)
    pt_g = np.empty(K, dtype=np.int64)
    for a in range(K):
        img_g[a] = obs_image[obs[a]]
        pt_g[a] = obs_point[obs[a]]
    images = np.unique(img_g)  # compact ids: the vectors' image and point blocks
    points = np.unique(pt_g)
    img = np.searchsorted(images, img_g)
    pt = np.searchsorted(points, pt_g)
    return img, pt, images.shape[0], points.shape[0]


@jit
def _joint_min_norm(obs, grad, obs_image, obs_point, max_iter, init, factor):
    """:func:`joint_min_norm` after the warm factor, in one compiled call."""
    img, pt, n_img, n_pt = _compact_ids(obs, obs_image, obs_point)
    weights = np.empty(obs.shape[0])
    sq = min_norm_point_sparse(grad, img, pt, n_img, n_pt, weights, max_iter, init, factor)
    return weights, sq


@jit
def _joint_nnls(obs, grad, obs_image, obs_point, init, cg_tol, image_group):
    """:func:`joint_min_norm`'s non-negative least-squares path: ``(weights, sq, ok)``."""
    img, pt, n_img, n_pt = _compact_ids(obs, obs_image, obs_point)
    weights = np.empty(obs.shape[0])
    group = np.empty(obs.shape[0] if image_group.shape[0] > 0 else 0, dtype=np.int64)
    for a in range(group.shape[0]):
        group[a] = image_group[obs_image[obs[a]]]
    sq, ok = min_norm_point_nnls(grad, img, pt, n_img, n_pt, init, weights, cg_tol, group)
    return weights, sq, ok


@jit
def joint_direction(obs, grad, coef, obs_image, obs_point, fixed_image, dt, dX, img_mark, pt_mark, tag):
    """The joint step's direction ``sum_a coef_a grad_a``, written only where it is not zero.

    Parameters
    ----------
    obs : (K,) int64, grad : (K, 6) from :func:`active_gradients`.
    coef : (K,) float64 weight of each gradient.
    obs_image, obs_point : (n_obs,) int64.  fixed_image : int, left out of the images.
    dt : (n_images, 3), dX : (n_points, 3) float64: entries of the images and
        points of ``obs`` are overwritten with the direction, the others are not
        touched (the caller keeps them zero).
    img_mark : (n_images,) int64, pt_mark : (n_points,) int64 scratch kept
        between calls, entries < ``tag``.
    tag : int, a value not yet in the marks.

    Returns
    -------
    images : (a,) int64 the images that move (not ``fixed_image``), sorted.
    points : (b,) int64 the points that move, sorted.
    """
    K = obs.shape[0]
    images = np.empty(K, dtype=np.int64)
    points = np.empty(K, dtype=np.int64)
    n_img = 0
    n_pt = 0
    for a in range(K):
        j = obs_image[obs[a]]
        k = obs_point[obs[a]]
        if img_mark[j] != tag:
            img_mark[j] = tag
            dt[j, 0] = 0.0
            dt[j, 1] = 0.0
            dt[j, 2] = 0.0
            if j != fixed_image:
                images[n_img] = j
                n_img += 1
        if pt_mark[k] != tag:
            pt_mark[k] = tag
            dX[k, 0] = 0.0
            dX[k, 1] = 0.0
            dX[k, 2] = 0.0
            points[n_pt] = k
            n_pt += 1
        # in obs order, as np.add.at into zeros: the same sums bit for bit
        for e in range(3):
            dt[j, e] += grad[a, e] * coef[a]
            dX[k, e] += grad[a, 3 + e] * coef[a]
    return np.sort(images[:n_img]), np.sort(points[:n_pt])


@jit
def apply_step(t, X, dt, dX, alpha, images, points):
    """``t += alpha dt``, ``X += alpha dX`` at the given images and points (elsewhere the
    direction is zero), then the direction there back to zero.

    Parameters
    ----------
    t : (n_images, 3), X : (n_points, 3) float64, updated.
    dt, dX : the direction, as written by :func:`joint_direction`; zeroed at those rows.
    alpha : float.  images, points : (a,), (b,) int64.
    """
    for r in range(images.shape[0]):
        j = images[r]
        for e in range(3):
            t[j, e] += alpha * dt[j, e]
    for r in range(points.shape[0]):
        k = points[r]
        for e in range(3):
            X[k, e] += alpha * dX[k, e]
    clear_direction(dt, dX, images, points)


@jit
def clear_direction(dt, dX, images, points):
    """Zero ``dt`` at ``images`` and ``dX`` at ``points``."""
    for r in range(images.shape[0]):
        for e in range(3):
            dt[images[r], e] = 0.0
    for r in range(points.shape[0]):
        for e in range(3):
            dX[points[r], e] = 0.0


@jit
def moved_observations(cam_ptr, cam_obs, pt_ptr, pt_obs, images, points, stamp, tag):
    """Observations of the given images and points, each once (in no set order).

    Parameters
    ----------
    cam_ptr, cam_obs : CSR of observations by image.  pt_ptr, pt_obs : by point.
    images : (a,) int64 image indices.  points : (b,) int64 point indices.
    stamp : (n_obs,) int64 scratch kept between calls, entries < ``tag``.
    tag : int, a value not yet in ``stamp`` (marks this call's observations).

    Returns
    -------
    (m,) int64 observation indices (what a step moving those variables changes).
    """
    total = 0
    for r in range(images.shape[0]):
        total += cam_ptr[images[r] + 1] - cam_ptr[images[r]]
    for r in range(points.shape[0]):
        total += pt_ptr[points[r] + 1] - pt_ptr[points[r]]
    out = np.empty(total, dtype=np.int64)
    pos = 0
    for r in range(images.shape[0]):
        for e in range(cam_ptr[images[r]], cam_ptr[images[r] + 1]):
            out[pos] = cam_obs[e]  # distinct: an observation has one image
            stamp[cam_obs[e]] = tag
            pos += 1
    for r in range(points.shape[0]):
        for e in range(pt_ptr[points[r]], pt_ptr[points[r] + 1]):
            i = pt_obs[e]
            if stamp[i] != tag:
                out[pos] = i
                pos += 1
    return out[:pos].copy()


@pjit
def moved_observations_scan(obs_image, obs_point, img_mark, pt_mark, tag, fixed_image, n_chunks):
    """:func:`moved_observations` by one scan of every observation, in index order.

    Cheaper than walking the images' and points' lists once a step moves a large
    share of the observations, and the list it gives is in memory order (the
    line search and the error update then read the arrays in order: Lund
    (L)-shaped, 1.7 M of 2.0 M observations, errors 8 ms against 44 ms).

    Parameters
    ----------
    obs_image, obs_point : (n_obs,) int64.
    img_mark : (n_images,) int64, pt_mark : (n_points,) int64: equal to ``tag``
        at the images and points that move (:func:`joint_direction`'s marks).
    tag : int.  fixed_image : int, the gauge image (its marks do not count).
    n_chunks : int >= 1, parallel chunks.

    Returns
    -------
    (m,) int64 sorted observation indices.
    """
    n = obs_image.shape[0]
    size = (n + n_chunks - 1) // n_chunks
    counts = np.zeros(n_chunks + 1, dtype=np.int64)
    for ch in prange(n_chunks):
        c = 0
        for i in range(ch * size, min(n, (ch + 1) * size)):
            j = obs_image[i]
            if (img_mark[j] == tag and j != fixed_image) or pt_mark[obs_point[i]] == tag:
                c += 1
        counts[ch + 1] = c
    for ch in range(n_chunks):
        counts[ch + 1] += counts[ch]
    out = np.empty(counts[n_chunks], dtype=np.int64)
    for ch in prange(n_chunks):
        pos = counts[ch]
        for i in range(ch * size, min(n, (ch + 1) * size)):
            j = obs_image[i]
            if (img_mark[j] == tag and j != fixed_image) or pt_mark[obs_point[i]] == tag:
                out[pos] = i
                pos += 1
    return out


# below this many moved observations per thread a chunk is not worth a thread
CHUNK_MIN = 2048


@pjit
def joint_line_search(R, focal, uv, obs_image, obs_point, t, X, dt, dX, moved, norm,
                      rel_tol, max_iter, n_threads):  # fmt: skip
    """Exact step along ``(dt, dX)`` over the observations it moves, on all threads.

    Parameters
    ----------
    R, focal, uv, obs_image, obs_point, t, X : as in :func:`active_gradients`.
    dt : (n_images, 3), dX : (n_points, 3) the direction.
    moved : (n_moved,) int64 observations whose image or point moves.
    norm : int.  rel_tol, max_iter : line-search settings.
    n_threads : int, threads for the evaluations (``numba.get_num_threads()``).

    Returns
    -------
    (alpha, f_alpha) : step and the max over the moved observations there.
    """
    n = moved.shape[0]
    u0 = np.empty((n, 2))
    u1 = np.empty((n, 2))
    z = np.empty(n)
    w = np.empty(n)
    for r in prange(n):
        i = moved[r]
        j = obs_image[i]
        k = obs_point[i]
        p1, p2, a3 = project_numerator(R[j], focal[j], uv[i], X[k], t[j])
        u0[r, 0] = p1
        u0[r, 1] = p2
        z[r] = a3
        da0 = R[j, 0, 0] * dX[k, 0] + R[j, 0, 1] * dX[k, 1] + R[j, 0, 2] * dX[k, 2] + dt[j, 0]
        da1 = R[j, 1, 0] * dX[k, 0] + R[j, 1, 1] * dX[k, 1] + R[j, 1, 2] * dX[k, 2] + dt[j, 1]
        da2 = R[j, 2, 0] * dX[k, 0] + R[j, 2, 1] * dX[k, 1] + R[j, 2, 2] * dX[k, 2] + dt[j, 2]
        u1[r, 0] = focal[j, 0] * (uv[i, 0] * da2 - da0)
        u1[r, 1] = focal[j, 1] * (uv[i, 1] * da2 - da1)
        w[r] = da2
    n_chunks = max(1, min(n_threads, n // CHUNK_MIN))
    alpha, f, _ = line_search_wide(u0, u1, z, w, n, norm, rel_tol, max_iter, n_chunks)
    return alpha, f
