"""Tuning: the ant colony and grid searches, gain schedules over load, export formats."""

from .aco import AcoResult, aco_minimize
from .grid import GridPoint, finalists, grid_points, learned_bounds, score_candidates
from .objective import Objective
from .rbf_init import excitation, rbf_bounds, rbf_fitness, search_rbf_start

__all__ = [
    "AcoResult",
    "GridPoint",
    "Objective",
    "aco_minimize",
    "excitation",
    "finalists",
    "grid_points",
    "learned_bounds",
    "rbf_bounds",
    "rbf_fitness",
    "score_candidates",
    "search_rbf_start",
]
