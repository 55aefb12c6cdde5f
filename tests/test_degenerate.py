"""Degenerate scenes end to end: components, weak images and points, exact data."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pycolmap
import pytest
from conftest import SAMPLES, shared_model

from krot_colmap.cli import main
from krot_colmap.colmap_io import extract, read_model
from krot_colmap.components import component_labels
from krot_colmap.degenerate import find_degenerate


def _solve(src, out, *extra) -> dict:
    assert main(["solve", str(src), str(out), "-q", *extra]) == 0
    return json.loads((out / "report.json").read_text())


def _finite(rec: pycolmap.Reconstruction) -> bool:
    xyz = np.array([p.xyz for p in rec.points3D.values()])
    c = np.array([rec.images[i].projection_center() for i in rec.reg_image_ids()])
    return bool(np.all(np.isfinite(xyz)) and np.all(np.isfinite(c)))


@pytest.fixture(scope="module")
def two_parts(tmp_path_factory):
    """synthetic-small with no point shared between images 1-5 and 6-8."""
    rec = pycolmap.Reconstruction(str(SAMPLES / "synthetic-small"))
    group = {i: int(i <= 5) for i in rec.reg_image_ids()}
    for point3D_id in list(rec.point3D_ids()):
        els = [(e.image_id, e.point2D_idx) for e in rec.points3D[point3D_id].track.elements]
        side = point3D_id % 3 != 0  # two thirds of the points to images 1-5, the rest to 6-8
        for image_id, idx in els:
            if group[image_id] != side and rec.exists_point3D(point3D_id):
                rec.delete_observation(image_id, idx)
    path = tmp_path_factory.mktemp("parts") / "model"
    path.mkdir()
    rec.write_binary(str(path))
    return path


def test_components_are_found(two_parts):
    p = extract(read_model(two_parts)).problem
    image_label, point_label = component_labels(p)
    assert sorted(np.bincount(image_label).tolist()) == [3, 5]
    assert image_label[0] == 0  # the largest comes first
    assert np.array_equal(image_label[p.obs_image], point_label[p.obs_point])


def test_largest_component_kept_by_default(two_parts, tmp_path):
    report = _solve(two_parts, tmp_path / "o")
    assert report["components"]["count"] == 2
    assert [c["images"] for c in report["components"]["parts"]] == [5, 3]
    rec = pycolmap.Reconstruction(str(tmp_path / "o"))
    assert sorted(rec.reg_image_ids()) == [1, 2, 3, 4, 5] and _finite(rec)


def test_all_components_each_aligned(two_parts, tmp_path):
    report = _solve(two_parts, tmp_path / "o", "--keep-components", "all")
    assert report["counts"]["images"] == 8 and report["solver"]["certified"]
    a = pycolmap.Reconstruction(str(two_parts))
    b = pycolmap.Reconstruction(str(tmp_path / "o"))
    ids = sorted(a.reg_image_ids())
    assert sorted(b.reg_image_ids()) == ids and _finite(b)
    ca = np.array([a.images[i].projection_center() for i in ids])
    cb = np.array([b.images[i].projection_center() for i in ids])
    spread = np.linalg.norm(ca - ca.mean(0), axis=1).mean()
    assert np.linalg.norm(ca - cb, axis=1).max() < 0.05 * spread


def test_connected_model_has_one_component(tmp_path):
    report = _solve(SAMPLES / "synthetic-small", tmp_path / "o")
    assert report["components"] == {"count": 1, "keep": "largest", "parts": [
        {"images": 8, "points": 150, "observations": 1200, "kept": True}]}  # fmt: skip
    assert report["degenerate"]["weak_images"] == 0 and report["degenerate"]["parallel_points"] == 0


@pytest.fixture(scope="module")
def weak_model(tmp_path_factory):
    """Image 8 sees one point only; one point's rays are exactly parallel."""
    rec = pycolmap.Reconstruction(str(SAMPLES / "synthetic-small"))
    image = rec.images[8]
    tracked = [k for k, q in enumerate(image.points2D) if q.has_point3D()]
    for k in tracked[1:]:
        if rec.exists_point3D(image.points2D[k].point3D_id):
            rec.delete_observation(8, k)
    point3D_id = next(p for p in sorted(rec.point3D_ids()) if 8 not in
                      {e.image_id for e in rec.points3D[p].track.elements})  # fmt: skip
    els = [(e.image_id, e.point2D_idx) for e in rec.points3D[point3D_id].track.elements]
    axis = {i: rec.images[i].cam_from_world().rotation.matrix()[2] for i, _ in els}
    a, b = max(
        ((i, j) for i, _ in els for j, _ in els if i < j), key=lambda ij: axis[ij[0]] @ axis[ij[1]]
    )
    for image_id, idx in els:  # keep the two images that look the most alike
        if image_id not in (a, b):
            rec.delete_observation(image_id, idx)
    direction = axis[a] + axis[b]  # a point at infinity, in front of both
    for e in rec.points3D[point3D_id].track.elements:
        img = rec.images[e.image_id]
        x = img.cam_from_world().rotation.matrix() @ direction
        assert x[2] > 0
        img.points2D[e.point2D_idx].xy = rec.cameras[img.camera_id].img_from_cam(x)
    path = tmp_path_factory.mktemp("weak") / "model"
    path.mkdir()
    rec.write_binary(str(path))
    return path, point3D_id


def test_weak_image_and_parallel_point_detected(weak_model):
    path, _ = weak_model
    p = extract(read_model(path)).problem
    deg = find_degenerate(p)
    assert deg.n_weak_images == 1 and p.image_ids[~deg.keep_image].tolist() == [8]
    assert deg.n_parallel_points == 1 and deg.parallax_px.min() < 1e-6


def test_weak_parts_left_out_and_counted(weak_model, tmp_path):
    path, point3D_id = weak_model
    report = _solve(path, tmp_path / "o")
    deg = report["degenerate"]
    assert deg["weak_images"] == 1 and deg["weak_image_ids"] == [8] and deg["parallel_points"] == 1
    rec = pycolmap.Reconstruction(str(tmp_path / "o"))
    assert 8 not in rec.reg_image_ids() and not rec.exists_point3D(point3D_id)
    assert _finite(rec) and report["after"]["max_px"] < 5


@pytest.mark.parametrize("source", ["synthetic", "vesta"])
def test_noise_free_converges_to_zero(source, tmp_path, make_synthetic):
    if source == "vesta":
        src = shared_model("vesta")
    else:
        src = tmp_path / "exact"
        make_synthetic(src, noise_px=0.0)
    report = _solve(src, tmp_path / "o")
    assert report["after"]["max_px"] < 1e-4 and report["after"]["n_behind"] == 0
    assert _finite(pycolmap.Reconstruction(str(tmp_path / "o")))
    shutil.rmtree(tmp_path / "o")
