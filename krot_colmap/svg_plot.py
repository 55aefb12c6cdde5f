"""Small charts as inline SVG for ``report.html``: numpy arrays in, one ``<svg>`` string out.

Just what the report draws: axes with ticks (linear, logarithmic or given
positions and labels), step outlines, lines with markers, dashed reference
lines, bars, scatter dots, a legend, axis labels and a title; one row of panels
per figure, optionally with equal scales on both axes.  No layout engine: the
margins come from the tick labels' widths, estimated from the number of
characters (the page's sans-serif font is not measured).

Usage::

    fig = Figure(700, 360)
    ax = fig.panel()
    ax.line(x, y, color="#1f77b4", marker="o", label="max error")
    ax.set(xlabel="sweep", ylabel="max error [px]", yscale="log")
    ax.legend()
    svg = fig.svg("plot-convergence", "Convergence")

Coordinates are written with one decimal (a tenth of a pixel); scatter dots
are rounded to whole pixels and drawn once per pixel.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .arrays import unique_rows

FONT_SIZE = 12.0  # px, tick labels, axis labels, legend
TITLE_SIZE = 13.0
CHAR_WIDTH = 0.62  # average glyph width of a sans-serif font (DejaVu's digits: 0.64), in font sizes
TICK = 4.0  # tick length, px
PAD = 4.0  # between a tick and its label, between texts
MARGIN = 0.05  # data margin on each side of an automatic limit, as a fraction of the span
FONT = "DejaVu Sans, Helvetica, Arial, sans-serif"
SUPERSCRIPT = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")


def text_width(s: str, size: float = FONT_SIZE) -> float:
    """Estimated width in px of ``s`` at font size ``size``."""
    return CHAR_WIDTH * size * len(s)


def _esc(s: str) -> str:
    return html.escape(s, quote=True)


def _num(v: float) -> str:
    """A coordinate with at most one decimal, no trailing zeros."""
    s = f"{v:.1f}"
    s = s[:-2] if s.endswith(".0") else s
    return "0" if s == "-0" else s


# ----------------------------------------------------------------------------- ticks


def nice_ticks(lo: float, hi: float, target: int = 6, integer: bool = False) -> np.ndarray:
    """Round tick positions (steps 1, 2 or 5 times a power of ten), about ``target`` in [lo, hi]."""
    span = hi - lo
    if not (np.isfinite(span) and span > 0):
        return np.array([lo])
    raw = span / max(target, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    steps = [m * mag for m in (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)]
    k = min(range(3, len(steps)), key=lambda i: abs(math.log(steps[i] / raw)))
    while True:  # at least two ticks
        step = max(1.0, round(steps[k])) if integer else steps[k]
        first = math.ceil(lo / step - 1e-9) * step
        ticks = first + step * np.arange(int(math.floor((hi - first) / step + 1e-9)) + 1)
        ticks = ticks[(ticks >= lo - 1e-9 * span) & (ticks <= hi + 1e-9 * span)]
        if ticks.size >= 2 or k == 0 or (integer and step == 1.0):
            return ticks
        k -= 1


def linear_labels(ticks: np.ndarray) -> list[str]:
    """Labels with as many decimals as the tick step needs."""
    if ticks.size < 2:
        return [f"{t:g}" for t in ticks]
    step = float(np.min(np.diff(ticks)))
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 0
    if step > 0 and abs(round(step / 10.0**-decimals) * 10.0**-decimals - step) > 1e-9 * step:
        decimals += 1  # 2.5 -> one more decimal
    labels = [f"{t:.{decimals}f}" for t in ticks]
    return [lab[1:] if lab.startswith("-") and float(lab) == 0 else lab for lab in labels]


def _power_labels(exponents: list[int]) -> list[str]:
    """``0.01 0.1 1 10`` while all are within 0.001 to 10000, else ``10⁻⁶ 10⁻⁴ ...``."""
    if all(-3 <= e <= 4 for e in exponents):
        return [f"{10.0**e:.{max(0, -e)}f}" for e in exponents]
    return ["10" + str(e).translate(SUPERSCRIPT) for e in exponents]


def log_ticks(lo: float, hi: float) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(major ticks, their labels, unlabelled minor ticks) of a log axis on [lo, hi].

    Majors at the powers of ten; with fewer than two of those in range the
    2x and 5x ticks get labels too.
    """
    e0, e1 = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    step = max(1, (e1 - e0) // 8)  # at most some eight labelled decades
    decades = np.arange(e0, e1 + 1)
    all_minor = (np.arange(2, 10)[None, :] * 10.0 ** decades[:, None]).ravel()
    inside = (all_minor >= lo * (1 - 1e-9)) & (all_minor <= hi * (1 + 1e-9))
    major_e = [int(e) for e in decades if lo * (1 - 1e-9) <= 10.0**e <= hi * (1 + 1e-9)]
    if len(major_e) >= 2:
        major_e = [e for e in major_e if (e - major_e[0]) % step == 0]
        return np.array([10.0**e for e in major_e]), _power_labels(major_e), all_minor[inside]
    cand = (np.array([1.0, 2.0, 5.0])[None, :] * 10.0 ** decades[:, None]).ravel()
    labelled = cand[(cand >= lo * (1 - 1e-9)) & (cand <= hi * (1 + 1e-9))]
    return labelled, [f"{t:g}" for t in labelled], all_minor[inside]


# ----------------------------------------------------------------------------- scales


@dataclass
class Scale:
    """Data to pixels along one axis: ``lo -> p0``, ``hi -> p1``."""

    kind: str  # "linear" or "log"
    lo: float
    hi: float
    p0: float = 0.0
    p1: float = 1.0

    def _t(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        if self.kind == "log":
            with np.errstate(divide="ignore", invalid="ignore"):
                return (np.log10(v) - math.log10(self.lo)) / (math.log10(self.hi) - math.log10(self.lo))
        return (v - self.lo) / (self.hi - self.lo)

    def __call__(self, v) -> np.ndarray:
        return self.p0 + self._t(v) * (self.p1 - self.p0)


def _auto_limits(values: np.ndarray, kind: str, sticky: Sequence[float]) -> tuple[float, float]:
    """[lo, hi] around ``values`` with a margin, except at a ``sticky`` value it reaches."""
    v = values[np.isfinite(values)]
    if kind == "log":
        v = v[v > 0]
    if not v.size:
        return (1.0, 10.0) if kind == "log" else (0.0, 1.0)
    lo, hi = float(v.min()), float(v.max())
    if kind == "log":
        a, b = math.log10(lo), math.log10(hi)
        if b - a < 1e-12:
            a, b = a - 0.5, b + 0.5
        m = MARGIN * (b - a)
        lo2, hi2 = 10.0 ** (a - m), 10.0 ** (b + m)
    else:
        if hi - lo < 1e-12 * max(1.0, abs(hi)):
            d = 0.5 if hi == 0 else 0.05 * abs(hi)
            lo, hi = lo - d, hi + d
        m = MARGIN * (hi - lo)
        lo2, hi2 = lo - m, hi + m
    for s in sticky:
        if lo2 < s <= lo:
            lo2 = s
        if hi <= s < hi2:
            hi2 = s
    return lo2, hi2


# ----------------------------------------------------------------------------- artists


@dataclass
class _Artist:
    kind: str  # "line", "step", "bars", "dots", "markers", "hline", "vline"
    x: np.ndarray
    y: np.ndarray
    color: str
    label: str | None = None
    width: float = 1.5  # line width, or bar width in data units, or dot diameter
    dash: bool = False
    marker: str | None = None
    size: float = 6.0  # marker size, px
    opacity: float = 1.0


def _marker_path(marker: str, x: np.ndarray, y: np.ndarray, size: float) -> str:
    """One path with a marker at every (x, y) (pixels)."""
    r = size / 2
    parts = []
    if marker == "o":  # two arcs make a circle
        for a, b in zip(x, y, strict=True):
            parts.append(f"M{_num(a - r)} {_num(b)}a{_num(r)} {_num(r)} 0 1 0 {_num(2 * r)} 0"
                         f"a{_num(r)} {_num(r)} 0 1 0 {_num(-2 * r)} 0z")  # fmt: skip
    elif marker == "s":
        for a, b in zip(x, y, strict=True):
            parts.append(f"M{_num(a - r)} {_num(b - r)}h{_num(size)}v{_num(size)}h{_num(-size)}z")
    elif marker == "^":
        h = size * 0.866
        for a, b in zip(x, y, strict=True):
            parts.append(f"M{_num(a)} {_num(b - h * 2 / 3)}L{_num(a + r)} {_num(b + h / 3)}"
                         f"H{_num(a - r)}z")  # fmt: skip
    elif marker == "x":
        for a, b in zip(x, y, strict=True):
            parts.append(f"M{_num(a - r)} {_num(b - r)}l{_num(size)} {_num(size)}"
                         f"M{_num(a - r)} {_num(b + r)}l{_num(size)} {_num(-size)}")  # fmt: skip
    elif marker == "*":
        ang = np.pi / 2 + np.arange(10) * np.pi / 5
        rad = np.where(np.arange(10) % 2 == 0, r, r * 0.4)
        dx, dy = rad * np.cos(ang), -rad * np.sin(ang)
        for a, b in zip(x, y, strict=True):
            parts.append("M" + "L".join(f"{_num(a + u)} {_num(b + v)}" for u, v in zip(dx, dy, strict=True)) + "z")
    else:
        raise ValueError(f"unknown marker {marker!r}")
    return "".join(parts)


def _marker_svg(marker: str, x: np.ndarray, y: np.ndarray, size: float, color: str, opacity: float = 1.0) -> str:
    d = _marker_path(marker, x, y, size)
    op = f' opacity="{opacity:g}"' if opacity < 1 else ""
    if marker == "x":
        return f'<path d="{d}" fill="none" stroke="{color}" stroke-width="1.5"{op}/>'
    return f'<path d="{d}" fill="{color}" stroke="none"{op}/>'


def _polyline(x: np.ndarray, y: np.ndarray) -> str:
    """Path data through the finite points; a non-finite one breaks the line."""
    ok = np.isfinite(x) & np.isfinite(y)
    parts, pen = [], False
    for a, b, good in zip(x, y, ok, strict=True):
        if not good:
            pen = False
            continue
        parts.append(f"{'L' if pen else 'M'}{_num(a)} {_num(b)}")
        pen = True
    return "".join(parts)


# ----------------------------------------------------------------------------- axes


@dataclass
class Axes:
    """One panel: artists in data coordinates, drawn once the figure lays it out."""

    artists: list[_Artist] = field(default_factory=list)
    xscale: str = "linear"
    yscale: str = "linear"
    xlim: tuple[float, float] | None = None
    ylim: tuple[float, float] | None = None
    xlabel: str = ""
    ylabel: str = ""
    title: str = ""
    xticks: tuple[Sequence[float], Sequence[str]] | None = None
    rotate_xticks: bool = False
    integer_x: bool = False
    equal: bool = False  # the same px per data unit on both axes
    legend_loc: str | None = None  # "best", "upper left", "lower center" ... (see _legend)
    legend_size: float = FONT_SIZE
    _sticky_y: list[float] = field(default_factory=list)

    def set(self, **kw) -> Axes:
        """Set attributes by name (``xlabel=``, ``yscale=``, ``xlim=`` ...)."""
        for k, v in kw.items():
            if not hasattr(self, k) or k.startswith("_"):
                raise AttributeError(k)
            setattr(self, k, v)
        return self

    def line(self, x, y, color: str, *, label: str | None = None, width: float = 1.5, dash: bool = False,
             marker: str | None = None, size: float = 5.0) -> None:  # fmt: skip
        """A polyline, optionally with a marker at every point."""
        self.artists.append(_Artist("line", np.asarray(x, float), np.asarray(y, float), color, label, width,
                                    dash, marker, size))  # fmt: skip

    def markers(self, x, y, color: str, marker: str, *, label: str | None = None, size: float = 7.0) -> None:
        """Markers only (``o s ^ x *``)."""
        self.artists.append(_Artist("markers", np.asarray(x, float), np.asarray(y, float), color, label,
                                    marker=marker, size=size))  # fmt: skip

    def step(self, edges, counts, color: str, *, label: str | None = None, width: float = 1.6) -> None:
        """The outline of a histogram: ``counts[k]`` over ``[edges[k], edges[k + 1]]``, from 0 to 0."""
        e, c = np.asarray(edges, float), np.asarray(counts, float)
        x = np.repeat(e, 2)
        y = np.concatenate([[0.0], np.repeat(c, 2), [0.0]])
        self.artists.append(_Artist("step", x, y, color, label, width))
        self._sticky_y.append(0.0)

    def bars(self, x, heights, color: str, *, width: float = 0.8, label: str | None = None) -> None:
        """Bars from 0 centred on ``x``, ``width`` in data units."""
        self.artists.append(_Artist("bars", np.asarray(x, float), np.asarray(heights, float), color, label, width))
        self._sticky_y.append(0.0)

    def dots(self, x, y, color: str, *, size: float = 2.0, opacity: float = 1.0, label: str | None = None) -> None:
        """Round dots of diameter ``size`` px (a scatter plot of many points), one per pixel."""
        self.artists.append(_Artist("dots", np.asarray(x, float), np.asarray(y, float), color, label, size,
                                    opacity=opacity))  # fmt: skip

    def hline(self, y: float, color: str, *, label: str | None = None, width: float = 1.2, dash: bool = True) -> None:
        """A horizontal line across the panel."""
        self.artists.append(_Artist("hline", np.zeros(0), np.array([float(y)]), color, label, width, dash))

    def vline(self, x: float, color: str, *, label: str | None = None, width: float = 1.0, dash: bool = True) -> None:
        """A vertical line across the panel."""
        self.artists.append(_Artist("vline", np.array([float(x)]), np.zeros(0), color, label, width, dash))

    def legend(self, loc: str = "best", size: float = FONT_SIZE) -> None:
        """Show a legend of the labelled artists."""
        self.legend_loc, self.legend_size = loc, size

    # -- layout

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The x and y limits: as set, else the data's with a margin (none past the 0 of bars and steps)."""
        xs = [a.x for a in self.artists if a.kind != "hline"]
        ys = [a.y for a in self.artists if a.kind != "vline"]
        for a in self.artists:
            if a.kind == "bars":  # the bars' sides and base
                xs += [a.x - a.width / 2, a.x + a.width / 2]
                ys.append(np.zeros(1))
        xlim = self.xlim or _auto_limits(np.concatenate(xs + [np.zeros(0)]), self.xscale, ())
        ylim = self.ylim or _auto_limits(np.concatenate(ys + [np.zeros(0)]), self.yscale, self._sticky_y)
        return xlim, ylim

    def _ticks(self, kind: str, lim: tuple[float, float], target: int, integer: bool = False):
        if kind == "log":
            return log_ticks(*lim)
        t = nice_ticks(lim[0], lim[1], target, integer)
        return t, linear_labels(t), np.zeros(0)

    def _layout(self, w: float, h: float):
        """Limits, ticks and margins (left, right, top, bottom) of the panel in a ``w`` x ``h`` cell."""
        (xlo, xhi), (ylo, yhi) = self.limits()
        if self.xticks is not None:
            xt, xl, xm = np.asarray(self.xticks[0], float), list(self.xticks[1]), np.zeros(0)
        else:
            xt, xl, xm = self._ticks(self.xscale, (xlo, xhi), max(3, int(w / 90)), self.integer_x)
        yt, yl, ym = self._ticks(self.yscale, (ylo, yhi), max(2, int(h / 50)))
        left = PAD + (FONT_SIZE + PAD if self.ylabel else 0) + max([text_width(s) for s in yl] + [0]) + PAD + TICK
        tick_h = max([text_width(s) for s in xl] + [0]) if self.rotate_xticks else FONT_SIZE
        bottom = TICK + PAD + tick_h + (PAD * 1.5 + FONT_SIZE + PAD if self.xlabel else PAD)
        top = PAD * 2 + (TITLE_SIZE + PAD * 2 if self.title else 0)
        right = max(PAD * 3, text_width(xl[-1]) / 2 + PAD if xl and not self.rotate_xticks else 0)
        return (xlo, xhi, ylo, yhi), (xt, xl, xm, yt, yl, ym), (left, right, top, bottom)

    def fit_height(self, w: float, h: float) -> float:
        """The cell height at which an ``equal`` panel, ``w`` px wide, fills the width (about ``h``)."""
        (xlo, xhi, ylo, yhi), _, (left, right, top, bottom) = self._layout(w, h)
        return max(top + bottom + (w - left - right) * (yhi - ylo) / (xhi - xlo), text_width(self.ylabel) + 2 * PAD)

    def render(self, x0: float, y0: float, w: float, h: float, uid: str) -> list[str]:
        """SVG elements of the panel inside the cell ``(x0, y0, w, h)`` (px)."""
        (xlo, xhi, ylo, yhi), ticks, (left, right, top, bottom) = self._layout(w, h)
        xt, xl, xm, yt, yl, ym = ticks
        bx, by, bw, bh = x0 + left, y0 + top, w - left - right, h - top - bottom
        if self.equal:  # shrink one side so that both scales are the same: centred across, at the top
            per = min(bw / (xhi - xlo), bh / (yhi - ylo))
            nw, nh = per * (xhi - xlo), per * (yhi - ylo)
            bx, bw, bh = bx + (bw - nw) / 2, nw, nh
            if self.yscale == "linear":  # as many y ticks as the shorter axis holds
                yt = nice_ticks(ylo, yhi, max(2, int(bh / 40)))
                yl = linear_labels(yt)
        sx = Scale(self.xscale, xlo, xhi, bx, bx + bw)
        sy = Scale(self.yscale, ylo, yhi, by + bh, by)
        out = [f'<clipPath id="{uid}"><rect x="{_num(bx)}" y="{_num(by)}" width="{_num(bw)}" '
               f'height="{_num(bh)}"/></clipPath>', f'<g clip-path="url(#{uid})">']  # fmt: skip
        drawn: list[np.ndarray] = []  # pixel points, for the legend's placement
        for a in self.artists:
            out.append(self._artist(a, sx, sy, bx, by, bw, bh, drawn))
        out.append("</g>")
        out.append(f'<rect x="{_num(bx)}" y="{_num(by)}" width="{_num(bw)}" height="{_num(bh)}" '
                   'fill="none" stroke="#222" stroke-width="1"/>')  # fmt: skip
        out += self._axis_ticks(sx, sy, xt, xl, xm, yt, yl, ym, bx, by, bw, bh)
        if self.title:
            out.append(f'<text x="{_num(bx + bw / 2)}" y="{_num(by - PAD * 2)}" '
                       f'text-anchor="middle" font-size="{TITLE_SIZE:g}">{_esc(self.title)}</text>')  # fmt: skip
        if self.xlabel:
            out.append(f'<text x="{_num(bx + bw / 2)}" y="{_num(by + bh + bottom - PAD * 1.5)}" '
                       f'text-anchor="middle">{_esc(self.xlabel)}</text>')  # fmt: skip
        if self.ylabel:
            cx = bx - TICK - PAD - max([text_width(t) for t in yl] + [0]) - PAD - 2
            half = text_width(self.ylabel) / 2 + PAD  # centred on the axis, but inside the cell
            cy = min(max(by + bh / 2, y0 + half), y0 + h - half)
            out.append(f'<text x="{_num(cx)}" y="{_num(cy)}" text-anchor="middle" '
                       f'transform="rotate(-90 {_num(cx)} {_num(cy)})">{_esc(self.ylabel)}</text>')  # fmt: skip
        if self.legend_loc:
            out += self._legend(bx, by, bw, bh, drawn)
        return out

    def _artist(self, a: _Artist, sx: Scale, sy: Scale, bx, by, bw, bh, drawn: list) -> str:
        dash = ' stroke-dasharray="5 3"' if a.dash else ""
        if a.kind in ("line", "step"):
            px, py = sx(a.x), sy(a.y)
            drawn.append(np.column_stack([px, py]))
            s = (f'<path d="{_polyline(px, py)}" fill="none" stroke="{a.color}" stroke-width="{a.width:g}" '
                 f'stroke-linejoin="round"{dash}/>')  # fmt: skip
            if a.marker:
                ok = np.isfinite(px) & np.isfinite(py)
                s += _marker_svg(a.marker, px[ok], py[ok], a.size, a.color)
            return s
        if a.kind == "markers":
            px, py = sx(a.x), sy(a.y)
            ok = np.isfinite(px) & np.isfinite(py)
            drawn.append(np.column_stack([px[ok], py[ok]]))
            return _marker_svg(a.marker or "o", px[ok], py[ok], a.size, a.color)
        if a.kind == "hline":
            y = float(sy(a.y)[0])
            drawn.append(np.column_stack([np.linspace(bx, bx + bw, 20), np.full(20, y)]))
            return (f'<path d="M{_num(bx)} {_num(y)}H{_num(bx + bw)}" fill="none" stroke="{a.color}" '
                    f'stroke-width="{a.width:g}"{dash}/>')  # fmt: skip
        if a.kind == "vline":
            x = float(sx(a.x)[0])
            drawn.append(np.column_stack([np.full(20, x), np.linspace(by, by + bh, 20)]))
            return (f'<path d="M{_num(x)} {_num(by)}V{_num(by + bh)}" fill="none" stroke="{a.color}" '
                    f'stroke-width="{a.width:g}"{dash}/>')  # fmt: skip
        if a.kind == "bars":
            left, right = sx(a.x - a.width / 2), sx(a.x + a.width / 2)
            base, top = float(sy(np.array([0.0]))[0]), sy(np.nan_to_num(a.y, nan=0.0, posinf=0.0, neginf=0.0))
            fill = np.linspace(0.0, 1.0, 9)[None, :]  # the bars are areas: sample them for the legend
            for u in (left, (left + right) / 2, right):
                drawn.append(np.column_stack([np.repeat(u, 9), (base + (top[:, None] - base) * fill).ravel()]))
            d = "".join(f"M{_num(x0)} {_num(base)}V{_num(t)}H{_num(x1)}V{_num(base)}z"
                        for x0, x1, t in zip(left, right, top, strict=True))  # fmt: skip
            return f'<path d="{d}" fill="{a.color}" stroke="none"/>'
        if a.kind == "dots":
            px, py = sx(a.x), sy(a.y)
            ok = np.isfinite(px) & np.isfinite(py)
            q = unique_rows(np.round(px[ok]), np.round(py[ok]))  # one dot per pixel
            drawn.append(q)
            # whole pixels now: as integers, the same text as _num's, 5x faster (Tower: 22,000 dots)
            d = "".join(f"M{u} {v}h0" for u, v in q.astype(np.int64).tolist())
            return (f'<path d="{d}" fill="none" stroke="{a.color}" stroke-width="{a.width:g}" stroke-linecap="round" '
                    f'opacity="{a.opacity:g}"/>')  # fmt: skip
        raise ValueError(a.kind)

    def _axis_ticks(self, sx, sy, xt, xl, xm, yt, yl, ym, bx, by, bw, bh) -> list[str]:
        out, d = [], []
        inside = lambda p, lo, hi: (p >= lo - 0.5) & (p <= hi + 0.5)  # noqa: E731
        px, pxm = sx(xt), sx(xm)
        py, pym = sy(yt), sy(ym)
        keep_x, keep_y = inside(px, bx, bx + bw), inside(py, by, by + bh)
        for p in px[keep_x]:
            d.append(f"M{_num(p)} {_num(by + bh)}v{_num(TICK)}")
        for p in pxm[inside(pxm, bx, bx + bw)]:
            d.append(f"M{_num(p)} {_num(by + bh)}v{_num(TICK / 2)}")
        for p in py[keep_y]:
            d.append(f"M{_num(bx)} {_num(p)}h{_num(-TICK)}")
        for p in pym[inside(pym, by, by + bh)]:
            d.append(f"M{_num(bx)} {_num(p)}h{_num(-TICK / 2)}")
        out.append(f'<path d="{"".join(d)}" fill="none" stroke="#222" stroke-width="1"/>')
        ty = by + bh + TICK + PAD
        for p, s in zip(px[keep_x], np.asarray(xl, dtype=object)[keep_x], strict=True):
            if self.rotate_xticks:
                out.append(f'<text x="{_num(p + FONT_SIZE / 3)}" y="{_num(ty)}" text-anchor="end" '
                           f'transform="rotate(-90 {_num(p + FONT_SIZE / 3)} {_num(ty)})">{_esc(s)}</text>')  # fmt: skip
            else:
                out.append(f'<text x="{_num(p)}" y="{_num(ty + FONT_SIZE - 2)}" text-anchor="middle">{_esc(s)}</text>')
        for p, s in zip(py[keep_y], np.asarray(yl, dtype=object)[keep_y], strict=True):
            out.append(f'<text x="{_num(bx - TICK - PAD)}" y="{_num(p + FONT_SIZE / 3)}" '
                       f'text-anchor="end">{_esc(s)}</text>')  # fmt: skip
        return out

    def _legend(self, bx, by, bw, bh, drawn: list[np.ndarray]) -> list[str]:
        items = [a for a in self.artists if a.label]
        if not items:
            return []
        fs = self.legend_size
        row, sample = fs * 1.45, fs * 2.4
        lw = PAD * 3 + sample + max(text_width(a.label or "", fs) for a in items)
        lh = PAD * 2 + row * len(items)
        xr, xc, xl = bx + bw - lw - PAD * 2, bx + (bw - lw) / 2, bx + PAD * 2
        yu, yc, yl = by + PAD * 2, by + (bh - lh) / 2, by + bh - lh - PAD * 2
        corners = {  # in matplotlib's order of preference
            "upper right": (xr, yu), "upper left": (xl, yu), "lower left": (xl, yl), "lower right": (xr, yl),
            "center left": (xl, yc), "center right": (xr, yc), "lower center": (xc, yl), "upper center": (xc, yu),
            "center": (xc, yc),
        }  # fmt: skip
        if self.legend_loc in corners:
            lx, ly = corners[self.legend_loc]
        else:  # the place that covers the fewest drawn points
            pts = np.concatenate(drawn + [np.zeros((0, 2))])

            def covered(c):
                x, y = c
                return int(np.sum((pts[:, 0] >= x) & (pts[:, 0] <= x + lw) & (pts[:, 1] >= y) & (pts[:, 1] <= y + lh)))

            lx, ly = min(corners.values(), key=covered)
        out = [f'<g font-size="{fs:g}"><rect x="{_num(lx)}" y="{_num(ly)}" width="{_num(lw)}" height="{_num(lh)}" '
               'fill="#fff" fill-opacity="0.85" stroke="#ccc" rx="3"/>']  # fmt: skip
        for k, a in enumerate(items):
            cy = ly + PAD + row * (k + 0.5)
            x0, x1 = lx + PAD * 2, lx + PAD * 2 + sample
            cx = (x0 + x1) / 2
            if a.kind in ("line", "step", "hline", "vline"):
                dash = ' stroke-dasharray="5 3"' if a.dash else ""
                out.append(f'<path d="M{_num(x0)} {_num(cy)}H{_num(x1)}" fill="none" stroke="{a.color}" '
                           f'stroke-width="{a.width:g}"{dash}/>')  # fmt: skip
                if a.marker:
                    out.append(_marker_svg(a.marker, np.array([cx]), np.array([cy]), a.size, a.color))
            elif a.kind == "bars":
                out.append(f'<rect x="{_num(x0)}" y="{_num(cy - fs * 0.35)}" width="{_num(sample)}" '
                           f'height="{_num(fs * 0.7)}" fill="{a.color}"/>')  # fmt: skip
            elif a.kind == "markers":
                out.append(_marker_svg(a.marker or "o", np.array([cx]), np.array([cy]), min(a.size, fs), a.color))
            elif a.kind == "dots":
                out.append(f'<circle cx="{_num(cx)}" cy="{_num(cy)}" r="{_num(max(a.width, fs * 0.5) / 2)}" '
                           f'fill="{a.color}" opacity="{max(a.opacity, 0.6):g}"/>')  # fmt: skip
            out.append(f'<text x="{_num(x1 + PAD)}" y="{_num(cy + fs / 3)}">{_esc(a.label or "")}</text>')
        out.append("</g>")
        return out


# ----------------------------------------------------------------------------- figure


@dataclass
class Figure:
    """``width`` x ``height`` px, one row of panels of equal width.

    ``height=None``: as tall as the ``equal`` panels need to fill their width,
    within ``min_height`` and ``max_height``.
    """

    width: float = 700.0
    height: float | None = 360.0
    min_height: float = 200.0
    max_height: float = 560.0
    panels: list[Axes] = field(default_factory=list)

    def panel(self) -> Axes:
        """A new panel to the right of the others."""
        ax = Axes()
        self.panels.append(ax)
        return ax

    def svg(self, uid: str, title: str = "") -> str:
        """The figure as one ``<svg>`` element; ``uid`` is its id and prefixes the ids inside it."""
        n = max(1, len(self.panels))
        cell = self.width / n
        height = self.height
        if height is None:
            fits = [ax.fit_height(cell, self.max_height) for ax in self.panels if ax.equal]
            height = float(np.clip(max(fits + [self.min_height]), self.min_height, self.max_height))
        body: list[str] = []
        for k, ax in enumerate(self.panels):
            body += ax.render(k * cell, 0.0, cell, height, f"{uid}-clip{k}")
        w, h = _num(self.width), _num(height)
        return (f'<svg xmlns="http://www.w3.org/2000/svg" class="plot" id="{_esc(uid)}" width="{w}" height="{h}" '
                f'viewBox="0 0 {w} {h}" role="img" aria-label="{_esc(title)}" font-family="{FONT}" '
                f'font-size="{FONT_SIZE:g}" fill="#222">'
                + (f"<title>{_esc(title)}</title>" if title else "")
                + f'<rect width="{w}" height="{h}" fill="#fff"/>' + "".join(body) + "</svg>")  # fmt: skip
