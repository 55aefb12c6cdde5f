"""Bad input end to end through the CLI: the corpus of scripts/make_bad_models.py.

Every error case must end with exit 2, one line on stderr, no traceback, no
output folder and the input folder byte-identical; every ok case with exit 0
and a finite model.  Output-side failures (not writable, disk full, Ctrl-C)
are simulated here.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from conftest import SAMPLES, SHARED_DATA, load_script

from krot_colmap.cli import main

CLI = [sys.executable, "-m", "krot_colmap", "solve"]


def _digest(path: Path) -> dict[str, str]:
    if not path.exists():
        return {}
    if path.is_file():
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()}
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        if p.is_file()
        else "dir"
        for p in sorted(path.rglob("*"))
    }


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    cases = load_script("make_bad_models").build_corpus(SAMPLES / "synthetic-small", root)
    return root, {c["name"]: c for c in cases}


def test_corpus_is_complete(corpus):
    _, cases = corpus
    assert len(cases) >= 50
    assert {c["expect"] for c in cases.values()} == {"error", "ok"}


def test_every_error_case_is_one_line_exit_2_and_input_untouched(corpus, tmp_path):
    root, cases = corpus
    errors = [c for c in cases.values() if c["expect"] == "error"]

    def run(c):
        src = root / c["name"]
        before = _digest(src)
        out = tmp_path / c["name"]
        proc = subprocess.run(
            [*CLI, str(src), str(out), "-q"], capture_output=True, text=True, timeout=120
        )
        problems = []
        lines = proc.stderr.strip().splitlines()
        if proc.returncode != 2:
            problems.append(f"exit {proc.returncode}")
        if len(lines) != 1 or "Traceback" in proc.stderr:
            problems.append(f"{len(lines)} stderr lines")
        elif c["needle"] not in lines[0].lower():
            problems.append(f"no {c['needle']!r}")
        if _digest(src) != before:
            problems.append("input changed")
        if out.exists():
            problems.append("output written")
        return (
            f"{c['name']}: {', '.join(problems)}: {proc.stderr.strip()[-300:]}"
            if problems
            else None
        )

    with ThreadPoolExecutor(2) as pool:
        failures = [f for f in pool.map(run, errors) if f]
    assert not [p for p in tmp_path.iterdir()], "leftovers beside the outputs"
    assert not failures, "\n".join(failures)


def _solve_ok(root: Path, name: str, out: Path, capsys) -> dict:
    before = _digest(root / name)
    assert main(["solve", str(root / name), str(out), "-q"]) == 0, capsys.readouterr().err
    assert _digest(root / name) == before
    rec = pycolmap.Reconstruction(str(out))
    assert rec.num_points3D() > 0
    xyz = np.array([p.xyz for p in rec.points3D.values()])
    centres = np.array([rec.images[i].projection_center() for i in rec.reg_image_ids()])
    assert np.all(np.isfinite(xyz)) and np.all(np.isfinite(centres))
    return json.loads((out / "report.json").read_text())


def test_duplicate_observations_are_kept_and_counted(corpus, tmp_path, capsys):
    root, _ = corpus
    for name in ("duplicate_observation", "duplicate_observation_text"):
        report = _solve_ok(root, name, tmp_path / name, capsys)
        assert report["counts"]["duplicate_observations"] == 1
        assert report["counts"]["observations"] == 1201
        assert report["after"]["n_behind"] == 0


def test_points_behind_every_camera_are_reported_and_resolved(corpus, tmp_path, capsys):
    root, _ = corpus
    report = _solve_ok(root, "points_behind_every_camera", tmp_path / "o", capsys)
    assert report["before"]["n_behind"] == report["before"]["n_observations"] > 0
    assert report["after"]["n_behind"] == 0
    assert report["after"]["max_px"] is not None and np.isfinite(report["after"]["max_px"])


def _run_cli(args, **kw):
    return subprocess.run(
        [*CLI, *map(str, args)], capture_output=True, text=True, timeout=300, **kw
    )


def test_output_not_writable(tmp_path, monkeypatch, capsys):
    parent = tmp_path / "locked"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        if os.geteuid() == 0:  # root ignores permission bits: deny what they would deny
            import krot_colmap.output

            real = os.access
            monkeypatch.setattr(
                krot_colmap.output.os, "access",
                lambda path, mode: False if Path(path) == parent.resolve() and mode & os.W_OK else real(path, mode),
            )  # fmt: skip
            assert main(["solve", str(SAMPLES / "crane-mast"), str(parent / "out"), "-q"]) == 2
            err = capsys.readouterr().err
        else:
            proc = _run_cli([SAMPLES / "crane-mast", parent / "out", "-q"])
            assert proc.returncode == 2
            err = proc.stderr
    finally:
        parent.chmod(0o755)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "not writable" in lines[0], err
    assert list(parent.iterdir()) == []


def test_output_is_a_file(tmp_path):
    target = tmp_path / "out"
    target.write_text("mine")
    proc = _run_cli([SAMPLES / "crane-mast", target, "-q"])
    assert proc.returncode == 2 and "not a folder" in proc.stderr and target.read_text() == "mine"


def _small_disk():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))


def test_disk_full_leaves_nothing(tmp_path):
    # pycolmap's writers swallow failed writes: the read-back check must catch them
    src = tmp_path / "in"
    shutil.copytree(SAMPLES / "synthetic-small", src)
    before = _digest(src)
    out = tmp_path / "out"
    proc = _run_cli([src, out, "-q"], preexec_fn=_small_disk)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "incomplete" in lines[0] or "too large" in lines[0].lower()
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]
    assert _digest(src) == before


def _big_model(tmp_path_factory) -> Path:
    shared = SHARED_DATA / "sceaux-castle" / "model"
    if shared.is_dir():
        return shared
    path = tmp_path_factory.mktemp("big") / "model"
    load_script("make_synthetic_model").make_synthetic_model(
        path, num_images=40, num_points=3000, noise_px=1.0, seed=3
    )
    return path


def test_sigint_during_the_solve_leaves_nothing(tmp_path_factory, tmp_path):
    src = _big_model(tmp_path_factory)
    out = tmp_path / "out"
    # a shell that starts this run in the background (no job control) leaves
    # SIGINT ignored, and an ignored SIGINT stays ignored in the child: restore it
    proc = subprocess.Popen(
        [*CLI, str(src), str(out)], stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    deadline = time.monotonic() + 120
    seen = []
    for line in proc.stderr:  # wait until the solver runs
        seen.append(line)
        if "init (" in line or time.monotonic() > deadline:
            break
    # the solve after this line takes about 1.6 s on a 2-core machine: interrupt early in it
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    rc = proc.wait(timeout=120)
    assert rc == 130, "".join(seen) + rest
    errors = [ln for ln in rest.strip().splitlines() if "INFO" not in ln]
    assert errors == ["krot-colmap: interrupted; nothing was written"], rest
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_a_ctrl_c_that_a_callback_swallowed_still_ends_the_command(tmp_path, monkeypatch, capsys):
    """A Ctrl-C in a ctypes callback of numba's compiler (a first run) is printed there
    and dropped, and the compile fails with an unrelated error: the command still
    reports the interrupt in one line, exits 130 and writes nothing."""
    from krot_colmap import cli, pipeline

    seen = cli._Interrupts()
    monkeypatch.setattr(cli, "_interrupts", seen)

    def failing_compile(*args, **kwargs):
        seen.seen = True  # what the SIGINT handler records before raising
        raise RuntimeError("no compiled object yet for <Library '_refine_chunked'>")

    monkeypatch.setattr(pipeline, "solve_model", failing_compile)
    out = tmp_path / "out"
    assert main(["solve", str(SAMPLES / "sacre-coeur"), str(out), "--quiet"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["krot-colmap: interrupted; nothing was written"]
    monkeypatch.undo()

    # no error at all after the swallowed interrupt: the next step raises it, before the writing
    seen = cli._Interrupts()
    seen.seen = True
    monkeypatch.setattr(cli, "_interrupts", seen)
    assert main(["solve", str(SAMPLES / "sacre-coeur"), str(out), "--quiet"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["krot-colmap: interrupted; nothing was written"]
    assert not out.exists() and list(tmp_path.iterdir()) == []

    # its echoes (the callback's report, a half-built object's destructor) stay off stderr
    reports = []
    hook = cli._Interrupts()._hook(reports.append)
    ki = type("U", (), {"exc_type": KeyboardInterrupt})()
    other = type("U", (), {"exc_type": AttributeError})()
    hook(ki)
    hook(other)
    assert reports == [other]  # before an interrupt, other reports pass
    quiet = cli._Interrupts()
    quiet.seen = True
    quiet._hook(reports.append)(other)
    assert reports == [other]


def test_a_ctrl_c_after_the_model_is_written_changes_nothing(tmp_path, capsys, monkeypatch):
    """Once the model is written, a Ctrl-C (here as the summary prints) is ignored: the
    command ends as it would have, exit 0 with its output in place, and does not say
    that nothing was written."""
    from krot_colmap import cli, pipeline

    seen = cli._Interrupts()
    monkeypatch.setattr(cli, "_interrupts", seen)
    real_summary = pipeline.summary

    def interrupted_summary(report):
        os.kill(os.getpid(), signal.SIGINT)
        return real_summary(report)

    monkeypatch.setattr(pipeline, "summary", interrupted_summary)
    previous, previous_hook = signal.getsignal(signal.SIGINT), sys.unraisablehook
    out = tmp_path / "out"
    try:
        seen.install()
        assert signal.getsignal(signal.SIGINT) == seen._on_sigint
        assert main(["solve", str(SAMPLES / "sacre-coeur"), str(out), "--json-only"]) == 0
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook
    captured = capsys.readouterr()
    assert f"wrote {out}" in captured.out and "interrupted" not in captured.err
    assert (out / "report.json").is_file() and (out / "images.bin").is_file()


def test_a_ctrl_c_in_the_solve_waits_for_a_safe_point_and_a_second_one_does_not():
    """During the steps that call kernels the first SIGINT is only recorded (raised
    inside numba's dispatcher it could crash the process), and raised at the next
    safe point: the end of a sweep or the start of a step.  A second one, or one in
    another step (the writing), raises at once."""
    from krot_colmap import cli

    seen = cli._Interrupts()
    step = seen.checked(None)
    sweep = seen.checked_sweep(None)
    step("sweeps")
    seen._on_sigint(signal.SIGINT, None)  # deferred: returns
    assert seen.seen
    with pytest.raises(KeyboardInterrupt):
        sweep(1, 2.0)
    with pytest.raises(KeyboardInterrupt):
        step("writing the model")
    with pytest.raises(KeyboardInterrupt):
        seen._on_sigint(signal.SIGINT, None)  # the second one

    seen = cli._Interrupts()
    step = seen.checked(None)
    step("init")
    sweep = seen.checked_sweep(None)
    sweep(1, 2.0)  # nothing recorded: goes on
    step("writing the model")
    with pytest.raises(KeyboardInterrupt):
        seen._on_sigint(signal.SIGINT, None)  # not a deferred step: at once
