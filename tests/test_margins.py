"""Stability margins of the sampled loop as configured, against an independent sampled
model, the closed loop's own gain scaling, and the compiled simulator."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.signal
from checks import delay_margin_holds, grows

from lowg.rig import FrictionParams, LoopParams, PIDGains, RippleParams
from lowg.rig.linear import tf_torque_over_voltage_minimal
from lowg.rig.margins import LoopModel

LOOPS = {"ideal": LoopParams.ideal(),
         "delay 1, lag 1 ms": LoopParams(1.0, 0.001, 0.001, math.inf),
         "delay 2, lag 2 ms": LoopParams(2.0, 0.002, 0.0, math.inf)}


def _linear(cfg, mass: float, loop: LoopParams):
    return cfg.rig.at_mass(mass).replace(friction=FrictionParams.none(),
                                         ripple=RippleParams.none(), loop=loop)


@pytest.mark.parametrize("loop", list(LOOPS))
def test_loop_response_equals_an_independent_sampled_transfer_function(cfg, loop):
    # Independent construction: T_L/U (rig.linear, third order) in series with the force
    # sensor's lag 1/(T s + 1), zero-order held by scipy's cont2discrete, times z^-n for an
    # integer delay, closed by the incremental PID's C(z). Ours comes from the state-space
    # model the simulator runs. Frequency response within 1e-6 relative, M_s within 1e-6.
    p = _linear(cfg, 30.0, LOOPS[loop])
    ts = cfg.controller.sample_time_s
    model = LoopModel(p, ts)
    g = tf_torque_over_voltage_minimal(p)
    lag = p.loop.force_sensor_lag_s
    num, den = g.num, np.polymul(g.den, [lag, 1.0]) if lag else g.den
    numd, dend, _ = scipy.signal.cont2discrete((num, den), ts, method="zoh")
    z = np.exp(1j * model.w_rad_s * ts)
    plant = (np.polyval(np.squeeze(numd), z) / np.polyval(dend, z)
             * z ** -round(p.loop.delay_periods))
    gains = PIDGains(2.0, 400.0, 0.0003)
    kp, ki_s, kd_s = gains.incremental(ts)
    q = 1 / z
    controller = kp + ki_s / (1 - q) + kd_s * (1 - q)
    reference = controller * plant  # T_L per torque error: r C G_F with G_F = G / r
    ours = model.loop_response(gains)
    np.testing.assert_allclose(ours, reference, rtol=1e-6)
    assert model.margins(gains).sensitivity_peak == pytest.approx(
        np.max(1 / np.abs(1 + reference)), rel=1e-6)


@pytest.mark.parametrize("loop", list(LOOPS))
@pytest.mark.parametrize("gains", [PIDGains(3.0, 300.0, 0.0), PIDGains(4.0, 600.0, 0.0006),
                                   PIDGains(3.0, 1200.0, 0.0)])
def test_gain_margin_is_the_factor_that_destabilises_the_closed_loop(cfg, loop, gains):
    # Scaling every controller gain by the gain margin puts a closed-loop eigenvalue on the
    # unit circle: 2 % under it the loop is stable, 2 % over it not.
    model = LoopModel(_linear(cfg, 30.0, LOOPS[loop]), cfg.controller.sample_time_s)
    m = model.margins(gains)
    assert m.stable
    assert 1.05 < m.gain_margin < 50
    for factor, stable in ((0.98, True), (1.02, False)):
        k = factor * m.gain_margin
        scaled = PIDGains(k * gains.kp_v_per_nm, k * gains.ki_v_per_nm_s,
                          k * gains.kd_v_s_per_nm)
        assert model.stable(scaled) == stable, (factor, m)


def _pid(cfg, gains):
    return dataclasses.replace(cfg.controller, pid=gains).pid_controller()


@pytest.mark.parametrize(("mass", "gains"), [
    (10.0, PIDGains(4.5, 1000.0, 0.0)), (30.0, PIDGains(4.0, 600.0, 0.0006)),
    (50.0, PIDGains(5.0, 250.0, 0.0008)), (50.0, PIDGains(3.0, 1200.0, 0.0))])
def test_delay_margin_predicts_where_the_simulated_loop_diverges(cfg, mass, gains):
    # Issue 10, item 2: the configured delay (1 period, 1 ms lag) plus the computed delay
    # margin is where the compiled simulator's loop (no friction, no ripple, no voltage
    # limit) turns unstable, within one control period: one period short of it the step
    # settles, one period past it the error grows. Delays on the simulator's plant step.
    p = _linear(cfg, mass, LOOPS["delay 1, lag 1 ms"])
    dm = LoopModel(p, cfg.controller.sample_time_s).margins(gains).delay_margin_periods
    assert 1.0 < dm < 4.0
    delay_margin_holds(cfg, p, _pid(cfg, gains), dm)


@pytest.mark.parametrize(("mass", "kd", "ki"), [(10.0, 0.0, 100.0), (50.0, 0.001, 900.0),
                                                (30.0, 0.0005, 30.0)])
def test_stability_is_decided_exactly_where_the_simulated_loop_diverges(cfg, mass, kd, ki):
    # The closed-loop eigenvalues against the simulator, on the configured loop: 5 % under
    # the k_p where the loop turns unstable the step settles, 5 % over it the error grows.
    p = _linear(cfg, mass, LOOPS["delay 1, lag 1 ms"])
    model = LoopModel(p, cfg.controller.sample_time_s)
    lo, hi = 0.01, 100.0
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if model.stable(PIDGains(mid, ki, kd)) else (lo, mid)
    for factor, unstable in ((0.95, False), (1.05, True)):
        assert grows(cfg, p, _pid(cfg, PIDGains(lo * factor, ki, kd))) == unstable, factor


def test_the_delay_costs_the_paper_era_table_its_margins(cfg):
    # Issue 10's finding: the table deployed before this loop model (k_p 3.5 learning up to
    # 4.47, k_i 2700, k_d 0) has 1.3-1.5 periods of delay margin in the ideal loop; one
    # period of delay leaves it less than half a period and M_s above 4 (it diverged on the
    # issue's simulator), two periods make it unstable, as the simulator agrees.
    ideal, one, two = (LoopModel(_linear(cfg, 30.0, loop), 0.001) for loop in (
        LOOPS["ideal"], LoopParams(1.0, 0.0, 0.0, math.inf), LoopParams(2.0, 0.0, 0.0, math.inf)))
    for kp in (3.5, 4.47):
        gains = PIDGains(kp, 2700.0, 0.0)
        assert 1.3 < ideal.margins(gains).delay_margin_periods < 1.5
        assert one.margins(gains).delay_margin_periods < 0.5
        assert one.margins(gains).sensitivity_peak > 4.0
        assert not two.stable(gains)
    gains = PIDGains(3.5, 2700.0, 0.0)
    assert grows(cfg, _linear(cfg, 30.0, LoopParams(2.0, 0.0, 0.0, math.inf)), _pid(cfg, gains))
    assert not grows(cfg, _linear(cfg, 30.0, LOOPS["ideal"]), _pid(cfg, gains))
