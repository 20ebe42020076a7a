"""``gen-ngsim``: real NGSIM files into the same trajectories, scenes and meta as a simulated run.

    gen-ngsim INPUT... [--location i80|us101] [--period P] [--out DIR] [--smooth SECONDS] [--overwrite]

Reads the raw 18-column text files (plain, .gz, .zip), the data.transportation.gov CSV export or
the metric subset files, told apart by their first line. Writes ``trajectories.parquet``,
``scenes.npz``, ``meta.json`` (with a ``summary`` of what was read: rows, vehicles, periods,
duplicates dropped, rows of other locations and periods skipped) into ``data/ngsim/<location>/``
by default. One run is one location: inputs holding two are refused unless ``--location`` keeps
one. Any bad input stops the run with the file, line and column named (no row is dropped
silently), and nothing is written. An existing ``--out`` is
replaced only when it holds a ``gen-ngsim`` run of the same inputs and settings (or with
``--overwrite``, any run directory of the tools); a directory holding files the tools did not
write is never replaced.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from gen.args import Opt, Parser, add_config_args, guarded, real
from gen.memory import configure_memory
from gen.ngsim_read import NgsimFormatError, read_ngsim
from gen.output import NoDataError, check_replaceable, check_writable, staged_dir, versions, write_run
from gen.scenes import WindowConfig, extract_scenes
from gen.smooth import smooth_positions
from sumo_scenarios.periods import ALIASES, period_names

MAX_SMOOTH_S = 60.0
"""Widest moving-average window ``--smooth`` accepts, s (far wider than any use: 0.5-2 s)."""


@dataclass(frozen=True)
class NgsimOptions:
    """The options of ``gen-ngsim``."""

    inputs: list[Path]
    """NGSIM files (raw .txt/.gz/.zip, CSV export, metric subset) of one location."""
    location: str | None = None
    """Location: keeps only its rows of an export CSV, labels raw files."""
    period: str | None = None
    """Keep only this NGSIM period (e.g. 0400-0415, or an alias congested/uncongested)."""
    out: Path | None = None
    """Output directory."""
    smooth: float = 0.0
    """Moving-average window for positions, 0 to 60 s (MAX_SMOOTH_S); 0: none."""
    stride_s: float = WindowConfig.stride_s
    """Seconds between scene current frames, > 0."""
    overwrite: bool = False
    """Replace an existing run directory of other inputs or settings, or a gen-scenes run (default:
    refused); a directory holding files the tools did not write is never replaced."""


OPTIONS = {
    "inputs": Opt(flag="", type=Path, extra={"nargs": "+", "metavar": "INPUT"}),
    "location": Opt(extra={"choices": ["i80", "us101"]}, show_default="from file names or the Location column"),
    "period": Opt(show_default="all"),
    "out": Opt(type=Path, extra={"metavar": "DIR"}, show_default="data/ngsim/<location>"),
    "smooth": Opt(type=real(0, MAX_SMOOTH_S), extra={"metavar": "SECONDS"}),
    "stride_s": Opt(type=real(0, above=True), extra={"metavar": "SECONDS"}),
}
"""How :class:`NgsimOptions`'s fields are parsed; names, defaults and help come from it."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="gen-ngsim", description=__doc__.split("\n\n")[0])
    add_config_args(p, NgsimOptions, OPTIONS)
    return p


def _period_names(period: str, locations) -> set[str]:
    """The NGSIM period names ``period`` (a name or an alias) stands for at ``locations``."""
    return {ALIASES[period][loc] if period in ALIASES else period for loc in locations}


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    for p in args.inputs:  # every input looked at before any is read
        if not p.exists():
            raise NgsimFormatError(f"{p}: no such file")
        if p.is_dir():
            raise NgsimFormatError(f"{p}: is a directory, not an NGSIM file (give the files in it)")
        if not p.is_file():
            raise NgsimFormatError(f"{p}: not a regular file")
    if args.period is not None:
        locs = [args.location] if args.location else ["i80", "us101"]
        known = {p for loc in locs for p in period_names(loc)}
        if not _period_names(args.period, locs) & known:
            raise NgsimFormatError(f"argument --period: {args.period!r} is not an NGSIM period of {'/'.join(locs)} "
                                   f"(choose from {', '.join(sorted(known | set(ALIASES)))})")
    window = WindowConfig(stride_s=args.stride_s)
    request = {"inputs": [str(p.resolve()) for p in args.inputs], "location": args.location, "period": args.period,
               "smooth_s": args.smooth, "window": asdict(window)}

    def check(out: Path) -> None:
        check_writable(out)
        check_replaceable(out, "ngsim", request, lambda meta: meta.get("request"), args.overwrite)

    if args.out is not None:
        check(args.out)
    table, summary = read_ngsim(args.inputs, args.location)
    locations = sorted(table["location"].astype(str).unique())
    if len(locations) > 1:
        rows = table["location"].astype(str).value_counts()
        raise NgsimFormatError(f"the inputs hold {len(locations)} locations ({', '.join(f'{k}: {rows[k]} rows' for k in locations)}); "
                               f"one run is one location: give one location's files, or --location to keep one")
    if args.period:
        want = _period_names(args.period, locations)
        known = {p for loc in locations for p in period_names(loc)}
        if not want <= known:
            raise NgsimFormatError(f"argument --period: {args.period!r} is not a period of {locations} ({sorted(known)})")
        keep = table["period"].astype(str).isin(want).to_numpy()
        if not keep.any():
            raise NgsimFormatError(f"argument --period: {args.period!r}: the inputs hold no rows of it "
                                   f"(they hold {sorted(summary.periods)})")
        # the summary counts what is kept: the other periods' rows are skipped, like other locations'
        summary.other_periods_skipped = int((~keep).sum())
        table = table[keep].reset_index(drop=True)
        summary.periods = {k: v for k, v in summary.periods.items() if k in want}
        summary.rows_kept = len(table)
        summary.vehicles = int(table.groupby(["location", "period"], observed=True)["vehicle_id"].nunique().sum())
    out = args.out or Path("data/ngsim") / "-".join(locations)
    if args.out is None:
        check(out)
    if args.smooth > 0:
        table, summary.smoothing = smooth_positions(table, args.smooth)
    scenes = extract_scenes(table, window, source="ngsim")
    if len(scenes) == 0:
        raise NoDataError(f"{out}: {summary.vehicles} vehicles but no complete "
                          f"{window.history_s + window.future_s:g} s scene window; nothing written")
    meta = {
        "source": "ngsim",
        "simulated": False,
        "locations": locations,
        "periods": sorted(table["period"].astype(str).unique()),
        "inputs": [str(p) for p in args.inputs],
        "request": request,
        "smoothing": summary.smoothing,
        "window": asdict(window),
        "versions": versions(),
        "summary": summary.to_dict(),
        "counts": {"rows": int(len(table)), "scenes": int(len(scenes)),
                   "vehicles": summary.vehicles},
    }
    with staged_dir(out, guard=lambda: check(out)) as tmp:
        write_run(tmp, table, scenes, meta)
    s = summary
    skipped = f"; {s.other_periods_skipped} rows of other periods skipped" if s.other_periods_skipped else ""
    print(f"{out}: read {s.rows_read} rows from {len(s.files)} file(s); kept {len(table)} rows of {s.vehicles} vehicles "
          f"in periods {dict(sorted(s.periods.items()))}{skipped}; {s.duplicates_dropped} duplicates dropped; "
          f"{len(scenes)} scenes", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    return guarded("gen-ngsim", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
