"""krot_colmap: certified minimax known-rotation solves on COLMAP models."""

from __future__ import annotations

import os

# BLAS threads that spin next to numba's OpenMP threads on the same cores turn
# a 4 ms dense solve into 260 ms (the linear init on Tower); the BLAS work here
# is small and serial.  Effective only when numpy is not loaded yet (the CLI).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# the one place of the version (pyproject.toml reads it): importlib.metadata would
# cost the command's open3d child 40 ms of imports (krot_colmap.open3d_process)
__version__ = "0.1.0"

__all__ = ["__version__"]
