"""The linear known-rotation solve, points eliminated by Schur complement.

Each observation gives two rows of ``w_i F (x_n a3 - a12) = 0`` with
``a = R_j X_k + t_j``, linear in the unknowns.  With the gauge ``t_fixed = 0``
and the scale ``sum of depths = n_obs``, the least-squares solution is
``z = H^-1 s`` rescaled, where ``H = J^T J`` and ``s`` is the gradient of the
sum of depths.  Points are eliminated per 3x3 block, leaving a dense system in
the translations.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ._jit import POINT_BLOCK, jit, pjit, point_blocks


@jit
def _obs_normal(focal, uv, i, j, wt, out):
    """``B^T B`` (3x3) of one observation, written into ``out``, without BLAS."""
    w2 = wt * wt
    fx2 = w2 * focal[j, 0] * focal[j, 0]
    fy2 = w2 * focal[j, 1] * focal[j, 1]
    x = uv[i, 0]
    y = uv[i, 1]
    out[0, 0] = fx2
    out[0, 1] = 0.0
    out[0, 2] = -fx2 * x
    out[1, 0] = 0.0
    out[1, 1] = fy2
    out[1, 2] = -fy2 * y
    out[2, 0] = -fx2 * x
    out[2, 1] = -fy2 * y
    out[2, 2] = fx2 * x * x + fy2 * y * y


@pjit
def schur_system(R, focal, uv, obs_image, obs_point, pt_ptr, pt_obs, weight, cam_index,
                 n_free, n_slots):  # fmt: skip
    """Reduced normal equations in the free translations.

    Two parallel passes without locks.  First every point on its own (in
    interleaved blocks, ``POINT_BLOCK``): its 3x3 block, inverted, and the two
    weighted rows of each of its observations, sorted by their image's position
    among the free ones.  Then each thread owns the rows of the free
    images ``c`` with ``c % n_slots == slot``, walks every point and adds the
    point's coupling blocks ``(c, c2 >= c)`` to its own rows only (the sorted rows
    from ``c``'s on: no test of ``c2`` a pair), every thread in the same order: the
    result is the same bit for bit with any number of threads.  That order is by
    each point's first image, so that points seen by nearby images come together
    and the blocks they update stay in the caches: on Lund (L)'s shape, whose
    729,028 packed blocks (52 MB) do not fit them, the pairs took 46-67 ns each at
    one thread in input order, 17 ns in this one.  The upper 3x3
    blocks are summed in a packed array of their own, block row after block
    row, each block's nine entries together (one or two cache lines and one
    page, where the rows of ``S`` put them on three pages), and copied into
    ``S`` at the end (Lund (L) shape, 3,621 unknowns: the whole call 1.3x faster).

    Per observation ``B = diag(a_x, a_y) [[1, 0, -x], [0, 1, -y]]`` (the rows in
    ``a = R X + t``, up to sign), ``J = B R`` (2x3), the point block is
    ``sum J^T J`` and the coupling block ``H_tk = B^T J``; so a block
    ``H_tk1 H_kk^-1 H_tk2^T`` is ``B1^T (J1 H_kk^-1 J2^T) B2`` through a 2x2 core.

    Parameters
    ----------
    R : (n_images, 3, 3).  focal : (n_images, 2).  uv : (n_obs, 2).
    obs_image, obs_point : (n_obs,) int64.  pt_ptr, pt_obs : CSR by point.
    weight : (n_obs,) float64 row weights (1 / depth of a previous solve).
    cam_index : (n_images,) int64 position of each image's translation among
        the free ones, -1 for the fixed image.
    n_free : int number of free images.
    n_slots : int >= 1, parallel slots (the number of threads).

    Returns
    -------
    S : (3 n_free, 3 n_free) reduced matrix.  rhs : (3 n_free,) reduced ``s``.
    Hkk_inv : (n_points, 3, 3) inverse point blocks.  sk : (n_points, 3).
    """
    n_points = pt_ptr.shape[0] - 1
    m = 3 * n_free
    S = np.empty((m, m))  # every entry written from the blocks below
    rhs = np.zeros(m)
    Hkk_inv = np.empty((n_points, 3, 3))
    sk_all = np.empty((n_points, 3))
    hs_all = np.empty((n_points, 3))
    # per observation, within each point's range of pt_obs sorted by the position of
    # its image among the free ones (col; -1 for the fixed one): diag(a_x, a_y) J (6
    # entries) and (x, y)
    rows = np.empty((pt_obs.shape[0], 8))
    col = np.empty(pt_obs.shape[0], dtype=np.int64)
    n_blocks, n_chunks = point_blocks(n_points, n_slots)
    for ch in prange(n_chunks):
        for blk in range(ch, n_blocks, n_chunks):
            for k in range(blk * POINT_BLOCK, min(n_points, (blk + 1) * POINT_BLOCK)):
                _point_pass(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, cam_index, k, rows, col,
                            Hkk_inv, sk_all, hs_all)  # fmt: skip
    order = _points_by_first_image(pt_ptr, col, n_free)
    n_slots = max(min(n_slots, n_free), 1)
    # each slot sums its part of rhs in a row of its own: the entries of two slots'
    # images share cache lines, which writes from both threads would pass to and fro
    rhs_slot = np.zeros((n_slots, m))
    blocks = np.zeros((n_free * (n_free + 1) // 2, 3, 3))
    for slot in prange(n_slots):
        _schur_rows(focal, uv, obs_image, pt_ptr, weight, cam_index, col, slot, n_slots,
                    rows, Hkk_inv, hs_all, n_free, blocks, rhs_slot[slot], order)  # fmt: skip
    for c in range(n_free):
        for a in range(3):
            rhs[3 * c + a] = rhs_slot[c % n_slots, 3 * c + a]
    for c1 in prange(n_free):  # S is symmetric: each upper block, mirrored below the diagonal
        row1 = _row_start(c1, n_free)
        for a in range(3):
            for b in range(3):
                S[3 * c1 + a, 3 * c1 + b] = blocks[row1 + c1, a, b]
        for c2 in range(c1 + 1, n_free):
            blk = blocks[row1 + c2]
            for a in range(3):
                for b in range(3):
                    S[3 * c1 + a, 3 * c2 + b] = blk[a, b]
                    S[3 * c2 + b, 3 * c1 + a] = blk[a, b]
    return S, rhs, Hkk_inv, sk_all


@jit
def _points_by_first_image(pt_ptr, col, n_free):
    """The points ordered by the first free image of their sorted rows (a counting
    sort, stable; points of the fixed image only last)."""
    n_points = pt_ptr.shape[0] - 1
    first = np.empty(n_points, dtype=np.int64)
    count = np.zeros(n_free + 2, dtype=np.int64)
    for k in range(n_points):
        c = n_free
        for e in range(pt_ptr[k], pt_ptr[k + 1]):
            if col[e] >= 0:
                c = col[e]
                break
        first[k] = c
        count[c + 1] += 1
    for c in range(n_free + 1):
        count[c + 1] += count[c]
    order = np.empty(n_points, dtype=np.int64)
    for k in range(n_points):
        order[count[first[k]]] = k
        count[first[k]] += 1
    return order


@jit
def _block_index(c1, c2, n):
    """Position of the block ``(c1, c2)``, ``c1 <= c2 < n``, among the upper blocks
    stored block row after block row."""
    return c1 * n - (c1 * (c1 - 1)) // 2 + (c2 - c1)


@jit
def _row_start(c1, n):
    """``_block_index(c1, c1, n) - c1``: block row ``c1`` of the packed upper blocks,
    offset so that ``_row_start(c1, n) + c2`` is the block ``(c1, c2)``."""
    return _block_index(c1, c1, n) - c1


@jit
def _point_pass(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, cam_index, k, rows, col, Hkk_inv, sk_all, hs_all):
    """Point ``k`` of :func:`schur_system`'s first pass: ``H_kk^-1``, ``s_k``,
    ``H_kk^-1 s_k`` and, per observation, the scaled rows ``diag(a_x, a_y) J`` and
    ``(x, y)``, with ``col`` (``cam_index`` of its image), sorted by ``col`` within the
    point's range (by insertion: the observations mostly come in image order)."""
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    s0 = s1 = s2 = 0.0
    e0 = pt_ptr[k]
    for e in range(e0, pt_ptr[k + 1]):
        i = pt_obs[e]
        j = obs_image[i]
        c = cam_index[j]
        r = e  # the observation's sorted place among those before it
        while r > e0 and col[r - 1] > c:
            col[r] = col[r - 1]
            for a in range(8):
                rows[r, a] = rows[r - 1, a]
            r -= 1
        col[r] = c
        ax = weight[i] * focal[j, 0]
        ay = weight[i] * focal[j, 1]
        x = uv[i, 0]
        y = uv[i, 1]
        # J rows: a_x (R_0 - x R_2), a_y (R_1 - y R_2)
        p0 = ax * (R[j, 0, 0] - x * R[j, 2, 0])
        p1 = ax * (R[j, 0, 1] - x * R[j, 2, 1])
        p2 = ax * (R[j, 0, 2] - x * R[j, 2, 2])
        q0 = ay * (R[j, 1, 0] - y * R[j, 2, 0])
        q1 = ay * (R[j, 1, 1] - y * R[j, 2, 1])
        q2 = ay * (R[j, 1, 2] - y * R[j, 2, 2])
        h00 += p0 * p0 + q0 * q0
        h01 += p0 * p1 + q0 * q1
        h02 += p0 * p2 + q0 * q2
        h11 += p1 * p1 + q1 * q1
        h12 += p1 * p2 + q1 * q2
        h22 += p2 * p2 + q2 * q2
        s0 += R[j, 2, 0]
        s1 += R[j, 2, 1]
        s2 += R[j, 2, 2]
        rows[r, 0] = ax * p0
        rows[r, 1] = ax * p1
        rows[r, 2] = ax * p2
        rows[r, 3] = ay * q0
        rows[r, 4] = ay * q1
        rows[r, 5] = ay * q2
        rows[r, 6] = x
        rows[r, 7] = y
    reg = 1e-14 * (h00 + h11 + h22) + 1e-300
    _inv3_sym(h00 + reg, h01, h02, h11 + reg, h12, h22 + reg, Hkk_inv[k])
    sk_all[k, 0] = s0
    sk_all[k, 1] = s1
    sk_all[k, 2] = s2
    H = Hkk_inv[k]
    for a in range(3):
        hs_all[k, a] = H[a, 0] * s0 + H[a, 1] * s1 + H[a, 2] * s2


@jit
def _inv3_sym(m00, m01, m02, m11, m12, m22, out):
    """Inverse of the symmetric 3x3 matrix ``[[m00, m01, m02], [., m11, m12], [., ., m22]]``
    by cofactors, into ``out`` (3, 3)."""
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m02 * m01 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    if det == 0.0:
        det = 1e-300
    out[0, 0] = c00 / det
    out[0, 1] = c01 / det
    out[0, 2] = c02 / det
    out[1, 0] = c01 / det
    out[1, 1] = c11 / det
    out[1, 2] = c12 / det
    out[2, 0] = c02 / det
    out[2, 1] = c12 / det
    out[2, 2] = c22 / det


@jit
def _schur_rows(focal, uv, obs_image, pt_ptr, weight, cam_index, col, slot, n_slots,
                rows, Hkk_inv, hs_all, n_free, blocks, rhs, order):  # fmt: skip
    """The block rows of :func:`schur_system` owned by ``slot`` (free images
    ``c % n_slots == slot``), summed into ``blocks`` (the packed upper 3x3 blocks,
    :func:`_block_index`); ``rows`` and ``col`` (n_obs,) (``cam_index`` of each row's
    image) are sorted by ``col`` within each point's range; the points are taken
    in ``order``."""
    n_points = pt_ptr.shape[0] - 1
    # camera diagonal blocks and their part of s
    BtB = np.empty((3, 3))
    for i in range(uv.shape[0]):
        j = obs_image[i]
        c = cam_index[j]
        if c < 0 or c % n_slots != slot:
            continue
        _obs_normal(focal, uv, i, j, weight[i], BtB)
        blk = blocks[_block_index(c, c, n_free)]
        for a in range(3):
            for b in range(3):
                blk[a, b] += BtB[a, b]
        rhs[3 * c + 2] += 1.0
    for kk in range(n_points):
        k = order[kk]
        H = Hkk_inv[k]
        hs0 = hs_all[k, 0]
        hs1 = hs_all[k, 1]
        hs2 = hs_all[k, 2]
        for e1 in range(pt_ptr[k], pt_ptr[k + 1]):
            c1 = col[e1]
            if c1 < 0 or c1 % n_slots != slot:
                continue
            x1 = rows[e1, 6]
            y1 = rows[e1, 7]
            # rhs -= H_tk1 H^-1 s_k = B1^T (J1' hs)
            g0 = rows[e1, 0] * hs0 + rows[e1, 1] * hs1 + rows[e1, 2] * hs2
            g1 = rows[e1, 3] * hs0 + rows[e1, 4] * hs1 + rows[e1, 5] * hs2
            rhs[3 * c1] -= g0
            rhs[3 * c1 + 1] -= g1
            rhs[3 * c1 + 2] -= -x1 * g0 - y1 * g1
            # M = J1' H^-1 (2x3), once per owned observation
            m00 = rows[e1, 0] * H[0, 0] + rows[e1, 1] * H[1, 0] + rows[e1, 2] * H[2, 0]
            m01 = rows[e1, 0] * H[0, 1] + rows[e1, 1] * H[1, 1] + rows[e1, 2] * H[2, 1]
            m02 = rows[e1, 0] * H[0, 2] + rows[e1, 1] * H[1, 2] + rows[e1, 2] * H[2, 2]
            m10 = rows[e1, 3] * H[0, 0] + rows[e1, 4] * H[1, 0] + rows[e1, 5] * H[2, 0]
            m11 = rows[e1, 3] * H[0, 1] + rows[e1, 4] * H[1, 1] + rows[e1, 5] * H[2, 1]
            m12 = rows[e1, 3] * H[0, 2] + rows[e1, 4] * H[1, 2] + rows[e1, 5] * H[2, 2]
            row1 = _row_start(c1, n_free)
            # the upper blocks c2 >= c1 (the lower triangle is mirrored below): the
            # sorted rows from the first in image c1 (another than e1 only where the
            # point has more than one observation in it)
            e_lo = e1
            while e_lo > pt_ptr[k] and col[e_lo - 1] == c1:
                e_lo -= 1
            for e2 in range(e_lo, pt_ptr[k + 1]):
                # 2x2 core K = M J2'^T, then the block B1^T K B2
                k00 = m00 * rows[e2, 0] + m01 * rows[e2, 1] + m02 * rows[e2, 2]
                k01 = m00 * rows[e2, 3] + m01 * rows[e2, 4] + m02 * rows[e2, 5]
                k10 = m10 * rows[e2, 0] + m11 * rows[e2, 1] + m12 * rows[e2, 2]
                k11 = m10 * rows[e2, 3] + m11 * rows[e2, 4] + m12 * rows[e2, 5]
                x2 = rows[e2, 6]
                y2 = rows[e2, 7]
                b02 = -x2 * k00 - y2 * k01
                b12 = -x2 * k10 - y2 * k11
                q = row1 + col[e2]  # indexed, not a view of the block: 5-12 % less time
                blocks[q, 0, 0] -= k00
                blocks[q, 0, 1] -= k01
                blocks[q, 0, 2] -= b02
                blocks[q, 1, 0] -= k10
                blocks[q, 1, 1] -= k11
                blocks[q, 1, 2] -= b12
                blocks[q, 2, 0] -= -x1 * k00 - y1 * k10
                blocks[q, 2, 1] -= -x1 * k01 - y1 * k11
                blocks[q, 2, 2] -= -x1 * b02 - y1 * b12


@pjit
def back_substitute(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, t, Hkk_inv, sk, X, n_threads):
    """Points from the translations: ``X_k = H_kk^-1 (s_k - H_kt t)``.

    Parameters
    ----------
    t : (n_images, 3) solved translations.  Hkk_inv, sk : from
        :func:`schur_system`.  X : (n_points, 3), written.
    n_threads : int, the threads to share the points (see ``POINT_BLOCK``).
    """
    n_points = pt_ptr.shape[0] - 1
    n_blocks, n_chunks = point_blocks(n_points, n_threads)
    for ch in prange(n_chunks):
        for blk in range(ch, n_blocks, n_chunks):
            for k in range(blk * POINT_BLOCK, min(n_points, (blk + 1) * POINT_BLOCK)):
                _back_substitute_point(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, t, Hkk_inv, sk, X, k)


@jit
def _back_substitute_point(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, t, Hkk_inv, sk, X, k):
    """Point ``k`` of :func:`back_substitute`."""
    v0 = sk[k, 0]
    v1 = sk[k, 1]
    v2 = sk[k, 2]
    for r in range(pt_ptr[k], pt_ptr[k + 1]):
        i = pt_obs[r]
        j = obs_image[i]
        # H_kt t_j = R_j^T (B^T B) t_j, with B^T B of _obs_normal
        w2 = weight[i] * weight[i]
        fx2 = w2 * focal[j, 0] * focal[j, 0]
        fy2 = w2 * focal[j, 1] * focal[j, 1]
        x = uv[i, 0]
        y = uv[i, 1]
        e0 = fx2 * (t[j, 0] - x * t[j, 2])
        e1 = fy2 * (t[j, 1] - y * t[j, 2])
        e2 = -x * e0 - y * e1
        v0 -= R[j, 0, 0] * e0 + R[j, 1, 0] * e1 + R[j, 2, 0] * e2
        v1 -= R[j, 0, 1] * e0 + R[j, 1, 1] * e1 + R[j, 2, 1] * e2
        v2 -= R[j, 0, 2] * e0 + R[j, 1, 2] * e1 + R[j, 2, 2] * e2
    for a in range(3):
        X[k, a] = Hkk_inv[k, a, 0] * v0 + Hkk_inv[k, a, 1] * v1 + Hkk_inv[k, a, 2] * v2


@jit
def cholesky_solve(L, b):
    """``z`` with ``L L^T z = b``: forward then back substitution, by rows of ``L``.

    Parameters
    ----------
    L : (m, m) lower-triangular Cholesky factor (C order, as
        ``np.linalg.cholesky`` returns it; the upper triangle is not read).
    b : (m,) right-hand side.

    Returns
    -------
    z : (m,) float64.
    """
    m = b.shape[0]
    y = np.empty(m)
    for i in range(m):  # L y = b: row i of L against the solved y[:i]
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):  # L^T z = y: z[i], then row i of L off y[:i]
        y[i] /= L[i, i]
        zi = y[i]
        for k in range(i):
            y[k] -= L[i, k] * zi
    return y
