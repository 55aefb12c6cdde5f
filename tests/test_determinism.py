"""Same input and options: bit-identical model and report numbers, with any thread count."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import SAMPLES

TIMING = ("time_s", "init_time_s", "read_time_s")


def _numbers(report):
    """The report without timings, the output path and the thread count."""
    if isinstance(report, dict):
        return {
            k: _numbers(v) for k, v in report.items()
            if k not in TIMING and not k.endswith("_time_s") and k not in ("output", "threads")
        }  # fmt: skip
    if isinstance(report, list):
        return [_numbers(v) for v in report]
    return report


def _solve(src, out, threads):
    proc = subprocess.run(
        [sys.executable, "-m", "krot_colmap", "solve", str(src), str(out), "-q", "--threads", str(threads)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.suffix in (".bin", ".txt")}


@pytest.mark.parametrize("model", ["sacre-coeur"])
def test_threads_1_and_2_give_identical_outputs(model, tmp_path):
    a = _solve(SAMPLES / model, tmp_path / "t1", 1)
    b = _solve(SAMPLES / model, tmp_path / "t2", 2)
    assert a.keys() == b.keys() and {"cameras.bin", "images.bin", "points3D.bin"} <= a.keys()
    assert [n for n in a if a[n] != b[n]] == []
    ra = json.loads((tmp_path / "t1" / "report.json").read_text())
    rb = json.loads((tmp_path / "t2" / "report.json").read_text())
    assert _numbers(ra) == _numbers(rb)


def test_command_with_its_open3d_child_reports_as_main_in_process(tmp_path):
    """The command compares in a child process that imported open3d meanwhile
    (krot_colmap.open3d_process); main() called from Python compares here."""
    from krot_colmap.cli import main

    src = SAMPLES / "sacre-coeur"
    _solve(src, tmp_path / "command", 2)
    assert main(["solve", str(src), str(tmp_path / "main"), "-q", "--threads", "2"]) == 0
    rc = json.loads((tmp_path / "command" / "report.json").read_text())
    rm = json.loads((tmp_path / "main" / "report.json").read_text())
    assert rc["compare"]["robust"]["points"]["n"] > 0
    assert _numbers(rc) == _numbers(rm)
    assert (tmp_path / "command" / "compare.ply").read_bytes() == (tmp_path / "main" / "compare.ply").read_bytes()
