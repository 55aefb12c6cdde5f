"""numpy helpers that the package needs faster than numpy gives them."""

from __future__ import annotations

import numpy as np


def unique_sorted(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` of a 1-D array, by one sort.

    numpy 2.4 answers a plain ``np.unique`` of integers through a hash table
    (``_unique_hash``): 0.34-0.44 s for 390,000 random int64 below 2**40 (as many
    as gustav-ii-adolf has (point, image) pairs), against 6 ms for this.
    """
    s = np.sort(np.asarray(values).ravel())
    return s[_run_starts(s)]


def unique_rows(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.unique(np.column_stack([u, v]), axis=0)`` of finite (n,) ``u``, ``v``, by one
    lexsort (the report's 20,000 dots: 4 ms against 16 ms)."""
    order = np.lexsort((v, u))
    q = np.column_stack([u[order], v[order]])
    return q[_run_starts(q)]


def _run_starts(s: np.ndarray) -> np.ndarray:
    """(n,) bool: the rows of the sorted ``s`` that differ from the row before them."""
    keep = np.empty(len(s), dtype=bool)
    if len(s):
        keep[0] = True
        diff = s[1:] != s[:-1]
        keep[1:] = diff if diff.ndim == 1 else diff.any(axis=1)
    return keep
