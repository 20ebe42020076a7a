"""``study``: the paper's cross-domain studies.

    study cross-period|cross-city|sim-to-real [--ngsim PATH...] [--augment-source sumo[:L1,L2,...]]
          [--models a,b] [--seeds 0,1,2] [--labelled-target 0,0.1,1] [--quick] [--out DIR]
    study live --checkpoint CKPT [--location] [--period] [--minutes] [--drive N] [--gui] [--out DIR]

Without ``--ngsim`` the domains are simulated periods of ``gen-scenes`` (said in every output).
Each cell (setting x labelled share x model x seed) writes
``cells/<setting>/<model>/lab<F>-seed<k>-<key>/{model.pt,result.json,*_errors.npz}``, the key a hash
of everything its result depends on; an interrupted study resumes at the first missing cell, a
cell of other settings is never reused, and the tables render from this run's own cells.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from gen.args import MAX_SIM_S, Parser, guarded, integer, real, seed, seed_list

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


def _labelled(text: str) -> list[float]:
    """``--labelled-target F[,F...]``: shares in [0, 1], each once, in the order given."""
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise ValueError(f"--labelled-target {text!r}: {part!r} is not a number") from None
        if not 0.0 <= v <= 1.0:  # also refuses nan
            raise ValueError(f"--labelled-target {text!r}: {part} is outside [0, 1]")
        if v not in out:
            out.append(v)
    return out


def _check_out_dir(out: Path, flag: str = "--out") -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {out}: exists and is not a directory")


def live_main(argv: list[str]) -> int:
    """``study live --checkpoint CKPT [--location] [--period] [--minutes M] [--seed S] [--drive N]
    [--predict-every S] [--overlay-s S] [--gui] [--out DIR]``"""
    p = Parser(prog="study live", description="a checkpoint predicting inside a live libsumo run")
    p.add_argument("--checkpoint", type=Path, required=True, help="a trajadapt checkpoint (.pt), e.g. a study cell's model.pt")
    p.add_argument("--location", default="i80", help="site: i80 or us101 (default i80)")
    p.add_argument("--period", default="congested", help="NGSIM period or alias congested/uncongested (default congested)")
    p.add_argument("--minutes", type=real(0, MAX_SIM_S / 60, above=True), default=5.0, help="recorded minutes after warm-up (default 5)")
    p.add_argument("--seed", type=seed, default=0, help="SUMO seed (default 0)")
    p.add_argument("--warmup-s", type=real(0, MAX_SIM_S), default=None, help="simulated seconds before recording (default: the period's)")
    p.add_argument("--predict-every", type=real(0, 60, above=True), default=0.2, help="seconds between predictions, a multiple of 0.2 (default 0.2)")
    p.add_argument("--drive", type=integer(0), default=0, help="hand this many vehicles to the model, closed loop (default 0)")
    p.add_argument("--overlay-s", type=real(0, MAX_SIM_S), default=60.0, help="seconds of the run kept for the overlay (default 60)")
    p.add_argument("--gui", action="store_true", help="run in sumo-gui through TraCI, drawing the predictions")
    p.add_argument("--out", type=Path, default=Path("runs/live"), help="output directory for live.json, overlay.html, overlay.gif (default runs/live)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    def body() -> int:
        from study.live import LiveConfig, closed_loop_report, run_live, write_outputs
        from sumo_scenarios.periods import resolve_period
        from sumo_scenarios.sites import get_site
        from model.checkpoint import load_checkpoint

        a = p.parse_args(argv)
        k = a.predict_every / 0.2
        if abs(k - round(k)) > 1e-6:
            raise ValueError(f"--predict-every {a.predict_every}: must be a multiple of 0.2 s")
        _check_out_dir(a.out)
        site = get_site(a.location)
        resolve_period(a.location, a.period)
        model, norm, ck = load_checkpoint(a.checkpoint)
        cfg = LiveConfig(checkpoint=a.checkpoint, location=a.location, period=a.period, minutes=a.minutes, seed=a.seed,
                         warmup_s=a.warmup_s, predict_every_s=a.predict_every, drive=a.drive, overlay_s=a.overlay_s,
                         out=a.out, progress=not a.no_progress, gui=a.gui)
        res = run_live(cfg, model, norm, ck)
        extra = {"title": f"{a.location} {a.period}, seed {a.seed}, {ck.model} (SUMO, simulated)",
                 "checkpoint": str(a.checkpoint), "model": ck.model, "drive": a.drive}
        if a.drive:
            from gen.sumo_run import record_with_ids

            base, ids = record_with_ids(a.location, a.period, a.seed, a.minutes, a.warmup_s)
            extra["closed_loop"] = closed_loop_report(res, base, ids, site)
        write_outputs(res, a.out, extra)
        print(json.dumps({"metrics": res.metrics.to_dict(), "real_time_factor": res.rtf,
                          **({"closed_loop": extra["closed_loop"]} if a.drive else {})}, indent=2, default=str))
        return 0

    return guarded("study live", body, (RuntimeError,))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["live"]:
        return live_main(argv[1:])
    p = Parser(prog="study", description=__doc__.split("\n\n")[0])
    p.add_argument("study", choices=sorted(STUDIES) + ["live"], help="a study, or 'live' (see study live --help)")
    p.add_argument("--ngsim", nargs="+", type=Path, default=[], help="the user's NGSIM files (the paper's protocol); "
                   "without them the domains are simulated")
    p.add_argument("--augment-source", default=None, help="add simulated source trajectories: sumo[:congestion levels in [0, 1]] "
                   "(default levels 0.2,0.5,0.8)")
    p.add_argument("--models", default=",".join(registry.REGISTRY), help="comma-separated registry names (default: all)")
    p.add_argument("--seeds", type=seed_list, default=[0, 1, 2], help="training seeds, comma-separated (default 0,1,2)")
    p.add_argument("--labelled-target", default="1", help="labelled share(s) of the target vehicles, each in [0, 1], "
                   "comma-separated (e.g. 0,0.1,1); the others' futures are masked everywhere (default 1)")
    p.add_argument("--teacher-forcing", action="store_true", help="ablation: train every model with teacher forcing "
                   "(default: every model free-running)")
    p.add_argument("--quick", action="store_true", help="small data, short training, shrunken models (tests, CI)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/<study>[-quick])")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")

    def body() -> int:
        a = p.parse_args(argv)
        models = [m for m in a.models.split(",") if m]
        if not models:
            raise ValueError("--models: give at least one model")
        for m in models:
            registry.make_config(m)
        for f in a.ngsim:
            if not f.exists():
                raise ValueError(f"--ngsim {f}: no such file")
            if not f.is_file():
                raise ValueError(f"--ngsim {f}: not a file")
        out = a.out or Path("runs") / (a.study + ("-quick" if a.quick else ""))
        _check_out_dir(out)
        cfg = StudyConfig(study=a.study, out=out, ngsim=a.ngsim, augment_levels=_augment(a.augment_source), models=models,
                          seeds=a.seeds, preset="quick" if a.quick else "full", labelled=_labelled(a.labelled_target),
                          teacher_forcing=a.teacher_forcing)
        run_study(cfg, progress=not a.no_progress)
        print((cfg.out / "tables.md").read_text())
        return 0

    return guarded("study", body, (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
