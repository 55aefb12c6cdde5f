"""The one place where numba's compilation flags are chosen.

Every kernel is compiled with ``cache=True`` (no recompilation across runs),
``nogil=True`` and without fastmath: fastmath changes how NaN and inf behave in
max/min reductions, which the solver relies on (a point behind a camera has an
infinite residual).  The dense linear algebra of Wolfe's corral (triangular
solves and updates of a Cholesky factor, no max or min, no inf) is the exception:
:func:`jit_reassoc` lets its dot products be reassociated and fused, so that they
run on vector registers (Lund (L)-shaped min-norm points of 1,200 pieces: 30 %
less time).
"""

from __future__ import annotations

import os

# OpenMP threads that spin-wait between parallel regions starve each other when
# the cores are shared (a busy laptop, CI): a 0.03 ms kernel took 7 ms there.
# Sleeping at once costs a wake-up per region instead (78 us for an empty 2-thread
# region, 1.8 us with a short spin): spin about 0.1 ms, then sleep.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("GOMP_SPINCOUNT", "100000")

import numba  # noqa: E402

_FLAGS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}

# Parallel loops over points hand them to the threads in interleaved blocks of this
# many (block b to thread b % n_threads), not in contiguous parts: the work per
# point drifts along the index (Tower: the first half of its points holds 67 % of
# the observations, and took 1.2x the second half's triangulation time), which
# equal contiguous parts turn into an idle thread.  A block keeps two threads off
# the same cache lines of the output.
POINT_BLOCK = 16


def jit(func):
    """Compile ``func`` as a serial kernel with the project-wide flags."""
    return numba.njit(**_FLAGS)(func)


def jit_inline(func):
    """:func:`jit`, and inlined where called from another kernel (numba IR level): a
    caller that passes a constant argument gets a copy folded for it."""
    return numba.njit(inline="always", **_FLAGS)(func)


def pjit(func):
    """Compile ``func`` as a parallel kernel (``prange`` loops) with the flags."""
    return numba.njit(parallel=True, **_FLAGS)(func)


@jit
def point_blocks(n_points, n_threads):
    """``(n_blocks, n_chunks)`` of the interleaved scheme of ``POINT_BLOCK``: block ``b``
    holds points ``b * POINT_BLOCK`` to ``(b + 1) * POINT_BLOCK`` (the last one fewer),
    and chunk ``ch`` of a ``prange`` takes blocks ``ch, ch + n_chunks, ...``."""
    n_blocks = (n_points + POINT_BLOCK - 1) // POINT_BLOCK
    return n_blocks, max(1, min(n_threads, n_blocks))


# only reassociation and fused multiply-add: NaN and inf keep their meaning
_REASSOC = dict(_FLAGS, fastmath={"reassoc", "contract"})


def jit_reassoc(func):
    """Compile ``func`` serially with reassociated, fused sums (vectorised dot products)."""
    return numba.njit(**_REASSOC)(func)
