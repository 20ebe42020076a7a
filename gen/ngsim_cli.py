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

This module parses and calls: the run is :func:`gen.ngsim_run.write_run_dir`, whose
:func:`~gen.ngsim_run.read_run` the studies' real domains also read through.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gen.args import Parser, guarded, real
from gen.memory import configure_memory
from gen.ngsim_run import NgsimRequest, report, write_run_dir
from gen.scenes import WindowConfig

MAX_SMOOTH_S = 60.0
"""Widest moving-average window ``--smooth`` accepts, s (far wider than any use: 0.5-2 s)."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="gen-ngsim", description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", nargs="+", type=Path, metavar="INPUT",
                   help="NGSIM files (raw .txt/.gz/.zip, CSV export, metric subset) of one location")
    p.add_argument("--location", choices=["i80", "us101"], default=None,
                   help="location: keeps only its rows of an export CSV, labels raw files "
                        "(default: from file names or the Location column)")
    p.add_argument("--period", default=None,
                   help="keep only this NGSIM period (e.g. 0400-0415, or an alias congested/uncongested) (default: all)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output directory (default data/ngsim/<location>)")
    p.add_argument("--smooth", type=real(0, MAX_SMOOTH_S), default=0.0, metavar="SECONDS",
                   help=f"moving-average window for positions, 0 to {MAX_SMOOTH_S:g} s (default 0: none)")
    p.add_argument("--stride-s", type=real(0, above=True), default=WindowConfig.stride_s, metavar="SECONDS",
                   help="seconds between scene current frames, > 0 (default %(default)g)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing run directory of other inputs or settings, or a gen-scenes run "
                        "(default: off, refused); a directory holding files the tools did not write is never replaced")
    return p


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    req = NgsimRequest(tuple(args.inputs), args.location, args.period, args.smooth, WindowConfig(stride_s=args.stride_s))
    report(*write_run_dir(req, args.out, args.overwrite))
    return 0


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    return guarded("gen-ngsim", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
