"""Independent convex-programming reference for the known-rotation L-infinity problem.

This module is deliberately simple and solver-based so that it can serve as an
"obviously correct" oracle against which the product minimax solver is checked.

Problem
-------
Given rotations ``R[j]`` (cam_from_world), focal lengths ``F_j = diag(fx_j, fy_j)``
and normalised (undistorted) image coordinates ``x_n`` of each observation ``i``
(image ``j``, point ``k``), the unknowns are translations ``t`` and points ``X``.
With ``a = R[j] @ X[k] + t[j]`` the residual is::

    e_i = || F_j (x_n - a[:2] / a[2]) ||_p ,   a[2] > 0,   p in {1, 2, inf}.

Multiplying by ``a[2] > 0``, ``e_i <= gamma`` is equivalent to::

    || F_j (x_n * a[2] - a[:2]) ||_p <= gamma * a[2],

whose left-hand side is linear in ``(t, X)``.  For fixed ``gamma`` the feasible set
is therefore a convex cone (second-order cones for p = 2, polyhedral for p = 1 and
p = inf).  The cone is homogeneous in ``(t, X)``, so "strictly positive depths" can
be normalised to "all depths >= 1"; the translation gauge is fixed by ``t[0] = 0``.
The minimax value is found by bisection on ``gamma``.
"""

from __future__ import annotations

import math

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

__all__ = [
    "ReferenceSolverError",
    "residuals",
    "feasible",
    "minimax_optimum",
    "certify_lower_bound",
    "certify_within",
    "decided_level",
    "problem_from_reconstruction",
]

_NORMS = {1: 1, 2: 2, "1": 1, "2": 2, "l1": 1, "l2": 2, "inf": math.inf, "linf": math.inf}


class ReferenceSolverError(RuntimeError):
    """Raised when a solver returns an inconclusive status (neither solved nor
    certified primal infeasible)."""


def _norm_key(norm):
    """Map ``norm`` (1, 2, ``np.inf``, or a string such as ``"inf"``) to 1, 2 or inf."""
    if isinstance(norm, str):
        key = norm.strip().lower()
    elif isinstance(norm, (int, float, np.integer, np.floating)) and math.isinf(norm):
        return math.inf
    else:
        key = int(norm) if float(norm) == int(norm) else norm
    if key not in _NORMS:
        raise ValueError(f"unsupported norm {norm!r}; use 1, 2 or inf")
    return _NORMS[key]


def _as_arrays(R, focal, uv_norm, obs_image, obs_point):
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    focal = np.asarray(focal, dtype=np.float64).reshape(-1, 2)
    uv_norm = np.asarray(uv_norm, dtype=np.float64).reshape(-1, 2)
    obs_image = np.asarray(obs_image, dtype=np.int64).ravel()
    obs_point = np.asarray(obs_point, dtype=np.int64).ravel()
    if focal.shape[0] != R.shape[0]:
        raise ValueError("R and focal disagree on n_images")
    if not (uv_norm.shape[0] == obs_image.shape[0] == obs_point.shape[0]):
        raise ValueError("uv_norm, obs_image, obs_point disagree on n_obs")
    if obs_image.size and (obs_image.min() < 0 or obs_image.max() >= R.shape[0]):
        raise ValueError("obs_image out of range")
    if obs_point.size and obs_point.min() < 0:
        raise ValueError("obs_point out of range")
    return R, focal, uv_norm, obs_image, obs_point


# ---------------------------------------------------------------------------
# Residuals
# ---------------------------------------------------------------------------


def residuals(R, focal, uv_norm, obs_image, obs_point, t, X, norm=2):
    """Reprojection errors in pixels under the given norm.

    Parameters
    ----------
    R : (n_images, 3, 3) float64
        Rotations, cam_from_world.
    focal : (n_images, 2) float64
        ``(fx, fy)`` in pixels.
    uv_norm : (n_obs, 2) float64
        Normalised image coordinates of each observation.
    obs_image, obs_point : (n_obs,) int64
        Image and point index of each observation.
    t : (n_images, 3) float64
        Translations (cam_from_world).
    X : (n_points, 3) float64
        Points in world coordinates.
    norm : {1, 2, inf}
        Norm of the 2-vector pixel error.

    Returns
    -------
    e : (n_obs,) float64
        ``|| diag(fx, fy) (x_n - a[:2]/a[2]) ||_p`` with ``a = R X + t``;
        ``inf`` where the depth ``a[2] <= 0``.
    """
    R, focal, uv_norm, obs_image, obs_point = _as_arrays(R, focal, uv_norm, obs_image, obs_point)
    p = _norm_key(norm)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    a = np.einsum("nij,nj->ni", R[obs_image], X[obs_point]) + t[obs_image]
    depth = a[:, 2]
    e = np.full(a.shape[0], np.inf)
    ok = depth > 0
    d = focal[obs_image[ok]] * (uv_norm[ok] - a[ok, :2] / depth[ok, None])
    e[ok] = np.linalg.norm(d, ord=p, axis=1)
    return e


# ---------------------------------------------------------------------------
# Linear map (t[1:], X) -> (u, depth) for every observation
# ---------------------------------------------------------------------------


def _observation_rows(R, focal, uv_norm, obs_image, obs_point, n_points):
    """Sparse matrices ``U1, U2, D`` (each n_obs x n_var) with

    ``u_i = F_j (x_n a_2 - a_{1:2}) = (U1 z, U2 z)`` and ``a_2 = D z``,

    where ``z = [t[1:].ravel(), X.ravel()]`` (the gauge ``t[0] = 0`` removes the
    first three translation variables).
    """
    n_images = R.shape[0]
    n_obs = obs_image.shape[0]
    n_t = 3 * (n_images - 1)
    n_var = n_t + 3 * n_points

    # a = R_j X_k + t_j: coefficient of X_k[c] in a[r] is R_j[r, c]; of t_j[r] is 1.
    Rj = R[obs_image]  # (n_obs, 3, 3)
    fx = focal[obs_image, 0]
    fy = focal[obs_image, 1]
    x1 = uv_norm[:, 0]
    x2 = uv_norm[:, 1]
    # Row-vectors (over a) of u1 = fx (x1 a2 - a0), u2 = fy (x2 a2 - a1), depth = a2.
    W = np.zeros((n_obs, 3, 3))  # W[i, q, r]: coefficient of a[r] in output q
    W[:, 0, 0] = -fx
    W[:, 0, 2] = fx * x1
    W[:, 1, 1] = -fy
    W[:, 1, 2] = fy * x2
    W[:, 2, 2] = 1.0
    WX = np.einsum("nqr,nrc->nqc", W, Rj)  # coefficients of X_k[c]

    mats = []
    obs = np.arange(n_obs)
    for q in range(3):
        rows = [np.repeat(obs, 3)]
        cols = [n_t + 3 * np.repeat(obs_point, 3) + np.tile(np.arange(3), n_obs)]
        vals = [WX[:, q, :].ravel()]
        has_t = obs_image > 0
        if np.any(has_t):
            it = obs[has_t]
            rows.append(np.repeat(it, 3))
            cols.append(3 * (np.repeat(obs_image[has_t], 3) - 1) + np.tile(np.arange(3), it.size))
            vals.append(W[has_t, q, :].ravel())
        M = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n_obs, n_var),
        )
        M.eliminate_zeros()
        mats.append(M)
    return mats[0], mats[1], mats[2], n_var


def _unpack(z, n_images, n_points):
    n_t = 3 * (n_images - 1)
    t = np.zeros((n_images, 3))
    t[1:] = z[:n_t].reshape(-1, 3)
    X = z[n_t:].reshape(n_points, 3).copy()
    return t, X


# ---------------------------------------------------------------------------
# Feasibility oracle
# ---------------------------------------------------------------------------

_CLARABEL_DEFAULTS = dict(
    verbose=False,
    max_iter=500,
    tol_feas=1e-9,
    tol_gap_abs=1e-9,
    tol_gap_rel=1e-9,
    tol_infeas_abs=1e-9,
    tol_infeas_rel=1e-9,
    presolve_enable=True,
)


def _feasible_socp(U1, U2, D, n_obs, n_var, gamma, clarabel_settings, time_limit):
    # Clarabel: A z + s = b, s in K.  Cones:
    #   nonnegative: s = D z - 1 >= 0       -> A = -D, b = -1
    #   SOC_i (dim 3): s = (gamma D_i z, U1_i z, U2_i z) -> A = -[.], b = 0
    # Interleave SOC rows per observation: row 3i = gamma*D_i, 3i+1 = U1_i, 3i+2 = U2_i.
    stacked = sp.vstack([gamma * D, U1, U2], format="csr")  # rows q*n_obs + i
    perm = (np.arange(n_obs)[:, None] + n_obs * np.arange(3)[None, :]).ravel()
    soc = stacked[perm]
    A = sp.vstack([-D, -soc], format="csc")
    b = np.concatenate([-np.ones(n_obs), np.zeros(3 * n_obs)])
    cones = [clarabel.NonnegativeConeT(n_obs)] + [clarabel.SecondOrderConeT(3)] * n_obs
    P = sp.csc_matrix((n_var, n_var))
    q = np.zeros(n_var)

    settings = clarabel.DefaultSettings()
    opts = {**_CLARABEL_DEFAULTS, "time_limit": float(time_limit), **(clarabel_settings or {})}
    for k, v in opts.items():
        setattr(settings, k, v)
    solver = clarabel.DefaultSolver(P, q, A, b, cones, settings)
    sol = solver.solve()
    status = sol.status
    if status == clarabel.SolverStatus.Solved:
        return True, np.asarray(sol.x), str(status)
    if status == clarabel.SolverStatus.PrimalInfeasible:
        return False, None, str(status)
    raise ReferenceSolverError(
        f"Clarabel returned inconclusive status {status} at gamma={gamma!r} "
        f"(iterations={sol.iterations})"
    )


def _feasible_lp(U1, U2, D, n_obs, n_var, gamma, p, margin_tol, time_limit):
    # Margin LP over z' = (z, s):
    #     maximise s  s.t.  l_c(u_i) + s <= gamma * a2_i   (4 rows per observation)
    #                       a2_i >= 1,  s <= 1,
    # where l_c ranges over the 4 linear pieces of the norm:
    #     p = inf: +-u1, +-u2;   p = 1: s1 u1 + s2 u2, s1, s2 in {+1, -1}.
    # The LP is always feasible (s -> -inf) and bounded (s <= 1), so HiGHS must
    # return "optimal", and the sign of the optimum s* decides: s* > 0 gives a
    # strictly feasible point, s* < 0 is certified by LP duality (the dual
    # solution bounds s* from above).  The plain feasibility LP (zero objective)
    # was tried first and made HiGHS stall for minutes in the simplex clean-up
    # for gamma within ~1e-5 of the optimum.
    if p == math.inf:
        blocks = [U1 - gamma * D, -U1 - gamma * D, U2 - gamma * D, -U2 - gamma * D]
    else:
        blocks = [s1 * U1 + s2 * U2 - gamma * D for s1 in (1, -1) for s2 in (1, -1)]
    A_ub = sp.vstack(
        [
            sp.hstack([sp.vstack(blocks), sp.csc_matrix(np.ones((4 * n_obs, 1)))]),
            sp.hstack([-D, sp.csc_matrix((n_obs, 1))]),
        ],
        format="csc",
    )
    b_ub = np.concatenate([np.zeros(4 * n_obs), -np.ones(n_obs)])
    c = np.zeros(n_var + 1)
    c[-1] = -1.0
    bounds = [(None, None)] * n_var + [(None, 1.0)]
    res = linprog(
        c,
        A_ub=A_ub,
        b_ub=b_ub,
        bounds=bounds,
        method="highs-ipm",
        options={"presolve": True, "time_limit": float(time_limit)},
    )
    if res.status != 0:
        raise ReferenceSolverError(
            f"HiGHS returned status {res.status} ({res.message}) at gamma={gamma!r}"
        )
    margin = -float(res.fun)
    if margin >= margin_tol:
        return True, np.asarray(res.x[:-1]), f"{res.message}; margin {margin:.3g}"
    if margin <= -margin_tol:
        return False, None, f"{res.message}; margin {margin:.3g}"
    raise ReferenceSolverError(
        f"HiGHS margin LP inconclusive at gamma={gamma!r}: optimal margin {margin!r} "
        f"within +-{margin_tol} of 0 (gamma is within solver tolerance of the optimum)"
    )


def feasible(
    R,
    focal,
    uv_norm,
    obs_image,
    obs_point,
    gamma,
    norm=2,
    *,
    n_points=None,
    clarabel_settings=None,
    check_tol=1e-6,
    margin_tol=1e-7,
    time_limit=120.0,
):
    """Is there ``(t, X)`` with every residual ``<= gamma`` and every depth ``>= 1``?

    Parameters
    ----------
    R : (n_images, 3, 3) float64
        Rotations, cam_from_world.
    focal : (n_images, 2) float64
        ``(fx, fy)`` in pixels.
    uv_norm : (n_obs, 2) float64
        Normalised image coordinates.
    obs_image, obs_point : (n_obs,) int64
        Image index in ``[0, n_images)``, point index in ``[0, n_points)``.
    gamma : float
        Residual bound in pixels (>= 0).
    norm : {1, 2, inf}
        p = 2: a pure feasibility SOCP (zero objective) solved with Clarabel,
        one 3-dim second-order cone ``(gamma a2, F (x_n a2 - a[:2]))`` per
        observation plus ``a2 >= 1``; feasible iff Clarabel says ``Solved``,
        infeasible iff it says ``PrimalInfeasible``.
        p = 1, inf: a "margin" LP solved with HiGHS
        (``scipy.optimize.linprog(method="highs-ipm")``): maximise ``s`` subject
        to ``l(u_i) + s <= gamma a2_i`` for the 4 linear pieces ``l`` of the
        norm, ``a2_i >= 1`` and ``s <= 1``.  It is always feasible and bounded,
        so HiGHS must report optimal; feasible iff ``s* >= margin_tol``,
        infeasible (certified by the LP dual) iff ``s* <= -margin_tol``.
    n_points : int, optional
        Number of points (default ``obs_point.max() + 1``).
    clarabel_settings : dict, optional
        Overrides of the Clarabel settings (see ``_CLARABEL_DEFAULTS``).
    check_tol : float
        Relative slack allowed when re-checking a returned solution in pixel
        space: the max residual must be
        ``<= gamma * (1 + check_tol) + 1e-3 * check_tol``
        and the min depth ``>= 1 - check_tol``; otherwise an exception is raised.
    margin_tol : float
        Dead band around 0 of the optimal LP margin (p = 1, inf) inside which
        the answer is reported as inconclusive.
    time_limit : float
        Seconds allowed to one solver call; running out raises.

    Returns
    -------
    ok : bool
        True when feasible (and the returned point re-checked in pixel space),
        False when the solver certifies primal infeasibility.
    t : (n_images, 3) float64 or None
        Translations of the solution with ``t[0] = 0`` (None if infeasible).
    X : (n_points, 3) float64 or None
        Points of the solution (None if infeasible).

    Raises
    ------
    ReferenceSolverError
        If the solver's status is inconclusive (iteration limit, numerical
        trouble, "almost" statuses), or if a "solved" point fails the re-check.
    """
    R, focal, uv_norm, obs_image, obs_point = _as_arrays(R, focal, uv_norm, obs_image, obs_point)
    p = _norm_key(norm)
    gamma = float(gamma)
    if gamma < 0:
        raise ValueError("gamma must be >= 0")
    if n_points is None:
        n_points = int(obs_point.max()) + 1 if obs_point.size else 0
    n_images = R.shape[0]
    n_obs = obs_image.shape[0]
    U1, U2, D, n_var = _observation_rows(R, focal, uv_norm, obs_image, obs_point, n_points)

    if p == 2:
        ok, z, msg = _feasible_socp(U1, U2, D, n_obs, n_var, gamma, clarabel_settings, time_limit)
    else:
        ok, z, msg = _feasible_lp(U1, U2, D, n_obs, n_var, gamma, p, margin_tol, time_limit)
    if not ok:
        return False, None, None

    t, X = _unpack(z, n_images, n_points)
    # Independent re-check of the certificate of feasibility in pixel space.
    a2 = D @ z
    e = residuals(R, focal, uv_norm, obs_image, obs_point, t, X, p)
    if a2.min() < 1 - check_tol or e.max() > gamma * (1 + check_tol) + 1e-3 * check_tol:
        raise ReferenceSolverError(
            f"solver reported feasible ({msg}) at gamma={gamma!r} but the solution has "
            f"max residual {e.max()!r} and min depth {a2.min()!r}"
        )
    return True, t, X


def certify_lower_bound(R, focal, uv_norm, obs_image, obs_point, gamma, norm=2, **kwargs):
    """True when ``gamma`` is a certified lower bound of the minimax optimum.

    That is, the solver certifies that no ``(t, X)`` achieves every residual
    ``<= gamma`` with positive depths.  Arguments as in :func:`feasible`.

    Returns
    -------
    bool
    """
    ok, _, _ = feasible(R, focal, uv_norm, obs_image, obs_point, gamma, norm, **kwargs)
    return not ok


def certify_within(R, focal, uv_norm, obs_image, obs_point, value, rel, norm=2, **kwargs):
    """True when ``value`` is certified to lie within ``rel`` of the minimax optimum.

    That is, the solver proves some level ``>= value * (1 - rel)`` infeasible
    (:func:`decided_level`).

    Raises
    ------
    ReferenceSolverError
        If the solver is inconclusive at all three levels.
    """
    return decided_level(R, focal, uv_norm, obs_image, obs_point, value, rel, norm, **kwargs)[1]


def decided_level(R, focal, uv_norm, obs_image, obs_point, value, rel, norm=2, **kwargs):
    """The first conclusive level near ``value * (1 - rel)`` and whether it is a lower bound.

    Clarabel can be inconclusive ("almost" statuses) at one level and settle at
    another a hair away, so the levels ``value * (1 - rel)``, ``value * (1 - 0.8 rel)``
    and ``value * (1 - 0.6 rel)`` are tried in turn: the first conclusive one
    decides.

    Returns
    -------
    (level, infeasible) : float, bool
        ``infeasible`` True: ``level`` is a certified lower bound of the optimum.

    Raises
    ------
    ReferenceSolverError
        If the solver is inconclusive at all three levels.
    """
    errors = []
    for share in (1.0, 0.8, 0.6):
        level = value * (1.0 - share * rel)
        try:
            return level, certify_lower_bound(R, focal, uv_norm, obs_image, obs_point, level, norm, **kwargs)
        except ReferenceSolverError as exc:
            errors.append(str(exc))
    raise ReferenceSolverError("; ".join(errors))


def minimax_optimum(
    R,
    focal,
    uv_norm,
    obs_image,
    obs_point,
    norm=2,
    rel_tol=1e-4,
    upper=None,
    abs_tol=1e-6,
    **kwargs,
):
    """Bracket the minimax optimum ``min_{t,X} max_i e_i`` by bisection.

    Parameters
    ----------
    R, focal, uv_norm, obs_image, obs_point :
        As in :func:`feasible`.
    norm : {1, 2, inf}
    rel_tol : float
        Stop when ``hi - lo <= rel_tol * hi``.
    abs_tol : float
        ... or when ``hi - lo <= abs_tol`` (pixels), for an optimum at or near
        0 (noise-free data), where the solvers' absolute tolerances dominate.
    upper : float, optional
        A known feasible upper bound (e.g. the model's max residual).  If not
        given, one is found by doubling from 1 px.  If ``upper`` turns out
        infeasible, doubling continues from it.
    **kwargs :
        Passed to :func:`feasible`.

    Returns
    -------
    lo, hi : float
        ``lo`` is certified infeasible (or 0), ``hi`` is attained by a
        re-checked feasible solution, so ``lo <= optimum <= hi``.

    Notes
    -----
    The test point is the geometric mean of ``(lo, hi)`` (the arithmetic one
    while ``lo == 0``).  After a feasible test, ``hi`` becomes the actual max
    residual of the returned solution (which is ``<= gamma``).  If a test is
    inconclusive (the solver raises :class:`ReferenceSolverError`, which only
    happens within solver tolerance of the optimum) two nearby test points,
    ``mid +- (hi - lo) / 8``, are tried before giving up; no answer is ever
    guessed.
    """
    args = (R, focal, uv_norm, obs_image, obs_point)
    p = _norm_key(norm)

    def test(gamma):
        ok, t, X = feasible(*args, gamma, norm, **kwargs)
        if not ok:
            return False, None
        return True, float(residuals(*args, t, X, p).max())

    lo = 0.0
    hi = 1.0 if upper is None else float(upper)
    while True:
        ok, e = test(hi)
        if ok:
            hi = min(hi, e)
            break
        lo = hi
        hi *= 2.0
        if hi > 1e12:
            raise ReferenceSolverError("no feasible upper bound found below 1e12 px")
    while hi - lo > max(rel_tol * hi, abs_tol):
        mid = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        step = (hi - lo) / 8.0
        errors = []
        for gamma in (mid, mid + step, mid - step):
            try:
                ok, e = test(gamma)
            except ReferenceSolverError as exc:
                errors.append(exc)
                continue
            if ok:
                hi = min(gamma, e)
            else:
                lo = gamma
            break
        else:
            raise ReferenceSolverError(
                f"bisection stuck in [{lo!r}, {hi!r}]: " + "; ".join(map(str, errors))
            )
    return lo, hi


# ---------------------------------------------------------------------------
# pycolmap adaptor
# ---------------------------------------------------------------------------


def problem_from_reconstruction(rec):
    """Build the problem arrays from a ``pycolmap.Reconstruction``.

    Only registered images are used, and only 3D points with at least two
    observations in registered images.  ``uv_norm`` is the camera's
    ``cam_from_img`` of the observed keypoints (i.e. undistorted normalised
    coordinates), so residuals are measured in the undistorted image scaled by
    the focal lengths (not in the distorted pixel grid).

    Parameters
    ----------
    rec : pycolmap.Reconstruction

    Returns
    -------
    dict with keys
        ``R`` (n_images, 3, 3), ``focal`` (n_images, 2), ``uv_norm`` (n_obs, 2),
        ``obs_image`` (n_obs,) int64, ``obs_point`` (n_obs,) int64,
        ``t_model`` (n_images, 3), ``X_model`` (n_points, 3),
        ``residuals_model`` (n_obs,) p = 2 residuals under the model,
        ``image_ids`` (n_images,) COLMAP image ids, ``point3D_ids``
        (n_points,) COLMAP point ids, ``point2D_idx`` (n_obs,) keypoint index
        of each observation.
    """
    image_ids = sorted(int(i) for i in rec.reg_image_ids())
    n_images = len(image_ids)
    R = np.empty((n_images, 3, 3))
    t_model = np.empty((n_images, 3))
    focal = np.empty((n_images, 2))

    per_image = []  # (image index, point3D ids, point2D idxs, uv_norm)
    for j, iid in enumerate(image_ids):
        image = rec.images[iid]
        camera = rec.cameras[image.camera_id]
        pose = image.cam_from_world()
        R[j] = np.asarray(pose.rotation.matrix())
        t_model[j] = np.asarray(pose.translation)
        focal[j] = (camera.focal_length_x, camera.focal_length_y)
        # Only the keypoints that observe a 3D point (no loop over all keypoints).
        idxs = np.asarray(image.get_observation_point2D_idxs(), dtype=np.int64)
        if idxs.size == 0:
            continue
        pts = image.get_observation_points2D()
        xy = np.array([p.xy for p in pts], dtype=np.float64).reshape(-1, 2)
        pids = np.array([p.point3D_id for p in pts], dtype=np.int64)
        uv = np.asarray(camera.cam_from_img(xy), dtype=np.float64).reshape(-1, 2)
        per_image.append((j, pids, idxs, uv))

    if per_image:
        obs_image = np.concatenate([np.full(q[1].size, q[0], dtype=np.int64) for q in per_image])
        pid_all = np.concatenate([q[1] for q in per_image])
        p2d_all = np.concatenate([q[2] for q in per_image])
        uv_all = np.concatenate([q[3] for q in per_image])
    else:
        obs_image = np.zeros(0, np.int64)
        pid_all = np.zeros(0, np.int64)
        p2d_all = np.zeros(0, np.int64)
        uv_all = np.zeros((0, 2))

    uniq, inverse, counts = np.unique(pid_all, return_inverse=True, return_counts=True)
    keep_point = counts >= 2
    keep_obs = keep_point[inverse]
    point3D_ids = uniq[keep_point]
    new_index = np.cumsum(keep_point) - 1
    obs_point = new_index[inverse[keep_obs]].astype(np.int64)
    obs_image = obs_image[keep_obs]
    uv_norm = uv_all[keep_obs]
    point2D_idx = p2d_all[keep_obs]
    X_model = np.array([rec.points3D[int(pid)].xyz for pid in point3D_ids], dtype=np.float64)
    X_model = X_model.reshape(-1, 3)

    res_model = residuals(R, focal, uv_norm, obs_image, obs_point, t_model, X_model, 2)
    return dict(
        R=R,
        focal=focal,
        uv_norm=uv_norm,
        obs_image=obs_image,
        obs_point=obs_point,
        t_model=t_model,
        X_model=X_model,
        residuals_model=res_model,
        image_ids=np.asarray(image_ids, dtype=np.int64),
        point3D_ids=point3D_ids.astype(np.int64),
        point2D_idx=point2D_idx,
    )
