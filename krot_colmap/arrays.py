"""numpy helpers that the package needs faster than numpy gives them."""

from __future__ import annotations

import numpy as np


def unique_sorted(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` of a 1-D array, by one sort.

    numpy 2.3+ answers a plain ``np.unique`` of integers from a hash table, then
    sorts: 0.34-0.44 s for 390,000 int64 spread over 2**40 (the (point, image)
    pairs of gustav-ii-adolf), against 6 ms for this.
    """
    s = np.sort(np.asarray(values).ravel())
    if s.size == 0:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]
