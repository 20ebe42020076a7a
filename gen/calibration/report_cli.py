"""``calibration-report``: simulated against real traffic for each recorded period.

    calibration-report --macro DIR [--pairs FILE] [--subset FILE] [--runs DIR] [--minutes 15] [--periods ...]
                       [--seeds 0,1,2] [--workers 2] [--out DIR] [--overwrite] [--replay [--replay-control C]]

Runs each period with ``gen-scenes`` (or reads the run already in ``--runs`` with the same
settings), prints a Markdown table of simulated beside real section figures (Edie's space-mean
speed, flow and density; the 10/50/90th percentiles of 20 ft x 5 s cell speeds), the I-80
time-headway and spacing distributions against the real car-following pairs (``--pairs``), and the
US-101 share of time spent in each lane (auxiliary and ramp lanes together) against the real
per-lane densities, each period's waves (wave speed and peak correlation, :mod:`gen.traffic.waves`) and
the I-80 spacing-speed relation (:mod:`gen.traffic.spacing`), and with ``--pairs``/``--subset`` the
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
from dataclasses import dataclass, field
from pathlib import Path

from gen.args import (MAX_SIM_S, Opt, Parser, UsageError, add_config_args, config_from_args, guarded, integer,
                      metric_subset, real, recorded_periods, seed_list)
from gen.calibration.behaviour_report import behaviour_section
from gen.calibration.report import period_run, render, run_periods, write_text
from gen.memory import configure_memory
from gen.output import check_writable, owned_outputs
from gen.traffic.macro import REAL_FILES, check_fields, read_pairs
from sumo_scenarios.replay import CONTROLS


REPORT_FILES = ("calibration.md", "*.png")
"""What the report writes into ``--out``: recorded there, and only those replaced
(:func:`gen.output.owned_outputs`)."""


@dataclass(frozen=True)
class ReportConfig:
    """The options of ``calibration-report``."""

    macro: Path
    """Folder of the real NGSIM_*_Data.txt.gz fields (required)."""
    pairs: Path | None = None
    """I-80 car-following pairs parquet: adds the headway rows."""
    subset: Path | None = None
    """The real US-101 metric subset (us101_subset_metric.csv.gz): adds the US-101 periods' behaviour
    rows (with --pairs, I-80 4:00-4:15's too)."""
    runs: Path = Path("data/sumo")
    """Where the gen-scenes runs are read or made."""
    minutes: float = 15.0
    """Recorded minutes per run, > 0 and at most 1440."""
    warmup_s: float | None = None
    """Simulation warm-up, 0 to 86400 s."""
    periods: list | None = None
    """Comma-separated recorded periods, e.g. i80:0400-0415."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Comma-separated seeds: figures are their mean, range beside."""
    workers: int = 1
    """Runs in parallel."""
    out: Path = Path("docs/calibration")
    """Folder for calibration.md and the PNGs."""
    overwrite: bool = False
    """Replace a run directory in --runs made with other settings (default: refused)."""
    replay: bool = False
    """Also replay each period with its recorded boundaries read from --macro and report the replays."""
    replay_control: str | None = None
    """How the replays impose the speed at the section's end, as gen-scenes --replay-control."""


OPTIONS = {
    "macro": Opt(type=Path, extra={"metavar": "DIR"}),
    "pairs": Opt(type=Path, extra={"metavar": "FILE"}, show_default="none"),
    "subset": Opt(type=metric_subset, extra={"metavar": "FILE"}, show_default="none"),
    "runs": Opt(type=Path, extra={"metavar": "DIR"}),
    "minutes": Opt(type=real(0, MAX_SIM_S / 60, above=True)),
    "warmup_s": Opt(type=real(0, MAX_SIM_S), extra={"metavar": "SECONDS"}, show_default="the period's, 300"),
    "periods": Opt(type=recorded_periods, extra={"metavar": "LOC:PERIOD,..."}, show_default="all six"),
    "seeds": Opt(type=seed_list, extra={"metavar": "S,..."}),
    "workers": Opt(type=integer(1)),
    "out": Opt(type=Path, extra={"metavar": "DIR"}),
    "replay_control": Opt(extra={"choices": CONTROLS}, show_default=CONTROLS[0]),
}
"""How :class:`ReportConfig`'s fields are parsed; names, defaults and help come from it."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="calibration-report", description=__doc__.split("\n\n")[0])
    add_config_args(p, ReportConfig, OPTIONS)
    return p


def _main(argv: list[str] | None) -> int:
    a = config_from_args(ReportConfig, build_parser().parse_args(argv))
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
    jobs = [period_run(loc, per, a.minutes, a.runs, sd, a.warmup_s, a.overwrite) for loc, per in todo for sd in a.seeds]
    if a.replay:
        jobs += [period_run(loc, per, a.minutes, a.runs, sd, a.warmup_s, a.overwrite, a.macro, a.replay_control)
                 for loc, per in todo for sd in a.seeds]
    from gen.simulate import preflight

    for spec in jobs:  # every run checked before the first starts
        spec.validate()
        preflight(spec, "--runs")
    with owned_outputs(a.out, REPORT_FILES, "calibration-report"):  # a user's calibration.md is refused up front
        a.out.mkdir(parents=True, exist_ok=True)  # an --out the report makes is removed again if nothing is written
        by_period: dict[tuple[str, str], list[str]] = {}
        replays: dict[tuple[str, str], list[str]] = {}
        for spec, path in zip(jobs, run_periods(jobs, a.workers)):
            (replays if spec.replay is not None else by_period).setdefault((spec.location, spec.period), []).append(path)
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
