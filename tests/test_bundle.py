"""``solve --bundle-adjust`` and the pass-through of pycolmap's BundleAdjustmentOptions."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pycolmap
import pytest

from krot_colmap.bundle import BundleOptions, bundle_adjust, pycolmap_options
from krot_colmap.cli import main


@pytest.fixture(scope="module")
def noisy(tmp_path_factory, make_synthetic):
    path = tmp_path_factory.mktemp("noisy") / "model"
    make_synthetic(path, num_images=8, num_points=200, noise_px=1.0, seed=5)
    return path


@pytest.fixture(scope="module")
def solved_ba(noisy, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "solved"
    proc = subprocess.run(
        [sys.executable, "-m", "krot_colmap", "solve", str(noisy), str(out), "--bundle-adjust"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "report.json").read_text()), proc


def test_bundle_adjust_lowers_the_mean_error(solved_ba):
    _, report, _ = solved_ba
    ba = report["bundle_adjust"]["from_solved"]
    assert ba["before"] == report["after"]
    assert ba["after"]["mean_px"] < 0.9 * report["after"]["mean_px"]
    assert ba["after"]["rmse_px"] < report["after"]["rmse_px"]
    assert ba["usable"] and ba["final_cost"] < ba["initial_cost"]
    # the global start reaches the same least-squares optimum as the input's own start
    ref = report["bundle_adjust"]["from_input"]
    assert ba["after"]["mean_px"] == pytest.approx(ref["after"]["mean_px"], rel=1e-3)
    assert ba["compare_to_ba_from_input"]["points"]["rmse_rel"] < 1e-3
    assert ba["compare"]["points"]["rmse_rel"] < 0.05


def test_ba_model_is_written_with_the_same_ids(solved_ba, noisy):
    out, report, _ = solved_ba
    a = pycolmap.Reconstruction(str(noisy))
    b = pycolmap.Reconstruction(str(out / "ba"))
    assert sorted(a.images) == sorted(b.images) and set(b.point3D_ids()) <= set(a.point3D_ids())
    assert report["bundle_adjust"]["from_solved"]["output"] == "ba"
    assert "BA from solved" in (out / "report.html").read_text()


def test_no_pycolmap_log_or_progress_bar_when_not_a_terminal(solved_ba):
    _, _, proc = solved_ba
    assert not re.search(r"^[IWE]\d{8} ", proc.stderr, re.M), proc.stderr  # glog lines
    assert "\r" not in proc.stderr
    assert "BA from solved" in proc.stdout


def test_options_pass_through():
    o = pycolmap_options(
        BundleOptions(
            refine_focal_length=False, refine_extra_params=False, refine_rotations=False, loss="huber",
            loss_scale=2.0, max_iterations=7,
            extra=(("ceres.solver_options.function_tolerance", "1e-9"), ("min_track_length", "3")),
        )
    )  # fmt: skip
    assert not o.refine_focal_length and not o.refine_extra_params
    assert o.constant_rig_from_world_rotation
    assert o.ceres.loss_function_type == pycolmap.LossFunctionType.HUBER
    assert o.ceres.loss_function_scale == 2.0 and o.ceres.solver_options.max_num_iterations == 7
    assert o.ceres.solver_options.function_tolerance == 1e-9 and o.min_track_length == 3
    for bad in (("no_such_option", "1"), ("refine_focal_length", "maybe"), ("ceres.loss_function_type", "l7")):
        with pytest.raises(ValueError):
            pycolmap_options(BundleOptions(extra=(bad,)))


def test_fixed_intrinsics_and_rotations_stay_fixed(noisy):
    rec = pycolmap.Reconstruction(str(noisy))
    opts = BundleOptions(refine_focal_length=False, refine_extra_params=False, refine_rotations=False)
    out, info = bundle_adjust(rec, opts)
    assert info["usable"]
    for camera_id, cam in rec.cameras.items():
        assert np.array_equal(out.cameras[camera_id].params, cam.params)
    for image_id, img in rec.images.items():
        qa = img.cam_from_world().rotation.quat
        qb = out.images[image_id].cam_from_world().rotation.quat
        assert np.allclose(qa, qb, atol=1e-12)
    # the input reconstruction is not touched
    assert np.array_equal(
        pycolmap.Reconstruction(str(noisy)).points3D[next(iter(rec.point3D_ids()))].xyz,
        rec.points3D[next(iter(rec.point3D_ids()))].xyz,
    )


def test_bad_ba_option_is_one_line_exit_2(noisy, tmp_path, capsys):
    code = main(["solve", str(noisy), str(tmp_path / "o"), "-q", "--bundle-adjust", "--ba-option", "nope=1"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]
    assert not (tmp_path / "o").exists()
