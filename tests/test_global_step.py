"""Global reweighted linear (Lawson) steps: monotone, gauge-safe, and they undo a bent start.

Errors are checked with the slow numpy twin in ``tests/naive.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import naive  # noqa: E402
from test_kernels import random_scene  # noqa: E402

from krot_colmap.global_step import _to_linear_gauge, lawson_steps  # noqa: E402
from krot_colmap.init import linear_solve, weighted_linear_solve  # noqa: E402
from krot_colmap.kernels.linear import cholesky_solve, schur_system  # noqa: E402
from krot_colmap.options import SolverOptions  # noqa: E402
from krot_colmap.problem import build_problem  # noqa: E402
from krot_colmap.solver import solve  # noqa: E402


def _scene(seed, noise_px=1.0, n_im=10, n_pt=150):
    rng = np.random.default_rng(seed)
    R, focal, uv, oi, op, t, X, C = random_scene(rng, n_im, n_pt, noise_px=noise_px)
    problem = build_problem(R, focal, uv, oi, op, np.arange(n_im) + 1, np.arange(n_pt) + 100)
    return problem, t, X, rng


def _max_err(p, t, X, norm=2):
    return naive.reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, norm).max()


def _dense_system(p, weight, cam_index):
    """``(J, s)``: the weighted linear system built row by row, the free translations
    (``cam_index`` >= 0) first, then the points; ``s`` the gradient of the sum of depths."""
    n_t = 3 * int((cam_index >= 0).sum())
    J = np.zeros((2 * p.n_obs, n_t + 3 * p.n_points))
    s = np.zeros(J.shape[1])
    for i in range(p.n_obs):
        j, k = p.obs_image[i], p.obs_point[i]
        x, y = p.uv[i]
        fx, fy = p.focal[j]
        rows = weight[i] * np.array([fx * np.array([-1.0, 0.0, x]), fy * np.array([0.0, -1.0, y])])
        c = cam_index[j]
        if c >= 0:
            J[2 * i : 2 * i + 2, 3 * c : 3 * c + 3] = rows
            s[3 * c + 2] += 1.0
        J[2 * i : 2 * i + 2, n_t + 3 * k : n_t + 3 * k + 3] = rows @ p.R[j]
        s[n_t + 3 * k : n_t + 3 * k + 3] += p.R[j][2]
    return J, s


def _dense_schur(p, weight, fixed):
    """``(cam_index, S_ref, rhs_ref)``: the free images' positions with ``fixed`` the gauge,
    and ``H_tt - H_tX H_XX^-1 H_Xt`` and ``s_t - H_tX H_XX^-1 s_X`` of :func:`_dense_system`."""
    free = [j for j in range(p.n_images) if j != fixed]
    cam_index = np.full(p.n_images, -1)
    cam_index[free] = np.arange(len(free))
    n_t = 3 * len(free)
    J, s = _dense_system(p, weight, cam_index)
    H = J.T @ J
    HXX_inv = np.linalg.inv(H[n_t:, n_t:])
    S_ref = H[:n_t, :n_t] - H[:n_t, n_t:] @ HXX_inv @ H[n_t:, :n_t]
    rhs_ref = s[:n_t] - H[:n_t, n_t:] @ HXX_inv @ s[n_t:]
    return cam_index, S_ref, rhs_ref


def _bent_start(p, t, X, rng, amount=0.15):
    """The true solution bent at large scale: a smooth warp of the points, cameras moved too."""
    Xb = X + amount * np.sin(X[:, [1, 2, 0]]) * np.array([1.0, -0.7, 0.5])
    tb = t + amount * rng.standard_normal(t.shape)
    return tb, Xb


def test_gauge_change_keeps_every_error():
    p, t, X, rng = _scene(1)
    t2, X2 = _to_linear_gauge(p, t * 3.0, X * 3.0 + 0.0, 0)
    e1 = naive.reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, 2)
    e2 = naive.reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t2, X2, 2)
    np.testing.assert_allclose(e2, e1, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(t2[0], 0.0, atol=1e-12)


def test_unit_weights_are_the_plain_linear_solve():
    p, *_ = _scene(2)
    t1, X1 = weighted_linear_solve(p, np.ones(p.n_obs))
    t2, X2 = linear_solve(p, reweight_iters=0)
    np.testing.assert_allclose(t1, t2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(X1, X2, rtol=1e-10, atol=1e-12)


def test_weighted_linear_solve_matches_dense_least_squares():
    """The Schur-complement solve against the dense normal equations built row by row:
    minimise ``sum_i w_i^2 ||F_j (x_i a3 - a12)||^2`` with ``t_0 = 0`` and mean depth 1,
    i.e. ``z = H^-1 s`` rescaled (``s`` the gradient of the sum of depths)."""
    p, t, X, rng = _scene(5, noise_px=2.0, n_im=7, n_pt=60)
    weight = rng.uniform(0.3, 3.0, p.n_obs)
    n_t = 3 * (p.n_images - 1)
    J, s = _dense_system(p, weight, np.arange(p.n_images) - 1)
    z = np.linalg.solve(J.T @ J, s)
    z *= p.n_obs / (s @ z)  # sum of depths = n_obs
    t_ref = np.zeros((p.n_images, 3))
    t_ref[1:] = z[:n_t].reshape(-1, 3)
    X_ref = z[n_t:].reshape(-1, 3)
    t1, X1 = weighted_linear_solve(p, weight, 0)
    scale = np.abs(X_ref).max()
    np.testing.assert_allclose(t1, t_ref, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(X1, X_ref, rtol=0, atol=1e-9 * scale)


def test_schur_system_is_the_same_bit_for_bit_with_any_number_of_slots():
    """Each slot owns the rows (and its own copy of ``rhs``) of the images ``c % n_slots``:
    the sums run in point order whatever the slot count, so every bit is the same."""
    p, *_ = _scene(6, noise_px=2.0, n_im=9, n_pt=120)
    weight = np.random.default_rng(7).uniform(0.3, 3.0, p.n_obs)
    cam_index = np.arange(p.n_images) - 1  # image 0 fixed
    args = (p.R, p.focal, p.uv, p.obs_image, p.obs_point, p.pt_ptr, p.pt_obs, weight, cam_index, p.n_images - 1)
    ref = schur_system(*args, 1)
    assert np.count_nonzero(ref[1]) > p.n_images  # rhs is more than the depths' +1 per image
    for n_slots in (2, 3, 5, 64):
        out = schur_system(*args, n_slots)
        for a, b in zip(ref, out, strict=True):
            assert np.array_equal(a, b)


def test_schur_system_is_the_dense_schur_complement_with_any_fixed_image():
    """``S`` and ``rhs`` against ``H_tt - H_tX H_XX^-1 H_Xt`` and ``s_t - H_tX H_XX^-1 s_X``
    of the dense normal matrix built row by row, the gauge image in the middle (its
    column -1 among the packed blocks) and at the end; ``S`` symmetric, exactly so
    outside the 3x3 diagonal blocks (each summed whole, as the pairs come)."""
    p, t, X, rng = _scene(8, noise_px=2.0, n_im=8, n_pt=70)
    weight = rng.uniform(0.3, 3.0, p.n_obs)
    for fixed in (3, p.n_images - 1):
        cam_index, S_ref, rhs_ref = _dense_schur(p, weight, fixed)
        n_free = p.n_images - 1
        S, rhs, _, _ = schur_system(
            p.R, p.focal, p.uv, p.obs_image, p.obs_point, p.pt_ptr, p.pt_obs, weight, cam_index, n_free, 2
        )  # fmt: skip
        scale = np.abs(S_ref).max()
        off = np.kron(1 - np.eye(n_free), np.ones((3, 3))).astype(bool)
        assert np.array_equal(S[off], S.T[off])
        np.testing.assert_allclose(S, S.T, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(S, S_ref, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(rhs, rhs_ref, rtol=0, atol=1e-9 * np.abs(rhs_ref).max())


def test_schur_system_sorts_each_track_and_keeps_a_second_observation_in_one_image():
    """The rows of a point are sorted by image inside the kernel: observations in
    any order, and a point with two observations in one image (``build_problem`` keeps
    both), give the dense Schur complement, the same with any number of slots."""
    rng = np.random.default_rng(21)
    R, focal, uv, oi, op, t, X, C = random_scene(rng, 7, 60, noise_px=2.0)
    dup = np.flatnonzero(op == op[5])[:2]  # two observations of one point: each again,
    uv = np.concatenate([uv, uv[dup] + rng.normal(0.0, 0.01, (dup.size, 2))])  # moved a little
    oi = np.concatenate([oi, oi[dup]])
    op = np.concatenate([op, op[dup]])
    order = rng.permutation(op.size)  # tracks out of image order
    p = build_problem(R, focal, uv[order], oi[order], op[order], np.arange(7) + 1, np.arange(60) + 100)
    assert np.any(np.diff(p.obs_image[p.pt_obs])[np.diff(p.obs_point[p.pt_obs]) == 0] < 0)
    weight = rng.uniform(0.3, 3.0, p.n_obs)
    cam_index, S_ref, rhs_ref = _dense_schur(p, weight, fixed=2)
    args = (p.R, p.focal, p.uv, p.obs_image, p.obs_point, p.pt_ptr, p.pt_obs, weight, cam_index, p.n_images - 1)
    S, rhs, _, _ = schur_system(*args, 1)
    scale = np.abs(S_ref).max()
    np.testing.assert_allclose(S, S_ref, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(rhs, rhs_ref, rtol=0, atol=1e-9 * np.abs(rhs_ref).max())
    for n_slots in (2, 3):
        for a, b in zip(schur_system(*args, n_slots), (S, rhs), strict=False):
            assert np.array_equal(a, b)


def test_cholesky_solve_matches_numpy():
    rng = np.random.default_rng(11)
    for m in (1, 3, 40, 201):
        A = rng.standard_normal((m, m))
        S = A @ A.T + m * np.eye(m)
        b = rng.standard_normal(m)
        z = cholesky_solve(np.linalg.cholesky(S), b)
        np.testing.assert_allclose(z, np.linalg.solve(S, b), rtol=1e-10, atol=1e-12)


def test_weighted_solve_falls_back_where_the_system_is_not_positive_definite(monkeypatch):
    """A reduced matrix that Cholesky refuses goes to LU (and to least squares where LU
    refuses too): the same solution as the Cholesky path, to rounding."""
    p, t, X, rng = _scene(9)
    weight = rng.uniform(0.5, 2.0, p.n_obs)
    t_chol, X_chol = weighted_linear_solve(p, weight, 0)

    def refuse(*args):
        raise np.linalg.LinAlgError("not positive definite")

    monkeypatch.setattr(np.linalg, "cholesky", refuse)
    t_lu, X_lu = weighted_linear_solve(p, weight, 0)
    monkeypatch.setattr(np.linalg, "solve", refuse)
    t_ls, X_ls = weighted_linear_solve(p, weight, 0)
    for a, b in ((t_lu, t_chol), (X_lu, X_chol), (t_ls, t_chol), (X_ls, X_chol)):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10 * np.abs(X_chol).max())


@pytest.mark.parametrize("norm", ["2", "1", "inf"])
def test_steps_never_raise_the_max_and_undo_a_bent_start(norm):
    code = {"2": 2, "1": 1, "inf": 0}[norm]
    p, t, X, rng = _scene(3)
    tb, Xb = _bent_start(p, t, X, rng)
    assert np.all(naive.reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, tb, Xb, code) < np.inf)
    f0 = _max_err(p, tb, Xb, code)
    t1, X1, steps, history = lawson_steps(p, tb, Xb, norm)
    f1 = _max_err(p, t1, X1, code)
    assert history[0] == pytest.approx(f0, rel=1e-12)
    assert history[-1] == pytest.approx(f1, rel=1e-9)
    assert len(history) == steps + 1
    assert all(b < a for a, b in zip(history, history[1:], strict=False))
    assert steps >= 1
    # the start is off by a large-scale bend; the global steps land near the noise level
    f_true = _max_err(p, t, X, code)
    assert f1 < 0.5 * f0, (f0, f1)
    assert f1 < 3.0 * f_true, (f1, f_true)


def test_zero_steps_and_exact_start_change_nothing():
    p, t, X, rng = _scene(4, noise_px=0.0)
    t1, X1, steps, history = lawson_steps(p, t, X, "2", max_steps=0)
    assert steps == 0 and t1 is t and X1 is X
    # exact data: a zero max has nothing to improve; the linear solve's rounding (1e-7 px)
    # may take one step of real gain, and the next stops the steps (a gain below 2 %)
    t2, X2, steps, history = lawson_steps(p, *linear_solve(p), "2")
    gains = [1.0 - b / a for a, b in zip(history[:-1], history[1:], strict=True)]
    assert steps <= 2 and sum(g >= 0.02 for g in gains) <= 1 and _max_err(p, t2, X2) < 1e-6


def test_solve_with_and_without_global_steps_reach_the_same_optimum():
    p, t, X, rng = _scene(5)
    tb, Xb = _bent_start(p, t, X, rng)
    a = solve(p, tb, Xb, SolverOptions(global_steps=8))
    b = solve(p, tb, Xb, SolverOptions(global_steps=0))
    assert a.certified and b.certified
    fa, fb = float(a.errors.max()), float(b.errors.max())
    assert fa == pytest.approx(fb, rel=2e-3)
    assert a.global_steps >= 1 and b.global_steps == 0
    assert a.history[: a.global_steps + 1] == sorted(a.history[: a.global_steps + 1], reverse=True)
