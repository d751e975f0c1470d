"""Gain schedule over load mass: one tuned row per load, smoothed across loads.

Each scheduled quantity is fitted across the loads by a small convex problem (cvxpy):

    minimise  sum (z_i - v_i)^2 / s^2 + lambda sum (second difference of z)^2
    subject to  bounds, and z non-decreasing in mass where the physics says so

with ``s`` the spread of the values (so lambda is scale free). Between loads the schedule
is linear; outside the tuned range it is an error.
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.errors import ConfigError

__all__ = ["GainSchedule", "smooth"]


def smooth(masses: np.ndarray, values: np.ndarray, *, smoothness: float,
           lower: float = -np.inf, upper: float = np.inf, increasing: bool = False) -> np.ndarray:
    """The smoothed values at the same masses (cvxpy, status checked)."""
    import cvxpy as cp  # here, not at the top: tuning workers need no second of import

    v = np.asarray(values, dtype=float)
    scale = float(np.std(v))
    if len(v) < 3 or scale <= 1e-9 * float(np.max(np.abs(v))):  # nothing to smooth
        return np.clip(v, lower, upper)
    # Solved in the values' own scale, w = (z - mean)/std: well conditioned whatever the
    # units and however small the spread.
    centre = float(np.mean(v))
    w = cp.Variable(len(v))
    h = np.diff(np.asarray(masses, dtype=float)) / float(np.mean(np.diff(masses)))
    slopes = cp.multiply(1 / h, w[1:] - w[:-1])
    curvature = slopes[1:] - slopes[:-1]
    cost = cp.sum_squares(w - (v - centre) / scale) + smoothness * cp.sum_squares(curvature)
    cons = []
    if np.isfinite(lower):
        cons.append(w >= (lower - centre) / scale)
    if np.isfinite(upper):
        cons.append(w <= (upper - centre) / scale)
    if increasing:
        cons.append(w[1:] >= w[:-1])
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL)
    if prob.status != cp.OPTIMAL or w.value is None:
        raise ConfigError(f"schedule smoothing failed: {prob.status}")
    return centre + scale * np.asarray(w.value, dtype=float)


@dataclass(frozen=True, eq=False)
class GainSchedule:
    """Rows by load mass; ``at(mass)`` interpolates linearly between them."""

    masses_kg: np.ndarray
    columns: dict[str, np.ndarray]  # name -> value per load
    units: dict[str, str]

    def at(self, mass_kg: float) -> dict[str, float]:
        """The schedule at mass_kg (within the tuned loads)."""
        lo, hi = float(self.masses_kg[0]), float(self.masses_kg[-1])
        if not lo <= mass_kg <= hi:
            raise ConfigError(f"{mass_kg=} is outside the scheduled {lo:g}..{hi:g} kg")
        return {k: float(np.interp(mass_kg, self.masses_kg, v)) for k, v in self.columns.items()}

    @classmethod
    def from_rows(cls, rows: Sequence[Mapping[str, float]], units: Mapping[str, str],
                  smoothed: Mapping[str, dict], smoothness: float) -> "GainSchedule":
        """Rows (each with mass_kg) sorted by mass; the ``smoothed`` columns (name ->
        {lower, upper, increasing}) are fitted across loads, the others kept as tuned."""
        rows = sorted(rows, key=lambda r: r["mass_kg"])
        masses = np.array([r["mass_kg"] for r in rows])
        cols = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0] if k != "mass_kg"}
        for name, opts in smoothed.items():
            cols[name] = smooth(masses, cols[name], smoothness=smoothness, **opts)
        return cls(masses, cols, dict(units))
