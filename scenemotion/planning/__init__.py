"""Stage 2: diverse obstacle-free path planning (A* + Neural Mapper, paper §3.3)."""

from scenemotion.planning.astar import DIRECTIONS, GridSearch
from scenemotion.planning.mapper import NeuralMapper, load_mapper, save_mapper
from scenemotion.planning.plan import METHODS, PlannedPath, Planner, plan, region_mask, save_paths

__all__ = ["DIRECTIONS", "GridSearch", "METHODS", "NeuralMapper", "PlannedPath", "Planner", "load_mapper", "plan",
           "region_mask", "save_mapper", "save_paths"]
