"""The calibration results file: typed trials and rounds, merging a round into a period's entry,
and the parameters an entry makes the preset.

A results file is a JSON object ``{"command", "objective", "periods": {"LOC:PERIOD": entry}}``.
An entry holds ``rounds`` (each a :class:`Round`: its command, seed, search box, scoring and
trials), ``best`` (the best :class:`Trial` of the rounds), ``superseded`` (rounds of another
scoring), and where run ``validation`` (the best trials rerun on several seeds) and ``drivers``
(the driver stage). :class:`Trial`, :class:`Round`, :class:`Validation` (its
:class:`Candidate` s) and :class:`DriverStage` read and write exactly that JSON
(``from_dict(d).to_dict() == d``); the entry itself stays a plain JSON object.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path


def _from_dict(cls, d: dict, what: str, nested: dict | None = None):
    """``cls(**d)``, a ``ValueError`` naming the keys where ``d`` is not one."""
    if not isinstance(d, dict):
        raise ValueError(f"a {what} is not a JSON object: {str(d)[:80]}")
    names = {f.name for f in dataclasses.fields(cls)}
    required = {f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    if unknown := sorted(set(d) - names):
        raise ValueError(f"a {what} has unknown key(s) {unknown}")
    if missing := sorted(required - set(d)):
        raise ValueError(f"a {what} lacks {missing}")
    kw = dict(d)
    for k, sub in (nested or {}).items():
        if kw.get(k) is not None:
            kw[k] = [sub.from_dict(x) for x in kw[k]] if isinstance(kw[k], list) else sub.from_dict(kw[k])
    return cls(**kw)


def _to_dict(obj, nested: tuple[str, ...] = ()) -> dict:
    """The fields of ``obj`` set (optional ones left at None are absent, as in the files)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None and f.default is None:
            continue
        if f.name in nested:
            v = [x.to_dict() for x in v] if isinstance(v, list) else v.to_dict()
        out[f.name] = v
    return out


@dataclass
class Trial:
    """One scored candidate: a single run (``seed`` set) or the mean of runs on several seeds
    (``objective_by_seed`` and ``runs`` set)."""

    params: dict
    """The parameters applied (:func:`sumo_scenarios.periods.with_params`)."""
    objective: float
    """The score, lower is better (:mod:`gen.calibration.objective`; the mean over ``runs``)."""
    sim: dict
    """Simulated section figures (:func:`gen.traffic.macro.table_figures`; km/h, veh/h, veh/km)."""
    real: dict
    """Real section figures (:func:`gen.traffic.macro.field_figures`)."""
    teleports: int
    """SUMO teleports (summed over ``runs``)."""
    collisions: int
    """SUMO collisions (summed over ``runs``)."""
    wall_s: float
    """Wall time of the run(s), s."""
    seed: int | None = None
    """The SUMO seed of a single run (older rounds' trials: absent; the round's seed)."""
    objective_by_seed: dict | None = None
    """Several seeds: each seed's objective (keys are the seeds as strings)."""
    runs: list[Trial] | None = None
    """Several seeds: each seed's run."""
    macro_objective: float | None = None
    """Where headways were scored: the objective without :func:`~gen.calibration.objective.headway_error`."""
    sim_headways: dict | None = None
    """Where headways were scored: simulated :func:`gen.traffic.macro.table_headways`."""
    real_headways: dict | None = None
    """Where headways were scored: the real pairs' :func:`gen.traffic.macro.pairs_headways`."""
    spacing: dict | None = None
    """Where the spacing-speed relation was scored (``--spacing``): ``{"error", "sim", "real"}``,
    :func:`~gen.calibration.objective.spacing_error` and both :class:`gen.traffic.spacing.SpacingCurve` dicts."""
    blocks: dict | None = None
    """Where the time course was scored (``--blocks``): ``{"error", "sim", "real"}``,
    :func:`~gen.calibration.objective.block_error` and both block speed lists (km/h)."""
    behaviour: dict | None = None
    """Where the behaviour was scored (``--behaviour``): ``{"error", "figures", "sim", "real"}``,
    :func:`~gen.calibration.objective.behaviour_error`, the figures it scored and both
    :class:`gen.traffic.behaviour.Behaviour` dicts."""
    aux_share: dict | None = None
    """US-101: share of time in the auxiliary and ramp lanes, ``{"sim", "real"}``."""
    lane_shares: dict | None = None
    """US-101: share of time per lane group, ``{"sim": [...], "real": [...]}``."""

    @classmethod
    def from_dict(cls, d: dict) -> Trial:
        return _from_dict(cls, d, "trial", {"runs": cls})

    def to_dict(self) -> dict:
        return _to_dict(self, ("runs",))


@dataclass
class Round:
    """One search round of one period: how it was made and every trial it scored (an Optuna round:
    in trial-number order, the starts and other periods' fits first; a random round: draws, starts,
    other periods' fits, refinement, in that order)."""

    command: str
    """The ``calibrate`` command line that ran it."""
    seed: int
    """The search seed (and, with one seed, the SUMO seed)."""
    minutes: float
    """Simulated minutes per run."""
    search: dict
    """The search box drawn from (:func:`gen.calibration.search.search_box`), ranges as lists."""
    trials: list[Trial]
    """Every trial of the round."""
    network: int | None = None
    """:data:`sumo_scenarios.build.NETWORK_VERSION` it ran on (the oldest rounds: absent, 1)."""
    seeds: list | None = None
    """The seeds each candidate ran on."""
    fixed: dict | None = None
    """Parameters held (``--fix``, ``--drivers-from``)."""
    starts: list | None = None
    """Starting candidates given by hand (``--start``)."""
    scoring: dict | None = None
    """How its objectives were made (:func:`gen.calibration.objective.scoring`)."""
    sampler: dict | None = None
    """How its trials were chosen: an Optuna round's TPE settings
    (:func:`gen.calibration.optuna_round.sampler_record`); absent: the seeded random draws and
    refinement of :mod:`gen.calibration.search` (``--search random``, every shipped round)."""

    @classmethod
    def from_dict(cls, d: dict) -> Round:
        return _from_dict(cls, d, "round", {"trials": Trial})

    def to_dict(self) -> dict:
        return _to_dict(self, ("trials",))

    def effective_scoring(self) -> dict:
        """The round's :func:`~gen.calibration.objective.scoring`; rounds from before it was
        recorded: what they did record."""
        return self.scoring or {"network": 1 if self.network is None else self.network, "terms": None,
                                "seeds": [self.seed], "minutes": self.minutes}


@dataclass
class Candidate:
    """One candidate of a validation: a trial's parameters rerun on every seed of the validation."""

    params: dict
    """The parameters (those of one of the rounds' best trials)."""
    runs: list[Trial]
    """Its run on each seed, in the validation's seed order."""
    objective_by_seed: dict
    """Each seed's objective (keys are the seeds as strings)."""
    mean_objective: float
    """The mean over the seeds, lower is better."""
    within: bool | None = None
    """With ``--within``: whether every run's section speed, flow and density held within the share."""

    @classmethod
    def from_dict(cls, d: dict) -> Candidate:
        return _from_dict(cls, d, "validation candidate", {"runs": Trial})

    def to_dict(self) -> dict:
        return _to_dict(self, ("runs",))


@dataclass
class Validation:
    """A period's validation (``calibrate validate``): the rounds' best trials rerun on several seeds,
    the best mean the preset while no round is added (``trials_of_rounds``)."""

    seeds: list[int]
    """The seeds every candidate ran on."""
    minutes: float
    """Simulated minutes per run."""
    command: str
    """The ``calibrate`` command line that ran it."""
    trials_of_rounds: int
    """How many rounds the entry held when it ran: a round added since makes it stale."""
    candidates: list[Candidate]
    """Every candidate, best trial first."""
    best: Candidate
    """The preset: the best mean (with ``within_pct``: among the candidates within it, where one is)."""
    network: int | None = None
    """:data:`sumo_scenarios.build.NETWORK_VERSION` it ran on."""
    scored_with: dict | None = None
    """The terms and the digests of the real files its runs were scored against (older
    validations: absent)."""
    within_pct: float | None = None
    """``--within``: the share of the real section figures a candidate had to hold, %."""

    @classmethod
    def from_dict(cls, d: dict) -> Validation:
        return _from_dict(cls, d, "validation", {"candidates": Candidate, "best": Candidate})

    def to_dict(self) -> dict:
        return _to_dict(self, ("candidates", "best"))


@dataclass
class DriverStage:
    """A period's driver stage (``calibrate drivers``): the drivers searched on the macroscopic fit
    ``base_params``, applied on top of it while that fit is the preset."""

    base_params: dict
    """The macroscopic fit the stage kept (:func:`preset_params` when it ran)."""
    best: Trial
    """The best trial: its drivers are the period's."""
    trials: list[Trial]
    """Every trial, the fit as it is first."""
    minutes: float
    """Simulated minutes per run."""
    seed: int
    """The search and SUMO seed."""
    search: dict
    """The drivers' ranges (:data:`gen.calibration.search.DRIVER_SEARCH`)."""
    command: str
    """The ``calibrate`` command line that ran it."""
    objective: str
    """What its objective is, in words."""
    network: int | None = None
    """:data:`sumo_scenarios.build.NETWORK_VERSION` it ran on."""
    sampler: dict | None = None
    """An Optuna stage's TPE settings; absent: the seeded random draws."""

    @classmethod
    def from_dict(cls, d: dict) -> DriverStage:
        return _from_dict(cls, d, "driver stage", {"best": Trial, "trials": Trial})

    def to_dict(self) -> dict:
        return _to_dict(self, ("best", "trials"))


def entry_rounds(entry: dict) -> list[Round]:
    """A period entry's current rounds."""
    return [Round.from_dict(r) for r in entry.get("rounds", [])]


def merge_entry(old: dict | None, new: Round) -> dict:
    """A rerun adds its trials to the earlier ones (each round keeps its command, seed and search
    box); the best trial of all rounds is the preset. Rounds scored another way
    (:meth:`Round.effective_scoring`: another network version, objective terms, seed set or run
    length) move to ``superseded``: their objectives are not comparable with the new round's, and
    on another network version they describe traffic the current networks no longer make. A
    validation of the earlier rounds is stale once a round is added and moves to
    ``superseded_validation``."""
    if old and "rounds" in old:
        rounds = entry_rounds(old)
    else:  # an entry of the oldest format: one round, its fields at the top
        rounds = [Round.from_dict({k: v for k, v in old.items() if k != "best"})] if old else []
    superseded = list(old.get("superseded", [])) if old else []
    how = new.effective_scoring()
    superseded += [r.to_dict() for r in rounds if r.effective_scoring() != how]
    rounds = [r for r in rounds if r.effective_scoring() == how] + [new]
    trials = [t for r in rounds for t in r.trials]
    out = {**(old or {}), "best": min(trials, key=lambda t: t.objective).to_dict(), "rounds": [r.to_dict() for r in rounds]}
    out.pop("trials", None)
    if "validation" in out:
        out["superseded_validation"] = out.pop("validation")
    if superseded:
        out["superseded"] = superseded
    return out


def preset_params(entry: dict) -> dict:
    """The macroscopic parameters a period's entry makes the preset: the candidate with the best
    mean objective over several seeds where ``calibrate validate`` has run on the current
    rounds, else the best single trial."""
    val = entry.get("validation")
    if val and Validation.from_dict(val).trials_of_rounds == len(entry.get("rounds", [])):
        return Validation.from_dict(val).best.params
    return entry["best"]["params"]


def fitted_params(entry: dict) -> dict:
    """Every fitted parameter of a period's entry: :func:`preset_params`, and the driver stage's
    drivers on top where that stage was run on this same macroscopic fit."""
    params = dict(preset_params(entry))
    drv = DriverStage.from_dict(entry["drivers"]) if entry.get("drivers") else None
    if drv and drv.base_params == params:
        params.update(drv.best.params)
    return params


def read_results(path: Path, flag: str = "--out") -> dict:
    """A results file: a JSON object whose ``periods`` maps ``location:period`` to entries."""
    try:
        result = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{flag} {path}: not a readable calibrate results file ({e})") from None
    if not isinstance(result, dict) or not isinstance(result.get("periods"), dict):
        raise ValueError(f"{flag} {path}: not a calibrate results file (no 'periods' object)")
    return result


def dumps(obj: dict) -> str:
    """A results or presets file's text (sorted keys, one-space indent)."""
    return json.dumps(obj, indent=1, sort_keys=True) + "\n"


def write_results(result: dict, path: Path) -> None:
    """The results file, whole or not at all (written under a temporary name, then renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(dumps(result))
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
