"""Error statistics of a solution, in the solver's residual."""

from __future__ import annotations

from typing import Any

import numpy as np


def error_stats(errors: np.ndarray) -> dict[str, Any]:
    """Summary of per-observation pixel errors.

    Parameters
    ----------
    errors : (n_obs,) float64, ``inf`` for an observation behind its camera.

    Returns
    -------
    dict with ``max_px``, ``mean_px``, ``median_px``, ``rmse_px``, ``p90_px``,
    ``p99_px`` (over the observations in front), ``n_observations`` and
    ``n_behind``.  Values are ``None`` when no observation is in front.
    """
    errors = np.asarray(errors, dtype=np.float64)
    front = errors[np.isfinite(errors)]
    stats: dict[str, Any] = {"n_observations": int(errors.size), "n_behind": int(errors.size - front.size)}
    if front.size == 0:
        for key in ("max_px", "mean_px", "median_px", "rmse_px", "p90_px", "p99_px"):
            stats[key] = None
        return stats
    stats.update(
        max_px=float(front.max()),
        mean_px=float(front.mean()),
        median_px=float(np.median(front)),
        rmse_px=float(np.sqrt(np.mean(front**2))),
        p90_px=float(np.percentile(front, 90)),
        p99_px=float(np.percentile(front, 99)),
    )
    return stats


def format_table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    """A plain-text table of error statistics, one row per named stage."""
    cols = ("max_px", "mean_px", "median_px", "rmse_px")
    head = f"{'':<16}" + "".join(f"{c.replace('_px', ' px'):>12}" for c in cols) + f"{'behind':>9}"
    lines = [head]
    for name, s in rows:
        cells = "".join(
            f"{s[c]:>12.4f}" if s.get(c) is not None else f"{'-':>12}" for c in cols
        )
        lines.append(f"{name:<16}{cells}{s['n_behind']:>9d}")
    return "\n".join(lines)
