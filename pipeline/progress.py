"""A progress bar on the terminal: one line, redrawn; silent when not a terminal."""

import sys
import time
from typing import TextIO

__all__ = ["Bar"]


class Bar:
    """``stage [#####     ] 12/70  3.1 s  load 10 kg: grid part 2/6``, on ``stream`` (stderr)
    when it is a terminal and not ``quiet``."""

    def __init__(self, stage: str, *, quiet: bool = False, stream: TextIO | None = None,
                 width: int = 24) -> None:
        self.stage, self.stream, self.width = stage, stream or sys.stderr, width
        self.enabled = not quiet and self.stream.isatty()
        self.total = self.count = 0
        self.t0 = time.monotonic()

    def add(self, n: int) -> None:
        self.total += n
        self._draw("")

    def done(self, name: str) -> None:
        self.count += 1
        self._draw(name)

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\r\033[K")
            self.stream.flush()

    def _draw(self, name: str) -> None:
        if not self.enabled:
            return
        filled = self.width * self.count // max(self.total, 1)
        line = (f"{self.stage} [{'#' * filled}{' ' * (self.width - filled)}] "
                f"{self.count}/{self.total} {time.monotonic() - self.t0:6.1f} s  {name}")
        self.stream.write("\r\033[K" + line[:120])
        self.stream.flush()

    def __enter__(self) -> "Bar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
