"""Synthetic known-rotation problems for the benchmark, built directly in numpy.

Cameras sit on a horizontal arc (3 degrees apart, a full circle once there are
120 or more) of radius 4 around a unit cube of points and look at its centre;
every point is seen by ``L`` distinct cameras drawn from those within
``+-30`` degrees of a random "home" camera, ``L = 2 + Poisson(mean_track - 2)``
clipped to the cameras available.  Observations get Gaussian pixel noise.  No
COLMAP files are written (see FIELD-NOTES: a synthesize_dataset scene of this
size holds 125 M keypoints).
"""

from __future__ import annotations

import numpy as np

from krot_colmap.problem import Problem, build_problem

# (name, images, points, mean track): the shapes of the seed paper's Table 2
# from House (12 k observations) to Lund (L) (1,208 images, 103,940 points,
# 2,002,637 observations, mean track 19.27), with Tower's shape in between.
SCALING_SHAPES = (
    ("house-12k", 10, 1_500, 8.0),
    ("50k", 40, 5_000, 10.0),
    ("tower-170k", 172, 14_828, 11.44),
    ("500k", 500, 33_000, 15.2),
    ("lund-L-2.0M", 1_208, 103_940, 19.27),
)
QUICK_SHAPES = (
    ("tiny-2k", 8, 400, 5.0),
    ("tiny-6k", 16, 800, 7.5),
)


def _look_at(center: np.ndarray) -> np.ndarray:
    """cam_from_world rotation of a camera at ``center`` looking at the origin."""
    z = -center / np.linalg.norm(center)
    up = np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def synthetic_problem(
    n_images: int,
    n_points: int,
    mean_track: float,
    noise_px: float = 0.5,
    focal: float = 1000.0,
    seed: int = 0,
) -> tuple[Problem, np.ndarray, np.ndarray]:
    """A synthetic problem and its ground truth ``(problem, t_true, X_true)``."""
    rng = np.random.default_rng(seed)
    spacing = np.deg2rad(3.0)
    full = n_images * spacing >= 2 * np.pi
    if full:
        angles = np.linspace(0.0, 2 * np.pi, n_images, endpoint=False)
        spacing = 2 * np.pi / n_images
    else:
        angles = (np.arange(n_images) - (n_images - 1) / 2) * spacing
    radius = 4.0
    centers = np.stack(
        [radius * np.sin(angles), rng.uniform(-0.3, 0.3, n_images), -radius * np.cos(angles)], axis=1
    )
    R = np.stack([_look_at(c) for c in centers])
    t = -np.einsum("nij,nj->ni", R, centers)
    X = rng.uniform(-1.0, 1.0, (n_points, 3))

    half = max(1, int(round(np.deg2rad(30.0) / spacing)))
    lengths = 2 + rng.poisson(max(mean_track - 2.0, 0.0), n_points)
    home = rng.integers(0, n_images, n_points)
    obs_image_parts = []
    for k in range(n_points):
        if full:
            cand = (home[k] + np.arange(-half, half + 1)) % n_images
        else:
            cand = np.arange(max(0, home[k] - half), min(n_images, home[k] + half + 1))
        cand = np.unique(cand)
        L = int(min(lengths[k], cand.size))
        obs_image_parts.append(np.sort(rng.choice(cand, L, replace=False)))
    counts = np.array([a.size for a in obs_image_parts])
    obs_image = np.concatenate(obs_image_parts).astype(np.int64)
    obs_point = np.repeat(np.arange(n_points, dtype=np.int64), counts)
    a = np.einsum("nij,nj->ni", R[obs_image], X[obs_point]) + t[obs_image]
    keep = a[:, 2] > 1e-6
    uv = a[keep, :2] / a[keep, 2:3] + rng.normal(0.0, noise_px / focal, (int(keep.sum()), 2))
    problem = build_problem(
        R,
        np.full((n_images, 2), focal),
        uv,
        obs_image[keep],
        obs_point[keep],
        np.arange(1, n_images + 1, dtype=np.int64),
        np.arange(1, n_points + 1, dtype=np.int64),
    )
    return problem, t, X
