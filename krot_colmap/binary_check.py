"""Structural check of COLMAP binary model files before pycolmap reads them.

COLMAP's binary readers trust every count they read: a truncated or corrupted
file makes them reserve gigabytes (``std::bad_alloc``), or loop for ever (a
truncated ``frames.bin`` or an image name cut before its NUL byte never reaches
the end of the loop).  This module walks the record layout of
``rigs/cameras/frames/images/points3D.bin`` in Python, bounds every count by
the bytes left, and raises :class:`BinaryModelError` with a one-line message
on the first inconsistency, so that pycolmap only ever sees files whose layout
is complete.  It does not import pycolmap; the number of parameters of each
camera model id is passed in.  The walk of ``images.bin``, run a second time
(:func:`image_points2D`: 3 ms on Tower's model), hands
:func:`krot_colmap.colmap_io.extract` every image's observations as arrays,
which pycolmap's ``Point2D`` objects give only one by one.

Layout (little endian), as written by COLMAP 3.12 / 4.x:

- ``rigs.bin``: u64 n; per rig u32 rig_id, u32 n_sensors, then when
  ``n_sensors > 0`` the reference sensor (i32 type, u32 id) and per other
  sensor i32 type, u32 id, u8 has_pose, [7 f64 when has_pose].
- ``cameras.bin``: u64 n; per camera u32 camera_id, i32 model_id, u64 width,
  u64 height, f64 params[num_params(model_id)].
- ``frames.bin``: u64 n; per frame u32 frame_id, u32 rig_id, 7 f64
  rig_from_world, u32 n_data, n_data x (i32 type, u32 sensor id, u64 data id).
- ``images.bin``: u64 n; per image u32 image_id, 7 f64 cam_from_world, u32
  camera_id, NUL-terminated name, u64 n_points2D, n_points2D x (f64 x, f64 y,
  u64 point3D_id).
- ``points3D.bin``: u64 n; per point u64 point3D_id, 3 f64 xyz, 3 u8 rgb, f64
  error, u64 track_length, track_length x (u32 image_id, u32 point2D_idx).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from pathlib import Path

import numpy as np

_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_RIG_HEAD = struct.Struct("<II")  # rig_id, n_sensors
_SENSOR = struct.Struct("<iI")  # type, id
_CAMERA_HEAD = struct.Struct("<IiQQ")  # camera_id, model_id, width, height
_FRAME_HEAD = struct.Struct("<II7dI")  # frame_id, rig_id, pose, n_data
_DATA_ID = 16  # i32 type, u32 sensor id, u64 data id
_IMAGE_HEAD = struct.Struct("<I7dI")  # image_id, pose, camera_id
_POINT2D = 24  # f64 x, f64 y, u64 point3D_id
_POINT_HEAD = struct.Struct("<Q3d3BdQ")  # id, xyz, rgb, error, track_length
_TRACK_EL = 8  # u32 image_id, u32 point2D_idx
_POSE = 56  # 7 f64
_SENSOR_TYPES = (-1, 0, 1)  # INVALID, CAMERA, IMU
_MAX_NAME = 65536


class BinaryModelError(ValueError):
    """A binary model file whose layout is broken (one-line message)."""


class _Reader:
    """Bounds-checked cursor over the bytes of one file."""

    def __init__(self, path: Path):
        self.name = path.name
        self.data = path.read_bytes()
        self.pos = 0

    def fail(self, what: str) -> BinaryModelError:
        return BinaryModelError(f"{self.name}: {what} (byte {self.pos} of {len(self.data)})")

    def left(self) -> int:
        return len(self.data) - self.pos

    def unpack(self, fmt: struct.Struct, what: str) -> tuple:
        if self.left() < fmt.size:
            raise self.fail(f"truncated in {what}")
        out = fmt.unpack_from(self.data, self.pos)
        self.pos += fmt.size
        return out

    def skip(self, n: int, what: str) -> None:
        if n > self.left():
            raise self.fail(f"truncated in {what}")
        self.pos += n

    def count(self, what: str, record_min: int) -> int:
        (n,) = self.unpack(_U64, f"the number of {what}")
        if n * record_min > self.left():
            raise self.fail(f"claims {n} {what}, more than the file can hold")
        return int(n)

    def finish(self) -> None:
        if self.left():
            raise self.fail(f"{self.left()} unexpected bytes after the last record")


def _check_rigs(path: Path) -> None:
    r = _Reader(path)
    n = r.count("rigs", _RIG_HEAD.size)
    for i in range(n):
        _, n_sensors = r.unpack(_RIG_HEAD, f"rig {i}")
        if n_sensors == 0:
            continue
        if (n_sensors - 1) * (_SENSOR.size + 1) + _SENSOR.size > r.left():
            raise r.fail(f"rig {i} claims {n_sensors} sensors, more than the file can hold")
        kind, _ = r.unpack(_SENSOR, f"rig {i}")
        if kind not in _SENSOR_TYPES:
            raise r.fail(f"rig {i} has an unknown sensor type {kind}")
        for _ in range(n_sensors - 1):
            kind, _ = r.unpack(_SENSOR, f"rig {i}")
            if kind not in _SENSOR_TYPES:
                raise r.fail(f"rig {i} has an unknown sensor type {kind}")
            r.skip(1, f"rig {i}")
            has_pose = r.data[r.pos - 1]
            if has_pose > 1:
                raise r.fail(f"rig {i} has a corrupt sensor pose flag {has_pose}")
            if has_pose:
                r.skip(_POSE, f"rig {i}")
    r.finish()


def _check_cameras(path: Path, num_params: Mapping[int, int]) -> None:
    r = _Reader(path)
    n = r.count("cameras", _CAMERA_HEAD.size)
    for i in range(n):
        camera_id, model_id, _, _ = r.unpack(_CAMERA_HEAD, f"camera {i}")
        if model_id not in num_params:
            raise r.fail(f"camera {camera_id} has an unknown camera model id {model_id}")
        r.skip(8 * num_params[model_id], f"the parameters of camera {camera_id}")
    r.finish()


def _check_frames(path: Path) -> None:
    r = _Reader(path)
    n = r.count("frames", _FRAME_HEAD.size)
    for i in range(n):
        head = r.unpack(_FRAME_HEAD, f"frame {i}")
        n_data = head[-1]
        if n_data * _DATA_ID > r.left():
            raise r.fail(f"frame {head[0]} claims {n_data} data ids, more than the file can hold")
        for _ in range(n_data):
            kind, _ = r.unpack(_SENSOR, f"frame {head[0]}")
            if kind not in _SENSOR_TYPES:
                raise r.fail(f"frame {head[0]} has an unknown sensor type {kind}")
            r.skip(8, f"frame {head[0]}")
    r.finish()


def _image_blocks(r: _Reader) -> list[tuple[int, int, int]]:
    """Walk ``images.bin``: ``(image_id, offset, n_points2D)`` of each image's points2D."""
    n = r.count("images", _IMAGE_HEAD.size + 9)
    blocks = []
    for i in range(n):
        head = r.unpack(_IMAGE_HEAD, f"image {i}")
        end = r.data.find(b"\0", r.pos, r.pos + _MAX_NAME)
        if end < 0:
            raise r.fail(f"image {head[0]} has no end to its name")
        r.pos = end + 1
        (n_points2D,) = r.unpack(_U64, f"image {head[0]}")
        if n_points2D * _POINT2D > r.left():
            raise r.fail(
                f"image {head[0]} claims {n_points2D} points2D, more than the file can hold"
            )
        blocks.append((int(head[0]), r.pos, int(n_points2D)))
        r.pos += n_points2D * _POINT2D
    r.finish()
    return blocks


def _check_images(path: Path) -> None:
    _image_blocks(_Reader(path))


POINT2D_ROW = np.dtype([("x", "<f8"), ("y", "<f8"), ("point3D_id", "<u8")])


def image_points2D(path: Path) -> dict[int, np.ndarray]:
    """Each image's points2D in ``images.bin``, straight from the file.

    Returns
    -------
    dict : ``image_id`` -> (n_points2D,) rows of :data:`POINT2D_ROW` (``x``,
    ``y``, ``point3D_id`` as written, ``2**64 - 1`` for none), views of the
    file's bytes.

    Raises
    ------
    BinaryModelError
        As :func:`check_binary_model` does for ``images.bin``.
    """
    r = _Reader(path)
    blocks = _image_blocks(r)
    return {
        image_id: np.frombuffer(r.data, dtype=POINT2D_ROW, count=n, offset=offset)
        for image_id, offset, n in blocks
    }


def _check_points3D(path: Path) -> None:
    r = _Reader(path)
    n = r.count("points3D", _POINT_HEAD.size)
    unpack = _POINT_HEAD.unpack_from
    size = _POINT_HEAD.size
    data = r.data
    end = len(data)
    for i in range(n):
        if r.pos + size > end:
            raise r.fail(f"truncated in point {i}")
        track_length = unpack(data, r.pos)[-1]
        r.pos += size
        if track_length * _TRACK_EL > end - r.pos:
            raise r.fail(f"point {i} claims a track of {track_length}, more than the file can hold")
        r.pos += track_length * _TRACK_EL
    r.finish()


def check_binary_model(folder: Path, num_params: Mapping[int, int]) -> None:
    """Check the layout of every COLMAP binary file present in ``folder``.

    Parameters
    ----------
    folder : model folder with ``cameras.bin``, ``images.bin``, ``points3D.bin``
        and optionally ``rigs.bin`` and ``frames.bin``.
    num_params : number of parameters of each known camera ``model_id``.

    Raises
    ------
    BinaryModelError
        On a truncated file, a count larger than the file, an unknown camera
        model or sensor type, or bytes after the last record.
    """
    checks = (
        ("rigs.bin", _check_rigs),
        ("cameras.bin", lambda p: _check_cameras(p, num_params)),
        ("frames.bin", _check_frames),
        ("images.bin", _check_images),
        ("points3D.bin", _check_points3D),
    )
    for name, check in checks:
        path = folder / name
        if path.is_file():
            check(path)
