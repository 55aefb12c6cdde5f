"""Resection-intersection driver: global steps, sweeps, stall escape, certificate.

A few global reweighted linear steps (:mod:`krot_colmap.global_step`) first
correct a start that is wrong at large scale.  Then each sweep triangulates
every point and resects every image with FDM.
When a sweep lowers the max error by less than ``stall_rel`` the solver takes
joint descent steps over all variables (:mod:`krot_colmap.kernels.joint`),
which leave the stall, and it stops only when the joint certificate holds: zero
in the hull of the normalised gradients of the pieces within ``cert_eps`` of the
maximum.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from .align import camera_centers
from .global_step import lawson_steps
from .kernels import joint as joint_kernels
from .kernels.band import pool_band, pool_update, screen_positions, stamp, stamped_max
from .kernels.drift import (
    add_drift,
    dirty_moved,
    drift_kappa,
    drift_reference,
    mark_dirty,
    moved_count,
    window_observations,
)
from .kernels.fdm import (
    FDM_EPS_MIN,
    FDM_EPS_START,
    FDM_MAX_ITER,
    FDM_TOL_CENTER,
    LS_MAX_ITER,
    LS_REL_TOL,
)
from .kernels.joint import (
    active_gradients,
    apply_step,
    clear_direction,
    joint_direction,
    joint_line_search,
    joint_min_norm,
    moved_observations,
    moved_observations_scan,
)
from .kernels.nnls import CG_LOOSE, CG_RETRY, CG_TOL, STEP_TOLS, group_images
from .kernels.residuals import (
    NORM_CODES,
    depths,
    reprojection_errors,
    reprojection_errors_at,
    reprojection_errors_of,
    scatter_values,
)
from .kernels.subproblems import intersect_points, points_near, resect_translations
from .options import SolverOptions
from .problem import Problem

logger = logging.getLogger(__name__)

# A joint step moves every observation of the images and points it moves: on
# large scenes nearly all of them.  Its line search runs over those within SCREEN
# of the max only and is checked at its result over all (see _Joint._screened),
# where this many or more are moved.
SCREEN = 0.05
SCREEN_MIN = 20_000
# rounds of the sweep's screened extrapolation before it searches over every observation
EXTRAPOLATE_ROUNDS = 3
# the moved observations come from one scan of all (in memory order) where the
# moved images' and points' lists hold at least 1 / SCAN_SHARE of the observations
SCAN_SHARE = 8
# Scenes of this many observations or more leave the errors a joint step cannot
# bring near the max unevaluated (kernels/drift.py): the windows hold the errors
# within DRIFT_WINDOW of the max at the reference, the threshold lies DRIFT_MARGIN
# below the screened band (the reference is rebuilt once the max has dropped that
# far), and the observations of moved points may fill 1 / DIRTY_SHARE of all.
DRIFT_MIN_OBS = 100_000
DRIFT_WINDOW = 0.3
DRIFT_MARGIN = 0.01
DIRTY_SHARE = 4


@dataclass
class SolveResult:
    """Outcome of :func:`solve`.

    Attributes
    ----------
    t : (n_images, 3) translations of ``cam_from_world`` (solver frame).
    X : (n_points, 3) points (solver frame).
    errors : (n_obs,) final per-observation errors in pixels.
    history : max error at the start, after each global step and after each sweep.
    sweeps, joint_steps, global_steps : counts.
    certified : the certificate holds at ``cert_eps``.
    stationarity : norm of the min-norm point of the certificate.
    time_s : wall time of the solve.
    fdm_steps : total FDM steps over all sub-problems.
    time_limited : the solve stopped at ``time_limit_s``.
    """

    t: np.ndarray
    X: np.ndarray
    errors: np.ndarray
    history: list[float] = field(default_factory=list)
    sweeps: int = 0
    joint_steps: int = 0
    global_steps: int = 0
    certified: bool = False
    stationarity: float = float("inf")
    time_s: float = 0.0
    fdm_steps: int = 0
    time_limited: bool = False


def residuals(problem: Problem, t: np.ndarray, X: np.ndarray, norm: str = "2") -> np.ndarray:
    """(n_obs,) pixel errors of ``(t, X)``; ``inf`` where a depth is not positive."""
    out = np.empty(problem.n_obs)
    p = problem
    reprojection_errors(
        p.R, p.focal, p.uv, p.obs_image, p.obs_point,
        np.ascontiguousarray(t, dtype=np.float64), np.ascontiguousarray(X, dtype=np.float64),
        NORM_CODES[norm], out,
    )  # fmt: skip
    return out


def observation_depths(problem: Problem, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(n_obs,) depth of every observation."""
    out = np.empty(problem.n_obs)
    depths(problem.R, problem.obs_image, problem.obs_point, t, X, out)
    return out


def _normalise_scale(problem: Problem, t: np.ndarray, X: np.ndarray) -> None:
    """Rescale ``(t, X)`` in place to mean depth 1 (errors are unchanged)."""
    mean = float(observation_depths(problem, t, X).mean())
    if np.isfinite(mean) and mean > 0:
        t /= mean
        X /= mean


def _normalised_errors(problem: Problem, t: np.ndarray, X: np.ndarray, norm: str) -> np.ndarray:
    """:func:`_normalise_scale` in place, then the (n_obs,) errors there."""
    _normalise_scale(problem, t, X)
    return residuals(problem, t, X, norm)


def _window_floor(f: float, window: float) -> float:
    """The lowest error within ``window`` of the max ``f``; ``-inf`` (every error)
    where the window is 1 or more or ``f`` is not finite and positive."""
    if window >= 1.0 or not np.isfinite(f) or f <= 0.0:
        return -np.inf
    return f * (1.0 - window)


def _near_max(p: Problem, err, f: float, window: float, near: bool, all_points):
    """The points with an error within ``window`` of the max ``f`` (``near``), or the
    rest: all points, or none, where :func:`_window_floor` takes every error."""
    lo = _window_floor(f, window)
    if lo == -np.inf:
        return all_points if near else all_points[:0]
    return points_near(err, p.pt_ptr, p.pt_obs, lo, near)


def _extrapolate(p: Problem, t, X, dt, dX, norm: str, all_obs: np.ndarray) -> np.ndarray:
    """Exact line search along the last sweep's change, in place, then the scale
    normalised; returns the errors there.

    Block coordinate descent creeps along a valley, each sweep a small step in
    much the same direction; a step along that direction takes the valley at
    once.  The line search runs over the observations within ``SCREEN`` of the
    max and is checked at its result over all: where none of the others ends
    above the screened ones' max there, the max fell as far as along the line
    over every observation (that max is at least the screened one everywhere).
    Where some do, those near the top there join the screened set and the line
    search runs again, up to ``EXTRAPOLATE_ROUNDS`` times; after that, and where
    the set holds half of all observations, it runs over every observation, so
    the max can only fall.
    """
    code = NORM_CODES[norm]
    dt = np.ascontiguousarray(dt)
    dX = np.ascontiguousarray(dX)
    err = residuals(p, t, X, norm)
    f = float(err.max()) if err.size else 0.0
    screened = np.flatnonzero(err >= f * (1.0 - SCREEN)) if np.isfinite(f) and f > 0.0 else all_obs
    for _ in range(EXTRAPOLATE_ROUNDS):
        if 2 * screened.size > err.size:
            break
        alpha, f_screen = joint_line_search(
            p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, dt, dX, screened, code,
            LS_REL_TOL, LS_MAX_ITER, numba.get_num_threads(),
        )  # fmt: skip
        if not (alpha > 0.0 and np.isfinite(f_screen)):
            # the screened set holds the max: nowhere along the line is it lower
            return _normalised_errors(p, t, X, norm)
        t_try = t + alpha * dt
        X_try = X + alpha * dX
        err = _normalised_errors(p, t_try, X_try, norm)
        top = float(err[screened].max())
        if float(err.max()) <= top:
            t[:] = t_try
            X[:] = X_try
            return err
        screened = np.union1d(screened, np.flatnonzero(err >= top * (1.0 - SCREEN)))
    alpha, f_new = joint_line_search(
        p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, dt, dX, all_obs, code,
        LS_REL_TOL, LS_MAX_ITER, numba.get_num_threads(),
    )  # fmt: skip
    if alpha > 0.0 and np.isfinite(f_new):
        t += alpha * dt
        X += alpha * dX
    return _normalised_errors(p, t, X, norm)


class _Joint:
    """Joint steps and the certificate over the whole problem."""

    def __init__(self, problem: Problem, norm: int, fixed_image: int, opts: SolverOptions):
        self.p = problem
        self.norm = norm
        self.fixed = fixed_image
        self.max_active = opts.max_active
        self.band_pieces = opts.band_pieces
        self.eps_floor = opts.cert_eps
        self.last_obs = np.empty(0, dtype=np.int64)
        self.last_weights = np.empty(0)
        # scratch kept between steps: marks of moved_observations, pool_update and
        # joint_direction, and the direction, zero outside the last step's images and points
        self.stamp = np.zeros(problem.n_obs, dtype=np.int64)
        self.img_mark = np.zeros(problem.n_images, dtype=np.int64)
        self.pt_mark = np.zeros(problem.n_points, dtype=np.int64)
        self.tag = 0
        self.dt = np.zeros((problem.n_images, 3))
        self.dX = np.zeros((problem.n_points, 3))
        # the observations near the max (kernels/band.py), valid for the array
        # self.pool_err as long as only step() changes it
        self.pool = np.empty(0, dtype=np.int64)
        self.pool_thresh = np.inf
        self.pool_err = None
        self.err_try = np.empty(0)  # scratch of the screened line search
        # marks of the screened observations, to find them among those evaluated after a step
        self.screen_mark = np.zeros(problem.n_obs, dtype=np.int32)
        self.screen_tag = 0
        self.screen_reevaluated = 0  # screened steps whose screened errors were evaluated again
        self.screened = 0
        self.screen_misses = 0
        # the drift reference (kernels/drift.py), valid for the array self.ref_err:
        # every other entry of it is exact or, with its true value, below self.theta
        self.drift_on = problem.n_obs >= DRIFT_MIN_OBS
        self.kappa = drift_kappa(norm)
        self.wide = 2.0 * max(opts.joint_eps, opts.cert_eps)  # the pool's widest band
        self.ref_err = None
        self.err_ref = np.empty(0)
        self.drift = np.zeros(problem.n_images)
        self.pt_dirty = np.zeros(problem.n_points, dtype=np.bool_)
        self.dirty_obs = np.empty(problem.n_obs // DIRTY_SHARE + 1, dtype=np.int64)
        self.n_dirty = 0
        self.drift_steps = 0  # steps that left errors unevaluated
        self.unevaluated = 0  # moved observations they left
        self.references = 0
        self.loose = False  # the last min-norm point came from a loose solve
        self.step_level = 0  # the steps' own solves stop at STEP_TOLS[step_level] (see step)
        self.image_group = None  # of the tight min-norm solves' deflation (kernels/nnls.py)

    def band(self, err, eps):
        """``(f, obs)``: the max error and the sorted observations with ``err >= f (1 - eps)``,
        from the pool when it holds them, else from a full scan (which rebuilds the pool
        at twice the band's width)."""
        if err is self.pool_err:
            f, obs, ok = pool_band(self.pool, err, eps, self.pool_thresh)
            if ok:
                return f, obs
        f = float(err.max())
        self.pool_err = None
        if not np.isfinite(f):
            return f, np.flatnonzero(err >= f * (1.0 - eps))
        self.pool_thresh = f * (1.0 - 2.0 * eps)
        self.pool = np.flatnonzero(err >= self.pool_thresh)
        if 8 * self.pool.size <= err.size:  # else the scan is as cheap
            self.pool_err = err
        # the band is the pool's top: the same sorted observations as a second scan
        return f, self.pool[err[self.pool] >= f * (1.0 - eps)]

    def max_error(self, err):
        """``err.max()``, from the pool when it holds it."""
        if err is self.pool_err:
            f, _, ok = pool_band(self.pool, err, 0.0, self.pool_thresh)
            if ok:
                return f
        return float(err.max())

    def min_norm(self, t, X, err, eps, cg_tol=CG_TOL, fallback=True):
        """The certificate's min-norm point on the pieces within ``eps`` of the max:
        ``(obs, grad, weights, ||m||, max error)``.

        ``cg_tol`` is the tolerance of the last solve of the large bands' NNLS
        path (:mod:`.kernels.nnls`): a step passes a looser one (``STEP_TOLS``,
        or ``CG_RETRY``); its ``||m||`` still bounds the exact one from above.  Without
        ``fallback`` a failed NNLS path returns ``||m|| = inf`` (:func:`.joint_min_norm`)
        and keeps the last weights as the next call's warm start.

        A band of more than ``band_pieces`` pieces narrows by 4x (not below
        ``cert_eps``) first: the min-norm point's cost grows faster than its
        pieces (Wolfe's corral with about their cube, the NNLS path of large
        bands with its solves' iterations too), and on large scenes the errors
        crowd at the max.
        """
        p = self.p
        f, cand = self.band(err, eps)
        while cand.size > self.band_pieces and eps > self.eps_floor:
            eps = max(self.eps_floor, eps / 4.0)
            cand = cand[err[cand] >= f * (1.0 - eps)]
        if 0 < self.max_active < cand.size:
            cand = cand[np.argsort(err[cand])[::-1][: self.max_active]]
        obs, grad, _ = active_gradients(
            p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, self.norm,
            cand.astype(np.int64), f * (1.0 - eps), self.fixed,
        )  # fmt: skip
        init = np.zeros(obs.size)
        if self.last_obs.size and obs.size:
            # warm start from the last step's weights on the same observations
            pos = np.minimum(np.searchsorted(self.last_obs, obs), self.last_obs.size - 1)
            same = self.last_obs[pos] == obs
            init[same] = self.last_weights[pos[same]]
        if self.image_group is None:  # the images near each other, once (they move little)
            self.image_group = group_images(camera_centers(p.R, t))
        weights, mnorm = joint_min_norm(
            obs, grad, p.obs_image, p.obs_point, 50 + 5 * obs.size, init, cg_tol, fallback, self.image_group
        )
        # the loose solve can have answered only on joint_min_norm's NNLS path (a
        # smaller band takes Wolfe's, which cg_tol does not change)
        self.loose = cg_tol > CG_TOL and obs.size >= joint_kernels.NNLS_MIN
        if not np.isfinite(mnorm):
            return obs, grad, weights, mnorm, f
        order = np.argsort(obs, kind="stable")
        self.last_obs = obs[order]
        self.last_weights = weights[order]
        return obs, grad, weights, mnorm, f

    def _moved(self, images, points):
        """The observations of the moved images and points (sorted where many)."""
        p = self.p
        bound = int((p.cam_ptr[images + 1] - p.cam_ptr[images]).sum()) + int(
            (p.pt_ptr[points + 1] - p.pt_ptr[points]).sum()
        )
        if bound * SCAN_SHARE >= p.n_obs:
            n_chunks = 4 * numba.get_num_threads()
            return moved_observations_scan(
                p.obs_image, p.obs_point, self.img_mark, self.pt_mark, self.tag, self.fixed, n_chunks
            )  # fmt: skip
        return moved_observations(
            p.cam_ptr, p.cam_obs, p.pt_ptr, p.pt_obs, images, points, self.stamp, self.tag
        )  # fmt: skip

    def _screened(self, t, X, err, f_old, images, points, cand, n_moved, after):
        """The step's line search over the moved observations within ``SCREEN`` of the
        max only, checked at its result against all of them.

        Where no other moved observation ends above the screened ones' max, the
        step is the exact line search's over all of them (the max over every
        observation is at least the screened max at every step length, and equals
        it here).

        Parameters
        ----------
        cand : (c,) int64, the moved observations the screened ones are taken from:
            all of them, or (drift path) all that can be near the max.
        n_moved : int, the number of moved observations.
        after : called after the step, returns the observations to evaluate there:
            those that can end near the max (``cand`` itself where it holds them
            all), or None where the drift reference cannot cover the step.

        Returns
        -------
        ``(new max over the moved observations, the observations evaluated)`` with
        the step applied and ``err`` updated there; None (nothing changed) where
        the check fails or the screened set is empty or too large to be worth it;
        False where ``after`` gave None (the step undone, ``err`` exact again).
        """
        p = self.p
        pos = screen_positions(err, cand, f_old * (1.0 - SCREEN))
        if pos.size == 0 or 2 * pos.size > n_moved:
            return None
        screened = cand[pos]
        alpha, f_screen = joint_line_search(
            p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, self.dt, self.dX, screened,
            self.norm, LS_REL_TOL, LS_MAX_ITER, numba.get_num_threads(),
        )  # fmt: skip
        if not alpha > 0.0 or not np.isfinite(f_screen):
            return None
        # apply_step clears the direction: kept with the variables, for a miss
        saved = t[images], X[points], self.dt[images], self.dX[points], self.drift[images]
        if self.ref_err is err:  # the drift path: the reference follows the images' paths
            add_drift(self.drift, self.dt, alpha, images)
        apply_step(t, X, self.dt, self.dX, alpha, images, points)
        changed = after()
        if changed is not None:
            if self.err_try.size < changed.size:
                self.err_try = np.empty(changed.size)
            new = self.err_try[: changed.size]
            reprojection_errors_of(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, self.norm, changed, new)
            f_new = float(new.max())
            f_s = self._screened_max(t, X, cand, pos, screened, changed, new)
        if changed is None or not (np.isfinite(f_new) and f_new <= f_s):
            # another observation set the max (not the exact step), or not covered: undone
            t[images], X[points], self.dt[images], self.dX[points], self.drift[images] = saved
            if changed is None:
                self.exact(t, X, err)
                return False
            self.screen_misses += 1
            return None
        scatter_values(err, changed, new)
        self.screened += 1
        return f_new, changed

    def _screened_max(self, t, X, cand, pos, screened, changed, new):
        """The max of the screened observations' errors after the step, from ``new``
        (the errors of ``changed``) where ``changed`` holds each of them once, else
        evaluated again."""
        if changed is cand:
            return float(new[pos].max())
        self.screen_tag += 1
        stamp(screened, self.screen_mark, self.screen_tag)
        f_s, found = stamped_max(changed, new, self.screen_mark, self.screen_tag)
        if found == screened.size:
            return float(f_s)
        p = self.p
        self.screen_reevaluated += 1
        new_s = np.empty(screened.size)
        reprojection_errors_of(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, self.norm, screened, new_s)
        return float(new_s.max())

    def _reference(self, t, X, err):
        """Build the drift reference at ``(t, X)``; ``err`` must be exact everywhere."""
        p = self.p
        f = float(err.max())
        self.ref_err = None
        if not np.isfinite(f) or f <= 0.0:
            return False
        self.f_ref = f
        self.theta = f * (1.0 - max(SCREEN, self.wide) - DRIFT_MARGIN)
        self.window_lo = f * (1.0 - DRIFT_WINDOW)
        self.err_ref = err.copy()
        self.c_max, self.depth_min, self.win_ptr, self.win_obs = drift_reference(
            p.R, p.focal, p.uv, p.obs_point, p.cam_ptr, p.cam_obs, t, X, err, self.window_lo
        )  # fmt: skip
        self.drift[:] = 0.0
        self.pt_dirty[:] = False
        self.n_dirty = 0
        self.ref_err = err
        self.references += 1
        return True

    def exact(self, t, X, err):
        """Evaluate every error of ``err`` again where the drift reference left some
        unevaluated (the same values elsewhere), and drop the reference."""
        if self.ref_err is err:
            p = self.p
            reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, self.norm, err)
        self.ref_err = None

    def _drift_ready(self, t, X, err, f_old):
        """Whether this step may leave errors unevaluated; builds the reference at the
        first step on a new ``err`` and again once the max has dropped below its range."""
        if not self.drift_on:
            return False
        if not np.isfinite(f_old):
            self.exact(t, X, err)
            return False
        if self.ref_err is err and f_old * (1.0 - max(SCREEN, self.wide)) >= self.theta:
            return True
        self.exact(t, X, err)
        return self._reference(t, X, err)

    def _drift_screened(self, t, X, err, f_old, images, points):
        """:meth:`_screened` over the moved observations that a bound cannot keep below
        ``self.theta``, before and after the step; returns as :meth:`_screened`.

        The step, the errors at or above the threshold and every decision are
        those of the screened step over all moved observations: the ones it
        screens are near the max, all of which this evaluates, and none it
        leaves can end above the new max.
        """
        p = self.p
        n = mark_dirty(points, self.pt_dirty, p.pt_ptr, p.pt_obs, self.dirty_obs, self.n_dirty)
        if n < 0:
            self.exact(t, X, err)
            return False
        self.n_dirty = n
        n_moved = moved_count(
            images, points, p.cam_ptr, p.pt_ptr, p.pt_obs, p.obs_image, self.img_mark, self.tag, self.fixed
        )  # fmt: skip
        if n_moved < SCREEN_MIN:
            return None
        dirty = dirty_moved(
            self.dirty_obs, self.n_dirty, p.obs_image, p.obs_point, self.img_mark, self.pt_mark, self.tag, self.fixed
        )  # fmt: skip

        def unsafe():
            win, ok = window_observations(
                self.win_ptr, self.win_obs, self.err_ref, p.obs_point, self.pt_dirty, images, self.drift,
                self.c_max, self.depth_min, self.kappa, self.f_ref, self.window_lo, self.theta,
            )  # fmt: skip
            return np.concatenate((win, dirty)) if ok else None

        cand = unsafe()
        if cand is None:
            self.exact(t, X, err)
            return False
        out = self._screened(t, X, err, f_old, images, points, cand, n_moved, unsafe)
        if out:
            self.drift_steps += 1
            self.unevaluated += n_moved - out[1].size
        return out

    def step(self, t, X, err, eps, tol):
        """One joint step in place unless certified; returns (min-norm residual, moved?).

        ``err`` is updated in place at the observations the step moves (on large
        scenes, at those that can end near the max; :meth:`exact` evaluates the rest).
        The direction comes from a step solve first, at ``STEP_TOLS[step_level]``:
        loose ones (``CG_LOOSE`` or looser) far from the optimum, where they descend,
        and one digit tighter for each retry a step whose direction did not descend
        took (two where the ``CG_RETRY`` direction did not descend either), down to
        ``CG_STEP`` (where its NNLS path fails, from the loose solve, not from
        Wolfe's algorithm).  Where that does not descend, from a tighter one
        (``CG_RETRY``; where its NNLS path fails, not from Wolfe's algorithm), and
        then from the exact one.
        """
        step_tol = STEP_TOLS[self.step_level]
        if step_tol >= CG_LOOSE:
            mnorm, moved = self._step(t, X, err, eps, tol, step_tol)
        else:
            mnorm, moved = self._step(t, X, err, eps, tol, step_tol, fallback=False)
            if not np.isfinite(mnorm) and self.loose:
                mnorm, moved = self._step(t, X, err, eps, tol, CG_LOOSE)
        for cg_tol in (CG_RETRY, CG_TOL):
            if moved or mnorm <= tol or not self.loose:
                break
            self.step_level = min(self.step_level + 1, len(STEP_TOLS) - 1)
            mnorm, moved = self._step(t, X, err, eps, tol, cg_tol, fallback=cg_tol == CG_TOL)
        return mnorm, moved

    def _step(self, t, X, err, eps, tol, cg_tol, fallback=True):
        """:meth:`step` with the given tolerance of the min-norm point's last solve."""
        p = self.p
        obs, grad, weights, mnorm, f_old = self.min_norm(t, X, err, eps, cg_tol, fallback)
        if obs.size == 0 or mnorm <= tol or not np.isfinite(mnorm):
            return mnorm, False
        dt, dX = self.dt, self.dX
        self.tag += 1
        # the gauge image does not move; only these images and points do
        images, points = joint_direction(
            obs, grad, weights / mnorm, p.obs_image, p.obs_point, self.fixed, dt, dX,
            self.img_mark, self.pt_mark, self.tag,
        )  # fmt: skip
        moved = None
        f_new = None
        lazy = self._drift_ready(t, X, err, f_old)
        if lazy:
            out = self._drift_screened(t, X, err, f_old, images, points)
            if out is False:
                lazy = False  # err is exact again
            elif out is not None:
                f_new, changed = out
        if not lazy:
            moved = self._moved(images, points)
            if moved.size >= SCREEN_MIN and np.isfinite(f_old):
                out = self._screened(t, X, err, f_old, images, points, moved, moved.size, lambda: moved)
                if out is not None:
                    f_new, changed = out
        if f_new is None:  # the line search over every moved observation
            if moved is None:
                moved = self._moved(images, points)
            alpha, f_new = joint_line_search(
                p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, dt, dX, moved, self.norm,
                LS_REL_TOL, LS_MAX_ITER, numba.get_num_threads(),
            )  # fmt: skip
            if not alpha > 0.0 or not np.isfinite(f_new):
                clear_direction(dt, dX, images, points)
                return mnorm, False
            if lazy:
                add_drift(self.drift, dt, alpha, images)
            apply_step(t, X, dt, dX, alpha, images, points)
            reprojection_errors_at(
                p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, self.norm, moved, err
            )  # fmt: skip
            changed = moved
        if err is self.pool_err:
            # stamp holds this step's tag exactly at moved observations once the pool's
            # update has marked them all (moved_observations marked those of the images,
            # moved_observations_scan and the drift path none: no other observation
            # carries the tag)
            self.pool = pool_update(self.pool, changed, err, self.pool_thresh, self.stamp, self.tag)
        return mnorm, f_new < f_old


def solve(
    problem: Problem,
    t0: np.ndarray,
    X0: np.ndarray,
    options: SolverOptions | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> SolveResult:
    """Minimise the max reprojection error over translations and points.

    Parameters
    ----------
    problem : the rotations and tracks.
    t0 : (n_images, 3), X0 : (n_points, 3): a start with positive depths.
    options : solver settings.
    progress : called as ``progress(sweep, max_error)`` after every sweep.

    Returns
    -------
    SolveResult
    """
    opts = options or SolverOptions()
    norm = NORM_CODES[opts.norm]
    # 0: all cores (also after an earlier call that asked for fewer)
    wanted = opts.threads if opts.threads > 0 else numba.config.NUMBA_NUM_THREADS
    numba.set_num_threads(min(wanted, numba.config.NUMBA_NUM_THREADS))
    p = problem
    tic = time.perf_counter()
    deadline = tic + opts.time_limit_s if opts.time_limit_s > 0 else np.inf
    t = np.ascontiguousarray(t0, dtype=np.float64).copy()
    X = np.ascontiguousarray(X0, dtype=np.float64).copy()
    _normalise_scale(p, t, X)
    t, X, n_global, start_history = lawson_steps(
        p, t, X, opts.norm, max_steps=opts.global_steps, min_gain=opts.global_gain
    )
    fixed = 0  # gauge image of the joint steps; the sweeps resect every image
    joint = _Joint(p, norm, fixed, opts)
    f_pts = np.empty(p.n_points)
    it_pts = np.empty(p.n_points, dtype=np.int64)
    f_cam = np.empty(p.n_images)
    it_cam = np.empty(p.n_images, dtype=np.int64)
    err = residuals(p, t, X, opts.norm)
    f = float(err.max())
    result = SolveResult(t=t, X=X, errors=err, history=start_history, global_steps=n_global)
    decrease = 1.0  # relative decrease of the max error in the last sweep
    all_obs = np.arange(p.n_obs, dtype=np.int64)
    all_points = np.arange(p.n_points, dtype=np.int64)
    for sweep in range(1, opts.max_sweeps + 1):
        # inexact sub-problems while the sweeps still make large progress
        eps_min = min(max(FDM_EPS_MIN, opts.inexact * decrease), FDM_EPS_START)
        fdm_args = (FDM_EPS_START, eps_min, FDM_TOL_CENTER, FDM_MAX_ITER)
        t_prev = t.copy()
        X_prev = X.copy()
        joint.exact(t, X, err)  # the errors the window is taken from
        points = _near_max(p, err, f, opts.sweep_window, True, all_points)
        intersect_points(
            p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, t, X, points, norm,
            *fdm_args, f_pts, it_pts, numba.get_num_threads(),
        )  # fmt: skip
        # each image over its observations within the window of the max (checked over all)
        err_mid = residuals(p, t, X, opts.norm)
        resect_translations(
            p.R, p.focal, p.uv, p.obs_point, p.cam_ptr, p.cam_obs, X, t, -1, norm,
            *fdm_args, err_mid, _window_floor(float(err_mid.max()), opts.sweep_window), f_cam, it_cam,
            numba.get_num_threads(),
        )  # fmt: skip
        result.fdm_steps += int(it_pts[points].sum() + it_cam.sum())
        if opts.extrapolate:
            err = _extrapolate(p, t, X, t - t_prev, X - X_prev, opts.norm, all_obs)
        else:
            err = _normalised_errors(p, t, X, opts.norm)
        f_new = float(err.max())
        stalled = not (f_new < f * (1.0 - opts.stall_rel))
        decrease = max(0.0, (f - f_new) / f) if f > 0.0 else 0.0
        f = f_new
        done = f <= opts.zero_px  # exact data: nothing left to certify
        if stalled and not done:
            # epsilon schedule: wide bands give long steps; the certificate is
            # taken only at the narrowest band, cert_eps
            eps_j = max(opts.cert_eps, opts.joint_eps)
            for _ in range(opts.joint_steps):
                mnorm, moved = joint.step(t, X, err, eps_j, opts.cert_tol)  # updates err
                result.joint_steps += 1
                f = joint.max_error(err)
                if mnorm <= opts.cert_tol or not moved:
                    if eps_j <= opts.cert_eps:
                        done = mnorm <= opts.cert_tol  # certified
                        break
                    eps_j = max(opts.cert_eps, eps_j / 4.0)
                if time.perf_counter() > deadline:
                    break
        result.sweeps = sweep
        result.history.append(f)
        if progress:
            progress(sweep, f)
        if done:
            break
        if time.perf_counter() > deadline:
            result.time_limited = True
            break
    joint.exact(t, X, err)  # the errors a joint step left unevaluated
    f = float(err.max()) if err.size else 0.0
    rest = _near_max(p, err, f, opts.sweep_window, False, all_points)
    if rest.size:
        # the points the window left: each at its own optimum for the final
        # translations, as in a full sweep; their errors stay below the window
        # (the max, the band and the certificate do not change)
        intersect_points(
            p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, t, X, rest, norm,
            FDM_EPS_START, FDM_EPS_MIN, FDM_TOL_CENTER, FDM_MAX_ITER, f_pts, it_pts,
            numba.get_num_threads(),
        )  # fmt: skip
        result.fdm_steps += int(it_pts[rest].sum())
        err = residuals(p, t, X, opts.norm)
    mnorm = joint.min_norm(t, X, err, opts.cert_eps)[3]
    result.errors = err
    result.stationarity = float(mnorm)
    result.certified = bool(mnorm <= opts.cert_tol or float(err.max()) <= opts.zero_px)
    result.t = t
    result.X = X
    result.time_s = time.perf_counter() - tic
    return result
