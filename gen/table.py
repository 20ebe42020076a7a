"""The canonical trajectory table: one row per vehicle and 10 Hz frame, SI units, NGSIM coordinates.

Every source is an adapter onto this table (the SUMO recorder in :mod:`gen.sumo_run`, the NGSIM
readers in :mod:`gen.ngsim.read`); everything downstream (windowing, reports, studies) sees only it.
Unit conversion happens inside the adapters, never after.

Coordinates: ``local_y_m`` is the distance along the section from its upstream edge (front of the
vehicle), ``local_x_m`` the lateral offset of the front centre from the left road edge; lanes use
NGSIM's numbers. ``preceding_id``/``following_id`` are 0 where there is none, ``time_headway_s``
and ``space_headway_m`` NaN where there is no leader.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

FRAME_DT_S = 0.1  # NGSIM and the SUMO recorder: 10 Hz
FT_M = 0.3048  # m per (international) foot: NGSIM's unit, converted only inside its adapters

# column -> dtype, in order. This list is the contract.
COLUMNS: dict[str, str] = {
    "location": "category",
    "period": "category",
    "vehicle_id": "int32",
    "frame": "int32",
    "time_s": "float64",
    "local_x_m": "float32",
    "local_y_m": "float32",
    "speed_mps": "float32",
    "accel_mps2": "float32",
    "lane_id": "int8",
    "length_m": "float32",
    "width_m": "float32",
    "v_class": "int8",
    "preceding_id": "int32",
    "following_id": "int32",
    "space_headway_m": "float32",
    "time_headway_s": "float32",
    "flagged": "bool",
}
"""``flagged``: the vehicle teleported or collided (SUMO) or its track was repaired (NGSIM);
its rows stay in the table but no scene uses its windows."""

V_CLASS = {"motorcycle": 1, "auto": 2, "truck": 3}  # NGSIM v_Class codes


def empty_table() -> pd.DataFrame:
    return conform(pd.DataFrame({c: pd.Series(dtype="float64") for c in COLUMNS}))


def conform(df: pd.DataFrame) -> pd.DataFrame:
    """Columns in canonical order and dtype, rows sorted by (location, period, vehicle, frame)."""
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"trajectory table lacks columns {missing}")
    if list(df.columns) == list(COLUMNS) and all(str(df[c].dtype) == t for c, t in COLUMNS.items()) and all(
            list(df[c].cat.categories) == sorted(str(x) for x in df[c].cat.categories) for c in ("location", "period")):
        out = df  # already canonical: no copy
    else:
        out = pd.DataFrame({c: _as_category(df[c]) if t == "category" else df[c].astype(t) for c, t in COLUMNS.items()})
    key = _group_key(out, ["location", "period", "vehicle_id", "frame"])
    if len(key) > 1 and not (key[1:] >= key[:-1]).all():
        out = out.iloc[np.argsort(key, kind="stable")].reset_index(drop=True)
    return out


def _group_key(df: pd.DataFrame, cols: list[str]) -> np.ndarray:
    """One int64 per row that orders and groups like the columns ``cols`` together."""
    key = np.zeros(len(df), np.int64)
    for c in cols:
        col = df[c]
        v = col.cat.codes.to_numpy().astype(np.int64) if isinstance(col.dtype, pd.CategoricalDtype) else col.to_numpy().astype(np.int64)
        lo = v.min(initial=0)
        span = int(v.max(initial=0) - lo) + 1
        key = key * span + (v - lo)
    return key


def _as_category(col) -> pd.Categorical:
    """String categories with sorted category order (so codes order like the strings)."""
    if isinstance(getattr(col, "dtype", None), pd.CategoricalDtype):
        cats = [str(c) for c in col.cat.categories]
        if cats == sorted(cats) and all(isinstance(c, str) for c in col.cat.categories):
            return col
        return col.astype(str).astype("category")
    codes, uniq = pd.factorize(np.asarray(col), sort=True)
    return pd.Series(pd.Categorical.from_codes(codes, [str(u) for u in uniq]), index=getattr(col, "index", None))


def categorical(values: np.ndarray | str, n: int | None = None) -> pd.Categorical:
    """A categorical column from per-row strings or one string repeated ``n`` times."""
    if isinstance(values, str):
        return pd.Categorical.from_codes(np.zeros(n, np.int8), [values])
    codes, uniq = pd.factorize(values, sort=True)
    return pd.Categorical.from_codes(codes, [str(u) for u in uniq])


def derive_leaders(df: pd.DataFrame, copy: bool = True) -> pd.DataFrame:
    """Fill preceding/following ids and headways from positions: per (location, period, frame,
    lane), the next vehicle ahead by ``local_y_m`` is the leader. Vectorised: one two-key sort.
    Returns a copy of ``df``; with ``copy`` false, ``df`` itself filled in (for a caller that
    owns the frame: a 15-minute run's table is ~1.8 M rows)."""
    g = _group_key(df, ["location", "period", "frame", "lane_id"])
    y_all = df["local_y_m"].to_numpy(np.float64)
    order = np.lexsort((y_all, g))
    gs = g[order]
    same_next = np.zeros(len(df), bool)
    same_next[:-1] = gs[1:] == gs[:-1]
    vid = df["vehicle_id"].to_numpy()[order]
    y = y_all[order]
    v = df["speed_mps"].to_numpy(np.float64)[order]
    pre = np.zeros(len(df), np.int32)
    fol = np.zeros(len(df), np.int32)
    pre[:-1] = np.where(same_next[:-1], vid[1:], 0)
    fol[1:] = np.where(same_next[:-1], vid[:-1], 0)
    # NGSIM space headway: front of leader minus front of follower (ft there, m here)
    sh = np.full(len(df), np.nan)
    sh[:-1] = np.where(same_next[:-1], y[1:] - y[:-1], np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.where(v > 0.1, sh / v, np.nan)
    out = df.copy() if copy else df
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    out["preceding_id"] = pre[inv]
    out["following_id"] = fol[inv]
    out["space_headway_m"] = sh[inv].astype("float32")
    out["time_headway_s"] = th[inv].astype("float32")
    return out
