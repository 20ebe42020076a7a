"""NGSIM readers: adapters from the public files onto the canonical table.

Readers (all return the canonical table of :mod:`gen.table`, SI units, plus a :class:`ReadSummary`):

- the per-location raw text files: 18 whitespace-separated columns, no header, feet
  (``trajectories-0400-0415.txt``, ``trajectories-0750am-0805am.txt``), plain, ``.gz`` or ``.zip``;
- the data.transportation.gov export: one CSV with a header of 25 columns, all four locations
  (``Location`` column), column names in either case, rows unsorted, exact duplicate rows;
- the partial metric files (``local_x(m)``-style columns, metres, lanes dropped), as shipped in
  ``shared/ngsim/us101_subset_metric.csv.gz``.

Periods are told apart by ``Global_Time - 100 * Frame_ID`` (constant within a period), matched to
the NGSIM period that starts within 5 minutes of it (:func:`gen.ngsim.fileformat.period_from_start`).

Bad input (a missing or NaN value, text, a truncated line, feet given as metres) raises
:class:`NgsimFormatError` naming the file, line and column: no row is rejected silently. The one
repair, dropping exact duplicate rows, is counted in the :class:`ReadSummary`.
"""

from __future__ import annotations

import dataclasses
import gzip
import io
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gen.ngsim.fileformat import EXPORT_EXTRA, LOCATIONS, NO_HEADWAY, RAW_COLUMNS, period_from_start
from gen.table import FRAME_DT_S, FT_M, categorical, conform, derive_leaders


class NgsimFormatError(ValueError):
    """Input that is not a valid NGSIM file; the message names file, line and column."""


@dataclass
class ReadSummary:
    """What a read found and did."""

    files: list[str] = field(default_factory=list)
    rows_read: int = 0
    rows_kept: int = 0
    duplicates_dropped: int = 0
    rows_rejected: dict[str, int] = field(default_factory=dict)
    """Always empty: no row is rejected, a bad one stops the read (:class:`NgsimFormatError`).
    Kept so that ``meta.json``'s ``summary`` keeps the keys it has always had."""
    other_locations_skipped: int = 0
    other_periods_skipped: int = 0
    """Rows of periods other than the one asked for (``gen-ngsim --period``), not counted in
    ``rows_kept``, ``periods`` and ``vehicles``."""
    periods: dict[str, int] = field(default_factory=dict)
    vehicles: int = 0
    lanes_from_local_x: bool = False
    smoothing: str = "none"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------- opening files


def _open_text(path: Path) -> tuple[str, bytes]:
    """(display name, raw bytes) of a plain, gzip or single-member zip file."""
    if not path.exists():
        raise NgsimFormatError(f"{path}: no such file")
    if path.is_dir():
        raise NgsimFormatError(f"{path}: is a directory, not an NGSIM file (give the files in it)")
    data = path.read_bytes()
    name = str(path)
    if data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as e:
            raise NgsimFormatError(f"{path}: truncated or corrupt gzip file ({e})") from None
    elif data[:4] == b"PK\x03\x04":
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as zf:
                names = [n for n in zf.namelist() if n.lower().endswith((".txt", ".csv"))]
                if len(names) != 1:
                    raise NgsimFormatError(f"{path}: expected one .txt/.csv member, found {names}")
                data = zf.read(names[0])
        except (zipfile.BadZipFile, EOFError, OSError) as e:
            raise NgsimFormatError(f"{path}: truncated or corrupt zip file ({e})") from None
        name = f"{path}!{names[0]}"
    if not data or data.isspace():  # as ``not data.strip()``, without a copy of the file
        raise NgsimFormatError(f"{name}: empty file")
    if b"\x00" in data[:65536]:
        raise NgsimFormatError(f"{name}: a binary file, not NGSIM text (raw .txt, CSV export or metric subset)")
    try:
        data.isascii() or data.decode("utf-8")  # ASCII (NGSIM's own files) is UTF-8: no decoded copy made
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise NgsimFormatError(f"{name}: line {line}: not text (byte {e.start} is not UTF-8): a damaged file?") from None
    return name, data


def _first_line(data: bytes) -> str:
    end = data.find(b"\n")
    return data[: end if end >= 0 else len(data)].decode("utf-8", "replace")


# ---------------------------------------------------------------- parsing and checks


def _check_numeric(df: pd.DataFrame, name: str, header_lines: int) -> pd.DataFrame:
    """Every column numeric; the first bad cell named by line (1-based, in the file) and column."""
    out = {}
    for col in df.columns:
        s = df[col]
        if s.dtype.kind in "if":
            out[col] = s
            continue
        num = pd.to_numeric(s, errors="coerce")
        txt = s.astype(str).str.strip()
        bad = num.isna() & s.notna() & (txt != "") & ~txt.str.lower().isin(["nan", "na", "null"])
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise NgsimFormatError(
                f"{name}: line {i + 1 + header_lines}, column {col!r}: not a number: {s.iloc[i]!r}"
            )
        out[col] = num
    return pd.DataFrame(out)


def _memory_file(data: bytes) -> int | None:
    """A private in-memory file holding ``data`` (Linux ``memfd``, sealed against change), open for
    reading by path as ``/proc/self/fd/N``; None where the system has none."""
    if not hasattr(os, "memfd_create") or not os.path.isdir("/proc/self/fd"):
        return None
    try:
        fd = os.memfd_create("ngsim-text", os.MFD_CLOEXEC | getattr(os, "MFD_ALLOW_SEALING", 0))
    except OSError:
        return None
    try:
        view, done = memoryview(data), 0
        while done < len(view):
            done += os.write(fd, view[done:])
        import fcntl

        if hasattr(fcntl, "F_ADD_SEALS"):
            fcntl.fcntl(fd, fcntl.F_ADD_SEALS, fcntl.F_SEAL_SHRINK | fcntl.F_SEAL_GROW | fcntl.F_SEAL_WRITE | fcntl.F_SEAL_SEAL)
    except OSError:
        os.close(fd)
        return None
    return fd


def _read_text(data: bytes, **kw) -> pd.DataFrame:
    """``pandas.read_csv`` of ``data``: by path from a private in-memory copy (:func:`_memory_file`),
    where pandas' parallel reader for local files runs (on two cores, a 1.2 M-row file: 0.53 s
    against 0.64 s from a buffer, ``bench/data_path_bench.py``), else from a buffer. Either way exactly these bytes are parsed."""
    fd = _memory_file(data)
    if fd is None:
        return pd.read_csv(io.BytesIO(data), **kw)
    try:
        return pd.read_csv(f"/proc/self/fd/{fd}", compression=None, **kw)
    finally:
        os.close(fd)


def _parse_raw(name: str, data: bytes) -> pd.DataFrame:
    """The 18-column whitespace format. The C parser reads the whole file at once
    (:func:`_read_text`); only when it reports a problem (a long line, or empty trailing cells from
    a short one, or text) is the file scanned line by line to name the line."""
    try:
        # no dtype forced: integer columns parse as int64, faster than floats
        df = _read_text(data, sep=r"\s+", header=None, names=RAW_COLUMNS, engine="c")
        if all(t.kind in "iuf" for t in df.dtypes) and not df.isna().to_numpy().any():
            return df
    except (ValueError, pd.errors.ParserError):
        pass
    lines = data.decode("utf-8", "replace").splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    counts = np.fromiter((len(ln.split()) for ln in lines), dtype=np.int32, count=len(lines))
    wrong = np.flatnonzero(counts != len(RAW_COLUMNS))
    if len(wrong):
        i = int(wrong[0])
        what = "truncated line" if counts[i] < len(RAW_COLUMNS) else "extra column"
        raise NgsimFormatError(
            f"{name}: line {i + 1}: {what}: {counts[i]} fields, expected {len(RAW_COLUMNS)} "
            f"({' '.join(RAW_COLUMNS)})"
        )
    df = pd.read_csv(io.BytesIO(data), sep=r"\s+", header=None, names=RAW_COLUMNS, engine="c", dtype=str)
    return _check_numeric(df, name, 0)


def _parse_csv(name: str, data: bytes) -> tuple[pd.DataFrame, str]:
    """A CSV with a header: the 25-column export or the metric subset. Returns (frame, kind)."""
    try:
        df = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise NgsimFormatError(f"{name}: not a valid CSV: {e}") from None
    cols = {c.strip().lower(): c for c in df.columns}
    if "local_x(m)" in cols:
        kind = "metric"
        need = ["period", "vehicle_id", "frame_id", "global_time", "local_x(m)", "local_y(m)", "v_vel(m)", "v_acc(m)"]
    else:
        kind = "export"
        need = [c.lower() for c in RAW_COLUMNS + EXPORT_EXTRA]
    missing = [c for c in need if c not in cols]
    if missing:
        raise NgsimFormatError(f"{name}: line 1: missing column(s) {missing}")
    if kind == "export":
        extra = [c for c in cols if c not in need]
        if extra:
            raise NgsimFormatError(f"{name}: line 1: unexpected column(s) {extra}")
    df = df.rename(columns={orig: low for low, orig in cols.items()})
    # a last line cut short leaves empty cells in the trailing columns
    if len(df):
        last = df.iloc[-1]
        if (last.astype(str).str.strip() == "").sum() > 0 and kind == "export":
            numeric_cols = [c.lower() for c in RAW_COLUMNS]
            if (last[numeric_cols].astype(str).str.strip() == "").any():
                raise NgsimFormatError(f"{name}: line {len(df) + 1}: truncated line (empty fields)")
    return df, kind


def _check_units(df: pd.DataFrame, name: str, metres: bool, header_lines: int) -> None:
    """Value ranges that tell feet from metres: a freeway section is < 700 m (2,300 ft) long and
    < 35 m (115 ft) wide; speeds below 50 m/s (164 ft/s)."""
    y = df["Local_Y"].to_numpy()
    x = df["Local_X"].to_numpy()
    v = df["v_Vel"].to_numpy()
    limits = (800.0, 40.0, 60.0) if metres else (2700.0, 130.0, 200.0)
    unit = "metres" if metres else "feet"
    for arr, col, lim in ((y, "Local_Y", limits[0]), (x, "Local_X", limits[1]), (v, "v_Vel", limits[2])):
        bad = np.flatnonzero(np.abs(arr) > lim)
        if len(bad):
            i = int(bad[0])
            hint = " (feet given where metres are declared?)" if metres else ""
            raise NgsimFormatError(
                f"{name}: line {i + 1 + header_lines}, column {col!r}: {arr[i]} is out of range for "
                f"{unit} (|value| <= {lim}){hint}"
            )


INT32_MAX = 2**31 - 1

COLUMN_BOUNDS: dict[str, tuple[float, float, bool, bool]] = {
    # column: (lowest, highest, whole numbers, a length in feet (scaled to metres in metric files))
    "Vehicle_ID": (1, INT32_MAX, True, False),  # ids from 1; the table holds int32
    "Frame_ID": (0, INT32_MAX, True, False),  # 10 Hz frames, restarting each period
    "Total_Frames": (0, INT32_MAX, True, False),
    "Global_Time": (0, 10**14, True, False),  # ms since 1970
    "Local_X": (-130.0, 130.0, False, True),  # lateral: a section is < 115 ft wide
    "Local_Y": (-2700.0, 2700.0, False, True),  # longitudinal: a section is < 2,300 ft long
    "Global_X": (-1e8, 1e8, False, False),  # state-plane feet (about 6e6), unused by the table
    "Global_Y": (-1e8, 1e8, False, False),
    "v_Length": (0.0, 100.0, False, True),  # the longest trucks are about 80 ft
    "v_Width": (0.0, 20.0, False, True),
    "v_Class": (1, 3, True, False),  # 1 motorcycle, 2 auto, 3 truck
    "v_Vel": (0.0, 200.0, False, True),  # ft/s, about 220 km/h
    "v_Acc": (-100.0, 100.0, False, True),  # ft/s^2, about 3 g either way
    "Lane_ID": (1, 20, True, False),  # freeway lanes, ramps and shoulder: 1-9 in the files
    "Preceding": (0, INT32_MAX, True, False),  # 0: none
    "Following": (0, INT32_MAX, True, False),
    "Space_Headway": (0.0, 10_000.0, False, True),  # ft; 0: none
    "Time_Headway": (0.0, NO_HEADWAY, False, False),  # s; 9999.99: none
}
"""The physical bounds of every raw NGSIM column (feet, seconds): a value outside them, a value
that is not finite, or a fraction in a whole-number column stops the read with its file, line and
column named, before any cast (a cast would wrap or truncate it without a word)."""


def _check_values(df: pd.DataFrame, name: str, header_lines: int, metres: bool) -> None:
    """Every column finite, within :data:`COLUMN_BOUNDS` and, where whole numbers, integral."""
    for col, (lo, hi, whole, length) in COLUMN_BOUNDS.items():
        if col not in df:
            continue
        a = df[col].to_numpy()
        if a.dtype.kind not in "iu":
            a = a.astype(np.float64)
        if length and metres:
            lo, hi = lo * FT_M, hi * FT_M
        with np.errstate(invalid="ignore"):
            bad = ~((a >= lo) & (a <= hi)) if a.dtype.kind in "iu" else ~(np.isfinite(a) & (a >= lo) & (a <= hi))
            if whole and a.dtype.kind == "f":
                bad |= np.isfinite(a) & (a != np.floor(a))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            v = a[i]
            if a.dtype.kind == "f" and not np.isfinite(v):
                why = "missing or NaN value" if np.isnan(v) else f"{v} is not finite"
            elif whole and a.dtype.kind == "f" and v != np.floor(v):
                why = f"{v!r} is not a whole number"
            else:
                unit = "m" if length and metres else ("ft" if length else "")
                why = f"{v!r} is outside [{lo:g}, {hi:g}]{' ' + unit if unit else ''}"
            raise NgsimFormatError(f"{name}: line {i + 1 + header_lines}, column {col!r}: {why}")


def _check_nan(df: pd.DataFrame, name: str, header_lines: int, cols: list[str]) -> None:
    for col in cols:
        bad = np.flatnonzero(~np.isfinite(df[col].to_numpy(np.float64)))
        if len(bad):
            i = int(bad[0])
            raise NgsimFormatError(f"{name}: line {i + 1 + header_lines}, column {col!r}: missing or NaN value")


def _check_frames(df: pd.DataFrame, pcode: np.ndarray, name: str, header_lines: int) -> None:
    """Within a vehicle and period the frames of the file's row order must not run backwards
    (raw files are sorted by vehicle then frame); exports are unsorted and skip this check."""
    key = pcode.astype(np.int64) * 10_000_000 + df["Vehicle_ID"].to_numpy(np.int64)
    fr = df["Frame_ID"].to_numpy(np.int64)
    same = key[1:] == key[:-1]
    back = np.flatnonzero(same & (fr[1:] <= fr[:-1]))
    if len(back):
        i = int(back[0]) + 1
        raise NgsimFormatError(
            f"{name}: line {i + 1 + header_lines}, column 'Frame_ID': frame {fr[i]} of vehicle "
            f"{int(df['Vehicle_ID'].iloc[i])} does not follow frame {fr[i - 1]} (sequence jumps backwards)"
        )


# ---------------------------------------------------------------- the adapter


def _to_table(df: pd.DataFrame, location: str, periods, metres: bool) -> pd.DataFrame:
    """Raw NGSIM columns (feet unless ``metres``) -> canonical table."""
    k = 1.0 if metres else FT_M
    th = df["Time_Headway"].to_numpy(np.float64)
    sh = df["Space_Headway"].to_numpy(np.float64) * k
    pre = df["Preceding"].to_numpy(np.int64)
    f32 = np.float32
    out = pd.DataFrame({  # the canonical dtypes directly (conform then has nothing to copy)
        "location": categorical(location, len(df)),
        "period": periods,
        "vehicle_id": df["Vehicle_ID"].to_numpy(np.int32),
        "frame": df["Frame_ID"].to_numpy(np.int32),
        "time_s": df["Frame_ID"].to_numpy(np.float64) * FRAME_DT_S,
        "local_x_m": (df["Local_X"].to_numpy(np.float64) * k).astype(f32),
        "local_y_m": (df["Local_Y"].to_numpy(np.float64) * k).astype(f32),
        "speed_mps": (df["v_Vel"].to_numpy(np.float64) * k).astype(f32),
        "accel_mps2": (df["v_Acc"].to_numpy(np.float64) * k).astype(f32),
        "lane_id": df["Lane_ID"].to_numpy(np.int8),
        "length_m": (df["v_Length"].to_numpy(np.float64) * k).astype(f32),
        "width_m": (df["v_Width"].to_numpy(np.float64) * k).astype(f32),
        "v_class": df["v_Class"].to_numpy(np.int8),
        "preceding_id": pre.astype(np.int32),
        "following_id": df["Following"].to_numpy(np.int32),
        "space_headway_m": np.where(pre > 0, sh, np.nan).astype(f32),
        "time_headway_s": np.where((th >= NO_HEADWAY - 0.01) | (pre <= 0), np.nan, th).astype(f32),
        "flagged": np.zeros(len(df), bool),
    })
    return out


def _periods(df: pd.DataFrame, location: str, name: str, header_lines: int, period: str | None):
    """(codes, names): each row's period as an index into ``names`` (sorted, so chronological)."""
    const = df["Global_Time"].to_numpy(np.int64) - 100 * df["Frame_ID"].to_numpy(np.int64)
    inv, uniq = pd.factorize(const)
    per_const = []
    for j, c in enumerate(uniq):
        p = period or period_from_start(location, int(c))
        if p is None:
            i = int(np.flatnonzero(inv == j)[0])
            raise NgsimFormatError(
                f"{name}: line {i + 1 + header_lines}, column 'Global_Time': period cannot be told "
                f"(Global_Time - 100*Frame_ID = {c} starts at no NGSIM period of {location}: Global_Time is not in ms since 1970, or the file is not a recorded period's)"
            )
        per_const.append(p)
    names = sorted(set(per_const))
    lut = np.array([names.index(p) for p in per_const], np.int64)
    return lut[inv], names


def read_raw(path: str | Path, location: str | None = None, period: str | None = None,
             opened: tuple[str, bytes] | None = None) -> tuple[pd.DataFrame, ReadSummary]:
    """An 18-column raw text file (feet), plain, gzip or zip (``opened``: its name and bytes, where
    the caller has read them already)."""
    path = Path(path)
    name, data = opened or _open_text(path)
    first = _first_line(data).split()
    if first and not first[0].replace(".", "").isdigit():
        raise NgsimFormatError(f"{name}: line 1: a header line; raw NGSIM files have none (is this the CSV export?)")
    location = location or _location_from_name(path)
    df = _parse_raw(name, data)
    summary = ReadSummary(files=[name], rows_read=len(df))
    table, summary = _finish(df, name, location, period, metres=False, header_lines=0, summary=summary, sorted_input=True)
    summary.rows_kept = len(table)
    summary.vehicles = int(table.groupby("period", observed=True)["vehicle_id"].nunique().sum())
    return conform(table), summary


def _location_from_name(path: Path) -> str:
    s = str(path).lower().replace("_", "-")
    for key in ("i-80", "us-101", "i80", "us101"):
        if key in s:
            return LOCATIONS[key]
    if "0400" in s or "0500" in s or "0515" in s:
        return "i80"
    if "0750" in s or "0805" in s or "0820" in s:
        return "us101"
    raise NgsimFormatError(f"{path}: location cannot be told from the file name; pass --location")


def _finish(df, name, location, period, metres, header_lines, summary, sorted_input):
    """Checks, period labels, duplicate handling and sorting in one pass over a sort key."""
    if location not in ("i80", "us101"):
        raise NgsimFormatError(f"{name}: unknown location {location!r}")
    if len(df) == 0:
        raise NgsimFormatError(f"{name}: no data rows")
    _check_nan(df, name, header_lines, ["Vehicle_ID", "Frame_ID", "Global_Time", "Local_X", "Local_Y", "v_Vel", "Lane_ID"])
    _check_units(df, name, metres, header_lines)
    _check_values(df, name, header_lines, metres)
    pcode, pnames = _periods(df, location, name, header_lines, period)
    if sorted_input:
        _check_frames(df, pcode, name, header_lines)
    vid = df["Vehicle_ID"].to_numpy(np.int64)
    fr = df["Frame_ID"].to_numpy(np.int64)
    key = (pcode * (int(vid.max()) + 1) + vid) * (int(fr.max()) + 1) + fr
    if (key[1:] > key[:-1]).all():  # the raw files' own order: sorted, no repeats
        return _to_table(df, location, _periods_counted(pcode, pnames, summary), metres), summary
    order = np.argsort(key, kind="stable")  # file order kept among equal keys
    ks = key[order]
    again = np.zeros(len(ks), bool)
    again[1:] = ks[1:] == ks[:-1]  # the same (period, vehicle, frame) as the row before it
    if again.any():
        later, earlier = order[again], order[np.flatnonzero(again) - 1]
        a = df.iloc[later].to_numpy(np.float64)
        b = df.iloc[earlier].to_numpy(np.float64)
        same = ((a == b) | (np.isnan(a) & np.isnan(b))).all(axis=1)
        if not same.all():
            i = int(later[~same].min())
            raise NgsimFormatError(
                f"{name}: line {i + 1 + header_lines}: vehicle {int(vid[i])} has two different rows for frame {int(fr[i])}"
            )
        summary.duplicates_dropped += int(again.sum())
    sel = order[~again]
    periods = _periods_counted(pcode[sel], pnames, summary)
    return _to_table(df.iloc[sel].reset_index(drop=True), location, periods, metres), summary


def _periods_counted(codes: np.ndarray, names: list[str], summary: ReadSummary) -> pd.Categorical:
    """The rows' period column, with the rows per period added to ``summary``."""
    for j, n in enumerate(np.bincount(codes, minlength=len(names))):
        if n:
            summary.periods[names[j]] = summary.periods.get(names[j], 0) + int(n)
    return pd.Categorical.from_codes(codes, names)


def read_export(path: str | Path, location: str | None = None, period: str | None = None,
                opened: tuple[str, bytes] | None = None) -> tuple[pd.DataFrame, ReadSummary]:
    """The data.transportation.gov CSV export (25 columns, feet). ``location`` picks one of the
    freeway locations; without it every I-80 and US-101 row is read (``opened`` as for :func:`read_raw`)."""
    path = Path(path)
    name, data = opened or _open_text(path)
    raw, kind = _parse_csv(name, data)
    if kind != "export":
        raise NgsimFormatError(f"{name}: line 1: this is a metric subset file, not the 25-column export")
    summary = ReadSummary(files=[name], rows_read=len(raw))
    loc_col = raw["location"].str.strip().str.lower()
    parts = []
    for loc_name, loc in (("i-80", "i80"), ("us-101", "us101")):
        if location and loc != location:
            continue
        sel = (loc_col == loc_name).to_numpy()
        if not sel.any():
            continue
        sub = raw.loc[sel, [c.lower() for c in RAW_COLUMNS]]
        sub.columns = RAW_COLUMNS
        num = _check_numeric(sub.reset_index(drop=True).replace("", np.nan), name, 1)
        try:
            t, _ = _finish(num.reset_index(drop=True), name, loc, period, metres=False, header_lines=1,
                           summary=summary, sorted_input=False)
        except NgsimFormatError as e:
            raise NgsimFormatError(str(e) + f" (line numbers count the {loc_name} rows only)") from None
        parts.append(t)
    known = loc_col.isin(["i-80", "us-101"]).sum()
    summary.other_locations_skipped = int(len(raw) - known)
    if not parts:
        raise NgsimFormatError(f"{name}: no I-80 or US-101 rows (Location column)")
    table = conform(pd.concat(parts, ignore_index=True))
    summary.rows_kept = len(table)
    return table, summary


# US-101 lane centres (m from the left edge) of the metric subset: lanes are recovered from local_x
US101_LANE_CENTRES_M = np.array([2.1, 5.7, 9.2, 12.6, 16.0])


def lanes_from_local_x(local_x_m: np.ndarray, centres_m: np.ndarray) -> np.ndarray:
    """Nearest lane centre -> NGSIM lane number (1 = leftmost); beyond the last lane by more than
    half a lane gives the next number (the auxiliary lane)."""
    d = np.abs(local_x_m[:, None] - centres_m[None, :])
    lane = d.argmin(axis=1) + 1
    width = np.diff(centres_m).mean()
    lane = np.where(local_x_m > centres_m[-1] + width / 2, len(centres_m) + 1, lane)
    return lane.astype(np.int64)


def read_metric_subset(path: str | Path, location: str = "us101", period: str | None = None,
                       opened: tuple[str, bytes] | None = None) -> tuple[pd.DataFrame, ReadSummary]:
    """The partial metric files (``local_x(m)`` columns, metres, no lane/class/length; ``opened``
    as for :func:`read_raw`)."""
    path = Path(path)
    name, data = opened or _open_text(path)
    raw, kind = _parse_csv(name, data)
    if kind != "metric":
        raise NgsimFormatError(f"{name}: line 1: not a metric subset file (no 'local_x(m)' column)")
    summary = ReadSummary(files=[name], rows_read=len(raw), lanes_from_local_x=True)
    cols = {"vehicle_id": "Vehicle_ID", "frame_id": "Frame_ID", "global_time": "Global_Time",
            "local_x(m)": "Local_X", "local_y(m)": "Local_Y", "v_vel(m)": "v_Vel", "v_acc(m)": "v_Acc",
            "space_headway(m)": "Space_Headway", "time_headway": "Time_Headway"}
    sub = raw[[c for c in cols if c in raw.columns]].rename(columns=cols)
    num = _check_numeric(sub.replace("", np.nan), name, 1)
    for c in ("Space_Headway", "Time_Headway"):
        if c not in num:
            num[c] = np.nan
    num["Time_Headway"] = num["Time_Headway"].fillna(NO_HEADWAY)
    num["Space_Headway"] = num["Space_Headway"].fillna(0.0)
    num["Lane_ID"] = lanes_from_local_x(num["Local_X"].to_numpy(), US101_LANE_CENTRES_M)
    # the publisher dropped class, size and neighbours: autos of NGSIM's mean size, leaders derived
    num["v_Class"] = 2
    num["v_Length"] = 4.57
    num["v_Width"] = 1.83
    num["Preceding"] = 0
    num["Following"] = 0
    num["Total_Frames"] = 0
    num["Global_X"] = 0.0
    num["Global_Y"] = 0.0
    num = num[RAW_COLUMNS]
    table, summary = _finish(num, name, location, period, metres=True, header_lines=1, summary=summary, sorted_input=True)
    table = derive_leaders(conform(table))
    return table, summary


def detect_format(path: str | Path, opened: tuple[str, bytes] | None = None) -> str:
    """``raw``, ``export`` or ``metric`` from the file's first line (``opened`` as for :func:`read_raw`)."""
    name, data = opened or _open_text(Path(path))
    head = _first_line(data).strip()
    if not head:
        raise NgsimFormatError(f"{name}: line 1: empty line")
    first = head.split(",")[0].split()[0]
    if first.replace(".", "").replace("-", "").isdigit():
        return "raw"
    return "metric" if "local_x(m)" in head.lower() else "export"


COLLISION_KEY = ["location", "period", "vehicle_id", "frame"]
"""What one row of the canonical table stands for: rows of two files sharing it are the same row
given twice (dropped, counted) or a conflict (refused)."""


def _drop_cross_file_duplicates(table: pd.DataFrame, src: np.ndarray, files: list[str]) -> tuple[pd.DataFrame, int]:
    """``table`` (the files' tables in turn, ``src`` each row's file) without the rows that repeat
    an earlier file's row exactly, and how many; :class:`NgsimFormatError` naming both files where
    two rows of one (location, period, vehicle, frame) differ in any column."""
    coll = table.duplicated(COLLISION_KEY, keep=False).to_numpy()
    if not coll.any():
        return table, 0
    sub = table.loc[coll]
    distinct = sub.drop_duplicates()
    per_key = distinct.groupby(COLLISION_KEY, observed=True).size()
    if (per_key > 1).any():
        k = per_key.index[int(np.flatnonzero(per_key.to_numpy() > 1)[0])]
        at = np.flatnonzero(coll)[(sub[COLLISION_KEY].astype(object) == list(k)).all(axis=1).to_numpy()]

        def same(x, y) -> bool:
            return x == y or (pd.isna(x) and pd.isna(y))

        first = table.iloc[at[0]]
        j = next(int(r) for r in at[1:] if not all(same(first[c], table.iloc[r][c]) for c in table.columns))
        cols = [c for c in table.columns if not same(first[c], table.iloc[j][c])]
        raise NgsimFormatError(
            f"{files[src[at[0]]]} and {files[src[j]]}: vehicle {k[2]} frame {k[3]} ({k[0]} {k[1]}) is given twice with "
            f"different values ({', '.join(cols)}); the files disagree: give one of them")
    dupe = table.duplicated(COLLISION_KEY).to_numpy()
    return table.loc[~dupe].reset_index(drop=True), int(dupe.sum())


def read_ngsim(paths, location: str | None = None, period: str | None = None) -> tuple[pd.DataFrame, ReadSummary]:
    """Read any mix of NGSIM files into one canonical table (format told from each file)."""
    tables, total = [], ReadSummary()
    readers = {"raw": read_raw, "export": read_export, "metric": read_metric_subset}
    for p in paths:
        opened = _open_text(Path(p))  # each file read once: its format told from the bytes its reader parses
        kind = detect_format(p, opened)
        if kind == "metric":
            t, s = read_metric_subset(p, location or "us101", period, opened)
        else:
            t, s = readers[kind](p, location, period, opened)
        del opened
        tables.append(t)
        total.files += s.files
        total.rows_read += s.rows_read
        total.duplicates_dropped += s.duplicates_dropped
        total.other_locations_skipped += s.other_locations_skipped
        total.lanes_from_local_x |= s.lanes_from_local_x
        for k, v in s.periods.items():
            total.periods[k] = total.periods.get(k, 0) + v
    table = pd.concat(tables, ignore_index=True)  # the files' rows in turn: ``src`` below follows them
    if len(tables) > 1:
        src = np.repeat(np.arange(len(tables)), [len(t) for t in tables])
        table, dropped = _drop_cross_file_duplicates(table, src, total.files)
        total.duplicates_dropped += dropped
    table = conform(table)
    total.rows_kept = len(table)
    total.vehicles = int(table.groupby(["location", "period"], observed=True)["vehicle_id"].nunique().sum())
    return table, total
