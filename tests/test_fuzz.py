"""Fuzz the reader path: random truncations and byte changes of a small binary model.

Every case must end in a clean error (ModelError, ProblemError) or a valid
problem; a crash, hang or huge allocation in pycolmap's C++ reader would take
the interpreter down with it, which is what the structural check prevents.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from conftest import SAMPLES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from krot_colmap.colmap_io import ModelError, extract, read_model
from krot_colmap.problem import ProblemError

FILES = ("cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin")


@pytest.fixture(scope="module")
def small_binary(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz") / "base"
    folder.mkdir()
    pycolmap.Reconstruction(str(SAMPLES / "synthetic-small")).write_binary(str(folder))
    return folder, {name: (folder / name).read_bytes() for name in FILES}


mutation = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0, exclude_max=True)),
    st.tuples(st.just("flip"), st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 7)),
    st.tuples(
        st.just("word"),
        st.floats(0.0, 1.0, exclude_max=True),
        st.sampled_from([0, 1, 7, 17, 2**31 - 1, 2**32 - 1, 2**40, 2**63, 2**64 - 1]),
    ),  # fmt: skip
)


def _mutate(data: bytes, m: tuple) -> bytes:
    pos = int(m[1] * len(data))
    if m[0] == "truncate":
        return data[:pos]
    out = bytearray(data)
    if m[0] == "flip":
        out[pos] ^= 1 << m[2]
    else:
        word = m[2].to_bytes(8, "little")[: min(8, len(data) - pos)]
        out[pos : pos + len(word)] = word
    return bytes(out)


def _apply(folder: Path, originals: dict[str, bytes], target: Path, edits) -> None:
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(folder, target)
    for name, m in edits:
        (target / name).write_bytes(_mutate(originals[name], m))


@settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(edits=st.lists(st.tuples(st.sampled_from(FILES), mutation), min_size=1, max_size=3))
def test_reader_fails_cleanly_or_reads(small_binary, tmp_path, edits):
    folder, originals = small_binary
    target = tmp_path / "case"
    _apply(folder, originals, target, edits)
    try:
        ex = extract(read_model(target))
    except (ModelError, ProblemError) as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    p = ex.problem
    assert p.n_images >= 2 and p.n_points >= 1
    for a in (p.R, p.focal, p.uv):
        assert np.all(np.isfinite(a))


@pytest.mark.parametrize(
    "edits",
    [
        [("frames.bin", ("truncate", 0.3))],
        [
            ("cameras.bin", ("word", 12.5 / 456, 17))
        ],  # model id 17 (EQUIRECTANGULAR): layout refused
        [("images.bin", ("flip", 0.5, 6)), ("points3D.bin", ("truncate", 0.9))],
    ],
)
def test_cli_on_fuzzed_models(small_binary, tmp_path, edits):
    folder, originals = small_binary
    target = tmp_path / "case"
    _apply(folder, originals, target, edits)
    proc = subprocess.run(
        [sys.executable, "-m", "krot_colmap", "solve", str(target), str(tmp_path / "o"), "-q"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode in (0, 2), proc.stderr
    assert "Traceback" not in proc.stderr
    if proc.returncode == 2:
        assert len(proc.stderr.strip().splitlines()) == 1
