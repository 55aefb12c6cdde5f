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

from ._jit import jit, pjit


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


@jit
def _inv3(M):
    """Inverse of a 3x3 matrix by cofactors (no LAPACK needed)."""
    inv = np.empty((3, 3))
    inv[0, 0] = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    inv[0, 1] = M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]
    inv[0, 2] = M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]
    inv[1, 0] = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    inv[1, 1] = M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
    inv[1, 2] = M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]
    inv[2, 0] = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    inv[2, 1] = M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]
    inv[2, 2] = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = M[0, 0] * inv[0, 0] + M[0, 1] * inv[1, 0] + M[0, 2] * inv[2, 0]
    if det == 0.0:
        det = 1e-300
    return inv / det


@pjit
def schur_system(R, focal, uv, obs_image, obs_point, pt_ptr, pt_obs, weight, cam_index,
                 n_free, n_slots):  # fmt: skip
    """Reduced normal equations in the free translations.

    In parallel without locks: each thread owns the rows of the free images
    ``c`` with ``c % n_slots == slot``, walks every point (the per-point
    3x3 work is repeated per thread, the n^2 block updates are split), and
    adds only to its own rows, in point order: the result is the same bit for
    bit with any number of threads.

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
    S = np.zeros((m, m))
    rhs = np.zeros(m)
    Hkk_inv = np.empty((n_points, 3, 3))
    sk_all = np.empty((n_points, 3))
    n_slots = max(min(n_slots, n_free), 1)
    for slot in prange(n_slots):
        _schur_rows(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, cam_index,
                    slot, n_slots, S, rhs, Hkk_inv, sk_all)  # fmt: skip
    for r in prange(m):  # S is symmetric: the upper blocks were summed, copy them down
        for c in range((r // 3) * 3):
            S[r, c] = S[c, r]
    return S, rhs, Hkk_inv, sk_all


@jit
def _obs_rows(R, focal, uv, i, j, wt, Jx, r):
    """The two weighted linear rows of observation ``i`` in the point ``X``, into ``Jx[r]``.

    Rows ``w f_x (R_0 - x R_2)`` and ``w f_y (R_1 - y R_2)`` (``B R`` with ``B``
    the rows in ``a = R X + t``: ``B^T B`` is :func:`_obs_normal`).
    """
    ax = wt * focal[j, 0]
    ay = wt * focal[j, 1]
    x = uv[i, 0]
    y = uv[i, 1]
    for a in range(3):
        Jx[r, 0, a] = ax * (R[j, 0, a] - x * R[j, 2, a])
        Jx[r, 1, a] = ay * (R[j, 1, a] - y * R[j, 2, a])
    return ax, ay


@jit
def _schur_rows(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, cam_index, slot, n_slots,
                S, rhs, Hkk_inv, sk_all):  # fmt: skip
    """The rows of :func:`schur_system` owned by ``slot`` (free images ``c % n_slots == slot``);
    slot 0 also writes the point blocks ``Hkk_inv`` and ``sk_all``.

    Per observation the point block is ``J^T J`` with ``J = B R`` (2x3) and the
    coupling block ``H_tk = B^T J`` (rank 2): both from the two rows of ``J``.
    """
    n_points = pt_ptr.shape[0] - 1
    # camera diagonal blocks and their part of s
    BtB = np.empty((3, 3))
    for i in range(uv.shape[0]):
        j = obs_image[i]
        c = cam_index[j]
        if c < 0 or c % n_slots != slot:
            continue
        _obs_normal(focal, uv, i, j, weight[i], BtB)
        for a in range(3):
            for b in range(3):
                S[3 * c + a, 3 * c + b] += BtB[a, b]
        rhs[3 * c + 2] += 1.0
    longest = 0
    for k in range(n_points):
        longest = max(longest, pt_ptr[k + 1] - pt_ptr[k])
    # scratch for one point, reused: J rows, blocks (t_j, X_k), Htk Hinv, Hkk
    Jx = np.empty((longest, 2, 3))
    Htk = np.empty((longest, 3, 3))
    left = np.empty((longest, 3, 3))
    Hkk = np.empty((3, 3))
    for k in range(n_points):
        lo = pt_ptr[k]
        hi = pt_ptr[k + 1]
        n = hi - lo
        h00 = h01 = h02 = h11 = h12 = h22 = 0.0
        s0 = s1 = s2 = 0.0
        for r in range(n):
            i = pt_obs[lo + r]
            j = obs_image[i]
            ax, ay = _obs_rows(R, focal, uv, i, j, weight[i], Jx, r)
            x = uv[i, 0]
            y = uv[i, 1]
            p0, p1, p2 = Jx[r, 0, 0], Jx[r, 0, 1], Jx[r, 0, 2]
            q0, q1, q2 = Jx[r, 1, 0], Jx[r, 1, 1], Jx[r, 1, 2]
            for b in range(3):
                u = ax * Jx[r, 0, b]
                v = ay * Jx[r, 1, b]
                Htk[r, 0, b] = u
                Htk[r, 1, b] = v
                Htk[r, 2, b] = -x * u - y * v
            h00 += p0 * p0 + q0 * q0
            h01 += p0 * p1 + q0 * q1
            h02 += p0 * p2 + q0 * q2
            h11 += p1 * p1 + q1 * q1
            h12 += p1 * p2 + q1 * q2
            h22 += p2 * p2 + q2 * q2
            s0 += R[j, 2, 0]
            s1 += R[j, 2, 1]
            s2 += R[j, 2, 2]
        reg = 1e-14 * (h00 + h11 + h22) + 1e-300
        Hkk[0, 0] = h00 + reg
        Hkk[0, 1] = h01
        Hkk[0, 2] = h02
        Hkk[1, 0] = h01
        Hkk[1, 1] = h11 + reg
        Hkk[1, 2] = h12
        Hkk[2, 0] = h02
        Hkk[2, 1] = h12
        Hkk[2, 2] = h22 + reg
        Hinv = _inv3(Hkk)
        if slot == 0:
            Hkk_inv[k] = Hinv
            sk_all[k, 0] = s0
            sk_all[k, 1] = s1
            sk_all[k, 2] = s2
        hs0 = Hinv[0, 0] * s0 + Hinv[0, 1] * s1 + Hinv[0, 2] * s2
        hs1 = Hinv[1, 0] * s0 + Hinv[1, 1] * s1 + Hinv[1, 2] * s2
        hs2 = Hinv[2, 0] * s0 + Hinv[2, 1] * s1 + Hinv[2, 2] * s2
        # left[r] = Htk[r] Hinv, once per owned observation; then the n^2 blocks
        # left[r1] Htk[r2]^T with explicit loops (3x3 products through BLAS
        # cost more in call overhead than in arithmetic)
        for r1 in range(n):
            c1 = cam_index[obs_image[pt_obs[lo + r1]]]
            if c1 < 0 or c1 % n_slots != slot:
                continue
            for a in range(3):
                for b in range(3):
                    left[r1, a, b] = (Htk[r1, a, 0] * Hinv[0, b] + Htk[r1, a, 1] * Hinv[1, b]
                                      + Htk[r1, a, 2] * Hinv[2, b])  # fmt: skip
        for r1 in range(n):
            j1 = obs_image[pt_obs[lo + r1]]
            c1 = cam_index[j1]
            if c1 < 0 or c1 % n_slots != slot:
                continue
            for a in range(3):
                rhs[3 * c1 + a] -= Htk[r1, a, 0] * hs0 + Htk[r1, a, 1] * hs1 + Htk[r1, a, 2] * hs2
            for r2 in range(n):
                j2 = obs_image[pt_obs[lo + r2]]
                c2 = cam_index[j2]
                if c2 < c1:  # the fixed image (-1), or the lower triangle: mirrored below
                    continue
                for a in range(3):
                    for b in range(3):
                        S[3 * c1 + a, 3 * c2 + b] -= (
                            left[r1, a, 0] * Htk[r2, b, 0] + left[r1, a, 1] * Htk[r2, b, 1]
                            + left[r1, a, 2] * Htk[r2, b, 2]
                        )  # fmt: skip


@pjit
def back_substitute(R, focal, uv, obs_image, pt_ptr, pt_obs, weight, t, Hkk_inv, sk, X):
    """Points from the translations: ``X_k = H_kk^-1 (s_k - H_kt t)``.

    Parameters
    ----------
    t : (n_images, 3) solved translations.  Hkk_inv, sk : from
        :func:`schur_system`.  X : (n_points, 3), written.
    """
    n_points = pt_ptr.shape[0] - 1
    for k in prange(n_points):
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
