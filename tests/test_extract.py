"""extract from images.bin's arrays: the same problem as from pycolmap's objects."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SAMPLES, shared_model

from krot_colmap.arrays import unique_sorted
from krot_colmap.colmap_io import ModelError, extract, load_model, read_model, read_points2D


def _same(a, b):
    for field in dataclasses.fields(a.problem):
        x, y = getattr(a.problem, field.name), getattr(b.problem, field.name)
        assert x.dtype == y.dtype and np.array_equal(x, y), field.name
    assert np.array_equal(a.t_model, b.t_model) and np.array_equal(a.X_model, b.X_model)
    assert (a.n_points_dropped, a.n_images_unused, a.n_duplicate_observations) == (
        b.n_points_dropped, b.n_images_unused, b.n_duplicate_observations)  # fmt: skip


@pytest.mark.parametrize("where", ["sample:sacre-coeur", "shared:alcatraz-watertower/model",
                                   "shared:sceaux-castle/model", "shared:lund-street/model"])  # fmt: skip
def test_the_arrays_give_the_objects_problem(where):
    kind, name = where.split(":")
    path = SAMPLES / name if kind == "sample" else shared_model(name)
    rec = read_model(path)
    table = read_points2D(path)
    assert table is not None and set(int(i) for i in rec.reg_image_ids()) <= set(table)
    _same(extract(rec, table), extract(rec))


def test_a_table_that_does_not_match_is_not_used(make_synthetic, tmp_path):
    make_synthetic(tmp_path / "m", num_images=6, num_points=80, seed=4)
    path = tmp_path / "m"
    table = dict(read_points2D(path))
    reference = extract(read_model(path))
    some = sorted(table)[0]
    rows = table[some].copy()
    rows["x"] += 1000.0  # wrong coordinates with the right count would be used: so move one
    rows["point3D_id"][np.flatnonzero(rows["point3D_id"] != np.uint64(2**64 - 1))[0]] = np.uint64(2**64 - 1)
    table[some] = rows  # one observation fewer than pycolmap read: this image falls back
    del table[sorted(table)[1]]  # and an image missing from the table falls back too
    _same(extract(read_model(path), table), reference)


def test_text_models_have_no_table():
    assert read_points2D(SAMPLES / "crane-mast") is None
    assert read_points2D(SAMPLES / "synthetic-small") is None
    assert read_points2D(SAMPLES / "no-such-model") is None


@pytest.mark.parametrize("name", ["sacre-coeur", "crane-mast"])
def test_load_model_is_read_and_extract(name):
    """Binary (the images.bin arrays) and text (pycolmap's objects) alike."""
    rec, ex = load_model(SAMPLES / name)
    direct = read_model(SAMPLES / name)
    assert rec.num_reg_images() == direct.num_reg_images()
    _same(ex, extract(direct))


def test_load_model_reports_a_missing_folder(tmp_path):
    with pytest.raises(ModelError, match="no such folder"):
        load_model(tmp_path / "nothing")


@pytest.mark.parametrize("n, high", [(0, 1), (1, 5), (1000, 3), (5000, 2**40), (777, 2**62)])
def test_unique_sorted_is_np_unique(n, high):
    rng = np.random.default_rng(n)
    values = rng.integers(-high, high, n)
    got = unique_sorted(values)
    assert got.dtype == values.dtype and np.array_equal(got, np.unique(values))
