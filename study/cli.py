"""``study``: the paper's cross-domain studies.

    study cross-period|cross-city|sim-to-real [--ngsim PATH...] [--augment-source sumo[:L1,L2,...]]
          [--models a,b] [--seeds 3] [--quick] [--out DIR]

Without ``--ngsim`` the domains are simulated periods of ``gen-scenes`` (said in every output).
Each cell (setting x model x seed) writes ``cells/<setting>/<model>/seed<k>/{model.pt,result.json}``;
an interrupted study resumes at the first missing cell; tables render from the result files.
"""

from __future__ import annotations

import argparse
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="study", description=__doc__.split("\n\n")[0])
    p.add_argument("study", choices=sorted(STUDIES))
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
