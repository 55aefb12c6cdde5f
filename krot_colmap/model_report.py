"""Reports on COLMAP models: statistics, comparisons, and the files around them.

- :func:`model_stats`: error statistics of a model under the solver's residual
  (overall, per image, per track length, points behind cameras);
- :func:`report_model`: the ``krot-colmap report`` command;
- :func:`solve_extras`: what ``krot-colmap solve`` writes besides the model and
  ``report.json`` (``report.html``, ``compare.ply``, overlays, ``ba/``).

pycolmap, open3d and cv2 stay behind :mod:`colmap_io`, :mod:`bundle`,
:mod:`compare` and :mod:`overlays`; :mod:`html_report` draws its plots as SVG.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .align import camera_centers
from .colmap_io import Extracted, extract, load_model, write_model
from .evaluate import error_stats, format_table
from .problem import Problem
from .solver import residuals

logger = logging.getLogger(__name__)

TRACK_BUCKETS = ((2, 2), (3, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 8), (9, 9), (10, 10),
                 (11, 15), (16, 20), (21, 30), (31, 50), (51, 100), (101, None))  # fmt: skip
NUM_OVERLAYS = 4
Step = Callable[[str], None]


@dataclass
class Solution:
    """A model in the solver's terms: rotations and tracks plus translations and points.

    Attributes
    ----------
    problem : rotations, intrinsics and tracks.
    t : (n_images, 3) translations of ``cam_from_world``.
    X : (n_points, 3) points.
    """

    problem: Problem
    t: np.ndarray
    X: np.ndarray

    def errors(self, norm: str = "2") -> np.ndarray:
        """(n_obs,) errors in pixels, ``inf`` behind a camera."""
        return residuals(self.problem, self.t, self.X, norm)

    @property
    def centers(self) -> np.ndarray:
        """(n_images, 3) camera centres."""
        return camera_centers(self.problem.R, self.t)

    @property
    def up(self) -> np.ndarray:
        """(3,) mean of the cameras' up directions (image -y) in the world."""
        return -self.problem.R[:, 1, :].mean(axis=0)


def solution_of(ex: Extracted) -> Solution:
    """The model's own translations and points as a :class:`Solution`."""
    return Solution(ex.problem, ex.t_model, ex.X_model)


def per_image_stats(problem: Problem, errors: np.ndarray) -> dict[str, np.ndarray]:
    """Per image: ``image_id``, ``n_observations``, ``max_px``, ``mean_px``, ``n_behind``.

    Each value is an (n_images,) array; ``max_px``/``mean_px`` are NaN for an image
    whose observations are all behind it.
    """
    n_img = problem.n_images
    img = problem.obs_image
    front = np.isfinite(errors)
    n = np.bincount(img, minlength=n_img)
    n_front = np.bincount(img[front], minlength=n_img)
    total = np.bincount(img[front], weights=errors[front], minlength=n_img)
    mx = np.full(n_img, -np.inf)
    np.maximum.at(mx, img[front], errors[front])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n_front > 0, total / np.maximum(n_front, 1), np.nan)
    mx[n_front == 0] = np.nan
    return {
        "image_id": problem.image_ids.copy(),
        "n_observations": n,
        "max_px": mx,
        "mean_px": mean,
        "n_behind": n - n_front,
    }


def track_lengths(problem: Problem) -> np.ndarray:
    """(n_points,) number of observations of each point."""
    return np.diff(problem.pt_ptr)


def per_track_length_stats(problem: Problem, errors: np.ndarray) -> list[dict[str, Any]]:
    """Error statistics of the observations of points with a given track length.

    Returns one dict per non-empty bucket of :data:`TRACK_BUCKETS`: ``track_length``
    (a label such as ``"4"`` or ``"11-15"``), ``n_points`` and the keys of
    :func:`krot_colmap.evaluate.error_stats`.
    """
    tl = track_lengths(problem)
    obs_tl = tl[problem.obs_point]
    rows = []
    for lo, hi in TRACK_BUCKETS:
        top = np.inf if hi is None else hi
        sel_pts = (tl >= lo) & (tl <= top)
        if not sel_pts.any():
            continue
        label = str(lo) if hi == lo else f"{lo}+" if hi is None else f"{lo}-{hi}"
        sel = (obs_tl >= lo) & (obs_tl <= top)
        rows.append({"track_length": label, "n_points": int(sel_pts.sum()), **error_stats(errors[sel])})
    return rows


def _jsonable(stats: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    keys = list(stats)
    out = []
    for k in range(len(stats[keys[0]])):
        row = {}
        for key in keys:
            v = stats[key][k]
            row[key] = int(v) if np.issubdtype(type(v), np.integer) else (float(v) if np.isfinite(v) else None)
        out.append(row)
    return out


def model_stats(sol: Solution, norm: str = "2") -> dict[str, Any]:
    """Error statistics of a model under the solver's residual.

    Returns
    -------
    dict : ``overall`` (:func:`error_stats`), ``per_image`` (list of
    :func:`per_image_stats` rows), ``per_track_length``, ``points_behind``
    (points with an observation behind its camera).
    """
    e = sol.errors(norm)
    behind = ~np.isfinite(e)
    return {
        "overall": error_stats(e),
        "per_image": _jsonable(per_image_stats(sol.problem, e)),
        "per_track_length": per_track_length_stats(sol.problem, e),
        "points_behind": int(np.unique(sol.problem.obs_point[behind]).size),
    }


# ----------------------------------------------------------------------------- comparison


def matched(sol: Solution, ref: Solution) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points matched by ``point3D_id`` and camera centres matched by ``image_id``.

    Returns
    -------
    (points, ref_points, centers, ref_centers) : (n, 3), (n, 3), (m, 3), (m, 3).
    """
    _, a, b = np.intersect1d(sol.problem.point3D_ids, ref.problem.point3D_ids, return_indices=True)
    _, ca, cb = np.intersect1d(sol.problem.image_ids, ref.problem.image_ids, return_indices=True)
    return sol.X[a], ref.X[b], sol.centers[ca], ref.centers[cb]


def compare_solutions(sol: Solution, ref: Solution):
    """:func:`krot_colmap.compare.compare` of ``sol`` against ``ref``; (comparison, ref points)."""
    from .compare import compare

    pts, ref_pts, ctr, ref_ctr = matched(sol, ref)
    return compare(pts, ref_pts, ctr, ref_ctr), ref_pts


def _compare_or_error(sol: Solution, ref: Solution) -> dict[str, Any]:
    try:
        return compare_solutions(sol, ref)[0].summary
    except ValueError as exc:
        logger.warning("comparison skipped: %s", exc)
        return {"error": str(exc)}


def _write_compare(folder: Path, sol: Solution, ref: Solution) -> tuple[dict[str, Any], Any]:
    """Compare, write ``compare.ply``; (summary, comparison or None)."""
    from .compare import write_comparison_ply

    try:
        cmp, ref_pts = compare_solutions(sol, ref)
    except ValueError as exc:
        logger.warning("comparison skipped: %s", exc)
        return {"error": str(exc)}, None
    vmax = write_comparison_ply(folder / "compare.ply", cmp, ref_pts)
    return {**cmp.summary, "ply": "compare.ply", "ply_color_max": vmax}, cmp


# ----------------------------------------------------------------------------- overlays


def _image_obs(problem: Problem, image_id: int) -> tuple[int, np.ndarray]:
    found = np.flatnonzero(problem.image_ids == image_id)
    if found.size == 0:
        return -1, np.zeros(0, dtype=np.int64)
    j = int(found[0])
    return j, problem.cam_obs[problem.cam_ptr[j] : problem.cam_ptr[j + 1]]


def _pixels(camera, cam_points: np.ndarray) -> np.ndarray:
    """(n, 2) pixels of camera-frame points (n, 3); NaN where the depth is not positive."""
    out = np.full((cam_points.shape[0], 2), np.nan)
    ok = cam_points[:, 2] > 0
    if ok.any():
        xy = camera.img_from_cam(np.ascontiguousarray(cam_points[ok]), check_cheirality=False)
        out[ok] = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return out


def image_overlay(image_id: int, rec, sol: Solution, sets: list[tuple[str, Any, Solution]]):
    """The :class:`krot_colmap.overlays.Overlay` of one image.

    Parameters
    ----------
    image_id : the image.
    rec, sol : the model whose keypoints are drawn (``camera.img_from_cam`` of
        its normalised observations: the keypoints as the solver sees them).
    sets : (label, reconstruction, solution) whose reprojections of the same
        observations (matched by ``point3D_id``) are drawn.
    """
    from .overlays import Overlay

    p = sol.problem
    _, obs = _image_obs(p, image_id)
    image = rec.images[image_id]
    camera = rec.cameras[image.camera_id]
    uv1 = np.c_[p.uv[obs], np.ones(obs.size)]
    observed = _pixels(camera, uv1)
    pids = p.point3D_ids[p.obs_point[obs]]
    ov = Overlay(image_id=int(image_id), name=image.name, observed=observed)
    for label, rec_s, sol_s in sets:
        js, obs_s = _image_obs(sol_s.problem, image_id)
        xy = np.full((obs.size, 2), np.nan)
        if js >= 0:
            ps = sol_s.problem
            k_s = ps.obs_point[obs_s]
            where = {int(pid): int(k) for pid, k in zip(ps.point3D_ids[k_s], k_s, strict=True)}
            hit = np.array([int(pid) in where for pid in pids], dtype=bool)
            k = np.array([where[int(pid)] for pid in pids[hit]], dtype=np.int64)
            a = np.einsum("ij,nj->ni", ps.R[js], sol_s.X[k]) + sol_s.t[js]
            cam = rec_s.cameras[rec_s.images[image_id].camera_id]
            xy[hit] = _pixels(cam, a)
        ov.reprojections.append((label, xy))
    return ov


def worst_images(sol: Solution, errors: np.ndarray, count: int) -> list[int]:
    """``image_id`` of the ``count`` images with the largest max error (behind = worst)."""
    mx = np.full(sol.problem.n_images, -np.inf)
    e = np.where(np.isfinite(errors), errors, np.finfo(float).max)
    np.maximum.at(mx, sol.problem.obs_image, e)
    order = np.argsort(-mx, kind="stable")[: max(0, count)]
    return [int(sol.problem.image_ids[j]) for j in order]


def _overlays(folder: Path, images: str | Path, ids: list[int], rec, sol, sets) -> list[dict]:
    from .overlays import write_overlays

    ovs = [image_overlay(i, rec, sol, sets) for i in ids]
    written = write_overlays(ovs, images, folder / "overlays")
    for w in written:
        w["file"] = f"overlays/{w['file']}"
    if ids and not written:
        logger.warning("no overlay written: none of the worst images was found in %s", images)
    return written


# ----------------------------------------------------------------------------- html pieces


def _per_image_table(rec, named: list[tuple[str, Solution, np.ndarray]]) -> tuple[list[str], list[list]]:
    base = per_image_stats(named[0][1].problem, named[0][2])
    cols = {name: per_image_stats(s.problem, e) for name, s, e in named}
    head = ["image_id", "name", "observations"]
    for name in cols:
        head += [f"{name} max", f"{name} mean"]
    rows = []
    for k, image_id in enumerate(base["image_id"].tolist()):
        row: list[Any] = [image_id, rec.images[image_id].name, int(base["n_observations"][k])]
        for st in cols.values():
            idx = np.flatnonzero(st["image_id"] == image_id)
            row += [float(st["max_px"][idx[0]]), float(st["mean_px"][idx[0]])] if idx.size else [None, None]
        rows.append(row)
    return head, rows


def _track_table(named: list[tuple[str, Solution, np.ndarray]]) -> tuple[list[str], list[list]]:
    per = {name: {r["track_length"]: r for r in per_track_length_stats(s.problem, e)} for name, s, e in named}
    first = next(iter(per.values()))
    head = ["track length", "points", "observations"]
    for name in per:
        head += [f"{name} max", f"{name} mean"]
    rows = []
    for label, r0 in first.items():
        row: list[Any] = [label, r0["n_points"], r0["n_observations"]]
        for rows_of in per.values():
            r = rows_of.get(label)
            row += [r["max_px"], r["mean_px"]] if r else [None, None]
        rows.append(row)
    return head, rows


def _views(cmp, ref: Solution, labels: tuple[str, str]):
    from .html_report import Views

    return Views(ref_points=ref.X, points=cmp.aligned_points, ref_centers=ref.centers,
                 centers=cmp.aligned_centers, up=ref.up, labels=labels)  # fmt: skip


def _write_html(folder: Path, page) -> None:
    from .html_report import render

    (folder / "report.html").write_text(render(page), encoding="utf-8")


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.3g} %"


def _geometry_line(name: str, c: dict[str, Any]) -> str:
    if "error" in c:
        return f"{name}: not compared ({c['error']})"
    p, cam = c["points"], c["cameras"]
    return (
        f"{name}: points RMSE {p['rmse']:.4g} ({_pct(p['rmse_rel'])} of the extent), "
        f"cameras RMSE {cam.get('rmse', float('nan')):.4g} ({_pct(cam.get('rmse_rel'))}), "
        f"Chamfer {c['chamfer']['chamfer']:.4g} ({_pct(c['chamfer']['chamfer_rel'])})"
    )


# ----------------------------------------------------------------------------- solve


def _bundle_adjust(rec, start_stats, ref: Solution, opts, norm, step, label):
    from .bundle import bundle_adjust

    if step:
        step(f"bundle adjustment ({label})")
    ba_rec, info = bundle_adjust(rec, opts, verbose=logger.isEnabledFor(logging.DEBUG))
    ba_sol = solution_of(extract(ba_rec))
    stats = error_stats(ba_sol.errors(norm))
    logger.info(
        "bundle adjustment from %s: max %.4f px, mean %.4f px (%.2f s)",
        label, stats["max_px"] or 0, stats["mean_px"] or 0, info["time_s"],
    )  # fmt: skip
    entry = {"before": start_stats, "after": stats, **info, "compare": _compare_or_error(ba_sol, ref)}
    return ba_rec, ba_sol, entry


def solve_extras(
    folder: Path,
    rec,
    ex: Extracted,
    t: np.ndarray,
    X: np.ndarray,
    out_rec,
    report: dict[str, Any],
    *,
    norm: str = "2",
    images: str | Path | None = None,
    num_overlays: int = NUM_OVERLAYS,
    bundle=None,
    text: bool = False,
    step: Step | None = None,
) -> dict[str, Any]:
    """Write what ``solve`` writes besides the model and ``report.json``.

    Parameters
    ----------
    folder : the (temporary) output folder.
    rec, ex : the input reconstruction and its extraction (never modified).
    t, X : (n_images, 3), (n_points, 3) the solution, in the input's frame.
    out_rec : the solved reconstruction (as written).
    report : the report so far (``before``, ``after``, ``solver``).
    images : folder of the photos, for overlays of the worst images.
    bundle : :class:`krot_colmap.bundle.BundleOptions` to bundle-adjust the
        solved model (written to ``ba/``) and, for comparison, the input.
    text : write ``ba/`` as a text model.
    step : called with the name of each step as it starts.

    Returns
    -------
    dict : report keys ``compare``, ``files`` and, when asked for,
    ``bundle_adjust`` and ``overlays``.
    """
    p = ex.problem
    original = solution_of(ex)
    solved = Solution(p, t, X)
    e_before, e_after = original.errors(norm), solved.errors(norm)
    if step:
        step("comparing with open3d")
    summary, cmp = _write_compare(folder, solved, original)
    extras: dict[str, Any] = {"compare": summary}
    files = ["report.html"] + (["compare.ply"] if cmp is not None else [])
    stages = [("before (input)", report["before"]), (f"init ({report['options']['init']})", report["init"]),
              ("after (solved)", report["after"])]  # fmt: skip
    comparisons = [("solved vs input", summary)] if cmp is not None else []
    headline = [
        f"max error {_num(report['before']['max_px'])} px (input) -> {_num(report['after']['max_px'])} px"
        f" (solved, {'certified optimum' if report['solver']['certified'] else 'NOT certified'})",
        f"mean error {_num(report['before']['mean_px'])} px -> {_num(report['after']['mean_px'])} px;"
        f" behind cameras {report['before']['n_behind']} -> {report['after']['n_behind']}",
        _geometry_line("solved vs input", summary),
    ]
    if bundle is not None:
        ba_rec, ba_sol, from_solved = _bundle_adjust(out_rec, report["after"], original, bundle, norm, step, "solved")
        ba0_rec, ba0_sol, from_input = _bundle_adjust(rec, report["before"], original, bundle, norm, step, "input")
        from_solved["output"] = "ba"
        from_solved["compare_to_ba_from_input"] = _compare_or_error(ba_sol, ba0_sol)
        if step:
            step("writing ba/")
        (folder / "ba").mkdir()
        write_model(ba_rec, folder / "ba", text=text)
        extras["bundle_adjust"] = {
            "options": bundle.as_dict(),
            "from_solved": from_solved,
            "from_input": from_input,
        }
        stages += [("BA from solved", from_solved["after"]), ("BA from input", from_input["after"])]
        for name, c in (("BA(solved) vs input", from_solved["compare"]),
                        ("BA(input) vs input", from_input["compare"]),
                        ("BA(solved) vs BA(input)", from_solved["compare_to_ba_from_input"])):  # fmt: skip
            if "error" not in c:
                comparisons.append((name, c))
        a, b = from_solved["after"], from_input["after"]
        headline.append(
            f"bundle adjustment from the solved start: max {_num(a['max_px'])} px, mean {_num(a['mean_px'])} px;"
            f" from the input: max {_num(b['max_px'])} px, mean {_num(b['mean_px'])} px"
        )
        headline.append(_geometry_line("BA(solved) vs BA(input)", from_solved["compare_to_ba_from_input"]))
        files.append("ba/")
    written: list[dict] = []
    if images is not None:
        if step:
            step("drawing overlays")
        ids = worst_images(solved, e_after, num_overlays)
        sets = [("input (before)", rec, original), ("solved (after)", out_rec, solved)]
        written = _overlays(folder, images, ids, rec, original, sets)
        extras["overlays"] = written
        files += [w["file"] for w in written]
    if step:
        step("writing report.html")
    from .html_report import Page

    named = [("before", original, e_before), ("after", solved, e_after)]
    certified = report["solver"]["certified"]
    page = Page(
        title=f"krot-colmap solve: {Path(report['input']).name}",
        headline=headline,
        stages=stages,
        errors={"before (input)": e_before, "after (solved)": e_after},
        per_image={"before (input)": (p.image_ids, per_image_stats(p, e_before)["max_px"]),
                   "after (solved)": (p.image_ids, per_image_stats(p, e_after)["max_px"])},  # fmt: skip
        history=report["solver"]["history"],
        global_steps=report["solver"].get("global_steps", 0),
        optimum=(report["after"]["max_px"], "certified optimum" if certified else "final max (not certified)"),
        views=_views(cmp, original, ("original", "solved")) if cmp is not None else None,
        comparisons=comparisons,
        tables=[("Per image", *_per_image_table(rec, named)), ("Per track length", *_track_table(named))],
        images=[(f"overlay of image {w['image_id']} ({w['name']}), vectors x{w['magnification']}", w["file"])
                for w in written] + ([("compare.ply: original grey, solved coloured by distance", "compare.ply")]
                                     if cmp is not None else []),  # fmt: skip
        notes=[f"input {report['input']}; {report['counts']['images']} images, "
               f"{report['counts']['points']} points, {report['counts']['observations']} observations; "
               f"errors in the solver's residual (norm {norm}), undistorted pixels."],  # fmt: skip
    )
    _write_html(folder, page)
    extras["files"] = files
    return extras


# ----------------------------------------------------------------------------- report


def report_model(
    model: str | Path,
    reference: str | Path | None = None,
    images: str | Path | None = None,
    out: str | Path | None = None,
    *,
    norm: str = "2",
    num_overlays: int = NUM_OVERLAYS,
    overwrite: bool = False,
    step: Step | None = None,
) -> dict[str, Any]:
    """``krot-colmap report``: statistics of ``model``, optionally against ``reference``.

    Parameters
    ----------
    model : COLMAP model folder.
    reference : a second model of the same scene (same ``point3D_id`` and
        ``image_id``), compared with open3d.
    images : photos folder, for overlays of the worst images (needs ``out``).
    out : folder to write ``report.json``, ``report.html``, ``compare.ply`` and
        overlays into; nothing is written without it.

    Returns
    -------
    dict : ``model``, ``stats`` (:func:`model_stats`), ``counts`` and, with a
    reference, ``reference``, ``reference_stats`` and ``compare``.
    """
    from .output import atomic_folder, check_output

    if images is not None and out is None:
        raise ValueError("--images needs --out (the folder the overlays are written to)")
    if images is not None and not Path(images).is_dir():
        raise ValueError(f"{images}: no such images folder")
    if out is not None:
        check_output(Path(model), Path(out), overwrite)
        if reference is not None:
            check_output(Path(reference), Path(out), overwrite)
    if step:
        step("reading")
    rec, ex = load_model(model)
    sol = solution_of(ex)
    if step:
        step("statistics")
    result: dict[str, Any] = {
        "model": str(model),
        "norm": norm,
        "stats": model_stats(sol, norm),
        "counts": {"images": ex.problem.n_images, "points": ex.problem.n_points,
                   "observations": ex.problem.n_obs, "points_dropped": ex.n_points_dropped,
                   "images_unused": ex.n_images_unused},  # fmt: skip
    }
    ref_rec = ref = None
    if reference is not None:
        if step:
            step("reading the reference")
        ref_rec, ref_ex = load_model(reference)
        ref = solution_of(ref_ex)
        result["reference"] = str(reference)
        result["reference_stats"] = model_stats(ref, norm)
    if out is None:
        if ref is not None:
            if step:
                step("comparing with open3d")
            result["compare"] = _compare_or_error(sol, ref)
        return result
    with atomic_folder(Path(out)) as tmp:
        cmp = None
        if ref is not None:
            if step:
                step("comparing with open3d")
            result["compare"], cmp = _write_compare(tmp, sol, ref)
        written: list[dict] = []
        if images is not None:
            if step:
                step("drawing overlays")
            ids = worst_images(sol, sol.errors(norm), num_overlays)
            sets = ([("reference", ref_rec, ref)] if ref is not None else []) + [("model", rec, sol)]
            written = _overlays(tmp, images, ids, rec, sol, sets)
            result["overlays"] = written
        if step:
            step("writing report.html")
        _write_html(tmp, _report_page(result, rec, sol, ref, cmp, written, norm))
        (tmp / "report.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _report_page(result, rec, sol: Solution, ref: Solution | None, cmp, written, norm):
    from .html_report import Page

    e = sol.errors(norm)
    named = [("model", sol, e)]
    errors = {"model": e}
    stages = [("model", result["stats"]["overall"])]
    if ref is not None:
        e_ref = ref.errors(norm)
        named.insert(0, ("reference", ref, e_ref))
        errors = {"reference": e_ref, "model": e}
        stages.insert(0, ("reference", result["reference_stats"]["overall"]))
    s = result["stats"]["overall"]
    headline = [
        f"max {_num(s['max_px'])} px, mean {_num(s['mean_px'])} px, median {_num(s['median_px'])} px over "
        f"{s['n_observations']} observations; {s['n_behind']} behind cameras "
        f"({result['stats']['points_behind']} points)"
    ]
    comparisons = []
    if ref is not None and "error" not in result.get("compare", {"error": ""}):
        comparisons = [("model vs reference", result["compare"])]
        headline.append(_geometry_line("model vs reference", result["compare"]))
    per_image = {name: (sl.problem.image_ids, per_image_stats(sl.problem, err)["max_px"])
                 for name, sl, err in named}  # fmt: skip
    return Page(
        title=f"krot-colmap report: {Path(result['model']).name}",
        headline=headline,
        stages=stages,
        errors=errors,
        per_image=per_image,
        views=_views(cmp, ref, ("reference", "model")) if cmp is not None and ref is not None else None,
        comparisons=comparisons,
        tables=[("Per image", *_per_image_table(rec, list(reversed(named)))),
                ("Per track length", *_track_table(list(reversed(named))))],  # fmt: skip
        images=[(f"overlay of image {w['image_id']} ({w['name']}), vectors x{w['magnification']}", w["file"])
                for w in written] + ([("compare.ply: reference grey, model coloured by distance", "compare.ply")]
                                     if cmp is not None else []),  # fmt: skip
        notes=[f"model {result['model']}; errors in the solver's residual (norm {norm}), undistorted pixels."],
    )


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


def format_report(result: dict[str, Any], max_images: int = 30) -> str:
    """The text printed by ``krot-colmap report``."""
    s = result["stats"]
    c = result["counts"]
    rows = [("model", s["overall"])]
    if "reference_stats" in result:
        rows.insert(0, ("reference", result["reference_stats"]["overall"]))
    lines = [
        f"{result['model']}: {c['images']} images, {c['points']} points, {c['observations']} observations"
        f" ({c['points_dropped']} points dropped, {c['images_unused']} images unused)",
        format_table(rows),
        f"p90 {_num(s['overall']['p90_px'])} px, p99 {_num(s['overall']['p99_px'])} px; "
        f"points behind cameras: {s['points_behind']}",
        "",
        f"{'image_id':>9}{'obs':>8}{'max px':>10}{'mean px':>10}{'behind':>8}",
    ]
    per_image = sorted(s["per_image"], key=lambda r: -(r["max_px"] if r["max_px"] is not None else np.inf))
    for r in per_image[:max_images]:
        lines.append(f"{r['image_id']:>9}{r['n_observations']:>8}{_num(r['max_px']):>10}"
                     f"{_num(r['mean_px']):>10}{r['n_behind']:>8}")  # fmt: skip
    if len(per_image) > max_images:
        lines.append(f"  ... {len(per_image) - max_images} more images (sorted by max error)")
    lines += ["", f"{'track':>9}{'points':>8}{'obs':>8}{'max px':>10}{'mean px':>10}"]
    for r in s["per_track_length"]:
        lines.append(f"{r['track_length']:>9}{r['n_points']:>8}{r['n_observations']:>8}"
                     f"{_num(r['max_px']):>10}{_num(r['mean_px']):>10}")  # fmt: skip
    if "compare" in result:
        lines += ["", _geometry_line("model vs reference", result["compare"])]
    return "\n".join(lines)
