"""The three calibration stages, each running its SUMO runs on an executor
(:mod:`gen.executor`: local processes or Ray tasks; each run's scored trial comes back to this
process) and writing the results file after every period: a search round (:func:`search_rounds`),
the validation of the best trials on several seeds (:func:`validate`) and the driver stage
(:func:`fit_drivers`).

A search round is Optuna's (:mod:`gen.calibration.optuna_round`, the default) or the seeded random
draws and refinement of :mod:`gen.calibration.search` (``--search random``, which made the
shipped rounds). A rerun of the same command skips the periods whose round the results file
already holds and resumes an interrupted Optuna round from its journal.

The options are checked by :mod:`gen.calibration.cli` before a stage starts.
"""

from __future__ import annotations

import json
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gen.calibration import optuna_round, runs
from gen.calibration.objective import BEHAVIOUR_TARGETS, behaviour_material, behaviour_rows, scoring
from gen.calibration.records import (Candidate, DriverStage, Round, Trial, Validation, entry_rounds, fitted_params,
                                     merge_entry, preset_params, write_results)
from gen.args import UsageError
from gen.calibration.search import DRIVER_SEARCH, LANE_CHANGE_SEARCH, SEARCH, candidates, driver_candidates, search_box
from gen.calibration.settings import comparable
from gen.executor import Executor, ExecutorSpec
from gen.traffic.macro import AUX_LANES
from sumo_scenarios.build import NETWORK_VERSION


@dataclass(frozen=True)
class SearchRound:
    """What a search round draws and how it scores (``calibrate search``)."""

    macro: Path
    """Folder of the real fields."""
    seed: int = 0
    """Search seed (and the SUMO seed of one-seed scoring)."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Seeds each candidate runs on (``--search-seeds``, default the search seed)."""
    trials: int = 12
    """Trials per period beside the starts and other fits: asked of the sampler, or random draws."""
    search: str = "optuna"
    """``optuna`` (TPE, :mod:`gen.calibration.optuna_round`) or ``random`` (draws, then refinement)."""
    batch: int = optuna_round.BATCH
    """Optuna: trials asked at once (run in parallel; part of the round, not of the executor)."""
    refine: int = 6
    """Random search: perturbations of the best draw per period."""
    minutes: float = 5.0
    """Simulated minutes per run."""
    executor: ExecutorSpec = ExecutorSpec(workers=2)
    """Where the runs go (local processes or Ray tasks)."""
    pairs: Path | None = None
    """Real car-following pairs: headways scored (and drivers drawn) where the period has them."""
    fixed: dict = field(default_factory=dict)
    """Parameters held at these values."""
    box: dict = field(default_factory=dict)
    """Ranges replacing the search box's."""
    starts: list[dict] = field(default_factory=list)
    """Starting candidates given by hand."""
    lane_change: bool = False
    """Draw the LC2013 eagerness on every site, not only where lane use is scored."""
    spacing: bool = False
    """Score the spacing-speed relation against the pairs and draw the IDM exponent, where the
    period has pairs (``--spacing``)."""
    blocks: bool = False
    """Score the upstream half's speed per 3 minutes against the real (``--blocks``, term ``blocks``)."""
    behaviour: bool = False
    """Score the behaviour figures against the real trajectories and draw the drivers' behaviour
    (:data:`gen.calibration.search.BEHAVIOUR_SEARCH`), where the period has real trajectories
    given (``--behaviour``, term ``behaviour``)."""
    lateral: bool = False
    """With ``behaviour``: the US-101 periods' behaviour term also scores the lateral
    constant-velocity RMSE at 5 s (``--lateral``, term ``lateral``)."""
    subset: Path | None = None
    """The real US-101 metric subset (``--subset``): the US-101 periods' behaviour is scored against it."""


def score_terms(loc: str, per: str, terms: list[str], pairs: Path | None, subset: Path | None) -> runs.ScoreTerms:
    """The optional terms a round's scoring names (its ``terms``), with the real files they read."""
    material = behaviour_material(loc, per, pairs, subset) if "behaviour" in terms else None
    return runs.ScoreTerms(pairs=str(pairs) if "headways" in terms else None, spacing="spacing" in terms,
                           blocks="blocks" in terms, behaviour=str(material) if material is not None else None,
                           lateral="lateral" in terms)


def _recorded(entry: dict | None, head: dict) -> bool:
    """Whether ``entry`` holds a current round made as ``head`` says (the same settings, its
    command read as settings: :func:`gen.calibration.settings.command_identity`): a rerun of the
    command skips that period."""
    want = comparable(Round(trials=[], **head).to_dict())
    return any(comparable({**r, "trials": []}) == want for r in (entry or {}).get("rounds", []))


@dataclass(frozen=True)
class RoundBox:
    """What one period's search round draws: its box and the groups of parameters in it."""

    how: dict
    """The round's scoring (:func:`gen.calibration.objective.scoring`)."""
    box: dict
    """The ranges drawn (:func:`gen.calibration.search.search_box`, less the fixed drivers)."""
    joint: bool
    """The drivers' T spread and s0 (those not fixed) are drawn with the demand."""
    hov: bool
    """The HOV share is drawn."""
    ramps: bool
    """The off-ramp share is drawn."""
    lanes: bool
    """The LC2013 eagerness is drawn."""


def round_box(loc: str, per: str, opt: SearchRound) -> RoundBox:
    """The box of ``loc`` ``per``'s round under ``opt``: which groups the site and the scoring
    draw, the fixed parameters left out."""
    from sumo_scenarios.sites import get_site

    fixed = opt.fixed
    site = get_site(loc)
    how = scoring(loc, per, opt.seeds, opt.minutes, opt.pairs, opt.spacing, opt.blocks, opt.behaviour, opt.subset,
                  opt.lateral)
    joint = "headways" in how["terms"] and not {"tau_sd", "min_gap_m"} <= fixed.keys()
    hov = site.hov_lane is not None and "hov_share" not in fixed
    ramps = any(r.kind == "off" for r in site.ramps) and "offramp_share" not in fixed
    lanes = (loc in AUX_LANES or opt.lane_change) and not set(LANE_CHANGE_SEARCH) & fixed.keys()
    box = search_box(joint, hov, ramps, lanes, opt.box, "spacing" in how["terms"] and "idm_delta" not in fixed,
                     "behaviour" in how["terms"])
    box = {k: v for k, v in box.items() if k in SEARCH or k not in fixed}
    return RoundBox(how=how, box=box, joint=joint, hov=hov, ramps=ramps, lanes=lanes)


def check_box(todo: list[tuple[str, str]], opt: SearchRound) -> None:
    """A ``--box`` range no round of ``todo`` would draw is a one-line error, before any run:
    a fixed key, or a group the period's site or scoring leaves out."""
    for k in opt.box:
        if k in opt.fixed:
            raise UsageError(f"--box {k}: {k} is held by --fix {k}={opt.fixed[k]}; give one of the two")
    for loc, per in todo:
        drawn = round_box(loc, per, opt).box
        for k in opt.box:
            if k not in drawn:
                why = {"tau_sd": "the drivers are drawn only with --pairs on a period that has pairs",
                       "min_gap_m": "the drivers are drawn only with --pairs on a period that has pairs",
                       "idm_delta": "the IDM exponent is drawn only with --spacing and --pairs on a period that has pairs",
                       "hov_share": "the site has no HOV lane", "offramp_share": "the site has no off-ramp"
                       }.get(k, "its group is not drawn on this site (--lane-change draws the LC2013 eagerness everywhere)")
                raise UsageError(f"--box {k}: not drawn in the {loc} {per} round ({why})")


def _given(result: dict, loc: str, per: str, opt: SearchRound) -> list[dict]:
    """A round's enqueued candidates: the hand-given starts, then the fits of the site's other
    periods on the current network (traffic of neighbouring quarter-hours is alike, and a sparse
    random search can miss the narrow band between them), the fixed parameters over each."""
    given = [dict(st) for st in opt.starts] + [
        fitted_params(e) for k, e in sorted(result["periods"].items())
        if k.startswith(f"{loc}:") and k != f"{loc}:{per}" and entry_rounds(e)[-1].network == NETWORK_VERSION]
    return [c | opt.fixed for c in given]


def _say_best(loc: str, per: str, best: dict) -> None:
    print(f"{loc} {per}: objective {best['objective']:.3f} with {best['params']} "
          f"(speed {best['sim']['speed_kmh']:.1f} vs {best['real']['speed_kmh']:.1f} km/h, "
          f"flow {best['sim']['flow_vph']:.0f} vs {best['real']['flow_vph']:.0f} veh/h, "
          f"density {best['sim']['density_vpkm']:.0f} vs {best['real']['density_vpkm']:.0f} veh/km)", file=sys.stderr)


def search_rounds(result: dict, todo: list[tuple[str, str]], opt: SearchRound, *, command: str, out: Path) -> None:
    """One round per period of ``todo`` (Optuna's, or the random draws and refinement), the
    starts and the site's other fits among its trials; merged into ``result``
    (:func:`merge_entry`) and written to ``out``."""
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    fixed = opt.fixed
    check_box(todo, opt)
    with Executor(opt.executor) as ex:
        for loc, per in todo:
            base = resolve_period(loc, per, calibrated=False)
            n_lanes = len(get_site(loc).main_lanes)
            rb = round_box(loc, per, opt)
            how, box, joint, hov, ramps, lanes = rb.how, rb.box, rb.joint, rb.hov, rb.ramps, rb.lanes
            terms = score_terms(loc, per, how["terms"], opt.pairs, opt.subset)
            spacing = terms.spacing
            given = _given(result, loc, per, opt)
            sampler = optuna_round.sampler_record(opt.trials, opt.batch, len(given)) if opt.search == "optuna" else None
            head = dict(command=command, seed=opt.seed, minutes=opt.minutes, seeds=opt.seeds,
                        search={k: list(v) for k, v in box.items()}, starts=opt.starts, network=NETWORK_VERSION,
                        fixed=fixed, scoring=how, sampler=sampler)
            if _recorded(result["periods"].get(f"{loc}:{per}"), head):
                print(f"{loc} {per}: this command's round is already in {out}, skipped", file=sys.stderr)
                continue

            def score(cands: list[dict], on_trial=None) -> list[Trial]:
                return runs.score_candidates(ex, loc, per, cands, opt.seeds, opt.minutes, str(opt.macro), terms,
                                             on_trial=on_trial)

            journal = None
            if opt.search == "optuna":
                journal = optuna_round.journal_path(out, loc, per)
                trials = optuna_round.run_round(
                    journal=journal, name=f"{loc}:{per}", identity={**head, "enqueued": given}, seed=opt.seed,
                    space=optuna_round.search_space(base, n_lanes, box, fixed), enqueued=given, base=base, fixed=fixed,
                    trials=opt.trials, batch=opt.batch, score=score)
            else:
                rng = np.random.default_rng([opt.seed, zlib.crc32(f"{loc}:{per}".encode())])
                first = candidates(base, n_lanes, rng, opt.trials, drivers=joint, hov=hov, ramps=ramps, lanes=lanes,
                                   box=opt.box, spacing=spacing and "idm_delta" not in fixed,
                                   behaviour="behaviour" in how["terms"])
                trials = score([c | fixed for c in first] + given)
                best = min(trials, key=lambda t: t.objective)
                trials += score([c | fixed for c in candidates(base, n_lanes, rng, opt.refine, around=best.params,
                                                               box=opt.box)])
            new = Round(trials=trials, **head)
            result["periods"][f"{loc}:{per}"] = merge_entry(result["periods"].get(f"{loc}:{per}"), new)
            _say_best(loc, per, result["periods"][f"{loc}:{per}"]["best"])
            write_results(result, out)
            if journal is not None:  # the round is in the results file now
                journal.unlink(missing_ok=True)


MACRO_KEYS = ("speed_kmh", "flow_vph", "density_vpkm")
"""The section figures ``--within`` holds a candidate to."""


def holds_within(runs: list[dict], within_pct: float) -> bool:
    """Whether every run's section speed, flow and density are within ``within_pct`` % of the real."""
    return all(abs(r["sim"][k] - r["real"][k]) <= within_pct / 100 * abs(r["real"][k]) for r in runs for k in MACRO_KEYS)


def _scored_with(location: str, period: str, terms: list[str], macro: Path, pairs: str | None,
                 behaviour: str | None = None) -> dict:
    """What a period's validation runs are scored against: the objective's terms and the contents
    of its real fields files and of the pairs file (their digests), so that runs scored against
    other files are not reused."""
    from gen.traffic.macro import macro_files
    from sumo_scenarios.keys import files_key

    def digest(files: list[Path]) -> str:
        return files_key(files, names=True)

    out = {"terms": list(terms), "macro_sha256": digest([Path(macro) / f for f in macro_files(location, period)]),
           "pairs_sha256": digest([Path(pairs)]) if pairs else None}
    if behaviour:  # only where scored, so earlier validations' records still match
        out["behaviour_sha256"] = digest([Path(behaviour)])
        rows = behaviour_rows(BEHAVIOUR_TARGETS[(location, period)])
        if rows:  # likewise only where not all its rows are measured
            out["behaviour_rows"] = rows
    return out


def _earlier_runs(entry: dict, n_rounds: int, minutes: float, scored: dict) -> dict[tuple[str, int], Trial]:
    """The runs of the entry's current validation (one of these same rounds, run length and
    network, scored the same way against the same files: ``scored``), by (candidate parameters,
    seed): the same run made again would give the same figures."""
    val = Validation.from_dict(entry["validation"]) if entry.get("validation") else None
    if not val or val.trials_of_rounds != n_rounds or val.minutes != minutes \
            or val.network != NETWORK_VERSION or val.scored_with != scored:
        return {}
    return {(json.dumps(c.params, sort_keys=True), int(sd)): r
            for c in val.candidates for sd, r in zip(val.seeds, c.runs)}


def _top(rounds: list[Round], k: int) -> list[tuple[Trial, Round]]:
    """The ``k`` best trials of the rounds (distinct parameters), each with its round."""
    seen, top = set(), []
    for t, rnd in sorted(((t, r) for r in rounds for t in r.trials), key=lambda tr: tr[0].objective):
        p = json.dumps(t.params, sort_keys=True)
        if p not in seen and len(top) < k:
            seen.add(p)
            top.append((t, rnd))
    return top


def _made_runs(t: Trial, rnd: Round, seeds: list[int], minutes: float,
               earlier: dict[tuple[str, int], Trial]) -> dict[int, Trial]:
    """The runs of candidate ``t`` on ``seeds`` made already: in its round's search (where it ran
    as long, on the current network), or in the validation this one replaces."""
    same = rnd.minutes == minutes and rnd.effective_scoring()["network"] == NETWORK_VERSION
    done = runs.runs_by_seed(t, rnd) if same else {}
    p = json.dumps(t.params, sort_keys=True)
    return {sd: done[sd] if sd in done else earlier[(p, sd)] for sd in seeds if sd in done or (p, sd) in earlier}


def _candidate(params: dict, by_seed: dict[int, Trial], seeds: list[int], within: float | None) -> Candidate:
    """A candidate from its run on every seed (with ``within``: whether it held the section figures)."""
    by = {str(sd): by_seed[sd].objective for sd in seeds}
    c = Candidate(params=params, runs=[by_seed[sd] for sd in seeds], objective_by_seed=by,
                  mean_objective=float(np.mean(list(by.values()))))
    if within is not None:
        c.within = holds_within([r.to_dict() for r in c.runs], within)
    return c


def _same_behaviour_rows(key: str, how: dict) -> None:
    """Refuse (``ValueError``) to validate a period's rounds whose behaviour term measured other
    real rows than its target measures now (:func:`gen.calibration.objective.behaviour_rows`):
    their trials were chosen by another objective, and their own runs would be taken as this one's."""
    loc, per = key.split(":")
    want = behaviour_rows(BEHAVIOUR_TARGETS[(loc, per)])
    if how.get("behaviour_rows") != want:
        raise ValueError(f"{key}: its rounds scored behaviour against the real rows {how.get('behaviour_rows') or 'all'}, "
                         f"its target now measures {want or 'all'}; search it again into a new results file")


def validate_period(pool: Executor, key: str, entry: dict, *, k: int, seeds: list[int], minutes: float, macro: Path,
                    pairs: Path | None, command: str, within: float | None = None,
                    subset: Path | None = None) -> Validation:
    """One period's :class:`Validation` (:func:`validate`), the runs not made yet run on ``pool``."""
    loc, per = key.split(":")
    rounds = entry_rounds(entry)
    terms = rounds[-1].effective_scoring()["terms"] or []
    scored_pairs = str(pairs) if "headways" in terms else None
    st = score_terms(loc, per, terms, pairs, subset)
    if st.behaviour is not None:
        _same_behaviour_rows(key, rounds[-1].effective_scoring())
    top = _top(rounds, k)
    scored = _scored_with(loc, per, terms, macro, scored_pairs, st.behaviour)
    earlier = _earlier_runs(entry, len(rounds), minutes, scored)
    made = [_made_runs(t, rnd, seeds, minutes, earlier) for t, rnd in top]
    jobs = [(i, sd) for i, by_seed in enumerate(made) for sd in seeds if sd not in by_seed]
    units = [runs.ScoreJob(loc, per, top[i][0].params, sd, minutes, str(macro), st) for i, sd in jobs]
    for (i, sd), res in zip(jobs, pool.map(runs.score, units)):
        made[i][sd] = res
    cands = [_candidate(t.params, by_seed, seeds, within) for (t, _), by_seed in zip(top, made)]
    held = ([c for c in cands if c.within] or cands) if within is not None else cands
    return Validation(seeds=seeds, minutes=minutes, command=command, trials_of_rounds=len(rounds), candidates=cands,
                      best=min(held, key=lambda c: c.mean_objective), network=NETWORK_VERSION, scored_with=scored,
                      within_pct=within)


def validate(result: dict, todo: list[str], *, k: int, seeds: list[int], minutes: float, macro: Path,
             pairs: Path | None, executor: ExecutorSpec, command: str, out: Path, within: float | None = None,
             subset: Path | None = None) -> None:
    """Near capacity one run is a noisy estimate (flow breaks down on some seeds and not on
    others): rerun each period's ``k`` best trials with every seed of ``seeds`` and keep the best
    mean. Each run is scored as the period's rounds were (with the pairs where they scored headways).
    With ``within`` (a percentage) the preset is the best mean among the candidates whose section
    speed, flow and density are within that share of the real on every seed, where one is (the
    best mean of all otherwise, and the record says none held). Runs the entry's current
    validation already made (same rounds, minutes and network) are taken from it, not made again,
    as are a search's own runs on a validation seed (same minutes and network)."""
    with Executor(executor) as pool:
        for key in todo:
            entry = result["periods"][key]
            val = validate_period(pool, key, entry, k=k, seeds=seeds, minutes=minutes, macro=macro, pairs=pairs,
                                  command=command, within=within, subset=subset)
            entry["validation"] = val.to_dict()
            best, note = val.best, ""
            if within is not None:
                n = sum(c.within for c in val.candidates)
                m = len(val.candidates)
                note = (f"; {n} of {m} candidates within {within:g} % on every seed" if n else
                        f"; none of {m} candidates within {within:g} % on every seed: the best mean of all")
            print(f"{key.replace(':', ' ')}: preset {best.params} mean objective {best.mean_objective:.3f} over seeds "
                  f"{seeds} ({', '.join(f'{v:.3f}' for v in best.objective_by_seed.values())}){note}", file=sys.stderr)
            write_results(result, out)


def driver_space(fitted: dict) -> dict:
    """Optuna distributions of the driver stage: :data:`DRIVER_SEARCH` around the fit (T as a
    factor of the fitted median, in seconds; T's log-spread; the median s0)."""
    from optuna.distributions import FloatDistribution

    lo, hi = DRIVER_SEARCH["tau_s_factor"]
    return {"tau_s": FloatDistribution(round(fitted["tau_s"] * lo, 3), round(fitted["tau_s"] * hi, 3)),
            "tau_sd": FloatDistribution(*DRIVER_SEARCH["tau_sd"]), "min_gap_m": FloatDistribution(*DRIVER_SEARCH["min_gap_m"])}


def _drivers_optuna(pool: Executor, loc: str, per: str, fitted: dict, *, trials: int, seed: int, minutes: float,
                    macro: Path, pairs: Path, command: str, out: Path, batch: int) -> tuple[list[Trial], dict, Path]:
    """The driver stage's trials on Optuna (the fit as it is enqueued first), its sampler record
    and its journal."""
    from sumo_scenarios.periods import resolve_period

    space = driver_space(fitted)
    identity = dict(stage="drivers", command=command, seed=seed, minutes=minutes, base_params=fitted,
                    network=NETWORK_VERSION, sampler=optuna_round.sampler_record(trials, batch, 1))
    journal = optuna_round.journal_path(out, loc, f"{per}-drivers")

    def score(cands: list[dict], on_trial=None) -> list[Trial]:
        return runs.score_candidates(pool, loc, per, cands, [seed], minutes, str(macro),
                                     runs.ScoreTerms(pairs=str(pairs)), on_trial=on_trial)

    scored = optuna_round.run_round(
        journal=journal, name=f"drivers:{loc}:{per}", identity=identity, seed=seed, space=space,
        enqueued=[dict(fitted)], base=resolve_period(loc, per, calibrated=False),
        fixed={k: v for k, v in fitted.items() if k not in space}, trials=trials, batch=batch, score=score)
    return scored, identity["sampler"], journal


def _say_drivers(loc: str, per: str, stage: DriverStage) -> None:
    best, hs, hr = stage.best, stage.best.sim_headways, stage.best.real_headways
    print(f"{loc} {per} drivers: objective {best.objective:.3f} (fit as it is: {stage.trials[0].objective:.3f}) "
          f"with T {best.params['tau_s']} s, spread {best.params.get('tau_sd')}, s0 {best.params.get('min_gap_m')}; "
          f"time headway p10/50/90 {hs['th_p10']:.2f}/{hs['th_p50']:.2f}/{hs['th_p90']:.2f} vs "
          f"{hr['th_p10']:.2f}/{hr['th_p50']:.2f}/{hr['th_p90']:.2f} s", file=sys.stderr)


def fit_drivers(result: dict, todo: list[tuple[str, str]], *, trials: int, seed: int, minutes: float, macro: Path,
                pairs: Path, executor: ExecutorSpec, command: str, out: Path, search: str = "optuna",
                batch: int = optuna_round.BATCH) -> None:
    """The driver stage: keep each period's fitted demand and bottleneck and search the drivers'
    time-headway distribution (median and log-spread) and median jam distance, scored with the
    headways against the real ``pairs``; kept beside the macroscopic fit in the entry's ``drivers``
    (a :class:`~gen.calibration.records.DriverStage`). The fit as it is comes first; then
    ``trials`` asked of Optuna's TPE, ``batch`` at a time (resumable from its journal, as a search
    round), or with ``search="random"`` seeded uniform draws
    (:func:`gen.calibration.search.driver_candidates`)."""
    with Executor(executor) as pool:
        for loc, per in todo:
            entry = result["periods"][f"{loc}:{per}"]
            fitted = preset_params(entry)
            if search == "optuna":
                scored, sampler, journal = _drivers_optuna(pool, loc, per, fitted, trials=trials, seed=seed,
                                                           minutes=minutes, macro=macro, pairs=pairs, command=command,
                                                           out=out, batch=batch)
            else:
                rng = np.random.default_rng([seed, zlib.crc32(f"drivers:{loc}:{per}".encode())])
                cands = [dict(fitted)] + driver_candidates(fitted, rng, trials)  # the fit as it is, first
                scored = pool.map(runs.score, [runs.ScoreJob(loc, per, c, seed, minutes, str(macro),
                                                             runs.ScoreTerms(pairs=str(pairs))) for c in cands])
                journal, sampler = None, None
            stage = DriverStage(base_params=fitted, best=min(scored, key=lambda t: t.objective), trials=scored,
                                minutes=minutes, seed=seed, search=DRIVER_SEARCH, command=command,
                                objective="objective() of the macroscopic fit + headway_error() against the pairs",
                                network=NETWORK_VERSION, sampler=sampler)
            entry["drivers"] = stage.to_dict()
            _say_drivers(loc, per, stage)
            write_results(result, out)
            if journal is not None:  # the stage's trials are in the results file now
                journal.unlink(missing_ok=True)
