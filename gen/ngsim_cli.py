"""``gen-ngsim``: real NGSIM files into the same trajectories, scenes and meta as a simulated run.

    gen-ngsim INPUT... [--location i80|us101] [--period P] [--out DIR] [--smooth SECONDS]

Reads the raw 18-column text files (plain, .gz, .zip), the data.transportation.gov CSV export or
the metric subset files, told apart by their first line. Writes ``trajectories.parquet``,
``scenes.npz``, ``meta.json`` (with a ``summary`` of what was read: rows, vehicles, periods,
duplicates dropped, rows rejected and why) into ``data/ngsim/<location>/`` by default. Any bad
input stops the run with the file, line and column named, and nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict
from pathlib import Path

from gen.ngsim import NgsimFormatError, read_ngsim, smooth_positions
from gen.output import OutputError, check_writable, staged_dir, versions, write_run
from gen.scenes import WindowConfig, extract_scenes
from sumo_scenarios.periods import ALIASES, period_names


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gen-ngsim", description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", nargs="+", type=Path, help="NGSIM files (raw .txt/.gz/.zip, CSV export, metric subset)")
    p.add_argument("--location", choices=["i80", "us101"], default=None, help="location (default: from file names or the Location column)")
    p.add_argument("--period", default=None, help="keep only this NGSIM period (e.g. 0400-0415, or an alias)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default data/ngsim/<location>)")
    p.add_argument("--smooth", type=float, default=0.0, metavar="SECONDS", help="moving-average window for positions, s (default 0: none)")
    p.add_argument("--stride-s", type=float, default=WindowConfig.stride_s, help="seconds between scene current frames (default 8)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.smooth < 0:
        parser.exit(2, "gen-ngsim: error: --smooth must be >= 0\n")
    try:
        table, summary = read_ngsim(args.inputs, args.location)
        if args.period:
            locs = sorted(table["location"].astype(str).unique())
            want = {ALIASES[args.period][loc] if args.period in ALIASES else args.period for loc in locs}
            known = {p for loc in locs for p in period_names(loc)}
            if not want <= known:
                raise NgsimFormatError(f"--period {args.period!r}: not a period of {locs} ({sorted(known)})")
            table = table[table["period"].astype(str).isin(want)].reset_index(drop=True)
            if len(table) == 0:
                raise NgsimFormatError(f"--period {args.period!r}: the inputs hold no rows of it (they hold {sorted(summary.periods)})")
        locations = sorted(table["location"].astype(str).unique())
        out = args.out or Path("data/ngsim") / "-".join(locations)
        check_writable(out)
    except (NgsimFormatError, OutputError) as e:
        print(f"gen-ngsim: error: {e}", file=sys.stderr)
        return 2
    if args.smooth > 0:
        table, summary.smoothing = smooth_positions(table, args.smooth)
    window = WindowConfig(stride_s=args.stride_s)
    scenes = extract_scenes(table, window, source="ngsim")
    meta = {
        "source": "ngsim",
        "simulated": False,
        "locations": locations,
        "periods": sorted(table["period"].astype(str).unique()),
        "inputs": [str(p) for p in args.inputs],
        "smoothing": summary.smoothing,
        "window": asdict(window),
        "versions": versions(),
        "summary": summary.to_dict(),
        "counts": {"rows": int(len(table)), "scenes": int(len(scenes)),
                   "vehicles": summary.vehicles},
    }
    with staged_dir(out) as tmp:
        write_run(tmp, table, scenes, meta)
    s = summary
    print(f"{out}: read {s.rows_read} rows from {len(s.files)} file(s); kept {len(table)} rows of {s.vehicles} vehicles "
          f"in periods {dict(sorted(s.periods.items()))}; {s.duplicates_dropped} duplicates dropped; "
          f"{len(scenes)} scenes", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
