"""The only module that touches pycolmap: read, extract, write back.

pycolmap 4.x facts this relies on: ``Image.cam_from_world()`` is a read-only
method, poses are written through the frame with
``Frame.set_cam_from_world(camera_id, Rigid3d)``; ``get_observation_point2D_idxs``
lists only the keypoints that observe a 3D point.
"""

from __future__ import annotations

import errno
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from .arrays import unique_sorted
from .binary_check import BinaryModelError, check_binary_model, image_points2D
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
    n_duplicate_observations : observations of a point by an image that already
        observes it (legal in COLMAP; kept, each is one more residual).
    """

    problem: Problem
    t_model: np.ndarray
    X_model: np.ndarray
    n_points_dropped: int
    n_images_unused: int
    n_duplicate_observations: int = 0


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


def camera_model_num_params() -> dict[int, int]:
    """Number of parameters of every camera ``model_id`` that pycolmap knows."""
    table = {}
    for name, model in pycolmap.CameraModelId.__members__.items():
        if name != "INVALID":
            camera = pycolmap.Camera.create_from_model_id(1, model, 1.0, 1, 1)
            table[int(model)] = len(camera.params)
    return table


def read_model(path: str | Path) -> pycolmap.Reconstruction:
    """Read a COLMAP sparse model (binary or text), with a clear error."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"{path}: no such folder")
    if not path.is_dir():
        raise ModelError(f"{path}: not a folder")
    ext = _model_format(path)
    rigs, frames = (path / f"rigs{ext}").is_file(), (path / f"frames{ext}").is_file()
    if rigs != frames:
        have, lack = ("rigs", "frames") if rigs else ("frames", "rigs")
        raise ModelError(f"{path}: incomplete model, {have}{ext} without {lack}{ext} (COLMAP 3.12+ writes both)")
    if ext == ".bin":
        try:
            check_binary_model(path, camera_model_num_params())
        except BinaryModelError as exc:
            raise ModelError(f"{path}: not a readable COLMAP model: {exc}") from None
        except OSError as exc:
            raise ModelError(f"{path}: cannot read the model ({exc.strerror or exc})") from None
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


# Camera models with a focal length and ``cam_from_img`` onto the z = 1 plane.
# Others (EQUIRECTANGULAR: ``focal_length_x`` crashes pycolmap 4.2 with a
# segmentation fault) are refused before pycolmap is asked about them.
SUPPORTED_CAMERA_MODELS = frozenset(
    {
        "SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "OPENCV_FISHEYE",
        "FULL_OPENCV", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE",
        "RAD_TAN_THIN_PRISM_FISHEYE", "SIMPLE_DIVISION", "DIVISION", "SIMPLE_FISHEYE", "FISHEYE",
    }
)  # fmt: skip

# Largest pixel distance between a keypoint and the re-projection of its
# undistorted ray (``img_from_cam(cam_from_img(xy))``) that counts as a
# working undistortion.
UNDISTORT_TOL_PX = 0.01

# Largest normalised coordinate of an undistorted keypoint (a ray 89.99994
# degrees off the optical axis): beyond, the problem's arithmetic overflows.
MAX_NORMALISED = 1e6

# Largest deviation of a quaternion's norm from 1.
QUAT_NORM_TOL = 1e-6


def _focal(camera: pycolmap.Camera) -> tuple[float, float]:
    return float(camera.focal_length_x), float(camera.focal_length_y)


def _check_camera(camera: pycolmap.Camera) -> None:
    name = camera.model.name
    if name not in SUPPORTED_CAMERA_MODELS:
        raise ModelError(
            f"camera {camera.camera_id} has the {name} model, which has no focal length "
            "(supported: perspective and fisheye models)"
        )
    if not np.all(np.isfinite(np.asarray(camera.params, dtype=np.float64))):
        raise ModelError(f"camera {camera.camera_id} has a NaN or inf parameter")


def _undistort(camera: pycolmap.Camera, xy: np.ndarray, image_id: int) -> np.ndarray:
    """(n, 2) ``cam_from_img(xy)``, checked by re-projection."""
    uv = np.asarray(camera.cam_from_img(xy), dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(uv)):
        raise ModelError(
            f"image {image_id}: camera {camera.camera_id} ({camera.model.name}) cannot "
            "undistort its keypoints (NaN or inf)"
        )
    if uv.size and float(np.abs(uv).max()) > MAX_NORMALISED:
        raise ModelError(
            f"image {image_id}: camera {camera.camera_id} ({camera.model.name}) cannot "
            "undistort its keypoints (rays at 90 degrees to the optical axis; bad focal length?)"
        )
    ray = np.hstack([uv, np.ones((uv.shape[0], 1))])
    back = np.asarray(camera.img_from_cam(ray, False), dtype=np.float64).reshape(-1, 2)
    gap = np.abs(back - xy).max(axis=1) if xy.size else np.zeros(0)
    if not np.all(gap <= UNDISTORT_TOL_PX):
        worst = float(np.nanmax(np.where(np.isfinite(gap), gap, np.inf)))
        raise ModelError(
            f"image {image_id}: camera {camera.camera_id} ({camera.model.name}) cannot "
            f"undistort its keypoints (re-projection off by {worst:.3g} px; bad parameters?)"
        )
    return uv


_OBSERVATION = np.dtype([("x", np.float64), ("y", np.float64), ("point3D_id", np.int64)])


def _observations(points2D) -> tuple[np.ndarray, np.ndarray]:
    """``(xy (n, 2) float64, point3D_id (n,) int64)`` of an image's observations.

    One pass over the list in a structured array, with the coordinates as floats
    (``Point2D.x()``, ``.y()``): each ``.xy`` would allocate a numpy array, and a
    second pass would wrap every element again (Tower, 169,618 observations:
    0.21 s against 0.34-0.51 s for the two comprehensions over ``.xy`` and
    ``.point3D_id``; the arrays are the same).
    """
    rows = np.array([(p.x(), p.y(), p.point3D_id) for p in points2D], dtype=_OBSERVATION)
    return np.stack([rows["x"], rows["y"]], axis=1), rows["point3D_id"].copy()


_NO_POINT3D = np.uint64(2**64 - 1)  # COLMAP's kInvalidPoint3DId


def read_points2D(path: str | Path) -> dict[int, np.ndarray] | None:
    """Every image's points2D of the binary model at ``path``, for :func:`extract`.

    ``images.bin`` read straight into arrays (:func:`.binary_check.image_points2D`);
    None for a text model or a file that cannot be walked (then :func:`extract`
    reads pycolmap's objects, and :func:`read_model` reports the error).
    """
    path = Path(path)
    try:
        if _model_format(path) != ".bin":
            return None
        return image_points2D(path / "images.bin")
    except (ModelError, BinaryModelError, OSError):
        return None


def _file_observations(rows: np.ndarray | None, image) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`_observations` of ``image`` from its ``images.bin`` rows; None where they
    do not match the image that pycolmap read (its number of observations) or hold a
    point3D_id beyond int64."""
    if rows is None:
        return None
    has = rows["point3D_id"] != _NO_POINT3D
    ids = rows["point3D_id"][has]
    if ids.size != image.num_points3D or (ids.size and ids.max() > np.iinfo(np.int64).max):
        return None
    return np.stack([rows["x"][has], rows["y"][has]], axis=1), ids.astype(np.int64)


def extract(rec: pycolmap.Reconstruction, points2D: dict[int, np.ndarray] | None = None) -> Extracted:
    """Rotations, normalised observations and tracks of the registered images.

    Parameters
    ----------
    rec : the model, as :func:`read_model` read it.
    points2D : :func:`read_points2D` of the folder ``rec`` was read from, if it has
        not been modified since: each image's observations are taken from these
        arrays (where they match pycolmap's count) instead of pycolmap's objects
        one by one.  The result is the same (Tower: 0.33 s to 0.11 s).

    Raises
    ------
    ModelError, ProblemError
        When the model cannot form a problem (see :func:`build_problem`).
    """
    check_rigs(rec)
    image_ids = sorted(int(i) for i in rec.reg_image_ids())
    if not image_ids:
        raise ModelError("the model has no registered images")
    if len(image_ids) == 1:
        raise ModelError(f"the model has only 1 registered image (image {image_ids[0]}); need 2 or more")
    obs_img_l, obs_pid_l, uv_l = [], [], []
    R_all, t_all, focal_all = [], [], []
    checked: set[int] = set()
    for j, image_id in enumerate(image_ids):
        image = rec.images[image_id]
        if image.camera_id not in rec.cameras:
            raise ModelError(f"image {image_id} ({image.name}) uses camera {image.camera_id}, which is not in the model")
        camera = rec.cameras[image.camera_id]
        if image.camera_id not in checked:
            _check_camera(camera)
            checked.add(image.camera_id)
        pose = image.cam_from_world()
        quat = np.asarray(pose.rotation.quat, dtype=np.float64)
        if not np.all(np.isfinite(quat)):
            raise ModelError(f"image {image_id} ({image.name}) has a rotation that contains NaN or inf")
        with np.errstate(over="ignore"):  # a huge corrupt quaternion: norm inf, refused below
            qnorm = float(np.linalg.norm(quat))
        if not abs(qnorm - 1.0) <= QUAT_NORM_TOL:
            raise ModelError(
                f"image {image_id} ({image.name}) has a rotation that is not orthonormal "
                f"(quaternion of norm {qnorm:.6g})"
            )
        R_all.append(pose.rotation.matrix())
        t_all.append(np.asarray(pose.translation, dtype=np.float64))
        focal_all.append(_focal(camera))
        found = _file_observations(points2D.get(image_id), image) if points2D is not None else None
        if found is None:
            found = _observations(image.get_observation_points2D())
        xy, pids = found
        if not pids.size:
            continue
        if not np.all(np.isfinite(xy)):
            raise ModelError(f"image {image_id} ({image.name}) has a NaN or inf keypoint")
        uv = _undistort(camera, xy, image_id)
        obs_img_l.append(np.full(pids.size, j, dtype=np.int64))
        obs_pid_l.append(pids)
        uv_l.append(uv)
    if not obs_pid_l:
        raise ModelError("no registered image observes a 3D point")
    obs_image = np.concatenate(obs_img_l)
    obs_pid = np.concatenate(obs_pid_l)
    uv = np.concatenate(uv_l)
    all_pid_arr = np.fromiter((int(p) for p in rec.point3D_ids()), dtype=np.int64)
    missing = ~np.isin(obs_pid, all_pid_arr)
    if missing.any():
        k = int(np.flatnonzero(missing)[0])
        raise ModelError(
            f"image {image_ids[int(obs_image[k])]} observes point3D_id {int(obs_pid[k])}, "
            "which is not in points3D (incomplete or inconsistent model)"
        )
    uniq, inverse, counts = np.unique(obs_pid, return_inverse=True, return_counts=True)
    # a point needs rays from 2 distinct images; repeats in one image are duplicates
    pair = unique_sorted(inverse * len(image_ids) + obs_image)
    n_images_per_point = np.bincount(pair // len(image_ids), minlength=uniq.size)
    n_duplicates = int(obs_pid.size - pair.size)
    keep_pt = n_images_per_point >= 2
    if not keep_pt.any():
        raise ModelError("no 3D point is observed in 2 or more registered images")
    n_dropped_obs_pts = int((~keep_pt).sum())
    all_pids = set(all_pid_arr.tolist())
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
    return Extracted(problem, t_model, X_model.reshape(-1, 3), n_points_dropped, n_unused, n_duplicates)


def load_model(path: str | Path) -> tuple[pycolmap.Reconstruction, Extracted]:
    """:func:`read_model` and :func:`extract` of the folder ``path``, the observations
    taken from its ``images.bin`` arrays (:func:`read_points2D`) where it has them.

    Raises
    ------
    ModelError, ProblemError
        As :func:`read_model` and :func:`extract`.
    """
    rec = read_model(path)
    return rec, extract(rec, read_points2D(path))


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


def deregister_images(rec: pycolmap.Reconstruction, image_ids) -> None:
    """De-register the frames of ``image_ids`` in place (their observations go too)."""
    for image_id in sorted({int(i) for i in image_ids}):
        frame_id = rec.images[image_id].frame_id
        if rec.exists_frame(frame_id) and rec.frames[frame_id].has_pose:
            rec.deregister_frame(frame_id)


def _fsync_folder(folder: Path) -> None:
    for path in sorted(folder.iterdir()):
        with open(path, "rb") as f:
            os.fsync(f.fileno())
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_model(rec: pycolmap.Reconstruction, folder: Path, text: bool = False) -> None:
    """Write ``rec`` into an existing empty ``folder``, then check what is on disk.

    pycolmap's writers do not report a failed write (a full disk or a file size
    limit leaves truncated files and no exception), so the files are synced
    and read back: their layout (binary) and their counts must match ``rec``.

    Raises
    ------
    OSError
        When the written model is incomplete (``errno.EIO``).
    """
    if text:
        rec.write_text(str(folder))
    else:
        rec.write_binary(str(folder))
    _fsync_folder(folder)
    try:
        if not text:
            check_binary_model(folder, camera_model_num_params())
        back = pycolmap.Reconstruction(str(folder))
        same = (
            back.num_reg_images() == rec.num_reg_images()
            and back.num_points3D() == rec.num_points3D()
            and back.compute_num_observations() == rec.compute_num_observations()
        )
    except (BinaryModelError, ValueError, IndexError, RuntimeError, MemoryError) as exc:
        raise OSError(errno.EIO, f"the written model is incomplete (disk full?): {exc}", str(folder)) from None
    if not same:
        raise OSError(errno.EIO, "the written model does not read back the same (disk full?)", str(folder))


def finite_model(t: np.ndarray, X: np.ndarray) -> bool:
    """True when every coordinate is finite (nothing NaN goes to disk)."""
    return bool(np.all(np.isfinite(t)) and np.all(np.isfinite(X))) and not math.isnan(
        float(np.sum(t))
    )
