"""The calibration report: simulated against real traffic for each recorded period.

Library of ``calibration-report`` (:mod:`gen.calibration.report_cli`): each period's runs made
with ``gen-scenes`` (:func:`run_periods`, or read where a run of the same settings is there), then
:func:`render` writes the side-by-side space-time speed diagrams and speed profiles as PNG and
returns the Markdown table of simulated beside real section figures (Edie's space-mean speed,
flow and density; the 10/50/90th percentiles of 20 ft x 5 s cell speeds), the waves of each
period (:mod:`gen.traffic.waves`: wave speed and peak correlation), the I-80 time-headway and spacing
distributions and the spacing-speed relation (:mod:`gen.traffic.spacing`) against the real
car-following pairs, and the US-101 share of time spent in each lane. With replay runs
(``gen-scenes --replay``) it adds, per period, their waves and the cell-by-cell correlation of
their speed field with the real one, and their space-time diagrams beside the real ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gen.args import quiet_worker
from gen.traffic.macro import (BLOCK_S, CELL_M, block_speed_kmh, field_figures, fields, lane_shares, pairs_headways, profile_kmh,
                              read_real_fields, table_figures, table_headways)
from gen.traffic.spacing import curve_rows, pairs_curve, table_curve
from gen.traffic.waves import field_match, wave_measure


def period_run(location: str, period: str, minutes: float, runs: Path, seed: int = 0, warmup_s: float | None = None,
               overwrite: bool = False, replay: Path | None = None, replay_control: str | None = None):
    """The :class:`gen.simulate.RunSpec` of a period's run in ``runs`` (with ``replay``, the
    folder of the real fields: the replay of the period under ``replay_control``, in
    ``LOC-PERIOD-replay-sSEED`` as ``gen-scenes`` names it)."""
    from gen.simulate import RunSpec, replay_suffix

    name = f"{location}-{period}" + (replay_suffix(replay_control) if replay is not None else "")
    return RunSpec(location, period, None, minutes, seed, Path(runs) / f"{name}-s{seed}", progress=False,
                   warmup_s=warmup_s, overwrite=overwrite, replay=None if replay is None else Path(replay),
                   replay_control=replay_control if replay is not None else None)


def _run(spec) -> str:
    """The trajectories file of ``spec``'s run (made by ``gen-scenes`` unless a run with the same
    settings is already there)."""
    from gen.simulate import run_one

    run_one(spec)
    return str(spec.out / "trajectories.parquet")


def run_periods(jobs: list, workers: int) -> list[str]:
    """The trajectories files of the runs ``jobs`` (:class:`gen.simulate.RunSpec`, as
    :func:`period_run` makes them), ``workers`` in parallel; an interrupted pool leaves no
    temporary run directory behind."""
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
            for spec in jobs:  # the stopped workers' temporary run directories
                clean_stale(spec.out)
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


def plot_period(location, period, sim_f, real_f, out: Path, stem: str | None = None, profile: bool = True) -> None:
    """``STEM-spacetime.png`` (simulated beside real cell speeds) and, with ``profile``,
    ``STEM-profile.png``; ``STEM`` is ``LOC-PERIOD`` unless given."""
    stem = stem or f"{location}-{period}"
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
    _savefig(fig, out / f"{stem}-spacetime.png")
    plt.close(fig)
    if not profile:
        return
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for f, lab in ((sim_f, "SUMO (simulated)"), (real_f, "NGSIM (real)")):
        prof = profile_kmh(f)
        ax.plot((np.arange(len(prof)) + 0.5) * f.cell_m, prof, label=lab)
    ax.set_xlabel("distance along section (m)")
    ax.set_ylabel("mean cell speed (km/h)")
    ax.set_title(f"{location} {period}: speed profile", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _savefig(fig, out / f"{stem}-profile.png")
    plt.close(fig)


def plot_spacing(sim, real, out: Path) -> None:
    """``i80-0400-0415-spacing.png``: median spacing per speed bin with its 10-90th percentile
    band, simulated against real (:class:`gen.traffic.spacing.SpacingCurve` s), and the medians of the
    0.5 m/s fine bins holding at least :data:`gen.traffic.spacing.MATCHED_MIN_SAMPLES` samples (dotted),
    the relation :func:`gen.traffic.spacing.matched_spacing` reads."""
    from gen.traffic.spacing import FINE_BINS_MPS, MATCHED_MIN_SAMPLES

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for c, lab, col in ((sim, "SUMO (simulated)", "C0"), (real, "NGSIM (real pairs)", "C1")):
        v = np.asarray(c.speed_p50_mps)
        ax.plot(v, c.spacing_p50_m, "o-", color=col, label=f"{lab}: median")
        ax.fill_between(v, c.spacing_p10_m, c.spacing_p90_m, color=col, alpha=0.2, label=f"{lab}: p10-p90")
        if len(c.fine_n) == len(FINE_BINS_MPS):
            fine = [c.fine_spacing_p50_m[i] if n >= MATCHED_MIN_SAMPLES else np.nan for i, n in enumerate(c.fine_n)]
            ax.plot([sum(b) / 2 for b in FINE_BINS_MPS], fine, ":", color=col, lw=1.2,  # gaps where a fine bin is thin
                    label=f"{lab}: median per 0.5 m/s")
    for lo, _ in real.bins[1:]:
        ax.axvline(lo, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("follower speed (m/s; bin medians, bins 2-5-8-12-20)")
    ax.set_ylabel("spacing, front to front (m)")
    ax.set_title("I-80 4:00-4:15, lanes 1-3: spacing against speed", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _savefig(fig, out / "i80-0400-0415-spacing.png")
    plt.close(fig)


def wave_cell(w) -> str:
    """A :class:`gen.traffic.waves.Wave` as ``speed km/h, peak correlation``."""
    return f"{w.speed_kmh:.1f} km/h, {w.peak_corr:.2f}"


def seeds_wave_cell(ws: list) -> str:
    """Several seeds' :class:`gen.traffic.waves.Wave` s: the median wave speed over the seeds whose peak
    lies off lag 0 (a peak at lag 0 has no speed; one near it, a speed of hundreds of km/h, which a
    mean would carry), the mean peak correlation, then each seed's two figures."""
    if len(ws) == 1:
        return wave_cell(ws[0])
    speeds = [w.speed_kmh for w in ws]
    finite = [v for v in speeds if np.isfinite(v)]
    head = f"{np.median(finite):.1f} km/h" if finite else "no wave speed"
    each = " / ".join(f"{v:.1f}" if np.isfinite(v) else "lag 0" for v in speeds)
    return (f"{head}, {np.mean([w.peak_corr for w in ws]):.2f} (seeds: {each} km/h; "
            f"{' / '.join(f'{w.peak_corr:.2f}' for w in ws)})")


def block_row(name: str, sim, real) -> str:
    """A Markdown row of block speeds, ``SUMO / real`` per block ("-" where a block is unsampled)."""
    def f(v):
        return f"{v:.0f}" if np.isfinite(v) else "-"
    return f"| {name} | " + " | ".join(f"{f(a)} / {f(b)}" for a, b in zip(sim, real)) + " |"


def headway_rows(a: dict, b: dict) -> list[str]:
    """Markdown rows of simulated (``a``) against real (``b``) :func:`gen.traffic.macro.headway_figures`."""
    rows = ["", "| I-80 0400-0415, lanes 1-3 | p10 | p50 | p90 |", "|---|---|---|---|"]
    for name, key in (("time headway (s)", "th"), ("spacing (m)", "sp")):
        rows.append(f"| {name}: SUMO / real | " + " | ".join(f"{a[f'{key}_p{q}']:.2f} / {b[f'{key}_p{q}']:.2f}"
                                                          for q in (10, 50, 90)) + " |")
    return rows


def _headers(control: str) -> tuple[list[str], list[str], list[str], list[str]]:
    """The report's tables before their rows: section figures, waves, blocks, replays."""
    md = ["| period | speed km/h SUMO / real | flow veh/h SUMO / real | density veh/km SUMO / real | "
          "cell speed p10 / p50 / p90 km/h SUMO | real |", "|---|---|---|---|---|---|"]
    waves = ["", "Waves (speed series of the bands at 15-25 % and 75-85 % of the section, trends slower than "
             "60 s removed, cross-correlated over lags of 0-120 s): wave speed, peak correlation.", "",
             "| period | SUMO (median wave speed and mean peak correlation of the seeds; each seed) | real |",
             "|---|---|---|"]
    blocks = ["", f"Through the quarter-hour: the mean cell speed of the section's upstream half per "
              f"{BLOCK_S / 60:g} minutes, km/h, SUMO (mean of the seeds) / real.", ""]
    rep = ["", f"Replays (`gen-scenes --replay --replay-control {control}`: the recorded entries and the speed at the "
           "section's end): macroscopic "
           "figures, waves, the cell-by-cell correlation of the 20 ft x 5 s speed field with the real one, the same "
           "with each row's own mean over time removed from both fields (without the mean speed profile), the "
           "correlation over time of the downstream tenth's and of the upstream half's speed series with the real ones, "
           "trends slower than a minute removed (the waves alone), and the mean speed of the upstream and the "
           "downstream tenth of the section.", "",
           "| period | speed km/h replay / real | flow veh/h replay / real | density veh/km replay / real | "
           "waves replay | waves real | field correlation | rows' means removed | waves' correlation, downstream tenth / "
           "upstream half | upstream tenth km/h replay / real | downstream tenth |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    return md, waves, blocks, rep


@dataclass
class _SeedRuns:
    """What a period's runs (one per seed) give the report."""

    figs: list = field(default_factory=list)
    heads: list = field(default_factory=list)
    shares: list = field(default_factory=list)
    waves: list = field(default_factory=list)
    curves: list = field(default_factory=list)
    blocks: list = field(default_factory=list)


def _seed_runs(loc: str, per: str, paths: list[str], real_f, length: float, dur: float, macro: Path,
               pairs: pd.DataFrame | None, out: Path) -> _SeedRuns:
    """Each seed's run read once: its figures, waves and blocks (headways and the spacing curve on
    I-80 4:00-4:15 with pairs, lane shares on US-101); the first seed's diagrams written."""
    got = _SeedRuns()
    for i, path in enumerate(paths):
        sim = pd.read_parquet(path)
        got.figs.append(table_figures(sim, length, dur))
        sim_f = fields(sim, length, dur)
        got.waves.append(wave_measure(sim_f.speed_mps, sim_f.cell_m, sim_f.cell_s))
        got.blocks.append(block_speed_kmh(sim_f))
        if i == 0:
            plot_period(loc, per, sim_f, real_f, out)
        if loc == "i80" and per == "0400-0415" and pairs is not None:
            got.heads.append(table_headways(sim))
            got.curves.append(table_curve(sim))
        if loc == "us101":
            got.shares.append(lane_shares(sim, macro, loc, per))
        del sim
    return got


def _figures_row(name: str, figs: list[dict], r: dict) -> str:
    """The section figures' row: the seeds' mean against the real, [min-max] over the seeds."""
    s = {k: float(np.mean([f[k] for f in figs])) for k in figs[0]}

    def rel(k, fmt="{:.1f}"):
        rng = f" [{fmt.format(min(f[k] for f in figs))}-{fmt.format(max(f[k] for f in figs))}]" if len(figs) > 1 else ""
        return f"{fmt.format(s[k])} / {fmt.format(r[k])} ({100 * (s[k] - r[k]) / r[k]:+.0f} %){rng}"

    return (f"| {name} | {rel('speed_kmh')} | {rel('flow_vph', '{:.0f}')} | {rel('density_vpkm')} | "
            f"{s['p10_kmh']:.0f} / {s['p50_kmh']:.0f} / {s['p90_kmh']:.0f} | "
            f"{r['p10_kmh']:.0f} / {r['p50_kmh']:.0f} / {r['p90_kmh']:.0f} |")


def _pairs_lines(per: str, got: _SeedRuns, paths: list[str], pairs: pd.DataFrame, out: Path) -> list[str]:
    """The headway rows and the spacing-speed curve against the real pairs (its figure written)."""
    lines = headway_rows({k: float(np.mean([h[k] for h in got.heads])) for k in got.heads[0]}, pairs_headways(pairs))
    real_c = pairs_curve(pairs)
    pooled = pd.concat([pd.read_parquet(p) for p in paths]) if len(got.curves) > 1 else None
    sim_c = table_curve(pooled) if pooled is not None else got.curves[0]  # the seeds' rows pooled
    del pooled
    lines += ["", f"Spacing against speed, I-80 {per}, lanes 1-3, car following as in the real pairs "
              "(one leader for at least 30 s, time headway below 5 s), the seeds' rows pooled:", ""]
    lines += curve_rows(sim_c, real_c)
    plot_spacing(sim_c, real_c, out)
    return lines


def _replay_row(loc: str, per: str, paths: list[str], real_f, r: dict, real_w, length: float, dur: float,
                control: str, out: Path) -> str:
    """A period's replays' row (the first seed's diagram written)."""
    from gen.simulate import replay_suffix

    rf, rw, rc = [], [], []
    for i, path in enumerate(paths):
        sim = pd.read_parquet(path)
        rf.append(table_figures(sim, length, dur))
        sim_f = fields(sim, length, dur)
        rw.append(wave_measure(sim_f.speed_mps, sim_f.cell_m, sim_f.cell_s))
        rc.append(field_match(sim_f.speed_mps, real_f.speed_mps, cell_s=real_f.cell_s))
        if i == 0:
            plot_period(loc, per, sim_f, real_f, out, stem=f"{loc}-{per}{replay_suffix(control)}", profile=False)
        del sim
    m = {k: float(np.mean([f[k] for f in rf])) for k in rf[0]}

    def cell(k, fmt="{:.1f}"):
        return f"{fmt.format(m[k])} / {fmt.format(r[k])} ({100 * (m[k] - r[k]) / r[k]:+.0f} %)"

    return (f"| {loc} {per} | {cell('speed_kmh')} | {cell('flow_vph', '{:.0f}')} | {cell('density_vpkm')} | "
            f"{seeds_wave_cell(rw)} | {wave_cell(real_w)} | {np.mean([c.field_corr for c in rc]):.2f} | "
            f"{np.mean([c.anomaly_corr for c in rc]):.2f} | "
            f"{np.mean([c.wave_corr[-1] for c in rc]):.2f} / "
            f"{np.mean([c.halves('wave_corr')[0] for c in rc]):.2f} | "
            f"{np.mean([c.sim_kmh[0] for c in rc]):.0f} / {rc[0].real_kmh[0]:.0f} | "
            f"{np.mean([c.sim_kmh[-1] for c in rc]):.0f} / {rc[0].real_kmh[-1]:.0f} |")


def render(todo: list[tuple[str, str]], paths: dict[tuple[str, str], list[str]], macro: Path, minutes: float,
           seeds: list[int], pairs: pd.DataFrame | None, out: Path,
           replays: dict[tuple[str, str], list[str]] | None = None, replay_control: str | None = None) -> str:
    """The report's Markdown over the periods ``todo`` (``paths``: each period's trajectories
    files, one per seed; ``replays``: its replay runs' files alike, made under ``replay_control``,
    which names their diagrams as ``gen-scenes`` names their folders), its figures written into ``out``."""
    from sumo_scenarios.replay import CONTROLS

    control = replay_control or CONTROLS[0]
    md, waves, blocks, rep = _headers(control)
    extra = []
    for loc, per in todo:
        real_f = read_real_fields(macro, loc, per)
        length = real_f.speed_mps.shape[0] * CELL_M
        dur = minutes * 60.0
        r = field_figures(real_f)
        real_w = wave_measure(real_f.speed_mps, real_f.cell_m, real_f.cell_s)
        got = _seed_runs(loc, per, paths[(loc, per)], real_f, length, dur, macro, pairs, out)
        md.append(_figures_row(f"{loc} {per}", got.figs, r))
        waves.append(f"| {loc} {per} | {seeds_wave_cell(got.waves)} | {wave_cell(real_w)} |")
        sim_mb, real_b = np.mean(got.blocks, axis=0), block_speed_kmh(real_f)
        n_b = min(len(sim_mb), len(real_b))  # the recorded minutes' blocks
        if len(blocks) == 3:
            blocks += ["| period | " + " | ".join(f"{i * BLOCK_S / 60:g}-{min(dur, (i + 1) * BLOCK_S) / 60:g} min"
                                                 for i in range(n_b)) + " |", "|---|" + "---|" * n_b]
        blocks.append(block_row(f"{loc} {per}", sim_mb[:n_b], real_b[:n_b]))
        if got.heads:
            extra += _pairs_lines(per, got, paths[(loc, per)], pairs, out)
        if replays and (loc, per) in replays:
            rep.append(_replay_row(loc, per, replays[(loc, per)], real_f, r, real_w, length, dur, control, out))
        if got.shares:
            sim_l = np.mean([x[0] for x in got.shares], axis=0)
            extra.append(f"\nUS-101 {per}: share of time spent in lanes 1 / 2 / 3 / 4 / 5 / 6-8 (auxiliary and ramps): "
                         f"SUMO {' / '.join(f'{100 * v:.1f}' for v in sim_l)} %, "
                         f"real {' / '.join(f'{100 * v:.1f}' for v in got.shares[0][1])} %")
    head = (f"Seeds {', '.join(map(str, seeds))}: figures are their mean, [min-max] over the seeds; "
            f"diagrams from seed {seeds[0]}.\n\n" if len(seeds) > 1 else "")
    tail = rep if replays else []
    return head + "\n".join(md + waves + blocks + extra + tail) + "\n"


def write_text(path: Path, text: str) -> None:
    """``path`` whole or not at all (written under a temporary name, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
