"""Windowing and NGSIM-reader benchmarks.

1. Scene extraction rows/s from a period's canonical table (target >= 1 M rows/s).
2. Read-and-window of a full-size raw NGSIM file (~1.2 M rows, made with the ``--ngsim-txt``
   export of a simulated period, repeated with new vehicle ids until large enough) against
   ``pandas.read_csv`` of the same file alone. Targets: <= 3 x the bare parse, < 15 s, < 2 GB peak.

    python bench/window_bench.py RUN_DIR   (a gen-scenes output, e.g. data/sumo/i80-0500-0515-s0)
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def peak_rss_mb() -> float:
    """This process's peak resident set (VmHWM; unlike ru_maxrss it is not inherited across exec)."""
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def ngsim_only(path: Path) -> None:
    from gen.ngsim_format import RAW_COLUMNS
    from gen.ngsim_read import read_raw
    from gen.scenes import extract_scenes

    base_rss = peak_rss_mb()
    for label in ("first call", "repeated"):
        t = time.perf_counter()
        n = len(pd.read_csv(path, sep=r"\s+", header=None, names=RAW_COLUMNS))
        bare = time.perf_counter() - t
        t = time.perf_counter()
        tab, _ = read_raw(path)
        scenes = extract_scenes(tab)
        ours = time.perf_counter() - t
        del tab
        peak = peak_rss_mb()
        print(f"NGSIM read+window ({label}): {n:,} rows, pandas.read_csv alone {bare:.2f} s; read_raw + "
              f"windowing {ours:.2f} s = {ours / bare:.2f} x (target <= 3 x, < 15 s); {n / ours / 1e6:.2f} M rows/s; "
              f"{len(scenes):,} scenes; peak RSS {peak:.0f} MB (process; {base_rss:.0f} MB at start; target < 2048 MB)")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--ngsim-only"]:
        ngsim_only(Path(argv[1]))
        return 0
    run = Path(argv[0] if argv else "data/sumo/i80-0500-0515-s0")
    from gen.ngsim_write import write_raw
    from gen.scenes import extract_scenes
    from gen.table import conform

    table = pd.read_parquet(run / "trajectories.parquet")
    extract_scenes(table.head(1000))  # import and first-call costs
    for label in ("first call", "repeated"):
        t = time.perf_counter()
        sc = extract_scenes(table)
        dt = time.perf_counter() - t
        print(f"windowing ({label}): {len(table):,} rows -> {len(sc):,} scenes in {dt:.2f} s = "
              f"{len(table) / dt / 1e6:.2f} M rows/s (target >= 1 M rows/s)")
        del sc

    reps = int(np.ceil(1_200_000 / len(table)))
    parts = []
    for k in range(reps):
        t2 = table.copy()
        t2["vehicle_id"] = t2["vehicle_id"] + k * 100_000
        parts.append(t2)
    big = conform(pd.concat(parts, ignore_index=True).head(1_200_000))
    big["location"], big["period"] = "i80", "0500-0515"
    big = conform(big)
    with tempfile.TemporaryDirectory() as td:
        path = Path(td) / "trajectories-0500-0515.txt"
        write_raw(big, path)
        del big, parts, table
        # the timed part runs in a fresh process, so the 2 M-row table built above does not weigh on
        # its allocator; bare parse and our reader are timed in that same process
        import subprocess

        subprocess.run([sys.executable, __file__, "--ngsim-only", str(path)], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
