"""Command line: ``krot-colmap solve INPUT_MODEL OUTPUT_DIR``.

Exit codes: 0 success, 2 usage or input error (one line on stderr), 1 an
internal failure, 130 interrupted.
"""

from __future__ import annotations

import argparse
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
    s.add_argument("--text", action="store_true", help="write a text model instead of binary")
    s.add_argument("--overwrite", action="store_true", help="replace a non-empty OUTPUT_DIR")
    s.add_argument("--no-align", action="store_true", help="do not align the result to the input's camera centres")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    s.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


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
    opts = SolveModelOptions(
        solver=SolverOptions(norm=args.norm, threads=args.threads, max_sweeps=args.max_sweeps),
        init=args.init,
        align=not args.no_align,
        text=args.text,
        overwrite=args.overwrite,
    )
    bar = None
    progress = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(desc="sweeps", unit="sweep", file=sys.stderr, leave=False)

        def progress(sweep: int, max_error: float) -> None:
            bar.update(1)
            bar.set_postfix_str(f"max {max_error:.4f} px")

    try:
        report = solve_model(args.input_model, args.output_dir, opts, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:
        print(summary(report))
        print(f"wrote {args.output_dir}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``krot-colmap``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.quiet, args.verbose)
    from .colmap_io import ModelError
    from .output import OutputError
    from .problem import ProblemError

    try:
        if args.command == "solve":
            return _run_solve(args)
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
        print(f"krot-colmap: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    parser.error(f"unknown command {args.command}")
    return EXIT_USAGE


def entrypoint() -> None:
    sys.exit(main())
