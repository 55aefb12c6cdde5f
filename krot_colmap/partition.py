"""Split a model's problem into what can be solved: degenerate parts out, components apart.

:func:`plan_parts` leaves out weakly determined images and points
(:mod:`krot_colmap.degenerate`) and finds the connected components of what is
left (:mod:`krot_colmap.components`); the ``*_by_part`` functions initialise,
solve and align each kept component on its own, and reduce to exactly the
single-problem calls when there is one component.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .align import apply_scale_translation, camera_centers, fit_scale_translation
from .colmap_io import Extracted
from .components import component_labels
from .degenerate import find_degenerate
from .init import initial_solution
from .problem import Problem, subproblem
from .solver import SolveResult, residuals, solve

logger = logging.getLogger(__name__)

KEEP_CHOICES = ("largest", "all")


@dataclass(frozen=True)
class Plan:
    """What is solved and written.

    Attributes
    ----------
    extracted : the problem to solve (kept images and points only), with the
        input's translations and points for them.
    image_part : (n_images,) int64 component of each image of ``extracted``.
    point_part : (n_points,) int64 component of each point of ``extracted``.
    dropped_image_ids : registered images left out (weak, or in a component
        that is not kept): de-registered in the output.
    report : the ``components`` and ``degenerate`` sections of the report.
    """

    extracted: Extracted
    image_part: np.ndarray
    point_part: np.ndarray
    dropped_image_ids: np.ndarray
    report: dict[str, Any]

    @property
    def n_parts(self) -> int:
        return int(self.image_part.max()) + 1


def _restrict(ex: Extracted, keep_image: np.ndarray, keep_point: np.ndarray) -> Extracted:
    return replace(
        ex,
        problem=subproblem(ex.problem, keep_image, keep_point),
        t_model=ex.t_model[keep_image],
        X_model=ex.X_model[keep_point],
    )


def plan_parts(ex: Extracted, keep: str = "largest") -> Plan:
    """Leave out degenerate images and points; find and choose the components.

    Parameters
    ----------
    ex : the model's whole problem.
    keep : "largest" (the component with the most observations) or "all".
    """
    if keep not in KEEP_CHOICES:
        raise ValueError(f"--keep-components must be one of {', '.join(KEEP_CHOICES)}")
    p = ex.problem
    deg = find_degenerate(p)
    if deg.keep_image.sum() < 2 or not deg.keep_point.any():
        raise ValueError(
            f"nothing is left to solve: {deg.n_weak_images} of {p.n_images} images see fewer "
            f"than 2 determined points and {deg.n_parallel_points} of {p.n_points} points have "
            "(nearly) parallel rays"
        )
    core = _restrict(ex, deg.keep_image, deg.keep_point) if deg.any else ex
    image_part, point_part = component_labels(core.problem)
    n_parts = int(image_part.max()) + 1
    cp = core.problem
    sizes = []
    for c in range(n_parts):
        sizes.append({
            "images": int((image_part == c).sum()),
            "points": int((point_part == c).sum()),
            "observations": int((image_part[cp.obs_image] == c).sum()),
            "kept": bool(keep == "all" or c == 0),
        })  # fmt: skip
    dropped = [p.image_ids[~deg.keep_image]]
    if n_parts > 1 and keep == "largest":
        dropped.append(cp.image_ids[image_part != 0])
        keep_img, keep_pt = image_part == 0, point_part == 0
        core = _restrict(core, keep_img, keep_pt)
        image_part, point_part = image_part[keep_img], point_part[keep_pt]
    small = [s for s in sizes if s["images"] < 2]
    if small and keep == "all":
        raise ValueError(
            "a component has fewer than 2 images"
        )  # cannot happen: images need 2 points
    report = {
        "components": {"count": n_parts, "keep": keep, "parts": sizes},
        "degenerate": {
            "weak_images": deg.n_weak_images,
            "weak_image_ids": [int(i) for i in p.image_ids[~deg.keep_image]],
            "parallel_points": deg.n_parallel_points,
            "unsupported_points": deg.n_unsupported_points,
            "min_parallax_px": float(deg.parallax_px.min()) if deg.parallax_px.size else None,
        },
    }
    if n_parts > 1:
        logger.warning(
            "the image-point graph has %d connected components (images: %s): their relative "
            "scale and position are not determined; %s",
            n_parts, ", ".join(str(s["images"]) for s in sizes),
            "each is solved and aligned to the input separately" if keep == "all"
            else "only the largest is kept (--keep-components all keeps every one)",
        )  # fmt: skip
    if deg.any:
        logger.warning(
            "left out of the solve and the output: %d images that see fewer than 2 determined "
            "points, %d points with (nearly) parallel rays, %d points seen by fewer than 2 kept images",
            deg.n_weak_images, deg.n_parallel_points, deg.n_unsupported_points,
        )  # fmt: skip
    return Plan(core, image_part, point_part, np.concatenate(dropped).astype(np.int64), report)


def _parts(plan: Plan) -> list[tuple[np.ndarray, np.ndarray, Problem]]:
    p = plan.extracted.problem
    out = []
    for c in range(plan.n_parts):
        ki, kp = plan.image_part == c, plan.point_part == c
        out.append((ki, kp, subproblem(p, ki, kp)))
    return out


def initial_by_part(plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """:func:`initial_solution` of every component, in the plan's indexing."""
    p = plan.extracted.problem
    if plan.n_parts == 1:
        return initial_solution(p)
    t = np.zeros((p.n_images, 3))
    X = np.zeros((p.n_points, 3))
    for ki, kp, sub in _parts(plan):
        t[ki], X[kp] = initial_solution(sub)
    return t, X


def solve_by_part(plan: Plan, t0, X0, options, progress=None) -> SolveResult:
    """:func:`solve` on every component; counts add up, the max is over all."""
    p = plan.extracted.problem
    if plan.n_parts == 1:
        return solve(p, t0, X0, options, progress=progress)
    t = np.zeros((p.n_images, 3))
    X = np.zeros((p.n_points, 3))
    results = []
    for ki, kp, sub in _parts(plan):
        r = solve(sub, t0[ki], X0[kp], options, progress=progress)
        t[ki], X[kp] = r.t, r.X
        results.append(r)
    return SolveResult(
        t=t, X=X, errors=residuals(p, t, X, options.norm), history=results[0].history,
        sweeps=max(r.sweeps for r in results), joint_steps=sum(r.joint_steps for r in results),
        global_steps=sum(r.global_steps for r in results),
        certified=all(r.certified for r in results),
        stationarity=max(r.stationarity for r in results),
        time_s=sum(r.time_s for r in results), fdm_steps=sum(r.fdm_steps for r in results),
        time_limited=any(r.time_limited for r in results),
    )  # fmt: skip


def align_by_part(plan: Plan, t: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale and shift every component onto the input's camera centres separately."""
    p = plan.extracted.problem
    t_model = plan.extracted.t_model
    if plan.n_parts == 1:
        s, d = fit_scale_translation(camera_centers(p.R, t), camera_centers(p.R, t_model))
        return apply_scale_translation(p.R, t, X, s, d)
    t, X = t.copy(), X.copy()
    for ki, kp, _ in _parts(plan):
        R = p.R[ki]
        s, d = fit_scale_translation(camera_centers(R, t[ki]), camera_centers(R, t_model[ki]))
        t[ki], X[kp] = apply_scale_translation(R, t[ki], X[kp], s, d)
    return t, X
