"""``calibrate``: fit each recorded period's settings to the real macroscopic fields, rerunnably.

    calibrate --macro DIR --out FILE [--periods i80:0400-0415,...] [--trials 12] [--refine 6] [--minutes 5]
              [--workers 2] [--from-presets]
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

For each period a seeded random search (plus the fits of the site's other periods as starting
points) over demand, on-ramp demand, the downstream bottleneck (lanes open, speed limit), the
drivers' median time headway, on I-80 the share of high-occupancy vehicles (lane 1 is an
HOV lane), on US-101 the off-ramp share and the autos' lane-change eagerness (LC2013 speed gain,
keep right, strategic), followed by a local refinement around the best, scores each candidate by
:func:`objective` (for US-101 plus :func:`aux_error`) against the real fields in ``DIR``
(``shared/ngsim/macro``). With ``--search-seeds`` each candidate runs on every seed given
and scores the mean (near capacity one run is a noisy estimate). With ``--pairs`` the period with
real car-following pairs (I-80 4:00-4:15) also scores :func:`headway_error` and the search draws
the drivers' time-headway spread and jam distance as well: the drivers are fitted jointly with
demand and bottleneck. ``--drivers-from`` holds a period's drivers at another period's fit (the
site's drivers fitted where pairs exist, carried to its other periods). Every trial and the
winner are written to the results file ``--out FILE`` (required; a rerun reads and extends it;
``--from-presets`` starts it from a copy of the installed presets' results). The presets
(``sumo_scenarios/calibrated.json``, which :mod:`sumo_scenarios.periods` loads) change only by the
separate step ``calibrate --install FILE``, which first checks that every entry of FILE makes a
preset and that FILE fits every period the presets fit.

Objectives are compared only within one scoring (network version, objective terms, seeds and
minutes, :func:`scoring`): a round scored another way moves the earlier rounds to
``superseded`` (:func:`merge_entry`).

The driver stage (``--drivers --pairs FILE``, I-80 4:00-4:15, the period the real car-following
pairs come from) keeps that period's fitted demand and bottleneck and searches the drivers'
time-headway distribution (median and log-spread) and median jam distance, scoring
:func:`objective` plus :func:`headway_error` against the pairs; its result is kept beside the
macroscopic fit and applied on top of it while that fit stays the best.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing as mp
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

from gen.args import (MAX_SIM_S, SEED_MAX, Parser, UsageError, guarded, integer, quiet_worker, real, recorded_periods, seed,
                      seed_list)
from gen.macro import AUX_LANES, CELL_M, field_figures, lane_shares, fields, profile_kmh, read_real_fields, table_figures
from gen.output import check_writable
from sumo_scenarios.build import NETWORK_VERSION
from sumo_scenarios.periods import CALIBRATED_FILE, FITTED_PARAMS, preset_params, with_params

CALIBRATED = CALIBRATED_FILE
"""The presets file ``calibrate --install`` writes (and nothing else does)."""


def objective(sim: dict, real: dict, sim_profile: np.ndarray, real_profile: np.ndarray) -> float:
    """Mean relative error of speed, flow and density, plus half the mean relative error of the
    10/50/90th cell-speed percentiles, plus half the relative RMS error of the speed profile."""
    main = np.mean([abs(sim[k] - real[k]) / real[k] for k in ("speed_kmh", "flow_vph", "density_vpkm")])
    pct = np.mean([abs(sim[k] - real[k]) / real[k] for k in ("p10_kmh", "p50_kmh", "p90_kmh")])
    n = min(len(sim_profile), len(real_profile))
    prof = np.sqrt(np.nanmean((sim_profile[:n] - real_profile[:n]) ** 2)) / np.nanmean(real_profile[:n])
    return float(main + 0.5 * pct + 0.5 * prof)


def aux_error(sim: float, real: float) -> float:
    """US-101: half the relative error of the share of time spent in the auxiliary and ramp lanes."""
    return 0.5 * abs(sim - real) / real


def headway_error(sim: dict, real: dict) -> float:
    """Mean relative error of the 10/50/90th percentiles of time headway and spacing (lanes 1-3)."""
    return float(np.mean([abs(sim[k] - real[k]) / real[k] for k in real]))


DRIVER_PERIODS = (("i80", "0400-0415"),)
"""Periods with real car-following pairs (``shared/ngsim/i80_0400-0415_carfollowing_pairs.parquet``)."""

DRIVER_SEARCH = {"tau_s_factor": (0.8, 1.2), "tau_sd": (0.15, 0.6), "min_gap_m": (1.0, 3.0)}
"""The driver stage's box: a factor of the fitted median T, T's log-spread, the median s0."""


def simulate(location: str, settings, seed: int, minutes: float):
    """(table, seconds recorded) of one run in a temporary directory."""
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.sites import get_site

    with tempfile.TemporaryDirectory() as td:
        sc = build_scenario(get_site(location), settings, seed, minutes, Path(td))
        table, stats = record(sc, progress=False)
    return table, minutes * 60.0, stats


def score(args) -> dict:
    location, period, params, seed, minutes, macro, *rest = args
    pairs = rest[0] if rest else None
    from sumo_scenarios.periods import resolve_period

    base = resolve_period(location, period, calibrated=False)
    settings = with_params(base, params)
    real_f = read_real_fields(macro, location, period)
    length = real_f.speed_mps.shape[0] * CELL_M
    t0 = time.perf_counter()
    table, dur, stats = simulate(location, settings, seed, minutes)
    sim = table_figures(table, length, dur)
    real = field_figures(real_f)
    sim_prof = profile_kmh(fields(table, length, dur))
    obj = objective(sim, real, sim_prof, profile_kmh(real_f))
    out = {"params": params, "seed": seed, "objective": obj, "sim": sim, "real": real, "teleports": stats.teleports,
           "collisions": stats.collisions, "wall_s": time.perf_counter() - t0}
    if location in AUX_LANES:
        sim_l, real_l = lane_shares(table, macro, location, period)
        out.update(aux_share={"sim": float(sim_l[-1]), "real": float(real_l[-1])},
                   lane_shares={"sim": sim_l.tolist(), "real": real_l.tolist()}, objective=obj + aux_error(sim_l[-1], real_l[-1]))
        obj = out["objective"]
    if pairs is not None:
        from gen.macro import table_headways

        hs, hr = table_headways(table), _real_headways(pairs)
        out.update(macro_objective=obj, objective=obj + headway_error(hs, hr), sim_headways=hs, real_headways=hr)
    return out


@functools.lru_cache(maxsize=2)
def _real_headways(pairs: str) -> dict[str, float]:
    """:func:`gen.macro.pairs_headways` of the pairs file, read once per worker process."""
    import pandas as pd

    from gen.macro import pairs_headways

    return pairs_headways(pd.read_parquet(pairs))


def driver_candidates(fitted: dict, rng: np.random.Generator, n: int) -> list[dict]:
    """Driver-stage trials: the fitted macroscopic parameters with T, its spread and s0 drawn."""
    out = []
    for _ in range(n):
        p = dict(fitted)
        p["tau_s"] = round(float(fitted["tau_s"] * rng.uniform(*DRIVER_SEARCH["tau_s_factor"])), 3)
        p["tau_sd"] = round(float(rng.uniform(*DRIVER_SEARCH["tau_sd"])), 3)
        p["min_gap_m"] = round(float(rng.uniform(*DRIVER_SEARCH["min_gap_m"])), 3)
        out.append(p)
    return out


SEARCH = {"main_vph_factor": (0.85, 1.35), "onramp_vph_factor": (0.3, 1.4), "bottleneck_speed_mps": (4.0, 28.0),
          "tau_s": (0.7, 2.0), "bottleneck_lanes_below_mainline": (0, 3)}
"""The random-search box: factors of the first settings' demands, absolute speed and headway."""

HOV_SEARCH = {"hov_share": (0.05, 0.35)}
"""Drawn as well on sites with an HOV lane (I-80 lane 1): the share of autos allowed in it."""

JOINT_DRIVERS = {"tau_sd": (0.15, 0.6), "min_gap_m": (1.0, 3.0)}
"""Drawn as well where the real pairs score the drivers (``--pairs``): T's log-spread, median s0."""

RAMP_SEARCH = {"offramp_share": (0.02, 0.15)}
"""Drawn as well on sites with an off-ramp (US-101): the share of the two right lanes' vehicles
that leave by it (with the on-ramp demand it sets how much traffic weaves through the auxiliary lane)."""

LANE_CHANGE_SEARCH = {"lc_speed_gain": (0.3, 1.5), "lc_keep_right": (0.1, 1.0), "lc_strategic": (0.5, 5.0)}
"""Drawn as well where the lanes' use is scored (US-101, :func:`aux_error`): LC2013's median
speed-gain eagerness, keep-right eagerness and strategic lookahead of the autos."""

PARAMS = FITTED_PARAMS
"""Every parameter a trial may set (:func:`sumo_scenarios.periods.with_params`)."""

BOX_KEYS = tuple(SEARCH) + tuple(JOINT_DRIVERS) + tuple(HOV_SEARCH) + tuple(RAMP_SEARCH) + tuple(LANE_CHANGE_SEARCH)
"""The ranges ``--box`` may replace."""

START_KEYS = ("main_vph", "onramp_vph", "bottleneck_lanes", "bottleneck_speed_mps", "tau_s")
"""What a ``--start`` candidate must set (the refinement perturbs them)."""


def search_box(drivers: bool = False, hov: bool = False, ramps: bool = False, lanes: bool = False,
               box: dict | None = None) -> dict:
    """A round's search box: :data:`SEARCH`, plus :data:`JOINT_DRIVERS` with ``drivers``,
    :data:`HOV_SEARCH` with ``hov``, :data:`RAMP_SEARCH` with ``ramps`` and
    :data:`LANE_CHANGE_SEARCH` with ``lanes``, with any range replaced by ``box``'s."""
    full = SEARCH | (JOINT_DRIVERS if drivers else {}) | (HOV_SEARCH if hov else {}) | (RAMP_SEARCH if ramps else {}) | (
        LANE_CHANGE_SEARCH if lanes else {})
    return full | {k: v for k, v in (box or {}).items() if k in full}


def candidates(base, n_lanes: int, rng: np.random.Generator, n: int, around: dict | None = None,
               drivers: bool = False, hov: bool = False, ramps: bool = False, lanes: bool = False,
               box: dict | None = None) -> list[dict]:
    """``n`` random draws from :func:`search_box` (of the same arguments), or, ``around`` a
    trial's parameters, ``n`` small perturbations of them."""
    search = search_box(drivers, hov, ramps, lanes, box)
    extra = {k: v for k, v in search.items() if k not in SEARCH}
    limits = search_box(True, True, True, True, box)
    limits = {k: v for k, v in limits.items() if k not in SEARCH}
    out = []
    for _ in range(n):
        if around is None:
            p = {"main_vph": base.main_vph * rng.uniform(*search["main_vph_factor"]),
                 "onramp_vph": base.onramp_vph * rng.uniform(*search["onramp_vph_factor"]),
                 "bottleneck_lanes": int(rng.integers(max(2, n_lanes - int(search["bottleneck_lanes_below_mainline"][1])), n_lanes + 1)),
                 "bottleneck_speed_mps": rng.uniform(*search["bottleneck_speed_mps"]), "tau_s": rng.uniform(*search["tau_s"])}
            p.update({k: rng.uniform(*lim) for k, lim in extra.items()})
        else:
            p = dict(around) | {"main_vph": around["main_vph"] * rng.uniform(0.95, 1.05), "onramp_vph": around["onramp_vph"] * rng.uniform(0.9, 1.1),
                 "bottleneck_lanes": around["bottleneck_lanes"],
                 "bottleneck_speed_mps": float(np.clip(around["bottleneck_speed_mps"] * rng.uniform(0.85, 1.15), 3, 29)),
                 "tau_s": float(np.clip(around["tau_s"] * rng.uniform(0.9, 1.1), 0.6, 2.2))}
            p.update({k: float(np.clip(around[k] * rng.uniform(0.9, 1.1), *lim)) for k, lim in limits.items() if around.get(k)})
        out.append({k: round(float(v), 3) if k != "bottleneck_lanes" else int(v) for k, v in p.items()})
    return out


def scoring(location: str, period: str, seeds: list[int], minutes: float, pairs) -> dict:
    """How a round's objectives are made: network version, objective terms, seeds and minutes.
    Objectives of two scorings are not comparable (another seed set alone moves a noisy mean)."""
    terms = ["macro"] + (["aux"] if location in AUX_LANES else []) + (
        ["headways"] if pairs is not None and (location, period) in DRIVER_PERIODS else [])
    return {"network": NETWORK_VERSION, "terms": terms, "seeds": list(seeds), "minutes": minutes}


def _round_scoring(r: dict) -> dict:
    """A round's :func:`scoring`; rounds from before it was recorded: what they did record."""
    return r.get("scoring") or {"network": r.get("network", 1), "terms": None, "seeds": [r.get("seed")], "minutes": r.get("minutes")}


def score_candidates(pool, location: str, period: str, cands: list[dict], seeds: list[int], minutes: float,
                     macro: str, pairs: str | None = None) -> list[dict]:
    """Trials of ``cands``, each run on every seed. With one seed a trial is :func:`score`'s
    result; with several its objective is the mean over the seeds (``objective_by_seed``), its
    ``sim`` figures the mean of the runs', and every run is kept in ``runs``."""
    extra = (pairs,) if pairs is not None else ()
    res = pool.map(score, [(location, period, c, sd, minutes, macro) + extra for c in cands for sd in seeds])
    out = []
    for i, c in enumerate(cands):
        runs = res[i * len(seeds):(i + 1) * len(seeds)]
        if len(runs) == 1:
            out.append(runs[0])
            continue
        out.append({"params": c, "objective": float(np.mean([r["objective"] for r in runs])),
                    "objective_by_seed": {str(r["seed"]): r["objective"] for r in runs},
                    "sim": {k: float(np.mean([r["sim"][k] for r in runs])) for k in runs[0]["sim"]},
                    "real": runs[0]["real"], "teleports": sum(r["teleports"] for r in runs),
                    "collisions": sum(r["collisions"] for r in runs), "wall_s": sum(r["wall_s"] for r in runs), "runs": runs})
    return out


def runs_by_seed(trial: dict, rnd: dict) -> dict[int, dict]:
    """A trial's single-seed runs by seed (a one-seed trial is its own run)."""
    if "runs" in trial:
        return {r["seed"]: r for r in trial["runs"]}
    return {rnd.get("seed"): trial}


def merge_entry(old: dict | None, new: dict) -> dict:
    """A rerun adds its trials to the earlier ones (each round keeps its command, seed and search
    box); the best trial of all rounds is the preset. Rounds scored another way (:func:`scoring`:
    another network version, objective terms, seed set or run length) move to ``superseded``:
    their objectives are not comparable with the new round's, and on another network version
    they describe traffic the current networks no longer make. A validation of the earlier rounds
    is stale once a round is added and moves to ``superseded_validation``."""
    rounds = (old.get("rounds") if old and "rounds" in old else ([{k: old[k] for k in old if k not in ("best", "trials")} | {"trials": old["trials"]}] if old else []))
    superseded = list(old.get("superseded", [])) if old else []
    how = _round_scoring(new)
    superseded += [r for r in rounds if _round_scoring(r) != how]
    rounds = [r for r in rounds if _round_scoring(r) == how]
    rounds = rounds + [{k: new[k] for k in new if k not in ("best", "trials")} | {"trials": new["trials"]}]
    trials = [t for r in rounds for t in r["trials"]]
    out = {**(old or {}), "best": min(trials, key=lambda r: r["objective"]), "rounds": rounds}
    out.pop("trials", None)
    if "validation" in out:
        out["superseded_validation"] = out.pop("validation")
    if superseded:
        out["superseded"] = superseded
    return out


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="calibrate", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="the results file (required unless --install): created, or read and extended where it exists; "
                        "never the shipped presets (see --install)")
    p.add_argument("--install", type=Path, default=None, metavar="FILE",
                   help="instead: check a results file and make it the presets (sumo_scenarios/calibrated.json); "
                        "it must hold a fit of every period the presets fit")
    p.add_argument("--from-presets", action="store_true",
                   help="start a new --out FILE from a copy of the installed presets' results, so a round, "
                        "--validate or --drivers builds on the shipped fits (default: start empty)")
    p.add_argument("--macro", type=Path, default=None, metavar="DIR",
                   help="folder of the NGSIM_*_Data.txt.gz fields (required unless --install)")
    p.add_argument("--periods", type=recorded_periods, default=None, metavar="LOC:PERIOD,...",
                   help="comma-separated recorded periods, e.g. i80:0400-0415 (default: all six; "
                        "--drivers: i80:0400-0415; --validate: every period in --out)")
    p.add_argument("--trials", type=integer(0), default=12, help="random draws per period, >= 0 (default %(default)s)")
    p.add_argument("--refine", type=integer(0), default=6,
                   help="perturbations of the best draw per period, >= 0 (default %(default)s)")
    p.add_argument("--minutes", type=real(0, MAX_SIM_S / 60, above=True), default=5.0,
                   help="simulated minutes per run, > 0 and at most 1440 (default %(default)g)")
    p.add_argument("--seed", type=seed, default=0, help=f"search and SUMO seed, 0 to {SEED_MAX} (default %(default)s)")
    p.add_argument("--workers", type=integer(1), default=2, help="parallel simulation processes (default %(default)s)")
    p.add_argument("--drivers", action="store_true", help="instead: run the driver stage (needs --pairs) (default: off)")
    p.add_argument("--validate", type=integer(0), default=0, metavar="K",
                   help="instead: rerun each period's K best trials with every --seeds seed; the best mean is the preset "
                        "(default 0: off)")
    p.add_argument("--seeds", type=seed_list, default="0,1,2", metavar="S,...",
                   help="seeds of --validate, comma-separated (default %(default)s)")
    p.add_argument("--fix", default="", metavar="K=V,...",
                   help="hold parameters at these values in the search, e.g. bottleneck_lanes=6 (default: none)")
    p.add_argument("--drivers-from", default=None, metavar="LOC:PERIOD",
                   help="hold the drivers (tau_s, tau_sd, min_gap_m) at that period's preset in --out (default: drawn)")
    p.add_argument("--search-seeds", type=seed_list, default=None, metavar="S,...",
                   help="run each candidate on these seeds and score the mean (default: --seed alone)")
    p.add_argument("--lane-change", action="store_true",
                   help="draw the LC2013 eagerness (speed gain, keep right, strategic) on every site, not only where "
                        "lane use is scored (default: off)")
    p.add_argument("--box", default="", metavar="K=LO:HI,...",
                   help="replace these ranges of the search box, keys of the round's recorded 'search' (default: none)")
    p.add_argument("--start", action="append", default=[], metavar="K=V,...",
                   help="a starting candidate scored beside the random draws (repeatable); it must set "
                        "main_vph, onramp_vph, bottleneck_lanes, bottleneck_speed_mps and tau_s (default: none)")
    p.add_argument("--pairs", type=Path, default=None, metavar="FILE",
                   help="the real I-80 car-following pairs parquet (the driver stage; in a search: fit drivers jointly) "
                        "(default: none)")
    return p


def key_values(text: str, flag: str) -> dict:
    """``K=V,...`` of ``flag``: parameters of :data:`PARAMS` (``--fix``, ``--start``) or, for
    ``--box``, ranges ``K=LO:HI`` of :data:`BOX_KEYS`; finite numbers only."""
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
        if k == "bottleneck_lanes" and flag != "--box" and out[k] < 1:
            raise UsageError(f"{flag} {kv!r}: bottleneck_lanes must be >= 1")
    return out


def read_results(path: Path, flag: str = "--out") -> dict:
    """A results file: a JSON object whose ``periods`` maps ``location:period`` to entries."""
    try:
        result = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{flag} {path}: not a readable calibrate results file ({e})") from None
    if not isinstance(result, dict) or not isinstance(result.get("periods"), dict):
        raise ValueError(f"{flag} {path}: not a calibrate results file (no 'periods' object)")
    return result


def check_results(result: dict, path: Path) -> None:
    """``ValueError`` unless every entry of a results file makes a preset: a known period, a
    best trial, rounds, and fitted parameters of :data:`PARAMS` with finite values that
    :func:`sumo_scenarios.periods.with_params` applies."""
    from sumo_scenarios.periods import FIRST_SETTINGS, fitted_params

    if not result["periods"]:
        raise ValueError(f"{path}: holds no fitted period")
    for key, entry in result["periods"].items():
        loc, _, per = key.partition(":")
        if (loc, per) not in FIRST_SETTINGS:
            raise ValueError(f"{path}: {key!r} is not a recorded period LOCATION:PERIOD")
        try:
            if not isinstance(entry.get("rounds"), list):
                raise ValueError("no rounds")
            params = fitted_params(entry)
            bad = [k for k in params if k not in PARAMS]
            if bad:
                raise ValueError(f"unknown parameter(s) {bad}")
            nonfinite = [k for k, v in params.items() if not (isinstance(v, (int, float)) and math.isfinite(v))]
            if nonfinite:
                raise ValueError(f"parameter(s) {nonfinite} are not finite numbers")
            s = with_params(FIRST_SETTINGS[(loc, per)], params)
            if not (s.main_vph > 0 and s.onramp_vph >= 0 and s.bottleneck_lanes >= 1 and s.bottleneck_speed_mps > 0
                    and s.drivers.tau_s[0] > 0):
                raise ValueError(f"parameters out of range: {params}")
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: entry {key!r} does not make a preset ({e})") from None


def install(path: Path) -> int:
    """Check a results file (:func:`check_results`) and write it over the presets
    (:data:`CALIBRATED`), whole or not at all."""
    result = read_results(path, "--install")
    check_results(result, path)
    if CALIBRATED.exists():
        missing = sorted(set(read_results(CALIBRATED, "presets")["periods"]) - set(result["periods"]))
        if missing:
            raise ValueError(f"--install {path}: lacks fits of {', '.join(missing)} that the presets have; "
                             f"start a calibration from the presets with --from-presets")
    _write(result, CALIBRATED)
    print(f"calibrate: installed {path} as the presets ({CALIBRATED}): {', '.join(sorted(result['periods']))}",
          file=sys.stderr)
    return 0


def _check_paths(a) -> None:
    """``--out``, ``--macro`` and ``--pairs`` usable, before any run."""
    from gen.macro import pairs_headways

    if a.out is None:
        raise UsageError("--out FILE is required: the results file to write (e.g. runs/calibration/calibrated.json); "
                         "calibrate never writes the presets itself: make a result the presets with --install FILE")
    if a.out.resolve() == CALIBRATED.resolve():
        raise UsageError(f"--out {a.out}: is the presets file; write the results elsewhere and install them with "
                         f"calibrate --install FILE")
    check_writable(a.out, file=True)
    if a.from_presets and a.out.exists():
        raise UsageError(f"--from-presets: --out {a.out} exists; it starts a new results file only")
    if a.macro is None:
        raise UsageError("--macro DIR is required: the folder of the real NGSIM_*_Data.txt.gz fields")
    if not a.macro.is_dir():
        raise UsageError(f"--macro {a.macro}: not a folder")
    if a.pairs is not None:
        if not a.pairs.is_file():
            raise UsageError(f"--pairs {a.pairs}: not a file")
        import pandas as pd

        try:
            pairs_headways(pd.read_parquet(a.pairs))
        except (OSError, ValueError, KeyError) as e:
            raise UsageError(f"--pairs {a.pairs}: not a car-following pairs parquet ({type(e).__name__}: {e})") from None


def _check_macro(macro: Path, periods) -> None:
    from gen.macro import macro_files

    for loc, per in periods:
        missing = [f for f in macro_files(loc, per) if not (macro / f).is_file()]
        if missing:
            raise UsageError(f"--macro {macro}: lacks {', '.join(missing)} ({loc}:{per})")


def _main(argv: list[str] | None) -> int:
    a = build_parser().parse_args(argv)
    if a.install is not None:
        if a.out is not None or a.macro is not None or a.from_presets:
            raise UsageError("--install FILE takes no --out, --macro or --from-presets: it only installs FILE")
        return install(a.install)
    _check_paths(a)
    if a.out.exists():
        result = read_results(a.out)
    elif a.from_presets:
        result = read_results(CALIBRATED, "presets")
    else:
        result = {"periods": {}}
    command = "calibrate " + " ".join(argv if argv is not None else sys.argv[1:])
    if a.drivers:
        if a.pairs is None:
            raise UsageError("--drivers needs --pairs FILE")
        todo = list(DRIVER_PERIODS) if a.periods is None else a.periods
        for loc, per in todo:
            if f"{loc}:{per}" not in result["periods"]:
                raise UsageError(f"--drivers: {loc}:{per} has no macroscopic fit in {a.out} to start from")
        _check_macro(a.macro, todo)
        return _driver_stage(a, result, todo, command)
    if a.validate:
        todo = list(result["periods"]) if a.periods is None else [f"{loc}:{per}" for loc, per in a.periods]
        if not todo:
            raise UsageError(f"--validate: {a.out} holds no fitted period")
        for key in todo:
            entry = result["periods"].get(key)
            if entry is None or not entry.get("rounds"):
                raise UsageError(f"--validate: {key} has no rounds in {a.out}")
            if "headways" in (_round_scoring(entry["rounds"][-1])["terms"] or []) and a.pairs is None:
                raise UsageError(f"--validate: {key}'s rounds scored headways: --validate needs --pairs FILE")
        _check_macro(a.macro, [tuple(k.split(":")) for k in todo])
        return _validate(a, result, todo, command)
    from gen.macro import REAL_FILES
    from sumo_scenarios.periods import fitted_params, resolve_period
    from sumo_scenarios.sites import get_site

    seeds = a.search_seeds or [a.seed]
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
        fixed.update({k: fitted[k] for k in ("tau_s", "tau_sd", "min_gap_m") if k in fitted})
    _check_macro(a.macro, todo)
    result["objective"] = " ".join(f.__doc__.strip().replace("\n    ", " ") for f in (objective, aux_error, headway_error))
    result["command"] = command
    ctx = mp.get_context("spawn")
    with ctx.Pool(a.workers, initializer=quiet_worker) as pool:
        for loc, per in todo:
            base = resolve_period(loc, per, calibrated=False)
            n_lanes = len(get_site(loc).main_lanes)
            how = scoring(loc, per, seeds, a.minutes, a.pairs)
            pairs = str(a.pairs) if "headways" in how["terms"] else None
            joint = pairs is not None and not {"tau_sd", "min_gap_m"} & fixed.keys()
            hov = get_site(loc).hov_lane is not None and "hov_share" not in fixed
            ramps = any(r.kind == "off" for r in get_site(loc).ramps) and "offramp_share" not in fixed
            lanes = (loc in AUX_LANES or a.lane_change) and not set(LANE_CHANGE_SEARCH) & fixed.keys()
            rng = np.random.default_rng([a.seed, zlib.crc32(f"{loc}:{per}".encode())])
            first = candidates(base, n_lanes, rng, a.trials, drivers=joint, hov=hov, ramps=ramps, lanes=lanes, box=box)
            first += [dict(st) for st in starts]
            # the fits of the site's other periods are starting points too (traffic of neighbouring
            # quarter-hours is alike, and a sparse random search can miss the narrow band between them)
            first += [fitted_params(e) for k, e in sorted(result["periods"].items())
                      if k.startswith(f"{loc}:") and k != f"{loc}:{per}" and e["rounds"][-1].get("network") == NETWORK_VERSION]
            first = [c | fixed for c in first]
            trials = score_candidates(pool, loc, per, first, seeds, a.minutes, str(a.macro), pairs)
            best = min(trials, key=lambda r: r["objective"])
            near = [c | fixed for c in candidates(base, n_lanes, rng, a.refine, around=best["params"], box=box)]
            trials += score_candidates(pool, loc, per, near, seeds, a.minutes, str(a.macro), pairs)
            best = min(trials, key=lambda r: r["objective"])
            new = {"best": best, "trials": trials, "minutes": a.minutes, "seed": a.seed, "seeds": seeds,
                   "search": {k: list(v) for k, v in search_box(joint, hov, ramps, lanes, box).items()},
                   "starts": starts, "command": result["command"],
                   "network": NETWORK_VERSION, "fixed": fixed, "scoring": how}
            result["periods"][f"{loc}:{per}"] = merge_entry(result["periods"].get(f"{loc}:{per}"), new)
            best = result["periods"][f"{loc}:{per}"]["best"]
            print(f"{loc} {per}: objective {best['objective']:.3f} with {best['params']} "
                  f"(speed {best['sim']['speed_kmh']:.1f} vs {best['real']['speed_kmh']:.1f} km/h, "
                  f"flow {best['sim']['flow_vph']:.0f} vs {best['real']['flow_vph']:.0f} veh/h, "
                  f"density {best['sim']['density_vpkm']:.0f} vs {best['real']['density_vpkm']:.0f} veh/km)", file=sys.stderr)
            _write(result, a.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    return guarded("calibrate", lambda: _main(argv), (RuntimeError,))


def _write(result: dict, path: Path) -> None:
    """The results file, whole or not at all (written under a temporary name, then renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _validate(a, result: dict, todo: list[str], command: str) -> int:
    """Near capacity one run is a noisy estimate (flow breaks down on some seeds and not on
    others): rerun each period's best trials with several seeds and keep the best mean. Each
    run is scored as the period's rounds were (with the pairs where they scored headways)."""
    seeds = a.seeds
    ctx = mp.get_context("spawn")
    with ctx.Pool(a.workers, initializer=quiet_worker) as pool:
        for key in todo:
            loc, per = key.split(":")
            entry = result["periods"][key]
            pairs = None
            if "headways" in (_round_scoring(entry["rounds"][-1])["terms"] or []):
                pairs = str(a.pairs)
            seen, top = set(), []
            for r in sorted(((t, r) for r in entry["rounds"] for t in r["trials"]), key=lambda tr: tr[0]["objective"]):
                k = json.dumps(r[0]["params"], sort_keys=True)
                if k not in seen and len(top) < a.validate:
                    seen.add(k)
                    top.append(r)
            jobs, cands = [], []
            for t, rnd in top:
                runs, done = {}, runs_by_seed(t, rnd) if rnd.get("minutes") == a.minutes else {}
                for sd in seeds:
                    if sd in done:
                        runs[sd] = done[sd]  # this seed's run was made in the search
                    else:
                        jobs.append((len(cands), sd, (loc, per, t["params"], sd, a.minutes, str(a.macro))
                                     + ((pairs,) if pairs else ())))
                cands.append({"params": t["params"], "runs": runs})
            for (i, sd, _), res in zip(jobs, pool.map(score, [j[2] for j in jobs])):
                cands[i]["runs"][sd] = res
            for c in cands:
                c["objective_by_seed"] = {str(sd): c["runs"][sd]["objective"] for sd in seeds}
                c["mean_objective"] = float(np.mean(list(c["objective_by_seed"].values())))
                c["runs"] = [c["runs"][sd] for sd in seeds]
            best = min(cands, key=lambda c: c["mean_objective"])
            entry["validation"] = dict(seeds=seeds, minutes=a.minutes, command=command, network=NETWORK_VERSION,
                                       trials_of_rounds=len(entry["rounds"]), candidates=cands, best=best)
            print(f"{loc} {per}: preset {best['params']} mean objective {best['mean_objective']:.3f} over seeds "
                  f"{seeds} ({', '.join(f'{v:.3f}' for v in best['objective_by_seed'].values())})", file=sys.stderr)
            _write(result, a.out)
    return 0


def _driver_stage(a, result: dict, todo: list[tuple[str, str]], command: str) -> int:
    ctx = mp.get_context("spawn")
    with ctx.Pool(a.workers, initializer=quiet_worker) as pool:
        for loc, per in todo:
            entry = result["periods"][f"{loc}:{per}"]
            fitted = preset_params(entry)
            rng = np.random.default_rng([a.seed, zlib.crc32(f"drivers:{loc}:{per}".encode())])
            cands = [dict(fitted)] + driver_candidates(fitted, rng, a.trials)  # the fit as it is, first
            trials = pool.map(score, [(loc, per, c, a.seed, a.minutes, str(a.macro), str(a.pairs)) for c in cands])
            best = min(trials, key=lambda r: r["objective"])
            entry["drivers"] = dict(base_params=fitted, best=best, trials=trials, minutes=a.minutes, seed=a.seed,
                                    search=DRIVER_SEARCH, command=command, network=NETWORK_VERSION,
                                    objective="objective() of the macroscopic fit + headway_error() against the pairs")
            hs, hr = best["sim_headways"], best["real_headways"]
            print(f"{loc} {per} drivers: objective {best['objective']:.3f} (fit as it is: {trials[0]['objective']:.3f}) "
                  f"with T {best['params']['tau_s']} s, spread {best['params'].get('tau_sd')}, s0 {best['params'].get('min_gap_m')}; "
                  f"time headway p10/50/90 {hs['th_p10']:.2f}/{hs['th_p50']:.2f}/{hs['th_p90']:.2f} vs "
                  f"{hr['th_p10']:.2f}/{hr['th_p50']:.2f}/{hr['th_p90']:.2f} s", file=sys.stderr)
            _write(result, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
