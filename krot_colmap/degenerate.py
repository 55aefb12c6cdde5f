"""Weakly determined images and points, found before solving.

- A point whose rays (``R_j^T [u, v, 1]`` over its observations) are all
  within ``min_parallax_px`` pixels of their mean direction can lie anywhere
  far along them: its minimax position runs off towards infinity, and it says
  nothing about the translations.
- An image that observes fewer than 2 determined points has a translation
  that the data do not fix (one point leaves it free along a ray).

Removing one can make the other appear, so both are removed until none is left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import unique_sorted
from .problem import Problem

# Parallax below which a point counts as at infinity (pixels).  Real COLMAP
# models filter points by triangulation angle: the sample and shared models
# have at least 11 px.
MIN_PARALLAX_PX = 1.0


@dataclass(frozen=True)
class Degenerate:
    """What to leave out of the solve.

    Attributes
    ----------
    keep_image : (n_images,) bool.  keep_point : (n_points,) bool.
    parallax_px : (n_points,) float64, largest pixel angle between a ray of
        the point and the mean ray.
    n_parallel_points : points left out for (nearly) parallel rays.
    n_unsupported_points : points left out because fewer than 2 kept images see them.
    n_weak_images : images left out for seeing fewer than 2 kept points.
    """

    keep_image: np.ndarray
    keep_point: np.ndarray
    parallax_px: np.ndarray
    n_parallel_points: int
    n_unsupported_points: int
    n_weak_images: int

    @property
    def any(self) -> bool:
        return not (self.keep_image.all() and self.keep_point.all())


def point_parallax_px(problem: Problem) -> np.ndarray:
    """(n_points,) largest ``focal * angle(ray, mean ray)`` over each point's rays."""
    p = problem
    x = np.hstack([p.uv, np.ones((p.n_obs, 1))])
    x /= np.linalg.norm(x, axis=1)[:, None]
    d = np.einsum("nji,nj->ni", p.R[p.obs_image], x)  # world-frame ray directions
    mean = np.zeros((p.n_points, 3))
    np.add.at(mean, p.obs_point, d)
    norm = np.linalg.norm(mean, axis=1)
    mean /= np.where(norm > 0, norm, 1.0)[:, None]
    cos = np.clip(np.einsum("ni,ni->n", d, mean[p.obs_point]), -1.0, 1.0)
    px = np.arccos(cos) * p.focal[p.obs_image].max(axis=1)
    out = np.zeros(p.n_points)
    np.maximum.at(out, p.obs_point, px)
    return out


def find_degenerate(problem: Problem, min_parallax_px: float = MIN_PARALLAX_PX) -> Degenerate:
    """Images and points that the data do not determine (see the module docstring)."""
    p = problem
    parallax = point_parallax_px(p)
    parallel = parallax < min_parallax_px
    keep_point = ~parallel
    keep_image = np.ones(p.n_images, dtype=bool)
    while True:
        live = keep_point[p.obs_point] & keep_image[p.obs_image]
        pairs = unique_sorted(p.obs_point[live] * p.n_images + p.obs_image[live])
        imgs_per_pt = np.bincount(pairs // p.n_images, minlength=p.n_points)
        pts_per_img = np.bincount(pairs % p.n_images, minlength=p.n_images)
        new_point = keep_point & (imgs_per_pt >= 2)
        new_image = keep_image & (pts_per_img >= 2)
        if np.array_equal(new_point, keep_point) and np.array_equal(new_image, keep_image):
            break
        keep_point, keep_image = new_point, new_image
    return Degenerate(
        keep_image=keep_image,
        keep_point=keep_point,
        parallax_px=parallax,
        n_parallel_points=int(parallel.sum()),
        n_unsupported_points=int((~keep_point & ~parallel).sum()),
        n_weak_images=int((~keep_image).sum()),
    )
