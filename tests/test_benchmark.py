"""The benchmark script runs on a tiny case and writes its JSON and Markdown.

Not a timed test: nothing here asserts on speed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from conftest import load_script

ROOT = Path(__file__).resolve().parents[1]


def test_benchmark_quick_writes_json_and_markdown(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run(
        [
            sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--out", str(out),
            "--only", "kernel,tower,scaling", "--sizes", "tiny-2k", "--runs", "1",
        ],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads((out / "benchmark.json").read_text())
    for key in ("meta", "kernel", "tower", "scaling", "summary", "notes"):
        assert key in res, key
    for section in ("kernel", "tower", "scaling"):
        assert "error" not in res[section], res[section].get("error")
    k = res["kernel"]
    assert k["mean_us_batch"] > 0 and k["fdm_iters_max"] >= 1
    assert k["ref_max_rel_diff"] < 1e-3  # our triangulations agree with Clarabel's
    tw = res["tower"]
    assert tw["reference"]["value_px"] > 0 and tw["reference"]["source"]
    assert set(tw["paper_init"]) >= {"1"}
    # single kernels at 1 and at all threads, where there is more than one
    scaling = tw.get("kernel_scaling")
    assert (scaling is None) == (res["meta"]["numba_threads"] == 1)
    if scaling is not None:
        assert set(scaling) == {"compute_bound_loop", "throughput_bound_loop", "residuals", "schur_system"}
        assert all(v["one_s"] > 0 and v["all_s"] > 0 and v["ratio"] > 0 for v in scaling.values())
        assert "single kernels in this run" in (out / "benchmark.md").read_text()
    assert "error" not in tw["profile"], tw["profile"]  # it uses private solver API
    assert set(tw["peers"]) == {"convex_bisection", "glomap_positioner", "bundle_adjustment"}
    for name, peer in tw["peers"].items():
        assert "error" not in peer, (name, peer)
        assert peer["time_s"] > 0
    rows = res["scaling"]["rows"]
    assert rows and rows[0]["n_obs"] > 0 and rows[0]["peak_rss_mb"] > 0
    # a certified solve of the tiny scene is proven within 0.1 % of the optimum
    assert rows[0]["certified"] and rows[0]["convex_bound"]["proven"] is True
    assert all({"item", "figure", "baseline", "ratio", "target", "met"} <= set(r) for r in res["summary"])
    assert any(r["target"] != "—" for r in res["summary"])

    # the machine was probed before each section and at the end
    probes = res["meta"]["probes"]
    assert list(probes) == ["kernel", "tower", "scaling", "end"]
    for p in probes.values():
        assert p["fma_ns"] > 0 and p["dense_gflops"] > 0 and p["stream_gbs"] > 0 and p["load"]

    md = (out / "benchmark.md").read_text()
    for heading in ("# krot_colmap benchmark", "## Summary", "## Triangulation kernel", "## Tower solve",
                    "## Scaling", "## Numba compilation", "## Machine", "## Notes"):  # fmt: skip
        assert heading in md, heading
    assert "| item | figure | baseline | ratio | target | met | notes |" in md
    assert "within 0.1 % of the optimum (convex bound)" in md and "proven: the tracks of" in md
    assert str(ROOT) not in md  # no absolute paths of this machine


def test_reference_cache_is_seeded_and_reused(tmp_path):
    out = tmp_path / "bench"
    base = [sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--out", str(out),
            "--only", "tower", "--no-peers", "--runs", "1"]  # fmt: skip
    seeded = subprocess.run(
        base + ["--reference-value", "1.2886", "--reference-source", "test value"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert seeded.returncode == 0, seeded.stderr[-2000:]
    cache = json.loads((out / "cache" / "reference.json").read_text())
    (entry,) = cache.values()
    assert entry["value_px"] == 1.2886 and entry["source"] == "test value"
    again = subprocess.run(base, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    ref = json.loads((out / "benchmark.json").read_text())["tower"]["reference"]
    assert ref["cached"] and ref["source"] == "test value"


def test_track_bound_proves_the_optimum_and_refuses_the_start():
    benchmark = load_script("benchmark")
    bench_ref, bench_synth = benchmark.bench_ref, benchmark.bench_synth
    from krot_colmap.init import initial_solution
    from krot_colmap.options import SolverOptions
    from krot_colmap.solver import residuals, solve

    problem, _, _ = bench_synth.synthetic_problem(8, 400, 5.0, seed=0)
    t0, X0 = initial_solution(problem)
    start = residuals(problem, t0, X0)
    res = solve(problem, t0, X0, SolverOptions(norm="2"))
    assert res.certified and res.errors.max() < 0.99 * start.max()
    at_start = bench_ref.track_bound(problem, start)
    assert at_start["proven"] is False  # every window's level is feasible: the start is not optimal
    assert [t["window"] for t in at_start["tries"]] == [0.01, 0.05, 0.2]
    done = bench_ref.track_bound(problem, res.errors, res.X)
    assert done["proven"] is True and done["n_obs"] < problem.n_obs
    # the bisected bracket: above the proving level, within 1e-4, and around the
    # whole problem's convex optimum (the reference's bracket)
    f = float(res.errors.max())
    lb, hi = done["lower_bound_px"], done["upper_bound_px"]
    assert f * (1 - 1e-3) <= lb < hi <= f and hi - lb <= 1e-4 * f
    assert [level for level, ans, _ in done["levels"] if ans] and all(
        level <= lb for level, ans, _ in done["levels"] if ans
    )  # fmt: skip
    ref = bench_ref.load_reference()
    p = problem
    opt_lo, opt_hi = ref.minimax_optimum(p.R, p.focal, p.uv, p.obs_image, p.obs_point, 2, rel_tol=1e-5,
                                         upper=f, n_points=p.n_points)  # fmt: skip
    assert lb <= opt_hi and opt_lo <= hi
    assert bench_ref.track_bound(problem, res.errors, bisect_rel=None)["lower_bound_px"] < lb
    # the scaling table's words for each answer
    assert benchmark._bound_txt({"convex_bound": done}).startswith("proven: the tracks of ")
    assert benchmark._bound_txt({"convex_bound": at_start}).startswith("not proven: the tracks of ")
    assert benchmark._bound_txt({"convex_bound": {**done, "proven": None}}).startswith("inconclusive")
    assert benchmark._bound_txt({}) == "—"


def test_probe_spread_names_the_figure_that_moved_most():
    bench = load_script("benchmark")
    assert bench.probe_spread({"kernel": {"fma_ns": 1.0, "dense_gflops": 10.0, "stream_gbs": 5.0}}) is None
    probes = {
        "kernel": {"fma_ns": 1.0, "dense_gflops": 10.0, "stream_gbs": 5.0},
        "end": {"fma_ns": 1.1, "dense_gflops": 4.0, "stream_gbs": 5.5},
    }
    key, spread = bench.probe_spread(probes)
    assert key == "dense_gflops" and abs(spread - 2.5) < 1e-12
    md = "\n".join(bench._machine_md(probes | {"end": {**probes["end"], "load": "1.00 0.50 0.20"},
                                                "kernel": {**probes["kernel"], "load": "0.10 0.10 0.10"}}))
    assert "## Machine" in md and "| kernel | 1 | 10.0 | 5 | 0.10 0.10 0.10 |" in md
    assert "Largest spread: the dense LU speed, 2.50x" in md


def test_scaling_bound_is_cached_by_fingerprint_and_times_the_optimum(tmp_path):
    benchmark = load_script("benchmark")
    from krot_colmap.init import initial_solution
    from krot_colmap.options import SolverOptions
    from krot_colmap.solver import solve

    problem, _, _ = benchmark.bench_synth.synthetic_problem(8, 400, 5.0, seed=0)
    t0, X0 = initial_solution(problem)
    res = solve(problem, t0, X0, SolverOptions(norm="2"))
    spec = {"name": "s", "cache": str(tmp_path / "cache"), "bound_cap": 60.0}
    first = benchmark.scaling_bound(problem, res.errors, res.X, spec)
    assert first["proven"] and not first["cached"] and first["lower_bound_px"] is not None
    again = benchmark.scaling_bound(problem, res.errors, res.X, spec)
    assert again["cached"] and again["proven"] and again["lower_bound_px"] == first["lower_bound_px"]
    assert benchmark._bound_txt({"convex_bound": again}).startswith("proven: against the cached lower bound")
    # a max more than 0.1 % above the cached bound is not proven by it
    worse = benchmark.scaling_bound(problem, res.errors * 1.002, res.X, spec)
    assert worse["cached"] and worse["proven"] is False
    # another problem under the same name does not take the cached bound
    other, _, _ = benchmark.bench_synth.synthetic_problem(8, 400, 5.0, seed=1)
    t1, X1 = initial_solution(other)
    res1 = solve(other, t1, X1, SolverOptions(norm="2"))
    assert not benchmark.scaling_bound(other, res1.errors, res1.X, spec)["cached"]


def test_lund_row_is_timed_to_the_certified_lower_bound():
    benchmark = load_script("benchmark")
    big = {"n_obs": 2_000_000, "init_s": 4.0, "time_s": 120.0, "certified": True, "sweeps": 60, "capped": False,
           "max_px": 1.5282, "peak_rss_mb": 700.0, "rss_method": "VmHWM", "time_to_optimum_s": 40.0,
           "convex_bound": {"proven": True, "lower_bound_px": 1.5281, "cached": True, "n_points": 10,
                            "window": 0.01, "n_obs": 100}}  # fmt: skip
    row = benchmark._lund_row(big)
    assert row["met"] == "yes" and row["figure_value"] == 44.0
    assert "1.528100 px" in row["note"] and "certificate (stationarity) after 124 s" in row["note"]
    assert benchmark._lund_row({**big, "time_to_optimum_s": 57.0})["met"] == "NO"
    assert benchmark._lund_row({**big, "peak_rss_mb": 2100.0})["met"] == "NO"
    unbounded = benchmark._lund_row({**big, "convex_bound": None, "time_to_optimum_s": None})
    assert unbounded["met"] == "NO" and unbounded["figure"].startswith("no certified lower bound")
