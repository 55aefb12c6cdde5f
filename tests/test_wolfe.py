"""Wolfe's min-norm point with the updated Cholesky factor, on corrals of hundreds.

The joint problem's min-norm points have supports of 100-300 nearly orthogonal
vectors; these tests build such sets (and harder ones) and compare with the
convex QP ``min w^T G w`` over the simplex solved by Clarabel.
"""

from __future__ import annotations

import clarabel
import numpy as np
import pytest
from scipy import sparse

from krot_colmap.kernels import wolfe


def _qp_min_norm(gram):
    """Reference: ``min ||sum w_i p_i||^2`` over the simplex, by Clarabel."""
    k = gram.shape[0]
    P = sparse.csc_matrix(np.triu(gram + gram.T))  # Clarabel: 1/2 x^T P x, upper triangle
    q = np.zeros(k)
    A = sparse.csc_matrix(np.vstack([np.ones((1, k)), -np.eye(k)]))
    b = np.concatenate([[1.0], np.zeros(k)])
    cones = [clarabel.ZeroConeT(1), clarabel.NonnegativeConeT(k)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = 1e-12
    settings.tol_gap_rel = 1e-12
    settings.tol_feas = 1e-12
    sol = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
    w = np.maximum(np.asarray(sol.x), 0.0)
    w /= w.sum()
    return w, float(w @ gram @ w)


def _sparse_like(rng, k, n_images, n_points):
    """Vectors shaped like joint gradients: 3 entries on an image, 3 on a point."""
    dim = 3 * (n_images + n_points)
    V = np.zeros((k, dim))
    for a in range(k):
        j = rng.integers(n_images)
        p = rng.integers(n_points)
        g = rng.standard_normal(6)
        g[:3] += 1.5  # a common drift on the image part: the origin is often outside
        g /= np.linalg.norm(g)
        V[a, 3 * j : 3 * j + 3] = g[:3]
        V[a, 3 * (n_images + p) : 3 * (n_images + p) + 3] = g[3:]
    return V


@pytest.mark.parametrize("case", range(6))
def test_large_corrals_match_the_qp(case):
    rng = np.random.default_rng(1000 + case)
    k = [40, 120, 250, 80, 200, 160][case]
    if case < 3:
        V = _sparse_like(rng, k, n_images=max(3, k // 8), n_points=k)
    elif case == 3:  # dense, far from the origin
        V = rng.standard_normal((k, 30)) + 3.0 * rng.standard_normal(30)
    elif case == 4:  # the origin inside the hull
        V = rng.standard_normal((k, 50)) + rng.standard_normal(50)
        V -= rng.dirichlet(np.ones(k)) @ V
    else:  # duplicates and near-duplicates
        V = _sparse_like(rng, k, 10, k // 2)
        V[rng.integers(0, k, k // 4)] = V[0] * (1 + 1e-13)
    gram = np.ascontiguousarray(V @ V.T)
    w = np.full(k, np.nan)
    sq = wolfe.min_norm_point_chol(gram, k, w, 50 + 5 * k, np.zeros(k))
    w_ref, sq_ref = _qp_min_norm(gram)
    assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
    assert sq == pytest.approx(w @ gram @ w, abs=1e-12)
    # the same min-norm point (unique even where the weights are not)
    scale = max(sq_ref, 1e-6)
    assert sq <= sq_ref + 1e-8 * scale + 1e-10, (sq, sq_ref)
    assert np.linalg.norm(V.T @ w - V.T @ w_ref) <= 1e-4 * np.sqrt(scale) + 1e-5


def test_warm_start_gives_the_same_point_in_fewer_steps():
    rng = np.random.default_rng(7)
    k = 200
    V = _sparse_like(rng, k, 25, 200)
    gram = np.ascontiguousarray(V @ V.T)
    w_cold = np.empty(k)
    sq_cold = wolfe.min_norm_point_chol(gram, k, w_cold, 50 + 5 * k, np.zeros(k))
    # the next step's problem: slightly moved vectors, warm from the last weights
    V2 = V + 1e-3 * rng.standard_normal(V.shape) * (V != 0)
    gram2 = np.ascontiguousarray(V2 @ V2.T)
    w_a = np.empty(k)
    w_b = np.empty(k)
    sq_a = wolfe.min_norm_point_chol(gram2, k, w_a, 50 + 5 * k, np.zeros(k))
    sq_b = wolfe.min_norm_point_chol(gram2, k, w_b, 50 + 5 * k, w_cold)
    assert sq_b == pytest.approx(sq_a, rel=1e-7, abs=1e-12)
    np.testing.assert_allclose(V2.T @ w_b, V2.T @ w_a, atol=1e-6)
    assert sq_cold > 0.0


def test_factor_updates_match_a_fresh_cholesky():
    rng = np.random.default_rng(3)
    k = 12
    V = rng.standard_normal((k, 20))
    gram = V @ V.T
    L = np.zeros((k + 1, k + 1))
    for s in range(k):
        assert wolfe._chol_add(L, s, np.ascontiguousarray(gram[:s, s]), gram[s, s])
    keep = list(range(k))
    for pos in (5, 0, 7, 3, len(keep) - 5):
        wolfe._chol_delete(L, len(keep), pos)
        del keep[pos]
        s = len(keep)
        M = 1.0 + gram[np.ix_(keep, keep)]
        low = np.tril(L[:s, :s])
        np.testing.assert_allclose(low @ low.T, M, atol=1e-10)
        # affine weights solve M y = e up to scale
        mu = np.empty(k + 1)
        tmp = np.empty(k + 1)
        wolfe._affine(L, s, mu, tmp)
        y = np.linalg.solve(M, np.ones(s))
        np.testing.assert_allclose(mu[:s], y / y.sum(), atol=1e-10)


@pytest.mark.parametrize("case", range(4))
def test_sparse_front_end_matches_the_gram_front_end(case):
    """The joint-gradient front end (no Gram matrix) finds the dense one's point."""
    rng = np.random.default_rng(50 + case)
    k = [30, 150, 300, 220][case]
    n_images = max(2, k // [4, 8, 20, 2][case])
    n_points = max(2, k // [1, 2, 3, 6][case])
    img = rng.integers(0, n_images, k)
    pt = rng.integers(0, n_points, k)
    grad = rng.standard_normal((k, 6))
    grad[:, :3] += [1.5, 0.0, 0.0, 0.7][case]
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    V = np.zeros((k, 3 * (n_images + n_points)))
    for a in range(k):
        V[a, 3 * img[a] : 3 * img[a] + 3] = grad[a, :3]
        V[a, 3 * (n_images + pt[a]) : 3 * (n_images + pt[a]) + 3] = grad[a, 3:]
    gram = np.ascontiguousarray(V @ V.T)
    w_d = np.empty(k)
    sq_d = wolfe.min_norm_point_chol(gram, k, w_d, 50 + 5 * k, np.zeros(k))
    w_s = np.empty(k)
    none = np.empty((0, 0))
    sq_s = wolfe.min_norm_point_sparse(grad, img, pt, n_images, n_points, w_s, 50 + 5 * k, np.zeros(k), none)
    assert np.all(w_s >= 0.0) and abs(w_s.sum() - 1.0) < 1e-12
    assert sq_s == pytest.approx(float(np.sum((V.T @ w_s) ** 2)), abs=1e-12)
    assert sq_s == pytest.approx(sq_d, rel=1e-8, abs=1e-12)
    np.testing.assert_allclose(V.T @ w_s, V.T @ w_d, atol=1e-6)
    _, sq_ref = _qp_min_norm(gram)
    assert sq_s <= sq_ref + 1e-8 * max(sq_ref, 1e-6) + 1e-10
    # a warm start from the answer stays there
    w_w = np.empty(k)
    sq_w = wolfe.min_norm_point_sparse(grad, img, pt, n_images, n_points, w_w, 50 + 5 * k, w_s, none)
    assert sq_w == pytest.approx(sq_s, rel=1e-8, abs=1e-12)


def test_a_lapack_factor_of_the_warm_corral_gives_the_same_point():
    rng = np.random.default_rng(11)
    k = 400
    img = rng.integers(0, 40, k)
    pt = rng.integers(0, 150, k)
    grad = rng.standard_normal((k, 6))
    grad[:, 0] += 0.8
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    none = np.empty((0, 0))
    w_cold = np.empty(k)
    sq_cold = wolfe.min_norm_point_sparse(grad, img, pt, 40, 150, w_cold, 50 + 5 * k, np.zeros(k), none)
    # the next step: moved vectors, warm from the last weights (plus some extra ones)
    grad2 = grad + 1e-3 * rng.standard_normal(grad.shape)
    grad2 /= np.linalg.norm(grad2, axis=1, keepdims=True)
    init = w_cold.copy()
    init[rng.integers(0, k, 30)] += 1e-3
    warm = np.flatnonzero(init > 0.0)
    assert warm.size > 64
    M = wolfe.joint_gram(grad2, img, pt, warm)
    V = np.zeros((k, 3 * 190))
    for a in range(k):
        V[a, 3 * img[a] : 3 * img[a] + 3] = grad2[a, :3]
        V[a, 3 * (40 + pt[a]) : 3 * (40 + pt[a]) + 3] = grad2[a, 3:]
    np.testing.assert_allclose(M, 1.0 + (V @ V.T)[np.ix_(warm, warm)], atol=1e-14)
    factor = np.linalg.cholesky(M)
    w_a = np.empty(k)
    w_b = np.empty(k)
    sq_a = wolfe.min_norm_point_sparse(grad2, img, pt, 40, 150, w_a, 50 + 5 * k, init, none)
    sq_b = wolfe.min_norm_point_sparse(grad2, img, pt, 40, 150, w_b, 50 + 5 * k, init, factor)
    assert sq_b == pytest.approx(sq_a, rel=1e-8, abs=1e-13)
    np.testing.assert_allclose(V.T @ w_b, V.T @ w_a, atol=1e-7)
    assert sq_cold > 0.0 and np.all(w_b >= 0.0) and abs(w_b.sum() - 1.0) < 1e-12


def test_joint_gram_by_groups_equals_the_gram_column_by_column():
    """The image and point groups' products give the matrix of one column scan each,
    bit for bit (shared images, shared points, and both)."""
    rng = np.random.default_rng(12)
    k = 300
    img = rng.integers(0, 25, k)
    pt = rng.integers(0, 120, k)
    grad = rng.standard_normal((k, 6))
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    corral = np.sort(rng.choice(k, 220, replace=False)).astype(np.int64)
    corral = np.concatenate([corral[::2], corral[1::2]])  # not in index order
    M = wolfe.joint_gram(grad, img, pt, corral)
    col = np.empty(corral.size)
    ref = np.empty_like(M)
    for b in range(corral.size):
        wolfe._joint_col(grad, img, pt, corral, corral.size, corral[b], col)
        ref[:, b] = 1.0 + col
    assert np.array_equal(M, ref)


def _joint_case(rng, k, n_images, n_points, drift):
    obs_image = rng.integers(0, n_images, k).astype(np.int64)
    obs_point = rng.integers(0, n_points, k).astype(np.int64)
    grad = rng.standard_normal((k, 6))
    grad[:, 0] += drift
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    V = np.zeros((k, 3 * (n_images + n_points)))
    for a in range(k):
        V[a, 3 * obs_image[a] : 3 * obs_image[a] + 3] = grad[a, :3]
        V[a, 3 * (n_images + obs_point[a]) : 3 * (n_images + obs_point[a]) + 3] = grad[a, 3:]
    return np.arange(k, dtype=np.int64), grad, obs_image, obs_point, V


@pytest.mark.parametrize("duplicates", [False, True])
def test_a_warm_start_with_new_pieces_finds_the_cold_point(duplicates, monkeypatch):
    """New pieces join the warm corral inside its one factor (or, where that factor
    fails on dependent vectors, one at a time): the same min-norm point as a cold start."""
    from krot_colmap.kernels import joint
    from krot_colmap.kernels.joint import FACTOR_MIN, joint_min_norm

    monkeypatch.setattr(joint, "NNLS_MIN", 10**9)  # Wolfe's path (tests/test_nnls.py: the other)

    rng = np.random.default_rng(13)
    k = 360
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, 30, 140, 0.6)
    if duplicates:  # two copies of a piece: the batch factor is singular
        obs_image[1], obs_point[1], grad[1] = obs_image[0], obs_point[0], grad[0]
        V[1] = V[0]
    w_cold, m_cold = joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k))
    init = w_cold.copy()
    new = rng.choice(np.flatnonzero(w_cold == 0.0), 40, replace=False)
    init[w_cold > 0.0] *= rng.uniform(0.5, 1.5, int((w_cold > 0.0).sum()))
    init[new] = 0.0
    init[: k // 4] = 0.0  # a quarter of the pieces are new to this step
    assert (init > 0.0).sum() >= FACTOR_MIN
    w, m = joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, init)
    assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
    assert m == pytest.approx(float(np.linalg.norm(V.T @ w)), rel=1e-9, abs=1e-13)
    assert m == pytest.approx(m_cold, rel=1e-8, abs=1e-12)
    _, sq_ref = _qp_min_norm(np.ascontiguousarray(V @ V.T))
    assert m**2 <= sq_ref + 1e-8 * max(sq_ref, 1e-6) + 1e-10


def test_a_first_corral_with_many_leaving_vectors_is_pruned_to_the_same_point(monkeypatch):
    """All pieces in the warm start, most not in the support: they leave in one step
    (one new factor), and Wolfe still ends at the cold start's point."""
    from krot_colmap.kernels import joint

    monkeypatch.setattr(joint, "NNLS_MIN", 10**9)  # Wolfe's path (tests/test_nnls.py: the other)

    rng = np.random.default_rng(14)
    k = 300
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, 25, 120, 1.2)
    w_cold, m_cold = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k))
    assert (w_cold == 0.0).sum() > 2 * joint.PRUNE_MIN
    init = rng.uniform(0.5, 1.5, k)
    corral = np.arange(k)
    low = joint._corral_factor(grad, obs_image[obs], obs_point[obs], corral)
    kept, low_kept = joint._prune(grad, obs_image[obs], obs_point[obs], corral, low)
    assert kept.size < k - joint.PRUNE_MIN
    M = wolfe.joint_gram(grad, obs_image[obs], obs_point[obs], kept)
    np.testing.assert_allclose(low_kept @ low_kept.T, M, atol=1e-10)
    w, m = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, init)
    assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
    assert m == pytest.approx(float(np.linalg.norm(V.T @ w)), rel=1e-9, abs=1e-13)
    assert m == pytest.approx(m_cold, rel=1e-8, abs=1e-12)
