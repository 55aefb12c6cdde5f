"""The 4-DoF (scale and translation) gauge alignment to the input's cameras."""

from __future__ import annotations

import numpy as np


def camera_centers(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n_images, 3) centres ``C = -R^T t`` of ``cam_from_world`` poses."""
    return -np.einsum("nji,nj->ni", R, t)


def fit_scale_translation(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares ``s > 0, d`` with ``s * src + d ~ dst`` (no rotation).

    Parameters
    ----------
    src, dst : (n, 3) float64 corresponding points.

    Returns
    -------
    (s, d) : the scale (1 when undetermined) and the (3,) offset.
    """
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    a = src - mu_s
    b = dst - mu_d
    den = float(np.sum(a * a))
    s = float(np.sum(a * b)) / den if den > 0 else 1.0
    if not np.isfinite(s) or s <= 0:
        s = 1.0
    return s, mu_d - s * mu_s


def apply_scale_translation(
    R: np.ndarray, t: np.ndarray, X: np.ndarray, s: float, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Map a solution by ``X' = s X + d``; every reprojection is unchanged.

    With ``t' = s t - R d``: ``R X' + t' = s (R X + t)``.
    """
    return s * t - np.einsum("nij,j->ni", R, d), s * X + d
