"""The error hierarchy of lowg: one root, subclasses that also refine a builtin."""

__all__ = ["ConfigError", "LowgError", "SimulationError", "shown"]


class LowgError(Exception):
    """Root of every error lowg raises on purpose; the CLI prints it on one line."""

    exit_code = 2


class ConfigError(LowgError, ValueError):
    """A configuration value is missing, of the wrong type or outside its legal range."""


class SimulationError(LowgError, ValueError):
    """A simulation was asked for with inputs that do not fit together."""


def shown(value: object, limit: int = 60) -> str:
    """``value`` as a message quotes it: its repr (newlines and control characters escaped,
    so the message stays one line), cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}..."
