"""Scenes: the one windowing path from a trajectory table to prediction windows, and the scene type.

A scene is the paper's input unit: an 8 s window (3 s history + 5 s future at 5 Hz, so 15 + 25
frames) centred on an ego vehicle, holding every vehicle within ``radius_m`` along the road in the
ego's lane and the lanes beside it at the current frame (the last history frame). Vehicles that
enter or leave the section inside the window are kept with a per-frame mask. The same code
windows simulated and real tables, offline and live.

:class:`Scenes` is the contract between ``gen``, ``model``, ``study`` and the live loop; it saves to
and loads from one ``.npz`` file (written with fixed zip timestamps, so the same scenes give the
same bytes).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pandas as pd

from gen.output import write_npz
from gen.table import FRAME_DT_S
from sumo_scenarios.sites import SiteSpec, get_site


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut from a table. Times are in seconds and converted to frames in one place."""

    history_s: float = 3.0
    """Observed history, s (the current frame is its last)."""
    future_s: float = 5.0
    """Predicted horizon, s."""
    dt_s: float = 0.2
    """Time step of the scenes, s (0.2 = 5 Hz, every second 10 Hz frame)."""
    stride_s: float = 8.0
    """Spacing of the current frames, s: every vehicle with a complete window at a multiple of
    ``stride_s`` becomes an ego. 8 s gives each ego non-overlapping windows."""
    radius_m: float = 30.0
    """Longitudinal reach around the ego, metres (front to front)."""
    max_agents: int = 32
    """Agents per scene including the ego; the nearest are kept if more qualify."""

    @property
    def step(self) -> int:
        """10 Hz frames per scene step."""
        return _frames(self.dt_s, "dt_s")

    @property
    def history(self) -> int:
        """History frames including the current one (15 at the defaults)."""
        return int(round(self.history_s / self.dt_s))

    @property
    def future(self) -> int:
        """Future frames (25 at the defaults)."""
        return int(round(self.future_s / self.dt_s))

    @property
    def stride(self) -> int:
        """Scene steps between current frames."""
        return max(1, int(round(self.stride_s / self.dt_s)))

    def __post_init__(self) -> None:
        _frames(self.dt_s, "dt_s")
        for name in ("history_s", "future_s", "dt_s", "stride_s", "radius_m"):
            if not 0 < getattr(self, name) < float("inf"):  # NaN fails too
                raise ValueError(f"WindowConfig.{name} must be finite and > 0, got {getattr(self, name)}")
        if self.max_agents < 1:
            raise ValueError("WindowConfig.max_agents must be >= 1")


def _frames(seconds: float, name: str) -> int:
    k = seconds / FRAME_DT_S
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ValueError(f"{name}={seconds} s is not a whole number of 0.1 s frames")
    return int(round(k))


AGENT_ARRAYS = ("pos", "mask", "agent_id", "lane")
"""The fields of :class:`Scenes` with an agent axis (axis 1)."""


@dataclass
class Scenes:
    """A batch of scenes. Agent 0 of every scene is its ego; padding agents have ``agent_id`` 0."""

    pos: np.ndarray
    """(S, N, T, 2) float32: (local_x, local_y) in metres, NGSIM section coordinates."""
    mask: np.ndarray
    """(S, N, T) bool: the agent is observed at that frame."""
    agent_id: np.ndarray
    """(S, N) int32: vehicle ids, 0 for padding."""
    lane: np.ndarray
    """(S, N) int8: NGSIM lane at the current frame, 0 for padding."""
    frame: np.ndarray
    """(S,) int32: 10 Hz frame number of the current (last history) step."""
    source: np.ndarray
    """(S,) str: ``sumo`` or ``ngsim``."""
    location: np.ndarray
    """(S,) str: ``i80`` or ``us101``."""
    period: np.ndarray
    """(S,) str: NGSIM period name or ``congestion-<level>``."""
    seed: np.ndarray
    """(S,) int32: simulation seed, -1 for real data."""
    congestion: np.ndarray
    """(S,) float32: congestion level of a simulated period, NaN for real data."""
    history: int = 15
    """History frames (the current frame is the last of them)."""
    dt_s: float = 0.2
    """Time step, s."""

    def __len__(self) -> int:
        return int(self.pos.shape[0])

    @property
    def future(self) -> int:
        return int(self.pos.shape[2]) - self.history

    @property
    def fut_pos(self) -> np.ndarray:
        return self.pos[:, :, self.history :]  # (S, N, F, 2)

    @property
    def hist_mask(self) -> np.ndarray:
        return self.mask[:, :, : self.history]

    @property
    def fut_mask(self) -> np.ndarray:
        return self.mask[:, :, self.history :]

    def _arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("history", "dt_s")}

    def subset(self, idx) -> "Scenes":
        return Scenes(**{k: v[idx] for k, v in self._arrays().items()}, history=self.history, dt_s=self.dt_s)

    @staticmethod
    def concat(parts: list["Scenes"]) -> "Scenes":
        parts = [p for p in parts if p is not None]
        if not parts:
            raise ValueError("no scenes to concatenate")
        h, dt = parts[0].history, parts[0].dt_s
        if any(p.history != h or p.dt_s != dt or p.pos.shape[2] != parts[0].pos.shape[2] for p in parts):
            raise ValueError("cannot concatenate scenes with different window settings")
        n = max(p.pos.shape[1] for p in parts)
        out = {}
        for k in parts[0]._arrays():
            vs = [getattr(p, k) for p in parts]
            if k not in AGENT_ARRAYS:
                out[k] = np.concatenate(vs)
                continue
            # filled in place, zero padding: no padded copy of each part (the result alone in memory)
            a = np.zeros((sum(len(v) for v in vs), n) + vs[0].shape[2:], np.result_type(*vs))
            i = 0
            for v in vs:
                a[i : i + len(v), : v.shape[1]] = v
                i += len(v)
            out[k] = a
        return Scenes(**out, history=h, dt_s=dt)

    def vehicles_per_scene(self) -> float:
        """Mean vehicles per scene, the ego included (NaN without scenes)."""
        return float((self.agent_id > 0).sum(1).mean()) if len(self) else float("nan")

    def first_agents(self, n: int) -> "Scenes":
        """The same scenes with only their first ``n`` agent slots (``1``: the egos alone)."""
        return Scenes(**{k: (v[:, :n] if k in AGENT_ARRAYS else v)
                         for k, v in self._arrays().items()}, history=self.history, dt_s=self.dt_s)

    def thin_neighbours(self, keep: float, salt: int = 0) -> "Scenes":
        """The same scenes with each vehicle of a run kept as a neighbour with probability
        ``keep``: a hidden vehicle (drawn once per run and id, from a hash of its run, id and
        ``salt``) leaves the neighbour slots of every scene, the others move up, the freed slots
        are padding. Every ego stays, so the windows are the same and only the neighbourhoods
        are sparser, as in a recording that holds a share of a road's vehicles."""
        if not 0.0 <= keep <= 1.0:
            raise ValueError(f"keep share {keep} is outside [0, 1]")
        if keep >= 1.0 or len(self) == 0:
            return self
        runs = np.array([f"{s}/{l}/{p}/{k}/{salt}" for s, l, p, k in zip(self.source, self.location, self.period, self.seed)])
        u = np.zeros(self.agent_id.shape, np.float64)
        for run in np.unique(runs):
            rows = runs == run
            ids = self.agent_id[rows].astype(np.uint64)
            digest = int.from_bytes(hashlib.sha256(run.encode()).digest()[:8], "little")
            # splitmix64 of (run digest, id): a fixed uniform draw per vehicle of the run
            z = (ids * np.uint64(0x9E3779B97F4A7C15) + np.uint64(digest)) & np.uint64(0xFFFFFFFFFFFFFFFF)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z = z ^ (z >> np.uint64(31))
            u[rows] = (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)
        visible = (self.agent_id > 0) & (u < keep)
        visible[:, 0] = self.agent_id[:, 0] > 0  # every ego stays
        order = np.argsort(~visible, axis=1, kind="stable")  # visible agents first, in their order
        out = {}
        for k, v in self._arrays().items():
            if k in AGENT_ARRAYS:
                idx = order.reshape(order.shape + (1,) * (v.ndim - 2))
                g = np.take_along_axis(v, idx, axis=1)
                keep_slot = np.take_along_axis(visible, order, axis=1).reshape(order.shape + (1,) * (v.ndim - 2))
                out[k] = np.where(keep_slot, g, np.zeros((), v.dtype))
            else:
                out[k] = v
        return Scenes(**out, history=self.history, dt_s=self.dt_s)

    def pad_agents(self, n: int) -> "Scenes":
        """The same scenes with agent axes padded to ``n``."""
        extra = n - self.pos.shape[1]
        if extra <= 0:
            return self
        out = {}
        for k, v in self._arrays().items():
            if k in AGENT_ARRAYS:
                width = [(0, 0)] * v.ndim
                width[1] = (0, extra)
                out[k] = np.pad(v, width)
            else:
                out[k] = v
        return Scenes(**out, history=self.history, dt_s=self.dt_s)

    def save(self, path: str | Path) -> None:
        """Write to ``path`` (``.npz``) atomically and byte-reproducibly."""
        arrays = self._arrays()
        arrays["history"] = np.array(self.history, np.int32)
        arrays["dt_s"] = np.array(self.dt_s, np.float64)
        write_npz(path, arrays)

    @staticmethod
    def load(path: str | Path) -> "Scenes":
        from gen.inputs import InputError, load_npz

        arrays = load_npz(path, "a scenes file", ("history", "dt_s"))
        try:
            history = int(arrays.pop("history"))
            dt_s = float(arrays.pop("dt_s"))
            return Scenes(**arrays, history=history, dt_s=dt_s)
        except (TypeError, ValueError) as e:
            raise InputError(f"{path}: not a scenes file ({e})") from None


def load_scenes(path: str | Path) -> Scenes:
    """Load scenes from a ``scenes.npz`` file or from a run directory holding one."""
    path = Path(path)
    if path.is_dir():
        path = path / "scenes.npz"
    return Scenes.load(path)


def extract_scenes(
    table: pd.DataFrame,
    cfg: WindowConfig = WindowConfig(),
    source: str = "sumo",
    seed: int = -1,
    congestion: float = float("nan"),
    site: SiteSpec | None = None,
    require_future: bool = True,
    current_frames: np.ndarray | None = None,
) -> Scenes:
    """Cut scenes from a canonical trajectory table (any number of locations and periods).

    ``require_future=False`` makes every vehicle with a complete history an ego, whether or not
    its future is (yet) known: the live loop cuts its scenes this way from a rolling buffer, and
    the offline evaluation of a live run does the same on the recorded table. ``current_frames``
    (10 Hz frame numbers) replaces the ``stride_s`` grid of current frames.
    """
    parts = []
    for (loc, per), grp in table.groupby(["location", "period"], observed=True, sort=True):
        cols = {c: grp[c].to_numpy() for c in WINDOW_COLUMNS}
        parts.append(scenes_from_columns(cols, str(loc), str(per), cfg, source, seed, congestion,
                                         site or get_site(str(loc)), require_future, current_frames))
    if not parts:
        return _empty(cfg)
    return Scenes.concat(parts)


WINDOW_COLUMNS = ("frame", "vehicle_id", "local_x_m", "local_y_m", "lane_id", "flagged")
"""The columns of the canonical table that windowing reads."""


def scenes_from_columns(cols: dict[str, np.ndarray], location: str, period: str, cfg: WindowConfig = WindowConfig(),
                        source: str = "sumo", seed: int = -1, congestion: float = float("nan"),
                        site: SiteSpec | None = None, require_future: bool = True,
                        current_frames: np.ndarray | None = None) -> Scenes:
    """:func:`extract_scenes` on one location and period given as the :data:`WINDOW_COLUMNS` of a
    canonical table (plain arrays, any row order): the live loop windows its buffer this way
    without building a table every step."""
    s = _extract_one(cols, cfg, site or get_site(location), require_future, current_frames)
    n = len(s["frame"])
    return Scenes(
        **s,
        source=np.full(n, source, dtype="<U8"),
        location=np.full(n, location, dtype="<U8"),
        period=np.full(n, period, dtype="<U24"),
        seed=np.full(n, seed, np.int32),
        congestion=np.full(n, congestion, np.float32),
        history=cfg.history,
        dt_s=cfg.dt_s,
    )


def _empty(cfg: WindowConfig) -> Scenes:
    t = cfg.history + cfg.future
    n = cfg.max_agents
    return Scenes(
        pos=np.zeros((0, n, t, 2), np.float32), mask=np.zeros((0, n, t), bool),
        agent_id=np.zeros((0, n), np.int32), lane=np.zeros((0, n), np.int8), frame=np.zeros(0, np.int32),
        source=np.zeros(0, "<U8"), location=np.zeros(0, "<U8"), period=np.zeros(0, "<U24"),
        seed=np.zeros(0, np.int32), congestion=np.zeros(0, np.float32), history=cfg.history, dt_s=cfg.dt_s,
    )


@dataclass
class _Grid:
    """One location and period's rows on the dense (vehicle x 5 Hz frame) grid."""

    vids: np.ndarray
    """(V,) vehicle ids, sorted: row v of every array below."""
    f0: int
    """10 Hz frame number of column 0."""
    seen: int
    """Columns that hold a row (the rest, if any, are unknown futures: padding)."""
    x: np.ndarray
    """(V, F) float32 local_x, m."""
    y: np.ndarray
    """(V, F) float32 local_y, m."""
    present: np.ndarray
    """(V, F) bool: the vehicle has a row at that frame."""
    lane: np.ndarray
    """(V, F) int8 NGSIM lane, 0 where absent."""
    flag: np.ndarray
    """(V, F) bool: the row is flagged."""
    rank: np.ndarray
    """(V, F) int16 lateral rank of the lane; 0 = lane unknown to the site (never a neighbour)."""


def _dense_grid(df: dict[str, np.ndarray], step: int, pad_future: int, site: SiteSpec) -> _Grid | None:
    """The rows on the 5 Hz frames (every ``step``-th 10 Hz frame) as (vehicle, frame) arrays,
    ``pad_future`` padding frames after the last one seen; None without a row."""
    frame = np.asarray(df["frame"], np.int64)
    on = frame % step == 0
    frame = frame[on]
    if len(frame) == 0:
        return None
    vid_all = np.asarray(df["vehicle_id"])[on]
    vids, vi = np.unique(vid_all, return_inverse=True)
    f0 = frame.min()
    fi = (frame - f0) // step
    V, F_seen = len(vids), int(fi.max()) + 1
    F = F_seen + pad_future
    X = np.zeros((V, F), np.float32)
    Y = np.zeros((V, F), np.float32)
    present = np.zeros((V, F), bool)
    lane = np.zeros((V, F), np.int8)
    flag = np.zeros((V, F), bool)
    X[vi, fi] = np.asarray(df["local_x_m"], np.float32)[on]
    Y[vi, fi] = np.asarray(df["local_y_m"], np.float32)[on]
    present[vi, fi] = True
    lane[vi, fi] = np.asarray(df["lane_id"], np.int8)[on]
    flag[vi, fi] = np.asarray(df["flagged"], bool)[on]
    rank_lut = np.zeros(128, np.int16)
    for ln, r in site.lateral_rank.items():
        rank_lut[ln] = r
    return _Grid(vids, f0, F_seen, X, Y, present, lane, flag, rank_lut[lane])


def _current_columns(g: _Grid, cfg: WindowConfig, require_future: bool,
                     current_frames: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The current frames (columns) to cut at, and (V, C) which vehicles are egos at each: a
    complete, unflagged window (frames c-H+1 .. c+Fu present; .. c without ``require_future``)
    in a lane the site knows."""
    step, H, Fu = cfg.step, cfg.history, cfg.future
    F = g.present.shape[1]
    ok_row = g.present & ~g.flag
    cs = np.zeros((len(g.vids), F + 1), np.int32)
    np.cumsum(ok_row, axis=1, out=cs[:, 1:])
    cur = np.arange(H - 1, F - Fu)
    if current_frames is not None:
        want = (np.asarray(current_frames, np.int64) - g.f0) // step
        cur = cur[np.isin(cur, want[(np.asarray(current_frames) - g.f0) % step == 0])]
    else:
        abs_step = (g.f0 // step) + cur
        cur = cur[abs_step % cfg.stride == 0]
    if len(cur) == 0:
        return cur, np.zeros((len(g.vids), 0), bool)
    need = H + Fu if require_future else H
    full = (cs[:, cur + 1 + (Fu if require_future else 0)] - cs[:, cur - H + 1]) == need  # (V, C)
    full &= g.rank[:, cur] > 0
    return cur, full


def _agent_rows(g: _Grid, egos: np.ndarray, c: int, cfg: WindowConfig) -> np.ndarray:
    """(E, N) vehicle rows of each ego's scene at column ``c``: the ego, then the vehicles within
    ``radius_m`` along the road in its lane or the next ones, nearest first (ties by vehicle id),
    -1 for padding."""
    N = cfg.max_agents
    here = np.flatnonzero(g.present[:, c] & (g.rank[:, c] > 0))
    # vehicles present now, in increasing longitudinal position: the 30 m reach of each ego is
    # a contiguous run found by binary search, so only (E, window) pairs are compared
    yh = g.y[here, c]
    srt = np.argsort(yh, kind="stable")
    here, yh = here[srt], yh[srt]
    rh = g.rank[here, c]
    lo = np.searchsorted(yh, g.y[egos, c] - cfg.radius_m, side="left")
    hi = np.searchsorted(yh, g.y[egos, c] + cfg.radius_m, side="right")
    width = int((hi - lo).max(initial=1))
    cand = lo[:, None] + np.arange(width)[None, :]  # (E, W) indices into here
    inside = cand < hi[:, None]
    cand = np.minimum(cand, len(here) - 1)
    cv = here[cand]  # (E, W) vehicle rows
    dy = np.abs(yh[cand] - g.y[egos, c][:, None])  # (E, W) m
    near = inside & (np.abs(rh[cand] - g.rank[egos, c][:, None]) <= 1) & (cv != egos[:, None])
    # ego first, then neighbours by distance, ties by vehicle id (rows are in id order)
    key = np.where(near, dy, np.inf) + 0.0
    key2 = np.where(near, cv, np.iinfo(np.int64).max)
    order = np.lexsort((key2, key), axis=1)[:, : N - 1] if width > 0 else np.zeros((len(egos), 0), np.int64)
    chosen = np.take_along_axis(np.where(near, cv, -1), order, axis=1)  # (E, <=N-1)
    rows = np.concatenate([egos[:, None], chosen], axis=1)
    if rows.shape[1] < N:
        rows = np.pad(rows, ((0, 0), (0, N - rows.shape[1])), constant_values=-1)
    return rows


def _gather(g: _Grid, idx: np.ndarray, cfr: np.ndarray, cfg: WindowConfig) -> dict[str, np.ndarray]:
    """The scene arrays of agent rows ``idx`` (S, N; -1 = padding, always after the real ones)
    around current columns ``cfr`` (S,); scenes holding a flagged row are left out."""
    from numpy.lib.stride_tricks import sliding_window_view as windows

    H, T = cfg.history, cfg.history + cfg.future
    idx = idx[:, : max(1, int((idx >= 0).sum(axis=1).max()))]  # only the agent slots used
    valid = idx >= 0
    safe = np.where(valid, idx, 0)
    start = (cfr - H + 1)[:, None]  # (S, 1) first window frame
    # each agent's window is a contiguous run of T frames: gather blocks from sliding views;
    # frames past the last one seen are padding: gather only up to it (live windows end there)
    Tg = int(min(T, g.seen - int(start.min(initial=g.seen))))
    m = windows(g.present, Tg, axis=1)[safe, start] & valid[:, :, None]  # (S, N, Tg)
    bad = (windows(g.flag, Tg, axis=1)[safe, start] & m).any(axis=(1, 2))
    keep = ~bad
    m, safe, valid, start, cfr = m[keep], safe[keep], valid[keep], start[keep], cfr[keep]
    pos = np.zeros(m.shape[:2] + (T, 2), np.float32)  # (S, N, T, 2) m
    pos[:, :, :Tg, 0] = windows(g.x, Tg, axis=1)[safe, start]
    pos[:, :, :Tg, 1] = windows(g.y, Tg, axis=1)[safe, start]
    pos[:, :, :Tg] *= m[..., None]
    if Tg < T:
        m = np.concatenate([m, np.zeros(m.shape[:2] + (T - Tg,), bool)], axis=2)
    return {
        "pos": pos,
        "mask": m,
        "agent_id": np.where(valid, g.vids[safe], 0).astype(np.int32),
        "lane": np.where(valid, g.lane[safe, cfr[:, None]], 0).astype(np.int8),
        "frame": (g.f0 + cfr * cfg.step).astype(np.int32),
    }


def _extract_one(df: dict[str, np.ndarray], cfg: WindowConfig, site: SiteSpec, require_future: bool = True,
                 current_frames: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Windows of one location and period. Dense (vehicle x 5 Hz frame) arrays, then one
    vectorised neighbour query per current frame."""
    empty = {k: v for k, v in _empty(cfg)._arrays().items() if k in ("pos", "mask", "agent_id", "lane", "frame")}
    g = _dense_grid(df, cfg.step, 0 if require_future else cfg.future, site)  # unknown futures are padding
    if g is None:
        return empty
    cur, full = _current_columns(g, cfg, require_future, current_frames)
    idx_rows, frames_out = [], []
    for j, c in enumerate(cur):
        egos = np.flatnonzero(full[:, j])
        if len(egos):
            idx_rows.append(_agent_rows(g, egos, c, cfg))
            frames_out.append(np.full(len(egos), c))
    if not idx_rows:
        return empty
    return _gather(g, np.concatenate(idx_rows), np.concatenate(frames_out), cfg)
