"""``study``: the paper's cross-domain studies.

    study cross-period|cross-city|sim-to-real [--ngsim PATH...] [--augment-source sumo[:L1,L2,...]]
          [--models a,b] [--seeds 0,1,2] [--labelled-target 0,0.1,1] [--quick] [--out DIR]
          [--workers N] [--executor local|ray[:ADDRESS]]
    study live --checkpoint CKPT [--location] [--period] [--minutes] [--drive N] [--gui] [--out DIR]

Without ``--ngsim`` the domains are simulated periods of ``gen-scenes`` (said in every output).
Each cell (setting x labelled share x model x seed) writes
``cells/<setting>/<model>/lab<F>-seed<k>-<key>/{model.pt,result.json,*_errors.npz}``, the key a hash
of everything its result depends on; an interrupted study resumes at the first missing cell, a
cell of other settings is never reused, and the tables render from this run's own cells. The
missing cells run one after the other, on ``--workers N`` local processes, or as Ray tasks with
``--executor ray[:ADDRESS]`` (:mod:`gen.executor`): the executor enters no key and no file.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from argparse import ArgumentTypeError

from gen.args import MAX_SIM_S, Opt, Parser, add_config_args, config_from_args, guarded, integer, real, seed, seed_list
from gen.executor_args import add_executor_args, executor_from_args
from gen.memory import configure_memory

from model import registry
from study.catalogue import PRESETS, STUDIES, StudyConfig
from study.runner import run_study


def _augment(text: str) -> list[float]:
    """``--augment-source sumo[:L1,L2,...]``: congestion levels in [0, 1]."""
    kind, _, levels = text.partition(":")
    if kind != "sumo":
        raise ArgumentTypeError(f"{text!r}: only 'sumo[:LEVELS]' is known")
    try:
        vals = [float(x) for x in levels.split(",")] if levels else [0.2, 0.5, 0.8]
    except ValueError:
        raise ArgumentTypeError(f"{text!r}: congestion levels must be numbers") from None
    if any(not 0 <= v <= 1 for v in vals):
        raise ArgumentTypeError(f"{text!r}: congestion levels must be in [0, 1]")
    return vals


def _models(text: str) -> list[str]:
    """``--models a,b``: registry names, at least one."""
    out = [m for m in text.split(",") if m]
    if not out:
        raise ArgumentTypeError("give at least one model")
    for m in out:
        try:
            registry.make_config(m)
        except ValueError as e:
            raise ArgumentTypeError(str(e)) from None
    return out


def _numbers(text: str, lo: float, hi: float) -> list[float]:
    """Comma-separated numbers in [lo, hi], each once, in the order given."""
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise ArgumentTypeError(f"{text!r}: {part!r} is not a number") from None
        if not lo <= v <= hi:  # also refuses nan
            raise ArgumentTypeError(f"{text!r}: {part} is outside [{lo:g}, {hi:g}]")
        if v not in out:
            out.append(v)
    return out


def _labelled(text: str) -> list[float]:
    """``--labelled-target F[,F...]``: shares in [0, 1], each once, in the order given."""
    return _numbers(text, 0.0, 1.0)


def _volume(text: str) -> list[float]:
    """``--volume K[,K...]``: multiples in [0, 1000], each once."""
    return _numbers(text, 0.0, 1000.0)


def _check_out_dir(out: Path, flag: str = "--out") -> None:
    """``out`` usable as an output directory (absent or a directory, writable), before any work."""
    from gen.output import check_writable

    check_writable(out, flag)


def _check_ngsim(files: list[Path]) -> None:
    """Every ``--ngsim`` file present and opening as an NGSIM file (decompressed, its format told
    from its first line), before any simulation or training."""
    from gen.ngsim.read import NgsimFormatError, detect_format

    for f in files:
        if not f.exists():
            raise ValueError(f"--ngsim {f}: no such file")
        if not f.is_file():
            raise ValueError(f"--ngsim {f}: not a file")
        try:
            detect_format(f)
        except NgsimFormatError as e:
            raise ValueError(f"--ngsim: {e}") from None


TABLE_FILES = ("tables.md", "tables.json", "*.csv", "*.png")
"""The loose files a study (and a sweep: ``sweep.md``) writes at the top of its ``--out``."""


LIVE_OPTIONS = {
    "checkpoint": Opt(type=Path, show_default="the model shipped for --location"),
    "minutes": Opt(type=real(0, MAX_SIM_S / 60, above=True)),
    "seed": Opt(type=seed),
    "warmup_s": Opt(type=real(0, MAX_SIM_S), show_default="None"),
    "predict_every_s": Opt(flag="--predict-every", type=real(0, 60, above=True)),
    "drive": Opt(type=integer(0)),
    "overlay_s": Opt(type=real(0, MAX_SIM_S)),
    "out": Opt(type=Path),
}
"""How :class:`study.live.LiveConfig`'s fields are parsed; names, defaults and help come from it."""

STUDY_OPTIONS = {
    "study": Opt(flag="", extra={"choices": sorted(STUDIES) + ["live"]}),
    "out": Opt(type=Path, default=None, show_default="runs/<study>[-<preset>][-volume]"),
    "ngsim": Opt(type=Path, extra={"nargs": "+"}, show_default="none"),
    "augment_levels": Opt(flag="--augment-source", type=_augment, extra={"metavar": "sumo[:LEVELS]"}, show_default="none"),
    "models": Opt(type=_models, show_default="all"),
    "seeds": Opt(type=seed_list),
    "preset": Opt(extra={"choices": sorted(PRESETS)}),
    "labelled": Opt(flag="--labelled-target", type=_labelled),
    "volume": Opt(type=_volume, show_default="none"),
    "cache": Opt(type=Path, show_default="OUT/cache"),
}
"""How :class:`study.catalogue.StudyConfig`'s fields are parsed; names, defaults and help come from it."""


def live_main(argv: list[str]) -> int:
    """``study live --checkpoint CKPT [--location] [--period] [--minutes M] [--seed S] [--drive N]
    [--predict-every S] [--overlay-s S] [--gui] [--out DIR]``"""
    from study.live import LiveConfig

    p = Parser(prog="study live", description="a checkpoint predicting inside a live libsumo run")
    add_config_args(p, LiveConfig, LIVE_OPTIONS)

    def body() -> int:
        from gen.output import claim
        from study.live import closed_loop_report, run_live, write_outputs
        from study.live_output import LIVE_FILES
        from sumo_scenarios.periods import resolve_period
        from sumo_scenarios.sites import get_site
        from model.checkpoint import load_checkpoint

        a = p.parse_args(argv)
        k = a.predict_every_s / 0.2
        if abs(k - round(k)) > 1e-6:
            raise ValueError(f"--predict-every {a.predict_every_s}: must be a multiple of 0.2 s")
        _check_out_dir(a.out)
        claim([a.out / f for f in LIVE_FILES], "--out", "study live")  # before the checkpoint and the run
        site = get_site(a.location)
        resolve_period(a.location, a.period)
        if a.checkpoint is None:
            from study.shipped import default_checkpoint

            a.checkpoint = default_checkpoint(a.location)
        model, norm, ck = load_checkpoint(a.checkpoint)
        cfg = config_from_args(LiveConfig, a)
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


def _trials(text: str):
    from study.sweep import parse_trial

    try:
        return [parse_trial(t) for t in text.split(",") if t]
    except ValueError as e:
        raise ArgumentTypeError(str(e)) from None


SWEEP_OPTIONS = {
    "study": Opt(flag="", extra={"choices": sorted(STUDIES)}),
    "out": Opt(type=Path, default=None, show_default="runs/<study>-<preset>"),
    "preset": Opt(extra={"choices": sorted(PRESETS)}),
    "trials": Opt(type=_trials, show_default="the standard preset's sweep (study.sweep.DEFAULT_TRIALS)"),
    "ngsim": Opt(type=Path, extra={"nargs": "+"}, show_default="none"),
    "seeds": Opt(type=seed_list),
    "workers": Opt(type=integer(1)),
}
"""How :class:`study.sweep.SweepConfig`'s fields are parsed."""


def sweep_main(argv: list[str]) -> int:
    """``study sweep STUDY [--preset standard] [--trials m:size:lr:schedule,...] [--seeds 0,1,2] [--workers W] [--out DIR]``"""
    from study.sweep import SweepConfig, run_sweep

    p = Parser(prog="study sweep", description="validation error against model size and training recipe on a "
                                               "study's data (the measured choice behind a preset)")
    add_config_args(p, SweepConfig, SWEEP_OPTIONS)

    def body() -> int:
        from gen.output import owned_outputs

        a = p.parse_args(argv)
        _check_ngsim(a.ngsim)
        out = a.out or Path("runs") / f"{a.study}-{a.preset}"
        _check_out_dir(out)
        with owned_outputs(out, ("sweep.md",), "study sweep"):
            root = run_sweep(config_from_args(SweepConfig, a, out=out))
        print((root / "sweep.md").read_text())
        return 0

    return guarded("study sweep", body, (RuntimeError,))


def results_main(argv: list[str]) -> int:
    """``study results RUN... [--out docs/results.md] [--keep]``"""
    p = Parser(prog="study results", description="the results page from finished study runs (never by hand)")
    p.add_argument("runs", nargs="+", type=Path, help="study output directories (each holding tables.json)")
    p.add_argument("--out", type=Path, default=Path("docs/results.md"), help="the page to write (default %(default)s)")
    p.add_argument("--keep", action="store_true", help="keep the goal lines and sections of the other runs the page "
                   "holds, as an earlier study results wrote them (default: the page holds the runs given only)")

    def body() -> int:
        from study.results import write_results

        from gen.output import check_writable

        a = p.parse_args(argv)
        check_writable(a.out, file=True)
        print(write_results(a.runs, a.out, a.keep))
        return 0

    return guarded("study results", body, (RuntimeError,))


def ship_main(argv: list[str]) -> int:
    """``study ship CELL_DIR --name NAME [--default-for SITE] [--ngsim FILE] [--overwrite]``"""
    p = Parser(prog="study ship", description="a finished study cell as a model shipped in the package (study/models/)")
    p.add_argument("cell", type=Path, help="the cell directory (cells/<setting>/<model>/<name>/)")
    p.add_argument("--name", required=True, help="the shipped model's name (file study/models/NAME.pt)")
    p.add_argument("--default-for", choices=["i80", "us101"], help="make it the model `study live` uses for this site")
    p.add_argument("--ngsim", type=Path, help="real US-101 file(s) whose 7:50-8:05 test block the card scores the shipped weights on")
    p.add_argument("--overwrite", action="store_true", help="replace a shipped model of this name (its files only where "
                   "study ship recorded writing them) (default: off, refused)")

    def body() -> int:
        from study.shipped import ship

        a = p.parse_args(argv)
        if a.ngsim is not None:
            _check_ngsim([a.ngsim])
        print(ship(a.cell, a.name, a.default_for, a.ngsim, overwrite=a.overwrite))
        return 0

    return guarded("study ship", body, (RuntimeError,))


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["ship"]:
        return ship_main(argv[1:])
    if argv[:1] == ["results"]:
        return results_main(argv[1:])
    if argv[:1] == ["live"]:
        return live_main(argv[1:])
    if argv[:1] == ["sweep"]:
        return sweep_main(argv[1:])
    p = Parser(prog="study", description=__doc__.split("\n\n")[0])
    add_config_args(p, StudyConfig, STUDY_OPTIONS)
    p.add_argument("--quick", dest="preset", action="store_const", const="quick", help="the quick preset (--preset quick): "
                   "small data, short training, shrunken models (tests, CI)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (display only)")
    add_executor_args(p, 1, "cells")

    def body() -> int:
        from gen.output import owned_outputs

        a = p.parse_args(argv)
        _check_ngsim(a.ngsim)
        if a.volume and a.thin_source:
            raise ValueError("--thin-source: a data-volume run (--volume) has no thinned setting; run them apart")
        if a.volume and a.noisy_source:
            raise ValueError("--noisy-source: a data-volume run (--volume) has no noisy setting; run them apart")
        if a.noisy_source and a.study != "sim-to-real" and a.ngsim:
            raise ValueError("--noisy-source observes a simulated source with NGSIM's noise: with --ngsim this study's source is real")
        out = a.out or Path("runs") / (a.study + ("" if a.preset == "full" else f"-{a.preset}") + ("-volume" if a.volume else ""))
        _check_out_dir(out)
        if a.cache is not None:
            _check_out_dir(a.cache, "--cache")
        cfg = config_from_args(StudyConfig, a, out=out)
        with owned_outputs(out, TABLE_FILES, "study"):  # a user's tables.md there is refused; old settings' go
            run_study(cfg, progress=not a.no_progress, executor=executor_from_args(a, 1))
        print((cfg.out / "tables.md").read_text())
        return 0

    return guarded("study", body, (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
