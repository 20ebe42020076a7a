"""Car-following models against the real road: one run per model (or driver variant) of a period,
replayed or synthetic, each scored on the spacing-speed relation (per bin; beside it, as a
diagnosis, the relation read at the real followers' speeds, :func:`gen.traffic.spacing.matched_spacing`), the waves, the field correlation
and the section figures; printed as one Markdown table.

    python -m experiments.cf_models --macro DIR --pairs FILE [--location i80] [--period 0400-0415]
        [--minutes 5] [--seed 0] [--synthetic | --control sign|track|vehicles [--end-lead-s S]] [--variant NAME:MODEL[:KEY=VALUE,...]] ...

A variant runs the period's preset drivers (their per-driver ``tau``, ``minGap``, ``accel`` and
``decel``) under SUMO car-following model MODEL (``IDM``, ``EIDM``, ``Krauss``, ``W99``, ``ACC``,
...), the model's other parameters at SUMO's defaults; ``KEY=VALUE`` pairs add vType attributes
to every auto, replacing the attribute where the vType has it (``VALUE`` ``tau`` copies the
driver's own ``tau``, e.g. ``cc1=tau`` for W99), and a calibrated parameter's name
(:data:`sumo_scenarios.periods.FITTED_PARAMS`: ``tau_s=``, ``min_gap_m=``, ``main_vph=``, ...) sets
that parameter of the period's settings instead. The real figures are those of the same minutes of the recorded period. One SUMO
process at a time; the runs are made in a temporary folder and nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import tempfile
from pathlib import Path

REPLAYED = {"main_vph", "onramp_vph", "offramp_share", "bottleneck_lanes", "bottleneck_speed_mps"}
"""Settings a replay takes from the record (or opens), so a replay variant cannot set them."""

DEFAULT_VARIANTS = ("IDM:IDM", "EIDM:EIDM", "Krauss:Krauss", "W99:W99:cc1=tau", "ACC:ACC")


def parse_variant(text: str) -> tuple[str, str, dict[str, str]]:
    name, _, rest = text.partition(":")
    model, _, kv = rest.partition(":")
    parts = re.split(r",(?![^()]*\))", kv) if kv else []  # commas inside parentheses belong to a value
    attrs = dict(p.split("=", 1) for p in parts if p)
    if not name or not model:
        raise SystemExit(f"--variant {text!r}: not NAME:MODEL[:KEY=VALUE,...]")
    return name, model, attrs


def retype(route_file: Path, model: str, attrs: dict[str, str]) -> None:
    """Every vType of a built route file under ``model``; ``attrs`` set on the autos (replaced
    where the vType has the attribute, added where not)."""
    def fix(m: re.Match) -> str:
        tag = m.group(0).replace('carFollowModel="IDM"', f'carFollowModel="{model}"')
        if attrs and 'id="auto' in tag:
            for k, v in sorted(attrs.items(), key=lambda kv: kv[1] == "tau"):  # ``tau`` itself before its copies
                v = re.search(r'\btau="([^"]+)"', tag).group(1) if v == "tau" else v
                tag, n = re.subn(rf'\b{re.escape(k)}="[^"]*"', lambda _: f'{k}="{v}"', tag)
                if not n:
                    tag = tag[:-2] + f' {k}="{v}"/>'
        return tag

    route_file.write_text(re.sub(r"<vType [^>]*/>", fix, route_file.read_text()))


def run_variant(a, name: str, model: str, attrs: dict[str, str]) -> dict:
    import numpy as np
    import pandas as pd

    from gen.calibration.objective import spacing_error
    from experiments.measures import density_by_speed, response_delay
    from gen.replay import END_BAND, END_LEAD_S, read_replay
    from gen.sumo_run import record
    from gen.traffic.macro import CELL_M, Fields, field_figures, fields, read_real_fields, table_figures
    from gen.traffic.spacing import pairs_curve, table_curve
    from gen.traffic.waves import band_series, field_correlation, field_match, wave_measure
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import FITTED_PARAMS, resolve_period, with_params
    from sumo_scenarios.replay import replay_settings
    from sumo_scenarios.sites import get_site

    site = get_site(a.location)
    settings = resolve_period(a.location, a.period)
    try:
        params = {k: float(v) for k, v in attrs.items() if k in FITTED_PARAMS}
    except ValueError:
        raise SystemExit(f"--variant {name!r}: a calibrated parameter takes a number ({attrs})") from None
    if not a.synthetic and (held := sorted(params.keys() & REPLAYED)):
        raise SystemExit(f"--variant {name!r}: {', '.join(held)} would be replaced by the replay; give --synthetic")
    attrs = {k: v for k, v in attrs.items() if k not in FITTED_PARAMS}
    if params:
        settings = with_params(settings, params)
    replay = None
    if not a.synthetic:
        settings = replay_settings(settings, site)
        replay = dataclasses.replace(read_replay(a.macro, a.location, settings.period,
                                                 END_LEAD_S if a.end_lead_s is None else a.end_lead_s), control=a.control)
        if a.track_measure_m is not None:
            replay = dataclasses.replace(replay, track_measure_m=a.track_measure_m)
    if a.warmup_s is not None:
        settings = dataclasses.replace(settings, warmup_s=a.warmup_s)
    with tempfile.TemporaryDirectory() as td:
        sc = build_scenario(site, settings, a.seed, a.minutes, Path(td), replay)
        retype(sc.route_file, model, attrs)
        table, stats = record(sc, progress=False)
    real = read_real_fields(a.macro, a.location, settings.period)
    n = int(round(a.minutes * 60 / real.cell_s))
    real = Fields(real.speed_mps[:, :n], real.density_vpm[:, :n], real.flow_vps[:, :n])
    length, dur = real.speed_mps.shape[0] * CELL_M, a.minutes * 60.0
    sim_f = fields(table, length, dur)
    fs, fr = table_figures(table, length, dur), field_figures(real)
    ws = wave_measure(sim_f.speed_mps, sim_f.cell_m, sim_f.cell_s)
    wr = wave_measure(real.speed_mps, real.cell_m, real.cell_s)
    out = {"name": name, "model": model, "teleports": stats.teleports, "collisions": stats.collisions,
           "macro": {k: (fs[k], fr[k]) for k in ("speed_kmh", "flow_vph", "density_vpkm")},
           "wave": (ws, wr), "field_corr": field_correlation(sim_f.speed_mps, real.speed_mps),
           "match": field_match(sim_f.speed_mps, real.speed_mps, cell_s=real.cell_s),
           "density": (density_by_speed(sim_f), density_by_speed(real))}
    if replay is not None:  # the end band behind the speed series the control imposes (the record's times)
        out["delay_s"] = response_delay(np.maximum(replay.min_speed_mps, np.asarray(replay.end_speed_mps, np.float64)),
                                        band_series(sim_f.speed_mps, *END_BAND), real.cell_s)
    if a.pairs is not None:
        rc, cs = pairs_curve(pd.read_parquet(a.pairs)), table_curve(table)
        out["spacing"] = (cs, rc, spacing_error(cs, rc))
    return out


def row(r: dict) -> str:
    from gen.traffic.spacing import matched_cell, matched_spacing

    rel = lambda k: f"{100 * (r['macro'][k][0] - r['macro'][k][1]) / r['macro'][k][1]:+.0f}"  # noqa: E731
    ws, wr = r["wave"]
    cells = [r["name"], f"{rel('speed_kmh')} / {rel('flow_vph')} / {rel('density_vpkm')}"]
    if "spacing" in r:
        cs, rc, err = r["spacing"]
        cells.append(" / ".join(f"{a:.1f} ({100 * (a - b) / b:+.0f} %)" if a == a else "no samples"
                                for a, b in zip(cs.spacing_p50_m, rc.spacing_p50_m)))
        cells.append("; ".join(matched_cell(*m) for m in matched_spacing(cs, rc)))
        cells.append(f"{err:.3f}")
    cells += [f"{ws.speed_kmh:.1f} / {wr.speed_kmh:.1f}", f"{ws.peak_corr:.2f} / {wr.peak_corr:.2f}",
              f"{r['field_corr']:.2f}", f"{r['teleports']} / {r['collisions']}"]
    return "| " + " | ".join(cells) + " |"


def main(argv=None) -> int:
    from sumo_scenarios.replay import CONTROLS

    p = argparse.ArgumentParser(prog="cf_models", description=__doc__.split("\n\n")[0])
    p.add_argument("--macro", type=Path, required=True, metavar="DIR",
                   help="folder of the real NGSIM_*_Data.txt.gz fields")
    p.add_argument("--pairs", type=Path, default=None, metavar="FILE", help="I-80 car-following pairs parquet")
    p.add_argument("--location", default="i80")
    p.add_argument("--period", default="0400-0415")
    p.add_argument("--minutes", type=float, default=5.0, help="recorded minutes per run (default %(default)g)")
    p.add_argument("--warmup-s", type=float, default=None, help="warm-up, s (default: the period's, 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--synthetic", action="store_true",
                   help="stationary demand and the preset's bottleneck, not a replay")
    p.add_argument("--control", choices=CONTROLS, default=CONTROLS[0],
                   help="how a replay imposes the speed at the section's end (default %(default)s)")
    p.add_argument("--end-lead-s", type=float, default=None, metavar="S",
                   help="a replay's end speed series this much ahead of the end band, s (default: gen.replay.END_LEAD_S)")
    p.add_argument("--track-measure-m", type=float, default=None, metavar="M",
                   help="the tracking sign measures the first M m of its stretch (default: the Replay's)")
    p.add_argument("--variant", action="append", default=None, metavar="NAME:MODEL[:KEY=VALUE,...]",
                   help=f"a run to make (repeatable; default {' '.join(DEFAULT_VARIANTS)})")
    a = p.parse_args(argv)
    if a.end_lead_s is not None and (a.synthetic or not 0 <= a.end_lead_s <= 120):
        p.error(f"--end-lead-s {a.end_lead_s:g}: a replay's lead, 0-120 s (not with --synthetic)")
    if a.track_measure_m is not None and (a.synthetic or a.track_measure_m < 0):
        p.error(f"--track-measure-m {a.track_measure_m:g}: a length, m, at least 0 (not with --synthetic)")
    variants = [parse_variant(v) for v in (a.variant or DEFAULT_VARIANTS)]
    head = ["variant", "speed / flow / density vs real (%)"]
    if a.pairs is not None:
        head += ["median spacing per bin 2-5 / 5-8 / 8-12 / 12-20 m/s (m, vs real)",
                 "spacing at the real speeds per bin, sim / real (m; bins split by ;)", "spacing error"]
    head += ["wave speed km/h sim / real", "peak corr sim / real", "field corr", "teleports / collisions"]
    mode = "synthetic" if a.synthetic else f"replay ({a.control} control)"
    print(f"{a.location} {a.period}, {mode}, {a.minutes:g} min after the warm-up, seed {a.seed}\n")
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head), flush=True)
    for name, model, attrs in variants:
        print(row(run_variant(a, name, model, attrs)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
