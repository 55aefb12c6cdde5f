"""Performance benchmark of krot_colmap against the seed paper and the peers (ISSUE 4).

One command, one process tree, on this machine:

    python scripts/benchmark.py                 # the full default run (~25-35 min)
    python scripts/benchmark.py --quick         # seconds, on sample_models/ (what the test runs)

Sections: (1) the triangulation kernel on Tower with its published poses against a
per-point Clarabel bisection; (2) the known-rotation solve on Tower from the seed
paper's start (``paper_init``) and from the default initialisation, 1 thread and all
threads (each after one untimed warm-up solve; the timed runs alternate between the
two), timed to within 0.1 % of the certified optimum, with the peers (the convex
bisection of ``tests/reference.py``, GLOMAP's global positioning and pycolmap bundle
adjustment with rotations held constant) in the same run; a per-sweep profile; four
single kernels (a latency-bound and a throughput-bound loop, the residual evaluation,
the Schur system) at 1 and at all threads, what the machine's other cores give
compute-bound code and the solver's;
(3) scaling on synthetic scenes from 12 k to 2.0 M observations and the largest real
model, each in its own child process (peak RSS per size), each solve's end checked
against a convex bracket of the optimum (Clarabel on whole tracks near the max, cached;
``--no-bound`` skips it), the solves timed to within 0.1 % of its lower end as Tower's
are; (4) numba compilation, cold
and warm CLI runs.  Before each section and at the end, a machine probe times three
single-thread loops (multiply-adds, a dense LU, a memory stream): a shared machine's
speed moves with its neighbours, and the probes show how fast it was for each
section.  Every comparison is a ratio measured in this run.  Results go to
``bench_out/benchmark.json`` and ``bench_out/benchmark.md``.

Shared data is looked up relative to the repository (``../shared/data``); ``--data``
overrides it.  The certified optimum of Tower is computed once (Clarabel bisection,
~12 min) and cached in ``bench_out/cache/reference.json``; ``--reference-value``
seeds the cache from a known value (``--reference-source`` says where it came from).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

# as the CLI does (krot_colmap/__init__.py): single-threaded BLAS next to numba's
# OpenMP threads; it must be set before numpy loads
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import bench_ref  # noqa: E402
import bench_synth  # noqa: E402

DEFAULT_DATA = ROOT.parent / "shared" / "data"
SAMPLES = ROOT / "sample_models"

# The seed paper (Tables 1 and 2; C mex / MATLAB on a 3.7 GHz 4-core PC).
PAPER_TOWER_SEQ_S = 387.0
PAPER_TOWER_4CORE_S = 128.0
PAPER_LUND_L_SEQ_S = 5880.0
PAPER_TRIANG_US = 850.0
FIELD_NOTES_TOWER_OPT = 4.6318  # certified bracket 4.6314-4.6318 px, 712 s of Clarabel


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


def _median(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return statistics.median(xs) if xs else None


def _fmt(x, unit="", digits=3):
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    if not math.isfinite(x):
        return str(x)
    if abs(x) >= 1000:
        s = f"{x:,.0f}"
    elif abs(x) >= 100:
        s = f"{x:.0f}"
    elif abs(x) >= 10:
        s = f"{x:.1f}"
    else:
        s = f"{x:.{digits}g}"
    return f"{s} {unit}".strip()


def _rel(path: Path) -> str:
    """A path relative to the repository's parent (no absolute paths in the output)."""
    try:
        return str(Path(path).resolve().relative_to(ROOT.parent))
    except ValueError:
        return str(path)


def _loadavg() -> str:
    """The 1, 5 and 15 minute load averages, as text."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _threads_all() -> int:
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def _set_threads(n: int) -> None:
    import numba

    numba.set_num_threads(max(1, min(n, _threads_all())))


def _load(path: Path):
    from krot_colmap.colmap_io import load_model

    return load_model(path)


def _fingerprint(problem) -> str:
    h = hashlib.sha1()
    for a in (problem.obs_image, problem.obs_point, problem.uv, problem.R, problem.focal):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _errors(problem, t, X):
    from krot_colmap.solver import residuals

    e = residuals(problem, t, X, "2")
    fin = np.isfinite(e)
    return {
        "max_px": float(e.max()) if e.size else None,
        "max_finite_px": float(e[fin].max()) if fin.any() else None,
        "mean_px": float(e[fin].mean()) if fin.any() else None,
        "n_behind": int((~fin).sum()),
        "n_obs": int(e.size),
    }


def timed_solve(problem, t0, X0, threads, time_cap, max_sweeps, target=None, keep_errors=False, **solver_kw):
    """Run ``solve`` with a per-sweep clock; it stops itself at ``time_cap`` seconds
    (``time_limit_s``, checked after every sweep and joint step).

    Returns a dict: total time, time to ``target`` (first sweep whose max is
    ``<= target``), sweeps, certified, final max/mean, per-sweep (time, max), and
    with ``keep_errors`` the final errors and points under ``"errors"`` and ``"X"`` (arrays).
    """
    from krot_colmap.options import SolverOptions
    from krot_colmap.solver import solve

    _set_threads(threads)
    trace = []
    cpu0 = time.process_time()
    tic = time.perf_counter()

    def progress(sweep, f):
        trace.append((time.perf_counter() - tic, float(f)))

    opts = SolverOptions(norm="2", max_sweeps=max_sweeps, threads=threads, time_limit_s=time_cap, **solver_kw)
    res = solve(problem, t0, X0, opts, progress=progress)
    total = time.perf_counter() - tic
    cpu = time.process_time() - cpu0
    out = {
        "threads": threads,
        "time_s": total,
        "cpu_s": cpu,
        "cpu_per_wall": cpu / total if total > 0 else None,
        "capped": bool(res.time_limited),
        "sweeps": len(trace),
        "trace": [[round(a, 4), round(b, 6)] for a, b in trace],
        "certified": bool(res.certified),
        "joint_steps": int(res.joint_steps),
        "stationarity": float(res.stationarity),
        "solver_time_s": float(res.time_s),
        "max_px": float(res.errors.max()),
        "mean_px": float(res.errors[np.isfinite(res.errors)].mean()),
        "hit_max_sweeps": res.sweeps >= max_sweeps and not res.certified,
    }
    sweep_times = np.diff([0.0] + [a for a, _ in trace])
    out["time_per_sweep_s"] = float(total / max(len(trace), 1))
    out["median_sweep_s"] = float(np.median(sweep_times)) if trace else None
    out["max_sweep_s"] = float(sweep_times.max()) if trace else None
    if target is not None:
        hit = next((a for a, b in trace if b <= target), None)
        out["target_px"] = target
        out["reached"] = hit is not None
        out["time_to_target_s"] = hit
    if keep_errors:
        out["errors"] = res.errors
        out["X"] = res.X
    return out


def pure_sweep_s(problem, t, X, threads, n=3):
    """Seconds per plain resection-intersection sweep (no global or joint steps), median of ``n``.

    The solve's own per-sweep times include the joint steps taken after a
    stall, which is not the cost of a sweep.
    """
    from krot_colmap.options import SolverOptions
    from krot_colmap.solver import solve

    _set_threads(threads)
    # stall_rel = -1: a sweep never counts as a stall, so no joint steps; a window
    # of 1: every point is re-triangulated (the cost of a full sweep)
    opts = SolverOptions(
        norm="2", max_sweeps=1, threads=threads, global_steps=0, stall_rel=-1.0, sweep_window=1.0
    )
    times = []
    for _ in range(n):
        tic = time.perf_counter()
        solve(problem, t, X, opts)
        times.append(time.perf_counter() - tic)
    return float(np.median(times))


@functools.cache
def _throughput_kernel():
    """A throughput-bound parallel loop: each chunk multiplies and adds over its own
    4 KB row (in the core's L1 cache, vectorised), as fast as the core's execution
    units go; compiled once, on the first call.

    Latency-bound code (:func:`_fma_chains_kernel`) leaves most of a core's units
    idle, so two threads on one physical core (two hyperthreads, as a virtual
    machine's two CPUs can be) still run it twice as fast; this loop gains from a
    second thread only what a second core's own units give.
    """
    import numba

    @numba.njit(parallel=True, cache=False, fastmath=True)
    def rows(buf, reps):
        for c in numba.prange(buf.shape[0]):
            a = buf[c]
            for _ in range(reps):
                for i in range(a.shape[0]):
                    a[i] = a[i] * 0.999999 + 1e-7
        return buf[:, 0].sum()

    return rows


# the throughput probe's rows: this many float64 (4 KB) each, repeated this often
THROUGHPUT_ROW = 512
THROUGHPUT_REPS = 200_000


@functools.cache
def _fma_chains_kernel():
    """A latency-bound parallel loop (four independent multiply-add chains per chunk,
    no memory traffic), compiled once, on the first call."""
    import numba

    @numba.njit(parallel=True, cache=False)
    def chains(n_chunks, iters):
        out = np.zeros(n_chunks)
        for c in numba.prange(n_chunks):
            a = 1.0 + 1e-9 * c
            s0 = s1 = s2 = s3 = 0.0
            for _ in range(iters):
                s0 = s0 * 0.999999 + a
                s1 = s1 * 0.999998 + a
                s2 = s2 * 0.999997 + a
                s3 = s3 * 0.999996 + a
            out[c] = s0 + s1 + s2 + s3
        return out

    return chains


# the machine probe's sizes: a dense solve of this order (single-threaded BLAS, as
# the solver's), and a sum over this many float64 (32 MB, more than the caches)
PROBE_DENSE_N = 1200
PROBE_STREAM_N = 4_000_000
# probes whose speeds differ by more than this factor get a note: the machine
# changed speed during the run, and figures from different sections compare less
PROBE_SPREAD = 1.25
PROBE_LABELS = {"fma_ns": "multiply-add time", "dense_gflops": "dense LU speed", "stream_gbs": "memory stream speed"}


def machine_probe(reps=3):
    """How fast this machine is right now, on one thread: three short timings.

    Timings on a shared machine move with its neighbours (the same solver has read
    Tower 1.75x slower on another day here); the benchmark probes before every
    section and at the end, so a reader can tell a slow hour from a slower release.

    Returns
    -------
    dict : ``fma_ns`` (nanoseconds per multiply-add of four independent chains,
    :func:`_fma_chains_kernel` on one thread), ``dense_gflops`` (an LU solve of
    order ``PROBE_DENSE_N``), ``stream_gbs`` (a sum over ``PROBE_STREAM_N``
    float64), each the best of ``reps`` (the least disturbed), and the load average.
    """
    threads = _threads_all()
    _set_threads(1)
    iters = 2_000_000
    chains = _fma_chains_kernel()
    chains(1, 1_000)  # compiled on the first call
    rng = np.random.default_rng(0)
    a = rng.standard_normal((PROBE_DENSE_N, PROBE_DENSE_N)) + PROBE_DENSE_N * np.eye(PROBE_DENSE_N)
    b = rng.standard_normal(PROBE_DENSE_N)
    big = np.ones(PROBE_STREAM_N)
    fma, dense, stream = [], [], []
    for _ in range(reps):
        tic = time.perf_counter()
        chains(1, iters)
        fma.append((time.perf_counter() - tic) / (4 * iters))
        tic = time.perf_counter()
        np.linalg.solve(a, b)
        dense.append(time.perf_counter() - tic)
        tic = time.perf_counter()
        big.sum()
        stream.append(time.perf_counter() - tic)
    _set_threads(threads)
    return {
        "fma_ns": min(fma) * 1e9,
        "dense_gflops": (2.0 / 3.0) * PROBE_DENSE_N**3 / min(dense) / 1e9,
        "stream_gbs": 8.0 * PROBE_STREAM_N / min(stream) / 1e9,
        "load": _loadavg(),
    }


def probe_spread(probes):
    """``(key, slowest / fastest)`` of the probe figure that moved most, or None for fewer than two."""
    if len(probes) < 2:
        return None
    spreads = {}
    for key in PROBE_LABELS:
        vals = [p[key] for p in probes.values() if p.get(key)]
        if len(vals) >= 2:
            spreads[key] = max(vals) / min(vals)
    if not spreads:
        return None
    key = max(spreads, key=spreads.get)
    return key, spreads[key]


def kernel_scaling(problem, t, X, threads, reps=5):
    """What ``threads`` threads gain over one on single kernels, in this run.

    A shared machine's second core gives the solver's kernels less than it gives
    latency-bound code, and how much less moves with the neighbours: the
    solver's ratio is read against these.  Each kernel is timed at both thread
    counts in alternation (``reps`` each, after one untimed call at each), median.

    Returns
    -------
    dict : per kernel ``{"one_s", "all_s", "ratio"}``: a latency-bound loop and a
    throughput-bound one (each thread its own equal share: the ratio is the
    speed-up), the residual evaluation of every observation and the Schur system
    of the linear solve (two of the solver's kernels over every observation).
    The two loops bound what the machine gives: two hyperthreads of one core run
    the first about 2x, the second well under.
    """
    from krot_colmap.kernels.linear import schur_system
    from krot_colmap.kernels.residuals import NORM_CODES, depths, reprojection_errors

    p = problem
    code = NORM_CODES["2"]
    err = np.empty(p.n_obs)
    dep = np.empty(p.n_obs)
    depths(p.R, p.obs_image, p.obs_point, t, X, dep)
    weight = 1.0 / np.maximum(np.abs(dep), 1e-12)
    cam_index = np.arange(p.n_images, dtype=np.int64) - 1  # image 0 fixed
    # the two loops' work is split over the threads (each row a thread's), fixed in total
    row_buf = np.ones((threads, THROUGHPUT_ROW))
    kernels = {
        "compute_bound_loop": lambda n: _fma_chains_kernel()(2 * threads, 4_000_000),
        "throughput_bound_loop": lambda n: _throughput_kernel()(row_buf, THROUGHPUT_REPS),
        "residuals": lambda n: reprojection_errors(p.R, p.focal, p.uv, p.obs_image, p.obs_point, t, X, code, err),
        "schur_system": lambda n: schur_system(
            p.R, p.focal, p.uv, p.obs_image, p.obs_point, p.pt_ptr, p.pt_obs, weight, cam_index,
            p.n_images - 1, n,
        ),  # fmt: skip
    }
    out = {}
    for name, fn in kernels.items():
        times = {1: [], threads: []}
        for n in (1, threads):
            _set_threads(n)
            fn(n)
        for _ in range(reps):
            for n in (1, threads):
                _set_threads(n)
                tic = time.perf_counter()
                fn(n)
                times[n].append(time.perf_counter() - tic)
        one, many = float(np.median(times[1])), float(np.median(times[threads]))
        out[name] = {"one_s": one, "all_s": many, "ratio": one / many if many > 0 else None}
    return out


def _repeat(fn, runs, cheap_s):
    """Run ``fn`` up to ``runs`` times, once only if the first run took over ``cheap_s``."""
    first = fn()
    results = [first]
    if first.get("time_s", 0) <= cheap_s:
        results += [fn() for _ in range(runs - 1)]
    return results


def _summarise_runs(results, key):
    vals = [r.get(key) for r in results]
    return _median(vals), len(results)


# ---------------------------------------------------------------------------
# reference optimum, computed once and cached
# ---------------------------------------------------------------------------


def reference_optimum(problem, model_path: Path, cache_dir: Path, args, upper: float):
    cache_dir.mkdir(parents=True, exist_ok=True)
    cache_file = cache_dir / "reference.json"
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    key = f"{_rel(model_path)}|norm=2"
    fp = _fingerprint(problem)
    entry = cache.get(key)

    def store(value, lo, source):
        entry = {
            "value_px": value, "lo_px": lo, "source": source, "fingerprint": fp, "n_obs": problem.n_obs,
            "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }  # fmt: skip
        cache[key] = entry
        cache_file.write_text(json.dumps(cache, indent=2) + "\n")
        return {**entry, "cached": False, "key": key}

    if args.reference_value is not None:
        return store(float(args.reference_value), None, args.reference_source or "seeded with --reference-value")
    if entry is not None and entry.get("fingerprint") == fp:
        return {**entry, "cached": True, "key": key}
    ref = bench_ref.load_reference()
    p = problem
    tic = time.perf_counter()
    lo, hi = ref.minimax_optimum(
        p.R, p.focal, p.uv, p.obs_image, p.obs_point, 2, rel_tol=1e-4, upper=upper,
        n_points=p.n_points, time_limit=3600.0,
    )  # fmt: skip
    source = f"computed here: Clarabel bisection (tests/reference.py), rel_tol 1e-4, {time.perf_counter() - tic:.0f} s"
    return store(float(hi), float(lo), source)


# ---------------------------------------------------------------------------
# (1) triangulation kernel
# ---------------------------------------------------------------------------


def bench_kernel(model_path: Path, args):
    from krot_colmap.kernels.fdm import FDM_EPS_MIN, FDM_EPS_START, FDM_MAX_ITER, FDM_TOL_CENTER
    from krot_colmap.kernels.subproblems import intersect_points

    _, ex = _load(model_path)
    p = ex.problem
    t = np.ascontiguousarray(ex.t_model)
    rng = np.random.default_rng(1)
    # Start: published points plus 1 % of each point's mean depth of noise (the
    # FIELD-NOTES measurement of the seed code started from published points + noise).
    from krot_colmap.solver import observation_depths

    dep = observation_depths(p, t, ex.X_model)
    mean_dep = np.bincount(p.obs_point, weights=dep, minlength=p.n_points) / np.bincount(
        p.obs_point, minlength=p.n_points
    )
    X0 = ex.X_model + rng.normal(0.0, 1.0, ex.X_model.shape) * (0.01 * mean_dep)[:, None]
    fdm = (FDM_EPS_START, FDM_EPS_MIN, FDM_TOL_CENTER, FDM_MAX_ITER)
    _set_threads(1)
    f_out = np.empty(p.n_points)
    it_out = np.empty(p.n_points, dtype=np.int64)
    every = np.arange(p.n_points, dtype=np.int64)

    def run_all():
        X = X0.copy()
        tic = time.perf_counter()
        intersect_points(p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, t, X, every, 2, *fdm, f_out, it_out, 1)
        return time.perf_counter() - tic, X

    run_all()  # load from cache / compile
    batch = [run_all()[0] for _ in range(args.runs)]
    f_ours = f_out.copy()
    iters = it_out.copy()

    # Per instance: one call per point with a 1-point CSR slice, minus the
    # median time of an empty call (same kernel, zero points).
    n_pts = p.n_points if not args.quick else min(p.n_points, 200)
    e_ptr = np.zeros(1, dtype=np.int64)
    X1 = np.empty((1, 3))
    f1 = np.empty(1)
    i1 = np.empty(1, dtype=np.int64)
    none = np.empty(0, dtype=np.int64)
    first = np.zeros(1, dtype=np.int64)
    empty = []
    for _ in range(2000):
        tic = time.perf_counter_ns()
        intersect_points(p.R, p.focal, p.uv, p.obs_image, e_ptr, p.pt_obs, t, X1, none, 2, *fdm, f1, i1, 1)
        empty.append(time.perf_counter_ns() - tic)
    overhead_ns = float(np.median(empty))
    per = np.empty(n_pts)
    ptr1 = np.zeros(2, dtype=np.int64)
    for k in range(n_pts):
        lo, hi = p.pt_ptr[k], p.pt_ptr[k + 1]
        ptr1[1] = hi - lo
        obs = p.pt_obs[lo:hi]
        X1[0] = X0[k]
        tic = time.perf_counter_ns()
        intersect_points(p.R, p.focal, p.uv, p.obs_image, ptr1, obs, t, X1, first, 2, *fdm, f1, i1, 1)
        per[k] = time.perf_counter_ns() - tic
    per_us = np.maximum(per - overhead_ns, 0.0) / 1000.0
    _set_threads(_threads_all())

    # Convex reference on a sample of the same instances.
    sample = rng.choice(p.n_points, min(args.kernel_sample, p.n_points), replace=False)
    rel = []
    excess = []
    width = []
    ref_times = []
    tests = []
    below = 0
    for k in sample:
        obs = p.pt_obs[p.pt_ptr[k] : p.pt_ptr[k + 1]]
        A, b, c, d = bench_ref.point_data(p.R, p.focal, p.uv, p.obs_image, t, obs)
        upper = bench_ref._max_residual(A, b, c, d, X0[k])
        tic = time.perf_counter()
        lo, hi, n_tests = bench_ref.triangulation_optimum(A, b, c, d, upper)
        ref_times.append(time.perf_counter() - tic)
        tests.append(n_tests)
        # distance of our value outside the reference's certified bracket [lo, hi]
        rel.append(max(f_ours[k] - hi, lo - f_ours[k], 0.0) / hi if hi > 0 else 0.0)
        excess.append((f_ours[k] - hi) / hi if hi > 0 else 0.0)
        width.append((hi - lo) / hi if hi > 0 else 0.0)
        below += int(f_ours[k] < lo * (1 - 1e-9))
    rel = np.asarray(rel)
    mean_batch_us = _median(batch) / p.n_points * 1e6
    ref_mean_us = float(np.mean(ref_times)) * 1e6
    return {
        "model": _rel(model_path),
        "n_points": p.n_points,
        "n_obs": p.n_obs,
        "start": "published points + N(0, (1% of mean depth)^2) per coordinate; published cameras",
        "batch_runs_s": batch,
        "mean_us_batch": mean_batch_us,
        "per_instance_points": int(n_pts),
        "call_overhead_us": overhead_ns / 1000.0,
        "mean_us_per_call": float(per_us.mean()),
        "p99_us_per_call": float(np.percentile(per_us, 99)),
        "max_us_per_call": float(per_us.max()),
        "fdm_iters_mean": float(iters.mean()),
        "fdm_iters_p99": float(np.percentile(iters, 99)),
        "fdm_iters_max": int(iters.max()),
        "fdm_iters_at_cap": int((iters >= FDM_MAX_ITER).sum()),
        "max_px_ours": float(f_ours.max()),
        "ref_sample": int(sample.size),
        "ref_mean_us": ref_mean_us,
        "ref_tests_mean": float(np.mean(tests)),
        "ref_max_rel_diff": float(np.abs(rel).max()),
        "ref_max_rel_excess": float(np.max(excess)),
        "ref_max_bracket_rel": float(np.max(width)),
        "ref_below_lower_bound": below,
        "ref_time_ratio": ref_mean_us / mean_batch_us,
    }


# ---------------------------------------------------------------------------
# (2) Tower: solves, profile, peers
# ---------------------------------------------------------------------------


def sweep_profile(problem, t0, X0, n_sweeps=3):
    """Where a sweep's time goes: intersect, resect, scale, residuals, one joint step."""
    from krot_colmap.kernels.fdm import FDM_EPS_MIN, FDM_EPS_START, FDM_MAX_ITER, FDM_TOL_CENTER
    from krot_colmap.kernels.residuals import NORM_CODES
    from krot_colmap.kernels.subproblems import intersect_points, resect_translations
    from krot_colmap.options import SolverOptions
    from krot_colmap.solver import _Joint, _normalise_scale, residuals

    p = problem
    n_threads = _threads_all()
    _set_threads(n_threads)
    fdm = (FDM_EPS_START, FDM_EPS_MIN, FDM_TOL_CENTER, FDM_MAX_ITER)
    t = t0.copy()
    X = X0.copy()
    _normalise_scale(p, t, X)
    f_p = np.empty(p.n_points)
    i_p = np.empty(p.n_points, dtype=np.int64)
    f_c = np.empty(p.n_images)
    i_c = np.empty(p.n_images, dtype=np.int64)
    every = np.arange(p.n_points, dtype=np.int64)  # a full sweep: every point and observation
    no_err = np.zeros(p.n_obs)
    parts = {"intersect": [], "resect": [], "normalise": [], "residuals": []}
    iters = {"point_mean": [], "point_max": [], "camera_mean": [], "camera_max": []}
    for _ in range(n_sweeps):
        a = time.perf_counter()
        intersect_points(p.R, p.focal, p.uv, p.obs_image, p.pt_ptr, p.pt_obs, t, X, every, 2, *fdm, f_p, i_p, n_threads)
        b = time.perf_counter()
        resect_translations(
            p.R, p.focal, p.uv, p.obs_point, p.cam_ptr, p.cam_obs, X, t, 0, 2, *fdm, no_err, -np.inf, f_c, i_c, n_threads
        )  # fmt: skip
        c = time.perf_counter()
        _normalise_scale(p, t, X)
        d = time.perf_counter()
        err = residuals(p, t, X, "2")
        e = time.perf_counter()
        for k, v in zip(parts, (b - a, c - b, d - c, e - d), strict=True):
            parts[k].append(v)
        iters["point_mean"].append(float(i_p.mean()))
        iters["point_max"].append(int(i_p.max()))
        valid = i_c[1:]
        iters["camera_mean"].append(float(valid.mean()))
        iters["camera_max"].append(int(valid.max()))
    joint = _Joint(p, NORM_CODES["2"], 0, SolverOptions())
    a = time.perf_counter()
    joint.min_norm(t, X, err, 5e-4)
    b = time.perf_counter()
    joint.step(t, X, err, 5e-4, 1e-4)
    c = time.perf_counter()
    out = {k: _median(v) for k, v in parts.items()}
    out["sweep_total"] = sum(out.values())
    out["joint_min_norm"] = b - a
    out["joint_step"] = c - b
    out["iters"] = {k: _median(v) for k, v in iters.items()}
    out["threads"] = _threads_all()
    out["sweeps_profiled"] = n_sweeps
    return out


def _quiet_pycolmap():
    import pycolmap

    level = getattr(getattr(pycolmap, "logging", None), "ERROR", None)
    if level is not None:
        pycolmap.logging.minloglevel = level


def peer_glomap(rec, threads):
    import pycolmap

    from krot_colmap.colmap_io import extract

    work = pycolmap.Reconstruction(rec)
    opts = pycolmap.GlobalPositionerOptions()  # as shipped: random start positions and points
    tic = time.perf_counter()
    ok = pycolmap.run_global_positioning(opts, pycolmap.PoseGraph(), work)
    elapsed = time.perf_counter() - tic
    ex = extract(work)
    out = {"time_s": elapsed, "ok": bool(ok), **_errors(ex.problem, ex.t_model, ex.X_model)}
    out["rotation_change_deg"] = _rotation_change(rec, work)
    out["options"] = "GlobalPositionerOptions() defaults (random positions/points, min 3 views per track)"
    return out


def peer_bundle(rec, threads):
    import pycolmap

    from krot_colmap.colmap_io import extract

    work = pycolmap.Reconstruction(rec)
    o = pycolmap.BundleAdjustmentOptions()
    o.constant_rig_from_world_rotation = True
    o.refine_focal_length = False
    o.refine_extra_params = False
    o.refine_principal_point = False
    o.print_summary = False
    o.ceres.solver_options.num_threads = int(threads)
    tic = time.perf_counter()
    pycolmap.bundle_adjustment(work, o)
    elapsed = time.perf_counter() - tic
    ex = extract(work)
    out = {"time_s": elapsed, **_errors(ex.problem, ex.t_model, ex.X_model)}
    out["rotation_change_deg"] = _rotation_change(rec, work)
    out["options"] = (
        "BundleAdjustmentOptions: constant_rig_from_world_rotation, intrinsics fixed, "
        f"max_num_iterations {o.ceres.solver_options.max_num_iterations}, {threads} threads"
    )
    return out


def _rotation_change(a, b) -> float | None:
    worst = 0.0
    for iid in a.reg_image_ids():
        if iid not in b.images:
            continue
        Ra = np.asarray(a.images[iid].cam_from_world().rotation.matrix())
        Rb = np.asarray(b.images[iid].cam_from_world().rotation.matrix())
        c = np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)
        worst = max(worst, math.degrees(math.acos(c)))
    return worst


def bench_tower(init_path: Path, model_path: Path, args, out_dir: Path, notes: list[str]):
    from krot_colmap.init import initial_solution, repair_depths

    rec, ex = _load(init_path)
    p = ex.problem
    start = _errors(p, ex.t_model, ex.X_model)
    out = {
        "model": _rel(init_path),
        "n_images": p.n_images,
        "n_points": p.n_points,
        "n_obs": p.n_obs,
        "start": start,
    }
    ref = reference_optimum(p, model_path, out_dir / "cache", args, upper=start["max_px"])
    out["reference"] = ref
    target = ref["value_px"] * 1.001
    out["target_px"] = target
    t0 = ex.t_model.copy()
    X0 = ex.X_model.copy()
    repair_depths(p, t0, X0)
    n_all = _threads_all()
    cap = args.time_cap
    out["paper_init"] = {}
    counts = sorted({n_all, 1}, reverse=True)
    # one untimed run first at each thread count: the first solve of a process
    # loads the joint and global kernels from numba's cache and touches its
    # memory for the first time (Tower, 2 threads: 1.13 s against 0.86-0.91 s after)
    warmups = {th: timed_solve(p, t0, X0, th, cap, args.max_sweeps, target) for th in counts}
    # the timed runs alternate between the thread counts, so that a slow spell of a
    # shared machine falls on both sides of their ratio
    runs = {th: [] for th in counts}
    for _ in range(args.runs):
        for th in counts:
            runs[th].append(timed_solve(p, t0, X0, th, cap, args.max_sweeps, target))
        if max(r[-1]["time_s"] for r in runs.values()) > args.cheap_s:
            break
    for threads in counts:
        done = runs[threads]
        out["paper_init"][str(threads)] = {
            "warmup_time_to_target_s": warmups[threads].get("time_to_target_s"),
            "pure_sweep_s": pure_sweep_s(p, t0, X0, threads),
            "runs": len(done),
            "time_to_target_s": _median([r.get("time_to_target_s") for r in done]),
            "reached": all(r.get("reached") for r in done),
            "time_s": _median([r["time_s"] for r in done]),
            "time_per_sweep_s": _median([r["time_per_sweep_s"] for r in done]),
            "detail": done,
        }
    if n_all > 1:
        out["kernel_scaling"] = kernel_scaling(p, t0, X0, n_all, reps=args.runs + 2)
    # the same start without the global steps: resection-intersection sweeps alone
    r = timed_solve(p, t0, X0, n_all, cap, args.max_sweeps, target, global_steps=0)
    out["paper_init_sweeps_only"] = {
        "threads": n_all, "runs": 1, "time_to_target_s": r.get("time_to_target_s"),
        "reached": bool(r.get("reached")), "time_s": r["time_s"], "detail": [r],
    }  # fmt: skip
    # default initialisation (init time separately)
    init_times = []
    for _ in range(args.runs):
        tic = time.perf_counter()
        ti, Xi = initial_solution(p)
        init_times.append(time.perf_counter() - tic)
    runs = _repeat(lambda: timed_solve(p, ti, Xi, n_all, cap, args.max_sweeps, target), args.runs, args.cheap_s)
    out["default_init"] = {
        "init_time_s": _median(init_times),
        "init": _errors(p, ti, Xi),
        "runs": len(runs),
        "time_to_target_s": _median([r.get("time_to_target_s") for r in runs]),
        "reached": all(r.get("reached") for r in runs),
        "time_s": _median([r["time_s"] for r in runs]),
        "detail": runs,
    }
    try:
        out["profile"] = sweep_profile(p, t0, X0)
    except Exception as exc:  # private API may change under us
        out["profile"] = {"error": f"{type(exc).__name__}: {exc}"}
        notes.append(f"sweep profile failed: {exc}")

    peers = {}
    if not args.no_peers:
        _quiet_pycolmap()
        for name, fn in (
            ("convex_bisection", lambda: _peer_bisection(p, start["max_px"], target, args.peer_timeout)),
            ("glomap_positioner", lambda: peer_glomap(rec, n_all)),
            ("bundle_adjustment", lambda: peer_bundle(rec, n_all)),
        ):
            print(f"  peer {name} ...", flush=True)
            try:
                peers[name] = fn()
            except Exception as exc:
                peers[name] = {"error": f"{type(exc).__name__}: {exc}"}
                notes.append(f"peer {name} failed: {exc}")
    out["peers"] = peers
    return out


def _peer_bisection(p, upper, target, cap):
    r = bench_ref.timed_bisection((p.R, p.focal, p.uv, p.obs_image, p.obs_point), upper, target, cap)
    r["tests"] = [[round(g, 5), ok, round(s, 2)] for g, ok, s in r["tests"]]
    r["time_cap_s"] = cap
    return r


# ---------------------------------------------------------------------------
# (3) scaling, one child process per size
# ---------------------------------------------------------------------------


def _peak_rss_mb() -> float:
    """Peak resident set of this process in MB: VmHWM (reset at exec, unlike
    ru_maxrss, which on Linux keeps the forking parent's high-water mark)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def scaling_bound(problem, errors, X, spec):
    """:func:`bench_ref.track_bound` of a scaling solve's end, its bracket cached.

    The bracket of a scene's optimum is a property of the problem, so it is kept
    in ``spec["cache"]/bounds.json`` under the scene's name and the problem's
    fingerprint; a later run of the same problem checks its own max against the
    cached lower end (``proven`` where ``max <= lower / (1 - rel)``) instead of
    running Clarabel again.
    """
    rel = 1e-3
    cache_file = Path(spec["cache"]) / "bounds.json" if spec.get("cache") else None
    key = f"{spec['name']}|{_fingerprint(problem)}"
    cache = {}
    if cache_file is not None and cache_file.is_file():
        try:
            cache = json.loads(cache_file.read_text())
        except (OSError, ValueError):
            cache = {}
    f = float(np.max(errors))
    entry = cache.get(key)
    if entry is not None and entry.get("lower_bound_px") is not None:
        lb = float(entry["lower_bound_px"])
        return {**entry, "cached": True, "key": key, "value_px": f, "rel": rel,
                "proven": f * (1.0 - rel) <= lb, "time_s": 0.0}  # fmt: skip
    out = bench_ref.track_bound(problem, errors, X, rel=rel, budget_s=spec["bound_cap"])
    out.update(cached=False, key=key)
    if cache_file is not None and out.get("lower_bound_px") is not None:
        cache[key] = {
            k: out.get(k) for k in ("lower_bound_px", "upper_bound_px", "window", "n_points", "n_images", "n_obs",
                                    "n_points_grown", "n_obs_grown")
        }
        cache[key].update(from_max_px=f, bound_s=out["time_s"],
                          written=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))  # fmt: skip
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache_file.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(cache, indent=2) + "\n")
        os.replace(tmp, cache_file)
    return out


def _child(spec_json: str) -> None:
    spec = json.loads(spec_json)
    rss0 = _peak_rss_mb()
    tic = time.perf_counter()
    if spec["kind"] == "synthetic":
        problem, _, _ = bench_synth.synthetic_problem(spec["images"], spec["points"], spec["track"], seed=spec["seed"])
    else:
        _, ex = _load(Path(spec["path"]))
        problem = ex.problem
    gen_s = time.perf_counter() - tic
    from krot_colmap.init import initial_solution

    tic = time.perf_counter()
    t0, X0 = initial_solution(problem)
    init_s = time.perf_counter() - tic
    r = timed_solve(problem, t0, X0, spec["threads"], spec["cap"], spec["max_sweeps"], keep_errors=True)
    r["pure_sweep_s"] = pure_sweep_s(problem, t0, X0, spec["threads"])
    trace = r.pop("trace")
    final = r.get("max_px")
    if final is not None:
        r["time_to_final_0.1pct_s"] = next((a for a, b in trace if b <= final * 1.001), None)
    errors = r.pop("errors")
    X = r.pop("X")
    rss = _peak_rss_mb()  # the solve's peak, before Clarabel's
    if spec.get("bound") and np.all(np.isfinite(errors)):
        r["convex_bound"] = scaling_bound(problem, errors, X, spec)
    lb = (r.get("convex_bound") or {}).get("lower_bound_px")
    if lb is not None:
        # timed like Tower: to within 0.1 % of the optimum, here of its certified lower bound
        r["optimum_target_px"] = lb * 1.001
        r["time_to_optimum_s"] = next((a for a, b in trace if b <= lb * 1.001), None)
    res = {
        "name": spec["name"],
        "kind": spec["kind"],
        "n_images": problem.n_images,
        "n_points": problem.n_points,
        "n_obs": problem.n_obs,
        "mean_track": problem.n_obs / problem.n_points,
        "make_s": gen_s,
        "init_s": init_s,
        "peak_rss_mb": rss,
        "rss_method": "VmHWM",
        "rss_after_imports_mb": rss0,
        **r,
    }
    print("RESULT " + json.dumps(res), flush=True)


def bench_scaling(args, data: Path, notes: list[str]):
    shapes = bench_synth.QUICK_SHAPES if args.quick else bench_synth.SCALING_SHAPES
    if args.sizes:
        keep = set(args.sizes.split(","))
        shapes = tuple(s for s in shapes if s[0] in keep)
    specs = [
        {"kind": "synthetic", "name": n, "images": i, "points": k, "track": m, "seed": 0}
        for n, i, k, m in shapes
    ]
    largest = _largest_model(data) if not args.quick else None
    if largest is not None:
        specs.append({"kind": "real", "name": _rel(largest), "path": str(largest)})
    rows = []
    for spec in specs:
        big = spec.get("images", 0) >= 1000
        spec.update(
            threads=_threads_all(),
            cap=args.big_cap if big else args.scaling_cap,
            max_sweeps=args.max_sweeps,
            bound=not args.no_bound,
            bound_cap=args.bound_cap,
            cache=str(args.out / "cache"),
        )
        print(f"  scaling {spec['name']} ...", flush=True)
        env = dict(os.environ)
        try:
            proc = subprocess.run(
                [sys.executable, str(Path(__file__).resolve()), "--_child", json.dumps(spec)],
                capture_output=True, text=True, timeout=spec["cap"] * 2 + 900 + 2 * spec["bound_cap"], env=env,
            )  # fmt: skip
            line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT ")), None)
            if line is None:
                raise RuntimeError(f"child rc {proc.returncode}: {proc.stderr.strip()[-300:]}")
            rows.append(json.loads(line[7:]))
        except Exception as exc:
            rows.append({"name": spec["name"], "error": f"{type(exc).__name__}: {exc}"})
            notes.append(f"scaling {spec['name']} failed: {exc}")
    synth = [r for r in rows if r.get("kind") == "synthetic" and "error" not in r and r.get("sweeps")]
    fit = None
    if len(synth) >= 2:
        n = np.array([r["n_obs"] for r in synth], dtype=float)
        s = np.array([r.get("pure_sweep_s", r["median_sweep_s"]) for r in synth], dtype=float)
        slope, icept = np.polyfit(n, s, 1)
        per_obs = s / n
        fit = {
            "slope_ns_per_obs": float(slope * 1e9),
            "intercept_ms": float(icept * 1e3),
            "per_obs_ns": [float(x * 1e9) for x in per_obs],
            "ratio_largest_smallest": float(per_obs[-1] / per_obs[0]),
            "ratio_largest_second": float(per_obs[-1] / per_obs[-2]),
        }
    return {"rows": rows, "fit": fit}


def _bound_txt(row) -> str:
    """The convex lower bound of a scaling row (:func:`bench_ref.track_bound`) in words."""
    b = row.get("convex_bound")
    if not b:
        return "—"
    if b["proven"] is None:
        return f"inconclusive ({_fmt(b['time_s'], 's')})"
    word = "proven" if b["proven"] else "not proven"
    lb, ub = b.get("lower_bound_px"), b.get("upper_bound_px")
    if b.get("cached"):
        ub_txt = f", the optimum <= {ub:.6f} px" if ub is not None else ""
        return (f"{word}: against the cached lower bound {lb:.6f} px{ub_txt} (whole tracks from an earlier "
                f"run's end, {b.get('n_obs_grown') or b['n_obs']} obs)")  # fmt: skip
    txt = (f"{word}: the tracks of {b['n_points']} points within {b['window']:.0%} of the max "
           f"({b['n_obs']} obs), {_fmt(b['time_s'], 's')}")  # fmt: skip
    if lb is not None and ub is not None and ub < b["value_px"]:
        return txt + f"; optimum in [{lb:.6f}, {ub:.6f}] px ({b.get('n_obs_grown')} obs at the end)"
    return txt + (f"; optimum >= {lb:.6f} px" if lb is not None else "")


def _rss_txt(row) -> str:
    """Peak RSS; '<=' marks an old ru_maxrss figure (includes the parent's high-water mark)."""
    exact = row.get("rss_method") == "VmHWM"
    return ("" if exact else "<= ") + _fmt(row["peak_rss_mb"], "MB")


def _largest_model(data: Path) -> Path | None:
    """The shared model whose points3D file is largest (tracks are stored there)."""
    best, size = None, -1
    for f in sorted(data.glob("**/points3D.*")):
        if f.suffix not in (".bin", ".txt"):
            continue
        s = f.stat().st_size * (1.0 if f.suffix == ".bin" else 0.4)
        if s > size:
            best, size = f.parent, s
    return best


# ---------------------------------------------------------------------------
# (4) numba compilation
# ---------------------------------------------------------------------------


def bench_compile(args, notes):
    model = SAMPLES / ("synthetic-small" if args.quick else "sacre-coeur")
    tmp = Path(tempfile.mkdtemp(prefix="krot_bench_"))
    cache = tmp / "numba_cache"
    cache.mkdir()
    out = {
        "model": _rel(model),
        "command": "python -m krot_colmap solve MODEL OUT -q",
        "bytecode": "Python bytecode cache on (PYTHONDONTWRITEBYTECODE unset for these runs)",
    }

    def run(tag, env_cache, extra=()):
        dest = tmp / f"out_{tag}"
        env = dict(os.environ)
        if env_cache is not None:
            env["NUMBA_CACHE_DIR"] = str(env_cache)
        # a warm run has Python's bytecode cache too, as after any first run of an
        # installed tool (where PYTHONDONTWRITEBYTECODE is set, every run compiles
        # the package's sources again: some 50 ms)
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        tic = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "krot_colmap", "solve", str(model), str(dest), "-q", *extra],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800,
        )  # fmt: skip
        wall = time.perf_counter() - tic
        if proc.returncode != 0:
            raise RuntimeError(f"rc {proc.returncode}: {proc.stderr.strip()[-300:]}")
        rep = json.loads((dest / "report.json").read_text())
        s = rep["solver"]
        return {
            "wall_s": wall,
            "solver_s": s["time_s"],
            "init_s": s.get("init_time_s"),
            "read_s": s.get("read_time_s"),
            "outside_solver_s": wall - s["time_s"],
        }

    try:
        if args.quick:
            out["cold"] = None
            out["note"] = "--quick: no empty-cache run (a cold compile takes minutes); warm = default cache"
            warm = [run(f"w{i}", None) for i in range(2)]
        else:
            out["cold"] = run("cold", cache)
            warm = [run(f"w{i}", cache) for i in range(args.runs)]
        out["warm_runs"] = warm
        out["warm_wall_s"] = _median([w["wall_s"] for w in warm])
        out["warm_outside_solver_s"] = _median([w["outside_solver_s"] for w in warm])
        out["warm_solver_s"] = _median([w["solver_s"] for w in warm])
        # the model and report.json alone: no HTML, open3d comparison or PLY
        lean = [run(f"j{i}", cache if not args.quick else None, ("--json-only",)) for i in range(2 if args.quick else args.runs)]
        out["warm_json_only_outside_solver_s"] = _median([w["outside_solver_s"] for w in lean])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


# ---------------------------------------------------------------------------
# targets and the report
# ---------------------------------------------------------------------------


def _ratio_row(item, figure, fig_txt, baseline, base_txt, target_txt, met, note="", ratio=None, ratio_txt=None):
    if ratio_txt is None:
        ratio_txt = _fmt(ratio, "x") if ratio is not None else "—"
    return {
        "item": item,
        "figure": fig_txt,
        "baseline": base_txt,
        "ratio": ratio_txt,
        "target": target_txt,
        "met": met,
        "note": note,
        "figure_value": figure,
        "baseline_value": baseline,
        "ratio_value": ratio,
    }


def _yes(b):
    return "n/a" if b is None else ("yes" if b else "NO")


def _kernel_scaling_txt(ks, n_all) -> str:
    """The threads row's note on single kernels in the same run (:func:`kernel_scaling`)."""
    if not ks:
        return ""
    names = {"compute_bound_loop": "a latency-bound loop", "throughput_bound_loop": "a throughput-bound loop",
             "residuals": "the residual evaluation", "schur_system": "the Schur system"}  # fmt: skip
    parts = [f"{names.get(k, k)} {_fmt(v['ratio'], 'x')}" for k, v in ks.items()]
    return f"; single kernels in this run, {n_all} threads vs 1: " + ", ".join(parts)


def build_rows(res, args):
    rows = []
    k = res.get("kernel")
    if k and "error" not in k:
        m = k["mean_us_batch"]
        rows.append(_ratio_row(
            "Triangulation, mean per instance (1 thread)", m, f"{_fmt(m, 'us')} (batch; per call {_fmt(k['mean_us_per_call'], 'us')})",
            PAPER_TRIANG_US, "paper 850 us", "< 10 us", _yes(m < 10), ratio=PAPER_TRIANG_US / m,
            note=f"median of {len(k['batch_runs_s'])} single-thread calls over all {k['n_points']} points / points",
        ))  # fmt: skip
        rows.append(_ratio_row(
            "Triangulation, p99 per instance", k["p99_us_per_call"], _fmt(k["p99_us_per_call"], "us"),
            None, "—", "—", "—",
            note=f"1-point calls minus {_fmt(k['call_overhead_us'], 'us')} empty-call overhead; "
            f"FDM iters mean {_fmt(k['fdm_iters_mean'])}, p99 {_fmt(k['fdm_iters_p99'])}, max {k['fdm_iters_max']}",
        ))  # fmt: skip
        rows.append(_ratio_row(
            "Triangulation vs convex reference (Clarabel, same instances)", m, _fmt(m, "us"),
            k["ref_mean_us"], f"Clarabel {_fmt(k['ref_mean_us'], 'us')}", "—", "—", ratio=k["ref_time_ratio"],
            note=f"{k['ref_sample']} points; max rel. distance outside its bracket {k['ref_max_rel_diff']:.2e}, "
            f"{k['ref_below_lower_bound']} below the certified lower bound",
        ))  # fmt: skip
    tw = res.get("tower")
    if tw and "error" not in tw:
        ref = tw["reference"]
        pi = tw["paper_init"]
        n_all = str(max(int(x) for x in pi))
        ours = pi[n_all]
        ours_t = ours["time_to_target_s"] if ours["reached"] else None
        ours_txt = _fmt(ours_t, "s") if ours_t is not None else f"not reached in {_fmt(ours['time_s'], 's')}"
        runs_note = f"{ours['runs']} run(s){' (median)' if ours['runs'] > 1 else ' (single run)'}"
        rows.append(_ratio_row(
            f"Tower from paper_init to 0.1 % of optimum ({n_all} threads)", ours_t, ours_txt,
            PAPER_TOWER_SEQ_S, "paper 387 s (seq.)", "<= 4 s and >= 100x",
            _yes(ours_t is not None and ours_t <= 4.0),
            ratio=PAPER_TOWER_SEQ_S / ours_t if ours_t else None,
            ratio_txt=None if ours_t else f"< {_fmt(PAPER_TOWER_SEQ_S / ours['time_s'], 'x')}",
            note=f"{runs_note}; optimum {ref['value_px']} px ({ref['source']}); target {tw['target_px']:.4f} px; "
            f"final max {_fmt(ours['detail'][0].get('max_px'), 'px')}",
        ))  # fmt: skip
        one = pi.get("1")
        if one is not None and n_all != "1":
            if one["reached"] and ours["reached"]:
                ratio = one["time_to_target_s"] / ours["time_to_target_s"]
                # the runs alternate between the thread counts: run i of each is a pair
                pairs = [a["time_to_target_s"] / b["time_to_target_s"] for a, b in zip(one["detail"], ours["detail"], strict=True)]
                basis = "time to target" + (
                    f", median of each; pair by pair {_fmt(min(pairs), 'x')} to {_fmt(max(pairs), 'x')}"
                    if len(pairs) > 1 else ""
                )
            else:
                ratio = one["time_per_sweep_s"] / ours["time_per_sweep_s"]
                basis = "time per sweep (target not reached)"
            rows.append(_ratio_row(
                f"Threads: {n_all} vs 1 on the Tower solve", ratio, _fmt(ratio, "x"), None,
                f"1 thread: {_fmt(one['time_per_sweep_s'], 's')}/sweep", ">= 1.7x", _yes(ratio >= 1.7),
                ratio=ratio, note=f"basis: {basis}; {n_all} threads {_fmt(ours['time_per_sweep_s'], 's')}/sweep "
                f"(plain sweeps without joint steps: {_fmt(one.get('pure_sweep_s'), 's')} vs "
                f"{_fmt(ours.get('pure_sweep_s'), 's')}, "
                f"{_fmt(one['pure_sweep_s'] / ours['pure_sweep_s'] if ours.get('pure_sweep_s') else None, 'x')}); "
                f"CPU/wall {_fmt(ours['detail'][0].get('cpu_per_wall'))} vs {_fmt(one['detail'][0].get('cpu_per_wall'))}; "
                f"load average before the section {res['meta'].get('probes', {}).get('tower', {}).get('load', 'n/a')}"
                + _kernel_scaling_txt(tw.get("kernel_scaling"), n_all),
            ))  # fmt: skip
            rows.append(_ratio_row(
                "Tower from paper_init, 1 thread", one["time_to_target_s"],
                _fmt(one["time_to_target_s"], "s") if one["reached"] else f"not reached in {_fmt(one['time_s'], 's')}",
                PAPER_TOWER_SEQ_S, "paper 387 s (seq.)", "—", "—",
                ratio=PAPER_TOWER_SEQ_S / one["time_to_target_s"] if one["reached"] else None,
                ratio_txt=None if one["reached"] else f"< {_fmt(PAPER_TOWER_SEQ_S / one['time_s'], 'x')}",
                note=f"{one['runs']} run(s)",
            ))  # fmt: skip
        so = tw.get("paper_init_sweeps_only")
        if so is not None:
            rows.append(_ratio_row(
                f"Tower from paper_init, sweeps only (no global steps, {so['threads']} threads)", so["time_to_target_s"],
                _fmt(so["time_to_target_s"], "s") if so["reached"] else f"not reached in {_fmt(so['time_s'], 's')}",
                PAPER_TOWER_SEQ_S, "paper 387 s (seq.)", "—", "—",
                ratio=PAPER_TOWER_SEQ_S / so["time_to_target_s"] if so["reached"] else None,
                ratio_txt=None if so["reached"] else f"< {_fmt(PAPER_TOWER_SEQ_S / so['time_s'], 'x')}",
                note="single run; resection-intersection + FDM alone (global_steps=0): the block coordinate "
                f"descent creep; final max {_fmt(so['detail'][0].get('max_px'), 'px')}",
            ))  # fmt: skip
        di = tw["default_init"]
        d0 = di["detail"][0]
        rows.append(_ratio_row(
            f"Tower from default init ({n_all} threads)", di["time_to_target_s"],
            (_fmt(di["time_to_target_s"], "s") if di["reached"] else f"not reached in {_fmt(di['time_s'], 's')}")
            + f" + init {_fmt(di['init_time_s'], 's')}",
            None, "—", "—", "—",
            note=f"{di['runs']} run(s); init max {_fmt(di['init']['max_px'], 'px')}; solve total {_fmt(di['time_s'], 's')}, "
            f"{d0['sweeps']} sweeps, certified {d0.get('certified')}, final max {_fmt(d0.get('max_px'), 'px')}",
        ))  # fmt: skip
        peers = tw.get("peers", {})
        ours_cmp = ours_t if ours_t is not None else ours["time_s"]
        lb = "" if ours_t is not None else " (ours did not reach the target: its time is > the cap, so the ratio is an upper bound)"
        up = "" if ours_t is not None else "< "
        cb = peers.get("convex_bisection")
        if cb and "error" not in cb:
            r = cb["time_s"] / ours_cmp
            capped = not cb["reached"]
            if capped and ours_t is None:
                rtxt = "n/a (neither reached)"
            elif capped:
                rtxt = f"> {_fmt(r, 'x')}"
            else:
                rtxt = f"{up}{_fmt(r, 'x')}"
            rows.append(_ratio_row(
                "Speed-up over the convex bisection (same accuracy), from paper_init", r, rtxt,
                cb["time_s"], f"bisection {'> ' if capped else ''}{_fmt(cb['time_s'], 's')}", ">= 20x",
                _yes(r >= 20 and ours_t is not None) if not capped else (_yes(False) if r < 20 or ours_t is None else "yes (bound)"),
                ratio=r, ratio_txt=rtxt,
                note=f"single run; {len(cb['tests'])} Clarabel solves; bracket [{cb['lo']:.4f}, {cb['hi']:.4f}] px"
                + (f"; capped at {cb['time_cap_s']:.0f} s" if capped else "") + lb,
            ))  # fmt: skip
        if cb and "error" not in cb and di["reached"]:
            ours_d = di["time_to_target_s"] + di["init_time_s"]
            r = cb["time_s"] / ours_d
            capped = not cb["reached"]
            rows.append(_ratio_row(
                "Speed-up over the convex bisection, ours from default init (init + solve)", r,
                f"{'> ' if capped else ''}{_fmt(r, 'x')}", cb["time_s"],
                f"bisection {'> ' if capped else ''}{_fmt(cb['time_s'], 's')}", "(>= 20x)",
                _yes(r >= 20), ratio=r, ratio_txt=f"{'> ' if capped else ''}{_fmt(r, 'x')}",
                note=f"ours {_fmt(ours_d, 's')} to 0.1 % incl. init; the bisection starts from the paper_init max "
                "(the issue's target is stated from paper_init: row above)",
            ))  # fmt: skip
        gl = peers.get("glomap_positioner")
        if gl and "error" not in gl:
            r = gl["time_s"] / ours_cmp
            rows.append(_ratio_row(
                "GLOMAP global positioning (pycolmap) time / ours", r, f"{up}{_fmt(r, 'x')}",
                gl["time_s"], f"GLOMAP {_fmt(gl['time_s'], 's')}", ">= 1x (no slower)",
                _yes(r >= 1 and ours_t is not None), ratio=r, ratio_txt=f"{up}{_fmt(r, 'x')}",
                note=f"single run; its max {_fmt(gl['max_px'], 'px')} (finite max {_fmt(gl.get('max_finite_px'), 'px')}), "
                f"mean {_fmt(gl['mean_px'], 'px')} "
                f"({gl['n_behind']} behind); rotations changed <= {_fmt(gl['rotation_change_deg'], 'deg')}" + lb,
            ))  # fmt: skip
        ba = peers.get("bundle_adjustment")
        if ba and "error" not in ba:
            r = ba["time_s"] / ours_cmp
            rows.append(_ratio_row(
                "pycolmap BA, rotations constant: time / ours", r, f"{up}{_fmt(r, 'x')}",
                ba["time_s"], f"BA {_fmt(ba['time_s'], 's')}", "—", "—", ratio=r, ratio_txt=f"{up}{_fmt(r, 'x')}",
                note=f"single run from paper_init; its max {_fmt(ba['max_px'], 'px')} (finite max "
                f"{_fmt(ba.get('max_finite_px'), 'px')}), mean {_fmt(ba['mean_px'], 'px')}; "
                f"{ba['n_obs']} obs kept" + lb,
            ))  # fmt: skip
    sc = res.get("scaling")
    if sc:
        big = next((r for r in sc["rows"] if r.get("name") == "lund-L-2.0M" and "error" not in r), None)
        if big:
            rows.append(_lund_row(big))
        fit = sc.get("fit")
        if fit:
            r = fit["ratio_largest_smallest"]
            rows.append(_ratio_row(
                "Time per sweep vs observations (per-obs cost, largest / smallest)", r, _fmt(r, "x"),
                None, f"slope {_fmt(fit['slope_ns_per_obs'], 'ns/obs')}", "linear: <= 1.5x", _yes(r <= 1.5), ratio=r,
                note="time per plain sweep (no joint steps) per observation; "
                + ", ".join(_fmt(x, "ns") for x in fit["per_obs_ns"]),
            ))  # fmt: skip
    cp = res.get("compile")
    if cp and "error" not in cp:
        o = cp["warm_outside_solver_s"]
        rows.append(_ratio_row(
            "Warm CLI solve: time outside the solver", o, _fmt(o, "s"), None,
            f"warm wall {_fmt(cp['warm_wall_s'], 's')}", "< 1 s", _yes(o < 1.0),
            note=f"{cp['model']}; median of {len(cp['warm_runs'])} runs; wall minus report.json solver.time_s "
            f"(includes read {_fmt(_median([w.get('read_s') for w in cp['warm_runs']]), 's')} and init "
            f"{_fmt(_median([w.get('init_s') for w in cp['warm_runs']]), 's')})",
        ))  # fmt: skip
        oj = cp.get("warm_json_only_outside_solver_s")
        if oj is not None:
            rows.append(_ratio_row(
                "Warm CLI solve --json-only: time outside the solver", oj, _fmt(oj, "s"), None,
                "(model and report.json only)", "< 1 s", _yes(oj < 1.0),
                note="same runs without report.html, compare.ply and the open3d comparison",
            ))  # fmt: skip
        if cp.get("cold"):
            c = cp["cold"]["wall_s"]
            rows.append(_ratio_row(
                "Numba: first run with an empty cache", c, _fmt(c, "s"), cp["warm_wall_s"],
                f"warm {_fmt(cp['warm_wall_s'], 's')}", "—", "—", ratio=c / cp["warm_wall_s"],
                note="NUMBA_CACHE_DIR = empty temp dir; single run",
            ))  # fmt: skip
    return rows


def _lund_row(big):
    """The Lund (L) target's summary row, timed like Tower's: to within 0.1 % of the optimum.

    The optimum's reference is the lower end of the scene's certified bracket
    (:func:`scaling_bound`), not the run's own end. The target is met when the max came within 0.1 % of it (``max <= 1.001
    bound``) in under 60 s, init included, with under 2 GB peak; the time to the
    stationarity certificate is in the row too.
    """
    b = big.get("convex_bound") or {}
    lb = b.get("lower_bound_px")
    hit = big.get("time_to_optimum_s")
    total = big["init_s"] + hit if hit is not None else None
    cert = big["init_s"] + big["time_s"] if big.get("certified") else None
    ok = total is not None and total < 60 and big["peak_rss_mb"] < 2048
    if total is None:
        fig = "not reached" if lb is not None else "no certified lower bound (run without --no-bound)"
    else:
        fig = f"{_fmt(total, 's')} (init {_fmt(big['init_s'], 's')} + solve {_fmt(hit, 's')}), {_rss_txt(big)} peak"
    cert_txt = f"certificate (stationarity) after {_fmt(cert, 's')}" if cert is not None else "not certified"
    lb_txt = f"{lb:.6f} px" if lb is not None else "—"
    return _ratio_row(
        "Lund (L)-shaped synthetic (2.0 M obs) to within 0.1 % of the optimum", total, fig,
        PAPER_LUND_L_SEQ_S, "paper 5,880 s (seq.)", "< 60 s, < 2 GB", _yes(ok),
        ratio=PAPER_LUND_L_SEQ_S / total if total else None,
        note=f"single run; {big['n_obs']} obs; optimum's certified lower bound {lb_txt} "
        f"({'cached' if b.get('cached') else 'bisected in this run'}), target max <= 1.001 x it; "
        f"final max {big.get('max_px', float('nan')):.6f} px, {big['sweeps']} sweeps, {cert_txt}, capped {big['capped']}; "
        f"the end within 0.1 % of the optimum by the convex bound: {_bound_txt(big)}",
    )  # fmt: skip


def _md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(str(x).replace("|", "/") for x in r) + " |")
    return "\n".join(out)


def to_markdown(res, rows):
    m = res["meta"]
    lines = [
        "# krot_colmap benchmark",
        "",
        f"{m['date']} UTC; {m['cpus']} CPUs ({m['cpu']}), load average at start {m['load_start']}, at end "
        f"{m.get('load_end')}; numba threads {m['numba_threads']}; total {_fmt(m.get('total_s'), 's')}; "
        f"command `{m['command']}`.",
        "",
        "## Summary",
        "",
        _md_table(
            ["item", "figure", "baseline", "ratio", "target", "met", "notes"],
            [[r["item"], r["figure"], r["baseline"], r["ratio"], r["target"], r["met"], r["note"]] for r in rows],
        ),
    ]
    k = res.get("kernel")
    lines += ["", "## Triangulation kernel", ""]
    if k and "error" not in k:
        lines += [
            f"{k['model']}: {k['n_points']} points, {k['n_obs']} observations; start: {k['start']}. "
            "Mean = one single-thread call over all points / number of points; per-instance figures time one "
            "call per point (1-point CSR slice) minus the median of 2,000 empty calls.",
            "",
            _md_table(
                ["figure", "value"],
                [
                    ["mean per instance (batch)", _fmt(k["mean_us_batch"], "us")],
                    ["mean / p99 / max per call", f"{_fmt(k['mean_us_per_call'], 'us')} / "
                     f"{_fmt(k['p99_us_per_call'], 'us')} / {_fmt(k['max_us_per_call'], 'us')}"],
                    ["empty-call overhead", _fmt(k["call_overhead_us"], "us")],
                    ["FDM iterations mean / p99 / max (at cap)", f"{_fmt(k['fdm_iters_mean'])} / "
                     f"{_fmt(k['fdm_iters_p99'])} / {k['fdm_iters_max']} ({k['fdm_iters_at_cap']})"],
                    ["Clarabel bisection per instance", f"{_fmt(k['ref_mean_us'], 'us')} "
                     f"({_fmt(k['ref_tests_mean'])} SOCPs each, {k['ref_sample']} points)"],
                    ["max rel. distance of ours outside the reference bracket [lo, hi]",
                     f"{k['ref_max_rel_diff']:.2e} (largest (ours - hi)/hi {k['ref_max_rel_excess']:.2e}; "
                     f"widest bracket {k['ref_max_bracket_rel']:.1e}, {k['ref_below_lower_bound']} below lo)"],
                ],
            ),  # fmt: skip
        ]
    else:
        lines.append(f"not run: {k.get('error') if k else 'skipped'}")
    tw = res.get("tower")
    lines += ["", "## Tower solve", ""]
    if tw and "error" not in tw:
        ref = tw["reference"]
        lines += [
            f"{tw['model']}: {tw['n_images']} images, {tw['n_points']} points, {tw['n_obs']} observations; "
            f"start max {_fmt(tw['start']['max_px'], 'px')}, mean {_fmt(tw['start']['mean_px'], 'px')}. "
            f"Reference optimum {ref['value_px']:.5g} px, source: {ref['source']} (cache key `{ref['key']}`, "
            f"{'read from cache' if ref['cached'] else 'written to cache'}); target = 1.001 x = {tw['target_px']:.4f} px.",
            "",
        ]
        trs = []
        for th, v in tw["paper_init"].items():
            d = v["detail"][0]
            trs.append([f"paper_init, {th} thread(s)", v["runs"], _fmt(v["time_to_target_s"], "s"), v["reached"],
                        _fmt(v["time_s"], "s"), d["sweeps"], _fmt(v["time_per_sweep_s"], "s"),
                        _fmt(d.get("max_px"), "px"), d.get("certified"), d["capped"]])  # fmt: skip
        di = tw["default_init"]
        d = di["detail"][0]
        trs.append([f"default init ({_fmt(di['init_time_s'], 's')} init), {d['threads']} threads", di["runs"],
                    _fmt(di["time_to_target_s"], "s"), di["reached"], _fmt(di["time_s"], "s"), d["sweeps"],
                    _fmt(d["time_per_sweep_s"], "s"), _fmt(d.get("max_px"), "px"), d.get("certified"), d["capped"]])  # fmt: skip
        lines.append(_md_table(
            ["run", "runs", "time to 0.1 %", "reached", "total", "sweeps", "s/sweep", "final max", "certified", "capped"],
            trs,
        ))  # fmt: skip
        ks = tw.get("kernel_scaling")
        if ks:
            lines += [
                "",
                "Single kernels at 1 thread and at all threads in this run (alternating, medians): what the "
                "machine's second core gives compute-bound code and the solver's kernels here. The "
                "latency-bound loop (four dependent multiply-add chains a chunk) leaves a core's units "
                "mostly idle; the throughput-bound one (each thread over its own 4 KB row) keeps them busy, "
                "so it gains from a second thread only what a second core's own units give: two "
                "hyperthreads of one core run the first about 2x faster, the second well under.",
                "",
                _md_table(
                    ["kernel", "1 thread", "all threads", "ratio"],
                    [[k, _fmt(v["one_s"], "s"), _fmt(v["all_s"], "s"), _fmt(v["ratio"], "x")] for k, v in ks.items()],
                ),
            ]
        pf = tw.get("profile", {})
        if "error" not in pf and pf:
            tot = pf["sweep_total"]
            lines += [
                "",
                f"### Where a full sweep spends its time (Tower from paper_init, {pf['threads']} threads, median of "
                f"{pf['sweeps_profiled']} sweeps over every point and observation, no window)",
                "",
                _md_table(
                    ["part", "seconds", "share"],
                    [[n, _fmt(pf[n], "s"), f"{100 * pf[n] / tot:.0f} %"] for n in ("intersect", "resect", "normalise", "residuals")]
                    + [["one joint step (certificate min-norm + line search)", _fmt(pf["joint_step"], "s"), "—"],
                       ["certificate min-norm alone", _fmt(pf["joint_min_norm"], "s"), "—"]],
                ),
                "",
                f"FDM iterations per sub-problem in these sweeps: points mean {_fmt(pf['iters']['point_mean'])}, "
                f"max {pf['iters']['point_max']}; cameras mean {_fmt(pf['iters']['camera_mean'])}, "
                f"max {pf['iters']['camera_max']}.",
            ]  # fmt: skip
        peers = tw.get("peers", {})
        if peers:
            lines += ["", "### Peers (same model, same run, single runs)", ""]
            prs = []
            for name, v in peers.items():
                if "error" in v:
                    prs.append([name, "error", v["error"][:120], "", ""])
                elif name == "convex_bisection":
                    prs.append([name, _fmt(v["time_s"], "s") + (" (capped)" if not v["reached"] else ""),
                                f"bracket [{v['lo']:.4f}, {v['hi']:.4f}] px", f"{len(v['tests'])} Clarabel solves",
                                f"reached 0.1 %: {v['reached']}"])  # fmt: skip
                else:
                    prs.append([name, _fmt(v["time_s"], "s"), f"max {_fmt(v['max_px'], 'px')}, mean {_fmt(v['mean_px'], 'px')}",
                                f"{v['n_obs']} obs, {v['n_behind']} behind", v.get("options", "")])  # fmt: skip
            lines.append(_md_table(["peer", "time", "result (our residual)", "size", "notes"], prs))
    else:
        lines.append(f"not run: {tw.get('error') if tw else 'skipped'}")
    sc = res.get("scaling")
    lines += ["", "## Scaling", ""]
    if sc:
        lines.append("Each size in its own child process (peak RSS = the child's VmHWM; runs before this fix "
                     "recorded ru_maxrss, which includes the parent's high-water mark: an upper bound); default init, "
                     f"all threads; solves capped at {args_cap_text(res)}. Single runs.")
        lines.append("")
        srs = []
        for r in sc["rows"]:
            if "error" in r:
                srs.append([r["name"], "error", r["error"][:100]] + [""] * 12)
                continue
            srs.append([r["name"], r["n_obs"], r["n_images"], r["n_points"], _fmt(r["mean_track"]),
                        _fmt(r["init_s"], "s"), _fmt(r["time_s"], "s"), r["sweeps"], _fmt(r["median_sweep_s"], "s"),
                        _fmt(r.get("pure_sweep_s"), "s"), _fmt(r.get("time_to_optimum_s"), "s"), r.get("certified"),
                        _fmt(r.get("max_px"), "px"), _rss_txt(r), _bound_txt(r)])  # fmt: skip
        lines.append(_md_table(
            ["scene", "obs", "images", "points", "track", "init", "solve", "sweeps", "median s/sweep (with joint steps)",
             "plain sweep", "solve to 0.1 % of the optimum", "certified", "final max", "peak RSS",
             "within 0.1 % of the optimum (convex bound)"],
            srs,
        ))  # fmt: skip
        lines += ["", "The convex bound drops every observation but the whole tracks of the points with an error near "
                  "the final max (a relaxation: its optimum is at most the problem's), and Clarabel certifies a level "
                  "at or above 0.999 x the max infeasible for them: a proof, not the stationarity test, that the "
                  "solve ended within 0.1 % of the optimum. Once proven, the levels between that one and the max are "
                  "bisected to 1e-4 of the max, each decided by whole tracks added until it is: infeasible for a set "
                  "of tracks, a lower bound of the optimum; feasible for them with every other point, re-triangulated "
                  "at their translations, below it, an upper bound (the whole solution's max). The bracket is cached "
                  "in `cache/bounds.json` by the problem's fingerprint, and \"solve to 0.1 % of the optimum\" is the "
                  "end of the first sweep whose max is within 1.001 x its lower end, the measure of Tower's solves."]  # fmt: skip
        fit = sc.get("fit")
        if fit:
            lines += ["", f"Linear fit of median sweep time vs observations (synthetic): slope "
                      f"{_fmt(fit['slope_ns_per_obs'], 'ns')} per observation, intercept {_fmt(fit['intercept_ms'], 'ms')}; "
                      f"per-observation cost largest / smallest = {fit['ratio_largest_smallest']:.2f}, "
                      f"largest / second largest = {fit['ratio_largest_second']:.2f}."]  # fmt: skip
    cp = res.get("compile")
    lines += ["", "## Numba compilation", ""]
    if cp and "error" not in cp:
        c = cp.get("cold")
        lines.append(f"`{cp['command']}` on {cp['model']}: cold (empty NUMBA_CACHE_DIR) "
                     f"{_fmt(c['wall_s'], 's') if c else 'n/a'}; warm wall {_fmt(cp['warm_wall_s'], 's')} "
                     f"(median of {len(cp['warm_runs'])}), of which solver {_fmt(cp['warm_solver_s'], 's')} and "
                     f"outside the solver {_fmt(cp['warm_outside_solver_s'], 's')} (read + extract "
                     f"{_fmt(_median([w.get('read_s') for w in cp['warm_runs']]), 's')}, linear init "
                     f"{_fmt(_median([w.get('init_s') for w in cp['warm_runs']]), 's')}, the rest: interpreter, imports, "
                     f"cache load, alignment, writing the model and report). {cp.get('bytecode', '')}. "
                     f"{cp.get('note', '')}")  # fmt: skip
    else:
        lines.append(f"not run: {cp.get('error') if cp else 'skipped'}")
    lines += _machine_md(m.get("probes"))
    lines += ["", "## Notes", ""]
    lines += [f"- {n}" for n in res["notes"]] or ["- none"]
    return "\n".join(lines) + "\n"


def _machine_md(probes):
    """The Markdown section of the machine probes (:func:`machine_probe`), before each section and at the end."""
    lines = ["", "## Machine", ""]
    if not probes:
        return lines + ["not probed"]
    lines += [
        "Three single-thread timings before each section and at the end (best of 3 each): how fast the "
        "machine was at that moment. A shared machine's speed moves with its neighbours, so figures from "
        "sections whose probes differ compare less well than the ratios measured within one section.",
        "",
        _md_table(
            ["before", "multiply-add (ns)", f"dense LU n={PROBE_DENSE_N} (GFlop/s)", f"sum of {8 * PROBE_STREAM_N // 10**6} MB (GB/s)", "load average"],
            [[name, _fmt(p["fma_ns"], digits=3), _fmt(p["dense_gflops"], digits=3), _fmt(p["stream_gbs"], digits=3),
              p["load"]] for name, p in probes.items()],
        ),  # fmt: skip
    ]
    spread = probe_spread(probes)
    if spread is not None:
        lines += ["", f"Largest spread: the {PROBE_LABELS[spread[0]]}, {spread[1]:.2f}x between the slowest and the "
                  "fastest probe."]
    return lines


def args_cap_text(res):
    a = res["meta"]["args"]
    return f"{a['scaling_cap']:.0f} s ({a['big_cap']:.0f} s for the 1,208-image scene), max {a['max_sweeps']} sweeps"


def print_table(rows):
    w = [max(len(str(r[k])) for r in rows + [dict(item="item", figure="figure", ratio="ratio", target="target", met="met")])
         for k in ("item", "figure", "ratio", "target", "met")]  # fmt: skip
    head = ("item", "figure", "ratio", "target", "met")
    print("  ".join(h.ljust(x) for h, x in zip(head, w, strict=True)))
    for r in rows:
        print("  ".join(str(r[k]).ljust(x) for k, x in zip(head, w, strict=True)))


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="shared data folder")
    ap.add_argument("--out", type=Path, default=ROOT / "bench_out", help="output folder")
    ap.add_argument("--quick", action="store_true", help="seconds: sample_models/synthetic-small, tiny scaling")
    ap.add_argument("--only", default="kernel,tower,scaling,compile", help="sections to run, comma separated")
    ap.add_argument("--runs", type=int, default=3, help="repetitions of cheap items (median)")
    ap.add_argument("--cheap-s", type=float, default=20.0, help="an item whose first run took longer runs once")
    ap.add_argument("--time-cap", type=float, default=120.0, help="seconds per Tower solve")
    ap.add_argument("--max-sweeps", type=int, default=500, help="sweep cap per solve")
    ap.add_argument("--peer-timeout", type=float, default=300.0, help="seconds for the convex bisection peer")
    ap.add_argument("--no-peers", action="store_true", help="skip the peers")
    ap.add_argument("--reference-value", type=float, help="seed the cached optimum (px), e.g. 4.6318")
    ap.add_argument("--reference-source", help="where --reference-value comes from (recorded)")
    ap.add_argument("--kernel-sample", type=int, default=100, help="points solved by the convex reference")
    ap.add_argument("--scaling-cap", type=float, default=180.0, help="seconds per scaling solve")
    ap.add_argument("--big-cap", type=float, default=300.0, help="seconds for the 1,208-image scaling solve")
    ap.add_argument("--sizes", help="scaling scenes to run (names, comma separated)")
    ap.add_argument("--no-bound", action="store_true", help="skip the convex bracket of each scaling solve's optimum (and the time to it)")
    ap.add_argument("--bound-cap", type=float, default=1200.0,
                    help="seconds for the convex bracket of one scaling solve's optimum (Clarabel on whole tracks "
                    "near the max; cached in OUT/cache/bounds.json)")
    ap.add_argument("--rebuild", action="store_true", help="only rewrite the tables from OUT/benchmark.json")
    ap.add_argument("--_child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.runs = min(args.runs, 2)
        args.time_cap = min(args.time_cap, 20.0)
        args.peer_timeout = min(args.peer_timeout, 30.0)
        args.scaling_cap = min(args.scaling_cap, 20.0)
        args.big_cap = min(args.big_cap, 20.0)
        args.kernel_sample = min(args.kernel_sample, 10)
        args.bound_cap = min(args.bound_cap, 30.0)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args._child:
        _child(args._child)
        return 0
    t_start = time.perf_counter()
    if args.rebuild:
        res = json.loads((args.out / "benchmark.json").read_text())
        saved = argparse.Namespace(**{**vars(args), **res["meta"]["args"]})
        rows = build_rows(res, saved)
        res["summary"] = rows
        (args.out / "benchmark.json").write_text(json.dumps(res, indent=2, default=_json_default) + "\n")
        (args.out / "benchmark.md").write_text(to_markdown(res, rows))
        print_table(rows)
        return 0
    import numba

    sections = set(args.only.split(","))
    out_dir = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    res = {
        "meta": {
            "date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "cpus": os.cpu_count(),
            "cpu": platform.processor() or platform.machine(),
            "load_start": _loadavg(),
            "numba_threads": int(numba.config.NUMBA_NUM_THREADS),
            "python": platform.python_version(),
            "numba": numba.__version__,
            "numpy": np.__version__,
            "command": "python scripts/benchmark.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "_child"},
        },
        "notes": notes,
    }
    res["meta"]["args"]["data"] = _rel(args.data)
    res["meta"]["args"]["out"] = _rel(args.out)
    if args.quick:
        kernel_model = init_model = ref_model = SAMPLES / "synthetic-small"
        notes.append("--quick: every Tower item runs on sample_models/synthetic-small instead (not comparable)")
    else:
        kernel_model = ref_model = args.data / "alcatraz-watertower" / "model"
        init_path = args.data / "alcatraz-watertower" / "paper_init"
        init_model = init_path
    seeded_default = args.reference_value is not None and args.reference_source is None
    if seeded_default and not args.quick and abs(args.reference_value - FIELD_NOTES_TOWER_OPT) < 1e-9:
        args.reference_source = (
            "seeded with --reference-value from shared FIELD-NOTES: Clarabel bisection bracket "
            "4.6314-4.6318 px (712 s)"
        )

    def section(name, fn):
        if name not in sections:
            return
        print(f"[{time.perf_counter() - t_start:7.1f} s] {name} ...", flush=True)
        res["meta"].setdefault("probes", {})[name] = machine_probe()
        try:
            res[name] = fn()
        except Exception as exc:
            res[name] = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()[-2000:]}
            notes.append(f"section {name} failed: {type(exc).__name__}: {exc}")
        _write(res, args, out_dir, t_start, partial=True)

    section("kernel", lambda: bench_kernel(kernel_model, args))
    section("tower", lambda: bench_tower(init_model, ref_model, args, out_dir, notes))
    section("scaling", lambda: bench_scaling(args, args.data, notes))
    section("compile", lambda: bench_compile(args, notes))
    res["meta"].setdefault("probes", {})["end"] = machine_probe()
    spread = probe_spread(res["meta"]["probes"])
    if spread is not None and spread[1] > PROBE_SPREAD:
        notes.append(
            f"the machine changed speed during the run: its probe's {PROBE_LABELS[spread[0]]} moved "
            f"{spread[1]:.2f}x between sections (## Machine); figures from different sections compare less well than ratios within one"
        )
    rows = _write(res, args, out_dir, t_start, partial=False)
    print()
    print_table(rows)
    print(f"\nwrote {_rel(out_dir / 'benchmark.json')} and {_rel(out_dir / 'benchmark.md')} "
          f"in {time.perf_counter() - t_start:.0f} s")  # fmt: skip
    return 0


def _write(res, args, out_dir, t_start, partial):
    res["meta"]["total_s"] = time.perf_counter() - t_start
    res["meta"]["load_end"] = _loadavg()
    res["meta"]["partial"] = partial
    rows = build_rows(res, args)
    res["summary"] = rows
    (out_dir / "benchmark.json").write_text(json.dumps(res, indent=2, default=_json_default) + "\n")
    (out_dir / "benchmark.md").write_text(to_markdown(res, rows))
    return rows


def _json_default(o):
    if isinstance(o, np.integer | np.bool_):
        return o.item()
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, Path):
        return _rel(o)
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
