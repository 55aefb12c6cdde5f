"""The known-rotation problem as flat arrays, in COLMAP's vocabulary.

A :class:`Problem` holds what the solver may see: the rotations of
``cam_from_world``, the focal lengths, the normalised observations and which
image and point each belongs to.  Translations and points are not part of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class ProblemError(ValueError):
    """The input cannot form a known-rotation problem (one-line message)."""


@dataclass(frozen=True)
class Problem:
    """Arrays of one known-rotation problem.

    Attributes
    ----------
    R : (n_images, 3, 3) float64 rotations of ``cam_from_world``.
    focal : (n_images, 2) float64 ``(fx, fy)`` in pixels.
    uv : (n_obs, 2) float64 normalised observations ``camera.cam_from_img(xy)``.
    obs_image : (n_obs,) int64 image index of each observation.
    obs_point : (n_obs,) int64 point index of each observation.
    image_ids : (n_images,) int64 COLMAP ``image_id`` of each image index.
    point3D_ids : (n_points,) int64 COLMAP ``point3D_id`` of each point index.
    pt_ptr, pt_obs : CSR of observations by point.
    cam_ptr, cam_obs : CSR of observations by image.
    """

    R: np.ndarray
    focal: np.ndarray
    uv: np.ndarray
    obs_image: np.ndarray
    obs_point: np.ndarray
    image_ids: np.ndarray
    point3D_ids: np.ndarray
    pt_ptr: np.ndarray
    pt_obs: np.ndarray
    cam_ptr: np.ndarray
    cam_obs: np.ndarray

    @property
    def n_images(self) -> int:
        return int(self.R.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.point3D_ids.shape[0])

    @property
    def n_obs(self) -> int:
        return int(self.uv.shape[0])


def _csr(index: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(index, kind="stable").astype(np.int64)
    counts = np.bincount(index, minlength=n)
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr, order


def build_problem(
    R: np.ndarray,
    focal: np.ndarray,
    uv: np.ndarray,
    obs_image: np.ndarray,
    obs_point: np.ndarray,
    image_ids: np.ndarray,
    point3D_ids: np.ndarray,
) -> Problem:
    """Validate the arrays and index them by point and by image.

    Raises
    ------
    ProblemError
        On non-finite values, non-orthonormal rotations, bad indices, or
        fewer than two images or one point.
    """
    R = np.ascontiguousarray(R, dtype=np.float64)
    focal = np.ascontiguousarray(focal, dtype=np.float64)
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    obs_image = np.ascontiguousarray(obs_image, dtype=np.int64)
    obs_point = np.ascontiguousarray(obs_point, dtype=np.int64)
    image_ids = np.ascontiguousarray(image_ids, dtype=np.int64)
    point3D_ids = np.ascontiguousarray(point3D_ids, dtype=np.int64)
    n_images = R.shape[0]
    n_points = point3D_ids.shape[0]
    if n_images < 2:
        raise ProblemError(f"need at least 2 registered images with points, got {n_images}")
    if n_points < 1 or uv.shape[0] == 0:
        raise ProblemError("no 3D point is observed in 2 or more registered images")
    if not np.all(np.isfinite(R)):
        raise ProblemError("a rotation contains NaN or inf")
    err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((err > 1e-6) | (np.linalg.det(R) < 0))
    if bad.size:
        raise ProblemError(f"image {int(image_ids[bad[0]])} has a rotation that is not orthonormal")
    if not np.all(np.isfinite(focal)) or np.any(focal <= 0):
        raise ProblemError("a camera has a non-positive or non-finite focal length")
    if not np.all(np.isfinite(uv)):
        bad_obs = int(np.flatnonzero(~np.all(np.isfinite(uv), axis=1))[0])
        raise ProblemError(
            f"image {int(image_ids[obs_image[bad_obs]])} has a keypoint that is NaN/inf "
            "or cannot be undistorted"
        )
    if obs_image.min() < 0 or obs_image.max() >= n_images:
        raise ProblemError("observation image index out of range")
    if obs_point.min() < 0 or obs_point.max() >= n_points:
        raise ProblemError("observation point index out of range")
    pt_ptr, pt_obs = _csr(obs_point, n_points)
    cam_ptr, cam_obs = _csr(obs_image, n_images)
    return Problem(
        R=R,
        focal=focal,
        uv=uv,
        obs_image=obs_image,
        obs_point=obs_point,
        image_ids=image_ids,
        point3D_ids=point3D_ids,
        pt_ptr=pt_ptr,
        pt_obs=pt_obs,
        cam_ptr=cam_ptr,
        cam_obs=cam_obs,
    )


def subproblem(problem: Problem, keep_image: np.ndarray, keep_point: np.ndarray) -> Problem:
    """The problem restricted to some images and points, re-indexed.

    Parameters
    ----------
    keep_image : (n_images,) bool.  keep_point : (n_points,) bool.
        Observations are kept where both their image and point are kept.

    Raises
    ------
    ProblemError
        When fewer than two images or no point are left.
    """
    p = problem
    keep_image = np.asarray(keep_image, dtype=bool)
    keep_point = np.asarray(keep_point, dtype=bool)
    obs = keep_image[p.obs_image] & keep_point[p.obs_point]
    img_index = np.cumsum(keep_image) - 1
    pt_index = np.cumsum(keep_point) - 1
    return build_problem(
        p.R[keep_image], p.focal[keep_image], p.uv[obs], img_index[p.obs_image[obs]],
        pt_index[p.obs_point[obs]], p.image_ids[keep_image], p.point3D_ids[keep_point],
    )  # fmt: skip
