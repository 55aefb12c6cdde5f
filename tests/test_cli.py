"""End to end through the command line: outputs, preservation, errors."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from conftest import SAMPLES

from krot_colmap.cli import main


def _digest(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()
    }


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    src = tmp_path_factory.mktemp("in") / "sacre-coeur"
    shutil.copytree(SAMPLES / "sacre-coeur", src)
    before = _digest(src)
    out = tmp_path_factory.mktemp("out") / "solved"
    assert main(["solve", str(src), str(out), "-q"]) == 0
    return src, out, before


def test_input_is_untouched(solved):
    src, _, before = solved
    assert _digest(src) == before


def test_written_model_keeps_ids_rotations_cameras_tracks(solved):
    src, out, _ = solved
    a = pycolmap.Reconstruction(str(src))
    b = pycolmap.Reconstruction(str(out))
    assert sorted(a.images) == sorted(b.images)
    for image_id, img in a.images.items():
        other = b.images[image_id]
        assert other.name == img.name and other.camera_id == img.camera_id
        assert np.array_equal(other.cam_from_world().rotation.quat, img.cam_from_world().rotation.quat)
        assert other.num_points2D() == img.num_points2D()
    for camera_id, cam in a.cameras.items():
        assert np.array_equal(b.cameras[camera_id].params, cam.params)
        assert b.cameras[camera_id].model == cam.model
    assert set(b.point3D_ids()) <= set(a.point3D_ids())
    for point3D_id in b.point3D_ids():
        ta = sorted((e.image_id, e.point2D_idx) for e in a.points3D[point3D_id].track.elements)
        tb = sorted((e.image_id, e.point2D_idx) for e in b.points3D[point3D_id].track.elements)
        assert ta == tb
        assert np.array_equal(a.points3D[point3D_id].color, b.points3D[point3D_id].color)


def test_report_fields(solved):
    _, out, _ = solved
    report = json.loads((out / "report.json").read_text())
    for stage in ("before", "init", "after"):
        for key in ("max_px", "mean_px", "median_px", "rmse_px", "n_observations", "n_behind"):
            assert key in report[stage]
    for key in ("sweeps", "time_s", "init_time_s", "certified", "stationarity", "history"):
        assert key in report["solver"]
    assert report["solver"]["certified"] is True
    assert report["after"]["max_px"] < report["before"]["max_px"]
    assert report["after"]["n_behind"] == 0
    assert report["counts"]["observations"] == 5767
    assert report["options"]["solver"]["norm"] == "2"
    assert "pycolmap" in report["versions"]


def test_aligned_to_input_camera_centres(solved):
    src, out, _ = solved
    a = pycolmap.Reconstruction(str(src))
    b = pycolmap.Reconstruction(str(out))
    ca = np.array([a.images[i].projection_center() for i in sorted(a.images)])
    cb = np.array([b.images[i].projection_center() for i in sorted(a.images)])
    assert np.linalg.norm(ca - cb, axis=1).mean() < 0.2 * np.linalg.norm(ca - ca.mean(0), axis=1).mean()


def test_text_output_and_input_init(tmp_path):
    out = tmp_path / "o"
    assert main(["solve", str(SAMPLES / "crane-mast"), str(out), "--text", "--init", "input", "-q"]) == 0
    assert (out / "points3D.txt").is_file() and not (out / "points3D.bin").exists()
    rec = pycolmap.Reconstruction(str(out))
    assert rec.num_reg_images() == 8
    report = json.loads((out / "report.json").read_text())
    assert report["options"]["init"] == "input"


def test_global_steps_option_reaches_the_solver(tmp_path):
    counts = {}
    for n in ("0", "8"):
        out = tmp_path / f"g{n}"
        assert main(["solve", str(SAMPLES / "crane-mast"), str(out), "--init", "input", "--json-only",
                     "--global-steps", n, "-q"]) == 0  # fmt: skip
        report = json.loads((out / "report.json").read_text())
        assert report["options"]["solver"]["global_steps"] == int(n)
        counts[n] = report["solver"]["global_steps"]
        assert report["solver"]["certified"] is True
    assert counts["0"] == 0
    assert 0 <= counts["8"] <= 8


def test_time_limit_writes_the_solution_so_far_as_not_certified(tmp_path, capsys):
    out = tmp_path / "o"
    # the first sweep alone takes longer than this: the solve stops after it
    assert main(["solve", str(SAMPLES / "sacre-coeur"), str(out), "--json-only", "--time-limit", "1e-6"]) == 0
    s = json.loads((out / "report.json").read_text())["solver"]
    assert s["time_limited"] is True and s["certified"] is False and s["sweeps"] == 1
    assert s["history"][-1] <= s["history"][0]  # the max error never rises
    assert "NOT certified (stopped at the time limit" in capsys.readouterr().out
    free = tmp_path / "f"
    assert main(["solve", str(SAMPLES / "crane-mast"), str(free), "--json-only", "-q"]) == 0
    s = json.loads((free / "report.json").read_text())["solver"]
    assert s["time_limited"] is False and s["certified"] is True


def test_json_only_writes_the_model_and_report_json_alone(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["solve", str(SAMPLES / "crane-mast"), str(out), "--json-only", "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin", "report.json"]
    )
    report = json.loads((out / "report.json").read_text())
    assert "compare" not in report and report["options"]["extras"] is False
    assert main(["solve", str(SAMPLES / "crane-mast"), str(tmp_path / "p"), "--json-only", "--bundle-adjust"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--json-only" in err[0]


def test_refuses_non_empty_output_and_overwrites_on_request(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["solve", str(SAMPLES / "crane-mast"), str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not empty" in err[0]
    assert (out / "keep.txt").read_text() == "mine"
    assert main(["solve", str(SAMPLES / "crane-mast"), str(out), "-q", "--overwrite"]) == 0
    assert not (out / "keep.txt").exists() and (out / "report.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(
    "make_args, needle",
    [
        (lambda tmp: ["solve", str(tmp / "missing"), str(tmp / "o")], "no such folder"),
        (lambda tmp: ["solve", str(tmp), str(tmp / "o")], "inside the input"),
        (lambda tmp: ["solve", str(SAMPLES / "crane-mast"), str(SAMPLES / "crane-mast")], "is the input"),
        (lambda tmp: ["solve", str(SAMPLES / "crane-mast"), str(SAMPLES)], "contains the input"),
        (lambda tmp: ["solve", str(SAMPLES / "crane-mast"), str(tmp / "o"), "--norm", "3"], "invalid choice"),
        (lambda tmp: ["solve", str(SAMPLES / "crane-mast"), str(tmp / "o"), "--global-steps", "-1"], ">= 0"),
        (lambda tmp: ["solve", str(SAMPLES / "crane-mast"), str(tmp / "o"), "--time-limit", "-1"], ">= 0"),
        (lambda tmp: ["solve", str(SAMPLES / "crane-mast"), str(tmp / "o"), "--time-limit", "nan"], ">= 0"),
    ],
)
def test_bad_usage_is_one_line_exit_2(tmp_path, make_args, needle):
    (tmp_path / "empty").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "krot_colmap", *make_args(tmp_path), "-q"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_empty_folder_and_partial_model(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["solve", str(empty), str(tmp_path / "o1"), "-q"]) == 2
    assert "empty folder" in capsys.readouterr().err
    partial = tmp_path / "partial"
    partial.mkdir()
    shutil.copy(SAMPLES / "crane-mast" / "cameras.txt", partial)
    assert main(["solve", str(partial), str(tmp_path / "o2"), "-q"]) == 2
    assert "missing" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_help_lists_options():
    proc = subprocess.run(
        [sys.executable, "-m", "krot_colmap", "solve", "--help"], capture_output=True, text=True, check=True
    )
    for flag in ("--norm", "--init", "--threads", "--text", "--overwrite", "--no-align", "--global-steps",
                 "--time-limit"):
        assert flag in proc.stdout


def test_command_skips_numba_probes_and_scipy_and_cffi_still_import():
    """The command's process loads numba without probing scipy's BLAS or cffi;
    kernels run, and scipy and cffi import normally afterwards."""
    code = (
        "from krot_colmap.cli import _numba_without_probes\n"
        "_numba_without_probes()\n"
        "import numba.np.arraymath as am, numba.core.typing.cffi_utils as cu, sys\n"
        "assert not am._HAVE_BLAS and not cu.SUPPORTED\n"
        "assert not any(m.split('.')[0] in ('scipy', 'cffi') for m in sys.modules)\n"
        "import numpy as np\n"
        "from krot_colmap.kernels.residuals import depths\n"
        "out = np.empty(1)\n"
        "depths(np.eye(3)[None], np.zeros(1, np.int64), np.zeros(1, np.int64), np.array([[0.0, 0.0, 2.0]]),"
        " np.array([[0.0, 0.0, 1.0]]), out)\n"
        "assert out[0] == 3.0\n"
        "import scipy.linalg\n"
        "import cffi\n"
        "print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]
