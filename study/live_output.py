"""What a live run writes: the overlay's data (a header and one frame per prediction), and
``live.json``, ``overlay.html`` and ``overlay.gif`` in its output directory, each written under a
temporary name and renamed."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gen.output import write_json, written_in_order
from gen.scenes import Scenes, WindowConfig
from gen.table import FRAME_DT_S
from model.metrics import MetricsResult

if TYPE_CHECKING:
    from study.live import LiveResult


def new_overlay(site, window: WindowConfig) -> dict:
    """The overlay's header: the section's geometry and the scene frames' time step; frames are
    appended by :func:`overlay_frame`."""
    return {"frames": [], "lane_width_m": site.lane_width_m, "section_length_m": site.section_length_m,
            "lanes": max(len(s.lanes) for s in site.segments), "dt_s": window.dt_s}


def overlay_frame(frame: int, now: dict, scenes: Scenes, pred: np.ndarray, driven_ids: set,
                  metrics: MetricsResult, cv: MetricsResult) -> dict:
    """One overlay frame: vehicles, each ego's predicted path (1 point per 0.2 s), live figures of
    the model and of constant velocity (``cv``)."""
    veh = [[int(v), round(float(x), 2), round(float(y), 2), round(float(ln), 1), round(float(w), 1), int(v in driven_ids)]
           for v, x, y, ln, w in zip(now["vehicle_id"], now["local_x_m"], now["local_y_m"], now["length_m"], now["width_m"])]
    paths = {str(int(v)): np.round(p, 2).tolist() for v, p in zip(scenes.agent_id[:, 0], pred)} if len(scenes) else {}
    return {"frame": int(frame), "t": round(frame * FRAME_DT_S, 1), "vehicles": veh, "paths": paths,
            **_figures(metrics), **{"cv_" + k: v for k, v in _figures(cv).items()}}


def _figures(m: MetricsResult) -> dict:
    """A frame's live figures: RMSE per horizon and ADE so far, m (None before any is scored)."""
    return {"rmse": {k: (None if not np.isfinite(v) else round(v, 3)) for k, v in m.rmse.items()},
            "ade": None if not np.isfinite(m.ade) else round(m.ade, 3)}


def summary(res: "LiveResult", extra: dict) -> dict:
    """``live.json``'s contents: the figures, the real-time factor, step latency and section load,
    and the caller's ``extra``."""
    lat = res.step_latency_ms
    return {"metrics": res.metrics.to_dict(), "constant_velocity": res.cv_metrics.to_dict(), "real_time_factor": res.rtf,
            "step_latency_ms": {"p50": float(np.percentile(lat, 50)) if lat else None,
                                "p95": float(np.percentile(lat, 95)) if lat else None},
            "mean_section_vehicles": float(np.mean(res.section_vehicles)) if res.section_vehicles else 0.0,
            **extra}


LIVE_FILES = ("live.json", "overlay.html", "overlay.gif")
"""What a live run writes into its ``--out`` (recorded in the directory's ledger,
:func:`gen.output.note`)."""


def write_outputs(res: "LiveResult", out: Path, extra: dict) -> None:
    """``live.json``, ``overlay.html`` and ``overlay.gif`` into ``out``: all three under
    temporary names first, then renamed (:func:`gen.output.written_in_order`), so an interrupt
    leaves the earlier set or the new one, never a new ``live.json`` beside an old overlay."""
    from study.overlay import write_gif, write_html

    out.mkdir(parents=True, exist_ok=True)
    s = summary(res, extra)
    with written_in_order([out / f for f in LIVE_FILES], "study live") as tmp:
        write_json(tmp[out / "live.json"], s)
        write_html(res.overlay, s, tmp[out / "overlay.html"])
        write_gif(res.overlay, tmp[out / "overlay.gif"])
