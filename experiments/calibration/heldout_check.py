"""Simulated runs of US-101 7:50-8:05 against the real rows of the last half of its time (the rows
the held-out behaviour target leaves out and the sim-to-real study tests on): the scored figures
of each run beside the real, measured as the target measures them (lanes 1-5, positions smoothed
over 1 s on both sides).

    python experiments/calibration/heldout_check.py ../shared/ngsim/us101_subset_metric.csv.gz \\
        data/sumo/us101-0750-0805-s11 data/sumo/us101-0750-0805-s12
"""

from __future__ import annotations

import sys

import pandas as pd

from gen.calibration.objective import BEHAVIOUR_TARGETS, MEASURED_GUARD_S, measure, measured_real_rows
from gen.ngsim.read import read_metric_subset
from gen.table import FRAME_DT_S
from gen.traffic.behaviour import figure

FIGURES = ("cv_lon_rmse_5s", "cv_lat_rmse_5s", "dv_5s_sd_mps", "lane_changes_per_vkm", "lateral_dev_sd_m")


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    target = BEHAVIOUR_TARGETS[("us101", "0750-0805")]
    sub, _ = read_metric_subset(argv[0], "us101")
    rows = sub[(sub["period"] == "0750-0805").to_numpy()]
    first = measured_real_rows(rows, target.measured_share)
    last = rows[rows["frame"] > first["frame"].max() + MEASURED_GUARD_S / FRAME_DT_S]  # past the guard
    real = measure(last, target)
    sims = [measure(pd.read_parquet(f"{d}/trajectories.parquet"), target) for d in argv[1:]]
    print(f"real: the last half's {real.vehicles} vehicles; runs: {', '.join(argv[1:])}")
    print("| figure | runs | real |\n|---|---|---|")
    for name in FIGURES:
        print(f"| {name} | {' / '.join(f'{figure(s, name):.3f}' for s in sims)} | {figure(real, name):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
