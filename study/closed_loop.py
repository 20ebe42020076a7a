"""The closed loop of a live run: vehicles handed to the model and driven along its predicted
paths while SUMO's vehicles react to them (:class:`Driver`), and the report comparing them with
the same vehicles in a SUMO-only run of the same seed (:func:`closed_loop_report`).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from gen.scenes import WindowConfig
from gen.table import FRAME_DT_S

if TYPE_CHECKING:
    from study.live import LiveResult

HAND_BACK_M = 2.0
"""A driven vehicle is handed back to SUMO this far before the section's end, m."""


class Driver:
    """The first ``limit`` vehicles that get a prediction are handed to the model; every 0.1 s step
    each is moved (``vehicle.moveToXY``) along its latest predicted path until
    :data:`HAND_BACK_M` before the section's end."""

    def __init__(self, limit: int, site, window: WindowConfig):
        self.limit, self.site, self.window = limit, site, window
        self.driven: dict[str, int] = {}  # every vehicle handed to the model: SUMO id -> vehicle id
        self.active: set[str] = set()  # those it still drives
        self.paths: dict[str, np.ndarray] = {}  # SUMO id -> (F, 2) latest predicted path, metres
        self.path_frame: dict[str, int] = {}  # SUMO id -> the frame that path was predicted at

    @property
    def wants_paths(self) -> bool:
        """Whether a prediction can change anything: a vehicle may still be handed over, or one is
        being driven."""
        return len(self.driven) < self.limit or bool(self.active)

    def take(self, vids: list[int], sids: list[str], pred: np.ndarray, frame: int) -> None:
        """A prediction at ``frame`` of vehicles ``vids`` (SUMO ids ``sids``), ``pred`` (E, F, 2)
        metres: hand over new vehicles while fewer than ``limit`` are, keep the driven ones' paths.
        Vehicles whose SUMO id starts with ``_`` are never handed over."""
        for e, (vid, sid) in enumerate(zip(vids, sids)):
            if len(self.driven) < self.limit and sid not in self.driven and not sid.startswith("_"):
                self.driven[sid] = vid
                self.active.add(sid)
            if sid in self.active:
                self.paths[sid], self.path_frame[sid] = pred[e], frame

    def step(self, api, res: dict, P: int, frame: int) -> None:
        """Move the driven vehicles for the next 0.1 s step (``res``: this step's subscription
        results, ``P`` the position variable); hand back those near the section's end."""
        for sid in list(self.active):
            if sid not in self.paths or sid not in res:
                continue
            nxt = self._next_point(sid, res[sid][P], frame)
            if nxt is None:
                continue
            local_x, local_y = float(nxt[0]), float(nxt[1])
            if local_y > self.site.section_length_m - HAND_BACK_M:
                self.active.discard(sid)
                continue
            self._move(api, sid, res[sid][P], local_x, local_y)

    def _next_point(self, sid: str, old, frame: int) -> np.ndarray | None:
        """(local x, local y) m on ``sid``'s path at the next 0.1 s step, interpolated between the
        path's 0.2 s points (from the current position before the first); None past its end."""
        p, f0 = self.paths[sid], self.path_frame[sid]
        j = (frame + 1 - f0) / self.window.step - 1  # path index of the next 0.1 s step
        if j >= len(p) - 1:
            return None
        lo = int(np.floor(j))
        if lo < 0:
            cur = np.array([-old[1], old[0] - self.site.origin_x_m])
            return cur + (p[0] - cur) * (j + 1)
        return p[lo] + (p[lo + 1] - p[lo]) * (j - lo)

    def _move(self, api, sid: str, old, local_x: float, local_y: float) -> None:
        """Place ``sid`` at section coordinates (``local_x``, ``local_y``), heading from ``old``."""
        x, y = local_y + self.site.origin_x_m, -local_x  # SUMO coordinates, m
        angle = math.degrees(math.atan2(x - old[0], y - old[1]))
        api.vehicle.moveToXY(sid, "", -1, x, y, angle, 2)


def closed_loop_report(live: "LiveResult", baseline: pd.DataFrame, base_ids: dict[str, int], site) -> dict:
    """Model-driven vehicles against the same vehicles (by SUMO id) in a SUMO-only run."""
    out = {"vehicles": len(live.driven), "collisions": sorted(live.collisions & set(live.driven))}
    rows = {"model": [], "sumo": []}
    drift = []
    for sid, vid in live.driven.items():
        a = live.table[live.table["vehicle_id"] == vid]
        bvid = base_ids.get(sid)
        b = baseline[baseline["vehicle_id"] == bvid] if bvid is not None else baseline.iloc[:0]
        rows["model"].append(a)
        rows["sumo"].append(b)
        j = a.merge(b, on="frame", suffixes=("", "_b"))
        if len(j):
            drift.append(float(np.hypot(j["local_x_m"] - j["local_x_m_b"], j["local_y_m"] - j["local_y_m_b"]).max()))
    road_w = site.lane_width_m * max(len(s.lanes) for s in site.segments)
    for name, parts in rows.items():
        out[name] = _motion_stats(pd.concat(parts) if parts else baseline.iloc[:0], road_w)
    out["max_drift_m"] = {"max": max(drift) if drift else None, "mean_of_max": float(np.mean(drift)) if drift else None}
    return out


def _motion_stats(t: pd.DataFrame, road_w: float) -> dict:
    """Percentiles (p5, p50, p95) of speed, acceleration, jerk and gap over the rows ``t``, and the
    rows off the road (wider than ``road_w`` m); empty for no rows."""
    if not len(t):
        return {}
    stats = {}
    g = t.sort_values(["vehicle_id", "frame"]).groupby("vehicle_id")
    dt = FRAME_DT_S
    v = g["local_y_m"].diff() / dt
    a = v.groupby(t["vehicle_id"]).diff() / dt
    jerk = a.groupby(t["vehicle_id"]).diff() / dt
    for label, s in (("speed_mps", v), ("accel_mps2", a), ("jerk_mps3", jerk), ("gap_m", t["space_headway_m"])):
        s = s.dropna().to_numpy()
        stats[label] = {q: float(np.percentile(s, p)) for q, p in (("p5", 5), ("p50", 50), ("p95", 95))} if len(s) else {}
    stats["off_road_rows"] = int(((t["local_x_m"] < 0) | (t["local_x_m"] > road_w)).sum())
    return stats
