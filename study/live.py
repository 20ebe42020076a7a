"""Live libsumo runs: a trained checkpoint predicting every vehicle of the section while the
simulation runs, scored as the truth arrives, optionally driving some vehicles (closed loop).

One context subscription (a circle around the section, :func:`section_circle`) reads the section's
vehicles each 0.1 s step; every scene frame (0.2 s) their rows go once through the offline
adapter's core (:func:`gen.sumo_run.adapt_fcd`) into a rolling buffer of the last 3 s. Every
``predict_every_s`` the scenes of every vehicle with a complete history are cut from that buffer
with the offline windowing code (:func:`gen.scenes.scenes_from_columns`, ``require_future=False``)
and predicted in one batched pass of egos only (:meth:`model.base.Predictor.predict_egos`: each
vehicle once, as the ego of its own scene), and each ego's 25 predicted positions wait for the
vehicle to reach them (or leave): :mod:`study.streaming`, whose figures equal an offline
evaluation of the recorded run (tested).

With ``drive > 0`` the first ``drive`` vehicles that get a prediction are handed to the model
(:mod:`study.closed_loop`) while SUMO's vehicles react to them; :func:`closed_loop_report`
compares them with the same vehicles in a SUMO-only run of the same seed. ``--gui`` runs sumo-gui
through TraCI and draws the predicted paths (:mod:`study.live_gui`); :mod:`study.live_output`
writes the overlay and ``live.json``.

This module is the run and its loop: :func:`run_live` builds the scenario, :func:`run_scenario`
checks the checkpoint and runs :class:`_LiveLoop` on it.
"""
from __future__ import annotations

import collections
import dataclasses
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gen.scenes import WINDOW_COLUMNS, Scenes, WindowConfig, scenes_from_columns
from gen.sumo_run import FRAME_DT_S, IdState, adapt_fcd, adapter_maps, fcd_to_table
from model.checkpoint import Checkpoint, load_checkpoint
from model.const_vel import ConstantVelocity
from model.evaluate import predict
from model.metrics import MetricsResult
from study.closed_loop import Driver, closed_loop_report
from study.live_gui import PathDrawer, gui_command, sumo_api
from study.live_output import new_overlay, overlay_frame, write_outputs
from study.streaming import StreamingScore, offline_metrics
from sumo_scenarios.build import lane_shapes

__all__ = ["LiveConfig", "LiveResult", "StreamingScore", "closed_loop_report", "offline_metrics", "run_live",
           "run_scenario", "section_circle", "write_outputs"]


@dataclass
class LiveConfig:
    """A live run."""

    checkpoint: Path | None = None
    """The trained model (a trajadapt checkpoint); none: the model shipped for the site
    (:mod:`study.shipped`)."""
    location: str = "i80"
    """Site: ``i80`` or ``us101``."""
    period: str = "congested"
    """NGSIM period or alias ``congested``/``uncongested``."""
    minutes: float = 5.0
    """Recorded minutes after warm-up."""
    seed: int = 0
    """SUMO seed."""
    warmup_s: float | None = None
    """Simulated seconds before recording (None: the period's own warm-up)."""
    predict_every_s: float = 0.2
    """Seconds between predictions, a multiple of the scene frame (0.2 s)."""
    drive: int = 0
    """Vehicles handed to the model (closed loop); 0: none."""
    overlay_s: float = 60.0
    """Seconds of the run (from the start of recording) kept for the overlay."""
    out: Path = Path("runs/live")
    """Output directory."""
    progress: bool = True
    """Show a progress bar (display only)."""
    gui: bool = False
    """Run in sumo-gui through TraCI, drawing the predicted paths."""


@dataclass
class LiveResult:
    metrics: MetricsResult
    """The streaming figures (ego agents, partial futures)."""
    cv_metrics: MetricsResult
    """Constant velocity's streaming figures on the same egos at the same frames: the floor the
    model's are read against."""
    rtf: float
    """Real-time factor of the recorded part: simulated seconds per wall second."""
    step_latency_ms: list[float]
    """Wall time of each prediction frame (adapt, cut scenes, predict, score), ms."""
    section_vehicles: list[int]
    """Vehicles in the section at each prediction frame."""
    table: pd.DataFrame
    """The recorded run as the canonical table (the offline recorder's adapter)."""
    driven: dict[str, int] = field(default_factory=dict)
    """Vehicles handed to the model: SUMO id -> vehicle id."""
    collisions: set[str] = field(default_factory=set)
    """SUMO ids of the vehicles SUMO reported in a collision."""
    overlay: dict = field(default_factory=dict)
    """The overlay's data (:mod:`study.live_output`)."""
    gui_paths_drawn: int = 0
    """With ``--gui``: the most predicted paths shown in sumo-gui at once (polygons)."""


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


def _check_window(ck: Checkpoint, window: WindowConfig) -> None:
    """A checkpoint trained for other windows cannot be used: say so before the run starts."""
    ck.check_window(window.history, window.future, window.dt_s)


def run_live(cfg: LiveConfig, model=None, norm=None, ck: Checkpoint | None = None) -> LiveResult:
    """Run the scenario with libsumo and the checkpoint's model in the loop."""
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    if model is None:
        model, norm, ck = load_checkpoint(cfg.checkpoint)
    _check_window(ck, WindowConfig(stride_s=cfg.predict_every_s))  # before building anything
    site = get_site(cfg.location)
    settings = resolve_period(cfg.location, cfg.period)
    if cfg.warmup_s is not None:
        settings = dataclasses.replace(settings, warmup_s=cfg.warmup_s)
    if cfg.minutes <= 0:
        raise ValueError(f"--minutes must be > 0, got {cfg.minutes}")
    with tempfile.TemporaryDirectory() as td:
        scenario = build_scenario(site, settings, cfg.seed, cfg.minutes, Path(td))
        return run_scenario(cfg, scenario, model, norm, ck)


def run_scenario(cfg: LiveConfig, scenario, model, norm, ck: Checkpoint) -> LiveResult:
    """The live loop on an already built scenario (any site, tiny ones in tests)."""
    window = WindowConfig(stride_s=cfg.predict_every_s)
    _check_window(ck, window)
    every = int(round(cfg.predict_every_s / FRAME_DT_S))
    if every < window.step or every % window.step:
        raise ValueError(f"--predict-every must be a multiple of {window.dt_s} s")
    return _LiveLoop(cfg, scenario, model, norm, window, every).run()


class _LiveLoop:
    """One live run's state and steps. Frames count 0.1 s steps from the end of warm-up; every
    ``window.step`` of them is a scene frame, every ``every`` a prediction frame."""

    def __init__(self, cfg: LiveConfig, scenario, model, norm, window: WindowConfig, every: int):
        from gen.sumo_run import write_selection

        self.cfg, self.scenario, self.model, self.norm, self.window, self.every = cfg, scenario, model, norm, window, every
        self.site = site = scenario.site
        self.warm = scenario.settings.warmup_s
        self.state = IdState()
        # the rolling buffer: the window columns of the last ``history`` scene frames (5 Hz), each
        # adapted once when it arrives; all 10 Hz rows are kept for the recorded table
        self.buffer: collections.deque = collections.deque(maxlen=window.history)
        self.all_fcd: list[tuple[float, list[tuple]]] = []
        self.score = StreamingScore(window.future, window.dt_s, window.step)
        self.cv, self.cv_score = ConstantVelocity(future=window.future), StreamingScore(window.future, window.dt_s, window.step)
        self.driver = Driver(cfg.drive, site, window)
        self.latencies: list[float] = []
        self.counts: list[int] = []
        self.collisions: set[str] = set()
        self.overlay = new_overlay(site, window)
        # the offline recorder's FCD keeps the section's edges and junctions only: filter the same way
        self.edges = write_selection(scenario)
        self.maps = adapter_maps(scenario)
        self.x_lo, self.x_hi = site.origin_x_m, site.origin_x_m + site.section_length_m
        self.api, self.tc, self.vars = sumo_api(cfg.gui)
        self.drawer = PathDrawer(self.api, site) if cfg.gui else None
        self.t_rec: float | None = None  # wall clock at the first recorded step

    def run(self) -> LiveResult:
        self._start()
        bar = self._progress_bar()
        try:
            for k in range(int(round(self.scenario.end_s / FRAME_DT_S))):
                self._step()
                if bar is not None and k % 100 == 99:
                    bar.update(10)
        finally:
            if bar is not None:
                bar.close()
            self.api.close()
        return self._result()

    def _start(self) -> None:
        """Start SUMO and subscribe to the vehicles around the section."""
        from gen.sumo_run import sumo_command

        cmd = sumo_command(self.scenario, None, None)
        if self.cfg.gui:
            cmd = gui_command(cmd)
        cx, cy, radius = section_circle(self.scenario, self.edges)
        self.api.start(cmd)
        self.api.poi.add(SECTION_POI, cx, cy, (0, 0, 0, 0))
        self.api.poi.subscribeContext(SECTION_POI, self.tc.CMD_GET_VEHICLE_VARIABLE, radius, self.vars)

    def _progress_bar(self):
        if not self.cfg.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=int(self.scenario.end_s), unit="sim s", desc="live", leave=False, file=sys.stderr)

    def _step(self) -> None:
        """One 0.1 s simulation step: record the section's rows, drive, and at scene frames
        adapt, score and (at prediction frames) predict."""
        api = self.api
        api.simulation.step()
        co = api.simulation.getCollidingVehiclesIDList()
        if co:
            self.collisions.update(co)
        # FCD labels a step's state with the time the step began; label the same way
        t_sim = api.simulation.getTime() - FRAME_DT_S
        if t_sim < self.warm - 1e-9:
            return
        if self.t_rec is None:
            self.t_rec = time.perf_counter()  # the real-time factor counts the recorded part only
        frame = int(round((t_sim - self.warm) / FRAME_DT_S))
        res = api.poi.getContextSubscriptionResults(SECTION_POI)
        rows = self._section_rows(res)
        self.all_fcd.append((t_sim, rows))
        if self.driver.active:
            self.driver.step(api, res, self.vars[0], frame)
        if frame % self.window.step == 0:
            self._scene_frame(t_sim, frame, rows)

    def _section_rows(self, res: dict) -> list[tuple]:
        """This step's vehicles inside the section, on its edges, as plain tuples
        (SUMO id, x, y, speed, acceleration, lane, type); adapted to arrays only at scene frames."""
        P, S, A, L, T = self.vars
        return [(sid, p[0], p[1], d[S], d[A], d[L], d[T]) for sid, d in res.items() for p in (d[P],)
                if self.x_lo <= p[0] <= self.x_hi and d[L].rsplit("_", 1)[0] in self.edges]

    def _scene_frame(self, t_sim: float, frame: int, rows: list[tuple]) -> None:
        """Adapt the rows into the buffer, score the predictions they complete, and predict at
        prediction frames."""
        t0 = time.perf_counter()
        now = _adapt(t_sim, rows, self.scenario, self.state, self.maps)
        self.buffer.append(now)
        x, y = now["local_x_m"].astype(np.float64), now["local_y_m"].astype(np.float64)
        for score in (self.score, self.cv_score):
            score.observe(now["vehicle_id"], frame, x, y)
            score.expire(frame)
        if frame % self.every:
            return
        scenes, pred = self._predict(frame)
        self.latencies.append(1000 * (time.perf_counter() - t0))
        self.counts.append(int(len(now["frame"])))
        if frame * FRAME_DT_S <= self.cfg.overlay_s:
            self.overlay["frames"].append(overlay_frame(frame, now, scenes, pred, set(self.driver.driven.values()),
                                                        self.score.result(), self.cv_score.result()))

    def _predict(self, frame: int) -> tuple[Scenes, np.ndarray]:
        """The scenes of every vehicle with a complete history in the buffer, and their egos'
        predicted paths (E, F, 2) m, handed to the scorer, the driver and the GUI."""
        w = self.window
        cols = {c: np.concatenate([b[c] for b in self.buffer]) for c in WINDOW_COLUMNS}
        scenes = scenes_from_columns(cols, self.site.name, self.scenario.settings.period, w, source="sumo",
                                     seed=self.scenario.seed, site=self.site, require_future=False,
                                     current_frames=np.array([frame]))
        if not len(scenes):
            return scenes, np.zeros((0, w.future, 2), np.float32)
        pred = predict(self.model, scenes, self.norm, egos_only=True)  # (E, F, 2): each vehicle once, as an ego
        egos = scenes.agent_id[:, 0]
        self.score.add(egos, scenes.frame, pred)
        self.cv_score.add(egos, scenes.frame, predict(self.cv, scenes, self.norm, egos_only=True))
        if self.driver.wants_paths:
            vids = egos.tolist()
            self.driver.take(vids, [self.state.sids[v - 1] for v in vids], pred, frame)
        if self.drawer is not None:
            self.drawer.draw(dict(zip(egos.tolist(), pred)))
        return scenes, pred

    def _result(self) -> LiveResult:
        warm, end = self.warm, self.scenario.end_s
        wall = time.perf_counter() - (self.t_rec if self.t_rec is not None else time.perf_counter())
        rtf = (end - warm) / wall if wall > 0 else float("inf")
        if any(rows for _, rows in self.all_fcd):
            state = IdState(dict(self.state.ids), list(self.state.sids))
            full = fcd_to_table(_fcd_frame(self.all_fcd), self.scenario, set(), state)
        else:
            from gen.table import empty_table

            full = empty_table()
        return LiveResult(self.score.result(), self.cv_score.result(), rtf, self.latencies, self.counts, full, self.driver.driven,
                          self.collisions, self.overlay, self.drawer.most if self.drawer is not None else 0)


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


FCD_COLUMNS = ["timestep_time", "vehicle_id", "vehicle_x", "vehicle_y", "vehicle_speed", "vehicle_acceleration",
               "vehicle_lane", "vehicle_type"]


def _fcd_frame(steps: list[tuple[float, list[tuple]]]) -> pd.DataFrame:
    """Buffered steps as SUMO's FCD columns, for the same adapter the offline recorder uses."""
    return pd.DataFrame([(t, *r) for t, rows in steps for r in rows], columns=FCD_COLUMNS)
