"""How hard a trajectory table is to predict: the behaviour figures, the same for simulated and real.

One function, :func:`behaviour`, over any canonical trajectory table (:mod:`gen.table`), simulated
or real, gives the figures that say how far a driver departs from constant motion and from their
lane, and what explains it:

- **constant-velocity error**: every vehicle's window of 3 s history + 5 s future on a grid of
  current frames (:class:`gen.scenes.WindowConfig`: 5 Hz, a current frame every ``stride_s``), the
  velocity of its last two 5 Hz frames extrapolated; RMSE at 1-5 s per axis (longitudinal
  ``local_y``, lateral ``local_x``) and the 5 s longitudinal RMSE per speed bin of the current speed;
- **speed changes**: the spread (standard deviation) over the same windows of the speed 1 s and
  5 s after the current frame minus the speed at it;
- **acceleration and jerk**: spread and tails of the 10 Hz acceleration and of its change per second;
- **lane changes**: a change is counted where the vehicle's new lane is held at least
  :data:`LANE_HELD_S` (so tracking flicker across a lane line is not a change), per vehicle and
  per vehicle-km driven, with its duration (the time its lateral position takes from 10 % to 90 %
  of the way between the two lanes' centres);
- **lateral deviation** from the lane centre (each lane's median ``local_x`` in the table per
  :data:`LANE_CENTRE_BIN_M` of road: NGSIM's lane lines are not parallel to its ``local_y`` axis,
  they drift by up to a metre over the US-101 section), away from lane changes (rows more than
  :data:`LANE_CHANGE_GUARD_S` from any change of lane id).

The figures are computed on the rows of the lanes asked for (``lanes``; windows by the current
frame's lane), unflagged rows only. Tracking noise in raw NGSIM inflates the constant-velocity
error, the speed changes and above all the acceleration and jerk: compare real positions
smoothed as :func:`gen.ngsim.smooth.smooth_positions` does (the report says which).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gen.scenes import WindowConfig
from gen.table import FRAME_DT_S, conform

HORIZONS_S = (1, 2, 3, 4, 5)
"""Horizons of the constant-velocity error, s."""
SPEED_BINS_MPS = ((0.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, 40.0))
"""Bins of the current speed for the 5 s longitudinal error, m/s."""
LANE_HELD_S = 3.0
"""A lane change counts where the new lane is held at least this long, s."""
LANE_CHANGE_GUARD_S = 4.0
"""Rows this close to a change of lane id are left out of the lateral deviation, s."""
LANE_CENTRE_BIN_M = 50.0
"""A lane's centre is its median lateral position per this length of road, m."""
BEHAVIOUR_WINDOWS = WindowConfig(stride_s=2.0)
"""The windows of the constant-velocity error: the studies' 3 s + 5 s at 5 Hz, a current frame every 2 s."""


@dataclass(frozen=True)
class Behaviour:
    """The behaviour figures of one table (units in the names; NaN where nothing was sampled)."""

    vehicles: int
    """Vehicles with at least one row in the lanes."""
    windows: int
    """Complete windows (the constant-velocity and speed-change figures' sample)."""
    cv_lon_rmse_m: tuple[float, ...]
    """Longitudinal constant-velocity RMSE at each of :data:`HORIZONS_S`, m."""
    cv_lat_rmse_m: tuple[float, ...]
    """Lateral constant-velocity RMSE at each of :data:`HORIZONS_S`, m."""
    cv_lon_rmse_5s_by_speed_m: tuple[float, ...]
    """Longitudinal RMSE at 5 s per bin of :data:`SPEED_BINS_MPS`, m."""
    windows_by_speed: tuple[int, ...]
    """Windows per bin of :data:`SPEED_BINS_MPS`."""
    dv_1s_sd_mps: float
    """Spread of the speed 1 s after the current frame minus the speed at it, m/s."""
    dv_5s_sd_mps: float
    """Spread of the 5 s speed change, m/s."""
    accel_sd_mps2: float
    """Spread of the 10 Hz acceleration, m/s2."""
    accel_p01_mps2: float
    """1st percentile of the acceleration (hard braking), m/s2."""
    accel_p99_mps2: float
    """99th percentile of the acceleration, m/s2."""
    jerk_sd_mps3: float
    """Spread of the acceleration's change per second between consecutive frames, m/s3."""
    lane_changes: int
    """Lane changes between the lanes asked for, the new lane held at least :data:`LANE_HELD_S`."""
    lane_changes_per_vehicle: float
    """Lane changes per vehicle."""
    lane_changes_per_vkm: float
    """Lane changes per vehicle-kilometre driven in the lanes."""
    lane_change_duration_s: float
    """Median duration of a lane change (10 % to 90 % of the way between the lane centres), s."""
    lateral_dev_sd_m: float
    """Spread of the lateral position about the lane centre away from lane changes, m."""
    lateral_dev_p95_m: float
    """95th percentile of the absolute lateral deviation away from lane changes, m."""

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @staticmethod
    def from_dict(d: dict) -> "Behaviour":
        names = {f.name for f in dataclasses.fields(Behaviour)}
        if set(d) != names:
            raise ValueError(f"behaviour record: fields {sorted(set(d) ^ names)} missing or unknown")
        return Behaviour(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _segments(vid: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first row, last row) of each row's contiguous run (one vehicle, consecutive frames)."""
    n = len(vid)
    brk = np.ones(n, bool)
    brk[1:] = (vid[1:] != vid[:-1]) | (frame[1:] != frame[:-1] + 1)
    start = np.flatnonzero(brk)
    size = np.diff(np.r_[start, n])
    first = np.repeat(start, size)
    return first, first + np.repeat(size, size) - 1


def _sd(x: np.ndarray) -> float:
    return float(np.std(x)) if len(x) > 1 else float("nan")


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")


def lane_centres(lane: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each row's lane centre as driven, m: the median lateral position of the rows of its lane in
    its :data:`LANE_CENTRE_BIN_M` bin of road."""
    b = np.floor(y / LANE_CENTRE_BIN_M).astype(np.int64)
    key = pd.MultiIndex.from_arrays([lane, b])
    med = pd.Series(x).groupby(key).transform("median")
    return med.to_numpy(np.float64)


def _held_runs(lane: np.ndarray, vid: np.ndarray, held: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of one lane per vehicle held at least ``held`` rows: (first row, last row, lane)."""
    n = len(lane)
    brk = np.ones(n, bool)
    brk[1:] = (lane[1:] != lane[:-1]) | (vid[1:] != vid[:-1])
    start = np.flatnonzero(brk)
    end = np.r_[start[1:], n] - 1
    keep = end - start + 1 >= held
    return start[keep], end[keep], lane[start[keep]]


def _duration(x: np.ndarray, frame: np.ndarray, lo: int, hi: int, switch: int, c_from: float, c_to: float) -> float:
    """Time between 10 % and 90 % of the lateral way from ``c_from`` to ``c_to`` around row
    ``switch``, searched within rows ``lo``-``hi`` (one vehicle's), s; NaN where either is not reached."""
    u = (x[lo:hi + 1] - c_from) / (c_to - c_from)
    s = switch - lo
    before = np.flatnonzero(u[:s + 1] <= 0.1)
    after = np.flatnonzero(u[s:] >= 0.9)
    if len(before) == 0 or len(after) == 0:
        return float("nan")
    return float(frame[lo + s + after[0]] - frame[lo + before[-1]]) * FRAME_DT_S


def _window_rows(frame: np.ndarray, inl: np.ndarray, first: np.ndarray, last: np.ndarray,
                 cfg: WindowConfig) -> np.ndarray:
    """The windows' current rows: current frames on the grid, in the lanes, rows c-(H-1)*step ..
    c+Fu*step all of one run."""
    step = cfg.step
    back, ahead = (cfg.history - 1) * step, cfg.future * step
    i = np.arange(len(frame))
    return i[(frame % (step * cfg.stride) == 0) & inl & (i - back >= first) & (i + ahead <= last)]


def _cv_errors(x: np.ndarray, y: np.ndarray, v: np.ndarray, cur: np.ndarray,
               step: int) -> tuple[list, list, list, list]:
    """Constant-velocity RMSE (m) at each horizon, longitudinal and lateral, and the 5 s
    longitudinal one per speed bin with its windows."""
    dt = step * FRAME_DT_S
    vx, vy = (x[cur] - x[cur - step]) / dt, (y[cur] - y[cur - step]) / dt
    lon, lat = [], []
    for h in HORIZONS_S:
        k = int(round(h / FRAME_DT_S))
        lon.append(_rmse(y[cur + k] - (y[cur] + vy * h)))
        lat.append(_rmse(x[cur + k] - (x[cur] + vx * h)))
    k5 = int(round(5 / FRAME_DT_S))
    e5 = y[cur + k5] - (y[cur] + vy * 5)
    by_speed, n_speed = [], []
    for lo, hi in SPEED_BINS_MPS:
        m = (v[cur] >= lo) & (v[cur] < hi)
        by_speed.append(_rmse(e5[m]))
        n_speed.append(int(m.sum()))
    return lon, lat, by_speed, n_speed


def _lane_changes(lane: np.ndarray, key: np.ndarray, x: np.ndarray, frame: np.ndarray, centre: np.ndarray,
                  lanes) -> tuple[int, np.ndarray]:
    """Lane changes (runs of one lane held LANE_HELD_S, consecutive held runs of a vehicle, both in
    ``lanes``) and each one's duration, s."""
    held = int(round(LANE_HELD_S / FRAME_DT_S))
    rs, re, rl = _held_runs(lane, key, held)
    same = key[rs[1:]] == key[rs[:-1]]
    change = same & (rl[1:] != rl[:-1])
    if lanes is not None:
        change &= np.isin(rl[1:], list(lanes)) & np.isin(rl[:-1], list(lanes))
    durations = []
    for j in np.flatnonzero(change):
        lo_row, hi_row = rs[j], re[j + 1]
        # the first row of the new lane after the old run: where the lane id switched
        switch = re[j] + 1 + int(np.argmax(lane[re[j] + 1:rs[j + 1] + 1] == rl[j + 1]))
        # the two lanes' centres where the vehicle crossed: the old lane's last row, the new one's first
        durations.append(_duration(x, frame, lo_row, hi_row, switch, centre[switch - 1], centre[switch]))
    return int(change.sum()), np.asarray(durations)


def _lateral_dev(lane: np.ndarray, key: np.ndarray, x: np.ndarray, centre: np.ndarray, inl: np.ndarray) -> np.ndarray:
    """Lateral deviation from the lane centre (m) of the rows in the lanes away from any change of
    lane id."""
    n = len(lane)
    guard = int(round(LANE_CHANGE_GUARD_S / FRAME_DT_S))
    sw = np.flatnonzero((lane[1:] != lane[:-1]) & (key[1:] == key[:-1])) + 1
    near = np.zeros(n + 1, np.int64)
    np.add.at(near, np.clip(sw - guard, 0, n), 1)  # rows sw - guard .. sw + guard - 1 ...
    np.add.at(near, np.clip(sw + guard, 0, n), -1)  # ... from the old lane's last row on: 4 s each side
    away = (np.cumsum(near)[:n] == 0) & inl
    return x[away] - centre[away]


def behaviour(table: pd.DataFrame, lanes=None, cfg: WindowConfig = BEHAVIOUR_WINDOWS) -> Behaviour:
    """The behaviour figures of ``table`` (one location and period, or several: vehicles are
    told apart by location, period and id) on the rows in ``lanes`` (NGSIM lane numbers; None:
    every lane)."""
    t = conform(table)
    t = t[~t["flagged"].to_numpy()]
    key = t.groupby(["location", "period", "vehicle_id"], observed=True, sort=False).ngroup().to_numpy()
    frame = t["frame"].to_numpy(np.int64)
    lane = t["lane_id"].to_numpy(np.int64)
    x = t["local_x_m"].to_numpy(np.float64)
    y = t["local_y_m"].to_numpy(np.float64)
    v = t["speed_mps"].to_numpy(np.float64)
    a = t["accel_mps2"].to_numpy(np.float64)
    inl = np.ones(len(t), bool) if lanes is None else np.isin(lane, list(lanes))
    first, last = _segments(key, frame)
    cur = _window_rows(frame, inl, first, last, cfg)
    lon, lat, by_speed, n_speed = _cv_errors(x, y, v, cur, cfg.step)
    k1, k5 = int(round(1 / FRAME_DT_S)), int(round(5 / FRAME_DT_S))
    # acceleration and jerk: rows in the lanes; jerk between consecutive frames of one run
    nxt = np.flatnonzero((np.arange(len(t)) < last) & inl)
    jerk = (a[nxt + 1] - a[nxt]) / FRAME_DT_S
    centre = lane_centres(lane, x, y)  # (rows,) the centre of each row's own lane, m
    n_changes, durations = _lane_changes(lane, key, x, frame, centre, lanes)
    # distance driven in the lanes, between consecutive frames of one run
    dist_m = float(np.sum(np.clip(y[nxt + 1] - y[nxt], 0.0, None)))
    n_veh = int(len(np.unique(key[inl])))
    dev = _lateral_dev(lane, key, x, centre, inl)
    return Behaviour(
        vehicles=n_veh, windows=int(len(cur)),
        cv_lon_rmse_m=tuple(lon), cv_lat_rmse_m=tuple(lat),
        cv_lon_rmse_5s_by_speed_m=tuple(by_speed), windows_by_speed=tuple(n_speed),
        dv_1s_sd_mps=_sd(v[cur + k1] - v[cur]), dv_5s_sd_mps=_sd(v[cur + k5] - v[cur]),
        accel_sd_mps2=_sd(a[inl]),
        accel_p01_mps2=float(np.percentile(a[inl], 1)) if inl.any() else float("nan"),
        accel_p99_mps2=float(np.percentile(a[inl], 99)) if inl.any() else float("nan"),
        jerk_sd_mps3=_sd(jerk),
        lane_changes=n_changes,
        lane_changes_per_vehicle=n_changes / n_veh if n_veh else float("nan"),
        lane_changes_per_vkm=n_changes / (dist_m / 1000.0) if dist_m > 0 else float("nan"),
        lane_change_duration_s=float(np.nanmedian(durations)) if np.isfinite(durations).any() else float("nan"),
        lateral_dev_sd_m=_sd(dev),
        lateral_dev_p95_m=float(np.percentile(np.abs(dev), 95)) if len(dev) else float("nan"),
    )


FIGURES: tuple[tuple[str, str], ...] = (
    ("cv_lon_rmse_5s", "longitudinal constant-velocity RMSE at 5 s, m"),
    ("cv_lat_rmse_5s", "lateral constant-velocity RMSE at 5 s, m"),
    ("dv_1s_sd_mps", "spread of the 1 s speed change, m/s"),
    ("dv_5s_sd_mps", "spread of the 5 s speed change, m/s"),
    ("accel_sd_mps2", "spread of the acceleration, m/s2"),
    ("jerk_sd_mps3", "spread of the jerk, m/s3"),
    ("lane_changes_per_vkm", "lane changes per vehicle-km"),
    ("lane_changes_per_vehicle", "lane changes per vehicle"),
    ("lane_change_duration_s", "median lane-change duration, s"),
    ("lateral_dev_sd_m", "spread of the lateral deviation from the lane centre, m"),
)
"""The headline figures (name, words) a report prints, simulated against real."""


def figure(b: Behaviour, name: str) -> float:
    """One of :data:`FIGURES` of ``b``."""
    if name == "cv_lon_rmse_5s":
        return b.cv_lon_rmse_m[-1]
    if name == "cv_lat_rmse_5s":
        return b.cv_lat_rmse_m[-1]
    return float(getattr(b, name))


def comparison_rows(sim: Behaviour, real: Behaviour, names=None) -> list[str]:
    """Markdown rows ``| figure | real | simulated | sim / real |`` of :data:`FIGURES` (or ``names``)."""
    rows = []
    for name, words in FIGURES:
        if names is not None and name not in names:
            continue
        r, s = figure(real, name), figure(sim, name)
        ratio = s / r if np.isfinite(r) and r != 0 and np.isfinite(s) else float("nan")
        rows.append(f"| {words} | {r:.3f} | {s:.3f} | {ratio:.2f} |")
    return rows
