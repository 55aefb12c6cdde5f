"""svg_plot: ticks, layout, legend placement, well-formed output."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from krot_colmap.arrays import unique_rows
from krot_colmap.svg_plot import Figure, _num, linear_labels, log_ticks, nice_ticks

SVG = "{http://www.w3.org/2000/svg}"


@pytest.mark.parametrize("lo, hi", [(0, 3.5), (2.05, 3.4), (0, 550), (-0.9, 0.9), (1e-9, 3e-9), (-120.0, 1e5)])
def test_nice_ticks_are_round_and_inside(lo, hi):
    t = nice_ticks(lo, hi, 6)
    assert 2 <= t.size <= 13
    assert t.min() >= lo - 1e-12 and t.max() <= hi + 1e-12
    step = np.diff(t)
    assert np.allclose(step, step[0])
    mantissa = step[0] / 10 ** np.floor(np.log10(step[0]))
    assert round(mantissa, 9) in (1.0, 2.0, 5.0)
    labels = linear_labels(t)
    assert len(set(labels)) == len(labels), labels  # enough decimals to tell them apart
    assert all(abs(float(a) - b) <= step[0] / 100 for a, b in zip(labels, t, strict=True))


def test_integer_ticks_and_labels():
    assert nice_ticks(-0.5, 20.5, 6, integer=True).tolist() == [0, 5, 10, 15, 20]
    assert nice_ticks(-0.4, 1.4, 8, integer=True).tolist() == [0, 1]
    assert linear_labels(np.array([-0.5, 0.0, 0.5])) == ["-0.5", "0.0", "0.5"]
    assert linear_labels(np.array([-1e-17, 100.0])) == ["0", "100"]


def test_log_ticks():
    major, labels, minor = log_ticks(1.5e-3, 4.0)
    assert major.tolist() == [0.01, 0.1, 1.0] and labels == ["0.01", "0.1", "1"]
    assert 0.002 in minor and 3.0 in minor and 5.0 not in minor
    major, labels, _ = log_ticks(0.3, 3.0)  # one power of ten: label 2x and 5x too
    assert labels == ["0.5", "1", "2"]
    _, labels, _ = log_ticks(1e-6, 1e12)
    assert labels[0] == "10\u207b\u2076" and labels[-1] == "10\u00b9\u00b2" and len(labels) <= 10


def _parse(svg: str) -> ET.Element:
    root = ET.fromstring(svg)
    assert root.tag == f"{SVG}svg"
    return root


def _clip_rects(root: ET.Element) -> list[tuple[float, float, float, float]]:
    return [tuple(float(r.get(k)) for k in ("x", "y", "width", "height"))
            for r in root.iter(f"{SVG}rect") if r.get("fill") is None]  # fmt: skip


def test_figure_is_well_formed_with_escaped_text_and_broken_lines():
    fig = Figure(700, 360)
    ax = fig.panel()
    ax.line([0, 1, 2, 3, 4], [1.0, 2.0, np.nan, 3.0, np.inf], "#1f77b4", marker="o", label="a <b> & c")
    ax.set(xlabel="x [px]", ylabel='y "quoted"', title="t")
    ax.legend()
    root = _parse(fig.svg("plot-test", "a & b"))
    texts = ["".join(t.itertext()) for t in root.iter(f"{SVG}text")]
    assert {"a <b> & c", "x [px]", 'y "quoted"', "t"} <= set(texts)
    assert root.get("id") == "plot-test" and root.find(f"{SVG}title").text == "a & b"
    (line,) = [p.get("d") for p in root.iter(f"{SVG}path") if p.get("stroke") == "#1f77b4" and "L" in p.get("d")]
    assert line.count("M") == 2 and line.count("L") == 1  # the NaN breaks it, the inf is dropped
    assert root.find(f".//{SVG}clipPath").get("id") == "plot-test-clip0"


def test_equal_panels_have_one_scale_and_the_figure_fits_them():
    fig = Figure(1100, None, min_height=150, max_height=560)
    for ylim in ((0.0, 2.0), (0.0, 1.0)):
        ax = fig.panel()
        ax.dots([0, 10], list(ylim), "#000")
        ax.set(xlim=(0.0, 10.0), ylim=ylim, equal=True, xlabel="x", ylabel="y", title="view")
    root = _parse(fig.svg("plot-eq"))
    (a, b) = _clip_rects(root)
    assert a[2] / a[3] == pytest.approx(5.0, rel=0.01) and b[2] / b[3] == pytest.approx(10.0, rel=0.01)
    height = float(root.get("height"))
    assert 150 <= height <= 560 and a[1] + a[3] < height - 30  # the taller panel fits, labels below it


def _legend_centre(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Legend centre of a cloud on [0, 10]^2, as fractions of the frame (y up)."""
    fig = Figure(700, 360)
    ax = fig.panel()
    ax.dots(x, y, "#000", label="cloud")
    ax.set(xlim=(0, 10), ylim=(0, 10))
    ax.legend()
    root = _parse(fig.svg("plot-legend"))
    (box,) = [r for r in root.iter(f"{SVG}rect") if r.get("rx")]
    fx, fy, fw, fh = _clip_rects(root)[0]
    cx = float(box.get("x")) + float(box.get("width")) / 2
    cy = float(box.get("y")) + float(box.get("height")) / 2
    return (cx - fx) / fw, 1 - (cy - fy) / fh


def test_legend_goes_where_the_data_is_not():
    g = np.linspace(0, 10, 60)
    xx, yy = (a.ravel() for a in np.meshgrid(g, g))
    top = yy > 5  # a cloud over the upper half: the legend goes below
    assert _legend_centre(xx[top], yy[top])[1] < 0.5
    free = (xx < 5) & (yy > 5)  # everything but the upper left quarter: there
    x, y = _legend_centre(xx[~free], yy[~free])
    assert x < 0.5 and y > 0.5


def test_dots_are_drawn_once_per_pixel():
    fig = Figure(700, 360)
    ax = fig.panel()
    ax.dots(np.zeros(1000), np.zeros(1000), "#000")
    ax.dots(np.linspace(0, 1, 50), np.linspace(0, 1, 50), "#111")
    root = _parse(fig.svg("plot-dots"))
    same, spread = [p.get("d") for p in root.iter(f"{SVG}path") if p.get("stroke-linecap") == "round"]
    assert same.count("M") == 1 and spread.count("M") == 50
    # whole pixels, written as integers: the text _num gives them (no "-0", no ".0")
    moves = [m.split("h")[0].split(" ") for m in spread.split("M")[1:]]
    assert all(u == _num(float(u)) and v == _num(float(v)) for u, v in moves)


@pytest.mark.parametrize("n", [0, 1, 2, 3000])
def test_unique_rows_is_np_unique_of_the_rows(n):
    rng = np.random.default_rng(n)
    u, v = np.round(rng.normal(scale=20, size=n)), np.round(rng.normal(scale=20, size=n))
    if n > 2:
        u[:3], v[:3] = [-0.0, 0.0, 0.0], [0.0, -0.0, 0.0]  # signed zeros are one pixel
    got = unique_rows(u, v)
    want = np.unique(np.column_stack([u, v]), axis=0)
    assert got.shape == want.shape and np.array_equal(got, want)
