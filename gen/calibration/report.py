"""The calibration report: simulated against real traffic for each recorded period.

Library of ``calibration-report`` (:mod:`gen.calibration.report_cli`): each period's runs made
with ``gen-scenes`` (:func:`run_periods`, or read where a run of the same settings is there), then
:func:`render` writes the side-by-side space-time speed diagrams and speed profiles as PNG and
returns the Markdown table of simulated beside real section figures (Edie's space-mean speed,
flow and density; the 10/50/90th percentiles of 20 ft x 5 s cell speeds), the I-80 time-headway
and spacing distributions against the real car-following pairs, and the US-101 share of time
spent in each lane.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gen.args import quiet_worker
from gen.macro import (CELL_M, field_figures, fields, lane_shares, pairs_headways, profile_kmh, read_real_fields,
                       table_figures, table_headways)


def period_run(location: str, period: str, minutes: float, runs: Path, seed: int = 0, warmup_s: float | None = None,
               overwrite: bool = False):
    """The :class:`gen.simulate.RunSpec` of a period's run in ``runs``."""
    from gen.simulate import RunSpec

    return RunSpec(location, period, None, minutes, seed, Path(runs) / f"{location}-{period}-s{seed}", progress=False,
                   warmup_s=warmup_s, overwrite=overwrite)


def run_period(location: str, period: str, minutes: float, runs: Path, seed: int = 0, warmup_s: float | None = None,
               overwrite: bool = False) -> Path:
    """The trajectories file of the period's run in ``runs`` (made by ``gen-scenes`` unless a run
    with the same settings is already there)."""
    from gen.simulate import run_one

    spec = period_run(location, period, minutes, runs, seed, warmup_s, overwrite)
    run_one(spec)
    return spec.out / "trajectories.parquet"


def _run(args) -> str:
    return str(run_period(*args))


def run_periods(jobs: list[tuple], workers: int) -> list[str]:
    """The trajectories files of :func:`run_period` for every job's arguments, ``workers`` in
    parallel; an interrupted pool leaves no temporary run directory behind."""
    if workers <= 1:
        return [_run(j) for j in jobs]
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers, initializer=quiet_worker) as pool:
        try:
            return pool.map(_run, jobs)
        except BaseException:
            from gen.output import clean_stale

            pool.terminate()
            pool.join()
            for j in jobs:  # the stopped workers' temporary run directories
                clean_stale(period_run(*j).out)
            raise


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
    """``LOC-PERIOD-spacetime.png`` (simulated beside real cell speeds) and ``LOC-PERIOD-profile.png``."""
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


def render(todo: list[tuple[str, str]], paths: dict[tuple[str, str], list[str]], macro: Path, minutes: float,
           seeds: list[int], pairs: pd.DataFrame | None, out: Path) -> str:
    """The report's Markdown over the periods ``todo`` (``paths``: each period's trajectories
    files, one per seed), its figures written into ``out``."""
    md = ["| period | speed km/h SUMO / real | flow veh/h SUMO / real | density veh/km SUMO / real | "
          "cell speed p10 / p50 / p90 km/h SUMO | real |", "|---|---|---|---|---|---|"]
    extra = []
    for loc, per in todo:
        real_f = read_real_fields(macro, loc, per)
        length = real_f.speed_mps.shape[0] * CELL_M
        dur = minutes * 60.0
        r = field_figures(real_f)
        figs, heads, shares = [], [], []
        for i, path in enumerate(paths[(loc, per)]):
            sim = pd.read_parquet(path)
            figs.append(table_figures(sim, length, dur))
            if i == 0:
                plot_period(loc, per, fields(sim, length, dur), real_f, out)
            if loc == "i80" and per == "0400-0415" and pairs is not None:
                heads.append(table_headways(sim))
            if loc == "us101":
                shares.append(lane_shares(sim, macro, loc, per))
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
    return head + "\n".join(md + extra) + "\n"


def write_text(path: Path, text: str) -> None:
    """``path`` whole or not at all (written under a temporary name, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
