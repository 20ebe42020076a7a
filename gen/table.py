"""The canonical trajectory table: one row per vehicle and 10 Hz frame, SI units, NGSIM coordinates.

Every source is an adapter onto this table (the SUMO recorder in :mod:`gen.sumo_run`, the NGSIM
readers in :mod:`gen.ngsim`); everything downstream (windowing, reports, studies) sees only it.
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
    out = pd.DataFrame(
        {c: df[c].astype(str).astype("category") if t == "category" else df[c].astype(t) for c, t in COLUMNS.items()}
    )
    out = out.sort_values(["location", "period", "vehicle_id", "frame"], kind="stable", ignore_index=True)
    return out


def derive_leaders(df: pd.DataFrame) -> pd.DataFrame:
    """Fill preceding/following ids and headways from positions: per (location, period, frame,
    lane), the next vehicle ahead by ``local_y_m`` is the leader. Vectorised (one sort)."""
    keys = ["location", "period", "frame", "lane_id"]
    order = np.lexsort(
        (df["local_y_m"].to_numpy(), df["lane_id"].to_numpy(), df["frame"].to_numpy(),
         df["period"].cat.codes.to_numpy(), df["location"].cat.codes.to_numpy())
    )
    s = df.iloc[order]
    grp = np.zeros(len(s), dtype=np.int64)
    for k in keys:
        col = s[k].cat.codes.to_numpy() if isinstance(s[k].dtype, pd.CategoricalDtype) else s[k].to_numpy()
        grp[1:] |= (col[1:] != col[:-1])
    same_next = np.zeros(len(s), bool)
    same_next[:-1] = grp[1:] == 0
    vid = s["vehicle_id"].to_numpy()
    y = s["local_y_m"].to_numpy(np.float64)
    v = s["speed_mps"].to_numpy(np.float64)
    pre = np.zeros(len(s), np.int32)
    fol = np.zeros(len(s), np.int32)
    pre[:-1] = np.where(same_next[:-1], vid[1:], 0)
    fol[1:] = np.where(same_next[:-1], vid[:-1], 0)
    # NGSIM space headway: front of leader minus front of follower (ft there, m here)
    sh = np.full(len(s), np.nan)
    sh[:-1] = np.where(same_next[:-1], y[1:] - y[:-1], np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.where(v > 0.1, sh / v, np.nan)
    out = df.copy()
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    out["preceding_id"] = pre[inv]
    out["following_id"] = fol[inv]
    out["space_headway_m"] = sh[inv].astype("float32")
    out["time_headway_s"] = th[inv].astype("float32")
    return out
