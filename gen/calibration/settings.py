"""The settings of a ``calibrate`` command: one config dataclass per verb (``search``,
``validate``, ``drivers``, ``install``), the parsers built from them, and a round's identity read
from a recorded command line.

A round is told apart from another by its parsed settings, never by its command's text: a rerun
of ``calibrate search ...`` finds the round the flag form ``calibrate ...`` recorded (the
deprecated form of this release), whatever the order of its options or the executor it names
(:func:`command_identity`). The options are checked against each other, against the results file
and against the real files by :mod:`gen.calibration.cli`.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from gen.args import (MAX_SIM_S, Opt, Parser, UsageError, add_config_args, config_from_args, integer, metric_subset,
                      real, recorded_periods, seed, seed_list)
from gen.executor_args import add_executor_args, without_executor

VERBS = ("search", "validate", "drivers", "install")
"""The verbs of ``calibrate``: a search round, the validation on several seeds, the driver stage,
installing a results file as the presets."""

SEARCHES = ("optuna", "random")
"""How a round chooses its trials (``--search``)."""

BATCH = 4
"""Trials an Optuna round asks at once (``--batch``): a property of the round, not of the executor."""

LOCAL_WORKERS = 2
"""``--workers`` on the local executor where not given."""


@dataclass(frozen=True)
class StageConfig:
    """What every stage reads: the results file, the real fields, the periods, the run length."""

    out: Path | None = None
    """The results file (required): created, or read and extended where it exists; never the
    shipped presets or their round log (see calibrate install)."""
    from_presets: bool = False
    """Start a new --out FILE from a copy of the installed presets' round log, so the stage builds
    on the shipped fits (default: start empty)."""
    macro: Path | None = None
    """Folder of the NGSIM_*_Data.txt.gz fields (required)."""
    periods: list | None = None
    """Comma-separated recorded periods, e.g. i80:0400-0415."""
    minutes: float = 5.0
    """Simulated minutes per run, > 0 and at most 1440."""
    pairs: Path | None = None
    """The real I-80 car-following pairs parquet (the driver stage; in a search: fit drivers
    jointly; a validation: where the rounds scored headways)."""


@dataclass(frozen=True)
class SearchConfig(StageConfig):
    """``calibrate search``: one round per period (Optuna's TPE, or random draws and refinement)."""

    trials: int = 12
    """Trials per period beside the starts and other fits, >= 0: asked of the sampler, or with
    --search random drawn at random."""
    search: str = "optuna"
    """optuna: TPE seeded by --seed, resumable from its journal; random: random draws, then --refine
    perturbations of the best."""
    batch: int | None = None
    """--search optuna: trials asked at once and run in parallel; part of the round (the same batch
    draws the same trials whatever --workers or --executor)."""
    refine: int | None = None
    """--search random: perturbations of the best draw per period, >= 0."""
    seed: int = 0
    """Search and SUMO seed, 0 to 2147483647."""
    fix: str = ""
    """Hold parameters at these values in the search, e.g. bottleneck_lanes=6."""
    drivers_from: str | None = None
    """Hold the drivers (tau_s, tau_sd, min_gap_m, idm_delta) at that period's preset in --out
    (default: drawn)."""
    search_seeds: list[int] | None = None
    """Run each candidate on these seeds and score the mean."""
    lane_change: bool = False
    """Draw the LC2013 eagerness (speed gain, keep right, strategic) on every site, not only where
    lane use is scored."""
    box: str = ""
    """Replace these ranges of the search box, keys of the round's recorded 'search'."""
    start: list[str] = field(default_factory=list)
    """A starting candidate, enqueued as one of the round's first trials (repeatable); it must set
    main_vph, onramp_vph, bottleneck_lanes, bottleneck_speed_mps and tau_s."""
    spacing: bool = False
    """With --pairs: score the spacing-speed relation against the pairs (spacing_error) and draw the
    autos' IDM exponent idm_delta, on the period the pairs come from."""
    blocks: bool = False
    """Score how the section moves through the quarter-hour: the upstream half's mean speed per 3
    minutes against the real (block_error; scoring term blocks)."""
    behaviour: bool = False
    """Score the behaviour figures (constant-velocity error, speed changes, lane changes:
    gen.traffic.behaviour) against the real trajectories of the periods that have them (I-80 4:00-4:15:
    --pairs; US-101: --subset) and draw the drivers' behaviour (driver-state awareness, lane-change
    eagerness, assertiveness, impatience, lateral imperfection); scoring term behaviour."""
    lateral: bool = False
    """With --behaviour: the US-101 periods' behaviour term also scores the lateral constant-velocity
    RMSE at 5 s of the smoothed positions (cv_lat_rmse_5s; scoring term lateral)."""
    subset: Path | None = None
    """The real US-101 metric subset (us101_subset_metric.csv.gz): the US-101 periods' behaviour is
    scored against it with --behaviour (a validation: where the rounds scored behaviour)."""


@dataclass(frozen=True)
class ValidateConfig(StageConfig):
    """``calibrate validate``: each period's best trials rerun on several seeds; the best mean is the
    preset."""

    best: int = 3
    """Candidates per period: its K best trials (distinct parameters), each rerun on every --seeds
    seed."""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Seeds of the validation, comma-separated."""
    within: float | None = None
    """The preset is the best mean among the candidates whose section speed, flow and density are
    within PCT % of the real on every seed, where one is."""
    subset: Path | None = None
    """The real US-101 metric subset (us101_subset_metric.csv.gz), where the rounds scored
    behaviour."""


@dataclass(frozen=True)
class DriversConfig(StageConfig):
    """``calibrate drivers``: the drivers' time headways and jam distance searched on a period's
    fitted demand and bottleneck, against the real car-following pairs (--pairs, required)."""

    trials: int = 12
    """The driver stage's trials beside the fit as it is, >= 0: asked of the sampler, or with
    --search random drawn at random."""
    search: str = "optuna"
    """optuna: TPE seeded by --seed, resumable from its journal; random: seeded draws."""
    batch: int | None = None
    """--search optuna: trials asked at once and run in parallel; part of the stage."""
    seed: int = 0
    """Search and SUMO seed, 0 to 2147483647."""


@dataclass(frozen=True)
class InstallConfig:
    """``calibrate install FILE``: FILE checked, then made the presets."""

    file: Path
    """A results file: every entry must make a preset and it must fit every period the presets fit;
    written as the presets (sumo_scenarios/presets.json) and kept as their round log
    (gen/calibration/rounds.json)."""


@dataclass(frozen=True)
class LegacyModes:
    """The deprecated flag form of this release: the verb chosen by "instead" flags."""

    install: Path | None = None
    """Instead: check a results file and make it the presets (calibrate install FILE)."""
    drivers: bool = False
    """Instead: run the driver stage, needs --pairs (calibrate drivers)."""
    validate: int = 0
    """Instead: rerun each period's K best trials with every --seeds seed; the best mean is the
    preset (calibrate validate --best K); 0: off."""


CONFIGS = {"search": SearchConfig, "validate": ValidateConfig, "drivers": DriversConfig, "install": InstallConfig}
"""The config of each verb."""


def _options(strict: bool) -> dict[str, Opt]:
    """How the fields are parsed. ``strict=False`` (a recorded command read back): no file is
    opened, only the text parsed."""
    return {
        "out": Opt(type=Path, extra={"metavar": "FILE"}, show_default="none"),
        "macro": Opt(type=Path, extra={"metavar": "DIR"}, show_default="none"),
        "periods": Opt(type=recorded_periods, extra={"metavar": "LOC:PERIOD,..."}),
        "minutes": Opt(type=real(0, MAX_SIM_S / 60, above=True)),
        "pairs": Opt(type=Path, extra={"metavar": "FILE"}, show_default="none"),
        "trials": Opt(type=integer(0)),
        "search": Opt(extra={"choices": SEARCHES}),
        "batch": Opt(type=integer(1), show_default=str(BATCH)),
        "refine": Opt(type=integer(0), show_default="6"),
        "seed": Opt(type=seed),
        "fix": Opt(extra={"metavar": "K=V,..."}, show_default="none"),
        "drivers_from": Opt(extra={"metavar": "LOC:PERIOD"}, show_default="drawn"),
        "search_seeds": Opt(type=seed_list, extra={"metavar": "S,..."}, show_default="--seed alone"),
        "box": Opt(extra={"metavar": "K=LO:HI,..."}, show_default="none"),
        "start": Opt(extra={"action": "append", "metavar": "K=V,..."}, show_default="none"),
        "subset": Opt(type=metric_subset if strict else Path, extra={"metavar": "FILE"}, show_default="none"),
        "best": Opt(type=integer(1), extra={"metavar": "K"}),
        "seeds": Opt(type=seed_list, extra={"metavar": "S,..."}),
        "within": Opt(type=real(0, 100, above=True), extra={"metavar": "PCT"}, show_default="the best mean"),
        "file": Opt(flag="", type=Path, extra={"metavar": "FILE"}),
        "install": Opt(type=Path, extra={"metavar": "FILE"}, show_default="none"),
        "validate": Opt(type=integer(0), extra={"metavar": "K"}),
    }


PERIODS_SHOWN = {"search": "all six", "validate": "every period in --out", "drivers": "i80:0400-0415"}
"""The default of ``--periods`` as each verb's help says it."""


def build_parser(verb: str, strict: bool = True) -> argparse.ArgumentParser:
    """The parser of ``calibrate VERB``."""
    cls = CONFIGS[verb]
    p = Parser(prog=f"calibrate {verb}", description=(cls.__doc__ or "").split("\n\n")[0])
    opts = _options(strict)
    if verb != "install":
        opts["periods"] = dataclasses.replace(opts["periods"], show_default=PERIODS_SHOWN[verb])
    add_config_args(p, cls, opts)
    if verb != "install":
        add_executor_args(p, LOCAL_WORKERS, "simulations")
    return p


def build_top_parser() -> argparse.ArgumentParser:
    """``calibrate --help``: the verbs, each with its own ``--help``."""
    p = Parser(prog="calibrate", description="fit each recorded period's settings to the real macroscopic fields, "
                                             "rerunnably; calibrate VERB --help for a verb's options")
    p.add_argument("verb", choices=VERBS, help="search: a search round per period; validate: the best trials rerun on "
                   "several seeds; drivers: the driver stage against the car-following pairs; install: a results file "
                   "checked and made the presets")
    return p


def build_legacy_parser(strict: bool = True) -> argparse.ArgumentParser:
    """The parser of the deprecated flag form (``calibrate [--validate K | --drivers | --install
    FILE] ...``): every verb's options on one command, the verb chosen by the "instead" flags."""
    p = Parser(prog="calibrate", description="deprecated flag form; use calibrate search|validate|drivers|install")
    opts = _options(strict)
    opts["periods"] = dataclasses.replace(opts["periods"], show_default="all six; --drivers: i80:0400-0415; "
                                                                        "--validate: every period in --out")
    add_config_args(p, LegacyModes, opts)
    add_config_args(p, SearchConfig, opts)
    shared = tuple(f.name for f in dataclasses.fields(StageConfig))
    add_config_args(p, ValidateConfig, opts, skip=shared + ("best", "subset"))
    add_executor_args(p, LOCAL_WORKERS, "simulations")
    return p


def legacy_verb(ns: argparse.Namespace) -> str:
    """The verb a parsed flag-form command stands for."""
    return "install" if ns.install is not None else "drivers" if ns.drivers else "validate" if ns.validate else "search"


def legacy_config(verb: str, ns: argparse.Namespace):
    """The verb's config of a parsed flag-form command (its other options dropped)."""
    if verb == "install":
        return InstallConfig(file=ns.install)
    if verb == "validate":
        return config_from_args(ValidateConfig, ns, best=ns.validate)
    return config_from_args(CONFIGS[verb], ns)


def parse(argv: list[str], strict: bool = True) -> tuple[str, object, argparse.Namespace, bool]:
    """``(verb, config, namespace, legacy)`` of a command's arguments (without the program name):
    ``VERB OPTIONS...``, or the deprecated flag form (``legacy``)."""
    if argv[:1] in (["-h"], ["--help"]):
        build_top_parser().parse_args(argv)  # prints the verbs and exits 0
    if argv[:1] and argv[0] in VERBS:
        verb = argv[0]
        ns = build_parser(verb, strict).parse_args(argv[1:])
        return verb, config_from_args(CONFIGS[verb], ns), ns, False
    ns = build_legacy_parser(strict).parse_args(argv)
    verb = legacy_verb(ns)
    return verb, legacy_config(verb, ns), ns, True


def settings_identity(verb: str, config) -> dict:
    """What a stage's settings make of its work: the verb and every field of its config (paths as
    written, lists as JSON lists); the executor's options are no part of it."""
    def plain(v):
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return {"verb": verb, **{f.name: plain(getattr(config, f.name)) for f in dataclasses.fields(config)}}


def command_identity(command: str) -> dict | str:
    """The identity of a recorded ``calibrate`` command line (either form, as a round or a journal
    records it): :func:`settings_identity` of its parsed settings, read without opening a file. A
    command that no longer parses keeps its text less the executor options, which no parsed
    command's identity equals."""
    text = without_executor(command)  # a recorded executor may be one this machine lacks
    try:
        argv = shlex.split(text)
    except ValueError:
        argv = text.split()
    if argv[:1] == ["calibrate"]:
        try:
            verb, config, _, _ = parse(argv[1:], strict=False)
            return settings_identity(verb, config)
        except (UsageError, ValueError, SystemExit):
            pass
    return text


def comparable(record: dict) -> dict:
    """A round's or a journal's record as rounds are told apart: its ``command`` replaced by the
    command's :func:`command_identity` (the rest of the record is settings already)."""
    return {**record, "command": command_identity(str(record.get("command", "")))}
