"""Progress on the terminal, drawn by tqdm: a bar of a stage's tasks (a rig's tuning), a
bar of a fleet's rigs with the time left, and lines written above the bars. Bars are drawn
on stderr when it is a terminal and not ``quiet``; lines go to stdout unless ``quiet``."""

import sys
import time
from typing import TextIO

from tqdm import tqdm

__all__ = ["FleetBar", "TaskBar", "above_bars", "say", "warn"]


class TaskBar(tqdm):
    """``B-7 tune: 40%|████      | 28/70 [00:12<00:18, load 10 kg: grid part 2/6]``: the
    tasks of a stage as :class:`tune.parallel.Progress` tells them (``position``: its line
    among the bars, one per rig side by side)."""

    def __init__(self, label: str, *, quiet: bool = False, stream: TextIO | None = None,
                 position: int = 0) -> None:
        super().__init__(desc=label, total=0, file=stream or sys.stderr, position=position,
                         leave=False, disable=True if quiet else None, mininterval=0,
                         bar_format="{desc}: {percentage:3.0f}%|{bar:20}| {n}/{total} "
                                    "[{elapsed}<{remaining}{postfix}]")

    def add(self, n: int) -> None:
        self.total += n
        self.refresh()

    def done(self, name: str) -> None:
        self.set_postfix_str(name, refresh=False)
        self.update(1)


class FleetBar(tqdm):
    """``fleet: 3/20 rigs [02:10<08:40]``: the rigs whose night has ended, and the time
    left at the rate so far; off the terminal, a line per rig says the same."""

    def __init__(self, rigs: int, *, quiet: bool = False) -> None:
        super().__init__(desc="fleet", total=rigs, unit="rig", file=sys.stderr, position=0,
                         leave=False, disable=True if quiet else None, mininterval=0,
                         bar_format="{desc}: {n}/{total} rigs [{elapsed}<{remaining}]")
        self.quiet, self.t0, self.ended = quiet, time.monotonic(), 0

    def rig_ended(self, rig_id: str) -> None:
        self.ended += 1
        self.update(1)
        if self.disable and not self.quiet:
            spent = time.monotonic() - self.t0
            left = spent / self.ended * (self.total - self.ended)
            say(f"lowg nightly: {self.ended}/{self.total} rigs done ({rig_id} last), "
                f"{spent:.1f} s so far, about {left:.1f} s left")


def say(line: str, *, quiet: bool = False) -> None:
    """A line on stdout, above any bar being drawn."""
    if not quiet:
        tqdm.write(line, file=sys.stdout)
        sys.stdout.flush()


def warn(line: str) -> None:
    """``lowg: warning: line`` on stderr, above any bar being drawn."""
    tqdm.write(f"lowg: warning: {line}", file=sys.stderr)
    sys.stderr.flush()


def above_bars():
    """A block whose prints go above the bars (cleared, then drawn again after it)."""
    return tqdm.external_write_mode()
