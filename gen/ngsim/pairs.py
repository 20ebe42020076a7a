"""Reader of the real I-80 car-following pairs file onto the canonical trajectory table.

The pairs file (``i80_0400-0415_carfollowing_pairs.parquet``: the EMD-smoothed I-80 4:00-4:15 pm
data, metres, 10 Hz, one row per follower and frame with its leader joined) is the real
material for car following on I-80. :func:`pairs_table` keeps the followers' own rows as canonical
rows, so the behaviour figures (:mod:`gen.traffic.behaviour`) read it as they read any table. A follower
that appears under two leaders at one frame keeps its first row (its own position is the same).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gen.table import FRAME_DT_S, V_CLASS, categorical, conform

PAIRS_COLUMNS = ("vehicle_id", "frame_id", "local_x", "local_y", "v_length", "v_width", "v_class", "v_vel",
                 "v_acc", "lane_id", "preceding", "space_headway", "time_headway")
"""The columns of the pairs file :func:`pairs_table` reads."""


def pairs_table(pairs: pd.DataFrame, location: str = "i80", period: str = "0400-0415") -> pd.DataFrame:
    """The followers of a pairs frame as a canonical table (``ValueError`` naming what is missing)."""
    missing = [c for c in PAIRS_COLUMNS if c not in pairs.columns]
    if missing:
        raise ValueError(f"pairs file lacks columns {missing}")
    if len(pairs) == 0:
        raise ValueError("pairs file holds no rows")
    num = {c: pd.to_numeric(pairs[c].astype(str) if isinstance(pairs[c].dtype, pd.CategoricalDtype) else pairs[c])
           for c in PAIRS_COLUMNS}
    df = pd.DataFrame({c: np.asarray(v) for c, v in num.items()})
    df = df.drop_duplicates(["vehicle_id", "frame_id"], keep="first")
    n = len(df)
    frame = df["frame_id"].to_numpy()
    if not np.all(frame == np.round(frame)):
        raise ValueError("pairs file: frame_id holds non-integer values")
    out = pd.DataFrame({
        "location": categorical(location, n), "period": categorical(period, n),
        "vehicle_id": df["vehicle_id"].to_numpy(), "frame": frame,
        "time_s": frame * FRAME_DT_S,
        "local_x_m": df["local_x"].to_numpy(), "local_y_m": df["local_y"].to_numpy(),
        "speed_mps": df["v_vel"].to_numpy(), "accel_mps2": df["v_acc"].to_numpy(),
        "lane_id": df["lane_id"].to_numpy(), "length_m": df["v_length"].to_numpy(),
        "width_m": df["v_width"].to_numpy(),
        "v_class": np.where(np.isin(df["v_class"].to_numpy(), list(V_CLASS.values())), df["v_class"].to_numpy(), 2),
        "preceding_id": df["preceding"].to_numpy(), "following_id": 0,
        "space_headway_m": df["space_headway"].to_numpy(), "time_headway_s": df["time_headway"].to_numpy(),
        "flagged": False,
    })
    return conform(out)
