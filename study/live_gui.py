"""The SUMO side of the live loop: libsumo headless, or TraCI driving sumo-gui for ``--gui``, and
the predicted paths drawn into sumo-gui."""
from __future__ import annotations

import numpy as np


def sumo_api(gui: bool):
    """(API module, its constants, the subscribed vehicle variables): libsumo headless; TraCI
    with sumo-gui for ``--gui`` (libsumo cannot drive the GUI). Both expose the same functions,
    so the loop is one piece of code."""
    if gui:
        import traci as api
        from traci import constants as tc
    else:
        import libsumo as api
        from libsumo import constants as tc
    return api, tc, [tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_ID, tc.VAR_TYPE]


def gui_command(cmd: list[str]) -> list[str]:
    """A headless ``sumo`` command line run in sumo-gui instead, started at once and closed at
    the end."""
    from sumo_scenarios.build import find_binary

    return [find_binary("sumo-gui"), *cmd[1:], "--start", "--quit-on-end"]


class PathDrawer:
    """sumo-gui: each ego's predicted path as a polyline polygon, updated in place; the paths of
    vehicles no longer predicted are removed."""

    def __init__(self, api, site):
        self.api, self.site = api, site
        self.drawn: set[str] = set()
        self.most = 0
        """The most paths shown at once."""

    def draw(self, paths_now: dict[int, np.ndarray]) -> None:
        """``paths_now``: vehicle id -> (F, 2) predicted path, section coordinates, m."""
        keep = set()
        for vid, p in paths_now.items():
            pid = f"pred_{vid}"
            shape = [(float(y) + self.site.origin_x_m, -float(x)) for x, y in p]  # SUMO coordinates
            if pid in self.drawn:
                self.api.polygon.setShape(pid, shape)
            else:
                self.api.polygon.add(pid, shape, (255, 215, 0, 255), fill=False, layer=10, lineWidth=0.3)
            keep.add(pid)
        for pid in self.drawn - keep:
            self.api.polygon.remove(pid)
        self.drawn = keep
        self.most = max(self.most, len(self.drawn))
