"""``solve`` end to end: read, extract, initialise, solve, align, write, report."""

from __future__ import annotations

import json
import logging
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .bundle import BundleOptions
from .colmap_io import (
    apply_solution,
    deregister_images,
    finite_model,
    load_model,
    write_model,
)
from .evaluate import error_stats, format_table
from .init import repair_depths
from .options import SolverOptions
from .output import atomic_folder, check_output
from .partition import align_by_part, initial_by_part, plan_parts, solve_by_part
from .solver import residuals

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SolveModelOptions:
    """What ``krot-colmap solve`` does around the solver.

    Attributes
    ----------
    solver : the solver's settings.
    init : "linear" (from rotations and observations only) or "input" (the
        input model's own translations and points).
    align : map the solution to the input's camera centres (scale + translation).
    text : write a text model instead of binary.
    overwrite : replace a non-empty output folder.
    keep_components : "largest" or "all" connected components of the
        image-point graph in the output (each is solved and aligned alone).
    images : folder of the photos: overlays of the worst images.
    num_overlays : how many images get an overlay.
    bundle_adjust : bundle-adjust the solved model (written to ``ba/``) and the
        input, with these settings; None: no bundle adjustment.
    extras : write report.html, compare.ply and the open3d comparison (and
        overlays / BA when asked); False: the model and report.json only.
    """

    solver: SolverOptions = field(default_factory=SolverOptions)
    init: str = "linear"
    align: bool = True
    text: bool = False
    overwrite: bool = False
    keep_components: str = "largest"
    images: str | None = None
    num_overlays: int = 4
    bundle_adjust: BundleOptions | None = None
    extras: bool = True


def _versions() -> dict[str, str]:
    import numba
    import pycolmap

    return {
        "krot_colmap": __version__,
        "pycolmap": pycolmap.__version__,
        "numpy": np.__version__,
        "numba": numba.__version__,
        "python": platform.python_version(),
    }


def solve_model(
    input_dir: str | Path,
    output_dir: str | Path,
    options: SolveModelOptions | None = None,
    progress=None,
    step=None,
) -> dict[str, Any]:
    """Re-solve translations and points of a COLMAP model; write model and report.

    Parameters
    ----------
    input_dir : COLMAP sparse model folder (binary or text), never modified.
    output_dir : folder to create (see :func:`krot_colmap.output.check_output`).
    options : settings.
    progress : optional ``progress(sweep, max_error)`` callback.
    step : optional ``step(name)`` callback, called as each step starts.

    Returns
    -------
    dict : the report, also written as ``output_dir/report.json``.
    """
    opts = options or SolveModelOptions()
    input_dir = Path(input_dir)
    output_dir = Path(output_dir)
    check_output(input_dir, output_dir, opts.overwrite)
    if opts.images is not None and not Path(opts.images).is_dir():
        raise ValueError(f"{opts.images}: no such images folder")
    step = step or (lambda name: None)
    step("reading")
    tic = time.perf_counter()
    rec, ex = load_model(input_dir)
    plan = plan_parts(ex, opts.keep_components)
    ex = plan.extracted
    p = ex.problem
    read_s = time.perf_counter() - tic
    norm = opts.solver.norm
    logger.info(
        "read %s: %d images, %d points, %d observations (%.2f s)",
        input_dir, p.n_images, p.n_points, p.n_obs, read_s,
    )  # fmt: skip
    before = error_stats(residuals(p, ex.t_model, ex.X_model, norm))
    if before["n_behind"]:
        logger.warning(
            "%d of %d observations lie behind their camera in the input model; translations and "
            "points are re-solved from the rotations and tracks alone", before["n_behind"], p.n_obs,
        )  # fmt: skip
    step("init")
    tic = time.perf_counter()
    if opts.init == "input":
        t0 = ex.t_model.copy()
        X0 = ex.X_model.copy()
        repair_depths(p, t0, X0)
    else:
        t0, X0 = initial_by_part(plan)
    init_s = time.perf_counter() - tic
    init_stats = error_stats(residuals(p, t0, X0, norm))
    logger.info("init (%s): max %.4f px (%.2f s)", opts.init, init_stats["max_px"] or 0, init_s)
    step("sweeps")
    result = solve_by_part(plan, t0, X0, opts.solver, progress=progress)
    t, X = result.t, result.X
    if not finite_model(t, X):
        raise RuntimeError("the solver produced non-finite values; nothing was written")
    if opts.align:
        t, X = align_by_part(plan, t, X)
    after = error_stats(residuals(p, t, X, norm))
    report: dict[str, Any] = {
        "input": str(input_dir),
        "output": str(output_dir),
        "before": before,
        "init": init_stats,
        "after": after,
        "solver": {
            "sweeps": result.sweeps,
            "joint_steps": result.joint_steps,
            "global_steps": result.global_steps,
            "fdm_steps": result.fdm_steps,
            "time_s": result.time_s,
            "init_time_s": init_s,
            "read_time_s": read_s,
            "certified": result.certified,
            "time_limited": result.time_limited,
            "stationarity": result.stationarity,
            "certificate_eps": opts.solver.cert_eps,
            "history": result.history,
        },
        "counts": {
            "images": p.n_images,
            "points": p.n_points,
            "observations": p.n_obs,
            "points_dropped": ex.n_points_dropped,
            "images_unused": ex.n_images_unused,
            "duplicate_observations": ex.n_duplicate_observations,
        },
        **plan.report,
        "options": {**asdict(opts), "solver": asdict(opts.solver)},
        "versions": _versions(),
    }
    out_rec = apply_solution(rec, p, t, X)
    deregister_images(out_rec, plan.dropped_image_ids)
    tic = time.perf_counter()
    with atomic_folder(output_dir) as tmp:
        step("writing the model")
        write_model(out_rec, tmp, text=opts.text)
        if opts.extras:
            from .model_report import solve_extras  # not needed by --json-only

            report.update(
                solve_extras(
                    tmp, rec, ex, t, X, out_rec, report, norm=norm, images=opts.images,
                    num_overlays=opts.num_overlays, bundle=opts.bundle_adjust, text=opts.text,
                    step=step,
                )
            )  # fmt: skip
        (tmp / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    logger.info("wrote %s (%.2f s)", output_dir, time.perf_counter() - tic)
    return report


def summary(report: dict[str, Any]) -> str:
    """The short table printed after a solve."""
    s = report["solver"]
    c = report["counts"]
    rows = [("before (input)", report["before"]), (f"init ({report['options']['init']})", report["init"]),
            ("after", report["after"])]  # fmt: skip
    ba = report.get("bundle_adjust")
    if ba:
        rows += [("BA from solved", ba["from_solved"]["after"]), ("BA from input", ba["from_input"]["after"])]
    table = format_table(rows)
    cert = (
        f"certified: stationary (min-norm {s['stationarity']:.2e}) on the pieces within "
        f"{100 * s['certificate_eps']:.3g} % of the max"
        if s["certified"]
        else f"NOT certified ({'stopped at the time limit; ' if s.get('time_limited') else ''}"
        f"stationarity {s['stationarity']:.2e})"
    )
    return (
        f"{c['images']} images, {c['points']} points, {c['observations']} observations"
        f" ({c['points_dropped']} points dropped)\n{table}\n"
        f"{s['global_steps']} global steps + {s['sweeps']} sweeps + {s['joint_steps']} joint steps"
        f" in {s['time_s']:.2f} s"
        f" (init {s['init_time_s']:.2f} s); {cert}"
        + _compare_line(report.get("compare"))
    )


def _compare_line(c: dict[str, Any] | None) -> str:
    if not c or "error" in c:
        return ""
    p, cam = c["points"], c["cameras"]
    return (
        f"\nvs input after a similarity: points RMSE {p['rmse']:.4g} ({100 * p['rmse_rel']:.3g} % of"
        f" the extent), cameras RMSE {cam['rmse']:.4g} ({100 * cam['rmse_rel']:.3g} %)"
    )
