"""Macroscopic traffic figures from a trajectory table, and the real NGSIM space-time fields.

Edie's generalised definitions over a space-time region of length L and duration T, from the
10 Hz rows (each row stands for dt = 0.1 s of one vehicle):

- flow q = total distance travelled / (L T)   [veh/s], distance = sum of speed * dt
- density k = total time spent / (L T)        [veh/m], time = rows * dt
- space-mean speed v = q / k                  [m/s]

The fields use NGSIM's published grid (20 ft x 5 s cells): speed = mean of the speed samples in
a cell (as the published speed field), density and flow by Edie's definitions per cell. The real
fields (NGSIM's ``NGSIM_*_Data.txt.gz``, the folder every ``--macro`` names) are in ft/s, veh/ft and veh/s; :func:`read_real_fields` converts
them to m/s, veh/m and veh/s and cuts each 15-minute period out. The calibration
(:mod:`gen.calibration`) scores runs with these figures.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gen.inputs import load_text_table
from gen.table import FRAME_DT_S, FT_M

CELL_M = 20 * FT_M  # 20 ft, m
CELL_S = 5.0  # s


@dataclass
class Fields:
    """Space-time fields: rows = space cells from upstream, columns = time cells."""

    speed_mps: np.ndarray
    density_vpm: np.ndarray
    flow_vps: np.ndarray
    cell_m: float = CELL_M
    cell_s: float = CELL_S


def edie(table: pd.DataFrame, length_m: float, duration_s: float) -> dict[str, float]:
    """Section figures by Edie's definitions: speed km/h, flow veh/h, density veh/km (all lanes)."""
    dist = float(table["speed_mps"].to_numpy(np.float64).sum() * FRAME_DT_S)  # veh-m
    time = float(len(table) * FRAME_DT_S)  # veh-s
    area = length_m * duration_s
    q, k = dist / area, time / area
    return {"speed_kmh": 3.6 * q / k if k > 0 else float("nan"), "flow_vph": 3600 * q, "density_vpkm": 1000 * k}


def fields(table: pd.DataFrame, length_m: float, duration_s: float, cell_m: float = CELL_M, cell_s: float = CELL_S) -> Fields:
    """20 ft x 5 s fields of one period's table (time from its first frame)."""
    ns, nt = int(np.floor(length_m / cell_m)), int(np.floor(duration_s / cell_s))
    y = table["local_y_m"].to_numpy(np.float64)
    t = table["time_s"].to_numpy(np.float64) - table["time_s"].min()
    v = table["speed_mps"].to_numpy(np.float64)
    i = np.floor(y / cell_m).astype(np.int64)
    j = np.floor(t / cell_s).astype(np.int64)
    ok = (i >= 0) & (i < ns) & (j >= 0) & (j < nt)
    idx = i[ok] * nt + j[ok]
    n = np.bincount(idx, minlength=ns * nt).reshape(ns, nt).astype(np.float64)
    vs = np.bincount(idx, weights=v[ok], minlength=ns * nt).reshape(ns, nt)
    area = cell_m * cell_s
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.where(n > 0, vs / n, np.nan)
    return Fields(speed, n * FRAME_DT_S / area, vs * FRAME_DT_S / area, cell_m, cell_s)


def speed_percentiles(f: Fields) -> dict[str, float]:
    """10th, 50th and 90th percentile of the cell speeds, km/h."""
    s = f.speed_mps[np.isfinite(f.speed_mps)] * 3.6
    if len(s) == 0:
        return {"p10_kmh": float("nan"), "p50_kmh": float("nan"), "p90_kmh": float("nan")}
    p = np.percentile(s, [10, 50, 90])
    return {"p10_kmh": float(p[0]), "p50_kmh": float(p[1]), "p90_kmh": float(p[2])}


def profile_kmh(f: Fields) -> np.ndarray:
    """Along-section speed profile: mean cell speed per space cell, km/h."""
    with np.errstate(invalid="ignore"):
        return np.nanmean(f.speed_mps, axis=1) * 3.6


def band_rows(n_rows: int, lo: float, hi: float) -> np.ndarray:
    """Indices of the space rows whose centres lie within [lo, hi] of the section (fractions)."""
    centre = (np.arange(n_rows) + 0.5) / n_rows
    rows = np.flatnonzero((centre >= lo) & (centre <= hi))
    if len(rows) == 0:
        raise ValueError(f"band {lo:g}-{hi:g} holds no row of a {n_rows}-row field")
    return rows


BLOCK_S = 180.0
"""The time blocks of :func:`block_speed_kmh` in the report and the objective's ``blocks`` term, s."""


def block_speed_kmh(f: Fields, lo: float = 0.0, hi: float = 0.5, block_s: float = BLOCK_S) -> np.ndarray:
    """Mean cell speed, km/h, of the space rows whose centres lie within [``lo``, ``hi``] of the
    section (fractions), per time block of ``block_s`` (the last block may be shorter): how the
    section's traffic moves through the quarter-hour, which the time-averaged profile hides (a
    queue that reaches the upstream end only late). NaN for a block without a sampled cell."""
    n_rows, n_cols = f.speed_mps.shape
    rows = band_rows(n_rows, lo, hi)
    per = max(1, int(round(block_s / f.cell_s)))
    out = []
    with np.errstate(invalid="ignore"):
        for c in range(0, n_cols, per):
            block = f.speed_mps[rows, c:c + per]
            out.append(np.nanmean(block) * 3.6 if np.isfinite(block).any() else np.nan)
    return np.asarray(out, np.float64)


REAL_FILES = {
    ("i80", "0400-0415"): ("NGSIM_US80_4pm", 0),
    ("i80", "0500-0515"): ("NGSIM_US80_5pm", 0),
    ("i80", "0515-0530"): ("NGSIM_US80_5pm", 1),
    ("us101", "0750-0805"): ("NGSIM_US101", 0),
    ("us101", "0805-0820"): ("NGSIM_US101", 1),
    ("us101", "0820-0835"): ("NGSIM_US101", 2),
}


def read_real_fields(macro_dir: str | Path, location: str, period: str) -> Fields:
    """The published real fields of one period (180 five-second columns), SI units."""
    stem, k = REAL_FILES[(location, period)]
    d = Path(macro_dir)

    def load(what: str) -> np.ndarray:  # (space rows, this period's 180 columns); ValueError if it is not one
        path = d / f"{stem}_{what}_Data.txt.gz"
        a = load_text_table(path, "a real NGSIM field")
        if a.shape[1] < 180 * (k + 1) or a.shape[0] < 2:
            raise ValueError(f"{path}: {a.shape[0]} x {a.shape[1]} values, not a field of {180 * (k + 1)} "
                             f"five-second columns")
        return a[:, 180 * k:180 * (k + 1)]

    v = load("Velocity") * FT_M  # ft/s -> m/s
    rho = load("Density") / FT_M  # veh/ft -> veh/m
    q = load("Flow")
    return Fields(v, rho, q)


def field_figures(f: Fields) -> dict[str, float]:
    """Section figures of a field: Edie over all cells (mean flow / mean density)."""
    q, k = float(np.nanmean(f.flow_vps)), float(np.nanmean(f.density_vpm))
    return {"speed_kmh": 3.6 * q / k, "flow_vph": 3600 * q, "density_vpkm": 1000 * k, **speed_percentiles(f)}


def table_figures(table: pd.DataFrame, length_m: float, duration_s: float) -> dict[str, float]:
    """Section figures of a table on the real fields' grid (whole 20 ft cells of the section)."""
    f = fields(table, length_m, duration_s)
    return {**field_figures(f), **{f"edie_{k}": v for k, v in edie(table, length_m, duration_s).items()}}


def headway_figures(time_headway_s: np.ndarray, space_headway_m: np.ndarray) -> dict[str, float]:
    """10th/50th/90th percentiles of time headway (s, below 30 s) and spacing (m, below 200 m):
    the car-following targets, for a table's lanes 1-3 and for the real I-80 pairs alike."""
    th = np.asarray(time_headway_s, np.float64)
    sp = np.asarray(space_headway_m, np.float64)
    th, sp = th[np.isfinite(th) & (th < 30)], sp[np.isfinite(sp) & (sp < 200)]
    out = {}
    for name, v in (("th", th), ("sp", sp)):
        for q in (10, 50, 90):
            out[f"{name}_p{q}"] = float(np.percentile(v, q)) if len(v) else float("nan")
    return out


def table_headways(table) -> dict[str, float]:
    """:func:`headway_figures` of a table's followers in lanes 1-3 (the lanes of the I-80 pairs)."""
    s = table[(table["lane_id"] <= 3) & (table["preceding_id"] > 0)]
    return headway_figures(s["time_headway_s"].to_numpy(), s["space_headway_m"].to_numpy())


def pairs_headways(pairs) -> dict[str, float]:
    """:func:`headway_figures` of the real car-following pairs file."""
    return headway_figures(pairs["time_headway"].to_numpy(), pairs["space_headway"].to_numpy())


def read_pairs(path: str | Path, flag: str = "--pairs"):
    """The real car-following pairs parquet, checked where it is opened: readable, with the
    headway columns, rows, and finite headway figures (an empty or all-missing file would report
    "nan"); :class:`gen.inputs.InputError` naming ``flag`` and the file otherwise."""
    from gen.inputs import InputError, read_parquet

    try:
        pairs = read_parquet(path, "a car-following pairs parquet", ("time_headway", "space_headway"))
    except InputError as e:
        raise InputError(f"{flag}: {e}") from None
    figures = pairs_headways(pairs)
    if not all(np.isfinite(v) for v in figures.values()):
        raise InputError(f"{flag}: {path}: no usable headway rows (its headway figures are not finite)")
    return pairs


AUX_LANES = {"us101": 6}
"""Sites whose lanes from this number up are auxiliary and ramp lanes (US-101: 6, 7, 8)."""

LANE_FIELDS = {"us101": ("1", "2", "3", "4", "5", "678")}
"""Sites with published per-lane density fields (``NGSIM_US101_Lane<k>_Density_Data.txt.gz``):
the mainline lanes one by one, then the auxiliary and ramp lanes together."""


def macro_files(location: str, period: str) -> list[str]:
    """The names of the published files a period's comparison reads (:func:`read_real_fields`,
    and :func:`lane_shares` where the site has per-lane fields)."""
    stem, _ = REAL_FILES[(location, period)]
    names = [f"{stem}_{q}_Data.txt.gz" for q in ("Velocity", "Density", "Flow")]
    return names + [f"NGSIM_US101_Lane{lane}_Density_Data.txt.gz" for lane in LANE_FIELDS.get(location, ())]


def check_fields(macro_dir: str | Path, periods, flag: str = "--macro") -> None:
    """Every published file the ``periods`` ((location, period) pairs) read is in ``macro_dir``
    and opens as a finite table of numbers (a truncated ``.gz`` is found here, before any run):
    :class:`gen.inputs.InputError` naming ``flag`` and the file otherwise."""
    from gen.inputs import InputError

    d = Path(macro_dir)
    if not d.is_dir():
        raise InputError(f"{flag} {d}: not a folder")
    for loc, per in periods:
        missing = [f for f in macro_files(loc, per) if not (d / f).is_file()]
        if missing:
            raise InputError(f"{flag} {d}: lacks {', '.join(missing)} ({loc}:{per})")
    for f in sorted({f for loc, per in periods for f in macro_files(loc, per)}):
        try:
            load_text_table(d / f, "a real NGSIM field")
        except InputError as e:
            raise InputError(f"{flag}: {e}") from None


def lane_shares(table, macro_dir: str | Path, location: str, period: str) -> tuple[np.ndarray, np.ndarray]:
    """Share of vehicle time per lane group of :data:`LANE_FIELDS` (US-101: lanes 1, 2, 3, 4, 5 and
    6-8 together), simulated (rows of ``table``) and real (the published per-lane density fields,
    each lane's mean density against their sum)."""
    first = AUX_LANES[location]
    lanes = np.minimum(table["lane_id"].to_numpy(np.int64), first)
    n = np.bincount(lanes, minlength=first + 1)[1:first + 1].astype(np.float64)
    sim = n / n.sum() if n.sum() > 0 else np.full(first, np.nan)
    return sim, _real_lane_shares(str(macro_dir), location, period)


@functools.lru_cache(maxsize=8)
def _real_lane_shares(macro_dir: str, location: str, period: str) -> np.ndarray:
    """The real shares of :func:`lane_shares`, read once per process (six gzipped fields; their
    columns are 10 s cells, the three periods one after another)."""
    k = REAL_FILES[(location, period)][1]
    dens = []
    for lane in LANE_FIELDS[location]:
        a = load_text_table(Path(macro_dir) / f"NGSIM_US101_Lane{lane}_Density_Data.txt.gz", "a real NGSIM field")
        n = a.shape[1]
        dens.append(a[:, int(k * n / 3): int((k + 1) * n / 3)].mean())
    dens = np.asarray(dens)
    out = dens / dens.sum()
    out.flags.writeable = False
    return out
