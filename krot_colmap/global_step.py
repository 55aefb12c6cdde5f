"""Global reweighted linear steps (Lawson's algorithm) before the sweeps.

Resection-intersection is block coordinate descent: each sweep only moves one
point or one image against the others held fixed, so a start that is wrong at
large scale (the whole scene bent or stretched) is corrected a little per sweep,
over hundreds of sweeps.  A global step moves everything at once.

Each step solves the linear known-rotation system (:mod:`krot_colmap.init`) with
row weights ``sqrt(lam_i) / depth_i``: the inverse depths make its rows pixel
errors, and Lawson's weights ``lam`` (multiplied by each error over the max at
every step) concentrate it on the largest errors, towards the minimax solution.
The step is then an exact line search from the current solution towards that
least-squares solution over every observation, so the max error never rises.
Steps stop when one lowers the max by less than ``min_gain``.
"""

from __future__ import annotations

import numba
import numpy as np

from .init import weighted_linear_solve
from .kernels.fdm import LS_MAX_ITER, LS_REL_TOL
from .kernels.joint import joint_line_search
from .kernels.residuals import NORM_CODES, depths, reprojection_errors
from .problem import Problem


def _to_linear_gauge(p: Problem, t: np.ndarray, X: np.ndarray, fixed_image: int):
    """Same errors, ``t[fixed_image] = 0`` and mean depth 1 (the linear solve's gauge)."""
    c = p.R[fixed_image].T @ t[fixed_image]
    X = X + c
    t = t - np.einsum("jab,b->ja", p.R, c)
    dep = np.empty(p.n_obs)
    depths(p.R, p.obs_image, p.obs_point, t, X, dep)
    s = p.n_obs / dep.sum()
    return np.ascontiguousarray(t * s), np.ascontiguousarray(X * s)


def lawson_steps(
    problem: Problem,
    t: np.ndarray,
    X: np.ndarray,
    norm: str = "2",
    max_steps: int = 8,
    min_gain: float = 0.02,
    power: float = 2.0,
    floor: float = 1e-2,
    fixed_image: int = 0,
) -> tuple[np.ndarray, np.ndarray, int, list[float]]:
    """Lower the max error by global reweighted linear steps.

    Parameters
    ----------
    problem : the rotations and tracks.
    t : (n_images, 3), X : (n_points, 3): a start with positive depths.
    norm : the pixel error norm of the max being lowered.
    max_steps : cap on steps.
    min_gain : stop after a step that lowers the max by less than this fraction.
    power : the first step's weights are ``(error / max) ** power``.
    floor : weights are kept at or above ``floor`` times the largest, so that
        no point loses all its rows (its position would be undetermined).
    fixed_image : gauge image of the linear solves.

    Returns
    -------
    t, X : the new solution (the linear solve's gauge).
    steps : steps that lowered the max.
    history : the max error before and after each step taken.
    """
    p = problem
    code = NORM_CODES[norm]
    err = np.empty(p.n_obs)
    reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, code, err)
    f = float(err.max()) if err.size else 0.0
    history = [f]
    if max_steps <= 0 or not np.isfinite(f) or f <= 0.0:
        return t, X, 0, history
    t, X = _to_linear_gauge(p, t, X, fixed_image)
    all_obs = np.arange(p.n_obs, dtype=np.int64)
    dep = np.empty(p.n_obs)
    lam = np.maximum((err / f) ** power, floor)
    steps = 0
    for _ in range(max_steps):
        depths(p.R, p.obs_image, p.obs_point, t, X, dep)
        t_ls, X_ls = weighted_linear_solve(p, np.sqrt(lam) / dep, fixed_image)
        if not (np.all(np.isfinite(t_ls)) and np.all(np.isfinite(X_ls))):
            break
        dt = t_ls - t
        dX = X_ls - X
        alpha, f_new = joint_line_search(
            p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, dt, dX, all_obs, code,
            LS_REL_TOL, LS_MAX_ITER, numba.get_num_threads(),
        )  # fmt: skip
        if not (alpha > 0.0 and np.isfinite(f_new) and f_new < f):
            break
        t_new, X_new = _to_linear_gauge(p, t + alpha * dt, X + alpha * dX, fixed_image)
        reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t_new, X_new, code, err)
        if not float(err.max()) < f:  # a gain lost to rounding in the gauge change
            break
        t, X = t_new, X_new
        f_old, f = f, float(err.max())
        history.append(f)
        steps += 1
        if f > f_old * (1.0 - min_gain):
            break
        lam = lam * (err / f)
        lam = np.maximum(lam / lam.max(), floor)
    return t, X, steps, history
