"""Reprojection residuals of the known-rotation problem.

For observation ``i`` of point ``k`` in image ``j`` with ``a = R_j X_k + t_j``,
the error in pixels is ``|| F_j (x_n a[2] - a[:2]) ||_p / a[2]`` with
``F_j = diag(fx_j, fy_j)`` and ``x_n`` the normalised image coordinates.

Each residual is the maximum of one or more smooth *pieces*: for ``p = 2`` the
residual itself; for ``p = 1`` and ``p = inf`` four linear-fractional pieces
``(s1 u1 + s2 u2) / a[2]`` over sign patterns ``(s1, s2)``.  Working with
pieces keeps every gradient well defined, so the minimum-enclosing-ball
direction applies unchanged to all three norms.

Norm codes: ``2`` (Euclidean), ``1`` (Manhattan), ``0`` (maximum norm).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import jit, pjit

NORM_CODES = {"2": 2, "1": 1, "inf": 0}

# the factor that makes a screen's comparison stricter than the exact one (a
# residual, or its square, against ``SURELY_BELOW`` times the bound): one that
# passes is below the bound even after the rounding of the exact evaluation, so
# the kernels that skip it (line_search, kkt, fdm) return what they would without
SURELY_BELOW = 1.0 - 1e-12


@jit
def num_pieces(norm):
    """Number of smooth pieces of one residual under ``norm`` (1 or 4)."""
    return 1 if norm == 2 else 4


@jit
def piece_signs(norm, q):
    """Sign pattern ``(s1, s2)`` of piece ``q`` (0..3) for ``norm`` 1 or 0."""
    if norm == 1:
        s1 = 1.0 if (q & 1) == 0 else -1.0
        s2 = 1.0 if (q & 2) == 0 else -1.0
        return s1, s2
    if q == 0:
        return 1.0, 0.0
    if q == 1:
        return -1.0, 0.0
    if q == 2:
        return 0.0, 1.0
    return 0.0, -1.0


@jit
def norm_value(u1, u2, norm):
    """``||(u1, u2)||_p`` for the norm code."""
    if norm == 2:
        return math.sqrt(u1 * u1 + u2 * u2)
    if norm == 1:
        return abs(u1) + abs(u2)
    return max(abs(u1), abs(u2))


@jit
def project_numerator(R, focal, uv, X, t):
    """Scaled numerator ``u = F (x_n a3 - a12)`` and depth ``a3``.

    Parameters
    ----------
    R : (3, 3) float64 rotation of the image.
    focal : (2,) float64 ``(fx, fy)``.
    uv : (2,) float64 normalised observation.
    X : (3,) float64 point.  t : (3,) float64 translation.

    Returns
    -------
    u1, u2, a3 : float
    """
    a0 = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    a1 = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    a2 = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    u1 = focal[0] * (uv[0] * a2 - a0)
    u2 = focal[1] * (uv[1] * a2 - a1)
    return u1, u2, a2


@jit
def _error(R, focal, uv, obs_image, obs_point, t, X, norm, i):
    """Error of observation ``i`` in pixels, ``inf`` where its depth is not positive."""
    j = obs_image[i]
    u1, u2, a3 = project_numerator(R[j], focal[j], uv[i], X[obs_point[i]], t[j])
    if a3 > 0.0:
        return norm_value(u1, u2, norm) / a3
    return np.inf


@pjit
def reprojection_errors_at(R, focal, uv, obs_image, obs_point, t, X, norm, idx, out):
    """Update ``out[idx]`` with the errors of observations ``idx`` (others untouched).

    Parameters
    ----------
    R, focal, uv, obs_image, obs_point, t, X, norm : as in :func:`reprojection_errors`.
    idx : (m,) int64 distinct observation indices.
    out : (n_obs,) float64, written at ``idx``.
    """
    for r in prange(idx.shape[0]):  # idx holds no repeats: one writer per entry
        out[idx[r]] = _error(R, focal, uv, obs_image, obs_point, t, X, norm, idx[r])


@pjit
def reprojection_errors_of(R, focal, uv, obs_image, obs_point, t, X, norm, idx, out):
    """The errors of observations ``idx`` into ``out[:m]``, in ``idx``'s order.

    Parameters
    ----------
    R, focal, uv, obs_image, obs_point, t, X, norm : as in :func:`reprojection_errors`.
    idx : (m,) int64 observation indices.
    out : (>= m,) float64, written at ``[:m]``.
    """
    for r in prange(idx.shape[0]):
        out[r] = _error(R, focal, uv, obs_image, obs_point, t, X, norm, idx[r])


@pjit
def scatter_values(out, idx, values):
    """``out[idx[r]] = values[r]`` for distinct ``idx``, on all threads."""
    for r in prange(idx.shape[0]):
        out[idx[r]] = values[r]


@pjit
def reprojection_errors(R, focal, uv, obs_image, obs_point, t, X, norm, out):
    """Per-observation error in pixels; ``inf`` where the depth is not positive.

    Parameters
    ----------
    R : (n_images, 3, 3) float64.  focal : (n_images, 2) float64.
    uv : (n_obs, 2) float64 normalised observations.
    obs_image, obs_point : (n_obs,) int64 indices.
    t : (n_images, 3) float64.  X : (n_points, 3) float64.
    norm : int norm code.
    out : (n_obs,) float64, written.
    """
    for i in prange(uv.shape[0]):
        out[i] = _error(R, focal, uv, obs_image, obs_point, t, X, norm, i)


@pjit
def depths(R, obs_image, obs_point, t, X, out):
    """Depth ``a[2]`` of every observation.

    Parameters
    ----------
    R : (n_images, 3, 3).  obs_image, obs_point : (n_obs,) int64.
    t : (n_images, 3).  X : (n_points, 3).  out : (n_obs,) float64, written.
    """
    for i in prange(obs_image.shape[0]):
        j = obs_image[i]
        k = obs_point[i]
        out[i] = R[j, 2, 0] * X[k, 0] + R[j, 2, 1] * X[k, 1] + R[j, 2, 2] * X[k, 2] + t[j, 2]
