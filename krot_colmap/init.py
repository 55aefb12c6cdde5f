"""Starting translations and points from rotations and observations alone.

The linear known-rotation solve (:mod:`krot_colmap.kernels.linear`), reweighted
by the inverse depths of the previous solve so that its rows approach the pixel
errors, followed by a depth repair that moves any image back along its optical
axis until every observation lies strictly in front of it.  No convex solver,
no initial poses.
"""

from __future__ import annotations

import numba
import numpy as np

from .kernels.linear import back_substitute, cholesky_solve, schur_system
from .kernels.residuals import depths
from .problem import Problem


def weighted_linear_solve(
    problem: Problem, weight: np.ndarray, fixed_image: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """One weighted linear least-squares solve, ``t[fixed_image] = 0``, mean depth 1.

    Parameters
    ----------
    problem : the rotations and tracks.
    weight : (n_obs,) float64 row weights of the linear equations.
    fixed_image : the image whose translation fixes the gauge.

    Returns
    -------
    t : (n_images, 3) float64.  X : (n_points, 3) float64.  Not finite where
    the weighted system is singular.
    """
    p = problem
    cam_index = np.full(p.n_images, -1, dtype=np.int64)
    free = np.array([j for j in range(p.n_images) if j != fixed_image], dtype=np.int64)
    cam_index[free] = np.arange(free.size)
    S, rhs, Hkk_inv, sk = schur_system(
        p.R, p.focal, p.uv, p.obs_image, p.obs_point, p.pt_ptr, p.pt_obs,
        weight, cam_index, free.size, numba.get_num_threads(),
    )  # fmt: skip
    reg = 1e-12 * np.trace(S) / max(S.shape[0], 1)
    S[np.diag_indices_from(S)] += reg
    # S is symmetric positive definite unless the weighted system is singular:
    # Cholesky takes half the flops of LU (Lund (L): 3,621 unknowns)
    try:
        z = cholesky_solve(np.linalg.cholesky(S), rhs)
    except np.linalg.LinAlgError:
        try:
            z = np.linalg.solve(S, rhs)
        except np.linalg.LinAlgError:
            z = np.linalg.lstsq(S, rhs, rcond=None)[0]
    t = np.zeros((p.n_images, 3))
    t[free] = z.reshape(-1, 3)
    X = np.zeros((p.n_points, 3))
    back_substitute(
        p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, weight, t, Hkk_inv, sk, X,
        numba.get_num_threads(),
    )  # fmt: skip
    dep = np.empty(p.n_obs)
    depths(p.R, p.obs_image, p.obs_point, t, X, dep)
    total = dep.sum()
    if np.isfinite(total) and total != 0.0:
        s = p.n_obs / total
        t *= s
        X *= s
    return t, X


def linear_solve(
    problem: Problem, fixed_image: int = 0, reweight_iters: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Linear least-squares start with ``t[fixed_image] = 0`` and mean depth 1.

    The unweighted solve, then ``reweight_iters`` solves weighted by the inverse
    depths of the previous one.  One is enough: a second left the start's max
    error the same to 0.1 % on Tower (7.772 px against 7.771), lund-street,
    sacre-coeur and crane-mast, and cost the Lund (L)-shaped synthetic 1.8 s and
    3.7 s in two runs, a third to a half of its start (each solve a Schur
    complement of 3,621 translations).  Without any, the start's max is
    1.15-2.3x higher on those models (lund-street: 8.17 px against 3.50).

    Returns
    -------
    t : (n_images, 3) float64.  X : (n_points, 3) float64.
    """
    p = problem
    weight = np.ones(p.n_obs)
    dep = np.empty(p.n_obs)
    for it in range(reweight_iters + 1):
        t, X = weighted_linear_solve(p, weight, fixed_image)
        if it == reweight_iters:
            break
        depths(p.R, p.obs_image, p.obs_point, t, X, dep)
        if not np.all(np.isfinite(dep)):
            break
        weight = 1.0 / np.maximum(np.abs(dep), 1e-3)
    return t, X


def repair_depths(
    problem: Problem, t: np.ndarray, X: np.ndarray, margin: float = 1e-3
) -> int:
    """Move images back along their optical axes until every depth >= margin.

    ``margin`` is relative to the median absolute depth.  Works in place on
    ``t``; returns the number of images moved.
    """
    p = problem
    dep = np.empty(p.n_obs)
    depths(p.R, p.obs_image, p.obs_point, t, X, dep)
    scale = float(np.median(np.abs(dep))) if dep.size else 1.0
    if not np.isfinite(scale) or scale <= 0:
        scale = 1.0
    need = margin * scale
    min_dep = np.full(p.n_images, np.inf)
    np.minimum.at(min_dep, p.obs_image, dep)
    move = np.flatnonzero(min_dep < need)
    t[move, 2] += need - min_dep[move]
    return int(move.size)


def initial_solution(problem: Problem, fixed_image: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Linear solve, then depth repair: every depth strictly positive."""
    t, X = linear_solve(problem, fixed_image)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(X))):
        t = np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)
        X = np.nan_to_num(X, nan=0.0, posinf=0.0, neginf=0.0)
    repair_depths(problem, t, X)
    return t, X
