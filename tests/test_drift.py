"""Errors left unevaluated by joint steps (kernels/drift.py): the bound holds, the
kernels match plain numpy, and a solve that uses them is the same bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SAMPLES, load_script

from krot_colmap import solver
from krot_colmap.colmap_io import extract, read_model
from krot_colmap.init import initial_solution
from krot_colmap.kernels.drift import (
    dirty_moved,
    drift_kappa,
    drift_reference,
    mark_dirty,
    moved_count,
    window_observations,
)
from krot_colmap.kernels.joint import moved_observations
from krot_colmap.kernels.residuals import NORM_CODES
from krot_colmap.options import SolverOptions
from krot_colmap.solver import residuals


@pytest.fixture(scope="module")
def sacre():
    p = extract(read_model(SAMPLES / "sacre-coeur")).problem
    t, X = initial_solution(p)
    r = solver.solve(p, t, X, SolverOptions(max_sweeps=3))
    return p, r.t, r.X


def _bound_constants(p, t, X, norm):
    """Plain numpy ``c_max``, ``depth_min`` and ``kappa`` of the bound."""
    j = p.obs_image
    a3 = np.einsum("mb,mb->m", p.R[j, 2], X[p.obs_point]) + t[j, 2]
    F = p.focal[j]
    cn = np.sqrt(F[:, 0] ** 2 * (1 + p.uv[:, 0] ** 2) + F[:, 1] ** 2 * (1 + p.uv[:, 1] ** 2))
    c_max = np.zeros(p.n_images)
    np.maximum.at(c_max, j, cn)
    depth_min = np.full(p.n_images, np.inf)
    np.minimum.at(depth_min, j, a3)
    return c_max, depth_min, np.sqrt(2.0) if norm == "1" else 1.0


@pytest.mark.parametrize("norm", ["2", "1", "inf"])
def test_the_bound_holds_along_a_path_of_image_moves(sacre, norm):
    """Points fixed, images moved along a path of random steps: every error stays
    within ``L_j D_j`` of its reference value while it stays below the max."""
    p, t0, X = sacre
    err0 = residuals(p, t0, X, norm)
    f_ref = err0.max()
    c_max, depth_min, kappa = _bound_constants(p, t0, X, norm)
    assert drift_kappa(NORM_CODES[norm]) == kappa
    rng = np.random.default_rng(1)
    t = t0.copy()
    D = np.zeros(p.n_images)
    scale = 2e-3 * np.median(depth_min)
    for _ in range(20):
        step = rng.normal(size=t.shape) * scale * rng.uniform(0, 1, (p.n_images, 1))
        t += step
        D += np.linalg.norm(step, axis=1)
        err = residuals(p, t, X, norm)
        j = p.obs_image
        L = (kappa * c_max[j] + f_ref) / (depth_min[j] - D[j])
        below = err < f_ref
        gap = np.abs(err - err0)[below] - (L * D[j])[below]
        assert gap.max() <= 1e-9 * f_ref
    assert np.abs(err - err0).max() > 0.05 * f_ref  # the path is long enough to test it


def test_reference_and_windows_match_numpy(sacre):
    p, t, X = sacre
    err = residuals(p, t, X)
    lo = 0.6 * err.max()
    c_max, depth_min, win_ptr, win_obs = drift_reference(
        p.R, p.focal, p.uv, p.obs_point, p.cam_ptr, p.cam_obs, t, X, err, lo
    )
    c_ref, d_ref, _ = _bound_constants(p, t, X, "2")
    np.testing.assert_allclose(c_max, c_ref, rtol=1e-14)
    np.testing.assert_allclose(depth_min, d_ref, rtol=1e-14)
    for j in range(p.n_images):
        w = win_obs[win_ptr[j] : win_ptr[j + 1]]
        mine = np.flatnonzero((p.obs_image == j) & (err >= lo))
        np.testing.assert_array_equal(np.sort(w), mine)
        assert np.all(np.diff(err[w]) <= 0.0)  # largest first


def test_window_observations_are_those_the_bound_cannot_clear(sacre):
    p, t, X = sacre
    err = residuals(p, t, X)
    f = err.max()
    lo = 0.5 * f
    c_max, depth_min, win_ptr, win_obs = drift_reference(
        p.R, p.focal, p.uv, p.obs_point, p.cam_ptr, p.cam_obs, t, X, err, lo
    )
    rng = np.random.default_rng(2)
    drift = rng.uniform(0, 2e-5, p.n_images) * np.median(depth_min)
    dirty = rng.uniform(size=p.n_points) < 0.2
    images = np.sort(rng.choice(p.n_images, 6, replace=False)).astype(np.int64)
    theta = 0.9 * f
    got, ok = window_observations(
        win_ptr, win_obs, err, p.obs_point, dirty, images, drift, c_max, depth_min, 1.0, f, lo, theta
    )
    assert ok
    j = p.obs_image
    slack = (c_max[j] + f) / (depth_min[j] - drift[j]) * drift[j]
    want = np.flatnonzero(np.isin(j, images) & ~dirty[p.obs_point] & (err + slack >= theta))
    assert want.size > 0
    np.testing.assert_array_equal(np.sort(got), want)
    # a drift that could carry the window's lower end to theta: rebuild
    far = drift.copy()
    far[images[0]] = (theta - lo) / (c_max[images[0]] + f) * depth_min[images[0]]
    assert not window_observations(
        win_ptr, win_obs, err, p.obs_point, dirty, images, far, c_max, depth_min, 1.0, f, lo, theta
    )[1]
    # depths that could halve: rebuild
    deep = drift.copy()
    deep[images[-1]] = 0.6 * depth_min[images[-1]]
    assert not window_observations(
        win_ptr, win_obs, err, p.obs_point, dirty, images, deep, c_max, depth_min, 1.0, f, 0.0, np.inf
    )[1]


def test_dirty_points_and_moved_counts(sacre):
    p = sacre[0]
    rng = np.random.default_rng(3)
    pt_dirty = np.zeros(p.n_points, dtype=np.bool_)
    buf = np.empty(p.n_obs, dtype=np.int64)
    first = np.sort(rng.choice(p.n_points, 40, replace=False)).astype(np.int64)
    n = mark_dirty(first, pt_dirty, p.pt_ptr, p.pt_obs, buf, 0)
    second = np.sort(np.concatenate([first[:10], rng.choice(p.n_points, 30, replace=False)]))
    second = np.unique(second).astype(np.int64)
    n = mark_dirty(second, pt_dirty, p.pt_ptr, p.pt_obs, buf, n)
    union = np.union1d(first, second)
    np.testing.assert_array_equal(np.flatnonzero(pt_dirty), union)
    np.testing.assert_array_equal(np.sort(buf[:n]), np.flatnonzero(np.isin(p.obs_point, union)))
    small = np.empty(3, dtype=np.int64)
    assert mark_dirty(first, np.zeros(p.n_points, dtype=np.bool_), p.pt_ptr, p.pt_obs, small, 0) == -1

    fixed = 0
    images = np.array([0, 2, 5], dtype=np.int64)
    points = second[:12]
    img_mark = np.zeros(p.n_images, dtype=np.int64)
    pt_mark = np.zeros(p.n_points, dtype=np.int64)
    img_mark[images] = 7
    pt_mark[points] = 7
    moving = images[images != fixed]
    stamp = np.zeros(p.n_obs, dtype=np.int64)
    moved = moved_observations(p.cam_ptr, p.cam_obs, p.pt_ptr, p.pt_obs, moving, points, stamp, 1)
    count = moved_count(moving, points, p.cam_ptr, p.pt_ptr, p.pt_obs, p.obs_image, img_mark, 7, fixed)
    assert count == moved.size
    got = dirty_moved(buf, n, p.obs_image, p.obs_point, img_mark, pt_mark, 7, fixed)
    want = np.intersect1d(buf[:n], moved)
    np.testing.assert_array_equal(np.sort(got), want)


def _solve_both(monkeypatch, p, t0, X0, opts, **drift_settings):
    """The same solve without and with the drift path; returns both and the drift run's steps."""
    monkeypatch.setattr(solver, "DRIFT_MIN_OBS", 10**15)
    plain = solver.solve(p, t0, X0, opts)
    monkeypatch.setattr(solver, "DRIFT_MIN_OBS", 0)
    for name, value in drift_settings.items():
        monkeypatch.setattr(solver, name, value)
    seen = []
    init = solver._Joint.__init__

    def keep(self, *a, **k):
        init(self, *a, **k)
        seen.append(self)

    monkeypatch.setattr(solver._Joint, "__init__", keep)
    drift = solver.solve(p, t0, X0, opts)
    return plain, drift, seen[0]


def _assert_same(plain, drift):
    assert (drift.sweeps, drift.joint_steps, drift.certified) == (plain.sweeps, plain.joint_steps, plain.certified)
    assert drift.history == plain.history
    np.testing.assert_array_equal(drift.t, plain.t)
    np.testing.assert_array_equal(drift.X, plain.X)
    np.testing.assert_array_equal(drift.errors, plain.errors)


@pytest.mark.parametrize(
    "norm, settings",
    [
        ("2", {}),
        ("1", {}),
        ("inf", {}),
        # windows so narrow and a dirty buffer so small that references are rebuilt
        # and dropped mid-phase
        ("2", {"DRIFT_WINDOW": 0.08, "DIRTY_SHARE": 40}),
    ],
)
def test_a_solve_with_unevaluated_errors_is_the_same_bit_for_bit(monkeypatch, sacre, norm, settings):
    p = sacre[0]
    t0, X0 = initial_solution(p)
    monkeypatch.setattr(solver, "SCREEN_MIN", 0)  # screened steps on a small model
    plain, drift, joint = _solve_both(monkeypatch, p, t0, X0, SolverOptions(norm=norm), **settings)
    _assert_same(plain, drift)
    assert plain.certified and plain.joint_steps > 50
    assert joint.drift_steps > 0.5 * joint.screened and joint.unevaluated > 0
    if settings:
        assert joint.references > 2 * plain.sweeps  # rebuilt within the joint phases


def test_a_synthetic_solve_with_unevaluated_errors_is_the_same_bit_for_bit(monkeypatch):
    bench_synth = load_script("bench_synth")
    p, _, _ = bench_synth.synthetic_problem(40, 3000, 10.0, seed=1)
    t0, X0 = initial_solution(p)
    monkeypatch.setattr(solver, "SCREEN_MIN", 2_000)
    plain, drift, joint = _solve_both(monkeypatch, p, t0, X0, SolverOptions(max_sweeps=40))
    _assert_same(plain, drift)
    assert joint.drift_steps > 20 and joint.unevaluated > 10 * joint.drift_steps
    # the screened observations are among those evaluated after each step (their
    # windows only grow with the drift): their max is read from those errors
    assert joint.screen_reevaluated == 0
    np.testing.assert_array_equal(drift.errors, residuals(p, drift.t, drift.X))
