"""Tests of the convex-programming reference in ``tests/reference.py``."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import reference as ref

SACRE_COEUR = Path(__file__).resolve().parents[2] / "shared" / "data" / "sacre-coeur" / "model"
# Certified by colleagues to about 1e-4 relative.
SACRE_COEUR_OPT_L2 = 2.0976
# Max p = 2 residual of the model itself (undistorted normalised coords x focal).
SACRE_COEUR_MODEL_MAX_L2 = 3.341

KEYS = ("R", "focal", "uv_norm", "obs_image", "obs_point")


def _args(problem):
    return tuple(problem[k] for k in KEYS)


# ---------------------------------------------------------------------------
# Synthetic problems
# ---------------------------------------------------------------------------


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _synthetic(n_images=4, n_points=30, noise_px=0.0, seed=0):
    """Cameras on a sphere of radius ~6 looking at points in the unit ball."""
    rng = np.random.default_rng(seed)
    R = np.empty((n_images, 3, 3))
    t = np.empty((n_images, 3))
    for j in range(n_images):
        # Random rotation, then place the centre on the camera's -z axis so the
        # origin is ~6 units in front of it.
        R[j] = _random_rotation(rng)
        centre = -R[j].T @ np.array([0.0, 0.0, 6.0]) + 0.3 * rng.normal(size=3)
        t[j] = -R[j] @ centre
    X = rng.uniform(-1, 1, size=(n_points, 3))
    focal = np.column_stack([rng.uniform(500, 900, n_images), rng.uniform(500, 900, n_images)])
    obs_image = np.repeat(np.arange(n_images), n_points).astype(np.int64)
    obs_point = np.tile(np.arange(n_points), n_images).astype(np.int64)
    a = np.einsum("nij,nj->ni", R[obs_image], X[obs_point]) + t[obs_image]
    assert a[:, 2].min() > 3
    uv = a[:, :2] / a[:, 2:]
    uv = uv + noise_px * rng.normal(size=uv.shape) / focal[obs_image]
    problem = dict(R=R, focal=focal, uv_norm=uv, obs_image=obs_image, obs_point=obs_point)
    return problem, t, X


def test_linear_rows_match_direct_formula():
    problem, _, _ = _synthetic(n_images=3, n_points=7)
    R, focal, uv, oi, op = _args(problem)
    U1, U2, D, n_var = ref._observation_rows(R, focal, uv, oi, op, 7)
    rng = np.random.default_rng(1)
    z = rng.normal(size=n_var)
    t, X = ref._unpack(z, 3, 7)
    assert np.all(t[0] == 0)
    a = np.einsum("nij,nj->ni", R[oi], X[op]) + t[oi]
    u = focal[oi] * (uv * a[:, 2:] - a[:, :2])
    np.testing.assert_allclose(U1 @ z, u[:, 0], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(U2 @ z, u[:, 1], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(D @ z, a[:, 2], rtol=1e-12, atol=1e-12)


def test_residuals_inf_behind_camera():
    problem, t, X = _synthetic(n_images=2, n_points=3)
    X = X.copy()
    X[0] = -X[0] + 100 * (problem["R"][0].T @ np.array([0, 0, -1.0]))  # behind camera 0
    e = ref.residuals(*_args(problem), t, X, 2)
    assert np.isinf(e[0]) and np.all(np.isfinite(e[1:3]))


@pytest.mark.parametrize("norm", [2, 1, math.inf])
def test_synthetic_noise_free_optimum_is_zero(norm):
    problem, t, X = _synthetic()
    e_truth = ref.residuals(*_args(problem), t, X, norm)
    assert e_truth.max() < 1e-9
    lo, hi = ref.minimax_optimum(*_args(problem), norm=norm)
    assert 0 <= lo <= hi < 1e-3


def test_synthetic_noisy_optimum_bracketed_by_truth():
    noise = 1.0
    problem, t, X = _synthetic(noise_px=noise, seed=3)
    args = _args(problem)
    opt = {}
    for norm in (math.inf, 2, 1):
        e_truth = ref.residuals(*args, t, X, norm).max()
        assert e_truth > 0.5 * noise
        lo, hi = ref.minimax_optimum(*args, norm=norm, rel_tol=1e-4)
        # The truth is a feasible point, so the optimum is at most its max residual.
        assert 0 < lo <= e_truth
        assert hi <= e_truth * (1 + 1e-4)
        assert hi - lo <= 1e-4 * hi
        # The bracket end points are honest.
        ok, t_hi, X_hi = ref.feasible(*args, hi * (1 + 1e-9), norm)
        assert ok
        assert ref.residuals(*args, t_hi, X_hi, norm).max() <= hi * (1 + 1e-6)
        assert np.all(t_hi[0] == 0)
        assert ref.certify_lower_bound(*args, lo, norm)
        opt[norm] = (lo, hi)
    # ||.||_inf <= ||.||_2 <= ||.||_1
    assert opt[math.inf][0] <= opt[2][1]
    assert opt[2][0] <= opt[1][1]


def test_feasible_rejects_bad_norm():
    problem, _, _ = _synthetic(n_images=2, n_points=3)
    with pytest.raises(ValueError):
        ref.feasible(*_args(problem), 1.0, 3)


# ---------------------------------------------------------------------------
# Sacre-coeur (real COLMAP model)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sacre_coeur():
    if not SACRE_COEUR.is_dir():
        pytest.skip(f"dataset not found: {SACRE_COEUR}")
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction(str(SACRE_COEUR))
    t0 = time.perf_counter()
    problem = ref.problem_from_reconstruction(rec)
    problem["extract_s"] = time.perf_counter() - t0
    return rec, problem


@pytest.fixture(scope="module")
def sacre_coeur_l2(sacre_coeur):
    _, problem = sacre_coeur
    t0 = time.perf_counter()
    lo, hi = ref.minimax_optimum(*_args(problem), norm=2, rel_tol=1e-4)
    elapsed = time.perf_counter() - t0
    print(f"\nsacre-coeur p=2 optimum in [{lo:.6f}, {hi:.6f}] px, {elapsed:.1f} s")
    return lo, hi


def test_sacre_coeur_extraction_matches_pycolmap(sacre_coeur):
    rec, problem = sacre_coeur
    R, focal, uv, oi, op = _args(problem)
    n_obs = uv.shape[0]
    assert n_obs == sum(p.track.length() for p in rec.points3D.values() if p.track.length() >= 2)
    assert np.bincount(op).min() >= 2
    assert problem["extract_s"] < 5

    e = problem["residuals_model"]
    np.testing.assert_allclose(
        e, ref.residuals(*_args(problem), problem["t_model"], problem["X_model"], 2)
    )
    assert np.all(np.isfinite(e))
    assert e.max() == pytest.approx(SACRE_COEUR_MODEL_MAX_L2, abs=1e-3)

    # Per observation, against pycolmap's own transforms and projection.
    image_ids = problem["image_ids"]
    ours_vs_pycolmap = np.empty(n_obs)
    pixel_err = np.empty(n_obs)
    for i in range(n_obs):
        image = rec.images[int(image_ids[oi[i]])]
        camera = rec.cameras[image.camera_id]
        xyz = rec.points3D[int(problem["point3D_ids"][op[i]])].xyz
        xy = image.points2D[int(problem["point2D_idx"][i])].xy
        xc = image.cam_from_world() * xyz
        xn = camera.cam_from_img(xy[None])[0]
        f = np.array([camera.focal_length_x, camera.focal_length_y])
        ours_vs_pycolmap[i] = np.linalg.norm(f * (xn - xc[:2] / xc[2]))
        # Reprojection error in the distorted pixel grid, as COLMAP reports it.
        pixel_err[i] = np.linalg.norm(np.asarray(image.project_point(xyz)) - xy)
    np.testing.assert_allclose(e, ours_vs_pycolmap, rtol=1e-9, atol=1e-9)
    # Distortion (SIMPLE_RADIAL) makes the two metrics differ slightly.
    # (The max of the pixel-grid error is 3.3491 px; ``point3D.error`` and
    # ``compute_mean_reprojection_error`` are stored values, not recomputed.)
    assert np.abs(e - pixel_err).max() < 0.05


def test_sacre_coeur_l2_optimum(sacre_coeur_l2):
    lo, hi = sacre_coeur_l2
    assert hi - lo <= 1e-4 * hi
    assert lo <= SACRE_COEUR_OPT_L2 * (1 + 2e-4)
    assert hi >= SACRE_COEUR_OPT_L2 * (1 - 2e-4)
    assert 0.5 * (lo + hi) == pytest.approx(SACRE_COEUR_OPT_L2, rel=2e-4)


def test_sacre_coeur_certify_lower_bound(sacre_coeur, sacre_coeur_l2):
    _, problem = sacre_coeur
    opt = 0.5 * sum(sacre_coeur_l2)
    assert ref.certify_lower_bound(*_args(problem), 0.999 * opt, 2)
    assert not ref.certify_lower_bound(*_args(problem), 1.001 * opt, 2)


def test_sacre_coeur_norm_ordering(sacre_coeur, sacre_coeur_l2):
    _, problem = sacre_coeur
    args = _args(problem)
    brackets = {2: sacre_coeur_l2}
    for norm in (math.inf, 1):
        upper = ref.residuals(*args, problem["t_model"], problem["X_model"], norm).max()
        t0 = time.perf_counter()
        # 1e-3 keeps the LP bisections short; the norms are well separated.
        brackets[norm] = ref.minimax_optimum(*args, norm=norm, rel_tol=1e-3, upper=upper)
        elapsed = time.perf_counter() - t0
        lo, hi = brackets[norm]
        print(f"\nsacre-coeur p={norm} optimum in [{lo:.6f}, {hi:.6f}] px, {elapsed:.1f} s")
    # ||.||_inf <= ||.||_2 <= ||.||_1, so the optima are ordered the same way.
    assert brackets[math.inf][0] <= brackets[2][1]
    assert brackets[2][0] <= brackets[1][1]
    # On this model they are in fact clearly separated.
    assert brackets[math.inf][1] < brackets[2][0] < brackets[2][1] < brackets[1][0]
