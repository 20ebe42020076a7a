"""Trajectory and scene generation: SUMO runs and NGSIM files onto one table, one windowing path.

Second stage of ``sumo_scenarios -> gen -> model -> study``.
"""

from gen.startup import quiet_start

quiet_start()  # before the heavy imports below: a Ctrl-C during them is one line, not a traceback

from gen.scenes import Scenes, WindowConfig, extract_scenes, load_scenes  # noqa: E402
from gen.table import COLUMNS, conform  # noqa: E402

__all__ = ["COLUMNS", "Scenes", "WindowConfig", "conform", "extract_scenes", "load_scenes"]
