"""One calibration candidate run in SUMO and scored against the real fields, on one or several seeds.

:func:`score` is what a pool worker runs (one candidate, one seed: a :class:`Trial`);
:func:`score_candidates` runs every candidate on every seed and folds each candidate's runs into
one trial whose objective is their mean.
"""

from __future__ import annotations

import functools
import tempfile
import time
from pathlib import Path

import numpy as np

from gen.calibration.objective import aux_error, block_error, headway_error, objective, spacing_error
from gen.calibration.records import Round, Trial
from gen.macro import (AUX_LANES, CELL_M, block_speed_kmh, field_figures, fields, lane_shares, profile_kmh,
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


def score(args) -> Trial:
    """One run of ``(location, period, params, seed, minutes, macro[, pairs[, spacing[, blocks]]])``
    scored: the period's first settings with ``params`` applied, against the real fields in
    ``macro`` (and, with ``pairs``, the real car-following pairs' headways; with ``spacing`` true,
    their spacing-speed relation too; with ``blocks`` true, the upstream half's speed per 3 minutes,
    :func:`~gen.calibration.objective.block_error`; ``pairs`` may be None)."""
    location, period, params, seed, minutes, macro, *rest = args
    pairs = rest[0] if rest else None
    spacing = bool(rest[1]) if len(rest) > 1 else False
    blocks = bool(rest[2]) if len(rest) > 2 else False
    from sumo_scenarios.periods import resolve_period

    base = resolve_period(location, period, calibrated=False)
    settings = with_params(base, params)
    real_f = read_real_fields(macro, location, period)
    length = real_f.speed_mps.shape[0] * CELL_M
    t0 = time.perf_counter()
    table, dur, stats = simulate(location, settings, seed, minutes)
    sim = table_figures(table, length, dur)
    real = field_figures(real_f)
    sim_f = fields(table, length, dur)
    obj = objective(sim, real, profile_kmh(sim_f), profile_kmh(real_f))
    out = Trial(params=params, seed=seed, objective=obj, sim=sim, real=real, teleports=stats.teleports,
                collisions=stats.collisions, wall_s=time.perf_counter() - t0)
    if blocks:
        sb, rb = block_speed_kmh(sim_f), block_speed_kmh(real_f)
        err = block_error(sb, rb)
        out.blocks = {"error": err, **{k: [float(v) if np.isfinite(v) else None for v in b]
                                       for k, b in (("sim", sb), ("real", rb))}}
        out.objective = obj = obj + err
    if location in AUX_LANES:
        sim_l, real_l = lane_shares(table, macro, location, period)
        out.aux_share = {"sim": float(sim_l[-1]), "real": float(real_l[-1])}
        out.lane_shares = {"sim": sim_l.tolist(), "real": real_l.tolist()}
        out.objective = obj = obj + aux_error(sim_l[-1], real_l[-1])
    if pairs is not None:
        from gen.macro import table_headways

        hr, rc = _real_pairs(pairs)
        hs = table_headways(table)
        out.macro_objective, out.objective = obj, obj + headway_error(hs, hr)
        out.sim_headways, out.real_headways = hs, hr
        if spacing:
            from gen.spacing import table_curve

            sc = table_curve(table)
            err = spacing_error(sc, rc)
            out.spacing = {"error": err, "sim": sc.to_dict(), "real": rc.to_dict()}
            out.objective += err
    return out


@functools.lru_cache(maxsize=2)
def _real_pairs(pairs: str) -> tuple:
    """(:func:`gen.macro.pairs_headways`, :func:`gen.spacing.pairs_curve`) of the pairs file,
    read once per worker process."""
    import pandas as pd

    from gen.macro import pairs_headways
    from gen.spacing import pairs_curve

    df = pd.read_parquet(pairs)
    return pairs_headways(df), pairs_curve(df)


def score_candidates(pool, location: str, period: str, cands: list[dict], seeds: list[int], minutes: float,
                     macro: str, pairs: str | None = None, on_trial=None, spacing: bool = False,
                     blocks: bool = False) -> list[Trial]:
    """Trials of ``cands``, each run on every seed, on ``pool`` (anything with ``map``: an
    :class:`gen.executor.Executor`). With one seed a trial is :func:`score`'s result; with several
    its objective is the mean over the seeds (``objective_by_seed``), its ``sim`` figures the mean
    of the runs', and every run is kept in ``runs``. ``on_trial(i, trial)`` is called as each
    candidate's last run finishes (an executor's ``on_result``), so a caller can record it before
    the others are done."""
    extra = score_extra(pairs, spacing, blocks)
    jobs = [(location, period, c, sd, minutes, macro) + extra for c in cands for sd in seeds]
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


def score_extra(pairs: str | None, spacing: bool, blocks: bool) -> tuple:
    """The optional tail of :func:`score`'s arguments: ``(pairs[, spacing[, blocks]])`` as short
    as it can be (none without pairs, spacing or blocks)."""
    if blocks:
        return (pairs, bool(spacing), True)
    return ((pairs, True) if spacing else (pairs,)) if pairs is not None else ()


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
