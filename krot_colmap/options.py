"""Options of the solver, one frozen dataclass per step."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class SolverOptions:
    """Settings of the resection-intersection solve.

    Attributes
    ----------
    norm : "2", "1" or "inf", the p of the pixel error norm.
    max_sweeps : cap on resection-intersection sweeps.
    stall_rel : a sweep that lowers the max error by less than this fraction
        counts as a stall and hands over to joint descent steps.  The first
        joint steps gain far more than the sweeps that still clear 0.1 %
        (Lund (L)-shaped: 1.5624 to 1.5478 px in about 1 s, where each sweep
        before it gained about 0.002 px in 0.35 s); at 3e-3 that scene reaches
        0.1 % of its optimum after 31 sweeps and 2,044 joint steps instead of 39
        and 2,038 at 1e-3, Tower from ``paper_init`` after 6 sweeps instead of 8.
    joint_steps : joint descent steps per stall.
    cert_eps : relative tolerance of the active set of the certificate.  Zero
        exactly in the hull at ``cert_eps`` would bound the optimum from below
        by ``(1 - cert_eps)`` times the final max error; zero within
        ``cert_tol`` is a numerical test, not that bound (README).
    cert_tol : largest norm of the min-norm point that counts as zero.
    zero_px : a max error at or below this many pixels counts as exact data
        (the optimum is 0; nothing is left to certify).
    joint_eps : widest relative band of the joint steps' active set; the band
        narrows by 4x whenever its min-norm point is zero or a step fails,
        down to ``cert_eps``.
    band_pieces : soft cap on the pieces in a joint step: a band holding more
        narrows by 4x (not below ``cert_eps``) until it holds at most this many.
        The min-norm point's cost grows faster than its pieces; on large scenes
        the errors crowd at the max, and a 0.2 % band holds thousands.
    max_active : hard cap on the pieces in a joint step and in the certificate
        (the largest are kept); 0, the default, for none.  A truncated band lets
        the pieces just below it stop every step, and its min-norm point only
        bounds the certificate's from above: on the Lund (L)-shaped synthetic
        4,588 pieces lie within ``cert_eps`` of the max after 60 s.
    inexact : the sub-problems of a sweep are solved to an active-set
        tolerance of ``inexact`` times the previous sweep's relative decrease
        of the max error (between 1e-7 and 1e-2): loose while the sweeps make
        large progress, exact at the end; 0 for exact solves throughout.
    sweep_window : a sweep re-solves only near the max: it re-triangulates the
        points with an error within this fraction of the max (the errors that
        can bound it; on Lund (L)-shaped scenes about a tenth of the points at
        0.1), and resects each image over its observations within it, kept
        where the others stay below the max it reaches (else over all of
        them).  The points it leaves are re-triangulated once after the last
        sweep.  1 for every point and observation in every sweep.
    extrapolate : after every sweep, an exact line search along the sweep's
        change of all variables (accelerates the creep of block coordinate
        descent).
    global_steps : cap on global reweighted linear steps before the sweeps
        (:mod:`krot_colmap.global_step`); they correct a start that is wrong at
        large scale, which sweeps only creep out of; 0 for none.
    global_gain : the global steps stop after one that lowers the max error by
        less than this fraction.
    threads : numba threads, 0 for all cores.
    time_limit_s : stop after the sweep or joint step during which this many
        seconds of the solve have passed, with the solution reached so far (not
        certified unless it already was; the points outside the window are then
        re-triangulated once, as after any last sweep); 0 for no limit.
    """

    norm: str = "2"
    max_sweeps: int = 500
    stall_rel: float = 3e-3
    joint_steps: int = 100
    cert_eps: float = 5e-4
    cert_tol: float = 4e-5
    zero_px: float = 1e-7
    joint_eps: float = 2e-3
    band_pieces: int = 600
    max_active: int = 0
    inexact: float = 0.1
    sweep_window: float = 0.1
    extrapolate: bool = True
    global_steps: int = 8
    global_gain: float = 0.02
    threads: int = 0
    time_limit_s: float = 0.0
