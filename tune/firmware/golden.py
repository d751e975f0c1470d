"""Golden vectors: closed-loop runs of a table's controller in lowg's simulator, per sample.

For each row (and halfway between neighbouring rows, for the interpolation), the row's
controller (:func:`tune.export.controller_of_row`, from the table alone) runs on a plant of
that load in the table's loop (delay, sensor lags, drive limit), with the sensors' in-loop
noise: the paper's disturbance (section 4.3: the 0.1 m/s^2 step with the 1 Hz sine and
band-limited noise, two seconds of it after the static stage), the configured
acceleration sweep (0-3 Hz by default; one second at rest, three of sweep) and the step to
m g from zero tension (the voltage limit and its anti-windup at work). A vector holds what
the controller saw (measured tension, measured load acceleration, reference, measured current
and drum angle: an observer's inputs) and what it
computed (voltage, gains), with the load, the start voltage and the sample its gains start
learning at.

The plant side (motor, buffer, friction, ripple, scenarios, sensors) comes from the rig
config; it shapes the inputs only. A run that diverges is an error: such a table is not
one to flash.
"""

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lowg.core.atomic import atomic_write
from lowg.rig import RigConfig, ScenarioConfig, SensorModel, SimSettings, SimulationError, simulate
from lowg.rig.simulator import start_current_a

from ..table import controller_of_row, loop_of, row_at

__all__ = ["INPUTS", "OUTPUTS", "GoldenVector", "golden_vectors", "write_vector"]

INPUTS = ("tension_measured_n", "load_accel_measured_m_s2", "reference_n", "current_measured_a",
          "drum_angle_measured_rad")
OUTPUTS = ("controller_voltage_v", "kp_v_per_nm", "ki_v_per_nm_s", "kd_v_s_per_nm")
DISTURBANCE_S = 2.0  # of the paper's case, after the static stage
SWEEP_S = 3.0  # the sweep's length, after one second at rest
STEP_S = 1.5  # the step to m g


@dataclass(frozen=True, eq=False)
class GoldenVector:
    """One run: ``name`` (e.g. "10kg_paper"), the load, the start voltage (V), the first
    sample whose gains learn (the run's length when they never do), the traces by name."""

    name: str
    mass_kg: float
    start_voltage_v: float
    learning_from_sample: int
    traces: dict[str, np.ndarray]


def _cases(doc: Mapping) -> list[tuple[float, str, str]]:
    """(mass, scenario, name) of every vector: each row in the three scenarios, each
    halfway between two rows in the paper's."""
    masses = [r["mass_kg"] for r in doc["rows"]]
    rows = [(m, sc, f"{m:g}kg_{sc}") for m in masses for sc in ("paper", "sweep", "step")]
    return rows + [((a + b) / 2, "paper", f"{(a + b) / 2:g}kg_halfway_paper")
                   for a, b in itertools.pairwise(masses)]


def golden_vectors(doc: Mapping, rig: RigConfig, scenarios: ScenarioConfig,
                   simulator: SimSettings, sensors: SensorModel | None, seed: int
                   ) -> list[GoldenVector]:
    """The golden vectors of the lowg-gains table ``doc`` (run i seeded ``seed + i``)."""
    rig = dataclasses.replace(rig, loop=loop_of(doc))
    kinds = {"paper": scenarios.paper_validation(scenarios.step_time_s + DISTURBANCE_S),
             "sweep": dataclasses.replace(scenarios, sweep_duration_s=SWEEP_S).sweep(),
             "step": scenarios.reference_step(STEP_S)}
    cases = _cases(doc)
    out: list[GoldenVector | None] = [None] * len(cases)
    for kind, sc in kinds.items():
        which = [i for i, (_, k, _) in enumerate(cases) if k == kind]
        plants = [rig.at_mass(cases[i][0]) for i in which]
        ctrls = [controller_of_row(doc, row_at(doc, cases[i][0])) for i in which]
        r = simulate(plants, ctrls, sc, [seed + i for i in which], sensors=sensors,
                     signals=INPUTS + OUTPUTS, settings=simulator)
        ts = ctrls[0].sample_time_s
        for j, (i, p) in enumerate(zip(which, plants, strict=True)):
            mass, _, name = cases[i]
            if np.isfinite(r.diverged_at_s[j]):
                raise SimulationError(f"golden vector {name}: the table's controller diverged at "
                                      f"{r.diverged_at_s[j]:.3f} s on the configured plant")
            out[i] = GoldenVector(name, mass, p.motor.resistance_ohm * start_current_a(p, sc),
                                  min(round(sc.static_until_s / ts), len(r.time_s)),
                                  {s: r[s][j] for s in INPUTS + OUTPUTS})
    return out  # type: ignore[return-value]


def write_vector(path: Path, v: GoldenVector, header: Sequence[str] = ()) -> None:
    """One vector as CSV: comment lines (``header``, then the load, start voltage and
    learning sample as "# key value"), the column names, a line per sample; numbers in
    Python's shortest round-trip repr, which strtod reads back to the same double."""
    lines = [*(f"# {h}" for h in header), f"# mass_kg {v.mass_kg!r}",
             f"# start_voltage_v {v.start_voltage_v!r}",
             f"# learning_from_sample {v.learning_from_sample}", ",".join(INPUTS + OUTPUTS)]
    cols = np.column_stack([v.traces[s] for s in INPUTS + OUTPUTS]).tolist()
    text = "\n".join(lines + [",".join(map(repr, row)) for row in cols]) + "\n"
    with atomic_write(path) as fh:
        fh.write(text.encode())
