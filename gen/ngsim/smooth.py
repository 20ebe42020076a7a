"""Smoothing of a canonical trajectory table (``gen-ngsim --smooth``): NGSIM's positions carry
video-tracking noise that speeds and accelerations amplify."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gen.table import FRAME_DT_S, conform


def track_starts(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(first row, row count) of each vehicle's run of rows in a conformed table (rows sorted by
    location, period, vehicle and frame)."""
    key = table.groupby(["location", "period", "vehicle_id"], observed=True, sort=False).ngroup().to_numpy()
    start = np.r_[0, np.flatnonzero(key[1:] != key[:-1]) + 1] if len(key) else np.zeros(0, np.int64)
    return start, np.diff(np.r_[start, len(key)])


def track_ends(start: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the first and last row of its track, from :func:`track_starts`."""
    first = np.repeat(start, size)
    return first, first + np.repeat(size, size) - 1


def smooth_positions(table: pd.DataFrame, window_s: float = 1.0) -> tuple[pd.DataFrame, str]:
    """Symmetric moving average of positions per vehicle: ``window_s`` wide, narrowing
    symmetrically at the track ends (so straight tracks are kept exactly), vectorised with one
    cumulative sum. Speed and acceleration are re-derived from the smoothed ``local_y`` by central
    differences (one-sided at the ends). Returns the table and a description for the metadata."""
    half = int(round(window_s / FRAME_DT_S)) // 2
    w = 2 * half + 1
    out = conform(table).copy()  # sorted by vehicle and frame; a copy: the caller's table is never changed
    first, last = track_ends(*track_starts(out))
    i = np.arange(len(out))
    k = np.minimum(half, np.minimum(i - first, last - i))
    for col in ("local_x_m", "local_y_m"):
        v = out[col].to_numpy(np.float64)
        cs = np.r_[0.0, np.cumsum(v)]
        out[col] = ((cs[i + k + 1] - cs[i - k]) / (2 * k + 1)).astype("float32")
    y = out["local_y_m"].to_numpy(np.float64)
    lo, hi = np.maximum(i - 1, first), np.minimum(i + 1, last)
    span = np.maximum(hi - lo, 1) * FRAME_DT_S
    v = (y[hi] - y[lo]) / span
    a = (v[hi] - v[lo]) / span
    out["speed_mps"] = np.where(hi > lo, v, 0.0).astype("float32")
    out["accel_mps2"] = np.where(hi > lo, a, 0.0).astype("float32")
    return out, (f"symmetric moving average of local_x/local_y over {w} frames ({w * FRAME_DT_S:.1f} s), "
                 f"narrowing at track ends; speed and acceleration by central differences")
