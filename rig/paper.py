"""The paper's figures, computed by our model: the rows of docs/model.md's table.

Each function returns our value(s) for one of the paper's statements; ``figures`` lists
them all beside the paper's number (``lowg reproduce`` prints them).
"""

import dataclasses
from dataclasses import dataclass

import numpy as np

from .controllers import ControllerConfig, FeedForward, RBFNet
from .linear import tf_buffer, tf_torque_over_voltage
from .loop import LoopParams
from .metrics import moving_average, peak_abs, settling_time_s, steady_error
from .params import FrictionParams, RigConfig, RigParams, RippleParams
from .scenarios import ScenarioConfig
from .simulator import SimSettings, simulate

__all__ = ["Figure", "PaperSetup", "figures"]


@dataclass(frozen=True)
class PaperSetup:
    """What the figures are computed from: the configured rig and its settings."""

    rig: RigConfig
    controller: ControllerConfig
    scenarios: ScenarioConfig
    simulator: SimSettings

    def plant(self, mass_kg: float, *, friction: bool = True, ripple: bool = True) -> RigParams:
        """The plant at mass_kg in the paper's ideal loop (no delay, ideal sensors, no
        voltage limit), friction and ripple optionally removed."""
        p = self.rig.at_mass(mass_kg)
        return p.replace(friction=p.friction if friction else FrictionParams.none(),
                         ripple=p.ripple if ripple else RippleParams.none(),
                         loop=LoopParams.ideal())

    def default_net(self, p: RigParams) -> RBFNet:
        """The model-based RBF start (before any ant colony search)."""
        return RBFNet.for_plant(p, self.controller.sample_time_s)


@dataclass(frozen=True)
class Figure:
    """One statement of the paper beside our number."""

    section: str
    what: str
    paper: str
    ours: str


def reference_step(s: PaperSetup, mass_kg: float = 50.0) -> dict:
    """Fig. 11: PID, ideal step to m g in deviation coordinates (no friction, no ripple)."""
    p = s.plant(mass_kg, friction=False, ripple=False)
    r = simulate(p, s.controller.pid_controller(), s.scenarios.reference_step(),
                 settings=s.simulator)
    f, t = r["tension_n"][0], r.time_s
    e = f - p.weight_n
    return {"peak_n": float(f.max()), "settle_2pct_s": settling_time_s(e, t, 0.02 * p.weight_n),
            "steady_error_n": steady_error(e, t)}


def accel_step_error(s: PaperSetup, *, feedforward: bool, mass_kg: float = 50.0,
                     friction: bool = False, ripple: bool = False, preload_nm: float = 0.0,
                     accel_m_s2: float | None = None, duration_s: float = 8.0) -> dict:
    """Figs. 14, 17, 22: the 0.1 m/s^2 step at 3 s from equilibrium, PID (+ feed-forward)."""
    p = s.plant(mass_kg, friction=friction, ripple=ripple)
    ff = FeedForward.from_motor(p.motor) if feedforward else None
    sc = s.scenarios.accel_step(duration_s, preload_nm, accel_m_s2)
    r = simulate(p, s.controller.pid_controller(ff), sc, settings=s.simulator)
    e, t = r.tension_error_n[0], r.time_s
    t0 = s.scenarios.step_time_s
    ess = steady_error(e, t)
    return {"steady_error_n": ess, "peak_n": peak_abs(e, t, t0),
            "decay_s": settling_time_s(e, t, 0.1, after_s=t0, target=ess),
            "after_jump_n": peak_abs(e, t, t0 + 0.5)}


def sweep_error(s: PaperSetup, *, feedforward: bool, mass_kg: float = 50.0) -> float:
    """Fig. 23: max |tension error| over the 0-3 Hz sweep, N (no friction, no ripple)."""
    p = s.plant(mass_kg, friction=False, ripple=False)
    ff = FeedForward.from_motor(p.motor) if feedforward else None
    r = simulate(p, s.controller.pid_controller(ff), s.scenarios.sweep(), settings=s.simulator)
    return peak_abs(r.tension_error_n[0], r.time_s)


def ripple_effect(s: PaperSetup, mass_kg: float = 50.0, seeds: tuple = (1, 2, 3)) -> dict:
    """Fig. 16: tension std due to ripple while the drum turns (friction sweep at constant
    speeds), and while friction holds it (hold), N; raw and on a 10 ms average."""
    with_r, without = s.plant(mass_kg), s.plant(mass_kg, ripple=False)
    ctrl = s.controller.pid_controller()
    sweep = s.scenarios.friction_sweep(60.0)
    n = len(seeds)
    r = simulate([with_r] * n + [without] * n, ctrl, sweep, list(seeds) * 2,
                 signals=["tension_n", "load_accel_m_s2", "load_velocity_m_s", "drum_stuck"],
                 settings=s.simulator)
    d = r["tension_n"][:n] - r["tension_n"][n:]
    accel, speed = r["load_accel_m_s2"][0], r["load_velocity_m_s"][0]
    last_change = np.maximum.accumulate(np.where(accel != 0, np.arange(len(accel)), 0))
    turning = (np.arange(len(accel)) - last_change > 1000) & (np.abs(speed) >= 0.04)
    ts = s.controller.sample_time_s
    avg = moving_average(d, round(0.01 / ts))
    hold = simulate([with_r, without], ctrl, s.scenarios.hold(10.0), [seeds[0]] * 2,
                    signals=["tension_n", "drum_stuck"], settings=s.simulator)
    return {"std_turning_n": float(d[:, turning].std()),
            "std_turning_10ms_n": float(avg[:, turning].std()),
            "stuck_while_turning": float(r["drum_stuck"][:n, turning].mean()),
            "held_effect_n": float(np.abs(hold["tension_n"][0] - hold["tension_n"][1]).max()),
            "held_stuck": float(hold["drum_stuck"][0].mean())}


def rbf_pid_ki_growth(s: PaperSetup, *, dead_zone: bool, only_ki: bool = False,
                      mass_kg: float = 50.0, seeds: tuple = tuple(range(6)),
                      duration_s: float = 20.0) -> dict:
    """Figs. 30, 31: RBF-PID under friction and ripple after the 3 s step.

    All three gains learning, or only k_i (eta_p = eta_d = 0, as Figs. 30 and 31 show
    it). The model-based start net; k_i in continuous units (V/(N m s)); divergence as the
    simulator flags it (tension error past the configured threshold).
    """
    p = s.plant(mass_kg)
    learning = s.controller.rbf_pid
    if not dead_zone:
        learning = dataclasses.replace(learning, dead_zone_n=0.0)
    if only_ki:
        learning = dataclasses.replace(learning, eta_p=0.0, eta_d=0.0)
    ctrl = s.controller.rbf_pid_controller(s.default_net(p), FeedForward.from_motor(p.motor),
                                           learning)
    r = simulate(p, ctrl, s.scenarios.accel_step(duration_s), list(seeds),
                 signals=["tension_n", "reference_n", "ki_v_per_nm_s"], settings=s.simulator)
    ki, t = r["ki_v_per_nm_s"], r.time_s
    return {"diverged_at_s": r.diverged_at_s.tolist(),
            "ki_at_8s": ki[:, np.searchsorted(t, 8.0)].tolist(),
            "ki_max": np.nanmax(ki, axis=1).tolist(),
            "peak_error_n": np.nanmax(np.abs(r.tension_error_n[:, t >= 3.0]), axis=1).tolist()}


def _fmt(values, digits=2) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


def figures(s: PaperSetup) -> list[Figure]:
    """Every row of the reproduction table."""
    p50, p10 = s.rig.at_mass(50.0), s.rig.at_mass(10.0)
    rows = [
        Figure("3.1", "K2 (N/mm)", "0.688", f"{p50.k2_n_per_m / 1e3:.4f}"),
        Figure("3.1", "K1 at 50 kg (N/mm)", "2.506", f"{p50.k1_n_per_m / 1e3:.4f}"),
        Figure("3.1", "K_h at 50 kg / 10 kg (N/rad)", "68.92 / 45",
               f"{p50.buffer_stiffness_n_per_rad:.3f} / {p10.buffer_stiffness_n_per_rad:.3f}"),
        Figure("3.1", "J_h, eta_h", "0.154, 3.846",
               f"{p50.buffer_inertia_kg_m:.4f}, {p50.buffer_damping_n_s_per_rad:.4f}"),
        Figure("3.1", "buffer 50 kg: -(a s^2 + b s + c)/s^2", "1.18, 29.58, 530.1",
               _fmt(-tf_buffer(p50).num, 3)),
    ]
    g0 = tf_torque_over_voltage(p10)
    rows.append(Figure("4.3", "G0 10 kg numerator", "143.9061, 73551, 1789200, 20443000",
                       ", ".join(f"{v:.6g}" for v in g0.num)))
    rows.append(Figure("4.3", "G0 10 kg denominator", "1, 979.4, 272120, 15769000, 15769000",
                       ", ".join(f"{v:.6g}" for v in g0.den)))
    step = reference_step(s)
    rows.append(Figure("3.3", "PID step to 490 N: peak, settle (2 %), steady error",
                       "~540 N, < 1.5 s, 0",
                       f"{step['peak_n']:.1f} N, {step['settle_2pct_s']:.2f} s, "
                       f"{step['steady_error_n']:.1e} N"))
    pid = accel_step_error(s, feedforward=False)
    ff = accel_step_error(s, feedforward=True)
    rows.append(Figure("3.6", "PID, 0.1 m/s^2 step: steady tension error", "~0.8 N",
                       f"{abs(pid['steady_error_n']):.3f} N"))
    rows.append(Figure("4.1", "feed-forward: error after the step / over the 0-3 Hz sweep",
                       "<= 0.01 N / <= 0.01 N",
                       f"{ff['after_jump_n']:.1e} N / {sweep_error(s, feedforward=True):.1e} N"))
    for direction, accel in (("rising", 0.1), ("falling", -0.1)):
        cells = []
        for preload in (-1.0, 0.0, 1.0):
            fr = accel_step_error(s, feedforward=False, friction=True, preload_nm=preload,
                                  accel_m_s2=accel)
            cells.append(f"{fr['peak_n']:.2f} N / {fr['decay_s']:.2f} s")
        rows.append(Figure("3.4", f"friction, load {direction}: deviation / decay "
                           "(preload -1, 0, +1 N m)", "2.4 N / ~1 s", "; ".join(cells)))
    rip = ripple_effect(s)
    rows.append(Figure("3.5", "ripple: tension std, drum turning (raw / 10 ms average)",
                       "~0.3 N more fluctuation",
                       f"{rip['std_turning_n']:.3f} N / {rip['std_turning_10ms_n']:.3f} N"))
    rows.append(Figure("3.5", "ripple while friction holds the drum", "(not stated)",
                       f"{rip['held_effect_n']:.1e} N"))
    for only_ki, dz, paper in ((True, False, "k_i runs away, diverges after ~8 s (Fig. 30)"),
                               (True, True, "bounded (Fig. 31)"),
                               (False, False, "(not shown)"), (False, True, "(not shown)")):
        g = rbf_pid_ki_growth(s, dead_zone=dz, only_ki=only_ki)
        div = [f"{v:.1f}" for v in g["diverged_at_s"] if v == v]
        ki8 = [v for v in g["ki_at_8s"] if v == v]
        rows.append(Figure("4.2.4", f"RBF-PID, {'k_i' if only_ki else 'all gains'} learning, "
                           f"{'with' if dz else 'no'} dead zone, 20 s, 6 seeds", paper,
                           f"diverged in {len(div)}/6 (at {', '.join(div) or '-'} s); k_i at "
                           f"8 s {min(ki8, default=float('nan')):.0f}.."
                           f"{max(ki8, default=float('nan')):.0f}, max "
                           f"{max(g['ki_max']):.0f} V/(N m s)"))
    return rows
