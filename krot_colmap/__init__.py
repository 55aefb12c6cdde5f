"""krot_colmap: certified minimax known-rotation solves on COLMAP models."""

from __future__ import annotations

import os

# BLAS threads that spin next to numba's OpenMP threads on the same cores turn
# a 4 ms dense solve into 260 ms (the linear init on Tower); the BLAS work here
# is small and serial.  Effective only when numpy is not loaded yet (the CLI).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from importlib.metadata import PackageNotFoundError, version  # noqa: E402

try:
    __version__ = version("krot_colmap")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"

__all__ = ["__version__"]
