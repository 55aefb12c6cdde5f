#!/usr/bin/env python
"""Build the bad-input corpus: every broken model case, made from one sample model.

``python scripts/make_bad_models.py SAMPLE_MODEL OUT_DIR`` writes one folder per
case into OUT_DIR and ``OUT_DIR/manifest.json``, a list of cases, each with:

- ``name``: the folder name (the ``missing_folder`` case has no folder);
- ``expect``: ``"error"`` (exit 2, one line on stderr containing ``needle``) or
  ``"ok"`` (exit 0, a finite model is written);
- ``needle``: a lower-case piece of the expected error line ("" for ok);
- ``what``: one line on what the case is.

Every case is derived from SAMPLE_MODEL (binary or text, read with pycolmap),
by pycolmap edits, by rewriting text lines, or by editing the binary records at
offsets computed from COLMAP's binary layout, never by hand-edited files.  The
same sample gives byte-identical cases.  Nothing is done at import time: tests
import this file by path and call :func:`build_corpus`.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import struct
import sys
from collections.abc import Callable
from pathlib import Path

import pycolmap

_MODEL_FILES = tuple(
    f"{s}.{e}" for s in ("cameras", "images", "points3D", "rigs", "frames") for e in ("bin", "txt")
)


# --------------------------------------------------------------------------- layout


def _image_records(data: bytes) -> list[tuple[int, int, int, int]]:
    """(offset, image_id, offset of the points2D, n_points2D) of every images.bin record."""
    (n,) = struct.unpack_from("<Q", data, 0)
    pos, out = 8, []
    for _ in range(n):
        image_id = struct.unpack_from("<I", data, pos)[0]
        name_end = data.index(b"\0", pos + 64)
        (n_points2D,) = struct.unpack_from("<Q", data, name_end + 1)
        out.append((pos, image_id, name_end + 9, n_points2D))
        pos = name_end + 9 + 24 * n_points2D
    return out


def _frame_records(data: bytes) -> list[int]:
    """Offsets of every frames.bin record."""
    (n,) = struct.unpack_from("<Q", data, 0)
    pos, out = 8, []
    for _ in range(n):
        out.append(pos)
        (n_data,) = struct.unpack_from("<I", data, pos + 64)
        pos += 68 + 16 * n_data
    return out


def _point_records(data: bytes) -> list[tuple[int, int]]:
    """(offset, track_length) of every points3D.bin record."""
    (n,) = struct.unpack_from("<Q", data, 0)
    pos, out = 8, []
    for _ in range(n):
        (track_length,) = struct.unpack_from("<Q", data, pos + 43)
        out.append((pos, track_length))
        pos += 51 + 8 * track_length
    return out


# --------------------------------------------------------------------------- helpers


def _edit(folder: Path, name: str, fn: Callable[[bytearray], bytes | bytearray]) -> None:
    path = folder / name
    path.write_bytes(bytes(fn(bytearray(path.read_bytes()))))


def _set_f64(data: bytearray, offset: int, *values: float) -> bytearray:
    struct.pack_into(f"<{len(values)}d", data, offset, *values)
    return data


def _tracked_keypoint(rec: pycolmap.Reconstruction) -> tuple[int, int]:
    """(image_id, point2D_idx) of the first keypoint that observes a 3D point."""
    for image_id in sorted(rec.reg_image_ids()):
        for k, p in enumerate(rec.images[image_id].points2D):
            if p.has_point3D():
                return int(image_id), k
    raise ValueError("the sample has no observation")


def _first_camera_model(rec: pycolmap.Reconstruction, model: str, params: list[float]) -> None:
    camera_id = rec.images[min(rec.reg_image_ids())].camera_id
    camera = rec.cameras[camera_id]
    camera.model = getattr(pycolmap.CameraModelId, model)
    camera.params = params


def _flip_first_frame_rotation(data: bytearray, q: tuple[float, float, float, float]) -> bytearray:
    return _set_f64(data, _frame_records(bytes(data))[0] + 8, *q)


def _behind_every_camera(data: bytearray) -> bytearray:
    """Turn every camera by 180 degrees about its own y axis, centres kept."""
    for off in _frame_records(bytes(data)):
        qw, qx, qy, qz, tx, ty, tz = struct.unpack_from("<7d", data, off + 8)
        # (0, 0, 1, 0) * q, and t' = diag(-1, 1, -1) t
        q = (-qy, qz, qw, -qx)
        _set_f64(data, off + 8, *q, -tx, ty, -tz)
    return data


def _text_lines(folder: Path, name: str, fn: Callable[[list[str]], list[str]]) -> None:
    path = folder / name
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _data_lines(lines: list[str]) -> list[int]:
    return [i for i, line in enumerate(lines) if line and not line.startswith("#")]


def _replace_token(lines: list[str], line_no: int, token: int, value: str) -> list[str]:
    parts = lines[line_no].split()
    parts[token] = value
    lines[line_no] = " ".join(parts)
    return lines


# --------------------------------------------------------------------------- corpus


def build_corpus(sample: str | Path, out_dir: str | Path) -> list[dict[str, str]]:
    """Write every case into ``out_dir`` and return (and write) the manifest.

    Parameters
    ----------
    sample : a readable COLMAP model folder (binary or text) with 2 or more
        registered images; it is only read.
    out_dir : folder to fill (created; existing case folders are replaced).

    Returns
    -------
    list of dict : the manifest entries (see the module docstring).
    """
    sample = Path(sample)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = pycolmap.Reconstruction(str(sample))
    cases: list[dict[str, str]] = []

    def case(name: str, expect: str, needle: str, what: str, fmt: str | None = "bin") -> Path:
        folder = out_dir / name
        if folder.is_dir():
            shutil.rmtree(folder)
        elif folder.exists():
            folder.unlink()
        if fmt is not None:
            folder.mkdir()
            if fmt == "bin":
                base.write_binary(str(folder))
            else:
                base.write_text(str(folder))
        cases.append({"name": name, "expect": expect, "needle": needle, "what": what})
        return folder

    def from_rec(name: str, expect: str, needle: str, what: str, edit: Callable, fmt="bin") -> None:
        rec = pycolmap.Reconstruction(base)
        edit(rec)
        folder = case(name, expect, needle, what, fmt=None)
        folder.mkdir()
        if fmt == "bin":
            rec.write_binary(str(folder))
        else:
            rec.write_text(str(folder))

    # --- folders and files
    case("missing_folder", "error", "no such folder", "INPUT_MODEL does not exist", fmt=None)
    case("empty_folder", "error", "empty folder", "an empty folder", fmt=None).mkdir()
    (
        case("no_points3D_file", "error", "missing points3d", "cameras and images only")
        / "points3D.bin"
    ).unlink()
    f = case("only_cameras", "error", "missing images", "cameras.bin alone")
    for name in ("images.bin", "points3D.bin", "rigs.bin", "frames.bin"):
        (f / name).unlink()
    (
        case("no_frames_file", "error", "without frames.bin", "rigs.bin without frames.bin")
        / "frames.bin"
    ).unlink()
    f = case("mixed_bin_txt", "error", "mixed", "cameras.txt beside images.bin and points3D.bin")
    (f / "cameras.bin").unlink()
    (f / "cameras.txt").write_text("# Camera list\n")
    f = case(
        "not_a_model",
        "error",
        "not a readable colmap model",
        "three files that are not COLMAP files",
        fmt=None,
    )
    f.mkdir()
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        (f / name).write_bytes(b"\xff\xd8\xff\xe0 this is a JPEG header, not a model\n" * 3)
    f = case("not_a_model_text", "error", "cannot read", "text files with prose in them", fmt=None)
    f.mkdir()
    for name in ("cameras.txt", "images.txt", "points3D.txt"):
        (f / name).write_text("Hello, these are my holiday notes.\nNot a model at all.\n")
    f = case("input_is_a_file", "error", "not a folder", "INPUT_MODEL is a file", fmt=None)
    f.write_bytes(b"just a file\n")

    # --- truncated binary files
    for name in ("cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"):
        stem = name.split(".")[0]
        f = case(f"truncated_{stem}", "error", "truncated", f"{name} cut in half")
        _edit(f, name, lambda d: d[: len(d) // 2])
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        stem = name.split(".")[0]
        f = case(f"empty_{stem}_file", "error", "truncated", f"{name} of zero bytes")
        (f / name).write_bytes(b"")
    f = case(
        "truncated_frames_after_pose",
        "error",
        "truncated",
        "frames.bin cut after a pose (COLMAP's reader loops for ever)",
    )
    _edit(f, "frames.bin", lambda d: d[: _frame_records(bytes(d))[1] + 66])
    f = case(
        "truncated_image_name",
        "error",
        "no end to its name",
        "images.bin cut inside an image name (COLMAP's reader loops for ever)",
    )
    _edit(f, "images.bin", lambda d: d[: _image_records(bytes(d))[-1][0] + 66])
    f = case(
        "truncated_points3D_track",
        "error",
        "truncated",
        "points3D.bin cut inside the last track (COLMAP: std::bad_alloc)",
    )
    _edit(f, "points3D.bin", lambda d: d[:-3])

    # --- byte-corrupted binary files
    def huge_points2D(d: bytearray) -> bytearray:
        struct.pack_into("<Q", d, _image_records(bytes(d))[0][2] - 8, 2**40)
        return d

    def huge_track(d: bytearray) -> bytearray:
        struct.pack_into("<Q", d, _point_records(bytes(d))[0][0] + 43, 2**33 + 5)
        return d

    def short_track_count(d: bytearray) -> bytearray:
        off, length = _point_records(bytes(d))[0]
        struct.pack_into("<Q", d, off + 43, length - 1)
        return d

    edits = [
        (
            "corrupt_images_count",
            "images.bin",
            "more than the file can hold",
            "the image count is 2**40",
            lambda d: struct.pack_into("<Q", d, 0, 2**40) or d,
        ),
        (
            "corrupt_points2D_count",
            "images.bin",
            "more than the file can hold",
            "an image claims 2**40 keypoints",
            huge_points2D,
        ),
        (
            "corrupt_track_length",
            "points3D.bin",
            "more than the file can hold",
            "a point claims a track of 2**33",
            huge_track,
        ),
        (
            "corrupt_track_short",
            "points3D.bin",
            "",
            "a track length one too small: the records after it shift",
            short_track_count,
        ),
        (
            "corrupt_camera_model_id",
            "cameras.bin",
            "unknown camera model id 99",
            "a camera's model id is 99",
            lambda d: struct.pack_into("<i", d, 12, 99) or d,
        ),
        (
            "corrupt_frames_data_count",
            "frames.bin",
            "more than the file can hold",
            "a frame claims 2**32-1 data ids",
            lambda d: struct.pack_into("<I", d, _frame_records(bytes(d))[0] + 64, 2**32 - 1) or d,
        ),
        (
            "corrupt_rig_sensor_count",
            "rigs.bin",
            "",
            "a rig claims 7 sensors",
            lambda d: struct.pack_into("<I", d, 12, 7) or d,
        ),
        (
            "trailing_garbage",
            "points3D.bin",
            "unexpected bytes",
            "12 bytes after the last point",
            lambda d: d + b"garbage12345",
        ),
    ]
    for name, file, needle, what, fn in edits:
        _edit(case(name, "error", needle, what), file, fn)

    def dangling_point3D(d: bytearray) -> bytearray:
        _, _, p2d, n = _image_records(bytes(d))[0]
        for k in range(n):
            (pid,) = struct.unpack_from("<Q", d, p2d + 24 * k + 16)
            if pid != 2**64 - 1:
                struct.pack_into("<Q", d, p2d + 24 * k + 16, 2**62)
                break
        return d

    _edit(
        case(
            "dangling_point3D_id",
            "error",
            "",
            "a keypoint observes a point3D_id that points3D.bin lacks",
        ),
        "images.bin",
        dangling_point3D,
    )

    def dangling_image(d: bytearray) -> bytearray:
        struct.pack_into("<I", d, _point_records(bytes(d))[0][0] + 51, 987654)
        return d

    _edit(
        case(
            "dangling_track_image", "error", "", "a track names an image_id that images.bin lacks"
        ),
        "points3D.bin",
        dangling_image,
    )

    # --- malformed text
    def text_case(
        name: str, needle: str, what: str, file: str, fn: Callable[[list[str]], list[str]]
    ) -> None:
        _text_lines(case(name, "error", needle, what, fmt="txt"), file, fn)

    text_case("text_camera_missing_params", "", "a cameras.txt line without its parameters", "cameras.txt",
              lambda ls: [" ".join(ln.split()[:4]) if i == _data_lines(ls)[0] else ln for i, ln in enumerate(ls)])  # fmt: skip
    text_case("text_unknown_camera_model", "", "a camera model named FANCY_LENS", "cameras.txt",
              lambda ls: _replace_token(ls, _data_lines(ls)[0], 1, "FANCY_LENS"))  # fmt: skip
    text_case("text_bad_quaternion", "", "a quaternion written as 'abc'", "frames.txt",
              lambda ls: _replace_token(ls, _data_lines(ls)[0], 2, "abc"))  # fmt: skip
    text_case("text_truncated_points3D", "", "points3D.txt cut in the middle of a line", "points3D.txt",
              lambda ls: ls[: len(ls) // 2] + [ls[len(ls) // 2][: len(ls[len(ls) // 2]) // 2]])  # fmt: skip
    text_case("text_odd_points2D", "", "an images.txt keypoint line with a token missing", "images.txt",
              lambda ls: [" ".join(ln.split()[:-1]) if i == _data_lines(ls)[1] else ln for i, ln in enumerate(ls)])  # fmt: skip
    f = case("text_binary_garbage", "error", "", "bytes that are not text in images.txt", fmt="txt")
    _edit(f, "images.txt", lambda d: d[:300] + bytes(range(256)) + d[300:])

    # --- semantic: empty and tiny models
    f = case("no_registered_images", "error", "no registered images", "zero images and frames")
    for name in ("images.bin", "frames.bin", "points3D.bin"):
        (f / name).write_bytes(struct.pack("<Q", 0))
    from_rec("no_points", "error", "observes a 3d point", "every 3D point deleted",
             lambda r: [r.delete_point3D(p) for p in list(r.point3D_ids())])  # fmt: skip

    def single_image(r: pycolmap.Reconstruction) -> None:
        for frame_id in sorted(r.reg_frame_ids())[1:]:
            r.deregister_frame(frame_id)

    from_rec("single_image", "error", "", "one registered image", single_image)

    f = case(
        "tracks_of_length_1",
        "error",
        "observed in 2 or more",
        "every track keeps one observation",
        fmt="txt",
    )
    kept: set[tuple[int, int]] = set()

    def shorten_tracks(lines: list[str]) -> list[str]:
        for i in _data_lines(lines):
            parts = lines[i].split()
            kept.add((int(parts[8]), int(parts[9])))
            lines[i] = " ".join(parts[:10])
        return lines

    def drop_untracked(lines: list[str]) -> list[str]:
        rows = _data_lines(lines)
        for head, pts in zip(rows[0::2], rows[1::2], strict=True):
            image_id = int(lines[head].split()[0])
            tok = lines[pts].split()
            for k in range(len(tok) // 3):
                if tok[3 * k + 2] != "-1" and (image_id, k) not in kept:
                    tok[3 * k + 2] = "-1"
            lines[pts] = " ".join(tok)
        return lines

    _text_lines(f, "points3D.txt", shorten_tracks)
    _text_lines(f, "images.txt", drop_untracked)

    # --- semantic: values
    image_id, k = _tracked_keypoint(base)

    def keypoint(value: float) -> Callable:
        def edit(r: pycolmap.Reconstruction) -> None:
            r.images[image_id].points2D[k].xy = [value, 10.0]

        return edit

    from_rec("nan_keypoint", "error", "nan", "a tracked keypoint at (NaN, 10)", keypoint(math.nan))
    from_rec("inf_keypoint", "error", "nan", "a tracked keypoint at (inf, 10)", keypoint(math.inf))
    nan = math.nan
    _edit(case("nan_rotation", "error", "nan or inf", "a frame's quaternion is NaN"), "frames.bin",
          lambda d: _flip_first_frame_rotation(d, (nan, nan, nan, nan)))  # fmt: skip
    _edit(case("inf_rotation", "error", "nan or inf", "a frame's quaternion has inf"), "frames.bin",
          lambda d: _flip_first_frame_rotation(d, (math.inf, 0.0, 0.0, 0.0)))  # fmt: skip
    _edit(case("non_orthonormal_rotation", "error", "not orthonormal", "a frame's quaternion has norm 1.5"), "frames.bin",
          lambda d: _flip_first_frame_rotation(d, (1.5, 0.0, 0.0, 0.0)))  # fmt: skip
    _edit(case("zero_rotation", "error", "not orthonormal", "a frame's quaternion is 0"), "frames.bin",
          lambda d: _flip_first_frame_rotation(d, (0.0, 0.0, 0.0, 0.0)))  # fmt: skip
    from_rec("zero_focal_length", "error", "", "a camera with focal length 0",
             lambda r: _first_camera_model(r, "SIMPLE_PINHOLE", [0.0, 500.0, 400.0]))  # fmt: skip
    from_rec("nan_camera_param", "error", "", "a camera whose principal point is NaN",
             lambda r: _first_camera_model(r, "PINHOLE", [1000.0, 1000.0, nan, 400.0]))  # fmt: skip
    from_rec("undistortion_fails", "error", "cannot undistort", "an OPENCV camera with k1 = -10 (cam_from_img gives NaN)",
             lambda r: _first_camera_model(r, "OPENCV", [1000.0, 1000.0, 500.0, 400.0, -10.0, 0.0, 0.0, 0.0]))  # fmt: skip
    from_rec("undistortion_inconsistent", "error", "cannot undistort", "a FOV camera with omega = 50 (cam_from_img is not img_from_cam's inverse)",
             lambda r: _first_camera_model(r, "FOV", [1000.0, 1000.0, 500.0, 400.0, 50.0]))  # fmt: skip
    from_rec("tiny_focal_length", "error", "cannot undistort", "a camera with focal length 1e-300 (rays at 90 degrees)",
             lambda r: _first_camera_model(r, "SIMPLE_PINHOLE", [1e-300, 500.0, 400.0]))  # fmt: skip
    from_rec("no_focal_camera_model", "error", "", "an EQUIRECTANGULAR camera (no focal length)",
             lambda r: _first_camera_model(r, "EQUIRECTANGULAR", [1000.0, 1000.0]))  # fmt: skip

    # --- semantic: legal but odd, solved
    _edit(case("points_behind_every_camera", "ok", "", "every camera turned 180 degrees about its y axis: every point behind every camera"),
          "frames.bin", _behind_every_camera)  # fmt: skip

    def duplicate(r: pycolmap.Reconstruction) -> None:
        image = r.images[image_id]
        pid = image.points2D[k].point3D_id
        image.points2D.append(pycolmap.Point2D(image.points2D[k].xy + 0.5))
        r.add_observation(pid, pycolmap.TrackElement(image_id, len(image.points2D) - 1))

    from_rec("duplicate_observation", "ok", "", "a point observed twice in one image", duplicate)
    from_rec(
        "duplicate_observation_text", "ok", "", "the same, as a text model", duplicate, fmt="txt"
    )

    (out_dir / "manifest.json").write_text(json.dumps(cases, indent=1) + "\n")
    return cases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sample", help="a COLMAP model folder to derive the cases from")
    parser.add_argument("out_dir", help="folder to write the cases into")
    args = parser.parse_args(argv)
    cases = build_corpus(args.sample, args.out_dir)
    for c in cases:
        print(f"{c['name']:<32} {c['expect']:<6} {c['what']}")
    print(f"{len(cases)} cases in {args.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
