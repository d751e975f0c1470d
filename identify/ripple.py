"""Motor torque ripple: what the torque balance leaves once friction is fitted.

The ripple torque is ``-(y - tau_friction)`` on the sliding stretches. Its angle-locked
part is fitted as harmonics of the drum angle, ``A_k sin(k theta_d + phi_k)`` for orders
1..``max_order``; an order is reported where its amplitude's 95 % interval excludes zero
and the amplitude is at least ``min_amplitude_nm``. The rest is band-limited noise: its
power (variance x sample time, the simulator's convention) is half the one-sided Welch
spectrum at low frequency, where a held noise's spectrum is flat at 2 x power whatever
its hold time (corrected for the sinc^2 roll-off with the hold time power/variance).
"""

from dataclasses import dataclass

import numpy as np
import scipy.signal

from .friction import FrictionData, friction_torque
from .result import Estimate
from .signals import fit_linear

__all__ = ["RippleSettings", "fit_ripple"]


@dataclass(frozen=True)
class RippleSettings:
    """Harmonic search and the spectrum band the noise power is read from."""

    max_order: int = 24
    min_amplitude_nm: float = 0.02
    band_hz: tuple[float, float] = (0.5, 10.0)
    welch_segment_s: float = 2.0
    block_s: float = 0.1


def fit_ripple(data: list[FrictionData], friction: dict[str, Estimate], s: RippleSettings,
               sample_time_s: float) -> tuple[dict[str, Estimate], list[dict], dict]:
    """Noise power and standard deviation, the significant harmonics, and the spectrum.

    The standard deviation is sqrt(power / sample_time_s), the configured hold time of the
    noise: the residual's own variance is filtered by the derivative and not reliable.
    """
    sources = tuple(sorted({d.source for d in data if d.segments}))
    pieces = [(d, a, b) for d in data for a, b in d.segments]
    if not pieces:
        why = "no recording where the drum turns"
        return ({"ripple.noise_power": Estimate(float("nan"), None, "(N m)^2 s", False, (), why),
                 "ripple.std_nm": Estimate(float("nan"), None, "N m", False, (), why)}, [], {})
    ts = data[0].sample_time_s
    angle = np.concatenate([d.angle_rad[a:b] for d, a, b in pieces])
    ripple = -np.concatenate([d.y_nm[a:b] - friction_torque(d.omega_rad_s[a:b], friction)
                              for d, a, b in pieces])
    ripple -= ripple.mean()
    orders = np.arange(1, s.max_order + 1)
    x = np.column_stack([f(k * angle) for k in orders for f in (np.sin, np.cos)])
    fit = fit_linear(x, ripple, block=max(1, round(s.block_s / ts)))
    harmonics = []
    for i, k in enumerate(orders):
        a, c = fit.coef[2 * i], fit.coef[2 * i + 1]
        amp = float(np.hypot(a, c))
        cov = fit.cov[2 * i:2 * i + 2, 2 * i:2 * i + 2]
        grad = np.array([a, c]) / max(amp, 1e-300)
        half = 1.96 * float(np.sqrt(grad @ cov @ grad))
        if amp - half > 0 and amp >= s.min_amplitude_nm:
            harmonics.append({"order": int(k), "amplitude_nm": amp,
                              "phase_rad": float(np.arctan2(c, a)),
                              "ci95_amplitude": [amp - half, amp + half]})
    kept = [2 * (h["order"] - 1) for h in harmonics]
    cols = sorted(kept + [i + 1 for i in kept])
    noise = ripple - (x[:, cols] @ fit.coef[cols] if cols else 0.0)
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
        return ({"ripple.noise_power": Estimate(float("nan"), None, "(N m)^2 s", False,
                                                sources, why),
                 "ripple.std_nm": Estimate(float("nan"), None, "N m", False, sources, why)},
                harmonics, {})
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
