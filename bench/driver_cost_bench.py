"""What the drivers' behaviour settings cost the simulation: bare ``sumo`` (no outputs) on a
period's installed preset, and on the same preset with one group of behaviour settings at a time
back at :class:`sumo_scenarios.periods.DriverDistribution`'s defaults (the driver-state device off,
no lateral imperfection, the lane-change duration at the network's 3 s, the LC2013 eagerness terms
at SUMO's defaults), then all of them, in one script, alternated ``--rounds`` times and printed as
ratios to the installed preset.

    python bench/driver_cost_bench.py [--location i80] [--period congested] [--minutes 5] [--rounds 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VARIANTS: dict[str, tuple[str, ...]] = {
    "installed preset": (),
    "no driver state (awareness, perception errors)": ("awareness", "error_noise", "error_time_scale"),
    "no lateral imperfection (lcSigma)": ("lc_sigma",),
    "lane changes of 3 s": ("lane_change_duration_s",),
    "LC2013 eagerness at SUMO's defaults": ("lc_assertive", "lc_impatience", "lc_speed_gain_right", "lc_cooperative"),
}
"""The variants: the drivers fields put back at their defaults."""


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--location", default="i80")
    p.add_argument("--period", default="congested")
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--rounds", type=int, default=1)
    a = p.parse_args(argv)
    from gen.sumo_run import sumo_command, write_selection
    from sumo_scenarios import build_scenario, get_site, resolve_period

    from sumo_scenarios.periods import DriverDistribution

    base = resolve_period(a.location, a.period)
    default = DriverDistribution()
    variants = dict(VARIANTS)
    variants["all of the above"] = tuple(k for ks in VARIANTS.values() for k in ks)
    times: dict[str, list[float]] = {k: [] for k in variants}
    with tempfile.TemporaryDirectory() as td:
        scenarios = {}
        for i, (label, change) in enumerate(variants.items()):
            drivers = dataclasses.replace(base.drivers, **{k: getattr(default, k) for k in change})
            sc = build_scenario(get_site(a.location), dataclasses.replace(base, drivers=drivers), 0, a.minutes,
                                Path(td) / f"v{i}")
            write_selection(sc)
            scenarios[label] = sc
        for _ in range(a.rounds):
            for label, sc in scenarios.items():
                t = time.perf_counter()
                subprocess.run(sumo_command(sc, None, None), check=True, capture_output=True)
                times[label].append(time.perf_counter() - t)
    ref = min(times["installed preset"])
    print(f"{a.location} {a.period}, {a.minutes:g} min after warm-up, bare sumo, seed 0 (best of {a.rounds}):")
    for label, ts in times.items():
        print(f"  {label:50s} {min(ts):7.2f} s   {min(ts) / ref:.2f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
