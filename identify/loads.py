"""Parameters that depend on the load: the load basis, the choice of a load model, the model.

A load-dependent coefficient of a regression (a friction torque, the buffer stiffness) is
written over knots m_1 < ... < m_K, loads of the day, with hat functions phi_k(m):
piecewise linear, held at the end knots outside them, c(m) = sum_k c_k phi_k(m). One knot
is a pooled (constant) coefficient; two knots at the lightest and heaviest load a linear
one; every load a knot is per load, interpolated between. c(m) is a convex combination of
the knot values, so bounds on them (non-negative) hold at every load.

The model is chosen from the fit with every load a knot: pooled when the loads agree
within their intervals (the chi-squared of their weighted mean below its 95 % point),
else linear when a line holds them (three loads or more; two loads always lie on one),
else per load.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .result import Estimate

__all__ = ["ALPHA", "LoadModel", "choose_kind", "fit_line", "kind_knots", "load_basis"]

ALPHA = 0.05  # the tests' level, that of the 95 % intervals


def load_basis(mass_kg: np.ndarray, knots_kg: Sequence[float]) -> np.ndarray:
    """Hat functions of the load (n, K): piecewise linear through the knots, held outside;
    one knot: a column of ones."""
    knots = np.asarray(knots_kg, float)
    eye = np.eye(len(knots))
    return np.column_stack([np.interp(mass_kg, knots, eye[k]) for k in range(len(knots))])


def kind_knots(kind: str, knots_kg: Sequence[float]) -> tuple[float, ...]:
    """The knots a kind of model keeps of the loads' knots."""
    knots = tuple(knots_kg)
    return {"pooled": knots[-1:], "linear": (knots[0], knots[-1]), "per_load": knots}[kind]


def _gls(design: np.ndarray, values: np.ndarray, cov: np.ndarray):
    """Generalised least squares: coefficients, their covariance, the chi-squared left."""
    w = np.linalg.pinv(cov)
    c_cov = np.linalg.pinv(design.T @ w @ design)
    coef = c_cov @ design.T @ w @ values
    r = values - design @ coef
    return coef, c_cov, float(r @ w @ r)


def fit_line(knots_kg: Sequence[float], values: np.ndarray, cov: np.ndarray
             ) -> tuple[float, float, float | None]:
    """The weighted line through per-load estimates: its slope per kg, the slope's
    variance, and the p-value of the line holding them (None for two loads)."""
    import scipy.stats  # 0.6 s to import: only where it is used
    m = np.asarray(knots_kg, float)
    coef, c_cov, chi = _gls(np.column_stack([np.ones(len(m)), m]), values, cov)
    p = float(scipy.stats.chi2.sf(chi, len(m) - 2)) if len(m) > 2 else None
    return float(coef[1]), float(c_cov[1, 1]), p


def choose_kind(knots_kg: Sequence[float], values: np.ndarray, cov: np.ndarray, *,
                allow_linear: bool = True) -> tuple[str, dict]:
    """pooled, linear or per_load, from per-load estimates and their covariance; and the
    tests' p-values (``equal_p``: the loads agree; ``linear_p``: a line holds them)."""
    import scipy.stats  # 0.6 s to import: only where it is used
    m = np.asarray(knots_kg, float)
    k = len(m)
    if k < 2:
        return "pooled", {}
    _, _, chi_equal = _gls(np.ones((k, 1)), values, cov)
    tests = {"equal_p": float(scipy.stats.chi2.sf(chi_equal, k - 1))}
    if tests["equal_p"] >= ALPHA:
        return "pooled", tests
    if not allow_linear:
        return "per_load", tests
    if k == 2:
        return "linear", tests
    tests["linear_p"] = fit_line(m, values, cov)[2]
    return ("linear" if tests["linear_p"] >= ALPHA else "per_load"), tests


@dataclass(frozen=True)
class LoadModel:
    """One parameter over the load: its knots (kg), the values there with their covariance
    and 95 % quantiles (t, per knot), its slope outside the knots (0: held at the end knot;
    the buffer stiffness: the spring model's), the per-load estimates it was chosen from,
    the tests."""

    name: str
    unit: str
    kind: str
    knots_kg: tuple[float, ...]
    values: tuple[float, ...]
    cov: tuple[tuple[float, ...], ...]
    t95: tuple[float, ...]
    outside_slope_per_kg: float = 0.0
    groups: tuple[dict, ...] = ()
    tests: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  # e.g. the spring model's comparison
    knot_ci95: tuple[tuple[float, float], ...] | None = None  # intervals not from cov and t95
    no_interval: str = ""  # why the values are reported without interval (none if empty)

    def at(self, mass_kg: float) -> tuple[float, tuple[float, float]]:
        """The value and its 95 % interval at a load (outside the knots: the end knot's,
        carried by ``outside_slope_per_kg``)."""
        phi = load_basis(np.array([mass_kg]), self.knots_kg)[0]
        end = min(max(mass_kg, self.knots_kg[0]), self.knots_kg[-1])
        shift = self.outside_slope_per_kg * (mass_kg - end)
        v = float(phi @ np.array(self.values)) + shift
        if self.knot_ci95 is not None:
            lo, hi = phi @ np.array(self.knot_ci95)
            return v, (float(lo) + shift, float(hi) + shift)
        h = float(phi @ np.array(self.t95)) * float(np.sqrt(max(phi @ np.array(self.cov) @ phi,
                                                                0.0)))
        return v, (v - h, v + h)

    def ci95(self) -> list[list[float]] | None:
        """The 95 % interval of each knot's value (None: reported without)."""
        return None if self.no_interval else [list(self.at(m)[1]) for m in self.knots_kg]

    def coefficients(self) -> dict:
        """A linear model as c(m) = intercept + slope m, each with its 95 % interval."""
        if self.kind != "linear":
            return {}
        (m0, m1), (v0, v1) = self.knots_kg, self.values
        if self.no_interval:
            slope = (v1 - v0) / (m1 - m0)
            return {"intercept": {"value": v0 - slope * m0, "unit": self.unit, "ci95": None},
                    "slope_per_kg": {"value": slope, "unit": f"{self.unit}/kg", "ci95": None}}
        # [intercept, slope] = A [v0, v1]
        a = np.array([[m1, -m0], [-1.0, 1.0]]) / (m1 - m0)
        coef, cov = a @ np.array([v0, v1]), a @ np.array(self.cov) @ a.T
        half = max(self.t95) * np.sqrt(np.maximum(np.diag(cov), 0.0))
        return {"intercept": {"value": float(coef[0]), "unit": self.unit,
                              "ci95": [float(coef[0] - half[0]), float(coef[0] + half[0])]},
                "slope_per_kg": {"value": float(coef[1]), "unit": f"{self.unit}/kg",
                                 "ci95": [float(coef[1] - half[1]), float(coef[1] + half[1])]}}

    def as_dict(self) -> dict:
        """The entry of identified.json's ``load_models``."""
        return {"kind": self.kind, "unit": self.unit, "knots_kg": list(self.knots_kg),
                "values": list(self.values), "ci95": self.ci95(),
                "outside_slope_per_kg": self.outside_slope_per_kg,
                **({"coefficients": self.coefficients()} if self.kind == "linear" else {}),
                "groups": list(self.groups), "tests": self.tests, **self.extra}

    def estimate_at(self, mass_kg: float, sources: tuple[str, ...]) -> Estimate:
        """This model's value at a load, as an Estimate (with where it came from)."""
        v, ci = self.at(mass_kg)
        lo, hi = self.knots_kg[0], self.knots_kg[-1]
        if self.no_interval:
            return Estimate(v, None, self.unit, True, sources, self.no_interval)
        if self.kind == "pooled":
            note = f"pooled over the loads ({_kg(g['load_mass_kg'] for g in self.groups)})"
        elif lo <= mass_kg <= hi:
            note = f"{self.kind.replace('_', ' ')} load model at {mass_kg:g} kg"
        else:
            how = "carried by the spring model" if self.outside_slope_per_kg else "held"
            note = f"{how} from {lo if mass_kg < lo else hi:g} kg, the nearest load seen"
        return Estimate(v, ci, self.unit, True, sources, note if len(self.groups) > 1 else "")


def _kg(masses) -> str:
    return ", ".join(f"{m:g}" for m in masses) + " kg"
