"""``calibration-report``: simulated against real traffic for each recorded period.

    calibration-report --macro DIR [--pairs FILE] [--runs DIR] [--minutes 15] [--periods ...]
                       [--seeds 0,1,2] [--workers 2] [--out DIR] [--overwrite]

Runs each period with ``gen-scenes`` (or reads the run already in ``--runs`` with the same
settings), prints a Markdown table of simulated beside real section figures (Edie's space-mean
speed, flow and density; the 10/50/90th percentiles of 20 ft x 5 s cell speeds), the I-80
time-headway and spacing distributions against the real car-following pairs (``--pairs``), and the
US-101 share of time spent in each lane (auxiliary and ramp lanes together) against the real
per-lane densities;
writes side-by-side space-time speed diagrams and along-section speed profiles as PNG. Every
argument, and every run directory in ``--runs``, is checked before the first run starts (a run
directory of other settings is replaced only with ``--overwrite``, as in ``gen-scenes``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from gen.args import MAX_SIM_S, Parser, UsageError, guarded, integer, quiet_worker, real, recorded_periods, seed_list
from gen.macro import (CELL_M, REAL_FILES, field_figures, lane_shares, fields, macro_files, pairs_headways, profile_kmh,
                       read_real_fields, table_figures, table_headways)
from gen.output import check_writable

FT = 0.3048


def period_run(location: str, period: str, minutes: float, runs: Path, seed: int = 0, warmup_s: float | None = None,
               overwrite: bool = False):
    """The :class:`gen.cli.RunSpec` of a period's run in ``runs``."""
    from gen.cli import RunSpec

    return RunSpec(location, period, None, minutes, seed, Path(runs) / f"{location}-{period}-s{seed}", progress=False,
                   warmup_s=warmup_s, overwrite=overwrite)


def run_period(location: str, period: str, minutes: float, runs: Path, seed: int = 0, warmup_s: float | None = None,
               overwrite: bool = False) -> Path:
    """The trajectories file of the period's run in ``runs`` (made by ``gen-scenes`` unless a run
    with the same settings is already there)."""
    from gen.cli import run_one

    spec = period_run(location, period, minutes, runs, seed, warmup_s, overwrite)
    run_one(spec)
    return spec.out / "trajectories.parquet"


def _savefig(fig, path: Path) -> None:
    """A figure as PNG, whole or not at all."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        fig.savefig(tmp, dpi=90, format="png")
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
    _savefig(fig, out / f"{location}-{period}-spacetime.png")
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
    _savefig(fig, out / f"{location}-{period}-profile.png")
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


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="calibration-report", description=__doc__.split("\n\n")[0])
    p.add_argument("--macro", type=Path, required=True, metavar="DIR",
                   help="folder of the real NGSIM_*_Data.txt.gz fields (required)")
    p.add_argument("--pairs", type=Path, default=None, metavar="FILE",
                   help="I-80 car-following pairs parquet: adds the headway rows (default: none)")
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
    return p


def _main(argv: list[str] | None) -> int:
    a = build_parser().parse_args(argv)
    if not a.macro.is_dir():
        raise UsageError(f"--macro {a.macro}: not a folder")
    seeds = a.seeds
    todo = list(REAL_FILES) if a.periods is None else a.periods
    for loc, per in todo:
        missing = [f for f in macro_files(loc, per) if not (a.macro / f).is_file()]
        if missing:
            raise UsageError(f"--macro {a.macro}: lacks {', '.join(missing)} ({loc}:{per})")
    pairs = None
    if a.pairs is not None:
        if not a.pairs.is_file():
            raise UsageError(f"--pairs {a.pairs}: not a file")
        try:
            pairs = pd.read_parquet(a.pairs)
            pairs_headways(pairs)
        except (OSError, ValueError, KeyError) as e:
            raise UsageError(f"--pairs {a.pairs}: not a car-following pairs parquet ({type(e).__name__}: {e})") from None
    check_writable(a.out)
    check_writable(a.runs, "--runs")
    jobs = [(loc, per, a.minutes, str(a.runs), sd, a.warmup_s, a.overwrite) for loc, per in todo for sd in seeds]
    from gen.cli import preflight

    for j in jobs:  # every run checked before the first starts
        spec = period_run(*j)
        spec.validate()
        preflight(spec, "--runs")
    a.out.mkdir(parents=True, exist_ok=True)
    if a.workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(a.workers, initializer=quiet_worker) as pool:
            try:
                paths = pool.map(_run, jobs)
            except BaseException:
                from gen.output import clean_stale

                pool.terminate()
                pool.join()
                for j in jobs:  # the stopped workers' temporary run directories
                    clean_stale(period_run(*j).out)
                raise
    else:
        paths = [_run(j) for j in jobs]
    by_period = {}
    for j, path in zip(jobs, paths):
        by_period.setdefault((j[0], j[1]), []).append(path)
    md = ["| period | speed km/h SUMO / real | flow veh/h SUMO / real | density veh/km SUMO / real | "
          "cell speed p10 / p50 / p90 km/h SUMO | real |", "|---|---|---|---|---|---|"]
    extra = []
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


def main(argv: list[str] | None = None) -> int:
    return guarded("calibration-report", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    sys.exit(main())
