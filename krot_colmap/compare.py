"""Geometric comparison of two reconstructions of one scene, with open3d.

The only module that imports open3d (lazily, through :func:`_open3d`, which
defers open3d's dash/plotly-based ``visualization`` package).  Points are
matched by ``point3D_id`` and cameras by ``image_id`` before they get here: row
``k`` of ``points`` and of ``ref_points`` is the same 3D point.

A 7-DoF similarity ``y = s R x + d`` maps the compared cloud onto the
reference, estimated two ways with open3d's
``TransformationEstimationPointToPoint(with_scaling=True)`` (Umeyama):

- ``point_to_point``: on every correspondence;
- ``robust``: RANSAC over the known correspondences
  (``registration_ransac_based_on_correspondence``), then trimmed re-estimation
  on the correspondences within ``trim`` times the median distance, until the
  inlier set no longer changes.  A few far points do not move it.

Distances after the robust alignment are reported in the reference's units and
relative to the scene's extent: the diagonal of the box between the 2nd and
98th percentiles of the reference points along each axis.
"""

from __future__ import annotations

import contextlib
import importlib.machinery
import importlib.util
import sys
import threading
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import open3d_process

EXTENT_PERCENTILES = (2.0, 98.0)
RANSAC_REL_THRESHOLD = 0.05  # RANSAC inlier distance, as a fraction of the extent
RANSAC_MAX_ITERATIONS = 20000
RANSAC_CONFIDENCE = 0.999
TRIM = 3.0  # trimmed re-estimation keeps distances <= TRIM * median
TRIM_MAX_ROUNDS = 20
MIN_POINTS = 3


@dataclass(frozen=True)
class Similarity:
    """``y = scale * rotation @ x + translation``.

    Attributes
    ----------
    scale : float > 0.
    rotation : (3, 3) float64, a proper rotation.
    translation : (3,) float64.
    inliers : (n,) bool, the correspondences the last estimate used.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) mapped points."""
        return self.scale * np.asarray(x, dtype=np.float64) @ self.rotation.T + self.translation

    def as_dict(self) -> dict[str, Any]:
        return {
            "scale": float(self.scale),
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
            "inlier_fraction": float(self.inliers.mean()) if self.inliers.size else 0.0,
        }


def scene_extent(points: np.ndarray) -> float:
    """Diagonal of the 2nd-98th percentile box of ``points`` (n, 3); 1 when degenerate."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 0:
        return 1.0
    lo, hi = np.percentile(points, EXTENT_PERCENTILES, axis=0)
    ext = float(np.linalg.norm(hi - lo))
    return ext if np.isfinite(ext) and ext > 0 else 1.0


class _DeferredPackage(types.ModuleType):
    """A package whose ``__init__`` runs when one of its attributes is first read."""

    def _load(self) -> None:
        with _DEFERRED_LOCK:
            if type(self) is _DeferredPackage:
                self.__class__ = types.ModuleType  # from here on an ordinary module
                try:
                    self.__spec__.loader.exec_module(self)
                except BaseException:
                    self.__class__ = _DeferredPackage  # the next access tries again
                    raise

    def __getattr__(self, name: str):
        if name.startswith("__") and name.endswith("__") and name != "__all__":
            raise AttributeError(name)  # probes for dunders do not load it
        self._load()
        return getattr(self, name)

    def __dir__(self):
        self._load()
        return list(self.__dict__)


_DEFERRED_LOCK = threading.RLock()
_VISUALIZATION = "open3d.visualization"


def _open3d():
    """``import open3d``, with its ``visualization`` package deferred to first use.

    ``open3d/__init__.py`` imports ``open3d.visualization`` unconditionally, and
    that imports dash and plotly (for ``draw_plotly``): 0.16 s of the 0.43 s of
    ``import open3d``, for nothing here.  The package goes into ``sys.modules``
    unexecuted and runs on its first attribute access, after which it is the
    module it always is: ``o3d.visualization`` keeps working.  Skipped when
    open3d is loaded already or its package is laid out differently.
    """
    top = None if "open3d" in sys.modules else importlib.util.find_spec("open3d")
    if top is not None and top.submodule_search_locations and _VISUALIZATION not in sys.modules:
        spec = importlib.machinery.PathFinder.find_spec(_VISUALIZATION, top.submodule_search_locations)
        if spec is not None and isinstance(spec.loader, importlib.machinery.SourceFileLoader):
            vis = importlib.util.module_from_spec(spec)
            vis.__class__ = _DeferredPackage
            sys.modules[_VISUALIZATION] = vis
            try:
                import open3d
            except BaseException:
                sys.modules.pop(_VISUALIZATION, None)
                raise
            open3d.visualization = vis  # an import that finds it in sys.modules binds no attribute
    import open3d

    return open3d


def _cloud(points: np.ndarray):
    o3d = _open3d()
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


def _corres(index: np.ndarray):
    o3d = _open3d()
    index = np.asarray(index, dtype=np.int32)
    return o3d.utility.Vector2iVector(np.stack([index, index], axis=1))


def _from_matrix(T: np.ndarray, inliers: np.ndarray) -> Similarity:
    M = np.asarray(T, dtype=np.float64)[:3, :3]
    det = float(np.linalg.det(M))
    scale = float(np.cbrt(det)) if det > 0 else float("nan")
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError("the similarity estimate is degenerate (collinear or coincident points)")
    return Similarity(scale, M / scale, np.asarray(T, dtype=np.float64)[:3, 3].copy(), inliers)


def _estimate(src_cloud, dst_cloud, index: np.ndarray, n: int) -> Similarity:
    est = _open3d().pipelines.registration.TransformationEstimationPointToPoint(with_scaling=True)
    T = est.compute_transformation(src_cloud, dst_cloud, _corres(index))
    inliers = np.zeros(n, dtype=bool)
    inliers[index] = True
    return _from_matrix(np.asarray(T), inliers)


def fit_similarity(points: np.ndarray, ref_points: np.ndarray, robust: bool = True, seed: int = 0) -> Similarity:
    """The similarity that maps ``points`` onto ``ref_points``.

    Parameters
    ----------
    points, ref_points : (n, 3) float64 corresponding points, n >= 3.
    robust : RANSAC and trimmed re-estimation (see the module docstring);
        otherwise least squares over every correspondence.
    seed : open3d's random seed (the RANSAC is repeatable).

    Raises
    ------
    ValueError
        With fewer than 3 correspondences or a degenerate configuration.
    """
    src = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(ref_points, dtype=np.float64).reshape(-1, 3)
    n = src.shape[0]
    if n != dst.shape[0]:
        raise ValueError(f"{n} points against {dst.shape[0]} reference points")
    if n < MIN_POINTS:
        raise ValueError(f"need at least {MIN_POINTS} matched points to align, got {n}")
    src_cloud, dst_cloud = _cloud(src), _cloud(dst)
    everything = np.arange(n)
    sim = _estimate(src_cloud, dst_cloud, everything, n)
    if not robust:
        return sim
    o3d = _open3d()
    reg = o3d.pipelines.registration
    extent = scene_extent(dst)
    o3d.utility.random.seed(seed)
    result = reg.registration_ransac_based_on_correspondence(
        src_cloud, dst_cloud, _corres(everything), RANSAC_REL_THRESHOLD * extent,
        reg.TransformationEstimationPointToPoint(with_scaling=True), 3, [],
        reg.RANSACConvergenceCriteria(RANSAC_MAX_ITERATIONS, RANSAC_CONFIDENCE),
    )  # fmt: skip
    if len(result.correspondence_set) >= MIN_POINTS:
        with contextlib.suppress(ValueError):  # else keep the least-squares start
            sim = _from_matrix(np.asarray(result.transformation), sim.inliers)
    floor = 1e-12 * extent
    inliers = None
    for _ in range(TRIM_MAX_ROUNDS):
        dist = np.linalg.norm(sim.apply(src) - dst, axis=1)
        keep = dist <= max(TRIM * float(np.median(dist)), floor)
        if keep.sum() < MIN_POINTS or (inliers is not None and np.array_equal(keep, inliers)):
            break
        inliers = keep
        try:
            sim = _estimate(src_cloud, dst_cloud, np.flatnonzero(keep), n)
        except ValueError:
            break
    return sim


def distance_stats(dist: np.ndarray, extent: float) -> dict[str, Any]:
    """RMSE, median, p90 and max of distances (n,), each also divided by ``extent``."""
    dist = np.asarray(dist, dtype=np.float64)
    if dist.size == 0:
        return {"n": 0}
    vals = {
        "rmse": float(np.sqrt(np.mean(dist**2))),
        "median": float(np.median(dist)),
        "p90": float(np.percentile(dist, 90)),
        "max": float(dist.max()),
    }
    out: dict[str, Any] = {"n": int(dist.size), **vals}
    out.update({f"{k}_rel": v / extent for k, v in vals.items()})
    return out


def nearest_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n_a,) distance from each point of ``a`` to its nearest point of ``b``.

    open3d's ``compute_point_cloud_distance`` (a KD-tree, ``KDTreeFlann``, on ``b``).
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0)
    return np.asarray(_cloud(a).compute_point_cloud_distance(_cloud(b)), dtype=np.float64)


def chamfer(a: np.ndarray, b: np.ndarray, extent: float) -> dict[str, Any]:
    """Chamfer distance of two clouds (not matched): sum of the two mean NN distances."""
    ab = nearest_distances(a, b)
    ba = nearest_distances(b, a)
    vals = {
        "to_reference_mean": float(ab.mean()) if ab.size else 0.0,
        "from_reference_mean": float(ba.mean()) if ba.size else 0.0,
    }
    vals["chamfer"] = vals["to_reference_mean"] + vals["from_reference_mean"]
    return {**vals, **{f"{k}_rel": v / extent for k, v in vals.items()}}


@dataclass
class Comparison:
    """Outcome of :func:`compare`.

    Attributes
    ----------
    summary : JSON-ready numbers (see :func:`compare`).
    robust : the robust similarity (compared -> reference).
    aligned_points : (n, 3) compared points after the robust similarity.
    point_distances : (n,) distance of each aligned point to its reference point.
    aligned_centers : (m, 3) compared camera centres after the robust similarity.
    """

    summary: dict[str, Any]
    robust: Similarity
    aligned_points: np.ndarray
    point_distances: np.ndarray
    aligned_centers: np.ndarray


def compare(
    points: np.ndarray,
    ref_points: np.ndarray,
    centers: np.ndarray | None = None,
    ref_centers: np.ndarray | None = None,
) -> Comparison:
    """Align ``points`` onto ``ref_points`` and measure what is left.

    Runs in the command's open3d child where one was started
    (:mod:`krot_colmap.open3d_process`), with the same result.

    Parameters
    ----------
    points, ref_points : (n, 3) matched 3D points (compared, reference), n >= 3.
    centers, ref_centers : (m, 3) matched camera centres, or None.

    Returns
    -------
    Comparison, whose ``summary`` holds ``n_points``, ``n_cameras``, ``extent``,
    ``point_to_point`` and ``robust`` (each the similarity, ``points`` and
    ``cameras`` distance statistics after it), ``points``, ``cameras`` and
    ``chamfer`` after the robust alignment.
    """
    return open3d_process.run(_compare, points, ref_points, centers, ref_centers)


def _compare(points, ref_points, centers, ref_centers) -> Comparison:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ref_points = np.asarray(ref_points, dtype=np.float64).reshape(-1, 3)
    if centers is None or ref_centers is None:
        centers = ref_centers = np.zeros((0, 3))
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    ref_centers = np.asarray(ref_centers, dtype=np.float64).reshape(-1, 3)
    extent = scene_extent(ref_points)
    summary: dict[str, Any] = {
        "n_points": int(points.shape[0]),
        "n_cameras": int(centers.shape[0]),
        "extent": extent,
        "extent_definition": "diagonal of the 2nd-98th percentile box of the reference points",
    }
    aligned = {}
    for name, robust in (("point_to_point", False), ("robust", True)):
        sim = fit_similarity(points, ref_points, robust=robust)
        ap, ac = sim.apply(points), sim.apply(centers)
        dp = np.linalg.norm(ap - ref_points, axis=1)
        dc = np.linalg.norm(ac - ref_centers, axis=1)
        summary[name] = {
            **sim.as_dict(),
            "points": distance_stats(dp, extent),
            "cameras": distance_stats(dc, extent),
        }
        aligned[name] = (sim, ap, dp, ac)
    sim, ap, dp, ac = aligned["robust"]
    summary["points"] = summary["robust"]["points"]
    summary["cameras"] = summary["robust"]["cameras"]
    summary["chamfer"] = chamfer(ap, ref_points, extent)
    return Comparison(summary, sim, ap, dp, ac)


# A few anchors of matplotlib's viridis, enough for a smooth ramp.
_VIRIDIS = np.array(
    [
        [0.267, 0.005, 0.329], [0.283, 0.141, 0.458], [0.254, 0.265, 0.530],
        [0.207, 0.372, 0.553], [0.164, 0.471, 0.558], [0.128, 0.567, 0.551],
        [0.135, 0.659, 0.518], [0.267, 0.749, 0.441], [0.478, 0.821, 0.318],
        [0.741, 0.873, 0.150], [0.993, 0.906, 0.144],
    ]
)  # fmt: skip


def distance_colors(dist: np.ndarray, vmax: float) -> np.ndarray:
    """(n, 3) viridis colours in [0, 1] of ``dist / vmax`` (clipped)."""
    x = np.clip(np.asarray(dist, dtype=np.float64) / vmax if vmax > 0 else 0.0 * dist, 0.0, 1.0)
    grid = np.linspace(0.0, 1.0, len(_VIRIDIS))
    return np.stack([np.interp(x, grid, _VIRIDIS[:, c]) for c in range(3)], axis=1)


def write_comparison_ply(path: str | Path, comparison: Comparison, ref_points: np.ndarray) -> float:
    """Write both clouds to one PLY: reference grey, compared coloured by distance.

    The colour scale runs from 0 to the 95th percentile of the distances
    (viridis, purple to yellow); that value is returned.  Runs in the
    command's open3d child where one was started.
    """
    return open3d_process.run(_write_comparison_ply, str(path), comparison, ref_points)


def _write_comparison_ply(path: str, comparison: Comparison, ref_points: np.ndarray) -> float:
    o3d = _open3d()
    dist = comparison.point_distances
    vmax = float(np.percentile(dist, 95)) if dist.size else 0.0
    ref_points = np.asarray(ref_points, dtype=np.float64).reshape(-1, 3)
    xyz = np.concatenate([ref_points, comparison.aligned_points])
    rgb = np.concatenate([np.full((len(ref_points), 3), 0.6), distance_colors(dist, vmax)])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.colors = o3d.utility.Vector3dVector(rgb)
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"open3d could not write {path}")
    return vmax
