"""Trajectory and scene generation: SUMO runs and NGSIM files onto one table, one windowing path.

Second stage of ``sumo_scenarios -> gen -> model -> study``.
"""

from gen.scenes import Scenes, WindowConfig, extract_scenes, load_scenes
from gen.table import COLUMNS, conform

__all__ = ["COLUMNS", "Scenes", "WindowConfig", "conform", "extract_scenes", "load_scenes"]
