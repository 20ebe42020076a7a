"""Replay end-speed controls against the real road: every period replayed under each control on
several seeds, scored as ``experiments/cf_models.py`` scores a run, and summed up per period and control
against the replay goals (wave speed within 30 % of the real, peak correlation at least 0.6 of
the real, field correlation at least 0.5).

    python -m experiments.replay_controls --macro DIR [--controls track,sign] [--seeds 0,1,2]
        [--periods i80:0400-0415,...] [--minutes 15] [--drivers KEY=VALUE,...] [--pairs FILE] [--end-lead-s S]
        [--track-measure-m M]

``--drivers`` sets calibrated driver parameters over each period's preset
(:data:`sumo_scenarios.periods.FITTED_PARAMS`, e.g. ``tau_s=1.134,stratified=1``). Prints one
line per run as it ends, then the summary as a Markdown table: per period and control the
section's speed / flow / density against the real (means over the seeds; the speed's range), the
wave speed (median; the runs within 30 % of the real), the peak correlation as a share of the
real (mean; the runs at >= 0.6) and the field correlation (mean ± sd; the runs at >= 0.5); with
``--pairs`` (the real I-80 car-following pairs) the rows of the period they come from (I-80
4:00-4:15) add the median spacing per speed bin against the real (each seed's). A second table
says where the field correlation is lost (:func:`gen.traffic.waves.field_match`): the field correlation
with each row's own mean removed, the band correlations over time of the upstream and downstream
halves, the same with trends slower than a minute removed (the end tenth, the tenth at 70-80 %
and the upstream half), the mean speed of the upstream and the end tenth, the lag of the end band behind the end
speed series the control imposes (:func:`experiments.measures.response_delay`) and the cells' density per
speed bin against the real (:func:`experiments.measures.density_by_speed`). One SUMO process at a time;
nothing is written.
"""

from __future__ import annotations

import argparse
import sys
import types
import warnings
from pathlib import Path

import numpy as np

PERIODS = ("i80:0400-0415", "i80:0500-0515", "i80:0515-0530", "us101:0750-0805", "us101:0805-0820", "us101:0820-0835")


def goals(r: dict) -> dict:
    """One run's figures against the goals (cf_models.run_variant's dict)."""
    ws, wr = r["wave"]
    rel = {k: 100 * (r["macro"][k][0] - r["macro"][k][1]) / r["macro"][k][1] for k in ("speed_kmh", "flow_vph", "density_vpkm")}
    spacing = None
    if "spacing" in r:
        cs, rc, _ = r["spacing"]
        spacing = [100 * (a - b) / b for a, b in zip(cs.spacing_p50_m, rc.spacing_p50_m)]
    wave_ok = bool(np.isfinite(ws.speed_kmh) and abs(ws.speed_kmh - wr.speed_kmh) <= 0.3 * abs(wr.speed_kmh))
    peak = ws.peak_corr / wr.peak_corr
    m = r["match"]
    dens = [100 * (x - y) / y for x, y in zip(*r["density"])]
    return {"match": m, "density": dens, "delay_s": r.get("delay_s", float("nan")),
            "rel": rel, "wave": ws.speed_kmh, "real_wave": wr.speed_kmh, "wave_ok": wave_ok, "peak": peak,
            "peak_ok": bool(peak >= 0.6), "field": r["field_corr"], "field_ok": bool(r["field_corr"] >= 0.5),
            "spacing": spacing}


def summary_row(period: str, control: str, runs: list[dict]) -> str:
    n = len(runs)
    rel = lambda k: np.array([g["rel"][k] for g in runs])  # noqa: E731
    macro = " / ".join(f"{rel(k).mean():+.0f}" for k in ("speed_kmh", "flow_vph", "density_vpkm"))
    speed = rel("speed_kmh")
    waves = np.array([g["wave"] for g in runs])
    field = np.array([g["field"] for g in runs])
    cells = [period, control, f"{macro} % (speed {speed.min():+.0f} to {speed.max():+.0f})",
             f"{np.nanmedian(waves):.1f} ({runs[0]['real_wave']:.1f}); {sum(g['wave_ok'] for g in runs)}/{n}",
             f"{np.mean([g['peak'] for g in runs]):.2f}; {sum(g['peak_ok'] for g in runs)}/{n}",
             f"{field.mean():.2f} ± {field.std(ddof=1) if n > 1 else 0:.2f}; {sum(g['field_ok'] for g in runs)}/{n}"]
    if any(g["spacing"] is not None for g in runs):
        cells.append("; ".join(" / ".join("-" if x != x else f"{x:+.0f}" for x in g["spacing"]) + " %" for g in runs))
    else:
        cells.append("")
    return "| " + " | ".join(cells) + " |"


def diagnosis_row(period: str, control: str, runs: list[dict]) -> str:
    """Where the field correlation is lost: means over the seeds."""
    mean = lambda xs: float(np.nanmean(xs))  # noqa: E731
    up = mean([g["match"].halves("band_corr")[0] for g in runs])
    down = mean([g["match"].halves("band_corr")[1] for g in runs])
    first = f"{mean([g['match'].sim_kmh[0] for g in runs]):.0f} / {runs[0]['match'].real_kmh[0]:.0f}"
    last = f"{mean([g['match'].sim_kmh[-1] for g in runs]):.0f} / {runs[0]['match'].real_kmh[-1]:.0f}"
    with warnings.catch_warnings():  # a bin no cell of any seed's run falls in is shown as "-"
        warnings.simplefilter("ignore", RuntimeWarning)
        dens = " / ".join("-" if not np.isfinite(x) else f"{x:+.0f}" for x in np.nanmean([g["density"] for g in runs], axis=0))
    wave = lambda k: mean([g["match"].wave_corr[k] for g in runs])  # noqa: E731
    wave_up = mean([g["match"].halves("wave_corr")[0] for g in runs])
    cells = [period, control, f"{mean([g['field'] for g in runs]):.2f}", f"{mean([g['match'].anomaly_corr for g in runs]):.2f}",
             f"{up:.2f} / {down:.2f}", f"{wave(-1):.2f} / {wave(-3):.2f} / {wave_up:.2f}", first, last, f"{np.nanmedian([g['delay_s'] for g in runs]):.0f}", f"{dens} %"]
    return "| " + " | ".join(cells) + " |"


def main(argv=None) -> int:
    from experiments import cf_models
    from gen.calibration.objective import DRIVER_PERIODS
    from sumo_scenarios.replay import CONTROLS

    p = argparse.ArgumentParser(prog="replay_controls", description=__doc__.split("\n\n")[0])
    p.add_argument("--macro", type=Path, required=True, metavar="DIR", help="folder of the real NGSIM_*_Data.txt.gz fields")
    p.add_argument("--controls", default="track,sign", help="comma-separated replay controls (default %(default)s)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default %(default)s)")
    p.add_argument("--periods", default=",".join(PERIODS), help="comma-separated LOC:PERIOD (default: all six)")
    p.add_argument("--minutes", type=float, default=15.0, help="recorded minutes per run (default %(default)g)")
    p.add_argument("--pairs", type=Path, default=None, metavar="FILE",
                   help="the real I-80 4:00-4:15 car-following pairs parquet: that period's rows add the spacing per speed bin "
                        "(default: none)")
    p.add_argument("--drivers", default="", metavar="KEY=VALUE,...",
                   help="calibrated driver parameters over each preset (default: the presets' own)")
    p.add_argument("--end-lead-s", type=float, default=None, metavar="S",
                   help="the end speed series this much ahead of the end band, s (default: gen.replay.END_LEAD_S)")
    p.add_argument("--track-measure-m", type=float, default=None, metavar="M",
                   help="the tracking sign measures the first M m of its stretch, 0 all of it (default: the Replay's)")
    a = p.parse_args(argv)
    if a.track_measure_m is not None and a.track_measure_m < 0:
        p.error(f"--track-measure-m {a.track_measure_m:g}: a length, m, at least 0")
    if a.end_lead_s is not None and not 0 <= a.end_lead_s <= 120:
        p.error(f"--end-lead-s {a.end_lead_s:g}: a lead of 0-120 s")
    controls = a.controls.split(",")
    if bad := [c for c in controls if c not in CONTROLS]:
        p.error(f"--controls: {', '.join(bad)} not one of {', '.join(CONTROLS)}")
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        p.error(f"--seeds {a.seeds!r}: not comma-separated whole numbers")
    periods = [tuple(lp.split(":", 1)) for lp in a.periods.split(",")]
    attrs = dict(kv.split("=", 1) for kv in a.drivers.split(",") if kv)
    print(f"replays, {a.minutes:g} min after the warm-up, drivers: {a.drivers or 'the presets'}\n", flush=True)
    runs: dict[tuple[str, str], list[dict]] = {}
    for (loc, per) in periods:
        for control in controls:
            for seed in seeds:
                pairs = a.pairs if (loc, per) in DRIVER_PERIODS else None
                ns = types.SimpleNamespace(macro=a.macro, pairs=pairs, location=loc, period=per, minutes=a.minutes,
                                           warmup_s=None, seed=seed, synthetic=False, control=control,
                                           end_lead_s=a.end_lead_s, track_measure_m=a.track_measure_m)
                r = cf_models.run_variant(ns, f"{loc} {per} {control} s{seed}", "IDM", attrs)
                print(cf_models.row(r), flush=True)
                runs.setdefault((f"{loc} {per}", control), []).append(goals(r))
    head = ["period", "control", "speed / flow / density vs real, mean over the seeds", "wave speed km/h, median (real); runs within 30 %",
            "peak corr / real, mean; runs >= 0.6", "field corr, mean ± sd; runs >= 0.5",
            "median spacing per bin 2-5 / 5-8 / 8-12 / 12-20 m/s vs real, per seed"]
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for (period, control), rs in runs.items():
        print(summary_row(period, control, rs))
    head = ["period", "control", "field corr", "field corr, each row's mean removed", "band corr over time, upstream / downstream half",
            "the same, trends slower than a minute removed: end tenth / 70-80 % / upstream half",
            "mean speed km/h, upstream tenth sim / real", "end tenth sim / real", "end band behind the imposed series, s (median)",
            "cell density at 2-5 / 5-8 / 8-12 / 12-20 m/s vs real"]
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for (period, control), rs in runs.items():
        print(diagnosis_row(period, control, rs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
