"""``calibration-report``: simulated against real traffic for each recorded period.

    calibration-report --macro DIR [--pairs FILE] [--runs DIR] [--minutes 15] [--periods ...]
                       [--seeds 0,1,2] [--workers 2] [--out DIR]

Runs each period with ``gen-scenes`` (or reads the run already in ``--runs`` with the same
settings), prints a Markdown table of simulated beside real section figures (Edie's space-mean
speed, flow and density; the 10/50/90th percentiles of 20 ft x 5 s cell speeds), the I-80
time-headway and spacing distributions against the real car-following pairs (``--pairs``), and the
US-101 share of time spent in each lane (auxiliary and ramp lanes together) against the real
per-lane densities;
writes side-by-side space-time speed diagrams and along-section speed profiles as PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from gen.macro import (CELL_M, REAL_FILES, field_figures, lane_shares, fields, pairs_headways, profile_kmh, read_real_fields,
                       table_figures, table_headways)

FT = 0.3048


def run_period(location: str, period: str, minutes: float, runs: Path, seed: int = 0, warmup_s: float | None = None) -> Path:
    """The trajectories file of the period's run in ``runs`` (made by ``gen-scenes`` unless a run
    with the same settings is already there)."""
    from gen.cli import RunSpec, run_one

    spec = RunSpec(location, period, None, minutes, seed, Path(runs) / f"{location}-{period}-s{seed}", progress=False,
                   warmup_s=warmup_s)
    run_one(spec)
    return spec.out / "trajectories.parquet"


def plot_period(location, period, sim_f, real_f, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
    for ax, f, title in ((axes[0], sim_f, "SUMO (simulated)"), (axes[1], real_f, "NGSIM (real)")):
        n = min(sim_f.speed_mps.shape[0], real_f.speed_mps.shape[0])
        im = ax.imshow(f.speed_mps[:n] * 3.6, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0, vmax=70,
                       extent=[0, f.speed_mps.shape[1] * f.cell_s / 60, 0, n * f.cell_m])
        ax.set_title(f"{location} {period}: {title}", fontsize=9)
        ax.set_xlabel("time (min)")
    axes[0].set_ylabel("distance along section (m)")
    fig.subplots_adjust(bottom=0.16, left=0.07, right=0.85, top=0.9)
    fig.colorbar(im, ax=axes, label="speed (km/h)")
    fig.savefig(out / f"{location}-{period}-spacetime.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for f, lab in ((sim_f, "SUMO (simulated)"), (real_f, "NGSIM (real)")):
        prof = profile_kmh(f)
        ax.plot((np.arange(len(prof)) + 0.5) * f.cell_m, prof, label=lab)
    ax.set_xlabel("distance along section (m)")
    ax.set_ylabel("mean cell speed (km/h)")
    ax.set_title(f"{location} {period}: speed profile", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{location}-{period}-profile.png", dpi=90)
    plt.close(fig)


def headway_rows(a: dict, b: dict) -> list[str]:
    """Markdown rows of simulated (``a``) against real (``b``) :func:`gen.macro.headway_figures`."""
    rows = ["", "| I-80 0400-0415, lanes 1-3 | p10 | p50 | p90 |", "|---|---|---|---|"]
    for name, key in (("time headway (s)", "th"), ("spacing (m)", "sp")):
        rows.append(f"| {name}: SUMO / real | " + " | ".join(f"{a[f'{key}_p{q}']:.2f} / {b[f'{key}_p{q}']:.2f}"
                                                          for q in (10, 50, 90)) + " |")
    return rows


def _run(args) -> str:
    return str(run_period(*args))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="calibration-report", description=__doc__.split("\n\n")[0])
    p.add_argument("--macro", type=Path, required=True)
    p.add_argument("--pairs", type=Path, default=None, help="I-80 car-following pairs parquet")
    p.add_argument("--runs", type=Path, default=Path("data/sumo"))
    p.add_argument("--minutes", type=float, default=15.0)
    p.add_argument("--warmup-s", type=float, default=None, help="simulation warm-up (default: the period's)")
    p.add_argument("--periods", default=None, help="comma-separated location:period (default all six)")
    p.add_argument("--seeds", default="0", help="comma-separated seeds: figures are their mean (range beside)")
    p.add_argument("--workers", type=int, default=1, help="runs in parallel")
    p.add_argument("--out", type=Path, default=Path("docs/calibration"))
    a = p.parse_args(argv)
    if not a.macro.is_dir():
        p.exit(2, f"calibration-report: error: --macro {a.macro}: not a folder\n")
    try:
        seeds = [int(x) for x in a.seeds.split(",")]
    except ValueError:
        p.exit(2, f"calibration-report: error: --seeds {a.seeds!r}: not comma-separated integers\n")
    a.out.mkdir(parents=True, exist_ok=True)
    todo = list(REAL_FILES) if a.periods is None else [tuple(x.split(":")) for x in a.periods.split(",")]
    jobs = [(loc, per, a.minutes, str(a.runs), sd, a.warmup_s) for loc, per in todo for sd in seeds]
    if a.workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(a.workers) as pool:
            paths = pool.map(_run, jobs)
    else:
        paths = [_run(j) for j in jobs]
    by_period = {}
    for j, path in zip(jobs, paths):
        by_period.setdefault((j[0], j[1]), []).append(path)
    md = ["| period | speed km/h SUMO / real | flow veh/h SUMO / real | density veh/km SUMO / real | "
          "cell speed p10 / p50 / p90 km/h SUMO | real |", "|---|---|---|---|---|---|"]
    extra = []
    pairs = pd.read_parquet(a.pairs) if a.pairs is not None and a.pairs.exists() else None
    for loc, per in todo:
        real_f = read_real_fields(a.macro, loc, per)
        length = real_f.speed_mps.shape[0] * CELL_M
        dur = a.minutes * 60.0
        r = field_figures(real_f)
        figs, heads, shares = [], [], []
        for i, path in enumerate(by_period[(loc, per)]):
            sim = pd.read_parquet(path)
            figs.append(table_figures(sim, length, dur))
            if i == 0:
                plot_period(loc, per, fields(sim, length, dur), real_f, a.out)
            if loc == "i80" and per == "0400-0415" and pairs is not None:
                heads.append(table_headways(sim))
            if loc == "us101":
                shares.append(lane_shares(sim, a.macro, loc, per))
            del sim
        s = {k: float(np.mean([f[k] for f in figs])) for k in figs[0]}

        def rel(k, fmt="{:.1f}"):
            rng = f" [{fmt.format(min(f[k] for f in figs))}-{fmt.format(max(f[k] for f in figs))}]" if len(figs) > 1 else ""
            return f"{fmt.format(s[k])} / {fmt.format(r[k])} ({100 * (s[k] - r[k]) / r[k]:+.0f} %){rng}"

        md.append(f"| {loc} {per} | {rel('speed_kmh')} | {rel('flow_vph', '{:.0f}')} | {rel('density_vpkm')} | "
                  f"{s['p10_kmh']:.0f} / {s['p50_kmh']:.0f} / {s['p90_kmh']:.0f} | "
                  f"{r['p10_kmh']:.0f} / {r['p50_kmh']:.0f} / {r['p90_kmh']:.0f} |")
        if heads:
            extra += headway_rows({k: float(np.mean([h[k] for h in heads])) for k in heads[0]}, pairs_headways(pairs))
        if shares:
            sim_l = np.mean([x[0] for x in shares], axis=0)
            extra.append(f"\nUS-101 {per}: share of time spent in lanes 1 / 2 / 3 / 4 / 5 / 6-8 (auxiliary and ramps): "
                         f"SUMO {' / '.join(f'{100 * v:.1f}' for v in sim_l)} %, "
                         f"real {' / '.join(f'{100 * v:.1f}' for v in shares[0][1])} %")
    head = (f"Seeds {', '.join(map(str, seeds))}: figures are their mean, [min-max] over the seeds; "
            f"diagrams from seed {seeds[0]}.\n\n" if len(seeds) > 1 else "")
    text = head + "\n".join(md + extra) + "\n"
    tmp = a.out / "calibration.md.tmp"
    tmp.write_text(text)
    tmp.replace(a.out / "calibration.md")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
