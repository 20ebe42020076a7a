"""``study``: the paper's cross-domain studies.

    study cross-period|cross-city|sim-to-real [--ngsim PATH...] [--augment-source sumo[:L1,L2,...]]
          [--models a,b] [--seeds 3] [--quick] [--out DIR]
    study live --checkpoint CKPT [--location] [--period] [--minutes] [--drive N] [--gui] [--out DIR]

Without ``--ngsim`` the domains are simulated periods of ``gen-scenes`` (said in every output).
Each cell (setting x model x seed) writes ``cells/<setting>/<model>/seed<k>/{model.pt,result.json}``;
an interrupted study resumes at the first missing cell; tables render from the result files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from model import registry
from study.runner import STUDIES, StudyConfig, run_study


def _augment(text: str | None) -> list[float]:
    if text is None:
        return []
    kind, _, levels = text.partition(":")
    if kind != "sumo":
        raise ValueError(f"--augment-source {text!r}: only 'sumo[:LEVELS]' is known")
    vals = [float(x) for x in levels.split(",")] if levels else [0.2, 0.5, 0.8]
    if any(not 0 <= v <= 1 for v in vals):
        raise ValueError(f"--augment-source {text!r}: congestion levels must be in [0, 1]")
    return vals


def live_main(argv: list[str]) -> int:
    """``study live --checkpoint CKPT [--location] [--period] [--minutes M] [--seed S] [--drive N]
    [--predict-every S] [--overlay-s S] [--gui] [--out DIR]``"""
    from study.live import LiveConfig, closed_loop_report, run_live, write_outputs

    p = argparse.ArgumentParser(prog="study live", description="a checkpoint predicting inside a live libsumo run")
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--location", default="i80")
    p.add_argument("--period", default="congested")
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-s", type=float, default=None)
    p.add_argument("--predict-every", type=float, default=0.2, help="seconds between predictions (multiple of 0.2)")
    p.add_argument("--drive", type=int, default=0, help="hand this many vehicles to the model (closed loop)")
    p.add_argument("--overlay-s", type=float, default=60.0, help="seconds kept for the overlay")
    p.add_argument("--gui", action="store_true", help="run in sumo-gui through TraCI, drawing the predictions")
    p.add_argument("--out", type=Path, default=Path("runs/live"))
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    from model.train import load_checkpoint
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    try:
        site = get_site(a.location)
        resolve_period(a.location, a.period)
        model, norm, ck = load_checkpoint(a.checkpoint)
        cfg = LiveConfig(a.checkpoint, a.location, a.period, a.minutes, a.seed, a.warmup_s, a.predict_every, a.drive,
                         a.overlay_s, a.out, not a.no_progress, a.gui)
        res = run_live(cfg, model, norm, ck)
    except (ValueError, FileNotFoundError) as e:
        p.exit(2, f"study live: error: {e}\n")
    extra = {"title": f"{a.location} {a.period}, seed {a.seed}, {ck['model']} (SUMO, simulated)",
             "checkpoint": str(a.checkpoint), "model": ck["model"], "drive": a.drive}
    if a.drive:
        from gen.sumo_run import record_with_ids

        base, ids = record_with_ids(a.location, a.period, a.seed, a.minutes, a.warmup_s)
        extra["closed_loop"] = closed_loop_report(res, base, ids, site)
    write_outputs(res, a.out, extra)
    print(json.dumps({"metrics": res.metrics, "real_time_factor": res.rtf, **({"closed_loop": extra["closed_loop"]} if a.drive else {})},
                     indent=2, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["live"]:
        return live_main(argv[1:])
    p = argparse.ArgumentParser(prog="study", description=__doc__.split("\n\n")[0])
    p.add_argument("study", choices=sorted(STUDIES) + ["live"], help="a study, or 'live' (see study live --help)")
    p.add_argument("--ngsim", nargs="+", type=Path, default=[], help="the user's NGSIM files (the paper's protocol)")
    p.add_argument("--augment-source", default=None, help="add simulated source trajectories: sumo[:congestion levels]")
    p.add_argument("--models", default=",".join(registry.REGISTRY), help="comma-separated registry names")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--labelled-target", type=float, default=1.0, help="labelled share of target training vehicles")
    p.add_argument("--quick", action="store_true", help="small data, short training, shrunken models (tests, CI)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/<study>[-quick])")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        models = [m for m in a.models.split(",") if m]
        for m in models:
            registry.make_config(m)
        for f in a.ngsim:
            if not f.exists():
                raise ValueError(f"--ngsim {f}: no such file")
        if a.seeds < 1:
            raise ValueError("--seeds must be >= 1")
        cfg = StudyConfig(a.study, a.out or Path("runs") / (a.study + ("-quick" if a.quick else "")), a.ngsim,
                          _augment(a.augment_source), models, a.seeds, "quick" if a.quick else "full",
                          a.labelled_target, not a.no_progress)
    except ValueError as e:
        p.exit(2, f"study: error: {e}\n")
    try:
        out = run_study(cfg)
    except ValueError as e:
        print(f"study: error: {e}", file=sys.stderr)
        return 2
    print((out / "tables.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
