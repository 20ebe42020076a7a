"""``calibrate``: fit each recorded period's settings to the real macroscopic fields, rerunnably.

    calibrate search --macro DIR --out FILE [--periods i80:0400-0415,...] [--trials 12] [--batch 4]
                     [--minutes 5] [--seed 0] [--workers 2] [--executor local|ray[:ADDRESS]] [--from-presets]
    calibrate search ... --search random [--trials 12] [--refine 6]    (the random draws and refinement)
    calibrate search ... --fix bottleneck_lanes=6 --box tau_s=1.2:1.9 --start main_vph=8800,...
    calibrate search ... --search-seeds 0,1 --pairs FILE [--spacing] [--blocks] [--behaviour [--lateral] --subset FILE]
    calibrate search ... --periods i80:0500-0515 --drivers-from i80:0400-0415 [--lane-change]
    calibrate validate --macro DIR --out FILE [--best 3] [--seeds 0,1,2] [--within PCT] [--pairs FILE]
    calibrate drivers --macro DIR --out FILE --pairs FILE [--trials 12] [--seed 0]
    calibrate install FILE

``search``: for each period an Optuna search (:mod:`gen.calibration.optuna_round`: TPE seeded by
``--seed``, ``--trials`` trials asked ``--batch`` at a time and each batch run in parallel, the
``--start`` candidates and the fits of the site's other periods enqueued as its first trials; an
interrupted round resumes from its journal beside ``--out``) over demand, on-ramp demand, the
downstream bottleneck (lanes open, speed limit), the drivers' median time headway, on I-80 the
share of high-occupancy vehicles (lane 1 is an HOV lane), on US-101 the off-ramp share and the
autos' lane-change eagerness (the box: :mod:`gen.calibration.search`); ``--search random`` draws
the trials at random instead, then perturbs the best ``--refine`` times (the search that made the
shipped rounds). Each candidate is scored by :func:`gen.calibration.objective.objective` (for
US-101 plus ``aux_error``) against the real fields in ``DIR`` (``shared/ngsim/macro``); with
``--search-seeds`` on every seed given, the mean scored. With ``--pairs`` the period of the real
car-following pairs (I-80 4:00-4:15) also scores ``headway_error`` and draws the drivers'
time-headway spread and jam distance; ``--spacing`` adds the spacing-speed relation and draws the
IDM exponent; ``--blocks`` scores the upstream half's speed per 3 minutes; ``--behaviour`` (with
``--pairs`` and/or ``--subset``) scores the behaviour figures and draws the drivers' behaviour
(:data:`gen.calibration.search.BEHAVIOUR_SEARCH`). ``--drivers-from`` holds a period's drivers at
another period's fit.

``validate``: near capacity one run is a noisy estimate, so each period's ``--best K`` trials are
rerun on every ``--seeds`` seed and the best mean is the preset (``--within PCT``: the best mean
among those within PCT % of the real speed, flow and density on every seed).

``drivers`` (I-80 4:00-4:15, the period of the pairs): the period's fitted demand and bottleneck
kept, the drivers' time-headway median and log-spread and median jam distance searched against the
pairs (Optuna's TPE after the fit as it is, resumable; ``--search random``: seeded draws); kept
beside the macroscopic fit and applied on top of it while that fit stays the best.

Every stage writes the results file ``--out FILE`` (required; a rerun reads and extends it;
``--from-presets`` starts it from a copy of the installed presets' round log,
:data:`gen.calibration.install.ROUNDS_FILE`). A rerun of the same settings skips the periods whose
round the file holds: a round is told by its parsed settings (:mod:`gen.calibration.settings`),
never by the executor options or the command's text. The runs go to local processes
(``--workers``) or Ray tasks (``--executor ray[:ADDRESS]``, :mod:`gen.executor`). The presets
(:data:`sumo_scenarios.periods.PRESETS_FILE`) change only by ``calibrate install FILE``, which
first checks that every entry of FILE makes a preset and that FILE fits every period the presets
fit, then writes the presets and FILE as their round log. Objectives are compared only within one
scoring (:func:`gen.calibration.objective.scoring`): a round scored another way moves the earlier
rounds to ``superseded`` (:func:`gen.calibration.records.merge_entry`).

The flag form of the earlier release (``calibrate --macro ...`` for a search, ``--validate K``,
``--drivers``, ``--install FILE``) still runs, with its messages, and says once that it is
deprecated; it goes in the next release.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from gen.args import UsageError, guarded
from gen.calibration import install as installing
from gen.calibration import settings, stages
from gen.calibration.objective import DRIVER_PERIODS, behaviour_material, describe
from gen.calibration.records import entry_rounds, fitted_params, read_results
from gen.calibration.search import BOX_KEYS, PARAMS, START_KEYS
from gen.calibration.settings import BATCH
from gen.executor_args import executor_from_args
from gen.memory import configure_memory
from gen.output import check_writable
from sumo_scenarios.periods import BEHAVIOUR_BOUNDS, action_step, behaviour_params, warmup

DEPRECATED = ("calibrate: note: the flag form (--validate K, --drivers, --install FILE, no verb) is deprecated and "
              "goes in the next release; give the verb: calibrate search|validate|drivers|install")
"""Said once on stderr when a flag-form command has passed its checks and starts."""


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
    from gen.traffic.macro import read_pairs

    if a.out is None:
        raise UsageError("--out FILE is required: the results file to write (e.g. runs/calibration/calibrated.json); "
                         "calibrate never writes the presets itself: make a result the presets with calibrate install FILE")
    if a.out.resolve() == installing.PRESETS_FILE.resolve():
        raise UsageError(f"--out {a.out}: is the presets file; write the results elsewhere and install them with "
                         f"calibrate install FILE")
    if a.out.resolve() == installing.ROUNDS_FILE.resolve():
        raise UsageError(f"--out {a.out}: is the presets' round log; write the results elsewhere and install them "
                         f"with calibrate install FILE")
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
    from gen.traffic.macro import check_fields

    check_fields(macro, periods)  # every field present and readable, before a journal or run


def _check_options(verb: str, a) -> None:
    """The options that go only with others: ``a`` is a verb's config, or the flag form's parsed
    options (where every option is on every mode, hence the messages naming the modes)."""
    drivers, validate = verb == "drivers", verb == "validate"
    search, pairs = getattr(a, "search", None), a.pairs
    spacing, blocks, behaviour = (getattr(a, k, False) for k in ("spacing", "blocks", "behaviour"))
    if search == "optuna" and getattr(a, "refine", None) is not None:
        raise UsageError("--refine: perturbs the best of a random search; give it with --search random")
    if search == "random" and getattr(a, "batch", None) is not None:
        raise UsageError("--batch: the trials Optuna asks at once; --search random draws them all up front")
    if spacing and (pairs is None or drivers or validate):
        raise UsageError("--spacing scores a search round against the pairs: give it with --pairs FILE, without "
                         "--drivers or --validate (a validation scores as its period's rounds did)")
    if blocks and (drivers or validate):
        raise UsageError("--blocks scores a search round: give it without --drivers or --validate (a validation "
                         "scores as its period's rounds did)")
    if behaviour and (drivers or validate):
        raise UsageError("--behaviour scores a search round: give it without --drivers or --validate (a validation "
                         "scores as its period's rounds did)")
    if getattr(a, "lateral", False) and not behaviour:
        raise UsageError("--lateral adds a figure to the behaviour term: give it with --behaviour")
    if behaviour and pairs is None and getattr(a, "subset", None) is None:
        raise UsageError("--behaviour needs the real trajectories: --pairs FILE (I-80 4:00-4:15) and/or --subset FILE (US-101)")
    if getattr(a, "within", None) is not None and not validate:
        raise UsageError("--within chooses among the candidates of --validate K: give it with --validate")


def _results(a) -> dict:
    """The results file the stage extends: ``--out`` where it exists, else a copy of the presets'
    round log (``--from-presets``), else empty."""
    if a.out.exists():
        return read_results(a.out)
    if a.from_presets:
        return read_results(installing.ROUNDS_FILE, "presets")
    return {"periods": {}}


def _drivers(c: settings.DriversConfig, result: dict, executor, command: str, name: str):
    """The driver stage, checked; returns the call that runs it."""
    if c.pairs is None:
        raise UsageError(f"{name} needs --pairs FILE")
    todo = list(DRIVER_PERIODS) if c.periods is None else c.periods
    for loc, per in todo:
        if f"{loc}:{per}" not in result["periods"]:
            raise UsageError(f"{name}: {loc}:{per} has no macroscopic fit in {c.out} to start from")
    _check_macro(c.macro, todo)
    return lambda: stages.fit_drivers(result, todo, trials=c.trials, seed=c.seed, minutes=c.minutes, macro=c.macro,
                                      pairs=c.pairs, executor=executor, command=command, out=c.out, search=c.search,
                                      batch=c.batch or BATCH)


def _validate(c: settings.ValidateConfig, result: dict, executor, command: str, name: str):
    """The validation, checked (each period's rounds scored as it will score); returns the call
    that runs it."""
    todo = list(result["periods"]) if c.periods is None else [f"{loc}:{per}" for loc, per in c.periods]
    if not todo:
        raise UsageError(f"{name}: {c.out} holds no fitted period")
    for key in todo:
        entry = result["periods"].get(key)
        if entry is None or not entry.get("rounds"):
            raise UsageError(f"{name}: {key} has no rounds in {c.out}")
        terms = entry_rounds(entry)[-1].effective_scoring()["terms"] or []
        if "headways" in terms and c.pairs is None:
            raise UsageError(f"{name}: {key}'s rounds scored headways: {name} needs --pairs FILE")
        if "behaviour" in terms and behaviour_material(*key.split(":"), c.pairs, c.subset) is None:
            what = "--pairs FILE" if key.startswith("i80") else "--subset FILE"
            raise UsageError(f"{name}: {key}'s rounds scored behaviour: {name} needs {what}")
    _check_macro(c.macro, [tuple(k.split(":")) for k in todo])
    return lambda: stages.validate(result, todo, k=c.best, seeds=c.seeds, minutes=c.minutes, macro=c.macro,
                                   pairs=c.pairs, executor=executor, command=command, out=c.out, within=c.within,
                                   subset=c.subset)


def _search(c: settings.SearchConfig, result: dict, executor, command: str, name: str):
    """A search round per period, checked; returns the call that runs it."""
    from gen.traffic.macro import REAL_FILES

    todo = list(REAL_FILES) if c.periods is None else c.periods
    fixed = key_values(c.fix, "--fix")
    box = key_values(c.box, "--box")
    starts = [key_values(x, "--start") for x in c.start]
    for st in starts:
        if missing := [k for k in START_KEYS if k not in st and k not in fixed]:
            raise UsageError(f"--start {','.join(f'{k}={v}' for k, v in st.items())}: missing {', '.join(missing)}")
    if c.drivers_from:
        entry = result["periods"].get(c.drivers_from)
        if entry is None:
            raise UsageError(f"--drivers-from {c.drivers_from}: no fit of that period in {c.out}")
        fitted = fitted_params(entry)
        fixed.update({k: fitted[k] for k in ("tau_s", "tau_sd", "min_gap_m", "idm_delta") if k in fitted})
    _check_macro(c.macro, todo)
    opt = stages.SearchRound(macro=c.macro, seed=c.seed, seeds=c.search_seeds or [c.seed], trials=c.trials,
                             search=c.search, batch=c.batch or BATCH, refine=6 if c.refine is None else c.refine,
                             minutes=c.minutes, executor=executor, pairs=c.pairs, fixed=fixed, box=box, starts=starts,
                             lane_change=c.lane_change, spacing=c.spacing, blocks=c.blocks, behaviour=c.behaviour,
                             lateral=c.lateral, subset=c.subset)
    stages.check_box(todo, opt)

    def run() -> None:
        result["objective"] = describe()
        result["command"] = command
        stages.search_rounds(result, todo, opt, command=command, out=c.out)

    return run


STAGES = {"search": _search, "validate": _validate, "drivers": _drivers}
"""Each verb's check, returning the call that runs its stage."""


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    verb, c, ns, legacy = settings.parse(argv)
    if verb == "install":
        if legacy and (ns.out is not None or ns.macro is not None or ns.from_presets):
            raise UsageError("--install FILE takes no --out, --macro or --from-presets: it only installs FILE")
        rc = installing.install(c.file, name="--install" if legacy else "calibrate install")
        if legacy:
            print(DEPRECATED, file=sys.stderr)
        return rc
    _check_paths(c)
    result = _results(c)
    command = "calibrate " + " ".join(argv)
    executor = executor_from_args(ns, settings.LOCAL_WORKERS)
    if executor.kind == "ray":  # the tasks read the real fields (and pairs) themselves, on any node
        paths = {k: getattr(c, k) and getattr(c, k).absolute() for k in ("macro", "pairs", "subset") if hasattr(c, k)}
        c = dataclasses.replace(c, **paths)
    _check_options(verb, ns if legacy else c)
    name = f"--{verb}" if legacy else f"calibrate {verb}"
    run = STAGES[verb](c, result, executor, command, name)
    if legacy:
        print(DEPRECATED, file=sys.stderr)
    run()
    return 0


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    return guarded("calibrate", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
