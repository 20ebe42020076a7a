"""Live libsumo runs: a trained checkpoint predicting every vehicle of the section while the
simulation runs, scored as the truth arrives, optionally driving some vehicles (closed loop).

One context subscription (a circle around the section, :func:`section_circle`) reads the section's
vehicles each 0.1 s step; every scene frame (0.2 s) their rows go once through the offline
adapter's core (:func:`gen.sumo_run.adapt_fcd`) into a rolling buffer of the last 3 s. Every
``predict_every_s`` the scenes of every vehicle with a complete history are cut from that buffer
with the offline windowing code (:func:`gen.scenes.scenes_from_columns`, ``require_future=False``)
and predicted in one batched pass of egos only (:meth:`model.base.Predictor.predict_egos`: each
vehicle once, as the ego of its own scene), and each ego's 25 predicted positions wait for the
vehicle to reach them (or leave). The streaming figures are the ego-only, partial-future version
of :mod:`model.metrics`, so they equal an offline evaluation of the recorded run (tested).

With ``drive > 0`` the first ``drive`` vehicles that get a prediction are handed to the model:
every 0.1 s step they are moved (``vehicle.moveToXY``) along the model's latest predicted path,
while SUMO's vehicles react to them, until 2 m before the section's end;
:func:`closed_loop_report` compares them with the same vehicles in a SUMO-only run of the same seed.
"""
from __future__ import annotations

import collections
import dataclasses
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gen.scenes import WINDOW_COLUMNS, Scenes, WindowConfig, extract_scenes, scenes_from_columns
from gen.sumo_run import FRAME_DT_S, IdState, adapt_fcd, adapter_maps, fcd_to_table
from model.metrics import TrajectoryMetrics
from model.train import load_checkpoint, predict
from sumo_scenarios.build import lane_shapes


@dataclass
class LiveConfig:
    """A live run."""

    checkpoint: Path
    location: str = "i80"
    period: str = "congested"
    minutes: float = 5.0
    seed: int = 0
    warmup_s: float | None = None
    predict_every_s: float = 0.2
    drive: int = 0
    overlay_s: float = 60.0
    """Seconds of the run (from the start of recording) kept for the overlay."""
    out: Path = Path("runs/live")
    progress: bool = True
    gui: bool = False


@dataclass
class LiveResult:
    metrics: dict
    rtf: float
    step_latency_ms: list[float]
    section_vehicles: list[int]
    table: pd.DataFrame
    driven: dict[str, int] = field(default_factory=dict)
    collisions: set[str] = field(default_factory=set)
    overlay: dict = field(default_factory=dict)
    gui_paths_drawn: int = 0
    """With ``--gui``: the most predicted paths shown in sumo-gui at once (polygons)."""


def _check_checkpoint(ck: dict, window: WindowConfig) -> None:
    """A checkpoint trained for other windows cannot be used: say so before the run starts."""
    if ck["history"] != window.history or ck["future"] != window.future or abs(ck["dt_s"] - window.dt_s) > 1e-9:
        raise ValueError(
            f"checkpoint was trained on {ck['history']} history + {ck['future']} future frames at "
            f"{ck['dt_s']} s; the live run uses {window.history} + {window.future} at {window.dt_s} s"
        )


class StreamingScore:
    """Predictions waiting for their truth, scored when it arrives (ego agents only).

    Each prediction batch is kept as arrays (vehicle ids, (E, F, 2) positions) under its current
    frame; when a frame's truth arrives every batch still within 5 s is matched in one vectorised
    lookup."""

    def __init__(self, future: int, dt_s: float, step: int):
        self.metrics = TrajectoryMetrics(future, dt_s)
        self.step = step
        self.pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # current frame -> (ids, preds)

    def add(self, vid: np.ndarray, frame: np.ndarray, pred_m: np.ndarray) -> None:
        """vid (E,), current frame (E,) (all the same in the live loop), pred_m (E, F, 2) metres."""
        for c in np.unique(frame):
            sel = frame == c
            order = np.argsort(vid[sel])
            self.pending[int(c)] = (vid[sel][order], pred_m[sel][order])

    def observe(self, vid: np.ndarray, frame: int, x: np.ndarray, y: np.ndarray) -> None:
        F = self.metrics.future
        for c, (ids, pred) in self.pending.items():
            k, r = divmod(frame - c, self.step)
            k -= 1
            if r or not 0 <= k < F or len(ids) == 0:
                continue
            pos = np.searchsorted(ids, vid)
            pos_c = np.minimum(pos, len(ids) - 1)
            hit = ids[pos_c] == vid
            if not hit.any():
                continue
            p = pred[pos_c[hit], k]  # (n, 2)
            d2 = (p[:, 0] - x[hit]) ** 2 + (p[:, 1] - y[hit]) ** 2
            self.metrics.sq[k] += d2.sum()
            self.metrics.err[k] += np.sqrt(d2).sum()
            self.metrics.n[k] += int(hit.sum())

    def expire(self, frame: int) -> None:
        """Forget prediction batches whose 5 s have passed."""
        horizon = self.step * self.metrics.future
        for c in [c for c in self.pending if c + horizon < frame]:
            del self.pending[c]


def _api(gui: bool):
    """libsumo headless; TraCI with sumo-gui for ``--gui`` (libsumo cannot drive the GUI). Both
    expose the same functions, so the loop is one piece of code."""
    if gui:
        import traci as api
        from traci import constants as tc
    else:
        import libsumo as api
        from libsumo import constants as tc
    return api, tc, [tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_ID, tc.VAR_TYPE]


SECTION_POI = "trajadapt_section"


def section_circle(scenario, edges: set[str]) -> tuple[float, float, float]:
    """(x, y, radius) of a circle, in SUMO coordinates, holding every point of the section's lanes
    (``edges``, junction-internal ones included) between its upstream and downstream edge: the
    live loop's one context subscription reads the vehicles inside it, not the whole network's."""
    site = scenario.site
    x_lo, x_hi = site.origin_x_m, site.origin_x_m + site.section_length_m
    pts = []
    for lane_id, xy in lane_shapes(scenario.net_file).items():
        if lane_id.rsplit("_", 1)[0] not in edges:
            continue
        for (x0, y0), (x1, y1) in zip(xy[:-1], xy[1:]):  # clip each straight piece to the section
            lo, hi = max(min(x0, x1), x_lo), min(max(x0, x1), x_hi)
            if lo > hi:
                continue
            for x in (lo, hi):
                f = 0.0 if x1 == x0 else (x - x0) / (x1 - x0)
                pts.append((x, y0 + f * (y1 - y0)))
    if not pts:
        raise ValueError(f"{scenario.net_file}: no lane of the section's edges lies inside the section")
    pts = np.asarray(pts)
    cx, cy = (x_lo + x_hi) / 2, float((pts[:, 1].min() + pts[:, 1].max()) / 2)
    return cx, cy, float(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy).max()) + 1.0


def _draw_paths(api, site, paths_now: dict[int, np.ndarray], drawn: set) -> set:
    """sumo-gui: each ego's predicted path as a polyline polygon (updated in place)."""
    keep = set()
    for vid, p in paths_now.items():
        pid = f"pred_{vid}"
        shape = [(float(y) + site.origin_x_m, -float(x)) for x, y in p]
        if pid in drawn:
            api.polygon.setShape(pid, shape)
        else:
            api.polygon.add(pid, shape, (255, 215, 0, 255), fill=False, layer=10, lineWidth=0.3)
        keep.add(pid)
    for pid in drawn - keep:
        api.polygon.remove(pid)
    return keep


def run_live(cfg: LiveConfig, model=None, norm=None, ck=None) -> LiveResult:
    """Run the scenario with libsumo and the checkpoint's model in the loop."""
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    if model is None:
        model, norm, ck = load_checkpoint(cfg.checkpoint)
    _check_checkpoint(ck, WindowConfig(stride_s=cfg.predict_every_s))  # before building anything
    site = get_site(cfg.location)
    settings = resolve_period(cfg.location, cfg.period)
    if cfg.warmup_s is not None:
        settings = dataclasses.replace(settings, warmup_s=cfg.warmup_s)
    if cfg.minutes <= 0:
        raise ValueError(f"--minutes must be > 0, got {cfg.minutes}")
    with tempfile.TemporaryDirectory() as td:
        scenario = build_scenario(site, settings, cfg.seed, cfg.minutes, Path(td))
        return run_scenario(cfg, scenario, model, norm, ck)


def run_scenario(cfg: LiveConfig, scenario, model, norm, ck) -> LiveResult:
    """The live loop on an already built scenario (any site, tiny ones in tests)."""
    window = WindowConfig(stride_s=cfg.predict_every_s)
    _check_checkpoint(ck, window)
    every = int(round(cfg.predict_every_s / FRAME_DT_S))
    if every < window.step or every % window.step:
        raise ValueError(f"--predict-every must be a multiple of {window.dt_s} s")
    return _loop(cfg, scenario, model, norm, window, every)


def _loop(cfg, scenario, model, norm, window: WindowConfig, every: int) -> LiveResult:
    from gen.sumo_run import sumo_command, write_selection

    libsumo, tc, vars_ = _api(cfg.gui)
    drawn: set = set()
    gui_paths = 0
    site = scenario.site
    warm = scenario.settings.warmup_s
    steps = int(round(scenario.end_s / FRAME_DT_S))
    state = IdState()
    # the rolling buffer: the window columns of the last ``history`` scene frames (5 Hz), each
    # adapted once when it arrives; all 10 Hz rows are kept for the recorded table
    buffer: collections.deque = collections.deque(maxlen=window.history)
    all_fcd: list[tuple[float, list[tuple]]] = []
    score = StreamingScore(window.future, window.dt_s, window.step)
    latencies, counts = [], []
    driven: dict[str, int] = {}  # every vehicle handed to the model: SUMO id -> vehicle id
    active: set[str] = set()  # those it still drives (a vehicle is handed back near the section's end)
    paths: dict[str, np.ndarray] = {}  # SUMO id -> (F, 2) latest predicted path, metres, and its frame
    path_frame: dict[str, int] = {}
    collisions: set[str] = set()
    overlay = {"frames": [], "lane_width_m": site.lane_width_m, "section_length_m": site.section_length_m,
               "lanes": max(len(s.lanes) for s in site.segments), "dt_s": window.dt_s}
    # the offline recorder's FCD keeps the section's edges and junctions only: filter the same way
    edges = write_selection(scenario)
    cx, cy, radius = section_circle(scenario, edges)
    maps = adapter_maps(scenario)
    x_lo, x_hi = site.origin_x_m, site.origin_x_m + site.section_length_m
    cmd = sumo_command(scenario, None, None)
    if cfg.gui:
        from sumo_scenarios.build import find_binary

        cmd = [find_binary("sumo-gui"), *cmd[1:], "--start", "--quit-on-end"]
    libsumo.start(cmd)
    libsumo.poi.add(SECTION_POI, cx, cy, (0, 0, 0, 0))
    libsumo.poi.subscribeContext(SECTION_POI, tc.CMD_GET_VEHICLE_VARIABLE, radius, vars_)
    P, S, A, L, T = vars_
    t_rec = None
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=int(scenario.end_s), unit="sim s", desc="live", leave=False, file=sys.stderr)
    try:
        for k in range(steps):
            libsumo.simulation.step()
            co = libsumo.simulation.getCollidingVehiclesIDList()
            if co:
                collisions.update(co)
            # FCD labels a step's state with the time the step began; label the same way
            t_sim = libsumo.simulation.getTime() - FRAME_DT_S
            if bar is not None and k % 100 == 99:
                bar.update(10)
            if t_sim < warm - 1e-9:
                continue
            if t_rec is None:
                t_rec = time.perf_counter()  # the real-time factor counts the recorded part only
            frame = int(round((t_sim - warm) / FRAME_DT_S))
            res = libsumo.poi.getContextSubscriptionResults(SECTION_POI)
            # plain tuples per step; adapted to arrays only at scene frames
            rows = [(sid, p[0], p[1], d[S], d[A], d[L], d[T]) for sid, d in res.items() for p in (d[P],)
                    if x_lo <= p[0] <= x_hi and d[L].rsplit("_", 1)[0] in edges]
            all_fcd.append((t_sim, rows))
            if active:
                _drive(libsumo, site, res, P, active, paths, path_frame, frame, window)
            if frame % window.step:
                continue
            t0 = time.perf_counter()
            now = _adapt(t_sim, rows, scenario, state, maps)
            buffer.append(now)
            score.observe(now["vehicle_id"], frame, now["local_x_m"].astype(np.float64), now["local_y_m"].astype(np.float64))
            score.expire(frame)
            if frame % every:
                continue
            cols = {c: np.concatenate([b[c] for b in buffer]) for c in WINDOW_COLUMNS}
            scenes = scenes_from_columns(cols, site.name, scenario.settings.period, window, source="sumo",
                                         seed=scenario.seed, site=site, require_future=False,
                                         current_frames=np.array([frame]))
            pred = np.zeros((0, window.future, 2), np.float32)
            if len(scenes):
                pred = predict(model, scenes, norm, egos_only=True)  # (E, F, 2): each vehicle once, as an ego
                egos = scenes.agent_id[:, 0]
                score.add(egos, scenes.frame, pred)
                if len(driven) < cfg.drive or active:
                    for e, vid in enumerate(egos.tolist()):
                        sid = state.sids[vid - 1]
                        if len(driven) < cfg.drive and sid not in driven and not sid.startswith("_"):
                            driven[sid] = vid
                            active.add(sid)
                        if sid in active:
                            paths[sid], path_frame[sid] = pred[e], frame
                if cfg.gui:
                    drawn = _draw_paths(libsumo, site, dict(zip(egos.tolist(), pred)), drawn)
                    gui_paths = max(gui_paths, len(drawn))
            latencies.append(1000 * (time.perf_counter() - t0))
            counts.append(int(len(now["frame"])))
            if frame * FRAME_DT_S <= cfg.overlay_s:
                overlay["frames"].append(_overlay_frame(frame, now, scenes, pred, set(driven.values()), score))
    finally:
        if bar is not None:
            bar.close()
        libsumo.close()
    wall = time.perf_counter() - (t_rec if t_rec is not None else time.perf_counter())
    rtf = (scenario.end_s - warm) / wall if wall > 0 else float("inf")
    if any(rows for _, rows in all_fcd):
        full = fcd_to_table(_fcd_frame(all_fcd), scenario, set(), IdState(dict(state.ids), list(state.sids)))
    else:
        from gen.table import empty_table

        full = empty_table()
    return LiveResult(score.metrics.compute(), rtf, latencies, counts, full, driven, collisions, overlay, gui_paths)


def _adapt(t_sim: float, rows: list[tuple], scenario, state: IdState, maps) -> dict[str, np.ndarray]:
    """One step's rows through the offline adapter's core (:func:`gen.sumo_run.adapt_fcd`)."""
    if rows:
        sid, x, y, v, a, lane, vtype = zip(*rows)
        sid, lane, vtype = (np.array(c, object) for c in (sid, lane, vtype))
        x, y, v, a = (np.array(c, np.float64) for c in (x, y, v, a))
    else:
        sid = lane = vtype = np.zeros(0, object)
        x = y = v = a = np.zeros(0)
    cols = adapt_fcd(np.full(len(x), t_sim), sid, x, y, v, a, lane, vtype, scenario, state=state, maps=maps)
    ok = ~np.isnan(cols["lane_id"])  # every lane of a built network is known; anything else is left out
    if not ok.all():
        cols = {k: c[ok] for k, c in cols.items()}
    cols["lane_id"] = cols["lane_id"].astype(np.int8)
    return cols


def _drive(api, site, res: dict, P: int, active: set, paths: dict, path_frame: dict, frame: int,
           window: WindowConfig) -> None:
    """Move the handed-over vehicles along their latest predicted path for the next 0.1 s step;
    hand them back to SUMO 2 m before the section's end."""
    for sid in list(active):
        if sid not in paths or sid not in res:
            continue
        p, f0 = paths[sid], path_frame[sid]
        j = (frame + 1 - f0) / window.step - 1  # path index of the next 0.1 s step
        if j >= len(p) - 1:
            continue
        lo = int(np.floor(j))
        old = res[sid][P]
        if lo < 0:
            cur = np.array([-old[1], old[0] - site.origin_x_m])
            nxt = cur + (p[0] - cur) * (j + 1)
        else:
            nxt = p[lo] + (p[lo + 1] - p[lo]) * (j - lo)
        local_x, local_y = float(nxt[0]), float(nxt[1])
        if local_y > site.section_length_m - 2.0:
            active.discard(sid)
            continue
        x, y = local_y + site.origin_x_m, -local_x
        angle = math.degrees(math.atan2(x - old[0], y - old[1]))
        api.vehicle.moveToXY(sid, "", -1, x, y, angle, 2)


FCD_COLUMNS = ["timestep_time", "vehicle_id", "vehicle_x", "vehicle_y", "vehicle_speed", "vehicle_acceleration",
               "vehicle_lane", "vehicle_type"]


def _fcd_frame(steps: list[tuple[float, list[tuple]]]) -> pd.DataFrame:
    """Buffered steps as SUMO's FCD columns, for the same adapter the offline recorder uses."""
    return pd.DataFrame([(t, *r) for t, rows in steps for r in rows], columns=FCD_COLUMNS)


def _overlay_frame(frame, now: dict, scenes: Scenes, pred: np.ndarray, driven_ids: set, score) -> dict:
    """One overlay frame: vehicles, each ego's predicted path (1 point per 0.2 s), live figures."""
    veh = [[int(v), round(float(x), 2), round(float(y), 2), round(float(ln), 1), round(float(w), 1), int(v in driven_ids)]
           for v, x, y, ln, w in zip(now["vehicle_id"], now["local_x_m"], now["local_y_m"], now["length_m"], now["width_m"])]
    paths = {str(int(v)): np.round(p, 2).tolist() for v, p in zip(scenes.agent_id[:, 0], pred)} if len(scenes) else {}
    m = score.metrics.compute()
    return {"frame": int(frame), "t": round(frame * FRAME_DT_S, 1), "vehicles": veh, "paths": paths,
            "rmse": {k: (None if not np.isfinite(v) else round(v, 3)) for k, v in m["rmse"].items()},
            "ade": None if not np.isfinite(m["ade"]) else round(m["ade"], 3)}


def offline_metrics(table: pd.DataFrame, frames: np.ndarray, model, norm, site, window: WindowConfig) -> dict:
    """The offline evaluation a live run's streaming figures equal: the same scenes (complete
    history, partial futures) at the same current frames, ego agents only."""
    sc = extract_scenes(table, window, site=site, require_future=False, current_frames=frames)
    m = TrajectoryMetrics(window.future, window.dt_s)
    if len(sc):
        pred = predict(model, sc, norm, egos_only=True)  # (S, F, 2) m
        m.update(pred, sc.fut_pos[:, 0], sc.fut_mask[:, 0])
    return m.compute()


def closed_loop_report(live: LiveResult, baseline: pd.DataFrame, base_ids: dict[str, int], site) -> dict:
    """Model-driven vehicles against the same vehicles (by SUMO id) in a SUMO-only run."""
    out = {"vehicles": len(live.driven), "collisions": sorted(live.collisions & set(live.driven))}
    rows = {"model": [], "sumo": []}
    road_w = site.lane_width_m * max(len(s.lanes) for s in site.segments)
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
    for name, parts in rows.items():
        t = pd.concat(parts) if parts else baseline.iloc[:0]
        stats = {}
        if len(t):
            g = t.sort_values(["vehicle_id", "frame"]).groupby("vehicle_id")
            dt = FRAME_DT_S
            v = g["local_y_m"].diff() / dt
            a = v.groupby(t["vehicle_id"]).diff() / dt
            jerk = a.groupby(t["vehicle_id"]).diff() / dt
            for label, s in (("speed_mps", v), ("accel_mps2", a), ("jerk_mps3", jerk), ("gap_m", t["space_headway_m"])):
                s = s.dropna().to_numpy()
                stats[label] = {q: float(np.percentile(s, p)) for q, p in (("p5", 5), ("p50", 50), ("p95", 95))} if len(s) else {}
            stats["off_road_rows"] = int(((t["local_x_m"] < 0) | (t["local_x_m"] > road_w)).sum())
        out[name] = stats
    out["max_drift_m"] = {"max": max(drift) if drift else None, "mean_of_max": float(np.mean(drift)) if drift else None}
    return out


def write_outputs(res: LiveResult, out: Path, extra: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    from study.overlay import write_gif, write_html

    summary = {"metrics": res.metrics, "real_time_factor": res.rtf,
               "step_latency_ms": {"p50": float(np.percentile(res.step_latency_ms, 50)) if res.step_latency_ms else None,
                                   "p95": float(np.percentile(res.step_latency_ms, 95)) if res.step_latency_ms else None},
               "mean_section_vehicles": float(np.mean(res.section_vehicles)) if res.section_vehicles else 0.0,
               **extra}
    (out / "live.json").write_text(json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n")
    write_html(res.overlay, summary, out / "overlay.html")
    write_gif(res.overlay, out / "overlay.gif")
