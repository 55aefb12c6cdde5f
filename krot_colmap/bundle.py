"""Bundle adjustment with pycolmap, to refine a solved (or any) model.

Does what ``pycolmap.bundle_adjustment`` does (delete observations with
negative depth, add every registered image, fix the gauge with two camera
poses, solve with Ceres) but through ``create_default_bundle_adjuster``, which
returns Ceres' summary and leaves pycolmap's log level as it was set
(``pycolmap.bundle_adjustment`` resets it and always logs).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from typing import Any

import pycolmap

logger = logging.getLogger(__name__)

LOSSES = ("trivial", "soft_l1", "cauchy", "huber")


@dataclass(frozen=True, kw_only=True)
class BundleOptions:
    """Settings passed through to ``pycolmap.BundleAdjustmentOptions``.

    Attributes
    ----------
    refine_focal_length, refine_extra_params, refine_principal_point : which
        intrinsics Ceres may change (pycolmap's defaults: focal and extra
        parameters yes, principal point no).
    refine_rotations : False keeps every ``cam_from_world`` rotation fixed
        (``constant_rig_from_world_rotation``).
    max_iterations : Ceres' ``max_num_iterations``.
    loss : "trivial" (least squares), "soft_l1", "cauchy" or "huber".
    loss_scale : the robust loss's scale in pixels.
    threads : Ceres threads (-1: all cores).
    extra : further ``(dotted_name, value)`` settings of
        ``BundleAdjustmentOptions``, e.g. ``("ceres.solver_options.function_tolerance", "1e-8")``.
    """

    refine_focal_length: bool = True
    refine_extra_params: bool = True
    refine_principal_point: bool = False
    refine_rotations: bool = True
    max_iterations: int = 100
    loss: str = "trivial"
    loss_scale: float = 1.0
    threads: int = -1
    extra: tuple[tuple[str, str], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["extra"] = {k: v for k, v in self.extra}
        return d


def set_pycolmap_logging(verbose: bool) -> None:
    """pycolmap's (glog) messages: INFO when ``verbose``, else errors only."""
    pycolmap.logging.minloglevel = pycolmap.logging.INFO if verbose else pycolmap.logging.ERROR


def _convert(current: Any, value: str, name: str) -> Any:
    text = value.strip()
    if isinstance(current, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"--ba-option {name}: expected true or false, got {value!r}")
    members = getattr(type(current), "__members__", None)
    if members is not None:  # a pybind11 enum
        key = text.upper()
        if key not in members:
            raise ValueError(f"--ba-option {name}: choose one of {', '.join(members)}, got {value!r}")
        return members[key]
    try:
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
    except ValueError:
        raise ValueError(f"--ba-option {name}: expected a {type(current).__name__}, got {value!r}") from None
    if isinstance(current, str):
        return text
    raise ValueError(f"--ba-option {name}: cannot set a {type(current).__name__} from the command line")


def set_option(options: Any, dotted: str, value: str) -> None:
    """Set ``options.<dotted>`` from a string, converted to the current value's type.

    Raises
    ------
    ValueError
        For an unknown name or a value of the wrong type.
    """
    *path, leaf = dotted.strip().split(".")
    obj = options
    for part in path:
        if part.startswith("_") or not hasattr(obj, part):
            raise ValueError(f"--ba-option {dotted}: BundleAdjustmentOptions has no {part!r}")
        obj = getattr(obj, part)
    if leaf.startswith("_") or not hasattr(obj, leaf) or callable(getattr(obj, leaf)):
        raise ValueError(f"--ba-option {dotted}: BundleAdjustmentOptions has no setting {leaf!r}")
    setattr(obj, leaf, _convert(getattr(obj, leaf), value, dotted))


def pycolmap_options(opts: BundleOptions, verbose: bool = False) -> pycolmap.BundleAdjustmentOptions:
    """The ``pycolmap.BundleAdjustmentOptions`` for ``opts``."""
    if opts.loss not in LOSSES:
        raise ValueError(f"unknown bundle-adjustment loss {opts.loss!r}; choose one of {', '.join(LOSSES)}")
    if opts.max_iterations < 1:
        raise ValueError("--ba-max-iterations must be >= 1")
    if not opts.loss_scale > 0:
        raise ValueError("--ba-loss-scale must be > 0")
    o = pycolmap.BundleAdjustmentOptions()
    o.refine_focal_length = opts.refine_focal_length
    o.refine_extra_params = opts.refine_extra_params
    o.refine_principal_point = opts.refine_principal_point
    o.constant_rig_from_world_rotation = not opts.refine_rotations
    o.print_summary = verbose
    o.ceres.loss_function_type = pycolmap.LossFunctionType.__members__[opts.loss.upper()]
    o.ceres.loss_function_scale = float(opts.loss_scale)
    o.ceres.solver_options.max_num_iterations = int(opts.max_iterations)
    o.ceres.solver_options.num_threads = int(opts.threads)
    for name, value in opts.extra:
        set_option(o, name, value)
    return o


def bundle_adjust(
    rec: pycolmap.Reconstruction, opts: BundleOptions | None = None, verbose: bool = False
) -> tuple[pycolmap.Reconstruction, dict[str, Any]]:
    """Bundle-adjust a copy of ``rec`` (``rec`` is not changed).

    Returns
    -------
    (adjusted copy, info) : ``info`` has ``time_s``, ``observations_deleted``
        (negative depth, removed first), ``iterations``, ``initial_cost``,
        ``final_cost`` (Ceres' half sum of squared pixel residuals, after the
        loss), ``termination`` and ``usable``.
    """
    options = pycolmap_options(opts or BundleOptions(), verbose)
    out = pycolmap.Reconstruction(rec)
    tic = time.perf_counter()
    deleted = int(pycolmap.ObservationManager(out).filter_observations_with_negative_depth())
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in out.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    summary = pycolmap.create_default_bundle_adjuster(options, config, out).solve()
    ceres = summary.ceres_summary
    info = {
        "time_s": time.perf_counter() - tic,
        "observations_deleted": deleted,
        "iterations": int(ceres.num_successful_steps + ceres.num_unsuccessful_steps),
        "initial_cost": float(ceres.initial_cost),
        "final_cost": float(ceres.final_cost),
        "termination": str(summary.termination_type).split(".")[-1],
        "usable": bool(summary.is_solution_usable()),
    }
    logger.debug("bundle adjustment: %s", ceres.BriefReport())
    return out, info
