"""The solver's minimax value against the independent convex reference."""

from __future__ import annotations

import numpy as np
import pytest
import reference
from conftest import SAMPLES, shared_model

from krot_colmap.align import camera_centers, fit_scale_translation
from krot_colmap.colmap_io import extract, read_model
from krot_colmap.init import initial_solution
from krot_colmap.options import SolverOptions
from krot_colmap.solver import residuals, solve

NORMS = ["2", "1", "inf"]
REF_NORM = {"2": 2, "1": 1, "inf": "inf"}


def _solve(path, norm):
    ex = extract(read_model(path))
    p = ex.problem
    t0, X0 = initial_solution(p)
    result = solve(p, t0, X0, SolverOptions(norm=norm))
    return p, result


def _args(p):
    return (p.R, p.focal, p.uv, p.obs_image, p.obs_point)


def _assert_within_0p1_percent(p, result, norm):
    final = float(result.errors.max())
    assert np.isfinite(final)
    assert result.certified, f"not certified: stationarity {result.stationarity}"
    # the reference proves no solution reaches 0.999 * final: final is within 0.1 % of the optimum
    assert reference.certify_within(*_args(p), final, 1e-3, REF_NORM[norm])
    return final


@pytest.mark.parametrize("norm", NORMS)
@pytest.mark.parametrize("model", ["sacre-coeur", "crane-mast"])
def test_sample_models_reach_the_optimum(model, norm):
    p, result = _solve(SAMPLES / model, norm)
    final = _assert_within_0p1_percent(p, result, norm)
    assert result.history[0] >= final
    assert all(b <= a * (1 + 1e-12) for a, b in zip(result.history, result.history[1:], strict=False))


@pytest.mark.parametrize("norm", NORMS)
def test_synthetic_model_reaches_the_optimum(tmp_path, make_synthetic, norm):
    make_synthetic(tmp_path / "m", num_images=10, num_points=150, noise_px=1.0, seed=3)
    p, result = _solve(tmp_path / "m", norm)
    _assert_within_0p1_percent(p, result, norm)


def test_sacre_coeur_matches_the_bisection_optimum():
    p, result = _solve(SAMPLES / "sacre-coeur", "2")
    lo, hi = reference.minimax_optimum(*_args(p), 2, rel_tol=1e-4, upper=float(result.errors.max()) * 1.01)
    final = float(result.errors.max())
    assert lo <= final <= hi * (1 + 1e-3)


def test_noise_free_scene_is_solved_exactly(tmp_path, make_synthetic):
    make_synthetic(tmp_path / "m", num_images=8, num_points=100, noise_px=0.0, seed=1)
    ex = extract(read_model(tmp_path / "m"))
    p = ex.problem
    t0, X0 = initial_solution(p)
    result = solve(p, t0, X0, SolverOptions())
    assert result.errors.max() < 1e-6
    C = camera_centers(p.R, result.t)
    C_true = camera_centers(p.R, ex.t_model)
    s, d = fit_scale_translation(C, C_true)
    assert np.abs(s * C + d - C_true).max() < 1e-6 * np.abs(C_true).max()


def test_vesta_noise_free_real_data_reaches_zero():
    p, result = _solve(shared_model("vesta"), "2")
    assert result.errors.max() < 1e-3
    assert np.all(np.isfinite(result.t)) and np.all(np.isfinite(result.X))


def test_input_init_reaches_the_same_optimum():
    ex = extract(read_model(SAMPLES / "sacre-coeur"))
    p = ex.problem
    from_input = solve(p, ex.t_model, ex.X_model, SolverOptions())
    t0, X0 = initial_solution(p)
    from_linear = solve(p, t0, X0, SolverOptions())
    a, b = from_input.errors.max(), from_linear.errors.max()
    assert abs(a - b) <= 1e-3 * min(a, b)
    assert residuals(p, from_input.t, from_input.X).max() == pytest.approx(a)


def test_lund_street_ill_conditioned_forward_motion_reaches_the_optimum():
    # the hard case: at the old certificate tolerance (1e-4) the stationarity
    # test passed 0.24 % above this scene's optimum (2.5963 px)
    p, result = _solve(shared_model("lund-street/model"), "2")
    _assert_within_0p1_percent(p, result, "2")


def test_a_small_band_cap_narrows_the_band_and_still_certifies():
    """``band_pieces`` narrows the joint steps' band (not below ``cert_eps``); the
    solve still reaches the certified optimum."""
    from krot_colmap.solver import _Joint

    ex = extract(read_model(SAMPLES / "sacre-coeur"))
    p = ex.problem
    t0, X0 = initial_solution(p)
    opts = SolverOptions(band_pieces=3)
    narrow = solve(p, t0, X0, opts)
    _assert_within_0p1_percent(p, narrow, "2")
    err = residuals(p, narrow.t, narrow.X)
    f = float(err.max())
    wide = int(np.count_nonzero(err >= f * (1 - 8e-3)))
    floor = int(np.count_nonzero(err >= f * (1 - opts.cert_eps)))
    obs = _Joint(p, 2, 0, opts).min_norm(narrow.t, narrow.X, err, 8e-3)[0]
    assert wide > 3  # the test means something: the wide band holds more than the cap
    assert obs.size <= max(3, floor) and obs.size < wide


def test_max_active_keeps_the_largest_pieces_and_there_is_no_cap_by_default():
    """A cap keeps the band's largest pieces; without one (the default) the band is
    whole, and its min-norm point is no longer than the capped band's (its hull holds
    the capped one)."""
    from krot_colmap.solver import _Joint

    assert SolverOptions().max_active == 0
    p = extract(read_model(SAMPLES / "sacre-coeur")).problem
    t0, X0 = initial_solution(p)
    res = solve(p, t0, X0)
    err = residuals(p, res.t, res.X)
    eps = 8e-3
    band = np.flatnonzero(err >= float(err.max()) * (1 - eps))
    cap = band.size // 2
    assert cap >= 4  # the test means something: the cap drops pieces
    whole = _Joint(p, 2, 0, SolverOptions(band_pieces=10**6)).min_norm(res.t, res.X, err, eps)
    capped = _Joint(p, 2, 0, SolverOptions(band_pieces=10**6, max_active=cap)).min_norm(res.t, res.X, err, eps)
    assert np.array_equal(np.sort(whole[0]), band)
    largest = band[np.argsort(err[band])[::-1][:cap]]
    assert np.array_equal(np.sort(capped[0]), np.sort(largest))
    assert whole[3] <= capped[3] * (1 + 1e-9) + 1e-15


@pytest.mark.parametrize("model", ["sacre-coeur", "lund-street"])
def test_the_nnls_min_norm_path_on_every_band_reaches_the_optimum(model, monkeypatch):
    """Every joint step's min-norm point by block principal pivoting (not only the
    large bands'): the solve still certifies within 0.1 % of the optimum."""
    from krot_colmap.kernels import joint

    used = []
    nnls = joint._joint_nnls

    def counted(*args):
        out = nnls(*args)
        used.append(bool(out[2]))
        return out

    monkeypatch.setattr(joint, "NNLS_MIN", 1)
    monkeypatch.setattr(joint, "_joint_nnls", counted)
    path = SAMPLES / model if model == "sacre-coeur" else shared_model("lund-street/model")
    p, result = _solve(path, "2")
    _assert_within_0p1_percent(p, result, "2")
    assert len(used) > 10 and sum(used) > 0.9 * len(used)  # the path was taken


def _one_joint_step(p, t, X, monkeypatch, screen_min, screen):
    """One joint step from ``(t, X)`` with the given screening settings."""
    from krot_colmap import solver
    from krot_colmap.kernels.residuals import NORM_CODES

    monkeypatch.setattr(solver, "SCREEN_MIN", screen_min)
    monkeypatch.setattr(solver, "SCREEN", screen)
    t, X = t.copy(), X.copy()
    err = residuals(p, t, X)
    joint = solver._Joint(p, NORM_CODES["2"], 0, SolverOptions())
    mnorm, moved = joint.step(t, X, err, 2e-3, 1e-12)
    return t, X, err, moved, joint


@pytest.mark.parametrize("screen", [0.05, 1e-9])
def test_a_screened_joint_step_is_the_full_line_search_step(monkeypatch, screen):
    """The line search over the moved observations near the max, checked over all of
    them, takes the full line search's step; where the check fails (a band too narrow
    to hold the new max) the step is undone and the full line search runs."""
    ex = extract(read_model(SAMPLES / "sacre-coeur"))
    p = ex.problem
    t0, X0 = initial_solution(p)
    start = solve(p, t0, X0, SolverOptions(max_sweeps=3))  # errors crowding at the max
    t0, X0 = start.t, start.X
    t_full, X_full, err_full, moved_full, _ = _one_joint_step(p, t0, X0, monkeypatch, 10**12, screen)
    t_s, X_s, err_s, moved_s, joint = _one_joint_step(p, t0, X0, monkeypatch, 0, screen)
    assert moved_full and moved_s
    if screen > 1e-6:
        assert joint.screened == 1 and joint.screen_misses == 0
        np.testing.assert_allclose(t_s, t_full, rtol=0, atol=1e-9 * np.abs(t_full).max())
        np.testing.assert_allclose(X_s, X_full, rtol=0, atol=1e-9 * np.abs(X_full).max())
        assert err_s.max() == pytest.approx(err_full.max(), rel=1e-9)
        np.testing.assert_allclose(err_s, residuals(p, t_s, X_s), rtol=1e-12, atol=1e-12)
    else:  # only the max observation screened: another one ends above it
        assert joint.screened == 0 and joint.screen_misses == 1
        np.testing.assert_array_equal(t_s, t_full)
        np.testing.assert_array_equal(X_s, X_full)
        np.testing.assert_array_equal(err_s, err_full)


def _extrapolated(p, t, X, dt, dX, monkeypatch, screen, rounds):
    """The sweep's extrapolation from ``(t, X)`` along ``(dt, dX)`` with the given
    screening settings: ``(t, X, errors, line searches and their sizes)``."""
    from krot_colmap import solver
    from krot_colmap.kernels.joint import joint_line_search as search

    monkeypatch.setattr(solver, "SCREEN", screen)
    monkeypatch.setattr(solver, "EXTRAPOLATE_ROUNDS", rounds)
    sizes = []

    def counted(*args):
        sizes.append(args[9].size)
        return search(*args)

    monkeypatch.setattr(solver, "joint_line_search", counted)
    t, X = t.copy(), X.copy()
    err = solver._extrapolate(p, t, X, dt, dX, "2", np.arange(p.n_obs, dtype=np.int64))
    return t, X, err, sizes


@pytest.mark.parametrize("screen, rounds", [(0.05, 3), (1e-9, 3), (1e-9, 0)])
def test_the_screened_extrapolation_lowers_the_max_as_far_as_the_line_over_all(monkeypatch, screen, rounds):
    """The line search along a sweep's change over the observations near the max,
    grown by those that end near the top and checked over all, lowers the max as far as
    the line search over every observation, down to the least max along the line
    (reference residuals on a grid); with no rounds left it is the full line search."""
    ex = extract(read_model(SAMPLES / "sacre-coeur"))
    p = ex.problem
    t0, X0 = initial_solution(p)
    one = solve(p, t0, X0, SolverOptions(max_sweeps=1, extrapolate=False, global_steps=0))
    two = solve(p, t0, X0, SolverOptions(max_sweeps=2, extrapolate=False, global_steps=0))
    t, X = one.t, one.X
    dt, dX = two.t - t, two.X - X
    n = p.n_obs
    t_f, X_f, err_f, sizes_f = _extrapolated(p, t, X, dt, dX, monkeypatch, screen, 0)
    t_s, X_s, err_s, sizes_s = _extrapolated(p, t, X, dt, dX, monkeypatch, screen, rounds)
    assert sizes_f == [n]
    if rounds == 0:
        assert sizes_s == [n]
        np.testing.assert_array_equal(t_s, t_f)
        np.testing.assert_array_equal(err_s, err_f)
    else:
        # the set grows by the observations that end near the top, and here it ends
        # holding the max without the line search over all
        assert 2 <= len(sizes_s) <= rounds and sizes_s == sorted(sizes_s) and sizes_s[-1] < n // 2
    np.testing.assert_allclose(err_s, reference.residuals(*_args(p), t_s, X_s), rtol=1e-12, atol=1e-12)
    f0 = float(reference.residuals(*_args(p), t, X).max())
    assert err_s.max() <= f0
    assert err_s.max() == pytest.approx(err_f.max(), rel=1e-8)
    # the least max along the line on a grid (the line search's step lies in it)
    reach = 4.0 * max(float(np.abs(t_s - t).max() / max(np.abs(dt).max(), 1e-300)), 1.0)
    grid = [float(reference.residuals(*_args(p), t + a * dt, X + a * dX).max()) for a in np.linspace(0.0, reach, 801)]
    assert err_s.max() <= min(grid) * (1.0 + 1e-9)
    assert err_s.max() < f0 * (1.0 - 1e-6)  # the line does lower the max here


@pytest.mark.parametrize(
    "outcomes, loose, tried",
    [
        ([(1e-3, True)], True, ["step"]),  # the loose direction descends
        ([(1e-3, False), (1e-3, True)], True, ["step", "retry"]),
        ([(1e-3, False), (1e-3, False), (1e-3, False)], True, ["step", "retry", "tight"]),
        ([(1e-3, False)], False, ["step"]),  # Wolfe's path: its solve is exact already
        ([(1e-13, False)], True, ["step"]),  # certified: nothing to retry
        ([(1e-3, False), (1e-13, False)], True, ["step", "retry"]),
        ([(1e-3, False), (np.inf, False), (1e-3, True)], True, ["step", "retry", "tight"]),  # its NNLS failed
        ([(np.inf, False), (1e-3, True)], True, ["step", "loose"]),  # the step solve's NNLS failed
        ([(np.inf, False), (1e-3, False), (1e-3, True)], True, ["step", "loose", "retry"]),
    ],
)
def test_a_step_whose_direction_does_not_descend_retries_tighter(monkeypatch, outcomes, loose, tried):
    """A joint step tries its step solve (``CG_STEP``; the loose one where its NNLS path
    fails), then ``CG_RETRY``'s, then the tight one, stopping at the first that moves,
    certifies, or came from an exact path; only the loose and the tight solves may fall
    back to Wolfe's algorithm (its dense factor)."""
    from krot_colmap.kernels.nnls import STEP_TOLS

    last = len(STEP_TOLS) - 1
    calls, out, level = _scripted_step(monkeypatch, outcomes, loose, last)
    assert calls == tried
    assert out == outcomes[len(tried) - 1]
    assert level == last


def _scripted_step(monkeypatch, outcomes, loose, level):
    """One :meth:`_Joint.step` at ``step_level`` ``level`` whose solves return
    ``outcomes`` in turn: ``(the solves' names, its result, the level after)``."""
    from krot_colmap import solver
    from krot_colmap.kernels.nnls import CG_LOOSE, CG_RETRY, CG_STEP, CG_TOL, STEP_TOLS
    from krot_colmap.kernels.residuals import NORM_CODES

    names = {STEP_TOLS[0]: "start", CG_LOOSE: "loose", CG_STEP: "step", CG_RETRY: "retry", CG_TOL: "tight"}
    assert len(names) == 5 and STEP_TOLS[1:] == (CG_LOOSE, CG_STEP)
    calls = []
    script = iter(outcomes)

    def fake_step(self, t, X, err, eps, tol, cg_tol, fallback=True):
        calls.append(names[cg_tol])
        # only the loose solves and the tight one may fall back to Wolfe's algorithm
        assert fallback == (cg_tol >= CG_LOOSE or cg_tol == CG_TOL)
        self.loose = loose and cg_tol > CG_TOL
        return next(script)

    ex = extract(read_model(SAMPLES / "sacre-coeur"))
    joint = solver._Joint(ex.problem, NORM_CODES["2"], 0, SolverOptions())
    assert joint.step_level == 0  # a solve starts at the loosest step solve
    joint.step_level = level
    monkeypatch.setattr(solver._Joint, "_step", fake_step)
    out = joint.step(None, None, None, 2e-3, 1e-12)
    return calls, out, joint.step_level


@pytest.mark.parametrize(
    "level, outcomes, loose, tried, level_after",
    [
        (0, [(1e-3, True)], True, ["start"], 0),  # it descends: as loose next time
        (0, [(1e-3, False), (1e-3, True)], True, ["start", "retry"], 1),  # one digit tighter
        (1, [(1e-3, False), (1e-3, False), (1e-3, True)], True, ["loose", "retry", "tight"], 2),
        (0, [(1e-3, False), (1e-3, False), (1e-3, True)], True, ["start", "retry", "tight"], 2),  # a digit a retry
        (0, [(1e-13, False)], True, ["start"], 0),  # certified
        (0, [(1e-3, False)], False, ["start"], 0),  # Wolfe's path: nothing looser to blame
        (1, [(1e-3, True)], True, ["loose"], 1),
    ],
)
def test_the_step_solves_tighten_after_each_step_that_does_not_descend(
    monkeypatch, level, outcomes, loose, tried, level_after
):
    """A solve's step solves start loose (``STEP_TOLS[0]``) and go one digit tighter
    for each retry of a step whose direction did not descend, down to ``CG_STEP``."""
    calls, out, level = _scripted_step(monkeypatch, outcomes, loose, level)
    assert calls == tried
    assert out == outcomes[len(tried) - 1]
    assert level == level_after
