"""Generation benchmark: wall time of one ``gen-scenes`` run (build, libsumo, table, scenes,
files) against bare ``sumo`` on the same configuration without outputs, against
``sumo --fcd-output`` to a file, and against libsumo stepping that same run from Python (how a
replay with a control is run; ``gen-scenes`` runs the binary otherwise), in one script, printed as
ratios. ``gen-scenes`` runs in fresh processes with numpy's transparent huge pages on
(``NUMPY_MADVISE_HUGEPAGE=1``, numpy's default) and off (``=0``, what the console scripts set:
:mod:`gen.memory`), alternated ``--rounds`` times. Target: <= 1.2 x bare sumo.

``gen-scenes`` holds a 15-minute run's ~1.8 M-row table in memory several times over, so its time
depends on what fresh memory costs the machine: the script also times, in fresh processes, the
first write of 400 MB (a few hundredths of a second where pages are cheap; seconds on a virtual
machine whose host backs guest memory lazily).

    python bench/gen_bench.py [--location i80] [--period congested] [--minutes 15] [--rounds 1]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--location", default="i80")
    p.add_argument("--period", default="congested")
    p.add_argument("--minutes", type=float, default=15.0)
    p.add_argument("--rounds", type=int, default=1, help="gen-scenes runs per huge-page setting")
    a = p.parse_args(argv)
    import os

    from gen.sumo_run import sumo_command, write_selection
    from sumo_scenarios import build_scenario, get_site, resolve_period

    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        sc = build_scenario(get_site(a.location), resolve_period(a.location, a.period), 0, a.minutes, td / "scn")
        write_selection(sc)
        t = time.perf_counter()
        subprocess.run(sumo_command(sc, None, None), check=True)
        bare = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run(sumo_command(sc, td / "fcd.xml", None), check=True)
        fcd_xml = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run(sumo_command(sc, td / "fcd.parquet", None), check=True)
        fcd_pq = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", LIBSUMO_RUN, *sumo_command(sc, td / "fcd2.parquet", None),
                        "--end", f"{sc.end_s:.1f}"], check=True)
        fcd_lib = time.perf_counter() - t
        gen = {"1": [], "0": []}
        for i in range(a.rounds):
            for hp in gen:  # each run into a folder of its own (a finished run's folder is skipped)
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "gen.cli", "--location", a.location, "--period", a.period,
                                "--minutes", str(a.minutes), "--no-progress", "--out", str(td / f"run-{hp}-{i}")],
                               check=True, env={**os.environ, "NUMPY_MADVISE_HUGEPAGE": hp})
                gen[hp].append(time.perf_counter() - t)
    print(f"{a.location} {a.period}, {a.minutes:g} min after warm-up, one process each:")
    print(f"  bare sumo (no outputs)        {bare:7.2f} s   1.00 x")
    print(f"  sumo --fcd-output (XML)       {fcd_xml:7.2f} s   {fcd_xml / bare:.2f} x")
    print(f"  sumo --fcd-output (parquet)   {fcd_pq:7.2f} s   {fcd_pq / bare:.2f} x")
    print(f"  the same stepped by libsumo   {fcd_lib:7.2f} s   {fcd_lib / bare:.2f} x   (a replay's controls need it)")
    for hp, label in (("1", "numpy huge pages on "), ("0", "numpy huge pages off")):
        print(f"  gen-scenes, {label} " + ", ".join(f"{g:7.2f} s   {g / bare:.2f} x" for g in gen[hp])
              + "   (target <= 1.20 x)" + ("   (the console scripts' setting)" if hp == "0" else ""))
    touch = [first_touch_s() for _ in range(3)]
    print("  first write of 400 MB in a fresh process: " + ", ".join(f"{x:.2f} s" for x in touch))
    return 0


LIBSUMO_RUN = ("import sys, libsumo; from sumo_scenarios.build import STEP_LENGTH_S as dt; libsumo.start(sys.argv[1:-2]); "
               "[libsumo.simulation.step() for _ in range(int(round(float(sys.argv[-1]) / dt)))]; libsumo.close()")
"""A fresh process stepping the run with libsumo at 0.1 s, as a replay with a control is run."""


def first_touch_s(mb: int = 400) -> float:
    """Seconds a fresh Python process takes to write ``mb`` MB of new memory once."""
    code = ("import time, numpy as np; t = time.perf_counter(); a = np.ones(%d); "
            "print(time.perf_counter() - t)" % (mb * 2 ** 20 // 8))
    return float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout)


if __name__ == "__main__":
    sys.exit(main())
