"""The open3d comparison: known similarities, zero distances, far points, the PLY, the import."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from krot_colmap.colmap_io import extract
from krot_colmap.compare import compare, fit_similarity, scene_extent, write_comparison_ply
from krot_colmap.model_report import solution_of


def _rotation(axis, angle) -> np.ndarray:
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture(scope="module")
def scene(tmp_path_factory, make_synthetic):
    rec = make_synthetic(tmp_path_factory.mktemp("syn"), num_images=6, num_points=150, noise_px=0.5, seed=3)
    sol = solution_of(extract(rec))
    return sol.X.copy(), sol.centers.copy()


S, R, D = 2.7, _rotation([0.3, -1.0, 0.4], 1.1), np.array([5.0, -3.0, 12.0])


def test_recovers_a_known_similarity_exactly(scene):
    X, C = scene
    moved, moved_c = S * X @ R.T + D, S * C @ R.T + D  # the compared model lives in another frame
    c = compare(moved, X, moved_c, C)
    for name in ("point_to_point", "robust"):
        got = c.summary[name]
        assert got["scale"] == pytest.approx(1 / S, rel=1e-10)
        assert np.allclose(got["rotation"], R.T, atol=1e-10)
        assert np.allclose(got["translation"], -R.T @ D / S, atol=1e-9)
        assert got["points"]["max_rel"] < 1e-10 and got["cameras"]["max_rel"] < 1e-10
    assert c.summary["robust"]["inlier_fraction"] == 1.0
    assert c.summary["chamfer"]["chamfer_rel"] < 1e-10
    assert np.allclose(c.aligned_points, X, atol=1e-9 * scene_extent(X))


def test_model_against_itself_is_zero(scene):
    X, C = scene
    c = compare(X, X, C, C)
    s = c.summary
    assert s["robust"]["scale"] == pytest.approx(1.0, abs=1e-12)
    for key in ("rmse", "median", "p90", "max"):
        assert s["points"][key] < 1e-12 and s["cameras"][key] < 1e-12
    assert s["chamfer"]["chamfer"] < 1e-12
    assert s["n_points"] == len(X) and s["n_cameras"] == len(C)


def test_robust_fit_ignores_a_few_far_points(scene):
    X, _ = scene
    moved = S * X @ R.T + D
    rng = np.random.default_rng(0)
    bad = rng.choice(len(X), size=len(X) // 25, replace=False)  # 4 % far outliers
    ext = scene_extent(moved)
    moved[bad] += rng.normal(size=(bad.size, 3)) * 50 * ext
    robust = fit_similarity(moved, X, robust=True)
    plain = fit_similarity(moved, X, robust=False)
    assert robust.scale == pytest.approx(1 / S, rel=1e-9)
    assert np.allclose(robust.rotation, R.T, atol=1e-9)
    assert not robust.inliers[bad].any() and robust.inliers.sum() == len(X) - bad.size
    assert abs(plain.scale - 1 / S) > 1e-3 or not np.allclose(plain.rotation, R.T, atol=1e-3)
    good = np.setdiff1d(np.arange(len(X)), bad)
    assert np.abs(robust.apply(moved[good]) - X[good]).max() < 1e-9 * scene_extent(X)


def test_fewer_than_three_points_is_refused():
    with pytest.raises(ValueError, match="at least 3"):
        fit_similarity(np.zeros((2, 3)), np.zeros((2, 3)))


def _read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply" and "format binary_little_endian 1.0" in header
    count = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    types = {"double": "<f8", "float": "<f4", "uchar": "u1"}
    props = [(h.split()[2], types[h.split()[1]]) for h in header if h.startswith("property")]
    return np.frombuffer(data[end:], dtype=np.dtype(props), count=count)


def test_ply_holds_both_clouds_grey_and_coloured(scene, tmp_path):
    X, C = scene
    rng = np.random.default_rng(1)
    noisy = X + rng.normal(size=X.shape) * 0.01 * scene_extent(X)
    c = compare(noisy, X, C, C)
    vmax = write_comparison_ply(tmp_path / "compare.ply", c, X)
    v = _read_ply(tmp_path / "compare.ply")
    assert len(v) == 2 * len(X)
    rgb = np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(int)
    assert np.all(rgb[: len(X)] == rgb[0]) and rgb[0][0] == rgb[0][1] == rgb[0][2]  # grey
    assert len({tuple(x) for x in rgb[len(X) :]}) > 10  # coloured by distance
    assert vmax == pytest.approx(np.percentile(c.point_distances, 95))
    assert np.allclose(np.stack([v["x"], v["y"], v["z"]], axis=1)[: len(X)], X)


def test_open3d_loads_without_its_visualization_until_asked(tmp_path):
    # a fresh interpreter: this one may hold open3d already
    code = """
import sys
import numpy as np
from krot_colmap.compare import compare
x = np.random.default_rng(0).normal(size=(50, 3))
c = compare(2 * x + 1, x, x[:4] * 2 + 1, x[:4])
assert c.summary["robust"]["scale"] > 0
assert "dash" not in sys.modules and "plotly" not in sys.modules, "visualization was loaded"
import open3d as o3d
assert callable(o3d.visualization.draw_plotly) and o3d.visualization.Visualizer
import open3d.visualization.gui
assert "dash" in sys.modules
print("ok")
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr[-2000:]
