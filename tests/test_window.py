"""The sweeps' window: only the points and observations near the max are re-solved.

``intersect_points`` on a subset against the full call, ``points_near`` against
numpy, the resection over the observations near the max against the slow
minimax of :mod:`naive` image by image, and the solve with the window against
the convex reference and, point by point, against the slow minimax triangulation.
"""

from __future__ import annotations

import naive
import numpy as np
import pytest
import reference
from conftest import SAMPLES

from krot_colmap.colmap_io import extract, read_model
from krot_colmap.init import initial_solution
from krot_colmap.kernels.fdm import FDM_EPS_MIN, FDM_EPS_START, FDM_MAX_ITER, FDM_TOL_CENTER
from krot_colmap.kernels.subproblems import (
    _fill_camera_problem,
    _fill_point_problem,
    intersect_points,
    points_near,
    resect_translations,
)
from krot_colmap.options import SolverOptions
from krot_colmap.solver import residuals, solve

FDM = (FDM_EPS_START, FDM_EPS_MIN, FDM_TOL_CENTER, FDM_MAX_ITER)


@pytest.fixture(scope="module")
def sacre_coeur():
    p = extract(read_model(SAMPLES / "sacre-coeur")).problem
    t0, X0 = initial_solution(p)
    return p, t0, X0


def _intersect(p, t, X, points, threads):
    f = np.full(p.n_points, -1.0)
    it = np.full(p.n_points, -1, dtype=np.int64)
    intersect_points(p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, t, X, points, 2, *FDM, f, it, threads)
    return f, it


@pytest.mark.parametrize("threads", [1, 2])
def test_intersect_points_on_a_subset_is_the_full_solve_there(sacre_coeur, threads):
    p, t0, X0 = sacre_coeur
    X_all = X0.copy()
    f_all, it_all = _intersect(p, t0, X_all, np.arange(p.n_points, dtype=np.int64), 1)
    sub = np.random.default_rng(0).choice(p.n_points, p.n_points // 3, replace=False)
    sub = np.sort(sub).astype(np.int64)
    X_sub = X0.copy()
    f_sub, it_sub = _intersect(p, t0, X_sub, sub, threads)
    # the same positions bit for bit at the subset, nothing written elsewhere
    np.testing.assert_array_equal(X_sub[sub], X_all[sub])
    np.testing.assert_array_equal(f_sub[sub], f_all[sub])
    np.testing.assert_array_equal(it_sub[sub], it_all[sub])
    rest = np.setdiff1d(np.arange(p.n_points), sub)
    np.testing.assert_array_equal(X_sub[rest], X0[rest])
    assert np.all(f_sub[rest] == -1.0) and np.all(it_sub[rest] == -1)
    # the value the kernel gives each point is its max residual there (up to rounding)
    err = residuals(p, t0, X_sub, "2")
    per_point = np.maximum.reduceat(err[p.pt_obs], p.pt_ptr[:-1])
    np.testing.assert_allclose(f_sub[sub], per_point[sub], rtol=1e-10)


def test_points_near_matches_numpy():
    rng = np.random.default_rng(1)
    n_points = 500
    lengths = rng.integers(1, 9, n_points)
    ptr = np.zeros(n_points + 1, dtype=np.int64)
    np.cumsum(lengths, out=ptr[1:])
    pt_obs = rng.permutation(ptr[-1]).astype(np.int64)
    err = rng.uniform(0.0, 2.0, ptr[-1])
    err[rng.choice(err.size, 5, replace=False)] = np.nan
    err[rng.choice(err.size, 3, replace=False)] = np.inf
    for lo in (0.5, 1.8, 1.99, 3.0):
        hit = np.array([np.any(~(err[pt_obs[ptr[k] : ptr[k + 1]]] < lo)) for k in range(n_points)])
        near = points_near(err, ptr, pt_obs, lo, True)
        rest = points_near(err, ptr, pt_obs, lo, False)
        np.testing.assert_array_equal(near, np.flatnonzero(hit))
        np.testing.assert_array_equal(rest, np.flatnonzero(~hit))
        assert near.dtype == np.int64 and rest.dtype == np.int64


def test_points_outside_the_window_end_at_their_own_minimax(sacre_coeur):
    """The points the window left out of the last sweeps are re-triangulated at the end:
    each is at its own minimax for the final translations (the slow reference)."""
    p, t0, X0 = sacre_coeur
    res = solve(p, t0, X0, SolverOptions(sweep_window=0.1))
    assert res.certified
    err = res.errors
    f = float(err.max())
    rest = points_near(err, p.pt_ptr, p.pt_obs, 0.9 * f, False)
    assert 0 < rest.size < p.n_points
    per_point = np.maximum.reduceat(err[p.pt_obs], p.pt_ptr[:-1])
    for k in np.random.default_rng(2).choice(rest, 25, replace=False):
        obs = p.pt_obs[p.pt_ptr[k] : p.pt_ptr[k + 1]]
        n = obs.size
        A, b, c, d = np.empty((n, 2, 3)), np.empty((n, 2)), np.empty((n, 3)), np.empty(n)
        _fill_point_problem(p.R, p.focal, p.uv, p.obs_image, res.t, obs, A, b, c, d)
        f_ref, _, lower = naive.subproblem_min(A, b, c, d, 2, res.X[k].copy())
        assert per_point[k] <= f_ref * (1.0 + 1e-4), (k, per_point[k], f_ref)
        assert per_point[k] >= lower * (1.0 - 1e-6), (k, per_point[k], lower)


def test_with_and_without_the_window_the_same_certified_optimum(sacre_coeur):
    p, t0, X0 = sacre_coeur
    finals = []
    for window in (1.0, 0.1):
        res = solve(p, t0, X0, SolverOptions(sweep_window=window))
        assert res.certified, (window, res.stationarity)
        finals.append(float(res.errors.max()))
        np.testing.assert_array_equal(res.errors, residuals(p, res.t, res.X, "2"))
    assert finals[1] == pytest.approx(finals[0], rel=1e-3)
    # the reference: both are within 0.1 % of the optimum
    args = (p.R, p.focal, p.uv, p.obs_image, p.obs_point)
    assert reference.certify_within(*args, max(finals), 1e-3, 2)


def _camera_problem(p, t, X, j):
    obs = p.cam_obs[p.cam_ptr[j] : p.cam_ptr[j + 1]]
    n = obs.size
    A, b, c, d = np.empty((n, 2, 3)), np.empty((n, 2)), np.empty((n, 3)), np.empty(n)
    _fill_camera_problem(p.R, p.focal, p.uv, p.obs_point, X, j, obs, A, b, c, d)
    return A, b, c, d


@pytest.fixture(scope="module")
def resection_case(tmp_path_factory, make_synthetic):
    """A small noisy scene with its points at their own optimum, and every image's
    minimax translation for them from the slow reference (``(f_ref, lower)``)."""
    path = tmp_path_factory.mktemp("resect") / "m"
    make_synthetic(path, num_images=8, num_points=60, noise_px=1.0, seed=5)
    p = extract(read_model(path)).problem
    t, X = initial_solution(p)
    _intersect(p, t, X, np.arange(p.n_points, dtype=np.int64), 2)
    refs = []
    for j in range(p.n_images):
        A, b, c, d = _camera_problem(p, t, X, j)
        f_ref, _, lower = naive.subproblem_min(A, b, c, d, 2, t[j].copy())
        refs.append((f_ref, lower))
    return p, t, X, refs


@pytest.mark.parametrize("window", [None, 0.1, 0.02])
def test_resection_over_the_observations_near_the_max_is_the_optimum_over_all(resection_case, window):
    """Each image resected over its observations within the window only is at its own
    minimax over all of them (the slow reference); an image with none keeps its translation."""
    p, t, X, refs = resection_case
    err = residuals(p, t, X, "2")
    f = float(err.max())
    lo = -np.inf if window is None else f * (1.0 - window)
    t_new = t.copy()
    f_cam = np.empty(p.n_images)
    it_cam = np.empty(p.n_images, dtype=np.int64)
    resect_translations(
        p.R, p.focal, p.uv, p.obs_point, p.cam_ptr, p.cam_obs, X, t_new, -1, 2, *FDM, err, lo, f_cam, it_cam, 2
    )  # fmt: skip
    err_new = residuals(p, t_new, X, "2")
    assert err_new.max() <= f * (1.0 + 1e-12)  # the max never rises
    cam_max = np.maximum.reduceat(err_new[p.cam_obs], p.cam_ptr[:-1])
    np.testing.assert_allclose(f_cam, cam_max, rtol=1e-10)
    solved = 0
    for j in range(p.n_images):
        obs = p.cam_obs[p.cam_ptr[j] : p.cam_ptr[j + 1]]
        if not np.any(~(err[obs] < lo)):
            np.testing.assert_array_equal(t_new[j], t[j])  # nothing near the max: kept
            assert it_cam[j] == 0
            continue
        f_ref, lower = refs[j]
        assert cam_max[j] <= f_ref * (1.0 + 1e-4), (j, cam_max[j], f_ref)
        assert cam_max[j] >= lower * (1.0 - 1e-6), (j, cam_max[j], lower)
        solved += 1
    assert solved >= 1
    if window == 0.02:
        assert solved < p.n_images  # the window left some image out
