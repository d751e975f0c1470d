"""Motor torque ripple: what the torque balance leaves once friction is fitted.

The ripple torque is ``-(y - tau_friction)`` on the sliding stretches. Its angle-locked
part is fitted as harmonics of the drum angle, ``A_k sin(k theta_d + phi_k)`` for orders
1..``max_order`` (those the drum angle covers twice over, fitted jointly with the friction);
an order is reported where its amplitude's 95 % interval excludes zero
and the amplitude is at least ``min_amplitude_nm``. The rest is band-limited noise: its
power (variance x sample time, the simulator's convention) is half the one-sided Welch
spectrum at low frequency, where a held noise's spectrum is flat at 2 x power whatever
its hold time (corrected for the sinc^2 roll-off with the hold time power/variance).
"""

from dataclasses import dataclass

import numpy as np
import scipy.signal

from rig._fields import param, validate
from rig.errors import ConfigError

from .friction import FrictionData, HarmonicFit
from .result import Estimate

__all__ = ["RippleSettings", "fit_ripple"]


@dataclass(frozen=True)
class RippleSettings:
    """Harmonic search and the spectrum band the noise power is read from
    (the [identify.ripple] table)."""

    max_order: int = param(lo=0, hi=1000)
    min_amplitude_nm: float = param(lo=0.0, hi=100.0, unit="N m")
    band_hz: tuple[float, ...] = param(lo=0.0, hi=1e4, unit="Hz")
    welch_segment_s: float = param(lo=0.0, lo_open=True, hi=1e3, unit="s")

    def __post_init__(self) -> None:
        validate(self, "identify.ripple")
        if len(self.band_hz) != 2 or not self.band_hz[0] < self.band_hz[1]:
            raise ConfigError(f"[identify.ripple] band_hz = {list(self.band_hz)} is not "
                              "[low, high] with low < high")


def _unidentified(why: str, sources: tuple[str, ...]) -> dict[str, Estimate]:
    note = f"not identified ({why}); the configured ripple kept"
    return {"ripple.noise_power": Estimate(None, None, "(N m)^2 s", False, sources, note),
            "ripple.std_nm": Estimate(None, None, "N m", False, sources, note)}


def fit_ripple(data: list[FrictionData], harmonic_fit: HarmonicFit | None, s: RippleSettings,
               sample_time_s: float) -> tuple[dict[str, Estimate], list[dict], dict]:
    """Noise power and standard deviation, the significant harmonics, and the spectrum.

    ``harmonic_fit`` comes from the friction fit (friction and harmonics are fitted
    together). The standard deviation is sqrt(power / sample_time_s), the configured hold
    time of the noise: the residual's own variance is filtered by the derivative.
    """
    sources = tuple(sorted({d.source for d in data if d.segments}))
    pieces = [(d, a, b) for d in data for a, b in d.segments]
    if not pieces or harmonic_fit is None:
        return _unidentified("no recording where the drum turns", ()), [], {}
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
    variance = float(np.var(noise))
    spectra, weights = [], []
    start = 0
    nper = round(s.welch_segment_s / ts)
    for _, a, b in pieces:
        n = b - a
        seg = noise[start:start + n]
        start += n
        if n >= nper:
            f, p = scipy.signal.welch(seg, fs=1 / ts, nperseg=nper)
            spectra.append(p)
            weights.append(n)
    if not spectra:
        why = f"no sliding stretch of {s.welch_segment_s:g} s for the spectrum"
        return _unidentified(why, sources), harmonics, {}
    spec = np.average(np.array(spectra), axis=0, weights=weights)
    band = (f >= s.band_hz[0]) & (f <= s.band_hz[1])
    power = float(np.mean(spec[band]) / 2)
    hold = power / variance
    power /= float(np.mean(np.sinc(f[band] * hold) ** 2))
    # Interval: the band's spectral estimates are averages of ~chi-squared values.
    dof = 2 * sum(w / nper for w in weights) * band.sum()
    half = 1.96 * power * np.sqrt(2 / dof)
    est = {"ripple.noise_power": Estimate(power, (power - half, power + half), "(N m)^2 s",
                                          True, sources),
           "ripple.std_nm": Estimate(float(np.sqrt(power / sample_time_s)),
                                     tuple(float(np.sqrt(v / sample_time_s))
                                           for v in (power - half, power + half)),
                                     "N m", True, sources,
                                     f"sqrt(power / {sample_time_s:g} s, the configured hold)")}
    diag = {"welch_hz": f.tolist(), "welch_nm2_per_hz": spec.tolist(),
            "hold_time_s": hold, "harmonic_orders_tested": int(s.max_order)}
    return est, harmonics, diag
