"""Shared fixtures: model folders and a loader for the synthetic-model script."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_models"
SHARED_DATA = ROOT.parent / "shared" / "data"


def shared_model(name: str) -> Path:
    """A model from the shared data folder, or skip the test when it is absent."""
    path = SHARED_DATA / name
    if not path.is_dir():
        pytest.skip(f"shared data {name} not available")
    return path


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def make_synthetic():
    """``make_synthetic(path, **kw) -> pycolmap.Reconstruction`` from scripts/."""
    module = load_script("make_synthetic_model")

    def make(path: Path, **kw):
        args = dict(num_images=8, num_points=120, noise_px=0.5, seed=0, text=False, camera_model="PINHOLE")
        args.update(kw)
        return module.make_synthetic_model(path, **args)

    return make
