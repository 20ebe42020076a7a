"""One calibration candidate run in SUMO and scored against the real fields, on one or several seeds.

:func:`score` is what a pool worker runs (one candidate on one seed: a :class:`ScoreJob` in, a
:class:`Trial` out);
:func:`score_candidates` runs every candidate on every seed and folds each candidate's runs into
one trial whose objective is their mean.
"""

from __future__ import annotations

import functools
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gen.calibration.objective import (aux_error, behaviour_error, block_error, headway_error, measure, objective,
                                       real_behaviour, scored_figures, spacing_error)
from gen.calibration.records import Round, Trial
from gen.traffic.macro import (AUX_LANES, CELL_M, block_speed_kmh, field_figures, fields, lane_shares, profile_kmh,
                              read_real_fields, table_figures)
from sumo_scenarios.periods import with_params


def simulate(location: str, settings, seed: int, minutes: float):
    """(table, seconds recorded, run statistics) of one run in a temporary directory."""
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.sites import get_site

    with tempfile.TemporaryDirectory() as td:
        sc = build_scenario(get_site(location), settings, seed, minutes, Path(td))
        table, stats = record(sc, progress=False)
    return table, minutes * 60.0, stats


@dataclass(frozen=True)
class ScoreTerms:
    """The objective's optional terms of a run (the macroscopic figures are always scored)."""

    pairs: str | None = None
    """Real car-following pairs: the headways scored against them
    (:func:`~gen.calibration.objective.headway_error`); None: not scored."""
    spacing: bool = False
    """Score the spacing-speed relation against ``pairs`` (:func:`~gen.calibration.objective.spacing_error`)."""
    blocks: bool = False
    """Score the upstream half's speed per 3 minutes (:func:`~gen.calibration.objective.block_error`)."""
    behaviour: str | None = None
    """The real trajectories the behaviour figures are scored against
    (:func:`~gen.calibration.objective.behaviour_error`): the pairs file (I-80 4:00-4:15) or the
    metric subset (US-101); None: not scored."""
    lateral: bool = False
    """Where the behaviour is scored against the subset (US-101): also its lateral
    constant-velocity RMSE at 5 s (:func:`~gen.calibration.objective.scored_figures`)."""


@dataclass(frozen=True)
class ScoreJob:
    """One calibration run to make and score (what a pool worker runs, :func:`score`)."""

    location: str
    period: str
    params: dict
    """The candidate's parameters, applied to the period's first settings."""
    seed: int
    """SUMO seed."""
    minutes: float
    """Recorded minutes after the warm-up."""
    macro: str
    """Folder of the real fields."""
    terms: ScoreTerms = ScoreTerms()
    """The optional terms."""


def score(job: ScoreJob) -> Trial:
    """One run of ``job`` scored: the period's first settings with the job's parameters applied,
    against the real fields in its ``macro`` folder, plus its optional :class:`ScoreTerms`."""
    from sumo_scenarios.periods import resolve_period

    location, period, params, terms = job.location, job.period, job.params, job.terms
    base = resolve_period(location, period, calibrated=False)
    settings = with_params(base, params)
    real_f = read_real_fields(job.macro, location, period)
    length = real_f.speed_mps.shape[0] * CELL_M
    t0 = time.perf_counter()
    table, dur, stats = simulate(location, settings, job.seed, job.minutes)
    sim = table_figures(table, length, dur)
    real = field_figures(real_f)
    sim_f = fields(table, length, dur)
    obj = objective(sim, real, profile_kmh(sim_f), profile_kmh(real_f))
    out = Trial(params=params, seed=job.seed, objective=obj, sim=sim, real=real, teleports=stats.teleports,
                collisions=stats.collisions, wall_s=time.perf_counter() - t0)
    if terms.blocks:
        sb, rb = block_speed_kmh(sim_f), block_speed_kmh(real_f)
        err = block_error(sb, rb)
        out.blocks = {"error": err, **{k: [float(v) if np.isfinite(v) else None for v in b]
                                       for k, b in (("sim", sb), ("real", rb))}}
        out.objective = obj = obj + err
    if location in AUX_LANES:
        sim_l, real_l = lane_shares(table, job.macro, location, period)
        out.aux_share = {"sim": float(sim_l[-1]), "real": float(real_l[-1])}
        out.lane_shares = {"sim": sim_l.tolist(), "real": real_l.tolist()}
        out.objective = obj = obj + aux_error(sim_l[-1], real_l[-1])
    if terms.pairs is not None:
        from gen.traffic.macro import table_headways

        hr, rc = _real_pairs(terms.pairs)
        hs = table_headways(table)
        out.macro_objective, out.objective = obj, obj + headway_error(hs, hr)
        out.sim_headways, out.real_headways = hs, hr
        if terms.spacing:
            from gen.traffic.spacing import table_curve

            sc = table_curve(table)
            err = spacing_error(sc, rc)
            out.spacing = {"error": err, "sim": sc.to_dict(), "real": rc.to_dict()}
            out.objective += err
    if terms.behaviour is not None:
        out.behaviour = behaviour_record(table, location, period, terms)
        out.objective += out.behaviour["error"]
    return out


def behaviour_record(table, location: str, period: str, terms: ScoreTerms) -> dict:
    """A run's behaviour term against the real trajectories of ``terms.behaviour``: ``{"error",
    "figures", "lost_share", "sim", "real"}`` (:attr:`gen.calibration.records.Trial.behaviour`),
    the figures the target scores (with ``terms.lateral``, the lateral error as well)."""
    real_b = real_behaviour(terms.behaviour, location, period)
    sb = measure(table, real_b.target)
    n_veh = table["vehicle_id"].nunique()
    lost = table.loc[table["flagged"], "vehicle_id"].nunique() / n_veh if n_veh else 0.0
    figures = scored_figures(real_b.target, terms.lateral)
    err = behaviour_error(sb, real_b.behaviour, figures, lost)
    return {"error": err, "figures": list(figures), "lost_share": lost, "sim": sb.to_dict(),
            "real": real_b.behaviour.to_dict()}


@functools.lru_cache(maxsize=2)
def _real_pairs(pairs: str) -> tuple:
    """(:func:`gen.traffic.macro.pairs_headways`, :func:`gen.traffic.spacing.pairs_curve`) of the pairs file,
    read once per worker process."""
    import pandas as pd

    from gen.traffic.macro import pairs_headways
    from gen.traffic.spacing import pairs_curve

    df = pd.read_parquet(pairs)
    return pairs_headways(df), pairs_curve(df)


def score_candidates(pool, location: str, period: str, cands: list[dict], seeds: list[int], minutes: float,
                     macro: str, terms: ScoreTerms = ScoreTerms(), on_trial=None) -> list[Trial]:
    """Trials of ``cands``, each run on every seed, on ``pool`` (anything with ``map``: an
    :class:`gen.executor.Executor`). With one seed a trial is :func:`score`'s result; with several
    its objective is the mean over the seeds (``objective_by_seed``), its ``sim`` figures the mean
    of the runs', and every run is kept in ``runs``. ``on_trial(i, trial)`` is called as each
    candidate's last run finishes (an executor's ``on_result``), so a caller can record it before
    the others are done. Every run is scored with ``terms``."""
    jobs = [ScoreJob(location, period, c, sd, minutes, macro, terms) for c in cands for sd in seeds]
    if on_trial is None:
        res = pool.map(score, jobs)
    else:
        got: dict[int, Trial] = {}

        def one(j: int, run: Trial) -> None:
            got[j] = run
            i = j // len(seeds)
            if all(k in got for k in range(i * len(seeds), (i + 1) * len(seeds))):
                on_trial(i, _fold(cands[i], [got[k] for k in range(i * len(seeds), (i + 1) * len(seeds))]))

        res = pool.map(score, jobs, on_result=one)
    return [_fold(c, res[i * len(seeds):(i + 1) * len(seeds)]) for i, c in enumerate(cands)]


def _fold(params: dict, runs: list[Trial]) -> Trial:
    """One candidate's trial from its runs (one run: the run itself)."""
    if len(runs) == 1:
        return runs[0]
    return Trial(params=params, objective=float(np.mean([r.objective for r in runs])),
                 objective_by_seed={str(r.seed): r.objective for r in runs},
                 sim={k: float(np.mean([r.sim[k] for r in runs])) for k in runs[0].sim},
                 real=runs[0].real, teleports=sum(r.teleports for r in runs),
                 collisions=sum(r.collisions for r in runs), wall_s=sum(r.wall_s for r in runs), runs=runs)


def runs_by_seed(trial: Trial, rnd: Round) -> dict[int, Trial]:
    """A trial's single-seed runs by seed (a one-seed trial is its own run)."""
    if trial.runs is not None:
        return {r.seed: r for r in trial.runs}
    return {rnd.seed: trial}
