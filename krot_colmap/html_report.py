"""``report.html``: one self-contained page, plots as inline SVG.

The figures are drawn by :mod:`krot_colmap.svg_plot` (numpy and strings, no
plotting library: matplotlib's import and Agg rendering took most of a second
of every ``solve``).  Everything the page shows comes in a :class:`Page`; this
module computes no statistics of its own.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .svg_plot import FONT_SIZE, Figure, nice_ticks, text_width

STAT_COLUMNS = (
    ("max_px", "max"), ("mean_px", "mean"), ("median_px", "median"), ("rmse_px", "RMSE"),
    ("p90_px", "p90"), ("p99_px", "p99"), ("n_observations", "obs"), ("n_behind", "behind"),
)  # fmt: skip
MAX_PLOT_POINTS = 20000
COLORS = ("#7f7f7f", "#1f77b4", "#d62728", "#2ca02c", "#9467bd")
FIG_WIDTH, FIG_HEIGHT = 700.0, 360.0  # px
VIEWS_WIDTH = 1100.0  # two panels side by side


@dataclass
class Views:
    """Camera centres and points of a reference and of a compared model, aligned.

    Attributes
    ----------
    ref_points, points : (n, 3) and (m, 3) points.
    ref_centers, centers : (a, 3) and (b, 3) camera centres.
    up : (3,) the scene's up direction (for the side view).
    labels : names of the reference and the compared model.
    """

    ref_points: np.ndarray
    points: np.ndarray
    ref_centers: np.ndarray
    centers: np.ndarray
    up: np.ndarray
    labels: tuple[str, str] = ("original", "solved")


@dataclass
class Page:
    """What ``report.html`` shows.

    Attributes
    ----------
    title : page title.
    headline : short lines at the top (the ten-second read).
    stages : (name, error_stats dict) rows of the numbers table.
    errors : name -> (n_obs,) per-observation errors for the histogram.
    per_image : name -> ((n_images,) image_ids, (n_images,) max error).
    history : max error at the start, after each global step and after each
        sweep, or None.
    global_steps : how many of ``history``'s entries after the start are global steps.
    optimum : (value, label) of the horizontal line on the convergence curve.
    views : top-down and side views, or None.
    comparisons : (name, :func:`krot_colmap.compare.compare` summary) rows.
    tables : (caption, column names, rows) extra tables.
    images : (caption, relative path) pictures written beside the page (linked).
    notes : free lines at the end.
    """

    title: str
    headline: list[str] = field(default_factory=list)
    stages: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    errors: dict[str, np.ndarray] = field(default_factory=dict)
    per_image: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    history: list[float] | None = None
    global_steps: int = 0
    optimum: tuple[float, str] | None = None
    views: Views | None = None
    comparisons: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    tables: list[tuple[str, list[str], list[list[Any]]]] = field(default_factory=list)
    images: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def histogram_svg(errors: dict[str, np.ndarray]) -> str:
    """Histograms of per-observation errors on log-spaced bins (log x), dashed lines at the max."""
    fig = Figure(FIG_WIDTH, FIG_HEIGHT)
    ax = fig.panel()
    finite = {k: np.asarray(v)[np.isfinite(v)] for k, v in errors.items()}
    pos = np.concatenate([v[v > 0] for v in finite.values()] + [np.zeros(0)])
    lo = max(float(pos.min()), 1e-6) if pos.size else 1e-3
    hi = float(pos.max()) if pos.size else 1.0
    bins = np.geomspace(lo, max(hi, lo * 10), 60)
    for (name, v), color in zip(finite.items(), COLORS[1:], strict=False):
        if v.size:
            counts, _ = np.histogram(np.clip(v, lo, None), bins=bins)
            ax.step(bins, counts, color, label=name)
            ax.vline(float(v.max()), color)
    ax.set(xscale="log", xlabel="reprojection error per observation [px] (dashed: max)", ylabel="observations")
    ax.legend()
    return fig.svg("plot-histogram", "Error per observation")


def per_image_svg(per_image: dict[str, tuple[np.ndarray, np.ndarray]]) -> str:
    """Grouped bars of the max error of every image, one colour per model."""
    ids = sorted({int(i) for ids, _ in per_image.values() for i in ids})
    pos = {i: k for k, i in enumerate(ids)}
    rotated = 15 < len(ids) <= 40  # vertical image_id labels: as tall as the longest is wide
    extra = max(0.0, text_width(str(max(ids))) - FONT_SIZE) if rotated else 0.0
    fig = Figure(max(FIG_WIDTH, min(1600.0, 12.0 * len(ids) * len(per_image))), FIG_HEIGHT + extra)
    ax = fig.panel()
    width = 0.8 / max(1, len(per_image))
    for s, ((name, (img, mx)), color) in enumerate(zip(per_image.items(), COLORS[1:], strict=False)):
        x = np.array([pos[int(i)] for i in img], dtype=float) + (s - (len(per_image) - 1) / 2) * width
        ax.bars(x, np.nan_to_num(np.asarray(mx, dtype=float), posinf=0.0), color, width=width, label=name)
    ax.set(xlim=(-0.6, len(ids) - 0.4), ylabel="max error [px]")
    if len(ids) <= 40:
        ax.set(xticks=(range(len(ids)), [str(i) for i in ids]), rotate_xticks=rotated, xlabel="image_id")
    else:  # round positions, labelled with the image_id of the bar there
        ticks = [int(t) for t in nice_ticks(0, len(ids) - 1, 8, integer=True)]
        ax.set(xticks=(ticks, [str(ids[t]) for t in ticks]), xlabel="images (by image_id)")
    ax.legend()
    return fig.svg("plot-per-image", "Max error per image")


def convergence_svg(
    history: list[float], optimum: tuple[float, str] | None, global_steps: int = 0
) -> str:
    """Max error per step (log y when it spans more than 20x), global steps then sweeps, the final value marked."""
    fig = Figure(FIG_WIDTH, FIG_HEIGHT)
    ax = fig.panel()
    h = np.asarray(history, dtype=float)
    g = min(max(global_steps, 0), h.size - 1)
    if g:
        ax.line(np.arange(g + 1), h[: g + 1], COLORS[0], marker="s", size=6, label="max error after global step")
    ax.line(np.arange(g, h.size), h[g:], COLORS[1], marker="o", size=4.5, label="max error after sweep")
    if optimum is not None:
        value, label = optimum
        ax.hline(value, COLORS[2], label=f"{label}: {value:.4f} px")
        ax.markers([h.size - 1], [value], COLORS[2], "*", size=16)
    fin = h[np.isfinite(h)]
    if fin.size and np.all(fin > 0) and fin.max() > 20 * fin.min():
        ax.set(yscale="log")
    ax.set(integer_x=True, xlabel="step (0 = start)" if g else "sweep (0 = start)", ylabel="max error [px]")
    ax.legend()
    return fig.svg("plot-convergence", "Convergence")


def view_basis(ref_points: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) rows ``e1, e2, up``: ``e1`` the main horizontal direction of the points."""
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    p = np.asarray(ref_points, dtype=float).reshape(-1, 3)
    seed = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = seed - (seed @ u) * u
    if p.shape[0] >= 3:
        q = p - np.median(p, axis=0)
        q = q - np.outer(q @ u, u)
        _, _, vt = np.linalg.svd(q[np.all(np.isfinite(q), axis=1)], full_matrices=False)
        if np.linalg.norm(vt[0] - (vt[0] @ u) * u) > 1e-6:
            e1 = vt[0] - (vt[0] @ u) * u
    e1 = e1 / np.linalg.norm(e1)
    return np.stack([e1, np.cross(u, e1), u])


def _subsample(x: np.ndarray, n: int = MAX_PLOT_POINTS) -> np.ndarray:
    if x.shape[0] <= n:
        return x
    return x[np.linspace(0, x.shape[0] - 1, n).astype(int)]


def views_svg(v: Views) -> str:
    """Top-down and side view, reference grey and compared blue; cameras as markers.

    Both panels have equal scales on their two axes; the figure is as tall as
    the taller view needs to fill its width (within limits).
    """
    B = view_basis(v.ref_points, v.up)
    pts = np.concatenate([v.ref_points, v.points]) @ B.T
    cams = np.concatenate([v.ref_centers, v.centers]) @ B.T
    lo, hi = np.percentile(pts, [1, 99], axis=0) if pts.shape[0] else (np.zeros(3), np.ones(3))
    if cams.shape[0]:  # every camera stays in view, the points' far tails may not
        lo, hi = np.minimum(lo, cams.min(axis=0)), np.maximum(hi, cams.max(axis=0))
    pad = 0.08 * (hi - lo) + 1e-9
    lo, hi = lo - pad, hi + pad
    fig = Figure(VIEWS_WIDTH, None, min_height=150.0, max_height=560.0)
    for k, ((a, b), title) in enumerate(zip(((0, 1), (0, 2)), ("top-down", "side"), strict=True)):
        ax = fig.panel()
        for pts, ctr, color, label in (
            (v.ref_points, v.ref_centers, COLORS[0], v.labels[0]),
            (v.points, v.centers, COLORS[1], v.labels[1]),
        ):
            q = _subsample(pts) @ B.T
            ref = color == COLORS[0]
            ax.dots(q[:, a], q[:, b], color, size=3.2 if ref else 1.5, opacity=0.45 if ref else 0.7,
                    label=f"{label} points")  # fmt: skip
            c = ctr @ B.T
            ax.markers(c[:, a], c[:, b], "#000" if ref else COLORS[2], "^" if ref else "x", size=7,
                       label=f"{label} cameras")  # fmt: skip
        ax.set(xlim=(lo[a], hi[a]), ylim=(lo[b], hi[b]), equal=True, title=title, xlabel="main horizontal axis",
               ylabel="second horizontal axis" if b == 1 else "up")  # fmt: skip
        if k == 0:
            ax.legend(size=10)
    return fig.svg("plot-views", "Cameras and points after alignment")


def _fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return f"{int(x):,}"
    if isinstance(x, (float, np.floating)):
        if not np.isfinite(x):
            return str(x)
        return f"{x:.4g}" if abs(x) < 1e-3 or abs(x) >= 1e5 else f"{x:.4f}"
    return str(x)


def _table(head: list[str], rows: list[list[Any]], caption: str | None = None) -> str:
    cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in row) + "</tr>" for row in rows
    )
    return f"<table>{cap}<thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def comparison_rows(comparisons: list[tuple[str, dict[str, Any]]]) -> list[list[Any]]:
    """One row per comparison: similarity, point / camera distances, Chamfer."""
    rows = []
    for name, c in comparisons:
        r, p, cam, ch = c["robust"], c["points"], c["cameras"], c["chamfer"]
        rows.append([
            name, c["n_points"], r["scale"], r["inlier_fraction"], p["rmse"], p["median"], p["p90"],
            p["max"], p["rmse_rel"], cam.get("rmse"), cam.get("max"), cam.get("rmse_rel"),
            ch["chamfer"], ch["chamfer_rel"], c["point_to_point"]["points"]["rmse"],
        ])  # fmt: skip
    return rows


COMPARISON_HEAD = [
    "model vs reference", "points", "scale", "inliers", "point RMSE", "median", "p90", "max",
    "RMSE / extent", "camera RMSE", "camera max", "camera RMSE / extent", "Chamfer",
    "Chamfer / extent", "point RMSE (plain fit)",
]  # fmt: skip

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1150px;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
.headline{font-size:1.1em;background:#f4f7fb;padding:.6em 1em;border-left:4px solid #1f77b4}
table{border-collapse:collapse;margin:.5em 0;font-size:.88em}
td,th{border:1px solid #ccc;padding:.2em .55em;text-align:right}
td:first-child,th:first-child{text-align:left}caption{text-align:left;font-weight:bold}
svg.plot{max-width:100%;height:auto;display:block;margin:.4em 0}p.note{color:#555;font-size:.9em}
"""


def render(page: Page) -> str:
    """The whole page as one HTML string (UTF-8, no external resources)."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f"<title>{html.escape(page.title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{html.escape(page.title)}</h1>",
    ]
    if page.headline:
        parts.append('<div class="headline">' + "<br>".join(html.escape(x) for x in page.headline) + "</div>")
    if page.stages:
        head = ["reprojection error [px]"] + [label for _, label in STAT_COLUMNS]
        rows = [[name] + [s.get(key) for key, _ in STAT_COLUMNS] for name, s in page.stages]
        parts += ["<h2>Numbers</h2>", _table(head, rows)]
    if page.comparisons:
        parts += [
            "<h2>Geometry against the reference (open3d)</h2>",
            _table(COMPARISON_HEAD, comparison_rows(page.comparisons)),
            '<p class="note">Distances after a robust 7-DoF similarity (RANSAC on the '
            "point3D_id correspondences, then trimmed re-estimation), in the reference's units; "
            "/ extent: divided by the diagonal of the 2nd-98th percentile box of the reference "
            "points. Chamfer: the sum of both mean nearest-neighbour distances.</p>",
        ]
    plots = []
    if page.errors:
        plots.append(("Error per observation", histogram_svg(page.errors)))
    if page.per_image:
        plots.append(("Max error per image", per_image_svg(page.per_image)))
    if page.history:
        plots.append(("Convergence", convergence_svg(page.history, page.optimum, page.global_steps)))
    if page.views is not None:
        plots.append(("Cameras and points after alignment", views_svg(page.views)))
    for caption, svg in plots:
        parts += [f"<h2>{html.escape(caption)}</h2>", svg]
    for caption, head, rows in page.tables:
        parts += [f"<h2>{html.escape(caption)}</h2>", _table(head, rows)]
    if page.images:
        parts.append("<h2>Files beside this page</h2><ul>")
        parts += [
            f'<li><a href="{html.escape(path, quote=True)}">{html.escape(caption)}</a></li>'
            for caption, path in page.images
        ]
        parts.append("</ul>")
    parts += [f'<p class="note">{html.escape(n)}</p>' for n in page.notes]
    parts += ["</body>", "</html>", ""]
    return "\n".join(parts)
