"""Tuning: the ant colony and grid searches, gain schedules over load, export formats."""

from .aco import AcoResult, aco_minimize

__all__ = ["AcoResult", "aco_minimize"]
