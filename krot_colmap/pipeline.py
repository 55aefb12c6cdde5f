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
from .align import apply_scale_translation, camera_centers, fit_scale_translation
from .colmap_io import apply_solution, extract, finite_model, read_model, write_model
from .evaluate import error_stats, format_table
from .init import initial_solution, repair_depths
from .options import SolverOptions
from .output import atomic_folder, check_output
from .solver import residuals, solve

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
    """

    solver: SolverOptions = field(default_factory=SolverOptions)
    init: str = "linear"
    align: bool = True
    text: bool = False
    overwrite: bool = False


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
) -> dict[str, Any]:
    """Re-solve translations and points of a COLMAP model; write model and report.

    Parameters
    ----------
    input_dir : COLMAP sparse model folder (binary or text), never modified.
    output_dir : folder to create (see :func:`krot_colmap.output.check_output`).
    options : settings.
    progress : optional ``progress(sweep, max_error)`` callback.

    Returns
    -------
    dict : the report, also written as ``output_dir/report.json``.
    """
    opts = options or SolveModelOptions()
    input_dir = Path(input_dir)
    output_dir = Path(output_dir)
    check_output(input_dir, output_dir, opts.overwrite)
    tic = time.perf_counter()
    rec = read_model(input_dir)
    ex = extract(rec)
    p = ex.problem
    read_s = time.perf_counter() - tic
    norm = opts.solver.norm
    logger.info(
        "read %s: %d images, %d points, %d observations (%.2f s)",
        input_dir, p.n_images, p.n_points, p.n_obs, read_s,
    )  # fmt: skip
    before = error_stats(residuals(p, ex.t_model, ex.X_model, norm))
    tic = time.perf_counter()
    if opts.init == "input":
        t0 = ex.t_model.copy()
        X0 = ex.X_model.copy()
        repair_depths(p, t0, X0)
    else:
        t0, X0 = initial_solution(p)
    init_s = time.perf_counter() - tic
    init_stats = error_stats(residuals(p, t0, X0, norm))
    logger.info("init (%s): max %.4f px (%.2f s)", opts.init, init_stats["max_px"] or 0, init_s)
    result = solve(p, t0, X0, opts.solver, progress=progress)
    t, X = result.t, result.X
    if not finite_model(t, X):
        raise RuntimeError("the solver produced non-finite values; nothing was written")
    if opts.align:
        s, d = fit_scale_translation(camera_centers(p.R, t), camera_centers(p.R, ex.t_model))
        t, X = apply_scale_translation(p.R, t, X, s, d)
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
            "fdm_steps": result.fdm_steps,
            "time_s": result.time_s,
            "init_time_s": init_s,
            "read_time_s": read_s,
            "certified": result.certified,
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
        },
        "options": {**asdict(opts), "solver": asdict(opts.solver)},
        "versions": _versions(),
    }
    out_rec = apply_solution(rec, p, t, X)
    tic = time.perf_counter()
    with atomic_folder(output_dir) as tmp:
        write_model(out_rec, tmp, text=opts.text)
        (tmp / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    logger.info("wrote %s (%.2f s)", output_dir, time.perf_counter() - tic)
    return report


def summary(report: dict[str, Any]) -> str:
    """The short table printed after a solve."""
    s = report["solver"]
    c = report["counts"]
    table = format_table(
        [("before (input)", report["before"]), (f"init ({report['options']['init']})", report["init"]),
         ("after", report["after"])]
    )  # fmt: skip
    cert = (
        f"certified: stationary (min-norm {s['stationarity']:.2e}) on the pieces within "
        f"{100 * s['certificate_eps']:.3g} % of the max"
        if s["certified"]
        else f"NOT certified (stationarity {s['stationarity']:.2e})"
    )
    return (
        f"{c['images']} images, {c['points']} points, {c['observations']} observations"
        f" ({c['points_dropped']} points dropped)\n{table}\n"
        f"{s['sweeps']} sweeps + {s['joint_steps']} joint steps in {s['time_s']:.2f} s"
        f" (init {s['init_time_s']:.2f} s); {cert}"
    )
