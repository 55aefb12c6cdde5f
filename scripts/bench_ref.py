"""Convex references for the benchmark: Clarabel bisections.

``triangulation_optimum`` solves one point's minimax triangulation with the
cameras fixed (SOCP feasibility per test value, bisection);
``timed_bisection`` runs the whole-problem bisection of ``tests/reference.py``
under a wall-clock cap, recording every feasibility test.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from pathlib import Path

import clarabel
import numba
import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]

_SETTINGS = dict(
    verbose=False,
    max_iter=200,
    tol_feas=1e-10,
    tol_gap_abs=1e-10,
    tol_gap_rel=1e-10,
    tol_infeas_abs=1e-10,
    tol_infeas_rel=1e-10,
    presolve_enable=False,
)


def load_reference():
    """``tests/reference.py`` as a module (loaded by path, like tests/conftest.py)."""
    name = "krot_bench_reference"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tests" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def point_data(R, focal, uv, obs_image, t, obs):
    """``(A, b, c, d)`` of one point: residual ``||A_i X + b_i|| / (c_i . X + d_i)``."""
    j = obs_image[obs]
    Rj = R[j]
    f = focal[j]
    x = uv[obs]
    A = np.empty((obs.size, 2, 3))
    A[:, 0] = f[:, :1] * (x[:, :1] * Rj[:, 2] - Rj[:, 0])
    A[:, 1] = f[:, 1:] * (x[:, 1:] * Rj[:, 2] - Rj[:, 1])
    tj = t[j]
    b = np.stack([f[:, 0] * (x[:, 0] * tj[:, 2] - tj[:, 0]), f[:, 1] * (x[:, 1] * tj[:, 2] - tj[:, 1])], axis=1)
    return A, b, Rj[:, 2].copy(), tj[:, 2].copy()


def _max_residual(A, b, c, d, X):
    z = c @ X + d
    if np.any(z <= 0):
        return math.inf
    return float((np.linalg.norm(A @ X + b, axis=1) / z).max())


def _feasible_point(A, b, c, d, gamma):
    n = A.shape[0]
    # s = h - G x in SOC(3) per residual: (gamma (c.x + d), A x + b).
    G = np.empty((3 * n, 3))
    h = np.empty(3 * n)
    G[0::3] = -gamma * c
    G[1::3] = -A[:, 0]
    G[2::3] = -A[:, 1]
    h[0::3] = gamma * d
    h[1::3] = b[:, 0]
    h[2::3] = b[:, 1]
    settings = clarabel.DefaultSettings()
    for k, v in _SETTINGS.items():
        setattr(settings, k, v)
    solver = clarabel.DefaultSolver(
        sp.csc_matrix((3, 3)), np.zeros(3), sp.csc_matrix(G), h, [clarabel.SecondOrderConeT(3)] * n, settings
    )
    sol = solver.solve()
    if sol.status == clarabel.SolverStatus.Solved:
        return True, np.asarray(sol.x)
    if sol.status == clarabel.SolverStatus.PrimalInfeasible:
        return False, None
    return None, None


def triangulation_optimum(A, b, c, d, upper, rel_tol=1e-7, max_tests=80):
    """Bracket ``min_X max_i ||A_i X + b_i|| / (c_i . X + d_i)`` by bisection.

    ``upper`` is a feasible value (the start's max).  Returns ``(lo, hi, tests)``.
    """
    lo, hi = 0.0, float(upper)
    tests = 0
    while hi - lo > rel_tol * hi and tests < max_tests:
        mid = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        ok, x = _feasible_point(A, b, c, d, mid)
        tests += 1
        if ok is None:  # inconclusive within solver tolerance of the optimum
            break
        if ok:
            hi = min(mid, _max_residual(A, b, c, d, x))
        else:
            lo = mid
    return lo, hi, tests


def timed_bisection(arrays, upper, target, time_cap, norm=2, rel_tol=1e-4):
    """Whole-problem Clarabel bisection (``reference.feasible``) under a time cap.

    Starts from the bracket ``[0, upper]`` (``upper`` = the start's max error)
    and stops when ``hi <= target`` (within 0.1 % of the optimum), when the
    bracket is within ``rel_tol`` or when ``time_cap`` seconds are spent.

    Returns a dict: ``reached``, ``time_s`` (to ``target``, or total), ``lo``,
    ``hi``, ``tests`` (gamma, feasible, seconds) and ``capped``.
    """
    ref = load_reference()
    R, focal, uv, obs_image, obs_point = arrays
    n_points = int(obs_point.max()) + 1
    lo, hi = 0.0, float(upper)
    tests = []
    tic = time.perf_counter()
    reached_at = None
    capped = False
    while hi - lo > rel_tol * hi:
        if hi <= target:
            reached_at = time.perf_counter() - tic
            break
        left = time_cap - (time.perf_counter() - tic)
        if left <= 1.0:
            capped = True
            break
        mid = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        t1 = time.perf_counter()
        try:
            ok, t, X = ref.feasible(
                R, focal, uv, obs_image, obs_point, mid, norm, n_points=n_points, time_limit=left
            )
        except ref.ReferenceSolverError as exc:
            tests.append((mid, None, time.perf_counter() - t1))
            if time.perf_counter() - tic >= time_cap - 1.0:
                capped = True
                break
            return dict(reached=False, time_s=time.perf_counter() - tic, lo=lo, hi=hi, tests=tests,
                        capped=False, error=str(exc)[:200])  # fmt: skip
        tests.append((mid, bool(ok), time.perf_counter() - t1))
        if ok:
            hi = min(mid, float(ref.residuals(R, focal, uv, obs_image, obs_point, t, X, norm).max()))
        else:
            lo = mid
    if reached_at is None and hi <= target:
        reached_at = time.perf_counter() - tic
    total = time.perf_counter() - tic
    return dict(
        reached=reached_at is not None,
        time_s=reached_at if reached_at is not None else total,
        lo=lo, hi=hi, tests=tests, capped=capped,
    )  # fmt: skip


def track_bound(problem, errors, X=None, rel=1e-3, windows=(0.01, 0.05, 0.2), max_obs=400_000, budget_s=300.0,
                bisect_rel=1e-4):
    """Prove a solve's max error within ``rel`` of the optimum by a convex lower bound.

    Dropping observations can only lower the minimax optimum, so a level that is
    infeasible for the whole tracks of some points is a lower bound for the whole
    problem.  For each ``window`` in turn, the tracks of the points with an error
    within ``window`` of the max (``errors``, the solve's final errors) go to
    Clarabel (``reference.certify_lower_bound``): proven when it certifies a level
    at or above ``max * (1 - rel)`` infeasible (the levels ``max * (1 - s rel)``,
    ``s`` = 1, 0.8, 0.6, are tried in turn: Clarabel can be inconclusive at one
    level and settle at another a hair away); a wider window is tried where the
    level is feasible for the narrower one or Clarabel is inconclusive, while the
    subset has at most ``max_obs`` observations and less than ``budget_s`` seconds
    are spent (each Clarabel solve is capped at a third of it).

    Once proven, the levels between the proven one and the max are bisected
    (:func:`grown_level_test`) until the bracket is within ``bisect_rel`` of the
    max, or the budget or a conclusive answer runs out: ``lower_bound_px`` is the
    highest level certified infeasible for some set of whole tracks, so a lower
    bound of the whole problem's optimum, and ``upper_bound_px`` the lowest max of
    a whole solution found feasible (the solve's own max where none is), so that a
    run can be timed to within 0.1 % of the optimum itself (``max <= 1.001
    lower_bound_px``).  ``X`` (the solve's points) starts the triangulations of
    the bisection's feasibility checks; ``bisect_rel=None`` skips the bisection.

    Returns a dict: ``proven`` (True, False where no window proved it, None where
    no conclusive answer came), ``rel``, ``value_px`` (the max), ``lower_bound_px``
    (the highest level certified infeasible; None unless proven), ``upper_bound_px``,
    ``n_points_grown`` and ``n_obs_grown`` (the tracks of the bisection's last test), ``window``,
    ``n_points``, ``n_images``, ``n_obs`` (of the last subset tried), ``time_s``
    (all tries) and ``tries`` (one a window) and ``levels`` (the proving window's
    decided level, then each Clarabel solve of the bisection: level, infeasible
    (True / False / None), seconds).
    """
    from krot_colmap.kernels.subproblems import points_near

    ref = load_reference()
    p = problem
    f = float(np.max(errors))
    out = {"proven": None, "rel": rel, "value_px": f, "lower_bound_px": None, "tries": [], "levels": []}
    tic = time.perf_counter()

    def left():
        return budget_s - (time.perf_counter() - tic)

    for window in windows:
        if left() <= 0:
            break
        keep_point = np.zeros(p.n_points, dtype=bool)
        keep_point[points_near(errors, p.pt_ptr, p.pt_obs, f * (1.0 - window), True)] = True
        _, sub = _tracks_subproblem(p, keep_point)
        if sub.n_obs > max_obs:
            break
        t0 = time.perf_counter()
        try:
            level, proven = ref.decided_level(
                sub.R, sub.focal, sub.uv, sub.obs_image, sub.obs_point, f, rel,
                n_points=sub.n_points, time_limit=budget_s / 3,
            )  # fmt: skip
            out["levels"] = [[level, proven, time.perf_counter() - t0]]
            if proven:
                out["lower_bound_px"] = level
        except ref.ReferenceSolverError:
            proven = None
        out.update(window=window, n_points=sub.n_points, n_images=sub.n_images, n_obs=sub.n_obs)
        out["tries"].append({"window": window, "n_obs": sub.n_obs, "proven": proven,
                             "time_s": time.perf_counter() - t0})  # fmt: skip
        if proven is not None:
            out["proven"] = proven
        if proven:
            break
    if out["proven"] and bisect_rel is not None:
        lo, hi = out["lower_bound_px"], f
        keep = keep_point  # grown_level_test returns a grown copy
        while hi - lo > bisect_rel * f and left() > 0:
            mid = 0.5 * (lo + hi)
            ans, keep, upper = grown_level_test(p, keep, mid, X, budget_s=left(), levels=out["levels"])
            if ans is None:
                break
            if ans:
                lo = mid
            else:
                hi = upper
        out["lower_bound_px"] = lo
        out["upper_bound_px"] = hi
        out["n_points_grown"] = int(keep.sum())
        out["n_obs_grown"] = int(keep[p.obs_point].sum())
    out["time_s"] = time.perf_counter() - tic
    return out


def _tracks_subproblem(problem, keep_point):
    """The whole tracks of the points in ``keep_point``: ``(keep_image, subproblem)``."""
    from krot_colmap.problem import subproblem

    keep_image = np.zeros(problem.n_images, dtype=bool)
    keep_image[problem.obs_image[keep_point[problem.obs_point]]] = True
    return keep_image, subproblem(problem, keep_image, keep_point)


def grown_level_test(problem, keep_point, level, X=None, budget_s=600.0, levels=None, max_rounds=10):
    """Is ``level`` below the minimax optimum?  Whole tracks are added until it is decided.

    The whole tracks of the points in ``keep_point`` (and of one point of every
    image they miss) go to Clarabel at ``level``.  Infeasible there: the level is
    a certified lower bound of the whole problem (dropping observations can only
    lower the optimum).  Feasible: every point is triangulated (FDM) with the
    restricted solution's translations; where no point outside the set exceeds
    the level, that whole solution's max is an upper bound of the optimum;
    otherwise the tracks of the points above it join the set and the test runs
    again, at most ``max_rounds`` times.

    Returns ``(below, keep_point, upper)``: ``below`` True (a lower bound), False
    (``upper``, the whole solution's max, an upper bound) or None (inconclusive:
    Clarabel's answer, the rounds or ``budget_s`` ran out); ``keep_point`` the
    grown set (a superset of the one given).  Each Clarabel solve is appended to
    ``levels`` as ``[level, infeasible, seconds]``.
    """
    from krot_colmap.kernels.fdm import FDM_EPS_MIN, FDM_EPS_START, FDM_MAX_ITER, FDM_TOL_CENTER
    from krot_colmap.kernels.residuals import depths
    from krot_colmap.kernels.subproblems import intersect_points

    ref = load_reference()
    p = problem
    levels = [] if levels is None else levels
    keep = np.asarray(keep_point, dtype=bool).copy()
    seen = np.zeros(p.n_images, dtype=bool)
    seen[p.obs_image[keep[p.obs_point]]] = True
    for j in np.flatnonzero(~seen):  # every image in the set: its translation is solved
        if p.cam_ptr[j + 1] > p.cam_ptr[j]:
            keep[p.obs_point[p.cam_obs[p.cam_ptr[j]]]] = True
    every = np.arange(p.n_points, dtype=np.int64)
    fdm = (FDM_EPS_START, FDM_EPS_MIN, FDM_TOL_CENTER, FDM_MAX_ITER)
    tic = time.perf_counter()
    for _ in range(max_rounds):
        left = budget_s - (time.perf_counter() - tic)
        if left <= 1.0:
            return None, keep, None
        keep_image, sub = _tracks_subproblem(p, keep)
        t0 = time.perf_counter()
        try:
            ok, t_s, X_s = ref.feasible(sub.R, sub.focal, sub.uv, sub.obs_image, sub.obs_point, level,
                                        n_points=sub.n_points, time_limit=left)  # fmt: skip
        except ref.ReferenceSolverError:
            levels.append([level, None, time.perf_counter() - t0])
            return None, keep, None
        levels.append([level, not ok, time.perf_counter() - t0])
        if not ok:
            return True, keep, None
        t = np.zeros((p.n_images, 3))
        t[keep_image] = t_s
        X_all = np.zeros((p.n_points, 3))
        X_all[keep] = X_s
        if X is not None:  # the solve's points, moved to the restricted solution's gauge
            Xk = X[keep]
            dk = Xk - Xk.mean(0)
            scale = float((dk * (X_s - X_s.mean(0))).sum() / max((dk * dk).sum(), 1e-300))
            X_all[~keep] = scale * (X[~keep] - Xk.mean(0)) + X_s.mean(0)
        # the triangulations' settings are in scene units: mean depth 1 (errors do not change)
        dep = np.empty(p.n_obs)
        depths(p.R, p.obs_image, p.obs_point, t, X_all, dep)
        unit = float(keep[p.obs_point].sum() / dep[keep[p.obs_point]].sum())
        t = np.ascontiguousarray(t * unit)
        X_all = np.ascontiguousarray(X_all * unit)
        f_out = np.empty(p.n_points)
        iters = np.empty(p.n_points, dtype=np.int64)
        intersect_points(p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, t, X_all, every, 2, *fdm, f_out,
                         iters, numba.get_num_threads())  # fmt: skip
        above = ~keep & ~(f_out <= level)
        if not above.any():
            return False, keep, float(f_out.max())
        keep |= above
    return None, keep, None
