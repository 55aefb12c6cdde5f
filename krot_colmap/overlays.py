"""Reprojection overlays on the photos, with opencv.

The only module that imports cv2 (lazily, inside the functions).  It draws
what it is given, in image pixels: the observed keypoints and one or more sets
of reprojections of the same observations, with the error vectors from each
keypoint to its reprojection magnified so that they are visible.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

# BGR colours: observed keypoints, then one per reprojection set.
OBSERVED_BGR = (80, 220, 80)
SET_BGR = ((60, 60, 230), (230, 160, 40), (200, 60, 200))
TARGET_VECTOR_FRACTION = 0.04  # the longest drawn vector is about 4 % of the diagonal
_NICE = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)


@dataclass
class Overlay:
    """One image's overlay.

    Attributes
    ----------
    image_id : COLMAP ``image_id``.
    name : the image's ``name`` (path relative to the images folder).
    observed : (n, 2) float64 keypoints in pixels.
    reprojections : (label, (n, 2) float64 reprojections in pixels) per set;
        a row of NaN is a point behind the camera (not drawn).
    """

    image_id: int
    name: str
    observed: np.ndarray
    reprojections: list[tuple[str, np.ndarray]] = field(default_factory=list)


def magnification(vectors: list[np.ndarray], diagonal: float) -> int:
    """A round factor that makes the longest of ``vectors`` (n, 2) about 4 % of ``diagonal``."""
    lengths = [np.linalg.norm(v, axis=1) for v in vectors if len(v)]
    longest = max((float(np.nanmax(x)) for x in lengths if np.isfinite(x).any()), default=0.0)
    if not longest > 0:
        return 1
    want = TARGET_VECTOR_FRACTION * diagonal / longest
    return max([m for m in _NICE if m <= want], default=1)


def draw(image: np.ndarray, overlay: Overlay) -> tuple[np.ndarray, int]:
    """Draw ``overlay`` on a copy of ``image`` (H, W, 3) uint8 BGR; returns (drawing, factor)."""
    import cv2

    out = image.copy()
    h, w = out.shape[:2]
    diag = float(np.hypot(h, w))
    scale = max(1.0, diag / 1500.0)
    thick = max(1, round(scale))
    obs = np.asarray(overlay.observed, dtype=np.float64)
    vecs = [np.asarray(xy, dtype=np.float64) - obs for _, xy in overlay.reprojections]
    m = magnification(vecs, diag)
    for v, color in zip(vecs, SET_BGR, strict=False):
        ok = np.all(np.isfinite(v), axis=1)
        ends = obs[ok] + m * v[ok]
        for a, b in zip(obs[ok], ends, strict=True):
            cv2.line(out, _pt(a), _pt(b), color, thick, cv2.LINE_AA)
            cv2.circle(out, _pt(b), thick + 1, color, -1, cv2.LINE_AA)
    for a in obs:
        cv2.circle(out, _pt(a), round(3 * scale), OBSERVED_BGR, thick, cv2.LINE_AA)
    lines = [(f"image {overlay.image_id}: {overlay.name}", (255, 255, 255)),
             ("o observed keypoint", OBSERVED_BGR)]  # fmt: skip
    for (label, _), v, color in zip(overlay.reprojections, vecs, SET_BGR, strict=False):
        err = np.linalg.norm(v, axis=1)
        err = err[np.isfinite(err)]
        mx = f"max {err.max():.2f} px, mean {err.mean():.2f} px" if err.size else "no points in front"
        lines.append((f"- {label} ({mx})", color))
    lines.append((f"error vectors x{m}", (255, 255, 255)))
    font_scale = 0.5 * scale
    step = round(20 * scale)
    box_w = round(max(len(t) for t, _ in lines) * 9.5 * scale) + 12
    cv2.rectangle(out, (0, 0), (min(w - 1, box_w), step * len(lines) + 8), (0, 0, 0), -1)
    for k, (text, color) in enumerate(lines):
        cv2.putText(out, text, (6, step * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, font_scale, color,
                    thick, cv2.LINE_AA)  # fmt: skip
    return out, m


def _pt(xy: np.ndarray) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


def write_overlays(overlays: list[Overlay], images_dir: str | Path, out_dir: str | Path) -> list[dict]:
    """Draw each overlay on its photo and write it into ``out_dir``.

    Photos that cannot be found or read are skipped with a warning.  The output
    is JPEG for JPEG photos, PNG otherwise, named ``<image_id>_<stem>``.

    Returns
    -------
    list of dict : ``image_id``, ``name``, ``file`` (name inside ``out_dir``),
    ``magnification`` for each written overlay.
    """
    import cv2

    images_dir = Path(images_dir)
    out_dir = Path(out_dir)
    written = []
    for ov in overlays:
        src = images_dir / ov.name
        image = cv2.imread(str(src), cv2.IMREAD_COLOR) if src.is_file() else None
        if image is None:
            logger.warning("overlay: cannot read %s, skipped", src)
            continue
        drawing, m = draw(image, ov)
        ext = ".jpg" if src.suffix.lower() in (".jpg", ".jpeg") else ".png"
        stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in Path(ov.name).stem)
        name = f"{ov.image_id}_{stem}{ext}"
        out_dir.mkdir(parents=True, exist_ok=True)
        params = [cv2.IMWRITE_JPEG_QUALITY, 90] if ext == ".jpg" else []
        if not cv2.imwrite(str(out_dir / name), drawing, params):
            raise OSError(f"opencv could not write {out_dir / name}")
        written.append({"image_id": ov.image_id, "name": ov.name, "file": name, "magnification": m})
    return written
