"""Expert trajectories: the paper's strategy, its two ablations and an exact optimum."""

from aod_lerobot.expert.generate import ExpertReport, generate
from aod_lerobot.expert.strategies import STRATEGIES, ExpertPlanner, StrategyFailed, path_cost
from aod_lerobot.expert.trajectory import Trajectory, TrajectoryFileError, read_trajectories, write_trajectories

__all__ = [
    "STRATEGIES", "ExpertPlanner", "ExpertReport", "StrategyFailed", "Trajectory", "TrajectoryFileError",
    "generate", "path_cost", "read_trajectories", "write_trajectories",
]  # fmt: skip
