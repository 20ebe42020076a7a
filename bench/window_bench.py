"""Windowing and NGSIM-reader benchmarks.

1. Scene extraction rows/s from a period's canonical table (target >= 1 M rows/s).
2. Read-and-window, and the whole ``gen-ngsim`` (read, window, write), of a full-size raw NGSIM
   file (~1.2 M rows, made with the ``--ngsim-txt`` export of a simulated period, repeated with new
   vehicle ids until large enough) against ``pandas.read_csv`` of the same file alone, with
   numpy's transparent huge pages on and off (:mod:`gen.memory`) in the same process, in fresh
   processes with glibc keeping freed memory (:func:`gen.memory.keep_freed_memory`, the console
   scripts' setting) and without, alternated ``ROUNDS`` times. Targets: <= 3 x the bare parse,
   < 15 s, < 2 GB peak.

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


ROUNDS = 3
"""Rounds of the NGSIM read benchmark, each one fresh process per allocator setting."""


def ngsim_only(path: Path, keep: bool) -> None:
    import os

    from gen import memory
    from gen.memory import ENV, set_huge_pages
    from gen.ngsim.cli import main as gen_ngsim
    from gen.ngsim.fileformat import RAW_COLUMNS
    from gen.ngsim.read import read_raw
    from gen.scenes import extract_scenes

    base_rss = peak_rss_mb()
    bare = {}
    for label in ("first call", "repeated"):  # pandas alone as a user's script runs it: glibc's defaults
        t = time.perf_counter()
        n = len(pd.read_csv(path, sep=r"\s+", header=None, names=RAW_COLUMNS))
        bare[label] = time.perf_counter() - t
    if keep:
        memory.keep_freed_memory()
    else:  # glibc's defaults throughout: the console scripts' call becomes a no-op
        memory.keep_freed_memory = lambda: False
    for label in ("first call", "repeated"):
        for hp in (True, False):  # numpy's transparent huge pages on (its default), off (the console scripts')
            set_huge_pages(hp)
            os.environ[ENV] = str(int(hp))  # what gen-ngsim's main leaves in force
            t = time.perf_counter()
            tab, _ = read_raw(path)
            scenes = extract_scenes(tab)
            ours = time.perf_counter() - t
            del tab
            with tempfile.TemporaryDirectory() as td:
                t = time.perf_counter()
                assert gen_ngsim([str(path), "--out", str(Path(td) / "run")]) == 0
                cli = time.perf_counter() - t
            peak = peak_rss_mb()
            b = bare[label]
            print(f"NGSIM ({label}, freed memory {'kept' if keep else 'glibc default'}, huge pages {'on ' if hp else 'off'}): {n:,} rows, "
                  f"pandas.read_csv alone ({label} in the process, glibc's defaults) {b:.2f} s; "
                  f"read_raw + windowing {ours:.2f} s = {ours / b:.2f} x; gen-ngsim (read, window, write) {cli:.2f} s = "
                  f"{cli / b:.2f} x (target <= 3 x, < 15 s); {len(scenes):,} scenes; peak RSS {peak:.0f} MB "
                  f"(process; {base_rss:.0f} MB at start; target < 2048 MB)", flush=True)
    os.environ.pop(ENV)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--ngsim-only"]:
        ngsim_only(Path(argv[1]), argv[2] == "keep")
        return 0
    run = Path(argv[0] if argv else "data/sumo/i80-0500-0515-s0")
    from gen.ngsim.write import write_raw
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

        for _ in range(ROUNDS):
            for keep in ("default", "keep"):
                subprocess.run([sys.executable, __file__, "--ngsim-only", str(path), keep], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
