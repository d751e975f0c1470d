"""The tuning objective on controllers whose ranking the physics fixes."""

import dataclasses

import numpy as np
import pytest

from lowg.rig import FeedForward, FrictionParams, RippleParams
from lowg.rig.criteria import failures
from lowg.rig.metrics import averaged_peaks, settling_time_s, steady_error
from lowg.tune.objective import Objective


def test_objective_ranks_and_penalises(cfg):
    # 30 kg, no friction or ripple, the 0.1 m/s^2 step at 3 s: PID alone keeps the closed-
    # form 0.81 N error (IAE over the last 3 s at least 0.81 x 3 x 0.9 N s), feed-forward
    # removes it, and a PID with k_p = 1000 diverges and scores the penalty.
    p = cfg.rig.at_mass(30.0).replace(friction=FrictionParams.none(), ripple=RippleParams.none())
    obj = Objective(cfg.scenarios.accel_step(6.0), seeds=(0, 1))
    wild = dataclasses.replace(cfg.controller, pid=dataclasses.replace(cfg.controller.pid,
                                                                       kp_v_per_nm=1000.0))
    res = obj.evaluate(p, [cfg.controller.pid_controller(),
                           cfg.controller.pid_controller(FeedForward.from_motor(p.motor)),
                           wild.pid_controller()], cfg.simulator)
    assert res["iae_n_s"][0] >= 0.81 * 3.0 * 0.9
    assert res["iae_n_s"][1] < 0.05 * res["iae_n_s"][0]
    np.testing.assert_array_equal(res["diverged"], [0, 0, 2])
    assert res["score"][2] == pytest.approx(obj.divergence_penalty)
    assert res["score"][1] < res["score"][0] < res["score"][2]


def test_a_broken_criterion_names_a_value_that_differs_from_its_limit(cfg):
    # A peak of 1.0004 N at 30 kg breaks the 1 N criterion; at 3 significant digits both
    # read "1", so the phrase takes the digits that tell them apart. At 50 kg the limit is
    # 0.2 % of m g (0.98 N).
    crit = cfg.validate.criteria()
    base = {"rms_error_n": 0.1, "settle_1n_s": 0.0, "steady_error_n": 0.0}
    assert crit.peak_limit_n(30.0, 294.0) == 1.0
    assert failures({**base, "peak_error_n": 1.0004}, "sweep", 30.0, 294.0, crit) == [
        "peak error 1.0004 N beyond 1 N"]
    assert failures({**base, "peak_error_n": 0.986}, "sweep", 50.0, 490.0, crit) == [
        "peak error 0.986 N beyond 0.98 N"]
    assert failures({**base, "peak_error_n": 0.9999}, "sweep", 30.0, 294.0, crit) == []
    assert failures({**base, "peak_error_n": 1.0, "steady_error_n": -1.00002}, "step",
                    30.0, 294.0, crit) == ["steady error -1.00002 N beyond 1 N"]


@pytest.mark.parametrize(("amplitude_n", "tau_s", "band_n", "offset_n"),
                         [(5.0, 0.2, 1.0, 0.0), (3.0, 0.05, 0.2, 0.3), (-4.0, 0.5, 0.98, -0.1)])
def test_settling_and_steady_error_closed_form(amplitude_n, tau_s, band_n, offset_n):
    # e(t) = c + A exp(-t/tau) at 1 kHz for 4 s: it stays within band of c from the first
    # sample after tau ln(|A|/band) on; its mean over the last 0.5 s (501 samples, a
    # geometric series) is c + A sum_k exp(-t_k/tau) / 501. Tolerances: a sample (1 ms),
    # 1e-12 relative.
    ts = 1e-3
    t = np.arange(4001) * ts
    e = offset_n + amplitude_n * np.exp(-t / tau_s)
    crossing = tau_s * np.log(abs(amplitude_n) / band_n)
    settle = settling_time_s(e, t, band_n, target=offset_n)
    assert crossing <= settle < crossing + ts
    # from after_s on: the same crossing, counted from after_s; already inside: 0
    assert settling_time_s(e, t, band_n, after_s=0.1, target=offset_n) == \
        pytest.approx(settle - 0.1, abs=1e-12)
    assert settling_time_s(e, t, band_n, after_s=crossing + ts, target=offset_n) == 0.0
    # a band around zero it never stays in (narrower than the offset; 0 for none): infinite
    assert settling_time_s(e, t, abs(offset_n) / 2) == float("inf")
    k = np.arange(3500, 4001)
    mean = offset_n + amplitude_n * np.exp(-k[0] * ts / tau_s) * (
        1 - np.exp(-len(k) * ts / tau_s)) / (1 - np.exp(-ts / tau_s)) / len(k)
    assert steady_error(e, t) == pytest.approx(mean, rel=1e-12, abs=1e-15)


def test_averaged_peaks_closed_form():
    # A 1 N pulse of 5 samples averaged over 10 samples peaks at 0.5 N; a 2 N pulse before
    # after_s does not count; samples lost to a divergence (NaN) are left out.
    t = np.arange(100) * 1e-3
    e = np.zeros((2, 100))
    e[:, 10:12] = 2.0
    e[:, 50:55] = -1.0
    e[1, 90:] = np.nan
    np.testing.assert_allclose(averaged_peaks(e, t, 10, after_s=0.03), [0.5, 0.5], rtol=1e-12)
    np.testing.assert_allclose(averaged_peaks(e, t, 1), [2.0, 2.0], rtol=1e-12)
