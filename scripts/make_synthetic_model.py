#!/usr/bin/env python
"""Write a small synthetic COLMAP sparse model with pycolmap.

The model is made by ``pycolmap.synthesize_dataset`` (pycolmap 4.x) and, when
``--noise-px`` is above zero, perturbed by ``pycolmap.synthesize_noise`` (Gaussian
noise on the 2D keypoints only: poses and 3D points stay the true ones, so the
noise-free model is an exact solution and the noisy one has a known truth).

Layout: every image is registered and sits in a trivial rig (one camera,
sensor_from_rig = identity). By default each image has its own rig and camera
(as in an Internet photo collection); ``--shared-camera`` puts all images in one
rig with one camera (as in a single-camera video).

The same arguments and seed give byte-identical files.

The module does no work at import time; tests may import it by path and call
:func:`make_synthetic_model`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pycolmap

# Image size and focal length of the synthetic cameras (pycolmap's own defaults
# for SyntheticDatasetOptions: 1024x768, focal 1280 px).
CAMERA_WIDTH = 1024
CAMERA_HEIGHT = 768
FOCAL_LENGTH = 1280.0

# Files that pycolmap writes for a model (binary and text).
_MODEL_STEMS = ("cameras", "images", "points3D", "rigs", "frames")
_MODEL_FILES = tuple(f"{s}.{e}" for s in _MODEL_STEMS for e in ("bin", "txt"))

_MAX_SEED = 2**32 - 1


def camera_model_names() -> list[str]:
    """Names of the camera models that pycolmap knows (without INVALID)."""
    return [n for n in pycolmap.CameraModelId.__members__ if n != "INVALID"]


def _camera_model_id(name: str) -> pycolmap.CameraModelId:
    members = pycolmap.CameraModelId.__members__
    key = name.upper()
    if key == "INVALID" or key not in members:
        raise ValueError(
            f"unknown camera model {name!r}; choose one of: "
            + ", ".join(camera_model_names())
        )
    return members[key]


def make_synthetic_model(
    output_dir,
    *,
    num_images: int = 10,
    num_points: int = 200,
    noise_px: float = 0.5,
    seed: int = 0,
    text: bool = False,
    camera_model: str = "PINHOLE",
    track_length: int | None = None,
    shared_camera: bool = False,
    untracked_keypoints: int = 0,
    overwrite: bool = False,
) -> pycolmap.Reconstruction:
    """Synthesize a COLMAP model, write it to ``output_dir`` and return it.

    Parameters
    ----------
    output_dir:
        Folder to write to (created if missing). If it already holds model files
        (``cameras.bin``/``.txt`` etc.) a ``FileExistsError`` is raised unless
        ``overwrite`` is true, in which case those files are removed first. If
        ``None``, nothing is written.
    num_images:
        Number of images (>= 2), all registered.
    num_points:
        Number of 3D points (>= 1).
    noise_px:
        Standard deviation, in pixels, of the Gaussian noise added to each
        keypoint coordinate (0 = exact projections).
    seed:
        Seed for pycolmap's random generator (0 .. 2**32-1).
    text:
        Write COLMAP text files instead of binary ones.
    camera_model:
        COLMAP camera model name (e.g. ``PINHOLE``, ``SIMPLE_RADIAL``). The
        camera is 1024x768 px with focal length 1280 px, principal point at
        the image centre and all distortion parameters zero.
    track_length:
        If given, each 3D point is observed in exactly this many images
        (2 .. num_images). If ``None``, every point is observed in every image.
        Either way pycolmap writes a keypoint for every point in every image
        (the ones outside a point's track are left untracked), so memory and
        file size grow with ``num_images * num_points``.
    shared_camera:
        Put all images in one rig with one shared camera, instead of one rig
        and camera per image.
    untracked_keypoints:
        Extra keypoints per image with no 3D point
        (``num_points2D_without_point3D``; pycolmap's default is 10, here 0).
    overwrite:
        Replace model files already in ``output_dir``.
    """
    num_images = int(num_images)
    num_points = int(num_points)
    noise_px = float(noise_px)
    seed = int(seed)
    untracked_keypoints = int(untracked_keypoints)
    if num_images < 2:
        raise ValueError(f"num_images must be >= 2, got {num_images}")
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    if not noise_px >= 0.0:  # also rejects NaN
        raise ValueError(f"noise_px must be >= 0, got {noise_px}")
    if not 0 <= seed <= _MAX_SEED:
        raise ValueError(f"seed must be in 0 .. {_MAX_SEED}, got {seed}")
    if untracked_keypoints < 0:
        raise ValueError(
            f"untracked_keypoints must be >= 0, got {untracked_keypoints}"
        )
    if track_length is not None:
        track_length = int(track_length)
        # pycolmap ignores (with a log warning) a track length above the number
        # of images; reject it here instead.
        if not 2 <= track_length <= num_images:
            raise ValueError(
                f"track_length must be in 2 .. num_images ({num_images}), "
                f"got {track_length}"
            )
    model_id = _camera_model_id(camera_model)

    out = None
    if output_dir is not None:
        out = Path(output_dir)
        if out.exists() and not out.is_dir():
            raise NotADirectoryError(f"{out} exists and is not a folder")
        existing = [out / f for f in _MODEL_FILES if (out / f).exists()]
        if existing and not overwrite:
            raise FileExistsError(
                f"{out} already holds a model ("
                + ", ".join(p.name for p in existing)
                + "); use overwrite / --overwrite to replace it"
            )

    camera = pycolmap.Camera.create_from_model_id(
        1, model_id, FOCAL_LENGTH, CAMERA_WIDTH, CAMERA_HEIGHT
    )

    options = pycolmap.SyntheticDatasetOptions()
    if shared_camera:
        options.num_rigs = 1
        options.num_frames_per_rig = num_images
    else:
        options.num_rigs = num_images
        options.num_frames_per_rig = 1
    # One camera per rig: the rig's reference sensor, so sensor_from_rig is the
    # identity (the sensor_from_rig_*_stddev options only affect extra sensors).
    options.num_cameras_per_rig = 1
    options.num_points3D = num_points
    options.track_length = -1 if track_length is None else track_length
    options.num_points2D_without_point3D = untracked_keypoints
    options.camera_width = CAMERA_WIDTH
    options.camera_height = CAMERA_HEIGHT
    options.camera_model_id = model_id
    options.camera_params = camera.params
    options.camera_has_prior_focal_length = False
    options.prior_position = False
    options.prior_gravity = False

    pycolmap.set_random_seed(seed)
    reconstruction = pycolmap.synthesize_dataset(options)

    if noise_px > 0.0:
        noise = pycolmap.SyntheticNoiseOptions()
        noise.point2D_stddev = noise_px
        noise.point3D_stddev = 0.0
        noise.rig_from_world_translation_stddev = 0.0
        noise.rig_from_world_rotation_stddev = 0.0
        pycolmap.synthesize_noise(noise, reconstruction)
    # Make the stored per-point errors match the (possibly noisy) keypoints.
    reconstruction.update_point_3d_errors()

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if overwrite:
            for name in _MODEL_FILES:
                (out / name).unlink(missing_ok=True)
        if text:
            reconstruction.write_text(str(out))
        else:
            reconstruction.write_binary(str(out))
    return reconstruction


def _positive_int(value: str) -> int:
    n = int(value)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return n


def _non_negative_int(value: str) -> int:
    n = int(value)
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return n


def _non_negative_float(value: str) -> float:
    x = float(value)
    if not x >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return x


def _track_length(value: str):
    if value.lower() == "none":
        return None
    n = int(value)
    if n < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2 or 'none', got {value}")
    return n


_DESCRIPTION = """\
Write a synthetic COLMAP sparse model (cameras, images, points3D, rigs,
frames) made by pycolmap.synthesize_dataset, with optional Gaussian pixel
noise on the keypoints (poses and 3D points stay exact).

Every image is registered and sits in a trivial rig (one camera,
sensor_from_rig = identity). Cameras are 1024x768 px, focal 1280 px, no
distortion. The same arguments and seed give byte-identical files."""

_EPILOG = """\
memory warning:
  pycolmap.synthesize_dataset writes a keypoint for every 3D point in every
  image when no track length is given, so memory and file size grow with
  images x points. (In pycolmap 4.2.1 this is so even with --track-length:
  the keypoints outside a point's track are kept as untracked keypoints.)
  Keep the defaults small: 100 images x 100,000 points is already
  10 million keypoints.

example:
  python scripts/make_synthetic_model.py sample_models/synthetic-small \\
      --num-images 8 --num-points 150 --noise-px 0.5 --seed 0 --text"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="make_synthetic_model.py",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "output_dir", metavar="OUTPUT_DIR", help="folder to write the model to"
    )
    parser.add_argument(
        "--num-images",
        type=_positive_int,
        default=10,
        help="number of images (>= 2), all registered (default: %(default)s)",
    )
    parser.add_argument(
        "--num-points",
        type=_positive_int,
        default=200,
        help="number of 3D points (default: %(default)s)",
    )
    parser.add_argument(
        "--track-length",
        type=_track_length,
        default=None,
        metavar="N|none",
        help=(
            "images that observe each 3D point (2 .. num-images); 'none' = "
            "every point in every image (default: none)"
        ),
    )
    parser.add_argument(
        "--noise-px",
        type=_non_negative_float,
        default=0.5,
        help=(
            "standard deviation in pixels of Gaussian noise added to each "
            "keypoint coordinate; 0 = exact projections (default: %(default)s)"
        ),
    )
    parser.add_argument(
        "--seed",
        type=_non_negative_int,
        default=0,
        help=f"random seed for pycolmap, 0 .. {_MAX_SEED} (default: %(default)s)",
    )
    parser.add_argument(
        "--text",
        action="store_true",
        help="write COLMAP text files (.txt) instead of binary (.bin)",
    )
    parser.add_argument(
        "--camera-model",
        default="PINHOLE",
        type=str.upper,
        choices=camera_model_names(),
        metavar="MODEL",
        help="COLMAP camera model (default: %(default)s), one of: "
        + ", ".join(camera_model_names()),
    )
    parser.add_argument(
        "--shared-camera",
        action="store_true",
        help="one rig and camera shared by all images (default: one per image)",
    )
    parser.add_argument(
        "--untracked-keypoints",
        type=_non_negative_int,
        default=0,
        help="extra keypoints per image that have no 3D point (default: %(default)s)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace model files already in OUTPUT_DIR",
    )
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="do not print the summary"
    )
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        reconstruction = make_synthetic_model(
            args.output_dir,
            num_images=args.num_images,
            num_points=args.num_points,
            noise_px=args.noise_px,
            seed=args.seed,
            text=args.text,
            camera_model=args.camera_model,
            track_length=args.track_length,
            shared_camera=args.shared_camera,
            untracked_keypoints=args.untracked_keypoints,
            overwrite=args.overwrite,
        )
    except (ValueError, OSError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {'text' if args.text else 'binary'} model to {args.output_dir}")
        print(reconstruction.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
