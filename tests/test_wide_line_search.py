"""The parallel line search of the joint and global steps.

It must give the serial line search's step and value bit for bit for any
chunking (the chunks' maxima are combined with the scan's tie rule, and the
trials are the serial search's), and that step must be the dense-scan minimum
of ``tests/naive.py``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import naive  # noqa: E402
from test_kernels import NORM_IDS, NORMS  # noqa: E402

from krot_colmap.kernels import fdm, line_search, wide_line_search  # noqa: E402


def _line(rng, n, norm, depth_bounded):
    """Many residuals, a few of them near the max, f decreasing at 0."""
    while True:
        z = rng.uniform(0.5, 5.0, n)
        w = -rng.uniform(0.05, 1.0, n) if depth_bounded else rng.uniform(-0.3, 0.3, n)
        u0 = rng.standard_normal((n, 2)) * rng.uniform(0.1, 5.0, n)[:, None]
        u1 = 3.0 * rng.standard_normal((n, 2))
        f = naive.line_values(u0, u1, z, w, norm, [0.0, 1e-7])
        if f[1] < f[0]:
            return u0, u1, z, w


@pytest.mark.parametrize("norm", NORMS, ids=NORM_IDS)
@pytest.mark.parametrize("depth_bounded", [False, True], ids=["mixed", "bounded"])
def test_wide_equals_serial_and_the_dense_minimum(norm, depth_bounded):
    rng = np.random.default_rng(4040 + norm + 7 * depth_bounded)
    for trial in range(12):
        n = int(rng.choice([1, 5, 40, 300, 3000]))
        u0, u1, z, w = _line(rng, n, norm, depth_bounded)
        want = line_search.line_search(
            u0.copy(), u1.copy(), z.copy(), w.copy(), n, norm, 0.0, fdm.LS_REL_TOL, fdm.LS_MAX_ITER
        )
        for chunks in (1, 2, 3, 7):
            got = wide_line_search.line_search_wide(
                u0.copy(), u1.copy(), z.copy(), w.copy(), n, norm, fdm.LS_REL_TOL, fdm.LS_MAX_ITER, chunks
            )
            assert got[0] == want[0] and got[1] == want[1], (trial, n, chunks, got, want)
        alpha, f = want[0], want[1]
        assert f == pytest.approx(naive.line_values(u0, u1, z, w, norm, [alpha])[0], rel=1e-12)
        if n > 40:
            continue  # the dense scan holds n x 220,000 values
        amax = naive.alpha_limit(z, w)
        a_d, f_d = naive.line_min_dense(u0, u1, z, w, norm, amax if math.isfinite(amax) else 20.0 * max(alpha, 1.0))
        assert f <= f_d * (1.0 + 1e-6), (trial, n, f, f_d)
