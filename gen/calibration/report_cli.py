"""``calibration-report``: simulated against real traffic for each recorded period.

    calibration-report --macro DIR [--pairs FILE] [--subset FILE] [--runs DIR] [--minutes 15] [--periods ...]
                       [--seeds 0,1,2] [--workers 2] [--out DIR] [--overwrite] [--replay [--replay-control C]]

Runs each period with ``gen-scenes`` (or reads the run already in ``--runs`` with the same
settings), prints a Markdown table of simulated beside real section figures (Edie's space-mean
speed, flow and density; the 10/50/90th percentiles of 20 ft x 5 s cell speeds), the I-80
time-headway and spacing distributions against the real car-following pairs (``--pairs``), and the
US-101 share of time spent in each lane (auxiliary and ramp lanes together) against the real
per-lane densities, each period's waves (wave speed and peak correlation, :mod:`gen.waves`) and
the I-80 spacing-speed relation (:mod:`gen.spacing`), and with ``--pairs``/``--subset`` the
behaviour figures against the real trajectories (:mod:`gen.calibration.behaviour_report`); writes side-by-side space-time speed diagrams,
along-section speed profiles and the spacing-speed curves as PNG (:mod:`gen.calibration.report`).
With ``--replay`` each period is also replayed (``gen-scenes --replay``, the recorded boundaries
read from ``--macro``) and reported: its figures, waves, the cell-by-cell correlation of its speed
field with the real one, and its space-time diagram. Every argument, and every run directory in
``--runs``, is checked before the first run starts (a run directory of other settings is replaced
only with ``--overwrite``, as in ``gen-scenes``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


from gen.args import MAX_SIM_S, Parser, UsageError, guarded, integer, metric_subset, real, recorded_periods, seed_list
from gen.calibration.behaviour_report import behaviour_section
from gen.calibration.report import period_run, render, run_periods, write_text
from gen.macro import REAL_FILES, check_fields, read_pairs
from gen.memory import configure_memory
from gen.output import check_writable, owned_outputs
from sumo_scenarios.replay import CONTROLS


REPORT_FILES = ("calibration.md", "*.png")
"""What the report writes into ``--out``: recorded there, and only those replaced
(:func:`gen.output.owned_outputs`)."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="calibration-report", description=__doc__.split("\n\n")[0])
    p.add_argument("--macro", type=Path, required=True, metavar="DIR",
                   help="folder of the real NGSIM_*_Data.txt.gz fields (required)")
    p.add_argument("--pairs", type=Path, default=None, metavar="FILE",
                   help="I-80 car-following pairs parquet: adds the headway rows (default: none)")
    p.add_argument("--subset", type=metric_subset, default=None, metavar="FILE",
                   help="the real US-101 metric subset (us101_subset_metric.csv.gz): adds the US-101 periods' "
                        "behaviour rows (with --pairs, I-80 4:00-4:15's too) (default: none)")
    p.add_argument("--runs", type=Path, default=Path("data/sumo"), metavar="DIR",
                   help="where the gen-scenes runs are read or made (default %(default)s)")
    p.add_argument("--minutes", type=real(0, MAX_SIM_S / 60, above=True), default=15.0,
                   help="recorded minutes per run, > 0 and at most 1440 (default %(default)g)")
    p.add_argument("--warmup-s", type=real(0, MAX_SIM_S), default=None, metavar="SECONDS",
                   help="simulation warm-up, 0 to 86400 s (default: the period's, 300)")
    p.add_argument("--periods", type=recorded_periods, default=None, metavar="LOC:PERIOD,...",
                   help="comma-separated recorded periods, e.g. i80:0400-0415 (default: all six)")
    p.add_argument("--seeds", type=seed_list, default="0", metavar="S,...",
                   help="comma-separated seeds: figures are their mean, range beside (default %(default)s)")
    p.add_argument("--workers", type=integer(1), default=1, help="runs in parallel (default %(default)s)")
    p.add_argument("--out", type=Path, default=Path("docs/calibration"), metavar="DIR",
                   help="folder for calibration.md and the PNGs (default %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a run directory in --runs made with other settings (default: off, refused)")
    p.add_argument("--replay", action="store_true",
                   help="also replay each period with its recorded boundaries read from --macro and report the "
                        "replays (default: off)")
    p.add_argument("--replay-control", choices=CONTROLS, default=None,
                   help=f"how the replays impose the speed at the section's end, as gen-scenes --replay-control "
                        f"(default {CONTROLS[0]})")
    return p


def _main(argv: list[str] | None) -> int:
    a = build_parser().parse_args(argv)
    if a.replay_control is not None and not a.replay:
        raise UsageError("argument --replay-control: is read only with --replay")
    if not a.macro.is_dir():
        raise UsageError(f"--macro {a.macro}: not a folder")
    todo = list(REAL_FILES) if a.periods is None else a.periods
    check_fields(a.macro, todo)  # every field present and readable, before any run or write
    pairs = None
    if a.pairs is not None:
        pairs = read_pairs(a.pairs)
    check_writable(a.out)
    check_writable(a.runs, "--runs")
    jobs = [(loc, per, a.minutes, str(a.runs), sd, a.warmup_s, a.overwrite) for loc, per in todo for sd in a.seeds]
    if a.replay:
        jobs += [(loc, per, a.minutes, str(a.runs), sd, a.warmup_s, a.overwrite, str(a.macro), a.replay_control)
                 for loc, per in todo for sd in a.seeds]
    from gen.simulate import preflight

    for j in jobs:  # every run checked before the first starts
        spec = period_run(*j)
        spec.validate()
        preflight(spec, "--runs")
    with owned_outputs(a.out, REPORT_FILES, "calibration-report"):  # a user's calibration.md is refused up front
        a.out.mkdir(parents=True, exist_ok=True)  # an --out the report makes is removed again if nothing is written
        by_period: dict[tuple[str, str], list[str]] = {}
        replays: dict[tuple[str, str], list[str]] = {}
        for j, path in zip(jobs, run_periods(jobs, a.workers)):
            (replays if len(j) > 7 else by_period).setdefault((j[0], j[1]), []).append(path)
        text = render(todo, by_period, a.macro, a.minutes, a.seeds, pairs, a.out, replays or None, a.replay_control)
        text += "".join(line + "\n" for line in behaviour_section(todo, by_period, a.pairs, a.subset, a.out))
        write_text(a.out / "calibration.md", text)
    print(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    return guarded("calibration-report", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    sys.exit(main())
