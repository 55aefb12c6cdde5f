"""The pool of observations near the max (kernels/band.py) against a full scan of the errors."""

from __future__ import annotations

import numpy as np
import pytest

from krot_colmap.kernels.band import pool_band, pool_update, stamp, stamped_max


def _full_band(err, eps):
    f = float(err.max())
    return f, np.flatnonzero(err >= f * (1.0 - eps))


@pytest.mark.parametrize("seed", range(4))
def test_pool_follows_steps_like_a_full_scan(seed):
    """Steps that lower some errors and raise others: while the pool reports ok its
    max and band equal the full scan's exactly; when it does not, the band has
    left the pool (a rebuild is due)."""
    rng = np.random.default_rng(seed)
    n = 5000
    err = rng.gamma(3.0, 1.0, n)
    eps = 0.02
    thresh = float(err.max()) * (1.0 - 2.0 * eps)
    pool = np.flatnonzero(err >= thresh)
    mark = np.zeros(n, dtype=np.int64)
    n_ok = n_stale = 0
    for tag in range(1, 60):
        moved = rng.choice(n, rng.integers(1, 400), replace=False).astype(np.int64)
        top = np.argsort(err)[-5:]  # a descent step moves the largest errors too
        moved = np.union1d(moved, top).astype(np.int64)
        # mostly lower the moved errors, some rise
        err[moved] *= rng.uniform(0.97, 1.005, moved.size)
        pool = pool_update(pool, moved, err, thresh, mark, tag)
        np.testing.assert_array_equal(pool, np.flatnonzero(err >= thresh))
        for e in (eps, eps / 4, 0.0):
            f_ref, band_ref = _full_band(err, e)
            f, band, ok = pool_band(pool, err, e, thresh)
            if ok:
                n_ok += 1
                assert f == f_ref
                np.testing.assert_array_equal(band, band_ref)
            else:
                n_stale += 1
                assert f_ref * (1.0 - e) < thresh
        if not pool_band(pool, err, eps, thresh)[2]:  # rebuild, as the solver does
            thresh = float(err.max()) * (1.0 - 2.0 * eps)
            pool = np.flatnonzero(err >= thresh)
    assert n_ok > 20 and n_stale > 0


def test_pool_band_on_ties_and_an_empty_pool():
    err = np.array([1.0, 3.0, 2.0, 3.0, 0.5])
    pool = np.array([1, 2, 3], dtype=np.int64)
    f, band, ok = pool_band(pool, err, 0.0, 2.0)
    assert ok and f == 3.0
    np.testing.assert_array_equal(band, [1, 3])
    f, band, ok = pool_band(np.empty(0, dtype=np.int64), err, 0.1, 2.0)
    assert not ok and band.size == 0


def test_solve_with_the_pool_equals_solve_with_full_scans(monkeypatch):
    """The solver's pool contract (only joint steps change ``err`` between its uses; a
    sweep makes a new array) holds: the whole solve is the same bit for bit when every
    band and max comes from a full scan instead."""
    from conftest import SAMPLES

    from krot_colmap import solver
    from krot_colmap.colmap_io import extract, read_model
    from krot_colmap.init import initial_solution
    from krot_colmap.options import SolverOptions

    p = extract(read_model(SAMPLES / "sacre-coeur")).problem
    t0, X0 = initial_solution(p)
    with_pool = solver.solve(p, t0, X0, SolverOptions())
    assert with_pool.joint_steps > 50 and with_pool.certified

    def full_band(self, err, eps):
        f = float(err.max())
        return f, np.flatnonzero(err >= f * (1.0 - eps))

    monkeypatch.setattr(solver._Joint, "band", full_band)
    monkeypatch.setattr(solver._Joint, "max_error", lambda self, err: float(err.max()))
    scans = solver.solve(p, t0, X0, SolverOptions())
    assert (scans.sweeps, scans.joint_steps) == (with_pool.sweeps, with_pool.joint_steps)
    np.testing.assert_array_equal(scans.t, with_pool.t)
    np.testing.assert_array_equal(scans.X, with_pool.X)
    np.testing.assert_array_equal(scans.errors, with_pool.errors)


@pytest.mark.parametrize("seed", range(3))
def test_stamped_max_is_the_max_over_the_stamped_observations(seed):
    """The max of the values of the stamped observations among ``obs`` and how many
    there are, against numpy; NaN where one of them is NaN, -inf for none."""
    rng = np.random.default_rng(seed)
    n = 3000
    mark = np.zeros(n, dtype=np.int32)
    for tag in range(1, 6):
        obs = rng.choice(n, 800, replace=False).astype(np.int64)
        values = rng.normal(size=obs.size)
        chosen = rng.choice(n, 300, replace=False).astype(np.int64)
        stamp(chosen, mark, tag)
        inside = np.isin(obs, chosen)
        got, count = stamped_max(obs, values, mark, tag)
        assert count == int(inside.sum()) > 0
        assert got == values[inside].max()
        values[np.flatnonzero(inside)[0]] = np.nan
        assert np.isnan(stamped_max(obs, values, mark, tag)[0])
        assert stamped_max(obs, values, mark, tag + 1) == (-np.inf, 0)
