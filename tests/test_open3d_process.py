"""The command's open3d child: same answers as in-process, errors raised, a dead child replaced."""

from __future__ import annotations

import numpy as np
import pytest

from krot_colmap import compare as cmp
from krot_colmap import open3d_process as op


@pytest.fixture(scope="module")
def clouds():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 3)) * [4.0, 2.0, 1.0]
    a = 1.3
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    moved = 0.7 * X @ R.T + [1.0, -2.0, 3.0] + rng.normal(scale=1e-3, size=X.shape)
    moved[:10] += 5.0  # far points, for the robust fit
    C = rng.normal(size=(12, 3))
    return moved, X, 0.7 * C @ R.T + [1.0, -2.0, 3.0], C


def _same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        assert a == b or (a != a and b != b), (a, b)  # NaN == NaN here


def test_compare_in_the_child_equals_compare_here(clouds, tmp_path):
    local = cmp.compare(*clouds)
    with op.prefetched() as child:
        assert child is not None and child.alive and op._ACTIVE is child
        remote = cmp.compare(*clouds)
        vmax = cmp.write_comparison_ply(tmp_path / "child.ply", remote, clouds[1])
        assert child.alive  # it answered; nothing fell back
    assert op._ACTIVE is None and not child.alive
    _same(remote.summary, local.summary)
    for name in ("aligned_points", "point_distances", "aligned_centers"):
        assert np.array_equal(getattr(remote, name), getattr(local, name))
    assert remote.summary["robust"]["inlier_fraction"] < 1.0  # the far points were found
    here = cmp.write_comparison_ply(tmp_path / "here.ply", local, clouds[1])
    assert vmax == here
    assert (tmp_path / "child.ply").read_bytes() == (tmp_path / "here.ply").read_bytes()


def test_an_error_in_the_child_is_raised_here(clouds):
    X = clouds[1]
    with op.prefetched() as child, pytest.raises(ValueError, match="need at least 3 matched points"):
        cmp.compare(X[:2], X[:2])
    assert child is not None


def test_a_dead_child_falls_back_to_this_process(clouds):
    local = cmp.compare(*clouds)
    with op.prefetched() as child:
        child._proc.kill()
        child._proc.wait()
        got = cmp.compare(*clouds)
        assert not child.alive  # closed by the failed call
        again = cmp.compare(*clouds)  # and later calls run here at once
    _same(got.summary, local.summary)
    _same(again.summary, local.summary)


def test_a_result_that_cannot_be_pickled_runs_here():
    with op.prefetched() as child:
        assert op.run(_unpicklable, 3)() == 3  # a lambda does not pickle back: run here
        assert not child.alive


def _unpicklable(x):
    return lambda: x


def test_nested_or_disabled_starts_nothing():
    with op.prefetched(False) as child:
        assert child is None and op._ACTIVE is None
    with op.prefetched() as outer, op.prefetched() as inner:
        assert outer is not None and inner is None and op._ACTIVE is outer
    assert op._ACTIVE is None


def test_no_interpreter_to_start_means_no_child(monkeypatch):
    monkeypatch.setattr(op.sys, "executable", "")
    assert op.Open3DProcess.start() is None
    monkeypatch.setattr(op.sys, "executable", "/nonexistent/python")
    with op.prefetched() as child:
        assert child is None
        assert cmp.compare(np.eye(3) * 2.0 + 1.0, np.eye(3) * 2.0 + 1.0).summary["n_points"] == 3
