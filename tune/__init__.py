"""Tuning: the ant colony and grid searches, gain schedules over load, export formats."""

from .aco import AcoResult, aco_minimize
from .grid import GridResult, grid_candidates, grid_search
from .objective import Objective
from .rbf_init import excitation, rbf_bounds, rbf_fitness, search_rbf_start

__all__ = [
    "AcoResult",
    "GridResult",
    "Objective",
    "aco_minimize",
    "excitation",
    "grid_candidates",
    "grid_search",
    "rbf_bounds",
    "rbf_fitness",
    "search_rbf_start",
]
