"""Screen SUMO's driver mechanisms for behaviour: each variant's behaviour figures
(:mod:`gen.traffic.behaviour`) and section figures against the real, on the shipped presets.

An experiment, not product: it runs each (variant, period, seed) once in SUMO, appends one JSON
line per run to ``--out`` (resumable: a line already there is not run again) and prints the
table of figures, each measured as the calibration's behaviour target measures it
(:func:`gen.calibration.objective.measure`: I-80 car following as the real pairs hold it, US-101
positions smoothed over 1 s like the real subset's). Variants are the preset's parameters with the variant's applied
(:func:`sumo_scenarios.periods.with_params`).

    python experiments/behaviour_screen.py --out experiments/behaviour_screen.jsonl --seeds 50 --minutes 5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "ngsim"

LC = {"lc_speed_gain": 5.0, "lc_assertive": 3.0, "lc_impatience": 1.0, "lc_keep_right": 0.0, "lc_cooperative": 0.3}
VARIANTS: dict[str, dict] = {
    "shipped": {},
    "aw0.5": {"awareness": 0.5},
    "aw0.1": {"awareness": 0.1},
    "aw0.2-noise0.4": {"awareness": 0.2, "error_noise": 0.4},
    "speeddev0.2": {"speed_dev": 0.2},
    "lc": LC,
    "lc-right": {**LC, "lc_speed_gain_right": 1.0, "lc_overtake_right": 0.5},
    "lc-dur6": {**LC, "lane_change_duration_s": 6.0},
    "lc-sigma0.3": {**LC, "lc_sigma": 0.3},
    "lc-aw0.2": {**LC, "awareness": 0.2},
}
PERIODS = (("i80", "0400-0415"), ("us101", "0750-0805"))


def real_behaviour():
    from gen.calibration.objective import real_behaviour as real

    return {("i80", "0400-0415"): real(str(SHARED / "i80_0400-0415_carfollowing_pairs.parquet"), "i80", "0400-0415").behaviour,
            ("us101", "0750-0805"): real(str(SHARED / "us101_subset_metric.csv.gz"), "us101", "0750-0805").behaviour}


def run_one(variant: str, loc: str, per: str, seed: int, minutes: float) -> dict:
    from gen.calibration.objective import BEHAVIOUR_TARGETS, measure
    from gen.calibration.runs import simulate
    from gen.traffic.macro import CELL_M, field_figures, read_real_fields, table_figures
    from sumo_scenarios.periods import resolve_period, with_params

    settings = with_params(resolve_period(loc, per), VARIANTS[variant])
    t0 = time.perf_counter()
    table, dur, stats = simulate(loc, settings, seed, minutes)
    real_f = read_real_fields(SHARED / "macro", loc, per)
    sim = table_figures(table, real_f.speed_mps.shape[0] * CELL_M, dur)
    real = field_figures(real_f)
    b = measure(table, BEHAVIOUR_TARGETS[(loc, per)])  # selected and smoothed as the calibration's target
    return {"variant": variant, "params": VARIANTS[variant], "location": loc, "period": per, "seed": seed,
            "minutes": minutes, "wall_s": round(time.perf_counter() - t0, 1), "teleports": stats.teleports,
            "collisions": stats.collisions,
            "section": {k: sim[k] for k in ("speed_kmh", "flow_vph", "density_vpkm")},
            "section_real": {k: real[k] for k in ("speed_kmh", "flow_vph", "density_vpkm")},
            "behaviour": b.to_dict()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", default="50")
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--variants", default=",".join(VARIANTS))
    a = p.parse_args(argv)
    done = set()
    if a.out.exists():
        for line in a.out.read_text().splitlines():
            r = json.loads(line)
            done.add((r["variant"], r["location"], r["period"], r["seed"], r["minutes"]))
    todo = [(v, loc, per, int(s)) for s in a.seeds.split(",") for v in a.variants.split(",") for loc, per in PERIODS
            if (v, loc, per, int(s), a.minutes) not in done]
    for k, (v, loc, per, s) in enumerate(todo):
        r = run_one(v, loc, per, s, a.minutes)
        with a.out.open("a") as f:
            f.write(json.dumps(r, sort_keys=True) + "\n")
        print(f"[{k + 1}/{len(todo)}] {v} {loc}:{per} seed {s}: {r['wall_s']} s", flush=True)
    report(a.out)
    return 0


def report(path: Path) -> None:
    from gen.traffic.behaviour import FIGURES, Behaviour, figure

    real = real_behaviour()
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    for loc, per in PERIODS:
        names = [n for n, _ in FIGURES]
        print(f"\n{loc}:{per}  " + " | ".join(names) + " | speed/flow/density err %")
        rb = real[(loc, per)]
        print("real       " + " | ".join(f"{figure(rb, n):.3f}" for n in names))
        for r in rows:
            if (r["location"], r["period"]) != (loc, per):
                continue
            b = Behaviour.from_dict(r["behaviour"])
            sec = " / ".join(f"{100 * (r['section'][k] / r['section_real'][k] - 1):+.0f}"
                             for k in ("speed_kmh", "flow_vph", "density_vpkm"))
            print(f"{r['variant']:<20} s{r['seed']} " + " | ".join(f"{figure(b, n):.3f}" for n in names)
                  + f" | {sec} | tp {r['teleports']} col {r['collisions']}")


if __name__ == "__main__":
    sys.exit(main())
