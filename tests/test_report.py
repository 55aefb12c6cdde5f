"""report.html, report.json extras, the ``report`` command, overlays, module boundaries."""

from __future__ import annotations

import json
import re
import shutil
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SAMPLES, shared_model

from krot_colmap.cli import main
from krot_colmap.model_report import per_image_stats, per_track_length_stats, report_model
from krot_colmap.problem import build_problem

PLOTS = ("histogram", "per-image", "convergence", "views")
SVG = "{http://www.w3.org/2000/svg}"


class _Checker(HTMLParser):
    """Strict enough: balanced non-void tags, a doctype, the images and inline SVGs."""

    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.doctype = False
        self.images: dict[str, str] = {}
        self.svgs: list[str] = []
        self.links: list[str] = []

    def handle_decl(self, decl):
        self.doctype = decl.lower() == "doctype html"

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images[a.get("id", "")] = a.get("src", "")
        if tag == "svg":
            self.svgs.append(a.get("id", ""))
        if tag == "a":
            self.links.append(a.get("href", ""))
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}> with open {self.stack[-3:]}")
        else:
            self.stack.pop()


def check_html(text: str) -> _Checker:
    c = _Checker()
    c.feed(text)
    c.close()
    assert c.doctype, "no <!DOCTYPE html>"
    assert not c.errors, c.errors
    assert not c.stack, f"unclosed {c.stack}"
    assert not re.search(r'(src|href)="(https?:)?//', text), "external resource"
    return c


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "solved"
    assert main(["solve", str(SAMPLES / "synthetic-small"), str(out), "-q"]) == 0
    return out, json.loads((out / "report.json").read_text())


def plot_svgs(text: str) -> dict[str, ET.Element]:
    """The page's inline ``<svg id="plot-...">`` figures, each parsed as XML on its own."""
    return {  # well-formed XML, or a ParseError
        m.group(1): ET.fromstring(m.group(0))
        for m in re.finditer(r'<svg\b[^>]*\bid="plot-([\w-]+)".*?</svg>', text, re.S)
    }


def _texts(svg: ET.Element) -> list[str]:
    return ["".join(t.itertext()) for t in svg.iter(f"{SVG}text")]


def _d(svg: ET.Element, **attrs) -> list[str]:
    """Path data of the paths with these attributes."""
    return [p.get("d", "") for p in svg.iter(f"{SVG}path") if all(p.get(k) == v for k, v in attrs.items())]


def check_svg(svg: ET.Element, xlabel: str, ylabel: str) -> list[str]:
    """Size, background, frame and axis labels of one figure; its texts."""
    assert svg.tag == f"{SVG}svg"
    w, h = float(svg.get("width")), float(svg.get("height"))
    assert 600 <= w <= 1600 and 150 <= h <= 600, (w, h)
    assert svg.get("viewBox") == f"0 0 {svg.get('width')} {svg.get('height')}"
    texts = _texts(svg)
    assert xlabel in texts and ylabel in texts, texts
    numbers = [t for t in texts if re.fullmatch(r"-?\d+(\.\d+)?", t)]
    assert len(numbers) >= 4, texts  # tick labels on both axes
    assert svg.findall(f".//{SVG}clipPath"), "no clip path around the data"
    return texts


def test_html_is_valid_and_has_every_plot(solved):
    out, report = solved
    text = (out / "report.html").read_text(encoding="utf-8")
    c = check_html(text)
    assert not c.images, "plots are inline SVG, not images"
    assert c.svgs == [f"plot-{name}" for name in PLOTS]
    svgs = plot_svgs(text)
    assert list(svgs) == list(PLOTS)
    assert f"{report['before']['max_px']:.4f}" in text and f"{report['after']['max_px']:.4f}" in text
    assert "compare.ply" in c.links

    hist = svgs["histogram"]
    texts = check_svg(hist, "reprojection error per observation [px] (dashed: max)", "observations")
    assert {"before (input)", "after (solved)"} <= set(texts)
    for color in ("#1f77b4", "#d62728"):  # a step outline per model (60 bins), a dashed line at its max
        assert any(d.count("L") >= 100 for d in _d(hist, stroke=color, fill="none")), color
        assert any(d.count("V") == 1 for d in _d(hist, stroke=color, **{"stroke-dasharray": "5 3"})), color
    assert any(t in texts for t in ("0.01", "0.1", "1")), "log x: ticks at powers of ten"

    bars = svgs["per-image"]
    texts = check_svg(bars, "image_id", "max error [px]")
    n_images = report["counts"]["images"]
    for color in ("#1f77b4", "#d62728"):
        (d,) = _d(bars, fill=color, stroke="none")
        assert d.count("z") == n_images, color  # one bar per image and model
    assert [str(i) for i in range(1, n_images + 1)] == [t for t in texts if t.isdigit() and int(t) <= n_images][:n_images]

    conv = svgs["convergence"]
    texts = check_svg(conv, "step (0 = start)" if report["solver"]["global_steps"] else "sweep (0 = start)",
                      "max error [px]")  # fmt: skip
    assert f"certified optimum: {report['after']['max_px']:.4f} px" in texts
    history = report["solver"]["history"]
    line = [d for d in _d(conv, stroke="#1f77b4", fill="none") if d.startswith("M")]
    assert line and line[0].count("L") == len(history) - 1 - report["solver"]["global_steps"]

    views = svgs["views"]
    check_svg(views, "main horizontal axis", "up")
    texts = _texts(views)
    assert {"top-down", "side", "second horizontal axis", "original points", "solved cameras"} <= set(texts)
    assert len(views.findall(f".//{SVG}clipPath")) == 2
    dots = _d(views, **{"stroke-linecap": "round"})
    assert len(dots) == 4 and all(d.count("M") > 10 for d in dots)  # two clouds in two panels


def test_svg_ids_are_unique_on_the_page(solved):
    out, _ = solved
    ids = re.findall(r'\bid="([^"]+)"', (out / "report.html").read_text(encoding="utf-8"))
    assert len(ids) == len(set(ids)) > len(PLOTS)


def test_report_json_keeps_old_keys_and_adds_compare(solved):
    out, report = solved
    for key in ("input", "output", "before", "init", "after", "solver", "counts", "options", "versions"):
        assert key in report
    c = report["compare"]
    assert c["n_points"] == report["counts"]["points"] and c["n_cameras"] == report["counts"]["images"]
    for part in ("points", "cameras"):
        for key in ("rmse", "median", "p90", "max", "rmse_rel", "median_rel", "p90_rel", "max_rel"):
            assert np.isfinite(c[part][key])
    assert c["chamfer"]["chamfer"] > 0 and c["robust"]["scale"] > 0
    assert (out / "compare.ply").stat().st_size > 0
    assert "bundle_adjust" not in report and "overlays" not in report
    assert set(report["files"]) == {"report.html", "compare.ply"}


def test_report_command_matches_solve(solved, tmp_path, capsys):
    out, report = solved
    dst = tmp_path / "r"
    assert main(["report", str(out), "--reference", str(SAMPLES / "synthetic-small"), "--out", str(dst)]) == 0
    printed = capsys.readouterr().out
    assert "track" in printed and "image_id" in printed
    r = json.loads((dst / "report.json").read_text())
    assert r["reference_stats"]["overall"] == report["before"]
    assert r["stats"]["overall"]["max_px"] == pytest.approx(report["after"]["max_px"], rel=1e-9)
    assert r["compare"]["points"]["rmse"] == pytest.approx(report["compare"]["points"]["rmse"], rel=1e-6)
    assert len(r["stats"]["per_image"]) == report["counts"]["images"]
    assert sum(x["n_points"] for x in r["stats"]["per_track_length"]) == report["counts"]["points"]
    check_html((dst / "report.html").read_text(encoding="utf-8"))


def test_report_of_a_model_against_itself_is_zero(capsys):
    model = str(SAMPLES / "crane-mast")
    r = report_model(model, reference=model)
    for part in ("points", "cameras"):
        assert all(r["compare"][part][k] < 1e-12 for k in ("rmse_rel", "median_rel", "p90_rel", "max_rel"))
    assert r["compare"]["chamfer"]["chamfer_rel"] < 1e-12
    assert r["stats"] == r["reference_stats"]
    assert main(["report", model, "--reference", model, "-q"]) == 0
    assert "model vs reference: points RMSE" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, needle",
    [
        (["report", "no/such/model"], "no such folder"),
        (["report", str(SAMPLES / "crane-mast"), "--images", str(SAMPLES)], "needs --out"),
        (["report", str(SAMPLES / "crane-mast"), "--out", str(SAMPLES / "crane-mast" / "r")], "inside"),
        (["report", str(SAMPLES / "crane-mast"), "--reference", "no/such/ref"], "no such folder"),
    ],
)
def test_report_bad_input_is_one_line_exit_2(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (SAMPLES / "crane-mast" / "r").exists()


def test_per_image_and_per_track_length_stats():
    # point 0 is seen by images 0, 1, 2 (track length 3), points 1 and 2 by images 0, 1
    obs_image = np.array([0, 1, 2, 0, 1, 0, 1])
    obs_point = np.array([0, 0, 0, 1, 1, 2, 2])
    p = build_problem(
        np.stack([np.eye(3)] * 3), np.ones((3, 2)), np.zeros((7, 2)), obs_image, obs_point,
        np.array([11, 12, 13]), np.array([101, 102, 103]),
    )  # fmt: skip
    errors = np.array([1.0, 2.0, np.inf, 3.0, 4.0, 5.0, 6.0])
    s = per_image_stats(p, errors)
    assert s["image_id"].tolist() == [11, 12, 13]
    assert s["n_observations"].tolist() == [3, 3, 1] and s["n_behind"].tolist() == [0, 0, 1]
    assert s["max_px"][:2].tolist() == [5.0, 6.0] and s["mean_px"][:2].tolist() == [3.0, 4.0]
    assert np.isnan(s["max_px"][2]) and np.isnan(s["mean_px"][2])
    t = {r["track_length"]: r for r in per_track_length_stats(p, errors)}
    assert set(t) == {"2", "3"}
    assert t["2"]["n_points"] == 2 and t["2"]["max_px"] == 6.0 and t["2"]["mean_px"] == 4.5
    assert t["3"]["n_points"] == 1 and t["3"]["max_px"] == 2.0 and t["3"]["n_behind"] == 1


def test_only_one_module_imports_open3d_cv2_and_none_matplotlib():
    owners = {"open3d": "compare.py", "cv2": "overlays.py"}
    for path in sorted((ROOT / "krot_colmap").rglob("*.py")):
        text = path.read_text()
        for module, owner in owners.items():
            if re.search(rf"^\s*(import|from)\s+{module}\b", text, re.M):
                assert path.name == owner, f"{path.name} imports {module}"
        assert not re.search(r"^\s*(import|from)\s+matplotlib\b", text, re.M), f"{path.name} imports matplotlib"
    for module in ("open3d", "cv2"):  # and only lazily, inside functions
        owner = ROOT / "krot_colmap" / owners[module]
        assert not re.search(rf"^(import|from)\s+{module}\b", owner.read_text(), re.M)


@pytest.fixture(scope="module")
def with_images(tmp_path_factory):
    photos = shared_model("sacre-coeur/images")
    src = tmp_path_factory.mktemp("in") / "sacre-coeur"
    shutil.copytree(SAMPLES / "sacre-coeur", src)
    out = tmp_path_factory.mktemp("out") / "solved"
    assert main(["solve", str(src), str(out), "-q", "--images", str(photos), "--num-overlays", "3"]) == 0
    return photos, src, out, json.loads((out / "report.json").read_text())


def _check_overlay(file: Path, photo: Path):
    import cv2  # tests may read what the package wrote

    drawn = cv2.imread(str(file))
    original = cv2.imread(str(photo))
    assert drawn is not None and drawn.shape == original.shape
    changed = np.any(np.abs(drawn.astype(int) - original.astype(int)) > 60, axis=2).mean()
    assert 0.001 < changed < 0.5  # keypoints and vectors drawn, the photo still there


def test_overlays_for_the_worst_images(with_images):
    photos, _, out, report = with_images
    ov = report["overlays"]
    assert len(ov) == 3
    per_image = {}
    for w in ov:
        assert (out / w["file"]).is_file() and w["file"].startswith("overlays/")
        assert w["file"].endswith(".jpg") and w["magnification"] >= 1
        _check_overlay(out / w["file"], photos / w["name"])
        per_image[w["image_id"]] = w
    c = check_html((out / "report.html").read_text(encoding="utf-8"))
    assert {w["file"] for w in ov} <= set(c.links)


def test_report_command_overlays_with_reference(with_images, tmp_path):
    photos, src, out, _ = with_images
    dst = tmp_path / "r"
    args = ["report", str(out), "--reference", str(src), "--images", str(photos), "--out", str(dst), "-q"]
    assert main([*args, "--num-overlays", "2"]) == 0
    r = json.loads((dst / "report.json").read_text())
    assert len(r["overlays"]) == 2 and (dst / "compare.ply").is_file()
    for w in r["overlays"]:
        _check_overlay(dst / w["file"], photos / w["name"])
