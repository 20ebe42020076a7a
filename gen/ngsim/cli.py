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

This module parses and calls: the run is :func:`gen.ngsim.run.write_run_dir`, whose
:func:`~gen.ngsim.run.read_run` the studies' real domains also read through.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from gen.args import Opt, Parser, add_config_args, guarded, real
from gen.memory import configure_memory
from gen.ngsim.run import NgsimRequest, report, write_run_dir
from gen.scenes import WindowConfig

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
