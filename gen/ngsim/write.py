"""The raw NGSIM writer: the canonical table as NGSIM's 18-column text file (feet), so a simulated
run can be read by tools made for the real files (``gen-scenes --ngsim-txt``) and read back by
:func:`gen.ngsim.read.read_raw`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gen.ngsim.fileformat import NO_HEADWAY, RECORDING_DAY_MS, period_start_ms
from gen.output import atomic_path
from gen.table import FT_M


def write_raw(table: pd.DataFrame, path: str | Path) -> None:
    """The canonical table in NGSIM's 18-column raw text format (feet), atomically.

    ``Global_Time`` is the recording day's clock time of the period's start plus 100 ms per frame
    (so ``Global_Time - 100*Frame_ID`` tells the period as in the real files); ``Global_X/Y`` carry
    the local coordinates, since a simulated run has no state-plane position.
    """
    path = Path(path)
    t = table.sort_values(["location", "period", "vehicle_id", "frame"], kind="stable")
    loc = t["location"].astype(str).to_numpy()
    per = t["period"].astype(str).to_numpy()
    base = np.zeros(len(t), np.int64)
    for (lo, pe) in set(zip(loc, per)):
        sel = (loc == lo) & (per == pe)
        try:
            base[sel] = period_start_ms(lo, pe)
        except ValueError:
            base[sel] = RECORDING_DAY_MS.get(lo, 0)
    frame = t["frame"].to_numpy(np.int64)
    total = t.groupby(["location", "period", "vehicle_id"], observed=True)["frame"].transform("size").to_numpy()
    pre = t["preceding_id"].to_numpy()
    th = t["time_headway_s"].to_numpy(np.float64)
    sh = t["space_headway_m"].to_numpy(np.float64)
    cols = [
        t["vehicle_id"].to_numpy(), frame, total, base + 100 * frame,
        t["local_x_m"].to_numpy(np.float64) / FT_M, t["local_y_m"].to_numpy(np.float64) / FT_M,
        t["local_x_m"].to_numpy(np.float64) / FT_M, t["local_y_m"].to_numpy(np.float64) / FT_M,
        t["length_m"].to_numpy(np.float64) / FT_M, t["width_m"].to_numpy(np.float64) / FT_M,
        t["v_class"].to_numpy(), t["speed_mps"].to_numpy(np.float64) / FT_M,
        t["accel_mps2"].to_numpy(np.float64) / FT_M, t["lane_id"].to_numpy(), pre,
        t["following_id"].to_numpy(), np.where(np.isfinite(sh), sh / FT_M, 0.0),
        np.where(np.isfinite(th), th, NO_HEADWAY),
    ]
    fmt = ["%d", "%d", "%d", "%d", "%.3f", "%.3f", "%.3f", "%.3f", "%.2f", "%.2f", "%d", "%.2f", "%.2f",
           "%d", "%d", "%d", "%.2f", "%.2f"]
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        block = 200_000
        for s in range(0, len(t), block):
            chunk = np.column_stack([np.asarray(c[s : s + block], dtype=np.float64) for c in cols])
            np.savetxt(fh, chunk, fmt=fmt, delimiter=" ")
