"""The only module that touches pycolmap: read, extract, write back.

pycolmap 4.x facts this relies on: ``Image.cam_from_world()`` is a read-only
method, poses are written through the frame with
``Frame.set_cam_from_world(camera_id, Rigid3d)``; ``get_observation_point2D_idxs``
lists only the keypoints that observe a 3D point.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from .problem import Problem, build_problem

logger = logging.getLogger(__name__)

MODEL_FILES = ("cameras", "images", "points3D")


class ModelError(ValueError):
    """The folder does not hold a usable COLMAP model (one-line message)."""


@dataclass
class Extracted:
    """A problem with what the input model itself said about it.

    Attributes
    ----------
    problem : the rotations and tracks.
    t_model : (n_images, 3) the input's translations.
    X_model : (n_points, 3) the input's points.
    n_points_dropped : points with fewer than 2 observations in registered images.
    n_images_unused : registered images without any observation of a kept point.
    """

    problem: Problem
    t_model: np.ndarray
    X_model: np.ndarray
    n_points_dropped: int
    n_images_unused: int


def _model_format(path: Path) -> str:
    for ext in (".bin", ".txt"):
        if all((path / f"{name}{ext}").is_file() for name in MODEL_FILES):
            return ext
    present = sorted(p.name for p in path.iterdir()) if path.is_dir() else []
    if not present:
        raise ModelError(f"{path}: empty folder, expected cameras/images/points3D .bin or .txt")
    missing = [
        f"{n}.bin|.txt"
        for n in MODEL_FILES
        if not ((path / f"{n}.bin").is_file() or (path / f"{n}.txt").is_file())
    ]
    if missing:
        raise ModelError(f"{path}: not a COLMAP model, missing {', '.join(missing)}")
    raise ModelError(f"{path}: mixed .bin and .txt files, expected one complete set")


def read_model(path: str | Path) -> pycolmap.Reconstruction:
    """Read a COLMAP sparse model (binary or text), with a clear error."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"{path}: no such folder")
    if not path.is_dir():
        raise ModelError(f"{path}: not a folder")
    _model_format(path)
    try:
        rec = pycolmap.Reconstruction(str(path))
    except BaseException as exc:  # pycolmap raises ValueError, IndexError, MemoryError
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            raise
        msg = str(exc).strip().splitlines()
        detail = msg[-1] if msg else type(exc).__name__
        raise ModelError(f"{path}: cannot read the model ({type(exc).__name__}: {detail})") from None
    return rec


def check_rigs(rec: pycolmap.Reconstruction) -> None:
    """Refuse rigs with more than one sensor (not supported yet)."""
    for rig_id, rig in rec.rigs.items():
        if rig.num_sensors() > 1:
            raise ModelError(
                f"rig {rig_id} has {rig.num_sensors()} sensors: multi-camera rigs are not "
                "supported yet (each image must be its own frame)"
            )


def _focal(camera: pycolmap.Camera) -> tuple[float, float]:
    return float(camera.focal_length_x), float(camera.focal_length_y)


def extract(rec: pycolmap.Reconstruction) -> Extracted:
    """Rotations, normalised observations and tracks of the registered images.

    Raises
    ------
    ModelError, ProblemError
        When the model cannot form a problem (see :func:`build_problem`).
    """
    check_rigs(rec)
    image_ids = sorted(int(i) for i in rec.reg_image_ids())
    if not image_ids:
        raise ModelError("the model has no registered images")
    obs_img_l, obs_pid_l, uv_l = [], [], []
    R_all, t_all, focal_all = [], [], []
    for j, image_id in enumerate(image_ids):
        image = rec.images[image_id]
        pose = image.cam_from_world()
        R_all.append(pose.rotation.matrix())
        t_all.append(np.asarray(pose.translation, dtype=np.float64))
        camera = rec.cameras[image.camera_id]
        focal_all.append(_focal(camera))
        points2D = image.get_observation_points2D()
        if not points2D:
            continue
        xy = np.array([p.xy for p in points2D], dtype=np.float64).reshape(-1, 2)
        pids = np.array([p.point3D_id for p in points2D], dtype=np.int64)
        if not np.all(np.isfinite(xy)):
            raise ModelError(f"image {image_id} ({image.name}) has a NaN or inf keypoint")
        uv = np.asarray(camera.cam_from_img(xy), dtype=np.float64).reshape(-1, 2)
        obs_img_l.append(np.full(pids.size, j, dtype=np.int64))
        obs_pid_l.append(pids)
        uv_l.append(uv)
    if not obs_pid_l:
        raise ModelError("no registered image observes a 3D point")
    obs_image = np.concatenate(obs_img_l)
    obs_pid = np.concatenate(obs_pid_l)
    uv = np.concatenate(uv_l)
    uniq, inverse, counts = np.unique(obs_pid, return_inverse=True, return_counts=True)
    keep_pt = counts >= 2
    n_dropped_obs_pts = int((~keep_pt).sum())
    all_pids = {int(p) for p in rec.point3D_ids()}
    n_points_dropped = n_dropped_obs_pts + len(all_pids - {int(p) for p in uniq})
    keep_obs = keep_pt[inverse]
    point3D_ids = uniq[keep_pt]
    remap = np.cumsum(keep_pt) - 1
    obs_point = remap[inverse[keep_obs]].astype(np.int64)
    obs_image = obs_image[keep_obs]
    uv = uv[keep_obs]
    used = np.zeros(len(image_ids), dtype=bool)
    used[obs_image] = True
    n_unused = int((~used).sum())
    if n_unused:
        # images without kept observations have no translation to solve: leave them out
        new_index = np.cumsum(used) - 1
        obs_image = new_index[obs_image]
    sel = np.flatnonzero(used)
    R = np.asarray(R_all)[sel]
    t_model = np.asarray(t_all)[sel]
    focal = np.asarray(focal_all)[sel]
    X_model = np.array([rec.points3D[int(p)].xyz for p in point3D_ids], dtype=np.float64)
    problem = build_problem(
        R, focal, uv, obs_image, obs_point, np.asarray(image_ids, dtype=np.int64)[sel], point3D_ids
    )
    return Extracted(problem, t_model, X_model.reshape(-1, 3), n_points_dropped, n_unused)


def apply_solution(
    rec: pycolmap.Reconstruction, problem: Problem, t: np.ndarray, X: np.ndarray
) -> pycolmap.Reconstruction:
    """A copy of ``rec`` with the solved translations and points.

    Rotations, cameras, image names and ids, point ids, tracks and colours are
    kept.  Points that were not solved are deleted from the copy.
    """
    out = pycolmap.Reconstruction(rec)
    for j, image_id in enumerate(problem.image_ids.tolist()):
        image = out.images[image_id]
        pose = rec.images[image_id].cam_from_world()
        new_pose = pycolmap.Rigid3d(pose.rotation, np.asarray(t[j], dtype=np.float64))
        out.frames[image.frame_id].set_cam_from_world(image.camera_id, new_pose)
    solved = set(problem.point3D_ids.tolist())
    for point3D_id in [int(p) for p in out.point3D_ids()]:
        if point3D_id not in solved:
            out.delete_point3D(point3D_id)
    for k, point3D_id in enumerate(problem.point3D_ids.tolist()):
        out.points3D[point3D_id].xyz = np.asarray(X[k], dtype=np.float64)
    out.update_point_3d_errors()
    return out


def write_model(rec: pycolmap.Reconstruction, folder: Path, text: bool = False) -> None:
    """Write ``rec`` into an existing empty ``folder``."""
    if text:
        rec.write_text(str(folder))
    else:
        rec.write_binary(str(folder))


def finite_model(t: np.ndarray, X: np.ndarray) -> bool:
    """True when every coordinate is finite (nothing NaN goes to disk)."""
    return bool(np.all(np.isfinite(t)) and np.all(np.isfinite(X))) and not math.isnan(
        float(np.sum(t))
    )
