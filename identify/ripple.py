"""Motor torque ripple: what the torque balance leaves once friction is fitted.

The ripple torque is ``-(y - tau_friction)`` on the sliding stretches. Its angle-locked
part is fitted as harmonics of the drum angle, ``A_k sin(k theta_d + phi_k)`` for orders
1..``max_order`` (those the drum angle covers twice over, fitted jointly with the friction);
an order is reported where its amplitude's 95 % interval excludes zero
and the amplitude is at least ``min_amplitude_nm``. The rest is band-limited noise: its
power (variance x sample time, the simulator's convention) is half the one-sided Welch
spectrum at low frequency, where a held noise's spectrum is flat at 2 x power whatever
its hold time (corrected for the sinc^2 roll-off with the hold time power/variance).

Interval: the band's Welch values are chi-squared, but not independent: a Hann window
correlates neighbouring bins (by 4/9 in power) and half-overlapping segments; the
variance of the band average is computed exactly for a white noise through the window and
overlap used, and the interval is chi-squared with the degrees of freedom that variance
gives (2 / relative variance). On a day of several loads, the power is estimated per load
and pooled where the loads agree within their intervals, else kept per load.
"""

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from lowg.core.errors import ConfigError
from lowg.core.fields import param, validate
from lowg.rig.parameters import PARAMETER

from .friction import FrictionData, HarmonicFit
from .loads import LoadModel, choose_kind
from .result import MAX_ORDER, Estimate

__all__ = ["RippleFit", "RippleSettings", "fit_ripple", "welch_relative_variance"]


@dataclass(frozen=True)
class RippleSettings:
    """Harmonic search and the spectrum band the noise power is read from
    (the [identify.ripple] table)."""

    max_order: int = param(lo=0, hi=MAX_ORDER)
    min_amplitude_nm: float = param(lo=0.0, hi=100.0, unit="N m")
    band_hz: tuple[float, ...] = param(lo=0.0, hi=1e4, unit="Hz")
    welch_segment_s: float = param(lo=0.0, lo_open=True, hi=1e3, unit="s")

    def __post_init__(self) -> None:
        validate(self, "identify.ripple")
        if len(self.band_hz) != 2 or not self.band_hz[0] < self.band_hz[1]:
            raise ConfigError(f"[identify.ripple] band_hz = {list(self.band_hz)} is not "
                              "[low, high] with low < high")


def welch_relative_variance(n: int, nperseg: int, bins: np.ndarray) -> float:
    """Relative variance of scipy's Welch estimate (Hann, half overlap) of a white noise
    from n samples, averaged over the frequency bins ``bins`` (indices)."""
    import scipy.signal  # 1 s to import: only where it is used
    step = nperseg - nperseg // 2
    k = (n - nperseg) // step + 1
    w = scipy.signal.get_window("hann", nperseg)
    b = len(bins)
    lag = np.arange(1, b)
    total = 0.0
    for j in range(k):  # pairs of segments j apart: the overlap of their windows
        d = j * step
        if d >= nperseg:
            break
        rho = np.abs(np.fft.fft(w[:nperseg - d] * w[d:], nperseg)[:b]) ** 2 / np.sum(w**2) ** 2
        bins_sum = b * rho[0] + 2 * np.sum((b - lag) * rho[1:])
        total += (k if j == 0 else 2 * (k - j)) * bins_sum
    return float(total / (k * b) ** 2)


@dataclass(frozen=True)
class _Band:
    """The band power of some sliding stretches: power, its relative variance, the hold
    time, the spectrum (frequencies, values), sources."""

    power: float
    relvar: float
    hold_s: float
    f_hz: np.ndarray
    spectrum: np.ndarray

    def estimates(self, sample_time_s: float, sources: tuple[str, ...]) -> dict[str, Estimate]:
        """Noise power and std with chi-squared 95 % intervals."""
        import scipy.stats  # 0.6 s to import: only where it is used
        dof = 2.0 / self.relvar
        lo, hi = (self.power * dof / scipy.stats.chi2.ppf(q, dof) for q in (0.975, 0.025))
        std = [float(np.sqrt(v / sample_time_s)) for v in (self.power, lo, hi)]
        return {"ripple.noise_power": Estimate(self.power, (float(lo), float(hi)), UNITS[0],
                                               True, sources),
                "ripple.std_nm": Estimate(std[0], (std[1], std[2]), UNITS[1], True, sources,
                                          f"sqrt(power / {sample_time_s:g} s, the configured "
                                          "hold)")}


UNITS = (PARAMETER["ripple.noise_power"].unit, PARAMETER["ripple.std_nm"].unit)


def _band(pieces: list[np.ndarray], s: RippleSettings, ts: float) -> _Band | None:
    """The noise power of these stretches of noise (those long enough for a segment)."""
    import scipy.signal  # 1 s to import: only where it is used
    nper = round(s.welch_segment_s / ts)
    pieces = [x for x in pieces if len(x) >= nper]
    if not pieces:
        return None
    spectra, weights = [], []
    for x in pieces:
        f, p = scipy.signal.welch(x, fs=1 / ts, nperseg=nper)
        spectra.append(p)
        weights.append(len(x))
    spec = np.average(np.array(spectra), axis=0, weights=weights)
    band = (f >= s.band_hz[0]) & (f <= s.band_hz[1])
    bins = np.nonzero(band)[0]
    w = np.array(weights) / sum(weights)
    relvar = float(sum(wi**2 * welch_relative_variance(len(x), nper, bins)
                       for wi, x in zip(w, pieces, strict=True)))
    power = float(np.mean(spec[band]) / 2)
    hold = power / float(np.var(np.concatenate(pieces)))
    power /= float(np.mean(np.sinc(f[band] * hold) ** 2))
    return _Band(power, relvar, hold, f, spec)


@dataclass(frozen=True, eq=False)
class RippleFit:
    """The ripple of a day: the noise power per load (a load model, pooled where the loads
    agree), the significant harmonics, the spectrum of all loads, or why not identified."""

    model: LoadModel | None
    bands: dict[float, _Band]
    harmonics: list[dict]
    sources: dict[float, tuple[str, ...]]
    sample_time_s: float
    why_not: str = ""
    spectrum: dict = field(default_factory=dict)

    def at(self, mass_kg: float) -> dict[str, Estimate]:
        """Noise power and std at a load."""
        srcs = tuple(sorted({x for v in self.sources.values() for x in v}))
        if self.model is None:
            note = f"not identified ({self.why_not}); the configured ripple kept"
            return {"ripple.noise_power": Estimate(None, None, UNITS[0], False, srcs, note),
                    "ripple.std_nm": Estimate(None, None, UNITS[1], False, srcs, note)}
        m = self.model
        if m.kind == "pooled":
            out = self.bands[None].estimates(self.sample_time_s, srcs)
        elif mass_kg in self.bands:
            out = self.bands[mass_kg].estimates(self.sample_time_s, self.sources[mass_kg])
        else:  # between or outside the loads seen: the model's value, interval interpolated
            est = m.estimate_at(mass_kg, srcs)
            out = {"ripple.noise_power": est, "ripple.std_nm": Estimate(
                float(np.sqrt(est.value / self.sample_time_s)), None if est.ci95 is None
                else tuple(float(np.sqrt(x / self.sample_time_s)) for x in est.ci95),
                UNITS[1], True, srcs, est.note)}
        notes = ([m.no_interval] if m.no_interval else []) + (
            ["pooled over the loads"] if m.kind == "pooled" and len(self.bands) > 2 else [])
        return {k: Estimate(e.value, None if m.no_interval else e.ci95, e.unit, True, e.sources,
                            "; ".join([e.note, *notes] if e.note else notes))
                for k, e in out.items()}


def fit_ripple(data: list[FrictionData], harmonic_fit: HarmonicFit | None, s: RippleSettings,
               sample_time_s: float) -> RippleFit:
    """Noise power and standard deviation per load (or pooled), the significant harmonics
    (the motor's: shared by the loads), and the spectrum.

    ``harmonic_fit`` comes from the friction fit (friction and harmonics are fitted
    together). The standard deviation is sqrt(power / sample_time_s), the configured hold
    time of the noise: the residual's own variance is filtered by the derivative.
    """
    sources = {m: tuple(sorted({d.source for d in data if d.segments and d.load_mass_kg == m}))
               for m in sorted({d.load_mass_kg for d in data if d.segments})}
    pieces = [(d, a, b) for d in data for a, b in d.segments]
    if not pieces or harmonic_fit is None:
        return RippleFit(None, {}, [], sources, sample_time_s,
                         "no recording where the drum turns")
    ts = data[0].sample_time_s
    harmonics = []
    for i, k in enumerate(harmonic_fit.orders):
        # The fit is of y = friction - ripple: the ripple's coefficients are the negatives.
        a, c = -harmonic_fit.coef[2 * i], -harmonic_fit.coef[2 * i + 1]
        amp = float(np.hypot(a, c))
        cov = harmonic_fit.cov[2 * i:2 * i + 2, 2 * i:2 * i + 2]
        grad = np.array([a, c]) / max(amp, 1e-300)
        half = 1.96 * float(np.sqrt(grad @ cov @ grad))
        if amp - half > 0 and amp >= s.min_amplitude_nm:
            harmonics.append({"order": int(k), "amplitude_nm": amp,
                              "phase_rad": float(np.arctan2(c, a)),
                              "ci95_amplitude": [amp - half, amp + half]})
    # The noise: what is left once the significant harmonics are removed. The others'
    # fitted parts go back in: they are noise that happened to project on them (removing
    # all 2 x max_order of them took about 5 % of the noise power in the band).
    significant = {h["order"] for h in harmonics}
    noise = -(harmonic_fit.residual + sum(
        (harmonic_fit.wave(i) for i, k in enumerate(harmonic_fit.orders)
         if k not in significant), np.zeros_like(harmonic_fit.residual)))
    cuts = np.cumsum([0] + [b - a for _, a, b in pieces])
    by_load: dict[float | None, list[np.ndarray]] = {None: []}
    for (d, _, _), i0, i1 in zip(pieces, cuts[:-1], cuts[1:], strict=True):
        by_load.setdefault(d.load_mass_kg, []).append(noise[i0:i1])
        by_load[None].append(noise[i0:i1])
    bands = {m: b for m, x in by_load.items() if (b := _band(x, s, ts)) is not None}
    if None not in bands:
        why = f"no sliding stretch of {s.welch_segment_s:g} s for the spectrum"
        return RippleFit(None, {}, harmonics, sources, sample_time_s, why)
    masses = sorted(m for m in bands if m is not None)
    values = np.array([bands[m].power for m in masses])
    var = values**2 * np.array([bands[m].relvar for m in masses])
    kind, tests = choose_kind(masses, values, np.diag(var), allow_linear=False)
    pooled = bands[None]
    est = pooled.estimates(sample_time_s, ())
    if kind == "per_load" and any(bands[m].estimates(sample_time_s, ())[
            "ripple.noise_power"].implausible() for m in masses):
        kind = "pooled"
    why = est["ripple.noise_power"].implausible()
    if kind == "pooled" and why:
        return RippleFit(None, {}, harmonics, sources, sample_time_s, why)
    if kind == "pooled":
        model = LoadModel("ripple.noise_power", UNITS[0], "pooled", tuple(masses[-1:]),
                          (pooled.power,), ((pooled.power**2 * pooled.relvar,),), (1.96,),
                          knot_ci95=(est["ripple.noise_power"].ci95,), tests=tests)
    else:
        cis = tuple(bands[m].estimates(sample_time_s, ())["ripple.noise_power"].ci95
                    for m in masses)
        model = LoadModel("ripple.noise_power", UNITS[0], kind, tuple(masses), tuple(values),
                          tuple(map(tuple, np.diag(var).tolist())), (1.96,) * len(masses),
                          knot_ci95=cis,
                          tests=tests)
    model = dataclasses.replace(model, no_interval=harmonic_fit.unresolved)
    if len(masses) > 1:
        model = dataclasses.replace(model, groups=tuple(
            {"load_mass_kg": m, "value": bands[m].power,
             "ci95": list(bands[m].estimates(sample_time_s, ())["ripple.noise_power"].ci95)}
            for m in masses))
    spectrum = {"welch_hz": pooled.f_hz.tolist(), "welch_nm2_per_hz": pooled.spectrum.tolist(),
                "hold_time_s": pooled.hold_s, "harmonic_orders_tested": int(s.max_order)}
    return RippleFit(model, bands, harmonics, sources, sample_time_s, spectrum=spectrum)
