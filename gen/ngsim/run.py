"""One NGSIM run: the user's NGSIM files into the canonical table and its scenes, and (for
``gen-ngsim``) into a run directory with the same files and meta as a simulated run.

:func:`read_run` is the one path from NGSIM files to scenes: ``gen-ngsim``
(:mod:`gen.ngsim.cli`, through :func:`write_run_dir`) and the studies' real domains
(:mod:`study.data`) both call it. It reads the files (:func:`gen.ngsim.read.read_ngsim`), keeps
one location and, where asked, one period (a name or an alias), smooths positions where asked and
cuts the scenes.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pandas as pd

from gen.ngsim.read import NgsimFormatError, ReadSummary, read_ngsim
from gen.ngsim.smooth import smooth_positions
from gen.output import NoDataError, check_replaceable, check_writable, staged_dir, versions, write_run
from gen.scenes import Scenes, WindowConfig, extract_scenes
from sumo_scenarios.periods import ALIASES, period_names


class NoPeriodRowsError(NgsimFormatError):
    """The inputs hold no row of the period asked for."""


@dataclass(frozen=True)
class NgsimRequest:
    """What an NGSIM run reads and how (its ``request``, recorded in a run's ``meta.json``)."""

    inputs: tuple[Path, ...]
    """NGSIM files (raw .txt/.gz/.zip, CSV export, metric subset) of one location."""
    location: str | None = None
    """i80 or us101: keeps only its rows of an export CSV, labels raw files (None: from file names or
    the Location column)."""
    period: str | None = None
    """Keep only this NGSIM period (a name such as 0400-0415, or an alias); None: all."""
    smooth_s: float = 0.0
    """Moving-average window for positions, s (0: none)."""
    window: WindowConfig = field(default_factory=WindowConfig)
    """The scenes' windows."""

    def record(self) -> dict:
        """The request as a run's meta holds it (inputs as absolute paths)."""
        return {"inputs": [str(p.resolve()) for p in self.inputs], "location": self.location, "period": self.period,
                "smooth_s": self.smooth_s, "window": asdict(self.window)}


@dataclass
class NgsimRun:
    """What an NGSIM run read: the canonical table, its scenes and the read summary."""

    request: NgsimRequest
    table: pd.DataFrame
    scenes: Scenes
    summary: ReadSummary
    locations: list[str]

    def meta(self) -> dict:
        """The run directory's ``meta.json`` content."""
        s = self.summary
        return {
            "source": "ngsim",
            "simulated": False,
            "locations": self.locations,
            "periods": values_in(self.table["period"]),
            "inputs": [str(p) for p in self.request.inputs],
            "request": self.request.record(),
            "smoothing": s.smoothing,
            "window": asdict(self.request.window),
            "versions": versions(),
            "summary": s.to_dict(),
            "counts": {"rows": int(len(self.table)), "scenes": int(len(self.scenes)), "vehicles": s.vehicles},
        }


def resolve_periods(period: str, locations) -> set[str]:
    """The NGSIM period names ``period`` (a name or an alias) stands for at ``locations``."""
    return {ALIASES[period][loc] if period in ALIASES else period for loc in locations}


def check_request(req: NgsimRequest) -> None:
    """:class:`~gen.ngsim.read.NgsimFormatError` before anything is read where an input is not a
    file or the period is not one of the location's (or either location's)."""
    for p in req.inputs:  # every input looked at before any is read
        if not p.exists():
            raise NgsimFormatError(f"{p}: no such file")
        if p.is_dir():
            raise NgsimFormatError(f"{p}: is a directory, not an NGSIM file (give the files in it)")
        if not p.is_file():
            raise NgsimFormatError(f"{p}: not a regular file")
    if req.period is not None:
        locs = [req.location] if req.location else ["i80", "us101"]
        known = {p for loc in locs for p in period_names(loc)}
        if not resolve_periods(req.period, locs) & known:
            raise NgsimFormatError(f"argument --period: {req.period!r} is not an NGSIM period of {'/'.join(locs)} "
                                   f"(choose from {', '.join(sorted(known | set(ALIASES)))})")


def _keep_period(req: NgsimRequest, table: pd.DataFrame, summary: ReadSummary, locations: list[str]) -> pd.DataFrame:
    """``table``'s rows of the requested period; the summary counts what is kept."""
    want = resolve_periods(req.period, locations)
    known = {p for loc in locations for p in period_names(loc)}
    if not want <= known:
        raise NgsimFormatError(f"argument --period: {req.period!r} is not a period of {locations} ({sorted(known)})")
    keep = table["period"].isin(want).to_numpy()
    if not keep.any():
        raise NoPeriodRowsError(f"argument --period: {req.period!r}: the inputs hold no rows of it "
                                f"(they hold {sorted(summary.periods)})")
    # the summary counts what is kept: the other periods' rows are skipped, like other locations'
    summary.other_periods_skipped = int((~keep).sum())
    table = table[keep].reset_index(drop=True)
    summary.periods = {k: v for k, v in summary.periods.items() if k in want}
    summary.rows_kept = len(table)
    summary.vehicles = int(table.groupby(["location", "period"], observed=True)["vehicle_id"].nunique().sum())
    return table


def values_in(col: pd.Series) -> list[str]:
    """The sorted distinct values of a table's categorical column, as strings (from its codes: no
    per-row string column made)."""
    return sorted(str(v) for v in col.unique())


def read_run(req: NgsimRequest) -> NgsimRun:
    """Read ``req``'s files into the table and scenes of one location (and period, where asked);
    the scenes may be empty (each caller says what that means for it)."""
    table, summary = read_ngsim(list(req.inputs), req.location)
    locations = values_in(table["location"])
    if len(locations) > 1:
        rows = table["location"].value_counts()
        raise NgsimFormatError(f"the inputs hold {len(locations)} locations ({', '.join(f'{k}: {rows[k]} rows' for k in locations)}); "
                               f"one run is one location: give one location's files, or --location to keep one")
    if req.period:
        table = _keep_period(req, table, summary, locations)
    if req.smooth_s > 0:
        table, summary.smoothing = smooth_positions(table, req.smooth_s)
    return NgsimRun(req, table, extract_scenes(table, req.window, source="ngsim"), summary, locations)


def write_run_dir(req: NgsimRequest, out: Path | None, overwrite: bool = False) -> tuple[Path, NgsimRun]:
    """The ``gen-ngsim`` run: check ``req`` and the output directory, read (:func:`read_run`) and
    write ``trajectories.parquet``, ``scenes.npz`` and ``meta.json`` into ``out`` (None:
    ``data/ngsim/<location>``), replacing it only where :func:`gen.output.check_replaceable`
    allows; returns the directory and the run. Nothing is written where any check fails."""
    check_request(req)
    request = req.record()

    def check(d: Path) -> None:
        check_writable(d)
        check_replaceable(d, "ngsim", request, lambda meta: meta.get("request"), overwrite)

    if out is not None:
        check(out)
    run = read_run(req)
    if out is None:
        out = Path("data/ngsim") / "-".join(run.locations)
        check(out)
    if len(run.scenes) == 0:
        w = req.window
        raise NoDataError(f"{out}: {run.summary.vehicles} vehicles but no complete "
                          f"{w.history_s + w.future_s:g} s scene window; nothing written")
    with staged_dir(out, guard=lambda: check(out)) as tmp:
        write_run(tmp, run.table, run.scenes, run.meta())
    return out, run


def report(out: Path, run: NgsimRun) -> None:
    """The one line ``gen-ngsim`` prints on stderr: what was read and kept."""
    s = run.summary
    skipped = f"; {s.other_periods_skipped} rows of other periods skipped" if s.other_periods_skipped else ""
    print(f"{out}: read {s.rows_read} rows from {len(s.files)} file(s); kept {len(run.table)} rows of {s.vehicles} vehicles "
          f"in periods {dict(sorted(s.periods.items()))}{skipped}; {s.duplicates_dropped} duplicates dropped; "
          f"{len(run.scenes)} scenes", file=sys.stderr)
