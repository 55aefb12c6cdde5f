"""The active-set Newton polish and the linear start of the 3-variable sub-problems.

Checked against independent numpy code: finite differences for the piece
derivatives, ``numpy.linalg.solve`` for the small solver, and the slow
bisection/SLSQP minimax of ``tests/naive.py`` (with its certified lower bound)
for the polished optimum.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import naive  # noqa: E402
from test_kernels import NORM_IDS, NORMS, camera_problem, point_problem  # noqa: E402

from krot_colmap.kernels import fdm, kkt  # noqa: E402


def _pieces(norm):
    return 1 if norm == 2 else 4


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_piece_gradient_and_hessian_match_finite_differences(norm):
    rng = np.random.default_rng(900 + norm)
    g = np.empty(3)
    H = np.empty((3, 3))
    g2 = np.empty(3)
    H2 = np.empty((3, 3))
    checked = 0
    for _ in range(10):
        A, b, c, d, x_true = point_problem(rng, 5, 3.0)
        x = x_true + 0.05 * rng.standard_normal(3)
        for i in range(len(d)):
            for q in range(_pieces(norm)):
                r = kkt._piece(A, b, c, d, x, norm, i, q, g, H)
                if not np.isfinite(r):
                    continue
                h = 1e-6
                fd_g = np.empty(3)
                fd_H = np.empty((3, 3))
                for a in range(3):
                    e = np.zeros(3)
                    e[a] = h
                    rp = kkt._piece(A, b, c, d, x + e, norm, i, q, g2, H2)
                    gp = g2.copy()
                    rm = kkt._piece(A, b, c, d, x - e, norm, i, q, g2, H2)
                    fd_g[a] = (rp - rm) / (2 * h)
                    fd_H[:, a] = (gp - g2) / (2 * h)
                scale = 1.0 + np.abs(fd_H).max()
                np.testing.assert_allclose(g, fd_g, rtol=1e-6, atol=1e-7 * (1 + np.abs(g).max()))
                np.testing.assert_allclose(H, fd_H, atol=1e-5 * scale)
                np.testing.assert_allclose(H, H.T, atol=1e-12 * scale)
                checked += 1
    assert checked >= 40


def test_solve_small_matches_numpy():
    rng = np.random.default_rng(7)
    for N in range(1, 9):
        for _ in range(20):
            M = rng.standard_normal((N, N))
            v = rng.standard_normal(N)
            want = np.linalg.solve(M, v)
            Mw = np.zeros((8, 8))
            Mw[:N, :N] = M
            vw = np.zeros(8)
            vw[:N] = v
            assert kkt._solve_small(Mw, vw, N)
            np.testing.assert_allclose(vw[:N], want, rtol=1e-8, atol=1e-10)
    Mw = np.zeros((8, 8))
    Mw[0, 0] = 1.0
    assert not kkt._solve_small(Mw, np.ones(8), 2)  # singular


def _short_fdm(A, b, c, d, x, norm, iters):
    """A few plain FDM steps (no polish can finish the solve this early)."""
    return fdm.fdm_solve(A, b, c, d, len(d), x, norm, 1e-2, 1e-2, fdm.FDM_TOL_CENTER, iters)


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
@pytest.mark.parametrize("kind", ["point", "camera"])
def test_polish_reaches_the_reference_minimax(norm, kind):
    """Every accepted polish is the optimum; a rejected one leaves ``x`` alone."""
    rng = np.random.default_rng(920 + norm + (5 if kind == "camera" else 0))
    make = (
        (lambda r: point_problem(r, int(r.integers(3, 12)), r.uniform(1.0, 5.0)))
        if kind == "point"
        else (lambda r: camera_problem(r, int(r.integers(4, 16)), r.uniform(1.0, 5.0)))
    )
    accepted = 0
    n_inst = 16
    for _ in range(n_inst):
        while True:
            A, b, c, d, x_true = make(rng)
            x0 = x_true + rng.uniform(0.05, 0.3) * rng.standard_normal(3)
            if np.all(c @ x0 + d > 0):
                break
        f_ref, _, lower = naive.subproblem_min(A, b, c, d, norm, x0)
        # start near the optimum, as the polish is used: after FDM found the active set
        x = x0.copy()
        f = naive.subproblem_max(A, b, c, d, norm, x)
        for iters in (30, 60, 120):
            x = x0.copy()
            f, _ = fdm.fdm_solve(A, b, c, d, len(d), x, norm, 1e-2, 1e-3, fdm.FDM_TOL_CENTER, iters)
            if f <= f_ref * 1.01:
                break
        x_before = x.copy()
        f_new, steps = kkt.kkt_polish(A, b, c, d, len(d), x, norm, f, 1e-2)
        if np.isnan(f_new):
            np.testing.assert_array_equal(x, x_before)
            continue
        accepted += 1
        assert steps >= 0
        assert f_new == pytest.approx(naive.subproblem_max(A, b, c, d, norm, x), rel=1e-12)
        assert f_new <= f * (1 + 1e-12)
        assert f_new <= f_ref * (1 + 1e-6), (f_new, f_ref)
        assert f_new >= lower * (1 - 1e-6), (f_new, lower)
    # the polish must actually work on most near-optimal starts
    assert accepted >= n_inst // 2, accepted


def test_polish_refuses_a_single_active_piece():
    rng = np.random.default_rng(3)
    A, b, c, d, x_true = point_problem(rng, 4, 2.0)
    # far off along one direction: one piece dominates by far
    x = x_true.copy()
    for _ in range(50):
        x = x_true + 0.4 * rng.standard_normal(3)
        vals = naive.subproblem_values(A, b, c, d, 2, x)
        if np.all(c @ x + d > 0) and np.sort(vals)[-2] < 0.5 * vals.max():
            break
    f = naive.subproblem_max(A, b, c, d, 2, x)
    x_before = x.copy()
    f_new, _ = kkt.kkt_polish(A, b, c, d, len(d), x, 2, f, 1e-3)
    assert np.isnan(f_new)
    np.testing.assert_array_equal(x, x_before)


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_linear_start_never_raises_the_max(norm):
    rng = np.random.default_rng(950 + norm)
    lowered = 0
    for _ in range(30):
        A, b, c, d, x_true = point_problem(rng, int(rng.integers(2, 10)), 2.0)
        x = x_true + 0.3 * rng.standard_normal(3)
        if not np.all(c @ x + d > 0):
            continue
        f0 = naive.subproblem_max(A, b, c, d, norm, x)
        f = fdm.linear_start(A, b, c, d, len(d), x, norm)
        assert f == pytest.approx(naive.subproblem_max(A, b, c, d, norm, x), rel=1e-12)
        assert f <= f0
        lowered += f < f0
    assert lowered >= 10


def test_linear_start_is_exact_on_noiseless_rays():
    rng = np.random.default_rng(5)
    A, b, c, d, x_true = point_problem(rng, 6, 0.0)
    x = x_true + np.array([0.2, -0.1, 0.15])
    f = fdm.linear_start(A, b, c, d, len(d), x, 2)
    assert f < 1e-9
    np.testing.assert_allclose(x, x_true, atol=1e-9)


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
def test_max_outside_and_drop_match_numpy(norm):
    """The piece scan against an active set, and the removal from it.

    The scan must never name a member of the set: when rounding put an active
    piece a hair above gamma, the polish used to add it a second time, its
    system turned singular and the polish gave up (one Tower point in seven).
    """
    rng = np.random.default_rng(77 + norm)
    P = _pieces(norm)
    for _ in range(20):
        A, b, c, d, x_true = point_problem(rng, int(rng.integers(3, 12)), 2.0)
        x = x_true + 0.1 * rng.standard_normal(3)
        n = len(d)
        u = A @ x + b
        z = c @ x + d
        if norm == 2:
            vals = np.linalg.norm(u, axis=1) / z
        else:
            signs = np.array([kkt.piece_signs(norm, q) for q in range(P)])
            vals = ((u @ signs.T) / z[:, None]).ravel()  # index i * P + q
        m = min(int(rng.integers(1, 5)), n * P)
        act = np.full(kkt.MAX_ACTIVE, -1, dtype=np.int64)
        act[:m] = rng.choice(n * P, m, replace=False)
        f_all, f_in, f_out, arg = kkt._max_outside(A, b, c, d, n, x, norm, act, m, P)
        inside = np.zeros(n * P, bool)
        inside[act[:m]] = True
        assert f_all == pytest.approx(vals.max(), rel=1e-12)
        assert f_in == pytest.approx(vals[inside].min(), rel=1e-12)
        if (~inside).any():
            assert f_out == pytest.approx(vals[~inside].max(), rel=1e-12)
            assert not inside[arg] and vals[arg] == pytest.approx(f_out, rel=1e-12)
        else:
            assert arg == -1 and f_out == -np.inf
    lam = np.array([0.5, -0.2, 0.4, 0.3])
    act = np.array([7, 3, 9, 1], dtype=np.int64)
    assert kkt._drop(act, lam, 4, 1) == 3
    np.testing.assert_array_equal(act[:3], [7, 9, 1])
    np.testing.assert_allclose(lam[:3], np.array([0.5, 0.4, 0.3]) / 1.2)



def test_below_is_the_exact_comparison_where_it_answers():
    """``_below`` (the polish's scans skip a 2-norm residual by its squared
    numerator) may only say "below" where the exact value is below the limit,
    including near-ties and points behind the camera (never "below" there)."""
    rng = np.random.default_rng(911)
    said = 0
    for _ in range(300):
        A, b, c, d, x_true = point_problem(rng, int(rng.integers(2, 10)), 2.0)
        x = x_true + 0.3 * rng.standard_normal(3)
        for i in range(len(d)):
            u = A[i] @ x + b[i]
            z = c[i] @ x + d[i]
            exact = np.hypot(u[0], u[1]) / z if z > 0 else np.inf
            for rel in (0.0, 1e-15, -1e-15, 1e-13, -1e-13, 1e-11, -1e-11, 0.3, -0.3):
                lim = abs(exact) * (1.0 + rel) if np.isfinite(exact) and exact != 0 else 1.0
                if kkt._below(A, b, c, d, x, i, lim):
                    said += 1
                    assert np.linalg.norm(u) / z < lim
                    assert z > 0
    assert said > 0
