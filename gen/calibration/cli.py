"""``calibrate``: fit each recorded period's settings to the real macroscopic fields, rerunnably.

    calibrate --macro DIR --out FILE [--periods i80:0400-0415,...] [--trials 12] [--batch 4] [--minutes 5]
              [--workers 2] [--executor local|ray[:ADDRESS]] [--from-presets]
    calibrate ... --search random [--trials 12] [--refine 6]        (the random draws and refinement)
    calibrate --macro DIR --out FILE --drivers --pairs FILE [--trials 10] ...    (the driver stage)
    calibrate --macro DIR --out FILE --validate 3 [--seeds 0,1,2] [--pairs FILE]  (the validation stage)
    calibrate --install FILE                                        (FILE checked, then made the presets)
    calibrate --macro DIR --periods i80:0400-0415 --fix bottleneck_lanes=6 ...  (a constrained round)
    calibrate --macro DIR --search-seeds 0,1 --pairs FILE ...        (each candidate on two seeds,
                                                                      the pairs' headways in the objective)
    calibrate --macro DIR --periods i80:0500-0515 --drivers-from i80:0400-0415 ...  (drivers carried over)
    calibrate --macro DIR --box tau_s=1.2:1.9 --start main_vph=8800,onramp_vph=250,... (a narrowed box,
                                                                      a starting candidate given by hand)
    calibrate --macro DIR --periods i80:0400-0415 --lane-change ...  (LC2013 eagerness drawn on I-80 too)

For each period an Optuna search (:mod:`gen.calibration.optuna_round`: TPE seeded by ``--seed``,
``--trials`` trials asked ``--batch`` at a time and each batch run in parallel, the ``--start``
candidates and the fits of the site's other periods enqueued as its first trials; an interrupted
round resumes from its journal beside ``--out``) over demand, on-ramp demand, the downstream
bottleneck (lanes open, speed limit), the drivers' median time headway, on I-80 the share of
high-occupancy vehicles (lane 1 is an HOV lane), on US-101 the off-ramp share and the autos'
lane-change eagerness (LC2013 speed gain, keep right, strategic) (the box:
:mod:`gen.calibration.search`); ``--search random`` draws the trials at random instead, then
perturbs the best ``--refine`` times (the search that made the shipped rounds). It scores each
candidate by :func:`gen.calibration.objective.objective`
(for US-101 plus ``aux_error``) against the real fields in ``DIR`` (``shared/ngsim/macro``). With
``--search-seeds`` each candidate runs on every seed given and scores the mean (near capacity one
run is a noisy estimate). With ``--pairs`` the period with real car-following pairs (I-80
4:00-4:15) also scores ``headway_error`` and the search draws the drivers' time-headway spread and
jam distance as well: the drivers are fitted jointly with demand and bottleneck. ``--drivers-from``
holds a period's drivers at another period's fit (the site's drivers fitted where pairs exist,
carried to its other periods). Every trial and the winner are written to the results file
``--out FILE`` (required; a rerun reads and extends it; ``--from-presets`` starts it from a copy of
the installed presets' round log, :data:`gen.calibration.install.ROUNDS_FILE`; a rerun of the
same command skips the periods it already recorded). The runs go to local processes
(``--workers``) or Ray tasks (``--executor ray[:ADDRESS]``, :mod:`gen.executor`). The presets
(:data:`sumo_scenarios.periods.PRESETS_FILE`, each period's fitted parameters) change only by the
separate step ``calibrate --install FILE``, which first checks that every entry of FILE makes a
preset and that FILE fits every period the presets fit, then writes the presets and FILE as their
round log.

Objectives are compared only within one scoring (network version, objective terms, seeds and
minutes, :func:`gen.calibration.objective.scoring`): a round scored another way moves the earlier
rounds to ``superseded`` (:func:`gen.calibration.records.merge_entry`).

The driver stage (``--drivers --pairs FILE``, I-80 4:00-4:15, the period the real car-following
pairs come from) keeps that period's fitted demand and bottleneck and searches the drivers'
time-headway distribution (median and log-spread) and median jam distance (Optuna's TPE after
the fit as it is, resumable from its journal; ``--search random``: seeded draws), scoring the
objective plus ``headway_error`` against the pairs; its result is kept beside the macroscopic fit
and applied on top of it while that fit stays the best.

``--spacing`` (with ``--pairs``) adds the spacing-speed relation to a search round's scoring on
the period of the pairs (``spacing_error``: median spacing and its 10th/90th percentiles per
speed bin against the pairs') and draws the autos' IDM exponent ``idm_delta``.

``--behaviour`` (with ``--pairs`` and/or ``--subset``) adds the behaviour figures to a search
round's scoring where the period has real trajectories (``behaviour_error``: I-80 4:00-4:15 lanes
1-3 against the pairs, the US-101 periods lanes 1-5 against the subset smoothed over 1 s) and draws
the drivers' behaviour (:data:`gen.calibration.search.BEHAVIOUR_SEARCH`).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from gen.args import (MAX_SIM_S, SEED_MAX, Parser, UsageError, guarded, integer, metric_subset, real, recorded_periods,
                      seed, seed_list)
from gen.calibration import install as installing
from gen.calibration import stages
from gen.calibration.optuna_round import BATCH
from gen.calibration.objective import DRIVER_PERIODS, behaviour_material, describe
from gen.calibration.records import entry_rounds, fitted_params, read_results
from gen.calibration.search import BOX_KEYS, PARAMS, START_KEYS
from gen.executor import add_executor_args, executor_from_args
from gen.memory import configure_memory
from gen.output import check_writable
from sumo_scenarios.periods import BEHAVIOUR_BOUNDS, action_step, behaviour_params, warmup


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="calibrate", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="the results file (required unless --install): created, or read and extended where it exists; "
                        "never the shipped presets or their round log (see --install)")
    p.add_argument("--install", type=Path, default=None, metavar="FILE",
                   help="instead: check a results file and make it the presets (sumo_scenarios/presets.json, "
                        "FILE kept as their round log gen/calibration/rounds.json); it must hold a fit of every "
                        "period the presets fit")
    p.add_argument("--from-presets", action="store_true",
                   help="start a new --out FILE from a copy of the installed presets' round log, so a round, "
                        "--validate or --drivers builds on the shipped fits (default: start empty)")
    p.add_argument("--macro", type=Path, default=None, metavar="DIR",
                   help="folder of the NGSIM_*_Data.txt.gz fields (required unless --install)")
    p.add_argument("--periods", type=recorded_periods, default=None, metavar="LOC:PERIOD,...",
                   help="comma-separated recorded periods, e.g. i80:0400-0415 (default: all six; "
                        "--drivers: i80:0400-0415; --validate: every period in --out)")
    p.add_argument("--trials", type=integer(0), default=12,
                   help="trials per period beside the starts and other fits, >= 0: asked of the sampler, or with "
                        "--search random drawn at random; --drivers: the driver stage's draws (default %(default)s)")
    p.add_argument("--search", choices=stages.SEARCHES, default="optuna",
                   help="optuna: TPE seeded by --seed, resumable from its journal; random: random draws, then "
                        "--refine perturbations of the best (default %(default)s)")
    p.add_argument("--batch", type=integer(1), default=None,
                   help=f"--search optuna: trials asked at once and run in parallel; part of the round (the same batch "
                        f"draws the same trials whatever --workers or --executor) (default {BATCH})")
    p.add_argument("--refine", type=integer(0), default=None,
                   help="--search random: perturbations of the best draw per period, >= 0 (default 6)")
    p.add_argument("--minutes", type=real(0, MAX_SIM_S / 60, above=True), default=5.0,
                   help="simulated minutes per run, > 0 and at most 1440 (default %(default)g)")
    p.add_argument("--seed", type=seed, default=0, help=f"search and SUMO seed, 0 to {SEED_MAX} (default %(default)s)")
    add_executor_args(p, 2, "simulations")
    p.add_argument("--drivers", action="store_true", help="instead: run the driver stage (needs --pairs) (default: off)")
    p.add_argument("--validate", type=integer(0), default=0, metavar="K",
                   help="instead: rerun each period's K best trials with every --seeds seed; the best mean is the preset "
                        "(default 0: off)")
    p.add_argument("--seeds", type=seed_list, default="0,1,2", metavar="S,...",
                   help="seeds of --validate, comma-separated (default %(default)s)")
    p.add_argument("--within", type=real(0, 100, above=True), default=None, metavar="PCT",
                   help="--validate: the preset is the best mean among the candidates whose section speed, flow and "
                        "density are within PCT %% of the real on every seed, where one is (default: the best mean)")
    p.add_argument("--fix", default="", metavar="K=V,...",
                   help="hold parameters at these values in the search, e.g. bottleneck_lanes=6 (default: none)")
    p.add_argument("--drivers-from", default=None, metavar="LOC:PERIOD",
                   help="hold the drivers (tau_s, tau_sd, min_gap_m, idm_delta) at that period's preset in --out (default: drawn)")
    p.add_argument("--search-seeds", type=seed_list, default=None, metavar="S,...",
                   help="run each candidate on these seeds and score the mean (default: --seed alone)")
    p.add_argument("--lane-change", action="store_true",
                   help="draw the LC2013 eagerness (speed gain, keep right, strategic) on every site, not only where "
                        "lane use is scored (default: off)")
    p.add_argument("--box", default="", metavar="K=LO:HI,...",
                   help="replace these ranges of the search box, keys of the round's recorded 'search' (default: none)")
    p.add_argument("--start", action="append", default=[], metavar="K=V,...",
                   help="a starting candidate, enqueued as one of the round's first trials (repeatable); it must set "
                        "main_vph, onramp_vph, bottleneck_lanes, bottleneck_speed_mps and tau_s (default: none)")
    p.add_argument("--spacing", action="store_true",
                   help="with --pairs: score the spacing-speed relation against the pairs (spacing_error) and draw the "
                        "autos' IDM exponent idm_delta, on the period the pairs come from (default: off)")
    p.add_argument("--blocks", action="store_true",
                   help="score how the section moves through the quarter-hour: the upstream half's mean speed per "
                        "3 minutes against the real (block_error; scoring term blocks) (default: off)")
    p.add_argument("--behaviour", action="store_true",
                   help="score the behaviour figures (constant-velocity error, speed changes, lane changes: "
                        "gen.behaviour) against the real trajectories of the periods that have them (I-80 4:00-4:15: "
                        "--pairs; US-101: --subset) and draw the drivers' behaviour (driver-state awareness, lane-change "
                        "eagerness, assertiveness, impatience, lateral imperfection); scoring term behaviour (default: off)")
    p.add_argument("--subset", type=metric_subset, default=None, metavar="FILE",
                   help="the real US-101 metric subset (us101_subset_metric.csv.gz): the US-101 periods' behaviour "
                        "is scored against it with --behaviour (default: none)")
    p.add_argument("--pairs", type=Path, default=None, metavar="FILE",
                   help="the real I-80 car-following pairs parquet (the driver stage; in a search: fit drivers jointly) "
                        "(default: none)")
    return p


def key_values(text: str, flag: str) -> dict:
    """``K=V,...`` of ``flag``: parameters of :data:`~gen.calibration.search.PARAMS` (``--fix``,
    ``--start``) or, for ``--box``, ranges ``K=LO:HI`` of :data:`~gen.calibration.search.BOX_KEYS`;
    finite numbers only."""
    out, keys = {}, BOX_KEYS if flag == "--box" else PARAMS
    for kv in filter(None, text.split(",")):
        k, _, v = kv.partition("=")
        if k not in keys:
            raise UsageError(f"{flag} {kv!r}: {k!r} is not one of {', '.join(keys)} (K={'LO:HI' if flag == '--box' else 'V'})")
        try:
            out[k] = tuple(float(x) for x in v.split(":")) if flag == "--box" else (int(v) if k == "bottleneck_lanes" else float(v))
        except ValueError:
            raise UsageError(f"{flag} {kv!r}: {v!r} is not a number{' range LO:HI' if flag == '--box' else ''}") from None
        if not all(math.isfinite(x) for x in np.atleast_1d(out[k])):
            raise UsageError(f"{flag} {kv!r}: not a finite number")
        if flag == "--box" and (len(out[k]) != 2 or out[k][0] > out[k][1]):
            raise UsageError(f"--box {kv!r}: expected K=LO:HI with LO <= HI")
        if k == "stratified" and flag != "--box" and out[k] not in (0.0, 1.0):
            raise UsageError(f"{flag} {kv!r}: stratified is 0 or 1")
        if k == "bottleneck_lanes" and flag != "--box" and out[k] < 1:
            raise UsageError(f"{flag} {kv!r}: bottleneck_lanes must be >= 1")
        if k in ("action_step_s", "warmup_s") or (k in BEHAVIOUR_BOUNDS and flag != "--box"):
            try:
                (action_step if k == "action_step_s" else warmup if k == "warmup_s" else
                 lambda v: behaviour_params({k: v}))(out[k])
            except ValueError as e:
                raise UsageError(f"{flag} {kv!r}: {e}") from None
    return out


def _check_paths(a) -> None:
    """``--out``, ``--macro`` and ``--pairs`` usable, before any run."""
    from gen.macro import read_pairs

    if a.out is None:
        raise UsageError("--out FILE is required: the results file to write (e.g. runs/calibration/calibrated.json); "
                         "calibrate never writes the presets itself: make a result the presets with --install FILE")
    if a.out.resolve() == installing.PRESETS_FILE.resolve():
        raise UsageError(f"--out {a.out}: is the presets file; write the results elsewhere and install them with "
                         f"calibrate --install FILE")
    if a.out.resolve() == installing.ROUNDS_FILE.resolve():
        raise UsageError(f"--out {a.out}: is the presets' round log; write the results elsewhere and install them "
                         f"with calibrate --install FILE")
    check_writable(a.out, file=True)
    if a.from_presets and a.out.exists():
        raise UsageError(f"--from-presets: --out {a.out} exists; it starts a new results file only")
    if a.macro is None:
        raise UsageError("--macro DIR is required: the folder of the real NGSIM_*_Data.txt.gz fields")
    if not a.macro.is_dir():
        raise UsageError(f"--macro {a.macro}: not a folder")
    if a.pairs is not None:
        read_pairs(a.pairs)


def _check_macro(macro: Path, periods) -> None:
    from gen.macro import check_fields

    check_fields(macro, periods)  # every field present and readable, before a journal or run


def _main(argv: list[str] | None) -> int:
    a = build_parser().parse_args(argv)
    if a.install is not None:
        if a.out is not None or a.macro is not None or a.from_presets:
            raise UsageError("--install FILE takes no --out, --macro or --from-presets: it only installs FILE")
        return installing.install(a.install)
    _check_paths(a)
    if a.out.exists():
        result = read_results(a.out)
    elif a.from_presets:
        result = read_results(installing.ROUNDS_FILE, "presets")
    else:
        result = {"periods": {}}
    command = "calibrate " + " ".join(argv if argv is not None else sys.argv[1:])
    executor = executor_from_args(a, 2)
    if executor.kind == "ray":  # the tasks read the real fields (and pairs) themselves, on any node
        a.macro, a.pairs, a.subset = a.macro.absolute(), a.pairs and a.pairs.absolute(), a.subset and a.subset.absolute()
    if a.search == "optuna" and a.refine is not None:
        raise UsageError("--refine: perturbs the best of a random search; give it with --search random")
    if a.search == "random" and a.batch is not None:
        raise UsageError("--batch: the trials Optuna asks at once; --search random draws them all up front")
    if a.spacing and (a.pairs is None or a.drivers or a.validate):
        raise UsageError("--spacing scores a search round against the pairs: give it with --pairs FILE, without "
                         "--drivers or --validate (a validation scores as its period's rounds did)")
    if a.blocks and (a.drivers or a.validate):
        raise UsageError("--blocks scores a search round: give it without --drivers or --validate (a validation "
                         "scores as its period's rounds did)")
    if a.behaviour and (a.drivers or a.validate):
        raise UsageError("--behaviour scores a search round: give it without --drivers or --validate (a validation "
                         "scores as its period's rounds did)")
    if a.behaviour and a.pairs is None and a.subset is None:
        raise UsageError("--behaviour needs the real trajectories: --pairs FILE (I-80 4:00-4:15) and/or --subset FILE (US-101)")
    if a.within is not None and not a.validate:
        raise UsageError("--within chooses among the candidates of --validate K: give it with --validate")
    if a.drivers:
        if a.pairs is None:
            raise UsageError("--drivers needs --pairs FILE")
        todo = list(DRIVER_PERIODS) if a.periods is None else a.periods
        for loc, per in todo:
            if f"{loc}:{per}" not in result["periods"]:
                raise UsageError(f"--drivers: {loc}:{per} has no macroscopic fit in {a.out} to start from")
        _check_macro(a.macro, todo)
        stages.fit_drivers(result, todo, trials=a.trials, seed=a.seed, minutes=a.minutes, macro=a.macro, pairs=a.pairs,
                           executor=executor, command=command, out=a.out, search=a.search, batch=a.batch or BATCH)
        return 0
    if a.validate:
        todo = list(result["periods"]) if a.periods is None else [f"{loc}:{per}" for loc, per in a.periods]
        if not todo:
            raise UsageError(f"--validate: {a.out} holds no fitted period")
        for key in todo:
            entry = result["periods"].get(key)
            if entry is None or not entry.get("rounds"):
                raise UsageError(f"--validate: {key} has no rounds in {a.out}")
            terms = entry_rounds(entry)[-1].effective_scoring()["terms"] or []
            if "headways" in terms and a.pairs is None:
                raise UsageError(f"--validate: {key}'s rounds scored headways: --validate needs --pairs FILE")
            if "behaviour" in terms and behaviour_material(*key.split(":"), a.pairs, a.subset) is None:
                what = "--pairs FILE" if key.startswith("i80") else "--subset FILE"
                raise UsageError(f"--validate: {key}'s rounds scored behaviour: --validate needs {what}")
        _check_macro(a.macro, [tuple(k.split(":")) for k in todo])
        stages.validate(result, todo, k=a.validate, seeds=a.seeds, minutes=a.minutes, macro=a.macro, pairs=a.pairs,
                        executor=executor, command=command, out=a.out, within=a.within, subset=a.subset)
        return 0
    from gen.macro import REAL_FILES

    todo = list(REAL_FILES) if a.periods is None else a.periods
    fixed = key_values(a.fix, "--fix")
    box = key_values(a.box, "--box")
    starts = [key_values(x, "--start") for x in a.start]
    for st in starts:
        if missing := [k for k in START_KEYS if k not in st and k not in fixed]:
            raise UsageError(f"--start {','.join(f'{k}={v}' for k, v in st.items())}: missing {', '.join(missing)}")
    if a.drivers_from:
        entry = result["periods"].get(a.drivers_from)
        if entry is None:
            raise UsageError(f"--drivers-from {a.drivers_from}: no fit of that period in {a.out}")
        fitted = fitted_params(entry)
        fixed.update({k: fitted[k] for k in ("tau_s", "tau_sd", "min_gap_m", "idm_delta") if k in fitted})
    _check_macro(a.macro, todo)
    result["objective"] = describe()
    result["command"] = command
    opt = stages.SearchRound(macro=a.macro, seed=a.seed, seeds=a.search_seeds or [a.seed], trials=a.trials,
                             search=a.search, batch=a.batch or BATCH, refine=6 if a.refine is None else a.refine,
                             minutes=a.minutes, executor=executor, pairs=a.pairs, fixed=fixed, box=box, starts=starts,
                             lane_change=a.lane_change, spacing=a.spacing, blocks=a.blocks, behaviour=a.behaviour,
                             subset=a.subset)
    stages.search_rounds(result, todo, opt, command=command, out=a.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    return guarded("calibrate", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
