"""The min-norm point as non-negative least squares (block principal pivoting, CGLS).

Compared with the convex QP over the simplex solved by Clarabel and with Wolfe's
algorithm on the same joint gradients; the optimality conditions of the weights
returned are checked from scratch.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_wolfe import _joint_case, _qp_min_norm

from krot_colmap.kernels import joint, wolfe
from krot_colmap.kernels.nnls import (
    CG_RETRY,
    CG_TOL,
    DEFLATE_GROUPS,
    STEP_TOLS,
    group_images,
    min_norm_nnls,
)


def _nnls(grad, obs_image, obs_point, init, **kw):
    """:func:`min_norm_nnls` on compact image and point ids."""
    _, img = np.unique(obs_image, return_inverse=True)
    _, pt = np.unique(obs_point, return_inverse=True)
    return min_norm_nnls(grad, img.astype(np.int64), pt.astype(np.int64), img.max() + 1, pt.max() + 1, init, **kw)


def _kkt_gap(V, w):
    """Largest violation of the min-norm point's optimality: ``<x, p_j> >= ||x||^2`` for
    every ``j``, with equality on the support."""
    x = V.T @ w
    v = V @ x
    xx = float(x @ x)
    return max(float(xx - v.min()), float(np.abs(v[w > 0] - xx).max()))


@pytest.mark.parametrize(
    "k, n_images, n_points, drift",
    [(60, 8, 40, 0.5), (300, 30, 140, 0.6), (800, 120, 500, 0.3), (1500, 400, 700, 0.2), (400, 40, 150, 2.0)],
)
def test_nnls_matches_the_qp_and_wolfe(k, n_images, n_points, drift):
    rng = np.random.default_rng(k + n_images)
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, n_images, n_points, drift)
    w, sq, ok = _nnls(grad, obs_image, obs_point, np.zeros(k))
    assert ok
    assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
    assert sq == pytest.approx(float(np.sum((V.T @ w) ** 2)), rel=1e-10, abs=1e-16)
    assert _kkt_gap(V, w) < 1e-10
    _, img = np.unique(obs_image, return_inverse=True)
    _, pt = np.unique(obs_point, return_inverse=True)
    w_wolfe = np.empty(k)
    sq_wolfe = wolfe.min_norm_point_sparse(grad, img.astype(np.int64), pt.astype(np.int64), img.max() + 1,
                                           pt.max() + 1, w_wolfe, 50 + 5 * k, np.zeros(k), np.empty((0, 0)))  # fmt: skip
    assert sq == pytest.approx(sq_wolfe, rel=1e-8, abs=1e-14)
    assert np.linalg.norm(V.T @ (w - w_wolfe)) <= 1e-6 * np.sqrt(max(sq_wolfe, 1e-12))
    if k <= 400:  # the interior-point reference (dense Gram matrix)
        _, sq_ref = _qp_min_norm(np.ascontiguousarray(V @ V.T))
        assert sq <= sq_ref + 1e-8 * max(sq_ref, 1e-6) + 1e-10


def test_origin_inside_the_hull_gives_a_zero_min_norm_point():
    """The certificate's case: zero in the hull (a stationary point)."""
    rng = np.random.default_rng(5)
    k = 500
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, 20, 60, 0.0)
    w, sq, ok = _nnls(grad, obs_image, obs_point, np.zeros(k))
    assert ok
    _, sq_ref = _qp_min_norm(np.ascontiguousarray(V @ V.T))
    assert sq_ref < 1e-12  # the case is what it says
    assert np.linalg.norm(V.T @ w) < 1e-6


def test_a_warm_start_from_perturbed_weights_gives_the_same_point():
    rng = np.random.default_rng(21)
    k = 700
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, 90, 300, 0.4)
    w_cold, sq_cold, ok = _nnls(grad, obs_image, obs_point, np.zeros(k))
    assert ok
    init = w_cold * rng.uniform(0.5, 1.5, k)
    init[rng.choice(k, k // 5, replace=False)] = 0.0  # some pieces new to the step
    w, sq, ok = _nnls(grad, obs_image, obs_point, init)
    assert ok
    assert sq == pytest.approx(sq_cold, rel=1e-9, abs=1e-15)
    assert _kkt_gap(V, w) < 1e-10


def test_duplicate_pieces_still_give_the_min_norm_point():
    rng = np.random.default_rng(22)
    k = 400
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, 40, 160, 0.6)
    for a in range(1, 40):  # exact copies: the normal matrix of the free set is singular
        obs_image[a], obs_point[a], grad[a] = obs_image[0], obs_point[0], grad[0]
        V[a] = V[0]
    w, m = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k))
    assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
    assert m == pytest.approx(float(np.linalg.norm(V.T @ w)), rel=1e-9, abs=1e-13)
    _, sq_ref = _qp_min_norm(np.ascontiguousarray(V @ V.T))
    assert m**2 <= sq_ref + 1e-8 * max(sq_ref, 1e-6) + 1e-10


def test_joint_min_norm_falls_back_to_wolfe_when_nnls_fails(monkeypatch):
    rng = np.random.default_rng(23)
    k = 400
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, 40, 160, 0.6)
    assert k >= joint.NNLS_MIN
    nnls_min = joint.NNLS_MIN
    calls = []

    def failing(*args):
        calls.append(1)
        return np.zeros(k), 0.0, False

    w_nnls, m_nnls = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k))
    monkeypatch.setattr(joint, "_joint_nnls", failing)
    w, m = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k))
    assert calls  # the NNLS path was tried first
    monkeypatch.setattr(joint, "NNLS_MIN", 10**9)
    w_wolfe, m_wolfe = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k))
    assert np.array_equal(w, w_wolfe) and m == m_wolfe  # Wolfe's answer, bit for bit
    monkeypatch.setattr(joint, "NNLS_MIN", nnls_min)
    calls.clear()
    w_none, m_none = joint.joint_min_norm(obs, grad, obs_image, obs_point, 50 + 5 * k, np.zeros(k), fallback=False)
    assert calls and m_none == np.inf and not w_none.any()  # no Wolfe without the fallback
    assert m_nnls == pytest.approx(m_wolfe, rel=1e-8, abs=1e-13)


@pytest.mark.parametrize("grouped", [False, True])
@pytest.mark.parametrize("cg_tol", [*STEP_TOLS, CG_RETRY])
@pytest.mark.parametrize("k, n_images, n_points, drift", [(800, 120, 500, 0.3), (1500, 400, 700, 0.2)])
def test_a_step_s_loose_solve_bounds_the_min_norm_point_from_above(k, n_images, n_points, drift, cg_tol, grouped):
    """The joint steps' loose last solves (``STEP_TOLS``, then ``CG_RETRY``) still
    return convex weights, so the norm they report is that of a point of the hull:
    never below the exact one.  With groups of images, the loose solves from zero
    here run past ``PLAIN_FIRST`` iterations and go on deflated."""
    rng = np.random.default_rng(k)
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, n_images, n_points, drift)
    w, sq, ok = _nnls(grad, obs_image, obs_point, np.zeros(k))
    _, img = np.unique(obs_image, return_inverse=True)
    group = rng.integers(0, DEFLATE_GROUPS, img.max() + 1)[img] if grouped else None
    w_loose, sq_loose, ok_loose = _nnls(grad, obs_image, obs_point, np.zeros(k), cg_tol=cg_tol, group=group)
    assert ok and ok_loose
    assert np.all(w_loose >= 0.0) and abs(w_loose.sum() - 1.0) < 1e-12
    assert sq_loose == pytest.approx(float(np.sum((V.T @ w_loose) ** 2)), rel=1e-10, abs=1e-16)
    assert sq_loose >= sq * (1 - 1e-12)
    assert sq_loose == pytest.approx(sq, rel=1e-3)


@pytest.mark.parametrize("cg_tol", [CG_RETRY, CG_TOL])
@pytest.mark.parametrize("k, n_images, n_points, drift", [(800, 120, 500, 0.3), (1500, 400, 700, 0.2)])
def test_deflated_tight_solves_give_the_same_point(k, n_images, n_points, drift, cg_tol):
    """The tight solves deflated by groups of images (from a warm start, as a joint
    step's) reach the undeflated point: the same norm and the optimality conditions."""
    rng = np.random.default_rng(k + 7)
    obs, grad, obs_image, obs_point, V = _joint_case(rng, k, n_images, n_points, drift)
    w_ref, sq_ref, ok = _nnls(grad, obs_image, obs_point, np.zeros(k))
    assert ok
    init = w_ref * rng.uniform(0.8, 1.2, k)
    _, img = np.unique(obs_image, return_inverse=True)
    for n_groups in (1, 8, 32):
        group = rng.integers(0, n_groups, img.max() + 1)[img]  # groups of images
        w, sq, ok = _nnls(grad, obs_image, obs_point, init, cg_tol=cg_tol, group=group)
        assert ok
        assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
        assert sq == pytest.approx(float(np.sum((V.T @ w) ** 2)), rel=1e-10, abs=1e-16)
        assert sq >= sq_ref * (1 - 1e-9) - 1e-16  # a point of the hull
        if cg_tol == CG_TOL:
            assert sq == pytest.approx(sq_ref, rel=1e-9, abs=1e-15)
            assert _kkt_gap(V, w) < 1e-10


def test_group_images_splits_neighbours_in_space():
    rng = np.random.default_rng(3)
    angles = rng.permutation(np.linspace(0.0, 2 * np.pi, 64, endpoint=False))  # a ring, shuffled
    centres = np.stack([4 * np.cos(angles), rng.uniform(-0.1, 0.1, 64), 4 * np.sin(angles)], axis=1)
    label = group_images(centres, 8)
    assert label.shape == (64,) and label.dtype == np.int64
    assert np.array_equal(np.bincount(label), np.full(8, 8))  # median cuts: equal parts
    for g in range(8):  # each group an arc of the ring: 8 consecutive angles
        a = np.sort(angles[label == g])
        gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
        assert np.sum(gaps > 1.5 * 2 * np.pi / 64) == 1
    assert np.array_equal(group_images(centres[:1], 8), [0])
    assert np.array_equal(group_images(centres, 1), np.zeros(64, dtype=np.int64))
