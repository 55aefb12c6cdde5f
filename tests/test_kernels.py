"""The numba kernels against the slow references in :mod:`naive`.

Every test draws its data from a seeded generator.  Norm codes: 2 (Euclidean),
1, 0 (maximum norm).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import naive  # noqa: E402

from krot_colmap.init import linear_solve  # noqa: E402
from krot_colmap.kernels import fdm, joint, line_search, meb, residuals, subproblems  # noqa: E402
from krot_colmap.kernels.band import screen_positions  # noqa: E402
from krot_colmap.problem import build_problem  # noqa: E402

NORMS = [2, 1, 0]
NORM_IDS = ["l2", "l1", "linf"]

# mean FDM steps per instance, filled by the FDM tests (printed with ``-s``)
FDM_STEPS: dict[tuple[str, int], float] = {}


# ---------------------------------------------------------------------------
# synthetic data
# ---------------------------------------------------------------------------


def look_at(centre, target, rng):
    """Rotation (cam_from_world) of a camera at ``centre`` whose optical axis
    points at ``target``, with a random roll."""
    zc = target - centre
    zc /= np.linalg.norm(zc)
    tmp = rng.standard_normal(3)
    xc = tmp - (tmp @ zc) * zc
    xc /= np.linalg.norm(xc)
    yc = np.cross(zc, xc)
    return np.stack([xc, yc, zc])


def random_scene(rng, n_images, n_points, noise_px, min_track=2):
    """Cameras on a shell around a point cloud, every track of length >= min_track.

    Returns R, focal, uv, obs_image, obs_point, t_true, X_true, C_true.
    """
    X = 0.7 * rng.standard_normal((n_points, 3))
    R = np.empty((n_images, 3, 3))
    t = np.empty((n_images, 3))
    C = np.empty((n_images, 3))
    focal = 1000.0 * rng.uniform(0.8, 1.2, (n_images, 2))
    for j in range(n_images):
        c = rng.standard_normal(3)
        c *= rng.uniform(5.0, 9.0) / np.linalg.norm(c)
        C[j] = c
        R[j] = look_at(c, 0.3 * rng.standard_normal(3), rng)
        t[j] = -R[j] @ c
    obs_image, obs_point, uv = [], [], []
    for k in range(n_points):
        ims = rng.choice(n_images, size=int(rng.integers(min_track, n_images + 1)), replace=False)
        for j in sorted(ims):
            a = R[j] @ X[k] + t[j]
            assert a[2] > 0
            obs_image.append(j)
            obs_point.append(k)
            uv.append(a[:2] / a[2] + noise_px * rng.standard_normal(2) / focal[j])
    return (
        R,
        focal,
        np.asarray(uv),
        np.asarray(obs_image, dtype=np.int64),
        np.asarray(obs_point, dtype=np.int64),
        t,
        X,
        C,
    )


def point_problem(rng, n_cams, noise_px):
    """Triangulation sub-problem of one point seen by ``n_cams`` cameras.

    Returns (A, b, c, d, X_true) built by ``subproblems._fill_point_problem``.
    """
    R, focal, uv, obs_image, _, t, X, _ = random_scene(rng, n_cams, 1, noise_px, min_track=n_cams)
    obs = np.arange(n_cams, dtype=np.int64)
    A = np.empty((n_cams, 2, 3))
    b = np.empty((n_cams, 2))
    c = np.empty((n_cams, 3))
    d = np.empty(n_cams)
    subproblems._fill_point_problem(R, focal, uv, obs_image, t, obs, A, b, c, d)
    return A, b, c, d, X[0].copy()


def camera_problem(rng, n_pts, noise_px):
    """Resection sub-problem of image 0 seeing ``n_pts`` points.

    Returns (A, b, c, d, t_true) built by ``subproblems._fill_camera_problem``.
    """
    R, focal, uv, obs_image, obs_point, t, X, _ = random_scene(rng, 2, n_pts, noise_px, 2)
    obs = np.flatnonzero(obs_image == 0).astype(np.int64)
    n = obs.size
    A = np.empty((n, 2, 3))
    b = np.empty((n, 2))
    c = np.empty((n, 3))
    d = np.empty(n)
    subproblems._fill_camera_problem(R, focal, uv, obs_point, X, 0, obs, A, b, c, d)
    return A, b, c, d, t[0].copy()


def unit_rows(V):
    return np.ascontiguousarray(V / np.linalg.norm(V, axis=1, keepdims=True))


def random_unit_set(rng, k, kind):
    """k unit vectors: spread over the sphere (origin often inside the hull),
    clustered around an axis (a proper cap), or nearly identical."""
    axis = unit_rows(rng.standard_normal((1, 3)))[0]
    if kind == 0:
        return unit_rows(rng.standard_normal((k, 3)))
    if kind == 1:
        return unit_rows(axis + rng.uniform(0.1, 1.5) * rng.standard_normal((k, 3)))
    return unit_rows(axis + 0.05 * rng.standard_normal((k, 3)))


# ---------------------------------------------------------------------------
# 1. reprojection errors
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_reprojection_errors_match_naive(norm):
    rng = np.random.default_rng(100 + norm)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 6, 40, noise_px=3.0)
    t = t + 0.05 * rng.standard_normal(t.shape)
    X = X + 0.05 * rng.standard_normal(X.shape)
    # put a few points behind a camera (negative depth) and one exactly on its
    # principal plane (zero depth): both must give inf
    behind = rng.choice(40, 5, replace=False)
    k0 = behind[4]
    j0 = oi[op == k0][0]
    R[j0] = np.eye(3)
    X[k0] = [0.3, -0.2, -t[j0, 2]]  # depth exactly 0 in image j0
    for k in behind[:4]:
        j = oi[op == k][0]
        C = -R[j].T @ t[j]
        X[k] = C - 2.0 * R[j][2]  # on the optical axis, behind the camera
    out = np.empty(len(uv))
    residuals.reprojection_errors(R, focal, uv, oi, op, t, X, norm, out)
    ref = naive.reprojection_errors(R, focal, uv, oi, op, t, X, norm)
    assert np.isinf(ref).sum() >= 5
    np.testing.assert_array_equal(np.isinf(out), np.isinf(ref))
    fin = np.isfinite(ref)
    np.testing.assert_allclose(out[fin], ref[fin], rtol=1e-12, atol=1e-12)
    assert np.all(out[~fin] == np.inf)


def test_reprojection_errors_norms_differ():
    """The norm code is honoured (guards against a kernel ignoring it)."""
    rng = np.random.default_rng(7)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 4, 10, noise_px=5.0)
    outs = []
    for norm in NORMS:
        out = np.empty(len(uv))
        residuals.reprojection_errors(R, focal, uv, oi, op, t, X, norm, out)
        outs.append(out)
    l2, l1, linf = outs
    assert np.all(linf <= l2 + 1e-12) and np.all(l2 <= l1 + 1e-12)
    assert np.any(l1 > l2 * 1.01) and np.any(l2 > linf * 1.01)


# ---------------------------------------------------------------------------
# 2. gradients and the sub-problem formulation
# ---------------------------------------------------------------------------


def _fd_direction(fun, v, h=1e-6):
    """Normalised negative central-difference gradient."""
    g = -naive.central_gradient(fun, v, h)
    return g / np.linalg.norm(g)


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_joint_active_gradients_match_finite_differences(norm):
    rng = np.random.default_rng(200 + norm)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 3, 5, noise_px=5.0)
    t = t + 0.05 * rng.standard_normal(t.shape)
    X = X + 0.05 * rng.standard_normal(X.shape)
    fixed = 1
    cand = np.arange(len(uv), dtype=np.int64)
    obs, grad, value = joint.active_gradients(
        R, focal, uv, oi, op, t, X, norm, cand, -np.inf, fixed
    )
    patterns = naive.piece_sign_patterns(norm)
    assert len(obs) == len(uv) * len(patterns)
    err = np.linalg.norm(grad, axis=1) - 1.0
    assert np.max(np.abs(err)) < 1e-12
    resid = naive.reprojection_errors(R, focal, uv, oi, op, t, X, norm)
    seen_max = np.zeros(len(uv), dtype=bool)
    for r in range(len(obs)):
        i = int(obs[r])
        j, k = int(oi[i]), int(op[i])
        vals = np.array([naive.piece_value(R[j], focal[j], uv[i], t[j], X[k], s) for s in patterns])
        q = int(np.argmin(np.abs(vals - value[r])))
        assert abs(vals[q] - value[r]) <= 1e-10 * max(1.0, abs(value[r]))
        s = patterns[q]

        def piece(v, i=i, j=j, s=s):
            return naive.piece_value(R[j], focal[j], uv[i], v[:3], v[3:], s)

        g_fd = -naive.central_gradient(piece, np.concatenate([t[j], X[k]]), 1e-6)
        if j == fixed:
            g_fd[:3] = 0.0
        g_fd /= np.linalg.norm(g_fd)
        assert np.linalg.norm(grad[r] - g_fd) < 1e-6, (r, grad[r], g_fd)
        if q == int(np.argmax(vals)):
            # the maximal piece is the residual itself: its gradient is the
            # finite-difference gradient of the naive residual
            seen_max[i] = True
            assert value[r] == pytest.approx(resid[i], rel=1e-12)

            def res(v, i=i, j=j):
                return naive.residual(R[j], focal[j], uv[i], v[:3], v[3:], norm)

            g_res = -naive.central_gradient(res, np.concatenate([t[j], X[k]]), 1e-6)
            if j == fixed:
                g_res[:3] = 0.0
            g_res /= np.linalg.norm(g_res)
            assert np.linalg.norm(grad[r] - g_res) < 1e-6
    assert seen_max.all()


def test_joint_direction_and_step_match_dense_numpy():
    """The sparse direction and update equal ``np.add.at`` into zeros and a dense
    ``t += alpha dt`` bit for bit; the scratch is left zero for the next step."""
    rng = np.random.default_rng(220)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 6, 40, noise_px=3.0)
    n_im, n_pt = len(t), len(X)
    img_mark = np.zeros(n_im, dtype=np.int64)
    pt_mark = np.zeros(n_pt, dtype=np.int64)
    dt = np.zeros((n_im, 3))
    dX = np.zeros((n_pt, 3))
    fixed = 2
    for tag in range(1, 6):
        obs = np.sort(rng.choice(len(uv), 15, replace=False)).astype(np.int64)
        obs = np.concatenate([obs, obs[:3]])  # repeated observations (several pieces)
        grad = rng.standard_normal((len(obs), 6))
        grad[oi[obs] == fixed, :3] = 0.0  # as active_gradients gives them
        coef = rng.uniform(0.1, 1.0, len(obs))
        ref_dt = np.zeros((n_im, 3))
        ref_dX = np.zeros((n_pt, 3))
        np.add.at(ref_dt, oi[obs], grad[:, :3] * coef[:, None])
        np.add.at(ref_dX, op[obs], grad[:, 3:] * coef[:, None])
        images, points = joint.joint_direction(obs, grad, coef, oi, op, fixed, dt, dX, img_mark, pt_mark, tag)
        ref_images = np.unique(oi[obs])
        np.testing.assert_array_equal(images, ref_images[ref_images != fixed])
        np.testing.assert_array_equal(points, np.unique(op[obs]))
        np.testing.assert_array_equal(dt, ref_dt)
        np.testing.assert_array_equal(dX, ref_dX)
        alpha = float(rng.uniform(0.01, 0.1))
        t_ref = t + alpha * ref_dt
        X_ref = X + alpha * ref_dX
        if tag % 2:
            joint.apply_step(t, X, dt, dX, alpha, images, points)
            np.testing.assert_array_equal(t, t_ref)
            np.testing.assert_array_equal(X, X_ref)
        else:  # a step not taken: only the scratch is cleared
            joint.clear_direction(dt, dX, images, points)
        assert not dt.any() and not dX.any()


def test_moved_observations_by_scan_match_the_lists_and_screen_positions():
    """The scan over every observation gives the same moved set as the walk over the
    images' and points' lists (sorted, without the gauge image's own observations)."""
    rng = np.random.default_rng(221)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 8, 60, noise_px=1.0)
    p = build_problem(R, focal, uv, oi, op, np.arange(len(t)) + 1, np.arange(len(X)) + 100)
    img_mark = np.zeros(p.n_images, dtype=np.int64)
    pt_mark = np.zeros(p.n_points, dtype=np.int64)
    stamp = np.zeros(p.n_obs, dtype=np.int64)
    fixed = 3
    for tag in range(1, 8):
        images = np.sort(rng.choice(p.n_images, int(rng.integers(0, 4)), replace=False)).astype(np.int64)
        points = np.sort(rng.choice(p.n_points, int(rng.integers(0, 20)), replace=False)).astype(np.int64)
        img_mark[images] = tag
        img_mark[fixed] = tag  # joint_direction marks the gauge image too
        pt_mark[points] = tag
        moving = images[images != fixed]
        walk = joint.moved_observations(p.cam_ptr, p.cam_obs, p.pt_ptr, p.pt_obs, moving, points, stamp, tag)
        for n_chunks in (1, 3, 7):
            scan = joint.moved_observations_scan(p.obs_image, p.obs_point, img_mark, pt_mark, tag, fixed, n_chunks)
            np.testing.assert_array_equal(scan, np.sort(walk))
        err = rng.uniform(0.0, 2.0, p.n_obs)
        pos = screen_positions(err, scan, 1.2)
        np.testing.assert_array_equal(pos, np.flatnonzero(err[scan] >= 1.2))


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_joint_active_gradients_threshold(norm):
    """Exactly the pieces at or above ``thresh`` among ``cand`` come back."""
    rng = np.random.default_rng(210 + norm)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 4, 12, noise_px=5.0)
    cand = np.arange(0, len(uv), 2, dtype=np.int64)
    resid = naive.reprojection_errors(R, focal, uv, oi, op, t, X, norm)
    _, _, all_values = joint.active_gradients(R, focal, uv, oi, op, t, X, norm, cand, -np.inf, -1)
    # a threshold equal to one piece's value ("at or above": it is kept)
    thresh = float(np.sort(all_values)[len(all_values) // 2 + len(all_values) // 4])
    obs, grad, value = joint.active_gradients(R, focal, uv, oi, op, t, X, norm, cand, thresh, -1)
    assert thresh in value
    expected = 0
    for i in cand:
        j, k = oi[i], op[i]
        for s in naive.piece_sign_patterns(norm):
            v = naive.piece_value(R[j], focal[j], uv[i], t[j], X[k], s)
            assert abs(v - thresh) > 1e-9 * thresh or v == pytest.approx(thresh, rel=1e-12)
            if v >= thresh * (1 - 1e-12):
                expected += 1
    assert len(obs) == expected > 0
    assert np.all(value >= thresh)
    assert set(obs.tolist()) <= set(cand.tolist())
    assert set(obs.tolist()) == {int(i) for i in cand if resid[i] >= thresh * (1 - 1e-12)}


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_point_subproblem_formulation(norm):
    """``||A x + b||_p / (c.x + d)`` of Int_k is the naive residual with X_k = x."""
    rng = np.random.default_rng(300 + norm)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 5, 8, noise_px=4.0)
    for k in range(X.shape[0]):
        obs = np.flatnonzero(op == k).astype(np.int64)
        n = obs.size
        A, b, c, d = np.empty((n, 2, 3)), np.empty((n, 2)), np.empty((n, 3)), np.empty(n)
        subproblems._fill_point_problem(R, focal, uv, oi, t, obs, A, b, c, d)
        for x in (X[k], X[k] + 0.2 * rng.standard_normal(3)):
            sub = naive.subproblem_values(A, b, c, d, norm, x)
            ref = [naive.residual(R[oi[i]], focal[oi[i]], uv[i], t[oi[i]], x, norm) for i in obs]
            np.testing.assert_allclose(sub, ref, rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(
                c @ x + d, [(R[oi[i]] @ x + t[oi[i]])[2] for i in obs], rtol=1e-12, atol=1e-12
            )


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_camera_subproblem_formulation(norm):
    """``||A x + b||_p / (c.x + d)`` of Res_j is the naive residual with t_j = x."""
    rng = np.random.default_rng(310 + norm)
    R, focal, uv, oi, op, t, X, _ = random_scene(rng, 4, 12, noise_px=4.0)
    for j in range(R.shape[0]):
        obs = np.flatnonzero(oi == j).astype(np.int64)
        n = obs.size
        A, b, c, d = np.empty((n, 2, 3)), np.empty((n, 2)), np.empty((n, 3)), np.empty(n)
        subproblems._fill_camera_problem(R, focal, uv, op, X, j, obs, A, b, c, d)
        for x in (t[j], t[j] + 0.2 * rng.standard_normal(3)):
            sub = naive.subproblem_values(A, b, c, d, norm, x)
            ref = [naive.residual(R[j], focal[j], uv[i], x, X[op[i]], norm) for i in obs]
            np.testing.assert_allclose(sub, ref, rtol=1e-10, atol=1e-9)


def _single_active_start(rng, make, norm, gap=1e-3):
    """A sub-problem and a start whose largest piece is strictly the largest
    (by a relative ``gap``), so FDM's first direction is its negative gradient."""
    patterns = naive.piece_sign_patterns(norm)
    while True:
        A, b, c, d, x_true = make(rng)
        x0 = x_true + 0.3 * rng.standard_normal(3)
        z = c @ x0 + d
        if np.any(z <= 0):
            continue
        u = A @ x0 + b
        vals = []
        for i in range(len(d)):
            for s in patterns:
                vals.append(np.hypot(*u[i]) / z[i] if s is None else (np.asarray(s) @ u[i]) / z[i])
        vals = np.sort(vals)
        if vals[-2] < vals[-1] * (1.0 - gap):
            return A, b, c, d, x0


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
@pytest.mark.parametrize("kind", ["point", "camera"])
def test_fdm_first_direction_is_subproblem_gradient(norm, kind):
    """One FDM step with a single active piece moves along the normalised
    negative finite-difference gradient of the naive sub-problem max."""
    rng = np.random.default_rng(400 + norm + (10 if kind == "camera" else 0))

    def make(r):
        if kind == "point":
            return point_problem(r, int(r.integers(3, 9)), 5.0)
        return camera_problem(r, int(r.integers(4, 12)), 5.0)

    for _ in range(5):
        A, b, c, d, x0 = _single_active_start(rng, make, norm)
        x = x0.copy()
        f, steps = fdm.fdm_solve(A, b, c, d, len(d), x, norm, 1e-12, 1e-12, fdm.FDM_TOL_CENTER, 1)
        assert steps == 1
        step = x - x0
        assert np.linalg.norm(step) > 1e-6
        g = _fd_direction(lambda v, P=(A, b, c, d): naive.subproblem_max(*P, norm, v), x0)
        assert np.linalg.norm(step / np.linalg.norm(step) - g) < 1e-6
        assert f == pytest.approx(naive.subproblem_max(A, b, c, d, norm, x), rel=1e-12)
        assert f < naive.subproblem_max(A, b, c, d, norm, x0)


# ---------------------------------------------------------------------------
# 3. minimum enclosing ball and min-norm point
# ---------------------------------------------------------------------------


def _check_meb(fun, G, k, atol=1e-9):
    nrm, *centre = fun(G, k)
    out = np.array(centre)
    ref = naive.meb_center_bruteforce(G[:k])
    assert np.linalg.norm(out - ref) < atol, (G[:k].tolist(), out, ref)
    assert nrm == pytest.approx(np.linalg.norm(out), abs=1e-12)
    return out


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_meb_center_small_random(k):
    rng = np.random.default_rng(500 + k)
    n_origin = 0
    for trial in range(150):
        G = random_unit_set(rng, k, trial % 3)
        out = _check_meb(meb.meb_center_small, G, k)
        n_origin += np.linalg.norm(out) < 1e-9
    if k == 4:
        assert n_origin >= 3  # the origin-inside-the-tetrahedron case was met


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6])
def test_meb_center_random(k):
    rng = np.random.default_rng(510 + k)
    for trial in range(120):
        _check_meb(meb.meb_center, random_unit_set(rng, k, trial % 3), k)


def test_meb_center_uses_only_first_k_rows():
    rng = np.random.default_rng(520)
    G = unit_rows(rng.standard_normal((8, 3)))
    for k in (2, 3, 4, 5):
        _check_meb(meb.meb_center, G, k)


@pytest.mark.parametrize("fun", [meb.meb_center_small, meb.meb_center], ids=["small", "full"])
def test_meb_special_cases(fun):
    e1, e2, e3 = np.eye(3)
    s = 1.0 / math.sqrt(2.0)
    # case 2: the midpoint (g1 + g2) / 2
    G = np.array([e1, e2])
    np.testing.assert_allclose(_check_meb(fun, G, 2), (e1 + e2) / 2, atol=1e-15)
    # a third point behind the pair's chord: still the case-2 midpoint
    G = np.array([e1, e2, [s, s, 0.0]])
    np.testing.assert_allclose(_check_meb(fun, G, 3), (e1 + e2) / 2, atol=1e-12)
    # antipodal pair, 120-degree triple on a great circle, regular tetrahedron:
    # the hull contains the origin, the centre is 0
    for G in (
        np.array([e1, -e1]),
        np.array([[1.0, 0, 0], [-0.5, math.sqrt(3) / 2, 0], [-0.5, -math.sqrt(3) / 2, 0]]),
        unit_rows(np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])),
    ):
        np.testing.assert_allclose(_check_meb(fun, G, len(G)), 0.0, atol=1e-12)
    # three orthonormal vectors: the centroid (case 3.2)
    G = np.array([e1, e2, e3])
    np.testing.assert_allclose(_check_meb(fun, G, 3), np.ones(3) / 3, atol=1e-12)
    # duplicates
    G = np.array([e1, e1, e2, e2])
    np.testing.assert_allclose(_check_meb(fun, G, 4), (e1 + e2) / 2, atol=1e-12)


@pytest.mark.parametrize("fun", [meb.meb_center_small, meb.meb_center], ids=["small", "full"])
def test_meb_nearly_right_triangles(fun):
    """Triangles on a small circle with one angle within 1e-6..1e-3 rad of 90
    degrees: the centre switches between the circle's centre (acute) and the
    midpoint of the longest side (obtuse); a sloppy hull test picks wrongly."""
    rng = np.random.default_rng(525)
    n_obtuse = 0
    for trial in range(40):
        axis = unit_rows(rng.standard_normal((1, 3)))[0]
        e1 = rng.standard_normal(3)
        e1 -= (e1 @ axis) * axis
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        r = rng.uniform(0.2, 0.9)
        delta = (1 if trial % 2 else -1) * 10.0 ** rng.uniform(-6, -3)
        th = np.array([0.0, np.pi + delta, rng.uniform(0.3, np.pi - 0.3)])
        G = math.sqrt(1 - r * r) * axis + r * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
        G = unit_rows(G)
        out = _check_meb(fun, G, 3, atol=1e-12)
        mid = 0.5 * (G[0] + G[1])
        n_obtuse += np.linalg.norm(out - mid) < 1e-12
    assert 10 <= n_obtuse <= 30


@pytest.mark.parametrize("k", [5, 6, 8, 12])
def test_meb_center_degenerate_sets(k):
    """Wolfe's branch on duplicates and on coplanar (small/great circle) sets."""
    rng = np.random.default_rng(530 + k)
    for trial in range(30):
        axis = unit_rows(rng.standard_normal((1, 3)))[0]
        e1 = rng.standard_normal(3)
        e1 -= (e1 @ axis) * axis
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        th = rng.uniform(0, 2 * np.pi, k)
        if trial % 3 == 0:  # small circle around the axis
            G = 0.8 * axis + 0.6 * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
        elif trial % 3 == 1:  # arc of a great circle
            th = rng.uniform(-1.2, 1.2, k)
            G = np.cos(th)[:, None] * axis + np.sin(th)[:, None] * e1
        else:  # repeated vectors
            base = unit_rows(axis + 0.5 * rng.standard_normal((3, 3)))
            G = base[rng.integers(0, 3, k)]
        _check_meb(meb.meb_center, np.ascontiguousarray(G), k, atol=1e-8)


def test_naive_meb_agrees_with_min_norm_slsqp():
    """The two references agree (for unit vectors the MEB centre is the
    min-norm point of the hull)."""
    rng = np.random.default_rng(540)
    for trial in range(20):
        G = random_unit_set(rng, int(rng.integers(2, 7)), trial % 3)
        p, _ = naive.min_norm_point_slsqp(G)
        assert np.linalg.norm(naive.meb_center_bruteforce(G) - p) < 1e-6


def _random_vectors(rng, k, dim, kind):
    if kind == 0:  # around the origin
        return rng.standard_normal((k, dim)) * rng.uniform(0.1, 10.0)
    if kind == 1:  # a cloud away from the origin
        return rng.standard_normal(dim) * 2.0 + rng.standard_normal((k, dim)) * rng.uniform(0.05, 2)
    if kind == 2:  # very different lengths
        return (rng.standard_normal(dim) * 2.0 + rng.standard_normal((k, dim))) * rng.uniform(
            0.1, 5.0, (k, 1)
        )
    if kind == 3:
        V = rng.standard_normal(dim) * 2.0 + rng.standard_normal((k, dim))
        V[rng.integers(0, k, k // 3)] = V[0]  # duplicates
        return V
    # the origin in the hull by construction (a convex combination shifted to 0)
    V = rng.standard_normal((k, dim)) + rng.standard_normal(dim)
    return V - rng.dirichlet(np.ones(k)) @ V


@pytest.mark.parametrize("dim", [3, 10])
def test_min_norm_point_gram(dim):
    rng = np.random.default_rng(600 + dim)
    n_zero = 0
    for trial in range(60):
        k = 1 + trial % 12
        V = np.ascontiguousarray(_random_vectors(rng, k, dim, trial // 12))
        gram = V @ V.T
        w = np.full(k, np.nan)
        sq = meb.min_norm_point_gram(gram, k, w, 100 + 10 * k)
        p_ref, n_ref = naive.min_norm_point_bruteforce(V)
        scale = np.abs(V).max()
        assert np.all(w >= 0.0)
        assert abs(w.sum() - 1.0) < 1e-12
        p = V.T @ w
        assert np.linalg.norm(p - p_ref) <= 1e-7 * scale, (dim, k, trial)
        assert math.sqrt(max(sq, 0.0)) == pytest.approx(n_ref, abs=1e-7 * scale)
        assert sq == pytest.approx(p @ p, abs=1e-10 * scale**2)
        n_zero += n_ref <= 1e-9 * scale
    assert n_zero >= 10  # hulls containing the origin were met


def test_naive_min_norm_enumeration_agrees_with_slsqp():
    rng = np.random.default_rng(610)
    for trial in range(12):
        V = _random_vectors(rng, int(rng.integers(2, 9)), [3, 10][trial % 2], trial % 3)
        p1, n1 = naive.min_norm_point_bruteforce(V)
        p2, n2 = naive.min_norm_point_slsqp(V)
        assert n1 <= n2 + 1e-9 * np.abs(V).max()
        assert np.linalg.norm(p1 - p2) < 1e-4 * np.abs(V).max()


# ---------------------------------------------------------------------------
# 4. line search
# ---------------------------------------------------------------------------


def _descent_line(rng, norm):
    """``(u0, u1, z, w)`` of an FDM step: a triangulation or resection
    sub-problem at a perturbed point, the direction the MEB centre of the
    normalised negative gradients of its eps-active pieces."""
    patterns = naive.piece_sign_patterns(norm)
    while True:
        if rng.random() < 0.7:
            A, b, c, d, x_true = point_problem(rng, int(rng.integers(3, 16)), 3.0)
        else:
            A, b, c, d, x_true = camera_problem(rng, int(rng.integers(4, 16)), 3.0)
        x = x_true + rng.uniform(0.01, 0.5) * rng.standard_normal(3)
        u = A @ x + b
        z = c @ x + d
        if np.any(z <= 0):
            continue
        vals, grads = [], []
        for i in range(len(d)):
            for s in patterns:
                s = u[i] / np.linalg.norm(u[i]) if s is None else np.asarray(s)
                val = (s @ u[i]) / z[i]
                g = -(s @ A[i] - val * c[i]) / z[i]
                vals.append(val)
                grads.append(g / np.linalg.norm(g))
        vals = np.asarray(vals)
        eps = 10.0 ** rng.uniform(-7, -2)
        G = np.ascontiguousarray(np.asarray(grads)[vals >= vals.max() * (1 - eps)])
        m = naive.meb_center_bruteforce(G) if len(G) <= 8 else None
        if m is None or np.linalg.norm(m) < 1e-6:
            continue
        dvec = m / np.linalg.norm(m)
        return (np.ascontiguousarray(u), np.ascontiguousarray(A @ dvec), z, c @ dvec)


def _random_line(rng, norm, kind):
    """Random ``(u0, u1, z, w)`` with f decreasing at 0; ``kind`` 1: every depth
    decreases (alpha bounded by the depth limit)."""
    while True:
        n = int(rng.integers(1, 12))
        z = rng.uniform(0.5, 5.0, n)
        w = rng.uniform(-0.5, 0.5, n) if kind == 0 else -rng.uniform(0.05, 1.0, n)
        u0 = 5.0 * rng.standard_normal((n, 2))
        u1 = 5.0 * rng.standard_normal((n, 2))
        f = naive.line_values(u0, u1, z, w, norm, [0.0, 1e-7])
        if f[1] < f[0]:
            return u0, u1, z, w


def _run_line_search(u0, u1, z, w, norm):
    return line_search.line_search(u0, u1, z, w, len(z), norm, 0.0, fdm.LS_REL_TOL, fdm.LS_MAX_ITER)


def _check_line(u0, u1, z, w, norm, rel=1e-6):
    alpha, f, evals = _run_line_search(u0, u1, z, w, norm)
    amax = naive.alpha_limit(z, w)
    f0 = naive.line_values(u0, u1, z, w, norm, [0.0])[0]
    assert 0.0 <= alpha < amax
    assert f == pytest.approx(naive.line_values(u0, u1, z, w, norm, [alpha])[0], rel=1e-12)
    assert f <= f0
    scan = amax if math.isfinite(amax) else 20.0 * max(alpha, 1.0)
    a_d, f_d = naive.line_min_dense(u0, u1, z, w, norm, scan)
    return f <= f_d * (1.0 + rel), (alpha, f, evals, a_d, f_d)


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_line_search_descent_situations(norm):
    rng = np.random.default_rng(700 + norm)
    bad = []
    for trial in range(20):
        u0, u1, z, w = _descent_line(rng, norm)
        ok, info = _check_line(u0, u1, z, w, norm)
        if not ok:
            bad.append((trial, info))
    assert not bad, f"{len(bad)}/20 line searches above the dense minimum: {bad[:3]}"


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
@pytest.mark.parametrize("kind", ["mixed_depths", "depth_bounded"])
def test_line_search_random(norm, kind):
    rng = np.random.default_rng(710 + norm + (5 if kind == "depth_bounded" else 0))
    bad = []
    for trial in range(20):
        u0, u1, z, w = _random_line(rng, norm, 1 if kind == "depth_bounded" else 0)
        if kind == "depth_bounded":
            assert math.isfinite(naive.alpha_limit(z, w))
        ok, info = _check_line(u0, u1, z, w, norm)
        if not ok:
            bad.append((trial, info))
    assert not bad, f"{len(bad)}/20 line searches above the dense minimum: {bad[:3]}"


@pytest.mark.parametrize(
    "norm, u0, u1, w, alpha_star, f_star",
    [
        # f = (|-3 - 4a| + |1 - a|) / (1 + 0.9 a): minimum 7 / 1.9 at a = 1
        (1, [[-3.0, 1.0]], [[-4.0, -1.0]], [0.9], 1.0, 7.0 / 1.9),
        # f = max(|-4 - 3a|, |5a|) / (1 + 0.8 a): minimum 10 / 2.6 at a = 2
        (0, [[-4.0, 0.0]], [[-3.0, -5.0]], [0.8], 2.0, 10.0 / 2.6),
    ],
    ids=["l1", "linf"],
)
def test_line_search_kink_minimum(norm, u0, u1, w, alpha_star, f_star):
    """One residual, minimum at the kink where the maximal piece switches."""
    u0, u1, z, w = np.array(u0), np.array(u1), np.array([1.0]), np.array(w)
    a_d, f_d = naive.line_min_dense(u0, u1, z, w, norm, 100.0)
    assert a_d == pytest.approx(alpha_star, rel=1e-6) and f_d == pytest.approx(f_star, rel=1e-9)
    alpha, f, _ = _run_line_search(u0, u1, z, w, norm)
    assert f == pytest.approx(f_star, rel=1e-6), (alpha, f)


def _max_piece_every(u0, u1, z, w, norm, alpha):
    """The maximal piece from every piece's value and slope (``_piece``), in order:
    the rule ``max_piece_in`` states, without its shortcut."""
    fmax, smax, imax, qmax = -np.inf, 0.0, -1, 0
    for i in range(len(z)):
        if not z[i] + alpha * w[i] > 0.0:
            return np.inf, np.inf, -1, 0
        for q in range(1 if norm == 2 else 4):
            val, slope = line_search._piece(u0, u1, z, w, norm, i, q, alpha)
            if val > fmax or (val == fmax and slope > smax):
                fmax, smax, imax, qmax = val, slope, i, q
    return fmax, smax, imax, qmax


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_max_piece_takes_the_slope_only_where_needed_and_gives_the_same_numbers(norm):
    """``max_piece_in`` computes a slope only for a piece at or above the max so far,
    and (2-norm) a value only where the squared numerator can reach it: the same
    value, slope and piece, bit for bit, as evaluating every piece, with ties in
    value (repeated residuals) broken by the larger slope, then the first, and
    near-ties (a residual scaled by ``1 -+ 1e-15 .. 1e-11``) left to the exact values."""
    rng = np.random.default_rng(730 + norm)
    for trial in range(300):
        n = int(rng.integers(1, 15))
        u0 = rng.standard_normal((n, 2))
        u1 = rng.standard_normal((n, 2))
        z = rng.uniform(0.5, 2.0, n)
        w = rng.uniform(-0.3, 0.3, n)
        if trial % 2:  # exact ties: copies of residuals, some along other directions
            src = rng.integers(0, n, n // 2)
            dst = rng.integers(0, n, n // 2)
            u0[dst], z[dst] = u0[src], z[src]
            u1[dst[::2]], w[dst[::2]] = u1[src[::2]], w[src[::2]]
        if trial % 3 == 2:  # near-ties, within and around the shortcut's margin
            src = rng.integers(0, n, n // 2 + 1)
            dst = rng.integers(0, n, n // 2 + 1)
            scale = 1.0 + rng.choice([-1.0, 1.0], dst.size) * 10.0 ** rng.uniform(-15, -11, dst.size)
            u0[dst], u1[dst], z[dst], w[dst] = u0[src] * scale[:, None], u1[src] * scale[:, None], z[src], w[src]
        for alpha in (0.0, float(rng.uniform(0.0, 0.5)), 10.0):
            got = line_search.max_piece_in(u0, u1, z, w, 0, n, norm, alpha)
            assert got == _max_piece_every(u0, u1, z, w, norm, alpha)


def test_depth_limit_is_the_plain_minimum():
    """``depth_limit`` divides only where a quotient can be below the least so far:
    the same minimum, bit for bit, equal quotients included."""
    rng = np.random.default_rng(740)
    for trial in range(300):
        n = int(rng.integers(1, 20))
        z = rng.uniform(0.1, 3.0, n)
        w = rng.uniform(-1.0, 1.0, n)
        if trial % 3 == 0:
            z[: n // 2] = z[0]
            w[: n // 2] = w[0]
        neg = w < 0.0
        ref = float(np.min(-z[neg] / w[neg])) if neg.any() else np.inf
        assert line_search.depth_limit(z, w, n) == ref


def test_line_search_no_descent_returns_zero():
    rng = np.random.default_rng(720)
    for norm in NORMS:
        n = 4
        u0 = rng.standard_normal((n, 2))
        z = rng.uniform(1, 2, n)
        # moving along +u0 with non-increasing depth grows every residual
        alpha, f, evals = _run_line_search(u0, u0.copy(), z, np.zeros(n), norm)
        assert alpha == 0.0
        assert f == pytest.approx(naive.line_values(u0, u0, z, np.zeros(n), norm, [0.0])[0])


# ---------------------------------------------------------------------------
# 5. FDM on whole sub-problems
# ---------------------------------------------------------------------------


def _fdm(A, b, c, d, x, norm):
    return fdm.fdm_solve(
        A,
        b,
        c,
        d,
        len(d),
        x,
        norm,
        fdm.FDM_EPS_START,
        fdm.FDM_EPS_MIN,
        fdm.FDM_TOL_CENTER,
        fdm.FDM_MAX_ITER,
    )


def _check_fdm_instances(rng, norm, make, n_inst, key):
    steps = []
    for _ in range(n_inst):
        while True:
            A, b, c, d, x_true = make(rng)
            x0 = x_true + rng.uniform(0.05, 0.5) * rng.standard_normal(3)
            if np.all(c @ x0 + d > 0):
                break
        x = x0.copy()
        f, it = _fdm(A, b, c, d, x, norm)
        f_ref, _, lower = naive.subproblem_min(A, b, c, d, norm, x0)
        assert f == pytest.approx(naive.subproblem_max(A, b, c, d, norm, x), rel=1e-12)
        assert f <= f_ref * (1.0 + 1e-4), (f, f_ref)
        assert f >= lower * (1.0 - 1e-6), (f, lower)
        steps.append(it)
    FDM_STEPS[key] = float(np.mean(steps))
    print(f"\nFDM {key}: mean steps {np.mean(steps):.1f}, max {max(steps)}")


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_fdm_triangulation_reaches_minimax(norm):
    rng = np.random.default_rng(800 + norm)
    _check_fdm_instances(
        rng,
        norm,
        lambda r: point_problem(r, int(r.integers(3, 16)), r.uniform(1.0, 5.0)),
        20,
        ("point", norm),
    )


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_fdm_resection_reaches_minimax(norm):
    rng = np.random.default_rng(810 + norm)
    _check_fdm_instances(
        rng,
        norm,
        lambda r: camera_problem(r, int(r.integers(4, 20)), r.uniform(1.0, 5.0)),
        8,
        ("camera", norm),
    )


def test_fdm_folded_for_the_2_norm_is_the_generic_body_bit_for_bit():
    """``fdm_solve`` runs a copy of its body folded for the 2-norm: the same point,
    value and step count as the body compiled for any norm (called from Python)."""
    rng = np.random.default_rng(820)
    for trial in range(40):
        make = point_problem if trial % 2 else camera_problem
        A, b, c, d, x_true = make(rng, int(rng.integers(3, 16)), rng.uniform(1.0, 5.0))
        x0 = x_true + rng.uniform(0.05, 0.5) * rng.standard_normal(3)
        if not np.all(c @ x0 + d > 0):
            continue
        settings = (fdm.FDM_EPS_START, fdm.FDM_EPS_MIN, fdm.FDM_TOL_CENTER, fdm.FDM_MAX_ITER)
        x1, x2 = x0.copy(), x0.copy()
        out1 = fdm.fdm_solve(A, b, c, d, len(d), x1, 2, *settings)
        out2 = fdm._fdm_solve(A, b, c, d, len(d), x2, 2, *settings)
        assert out1 == out2 and np.array_equal(x1, x2)


# ---------------------------------------------------------------------------
# 6. linear initialisation
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def noise_free_problem():
    rng = np.random.default_rng(900)
    n_im, n_pt = 8, 60
    R, focal, uv, oi, op, t, X, C = random_scene(rng, n_im, n_pt, noise_px=0.0)
    problem = build_problem(R, focal, uv, oi, op, np.arange(n_im) + 1, np.arange(n_pt) + 100)
    t_est, X_est = linear_solve(problem)
    return problem, C, X, t_est, X_est


def _similarity_fit(C_true, C_est):
    """Least-squares ``C_est ~ s C_true + c`` (rotation known); returns s, c, max residual."""
    n = C_true.shape[0]
    M = np.zeros((3 * n, 4))
    M[:, 0] = C_true.ravel()
    M[:, 1:] = np.tile(np.eye(3), (n, 1))
    sol, *_ = np.linalg.lstsq(M, C_est.ravel(), rcond=None)
    return sol[0], sol[1:], float(np.abs(M @ sol - C_est.ravel()).max())


def test_linear_init_camera_centres_up_to_similarity(noise_free_problem):
    p, C, X, t_est, X_est = noise_free_problem
    assert np.all(t_est[0] == 0.0)  # the gauge image
    C_est = -np.einsum("nji,nj->ni", p.R, t_est)
    s, c0, res = _similarity_fit(C, C_est)
    assert s > 0
    assert res < 1e-6 * s * np.abs(C).max()
    np.testing.assert_allclose(X_est, s * X + c0, atol=1e-6 * s * np.abs(C).max())
    dep = (
        np.einsum("nij,nj->ni", p.R[p.obs_image], X_est[p.obs_point])[:, 2] + t_est[p.obs_image, 2]
    )
    assert np.all(dep > 0) and dep.mean() == pytest.approx(1.0)


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_linear_init_noise_free_reprojection(noise_free_problem, norm):
    p, C, X, t_est, X_est = noise_free_problem
    e = naive.reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t_est, X_est, norm)
    assert e.max() < 1e-6, f"max {e.max():.3g} px, median {np.median(e):.3g} px"
