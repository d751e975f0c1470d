"""The controller families a gain table may hold (``controller.family``), each said once.

A family is the paper's RBF-PID with feed-forward (``rbf_pid``: the default, the law of
``lowg reproduce`` and of a lowg-gains/2 table) and at most one part beyond it, whose own
module holds all the simulator and the margins need of it: its settings, its design on the
identified model, its packing and its law in the kernel, its linear model in the margins'
loop, its columns (rig/observer.py for the disturbance observer). Its C is one file of the
reference controller (``tune/firmware/c/lowg_<part>.c``, switched on by its macro). Here,
one :class:`Family` says what the table, its reader, gains.h, the tuner and the report need
of it; nothing else names a family (docs/architecture.md, "A controller family").
"""

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from lowg.core.errors import shown
from lowg.rig import LoopParams
from lowg.rig import observer as obs
from lowg.rig.margins import LoopModel
from lowg.rig.observer import ObserverMatrices

from .grid import GridPoint, grid_points, observer_colony_points, observer_points

__all__ = ["FAMILIES", "FAMILY", "OBSERVER", "PAPER", "Family"]

# A family's candidates on one load: (its nominal loop, the load's tuning inputs,
# tune.run._Load) -> points.
Grid = Callable[[LoopModel, object], Sequence[GridPoint]]


@dataclass(frozen=True)
class Family:
    """One controller family: its name, what it is, and its part beyond the paper's law as
    a table holds it. ``columns``: the part's row columns (name -> unit); ``part_of_row``:
    the part of a row (its columns and the table's ``controller`` constants);
    ``row_of_part``: the part as columns; ``constants``: its keys in the table's
    ``controller`` for a loop; ``wrong_constants``: what is wrong with them in a table
    (None: nothing); ``grid``: its tuner's points on a load; ``learns``: whether its rows
    may learn (the colony's start net and the schedule's smoothing over load are for
    those); ``model_based``: its controller carries a model of the plant (it is also judged
    on the stress set's model-error suite, rig.stress); ``c_macro``: the gains.h
    switch of its C, 1 in its tables and 0 in the others; ``c_constants``: its integer
    ``controller`` constants as gains.h macros (``LOWG_<KEY>``, 0 in other tables), with
    their notes; ``c_scalars``: its scalar columns in the C row with their notes;
    ``c_arrays``: its matrices in the C row (prefix, rows, columns, note), each element a
    column ``<prefix>_<row>_<column>``;
    ``rule``: the table's rule of it, under the part's name ``part``; ``plotted``: its
    columns the report draws over load."""

    name: str
    summary: str
    grid: Grid
    part: str | None = None
    learns: bool = True
    model_based: bool = False
    columns: Mapping[str, str] = field(default_factory=dict)
    part_of_row: Callable[[Mapping[str, float], Mapping], ObserverMatrices | None] = (
        lambda row, constants: None)
    row_of_part: Callable[[ObserverMatrices], dict[str, float]] = lambda part: {}
    constants: Callable[[LoopParams], dict] = lambda loop: {}
    wrong_constants: Callable[[Mapping, Mapping], str | None] = lambda ctrl, loop: None
    c_macro: str | None = None
    c_constants: Mapping[str, str] = field(default_factory=dict)
    c_scalars: Mapping[str, str] = field(default_factory=dict)
    c_arrays: tuple[tuple[str, int, int, str], ...] = ()
    rule: str | None = None
    plotted: tuple[str, ...] = ()


def _paper_grid(model: LoopModel, load) -> list[GridPoint]:
    return grid_points(model, load.controller, load.s.axes(), load.limits)


def _observer_grid(model: LoopModel, load) -> list[GridPoint]:
    """The grid's points, or the colony's over the same span ([tune] observer_search)."""
    s = load.s
    args = (model, load.plant, load.controller, s.axes(), load.limits, load.sensors,
            load.stress_plants())
    if s.observer_search == "grid":
        return observer_points(*args)
    rng, _ = load.draws()
    return observer_colony_points(*args, load.colony_score, n_ants=s.observer_aco_ants,
                                  n_iter=s.observer_aco_iterations, rng=rng)


def _observer_constants(loop: LoopParams) -> dict:
    return {"observer_delay_periods": obs.whole_delay_periods(loop.delay_periods)}


def _wrong_observer_constants(ctrl: Mapping, loop: Mapping) -> str | None:
    n = ctrl.get("observer_delay_periods")
    if (isinstance(n, int) and not isinstance(n, bool)
            and n == obs.whole_delay_periods(loop["delay_periods"])):
        return None
    return (f"controller.observer_delay_periods {shown(n)} is not the whole periods of "
            f"loop.delay_periods {loop['delay_periods']:g}")


PAPER = Family("rbf_pid", "the paper's RBF-PID with feed-forward", _paper_grid)
OBSERVER = Family(
    "rbf_pid_observer",
    "a PID with feed-forward and a disturbance observer's compensation (docs/model.md)",
    _observer_grid, part="observer", learns=False, model_based=True, columns=obs.COLUMNS,
    part_of_row=lambda row, c: obs.from_columns(row, c["observer_delay_periods"]),
    row_of_part=obs.to_columns, constants=_observer_constants,
    wrong_constants=_wrong_observer_constants, c_macro="LOWG_OBSERVER",
    c_constants={"observer_delay_periods": "whole periods of delay in the observer's model"},
    c_scalars={"obs_gain": "the observer's compensation gain k_dob",
               "obs_current_lead": "its lead on the current's rise c_L",
               "obs_volt_per_nm": "R/K_T, the voltage per N m of compensated torque"},
    c_arrays=tuple((prefix, n, m, note) for (prefix, n, m), note in zip(
        obs.MATRICES.values(),
        ("A, the observer's model per period", "its voltage inputs",
         "its known inputs a_m, -r F_ref", "its measurements",
         "their feedthrough of a_m, -r F_ref", "the filter gain K", "Z0, the state at rest"),
        strict=True)),
    rule="rbf_pid_observer: a disturbance observer (obs_ columns, "
         "controller.observer_delay_periods) estimates a lumped drum torque from the measured "
         "tension, current and drum angle, and its compensation is added to the voltage "
         "outside the integrator (docs/controller.md); its matrices are interpolated as "
         "every column",
    plotted=("obs_gain", "obs_current_lead"))

FAMILY: dict[str, Family] = {f.name: f for f in (PAPER, OBSERVER)}
FAMILIES = tuple(FAMILY)  # the names; the first is the paper's (a lowg-gains/2 table's)
