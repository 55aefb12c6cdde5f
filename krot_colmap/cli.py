"""Command line: ``krot-colmap solve INPUT_MODEL OUTPUT_DIR``.

Exit codes: 0 success, 2 usage or input error (one line on stderr), 1 an
internal failure, 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys

from . import __version__

logger = logging.getLogger("krot_colmap")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="krot-colmap",
        description=(
            "Re-solve the camera translations and 3D points of a COLMAP model from its "
            "rotations and tracks alone, by minimising the maximum reprojection error "
            "(known-rotation L-infinity problem, resection-intersection with the fast "
            "descent method), with a certificate of global optimality."
        ),
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser(
        "solve",
        help="solve the known-rotation minimax problem on a COLMAP model",
        description=(
            "Keep every registered image's rotation and the tracks, discard translations "
            "and 3D points, re-solve both at the certified minimax optimum, and write a "
            "COLMAP model plus report.json to OUTPUT_DIR. The input is never modified."
        ),
        epilog=(
            "Bad input (a missing, partial, truncated or corrupt model, NaN/inf keypoints or "
            "rotations, non-unit quaternions, unsupported camera models, cameras that cannot "
            "undistort their keypoints) is refused: exit 2, one line on stderr. Degenerate "
            "scenes: images that see fewer than 2 determined points and points whose rays are "
            "within 1 px of parallel are left out of the solve and of the output; a graph in "
            "several connected components is solved per component (see --keep-components); "
            "both are counted in report.json. Input observations behind their camera are "
            "reported (before.n_behind) and re-solved with positive depths. Duplicate "
            "observations of a point in one image are kept, one residual each. The output is "
            "written to a temporary folder beside OUTPUT_DIR, read back and renamed into "
            "place: on any error or Ctrl-C (exit 130) nothing is left behind."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    s.add_argument("input_model", metavar="INPUT_MODEL", help="COLMAP sparse model folder (.bin or .txt)")
    s.add_argument("output_dir", metavar="OUTPUT_DIR", help="folder to write (created; must be empty unless --overwrite)")
    s.add_argument("--norm", choices=["2", "1", "inf"], default="2", help="p of the pixel error norm")
    s.add_argument(
        "--init", choices=["linear", "input"], default="linear",
        help="start from the linear known-rotation solve, or from the input's own translations and points",
    )  # fmt: skip
    s.add_argument("--threads", type=int, default=0, help="solver threads (0: all cores)")
    s.add_argument("--max-sweeps", type=int, default=500, help="cap on resection-intersection sweeps")
    s.add_argument(
        "--global-steps", type=int, default=8, metavar="N",
        help="cap on global reweighted linear steps before the sweeps, which correct a start that is "
        "wrong at large scale (0: resection-intersection sweeps only)",
    )  # fmt: skip
    s.add_argument(
        "--time-limit", type=float, default=0.0, metavar="SECONDS",
        help="stop the solve after the sweep or joint step during which this many seconds have "
        "passed and write the solution reached so far, reported as not certified (0: no limit; "
        "applies to each component)",
    )  # fmt: skip
    s.add_argument("--text", action="store_true", help="write a text model instead of binary")
    s.add_argument("--overwrite", action="store_true", help="replace a non-empty OUTPUT_DIR")
    s.add_argument("--no-align", action="store_true", help="do not align the result to the input's camera centres")
    s.add_argument(
        "--keep-components", choices=["largest", "all"], default="largest",
        help="when the image-point graph falls apart (no common scale): write the component with the "
        "most observations, or every one, each solved and aligned to the input separately",
    )  # fmt: skip
    s.add_argument(
        "--json-only", action="store_true",
        help="write the model and report.json only: no report.html, compare.ply or open3d comparison "
        "(saves about 0.3 s on a small model; not with --images or --bundle-adjust)",
    )  # fmt: skip
    s.add_argument("--images", metavar="DIR", help="photos folder: overlays of the worst images beside the report")
    s.add_argument("--num-overlays", type=int, default=4, metavar="N", help="how many of the worst images get an overlay")
    s.add_argument(
        "--bundle-adjust", action="store_true",
        help="bundle-adjust the solved model with pycolmap (written to OUTPUT_DIR/ba/), and the input for comparison",
    )  # fmt: skip
    _add_bundle_arguments(s)
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    s.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    r = sub.add_parser(
        "report",
        help="error statistics of a COLMAP model, optionally compared with a reference model",
        description=(
            "Error statistics of MODEL under the solver's residual (overall, per image, per track "
            "length, points behind cameras); with --reference, the open3d comparison with a second "
            "model of the same scene (same point3D_id and image_id). Prints a summary; with --out, "
            "also writes report.json, report.html, compare.ply and overlays there."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    r.add_argument("model", metavar="MODEL", help="COLMAP sparse model folder (.bin or .txt)")
    r.add_argument("--reference", metavar="REF_MODEL", help="a second model of the same scene to compare with")
    r.add_argument("--images", metavar="DIR", help="photos folder: overlays of the worst images (needs --out)")
    r.add_argument("--out", metavar="DIR", help="folder to write the report files into")
    r.add_argument("--num-overlays", type=int, default=4, metavar="N", help="how many of the worst images get an overlay")
    r.add_argument("--norm", choices=["2", "1", "inf"], default="2", help="p of the pixel error norm")
    r.add_argument("--overwrite", action="store_true", help="replace a non-empty --out folder")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    r.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


def _add_bundle_arguments(s: argparse.ArgumentParser) -> None:
    g = s.add_argument_group("bundle adjustment (with --bundle-adjust; pycolmap's BundleAdjustmentOptions)")
    g.add_argument("--ba-fixed-intrinsics", action="store_true", help="do not refine focal lengths and distortion")
    g.add_argument("--ba-refine-principal-point", action="store_true", help="refine the principal points too")
    g.add_argument("--ba-fixed-rotations", action="store_true", help="keep every cam_from_world rotation fixed")
    g.add_argument("--ba-max-iterations", type=int, default=100, metavar="N", help="Ceres iterations")
    g.add_argument("--ba-loss", choices=("trivial", "soft_l1", "cauchy", "huber"), default="trivial",
                   help="Ceres loss function")  # fmt: skip
    g.add_argument("--ba-loss-scale", type=float, default=1.0, metavar="PX", help="the robust loss's scale in pixels")
    g.add_argument(
        "--ba-option", action="append", default=[], metavar="NAME=VALUE",
        help="any other BundleAdjustmentOptions setting by dotted name, e.g. "
        "ceres.solver_options.function_tolerance=1e-8 (repeatable)",
    )  # fmt: skip


def _bundle_options(args: argparse.Namespace):
    from .bundle import BundleOptions, pycolmap_options

    extra = []
    for item in args.ba_option:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--ba-option {item!r}: expected NAME=VALUE")
        extra.append((name.strip(), value))
    opts = BundleOptions(
        refine_focal_length=not args.ba_fixed_intrinsics,
        refine_extra_params=not args.ba_fixed_intrinsics,
        refine_principal_point=args.ba_refine_principal_point,
        refine_rotations=not args.ba_fixed_rotations,
        max_iterations=args.ba_max_iterations,
        loss=args.ba_loss,
        loss_scale=args.ba_loss_scale,
        threads=args.threads if args.threads > 0 else -1,
        extra=tuple(extra),
    )
    pycolmap_options(opts)  # refuse bad settings before the solve
    return opts


class _Steps:
    """One progress line on a terminal: the current step, the sweeps' max error, the time."""

    def __init__(self) -> None:
        import threading

        from tqdm import tqdm

        self.bar = tqdm(file=sys.stderr, leave=False, bar_format="{desc} [{elapsed}]", desc="starting")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, daemon=True)
        self._thread.start()

    def _tick(self) -> None:  # keep the clock moving during a long step
        while not self._stop.wait(0.5):
            self.bar.refresh()

    def step(self, name: str) -> None:
        self.bar.set_description_str(name)

    def sweep(self, sweep: int, max_error: float) -> None:
        self.bar.set_description_str(f"sweep {sweep}: max {max_error:.4f} px")

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bar.close()


def _progress(args: argparse.Namespace) -> _Steps | None:
    return _Steps() if not args.quiet and sys.stderr.isatty() else None


def _setup_logging(quiet: bool, verbose: bool) -> None:
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("[%(asctime)s %(name)s %(levelname)s] %(message)s", "%H:%M:%S"))
    logger.handlers[:] = [handler]
    logger.setLevel(level)
    logger.propagate = False


def _run_solve(args: argparse.Namespace) -> int:
    from .options import SolverOptions
    from .pipeline import SolveModelOptions, solve_model, summary

    if args.threads < 0:
        raise ValueError("--threads must be >= 0")
    if args.max_sweeps < 1:
        raise ValueError("--max-sweeps must be >= 1")
    if args.global_steps < 0:
        raise ValueError("--global-steps must be >= 0")
    if not args.time_limit >= 0:  # also NaN
        raise ValueError("--time-limit must be >= 0")
    if args.num_overlays < 0:
        raise ValueError("--num-overlays must be >= 0")
    if args.json_only and (args.images or args.bundle_adjust):
        raise ValueError("--json-only cannot be combined with --images or --bundle-adjust")
    opts = SolveModelOptions(
        solver=SolverOptions(
            norm=args.norm, threads=args.threads, max_sweeps=args.max_sweeps,
            global_steps=args.global_steps, time_limit_s=args.time_limit,
        ),
        init=args.init,
        align=not args.no_align,
        text=args.text,
        overwrite=args.overwrite,
        keep_components=args.keep_components,
        images=args.images,
        num_overlays=args.num_overlays,
        bundle_adjust=_bundle_options(args) if args.bundle_adjust else None,
        extras=not args.json_only,
    )
    bar = _progress(args)
    try:
        with _redirect(bar), _interrupts.work():
            report = solve_model(
                args.input_model, args.output_dir, opts,
                progress=_interrupts.checked_sweep(bar.sweep if bar else None),
                step=_interrupts.checked(bar.step if bar else None),
            )  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:
        print(summary(report))
        print(f"wrote {args.output_dir}")
    return EXIT_OK


def _redirect(bar: _Steps | None):
    """Log lines above the progress line instead of through it."""
    if bar is None:
        return contextlib.nullcontext()
    from tqdm.contrib.logging import logging_redirect_tqdm

    return logging_redirect_tqdm(loggers=[logger])


def _run_report(args: argparse.Namespace) -> int:
    from .model_report import format_report, report_model

    if args.num_overlays < 0:
        raise ValueError("--num-overlays must be >= 0")
    bar = _progress(args)
    try:
        with _redirect(bar), _interrupts.work():
            result = report_model(
                args.model, args.reference, args.images, args.out, norm=args.norm,
                num_overlays=args.num_overlays, overwrite=args.overwrite,
                step=_interrupts.checked(bar.step if bar else None),
            )  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    print(format_report(result))
    if args.out and not args.quiet:
        print(f"wrote {args.out}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``krot-colmap``; returns the exit code."""
    return run(build_parser().parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """Run the parsed command line ``args``; returns the exit code."""
    _setup_logging(args.quiet, args.verbose)
    from .colmap_io import ModelError
    from .output import OutputError
    from .problem import ProblemError

    try:
        from .bundle import set_pycolmap_logging

        set_pycolmap_logging(args.verbose)
        if args.command == "solve":
            return _run_solve(args)
        if args.command == "report":
            return _run_report(args)
    except (ModelError, OutputError, ProblemError, ValueError) as exc:
        print(f"krot-colmap: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("krot-colmap: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError:
        print("krot-colmap: error: out of memory", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as exc:
        print(f"krot-colmap: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_FAILURE
    except Exception as exc:  # last resort: still one line, no traceback
        if _caused_by_interrupt(exc) or _interrupts.seen:
            # Ctrl-C inside a compiled kernel surfaces as a SystemError chained to it;
            # inside a callback of numba's compiler it is swallowed there (see _Interrupts)
            print("krot-colmap: interrupted; nothing was written", file=sys.stderr)
            return EXIT_INTERRUPTED
        print(f"krot-colmap: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    print(f"krot-colmap: error: unknown command {args.command}", file=sys.stderr)
    return EXIT_USAGE


def _caused_by_interrupt(exc: BaseException) -> bool:
    """True if ``exc`` was raised while handling, or because of, a KeyboardInterrupt."""
    seen = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


class _Refuse:
    """A meta-path finder that refuses ``scipy`` and ``cffi`` (and their submodules)."""

    names = ("scipy", "cffi")

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name.split(".", 1)[0] in cls.names:
            raise ImportError(f"{name} is not probed by the krot-colmap command")
        return None


def _numba_without_probes() -> None:
    """Load numba's array and cffi support without their probes of scipy and cffi.

    ``numba.np.arraymath`` imports ``scipy.linalg.cython_blas`` at import time
    to learn whether ``np.dot`` can be compiled: 0.19 s when scipy is installed;
    ``numba.core.typing.cffi_utils``, which numba's typing loads with the first
    kernel, builds a ``cffi.FFI()`` (which parses C declarations with pycparser):
    0.03-0.1 s when cffi is installed.  Neither is used (no kernel of this
    package calls BLAS or a cffi function).  With both refused while these
    modules load, numba records "no BLAS" and "no cffi" and goes on; scipy and
    cffi import normally afterwards.  Only in the command's own process
    (:func:`entrypoint`).
    """
    if "numba.np.arraymath" in sys.modules and "numba.core.typing.cffi_utils" in sys.modules:
        return
    sys.meta_path.insert(0, _Refuse)
    try:
        import numba.core.typing.cffi_utils  # noqa: F401
        import numba.np.arraymath  # noqa: F401
    finally:
        sys.meta_path.remove(_Refuse)


def _compares_with_open3d(args: argparse.Namespace) -> bool:
    """Whether the parsed command ends with an open3d comparison."""
    if args.command == "solve":
        return not args.json_only
    return args.command == "report" and args.reference is not None


class _Interrupts:
    """The command's Ctrl-C: raised where it is safe, seen even where a callback swallowed it.

    A KeyboardInterrupt raised inside numba's dispatcher, as a kernel is loaded
    from the cache on its first call in the process, can leave it half-built; the
    command then died with SIGSEGV instead of its one line (one test run in
    many).  So from :meth:`install` until the first step (the imports of numba
    and pycolmap: a KeyboardInterrupt inside an import gave a traceback) and
    during the steps that call kernels (:attr:`DEFERRED`: reading, the start,
    the sweeps, the report's statistics) the first SIGINT is only recorded, and
    raised at the next safe point: the end of a sweep or the start of the next
    step (:meth:`checked`).  A second SIGINT raises at once.  In the
    other steps (the writing, open3d, bundle adjustment, the overlays) it is
    raised at once, as Python's own handler does.

    A Ctrl-C during numba's compilation (the first run with an empty cache) can
    land in a ctypes callback of llvmlite, which prints the KeyboardInterrupt as
    "Exception ignored" with its traceback and drops it; numba then fails with an
    unrelated error ("no compiled object yet"), and an object the interrupt left
    half-built prints another one from its destructor.  :meth:`install` records
    every SIGINT, and keeps those reports off stderr: the command's own line says
    it was interrupted.
    """

    DEFERRED = ("reading", "init", "sweeps", "statistics", "reading the reference")

    def __init__(self) -> None:
        self.seen = False
        self.deferring = False

    def install(self) -> None:
        """Take SIGINT (unless it is ignored: a run in the background) and the unraisable hook."""
        import signal

        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            signal.signal(signal.SIGINT, self._on_sigint)
        sys.unraisablehook = self._hook(sys.unraisablehook)
        self.deferring = True  # the imports, up to the first step

    def finished(self) -> None:
        """The command's work is done (its output written or refused): a Ctrl-C from
        now on, as its helpers stop, changes nothing and is ignored."""
        import signal

        if signal.getsignal(signal.SIGINT) == self._on_sigint:
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    @contextlib.contextmanager
    def work(self):
        """Around the command's work (reading to writing): a Ctrl-C deferred during its
        last step is raised as it ends; once it has ended, its output written, a later
        one (as the summary prints, the progress line closes) changes nothing and is
        ignored (:meth:`finished`).  Where it raises, the deferring ends with it."""
        try:
            yield
            self.check()
        finally:
            self.deferring = False
        self.finished()

    def check(self) -> None:
        """A safe point: raise the Ctrl-C recorded so far (deferred, or swallowed by a callback)."""
        if self.seen:
            raise KeyboardInterrupt

    def checked(self, step):
        """``step(name)`` (or nothing) after :meth:`check`: as each step of the command
        starts, the model's writing among them; it defers a Ctrl-C during the
        :attr:`DEFERRED` steps."""

        def call(name) -> None:
            self.check()
            self.deferring = name in self.DEFERRED
            if step is not None:
                step(name)

        return call

    def checked_sweep(self, progress):
        """``progress(sweep, max_error)`` (or nothing) after :meth:`check`: the end of each sweep."""

        def call(sweep, max_error) -> None:
            self.check()
            if progress is not None:
                progress(sweep, max_error)

        return call

    def _on_sigint(self, signum, frame) -> None:
        first = not self.seen
        self.seen = True
        if first and self.deferring:
            return  # raised at the next safe point
        raise KeyboardInterrupt

    def _hook(self, previous):
        def hook(unraisable) -> None:
            if self.seen or issubclass(unraisable.exc_type, KeyboardInterrupt):
                return  # the interrupt's echo: the command reports it in one line
            previous(unraisable)

        return hook


_interrupts = _Interrupts()


def entrypoint() -> None:
    """``krot-colmap`` and ``python -m krot_colmap``: one command, then the process ends.

    numba, pycolmap and open3d leave some 200,000 long-lived objects
    that every full garbage collection walks again, during the run and at
    interpreter exit: about 0.2 s of a warm ``solve --json-only`` of a small
    model, 0.5 s with the report.  Rarer young collections (hence rarer full
    ones) save that during the run, and :func:`_exit_now` at its end.  Only
    here: :func:`main` called from Python (the tests, a script) runs with the
    default settings.

    A command that compares with open3d starts a child that imports it while
    this process reads and solves (:mod:`krot_colmap.open3d_process`).
    """
    import gc

    from .open3d_process import prefetched

    gc.set_threshold(10_000, 10, 10)
    _interrupts.install()
    args = build_parser().parse_args()  # a usage error exits here (2), before anything starts
    with prefetched(_compares_with_open3d(args)):
        _numba_without_probes()
        code = run(args)
        _interrupts.finished()  # before the open3d child is stopped
    _exit_now(code)


def _exit_now(code: int) -> None:
    """End the command's process once its output is flushed, without the interpreter's teardown.

    By now every file the command wrote is closed (and renamed into place), its
    open3d child stopped and its temporary folder removed.  What is left is
    Python's finalization: modules torn down one by one and numba's and llvmlite's
    exit handlers, 54 ms of a warm ``solve`` of a small model against 17 ms for
    the process's own end (medians of 8).
    """
    import os

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe (``| head``): nothing more to say
            stream.flush()
    os._exit(code)
