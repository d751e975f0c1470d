"""Checks that several test modules make of a lowg command's result (imported by name:
pytest puts this folder on the path of its test modules)."""

import math
import subprocess
from pathlib import Path

import numpy as np

from lowg.rig import simulate

__all__ = ["delay_margin_holds", "grows", "one_line", "proc_stat"]


def proc_stat(pid: int | str) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state, ppid, pgrp, ...); none
    when the process is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def one_line(done: subprocess.CompletedProcess, code: int, start: str) -> None:
    """Exit ``code``, no traceback, stderr one line starting with ``start``."""
    assert done.returncode == code, done.stderr
    assert "Traceback" not in done.stderr
    assert len(done.stderr.splitlines()) == 1, done.stderr
    assert done.stderr.startswith(start), done.stderr


def grows(cfg, plant, ctrl) -> bool:
    """Whether the simulated loop's error grows after the step to m g."""
    r = simulate(plant, ctrl, cfg.scenarios.reference_step(3.0), settings=cfg.simulator)
    e = np.abs(r.tension_error_n[0])
    late, early = np.nanmax(e[-500:]), np.nanmax(e[500:1000])
    return bool(not np.isfinite(late) or late > 10 * early)


def delay_margin_holds(cfg, plant, ctrl, margin_periods: float) -> None:
    """The delay margin against the compiled simulator: with the plant's delay one period
    short of its own plus ``margin_periods`` the step to m g settles, one period past it
    the error grows (delays on the simulator's plant step)."""
    loop, quarter = plant.loop, cfg.simulator.plant_substeps
    for extra, unstable in ((math.floor((margin_periods - 1) * quarter) / quarter, False),
                            (math.ceil((margin_periods + 1) * quarter) / quarter, True)):
        delayed = plant.replace(loop=loop.replace(delay_periods=loop.delay_periods + extra))
        assert grows(cfg, delayed, ctrl) == unstable, (margin_periods, extra)
