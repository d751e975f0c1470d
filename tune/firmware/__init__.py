"""The controller export: gains.h from gains.json (lowg-gains/2)."""

from .header import gains_header

__all__ = ["gains_header"]
