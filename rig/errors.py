"""The error hierarchy of lowg: one root, subclasses that also refine a builtin."""

__all__ = ["ConfigError", "LowgError", "SimulationError"]


class LowgError(Exception):
    """Root of every error lowg raises on purpose; the CLI prints it on one line."""

    exit_code = 2


class ConfigError(LowgError, ValueError):
    """A configuration value is missing, of the wrong type or outside its legal range."""


class SimulationError(LowgError, ValueError):
    """A simulation was asked for with inputs that do not fit together."""
