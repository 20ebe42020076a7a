"""The calibration objective: how far one run's macroscopic figures are from the real period's.

Every term is a relative error, so the terms add without units. Objectives are compared only
within one scoring (:func:`scoring`: network version, terms, seeds and minutes).
:func:`spacing_error` scores the spacing-speed relation (:mod:`gen.traffic.spacing`) against the real
car-following pairs; a round adds it with ``--spacing`` (the term ``spacing`` of its scoring).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from gen.traffic.macro import AUX_LANES
from sumo_scenarios.build import NETWORK_VERSION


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


def spacing_error(sim, real) -> float:
    """Mean relative error over the speed bins (2-5, 5-8, 8-12, 12-20 m/s) of the median
    spacing, plus half the mean relative error of its 10th and 90th percentiles (lanes 1-3, car
    following as in the real pairs); a bin with no simulated sample counts as an error of 1."""
    def rel(k):
        a, b = np.asarray(getattr(sim, k), np.float64), np.asarray(getattr(real, k), np.float64)
        e = np.where(np.isfinite(a), np.abs(a - b) / b, 1.0)
        return float(np.mean(e[np.isfinite(b)]))

    return rel("spacing_p50_m") + 0.5 * 0.5 * (rel("spacing_p10_m") + rel("spacing_p90_m"))


def block_error(sim_blocks, real_blocks) -> float:
    """Half the relative RMS error of the upstream half's mean speed per 3-minute block
    (:func:`gen.traffic.macro.block_speed_kmh`) against the real, over the blocks both sample: how the
    section moves through the quarter-hour, which the means and the along-section profile do not
    see (a queue that reaches upstream only late). No block sampled on both sides counts 0.5."""
    a, b = np.asarray(sim_blocks, np.float64), np.asarray(real_blocks, np.float64)
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return 0.5
    return float(0.5 * np.sqrt(np.mean((a[ok] - b[ok]) ** 2)) / np.mean(b[ok]))


@dataclass(frozen=True)
class BehaviourTarget:
    """What a period's behaviour term compares (:func:`behaviour_error`), and how both sides are
    prepared (:func:`measured_rows`): the same selection and smoothing for the simulated rows as
    for the real."""

    material: str
    """Which real file holds the period's trajectories: ``pairs`` (the I-80 car-following pairs,
    smoothed by their publisher) or ``subset`` (the US-101 metric subset, raw)."""
    lanes: tuple[int, ...]
    """The lanes measured on both sides."""
    figures: tuple[str, ...]
    """The :data:`gen.traffic.behaviour.FIGURES` scored."""
    real_periods: tuple[str, ...]
    """The real file's periods measured (pooled where one period holds too few vehicles)."""
    following: bool = False
    """Measure only car following as the pairs hold it (:func:`gen.traffic.spacing.following_rows`: one
    leader in one lane for at least 30 s, time headway below 5 s), on both sides."""
    smooth_s: float | None = None
    """Positions smoothed over this window on both sides before measuring
    (:func:`gen.ngsim.smooth.smooth_positions`: the subset's tracking noise is not behaviour), s."""
    measured_share: float = 1.0
    """Share of each real period's time measured, from its start (:func:`measured_real_rows`): below
    1 the rest is held out, because a study tests on it."""


MEASURED_GUARD_S = 8.0
"""Seconds left out before a held-out share of a real period's time begins (one whole window: a
study's test window reaches 3 s back from its current frame)."""


def measured_real_rows(table, share: float, guard_s: float = MEASURED_GUARD_S):
    """The rows of a real ``table`` whose time is in the first ``share`` of their period's time
    (each (location, period) on its own, the span of its rows' frames) less ``guard_s``; all rows
    where ``share`` is 1. The studies test a real target period on the windows whose current frame
    is in the last half of their span (:data:`study.catalogue.TEST_FRACTION`), so a behaviour target
    measured on the first half less one window shares no frame with them (tests/test_calibration.py
    checks it on the US-101 subset)."""
    if share >= 1.0:
        return table
    from gen.table import FRAME_DT_S

    keep = np.zeros(len(table), bool)
    frame = table["frame"].to_numpy(np.int64)
    groups = table.groupby(["location", "period"], observed=True).indices
    for idx in groups.values():
        f0, f1 = frame[idx].min(), frame[idx].max()
        cut = f0 + share * (f1 - f0) - guard_s / FRAME_DT_S
        keep[idx] = frame[idx] < cut
    return table[keep]


US101_MEASURED_SHARE = 0.5
"""The US-101 behaviour targets measure the first half of each period's time: the sim-to-real study
tests on the last half of the real 7:50-8:05 (:data:`study.catalogue.TEST_FRACTION`'s target share,
which a test holds equal to it)."""


SUBSET_SMOOTH_S = 1.0
"""The US-101 subset's positions, and the simulated ones they are compared with, are smoothed
over this window before their behaviour is measured, s."""

US101_PERIODS = ("0750-0805", "0805-0820", "0820-0835")
_US101_FIGURES = ("cv_lon_rmse_5s", "dv_5s_sd_mps", "lane_changes_per_vkm", "lateral_dev_sd_m")
BEHAVIOUR_TARGETS: dict[tuple[str, str], BehaviourTarget] = {
    ("i80", "0400-0415"): BehaviourTarget("pairs", (1, 2, 3), ("cv_lon_rmse_5s", "dv_1s_sd_mps", "dv_5s_sd_mps",
                                                                "lateral_dev_sd_m"), ("0400-0415",), following=True),
    ("us101", "0750-0805"): BehaviourTarget("subset", (1, 2, 3, 4, 5), _US101_FIGURES, ("0750-0805",),
                                            smooth_s=SUBSET_SMOOTH_S, measured_share=US101_MEASURED_SHARE),
    ("us101", "0805-0820"): BehaviourTarget("subset", (1, 2, 3, 4, 5), _US101_FIGURES, US101_PERIODS,
                                            smooth_s=SUBSET_SMOOTH_S, measured_share=US101_MEASURED_SHARE),
    ("us101", "0820-0835"): BehaviourTarget("subset", (1, 2, 3, 4, 5), _US101_FIGURES, US101_PERIODS,
                                            smooth_s=SUBSET_SMOOTH_S, measured_share=US101_MEASURED_SHARE),
}
"""The periods with real trajectories and what their behaviour term scores. I-80 4:00-4:15, lanes
1-3: car following against the pairs (which hold no lane changes). US-101, lanes 1-5, against the
subset: 7:50-8:05 against its own 239 vehicles; 8:05-8:20 and 8:20-8:35 (51 and 10 vehicles)
against the three periods' 300 pooled. The lateral constant-velocity error is reported, and
scored only with the term ``lateral`` (:func:`scored_figures`): on raw positions it is dominated by
the noise of a 0.2 s lateral velocity (on the subset's windows without a lane change, 0.90 m
against 0.44 m for no lateral motion at all), so it is scored on the positions smoothed as the
target says. I-80 5:00-5:30 has no real trajectories offline."""


LATERAL_FIGURE = "cv_lat_rmse_5s"
"""The figure the term ``lateral`` adds to the US-101 periods' behaviour term: the lateral
constant-velocity RMSE at 5 s of the positions smoothed over :data:`SUBSET_SMOOTH_S` (on the raw
subset the 0.2 s lateral velocity is mostly tracking noise; smoothed, lane changes and drift
dominate it)."""


def scored_figures(target: BehaviourTarget, lateral: bool = False) -> tuple[str, ...]:
    """The figures a behaviour term scores: the target's, plus :data:`LATERAL_FIGURE` where
    ``lateral`` and the target's positions are smoothed (the US-101 subset)."""
    if lateral and target.smooth_s is not None and LATERAL_FIGURE not in target.figures:
        return (*target.figures, LATERAL_FIGURE)
    return target.figures


def measured_rows(table, target: BehaviourTarget):
    """The rows of ``table`` a target measures, selected and smoothed as it says (either side)."""
    from gen.table import conform

    if target.following:
        from gen.traffic.spacing import following_rows

        table = conform(table.loc[following_rows(table, lanes=target.lanes).index])
    if target.smooth_s is not None:
        from gen.ngsim.smooth import smooth_positions

        table, _ = smooth_positions(table, target.smooth_s)
    return table


def measure(table, target: BehaviourTarget):
    """The :class:`gen.traffic.behaviour.Behaviour` of ``table`` as ``target`` measures it."""
    from gen.traffic.behaviour import behaviour

    return behaviour(measured_rows(table, target), lanes=target.lanes)


def behaviour_error(sim, real, figures, lost_share: float = 0.0) -> float:
    """Mean relative error of the behaviour ``figures`` (:func:`gen.traffic.behaviour.figure`) of ``sim``
    against ``real`` (both :class:`gen.traffic.behaviour.Behaviour`), a figure the run did not sample
    counting as an error of 1; plus ``lost_share``, the share of the run's vehicles that
    teleported or collided (left out of the figures: a run may not shed its hardest drivers)."""
    from gen.traffic.behaviour import figure

    errs = []
    for name in figures:
        a, b = figure(sim, name), figure(real, name)
        errs.append(abs(a - b) / b if np.isfinite(a) else 1.0)
    return float(np.mean(errs)) + float(lost_share)


@dataclass(frozen=True)
class RealBehaviour:
    """A period's real behaviour and the target it was measured for."""

    behaviour: object
    """The real :class:`gen.traffic.behaviour.Behaviour`."""
    target: BehaviourTarget


@functools.lru_cache(maxsize=4)
def real_behaviour(path: str, location: str, period: str) -> RealBehaviour:
    """The real behaviour of a period (:data:`BEHAVIOUR_TARGETS`) from its file ``path``, read
    once per process; ``ValueError`` for a period without real trajectories."""
    import pandas as pd

    target = BEHAVIOUR_TARGETS.get((location, period))
    if target is None:
        raise ValueError(f"{location} {period}: no real trajectories to score behaviour against")
    if target.material == "pairs":
        from gen.ngsim.pairs import pairs_table

        table = pairs_table(pd.read_parquet(path), location, period)
    else:
        from gen.ngsim.read import read_metric_subset

        sub, _ = read_metric_subset(path, location)  # every period, told apart by the file
        table = measured_real_rows(sub[sub["period"].isin(target.real_periods).to_numpy()], target.measured_share)
    return RealBehaviour(measure(table, target), target)


def describe() -> str:
    """The objective in words (the three terms' docstrings), as a results file records it."""
    return " ".join(f.__doc__.strip().replace("\n    ", " ") for f in (objective, aux_error, headway_error))


DRIVER_PERIODS = (("i80", "0400-0415"),)
"""Periods with real car-following pairs (``shared/ngsim/i80_0400-0415_carfollowing_pairs.parquet``)."""


def behaviour_material(location: str, period: str, pairs, subset):
    """The real file a period's behaviour is scored against (:data:`BEHAVIOUR_TARGETS`): the pairs
    or the subset where given, None where the period has none or it was not given."""
    target = BEHAVIOUR_TARGETS.get((location, period))
    if target is None:
        return None
    return pairs if target.material == "pairs" else subset


def scoring(location: str, period: str, seeds: list[int], minutes: float, pairs, spacing: bool = False,
            blocks: bool = False, behaviour: bool = False, subset=None, lateral: bool = False) -> dict:
    """How a round's objectives are made: network version, objective terms, seeds and minutes.
    Objectives of two scorings are not comparable (another seed set alone moves a noisy mean).
    With ``spacing`` the period with pairs adds :func:`spacing_error` (term ``spacing``); with
    ``blocks`` every period adds :func:`block_error` (term ``blocks``); with ``behaviour`` a period
    whose real trajectories are given (``pairs`` or ``subset``, :func:`behaviour_material`) adds
    :func:`behaviour_error` (term ``behaviour``), and with ``lateral`` as well the US-101 periods'
    behaviour term scores :data:`LATERAL_FIGURE` (term ``lateral``, :func:`scored_figures`). A
    behaviour target measuring only part of its real rows names them (``behaviour_rows``,
    :func:`behaviour_rows`)."""
    paired = pairs is not None and (location, period) in DRIVER_PERIODS
    behaves = behaviour and behaviour_material(location, period, pairs, subset) is not None
    terms = ["macro"] + (["aux"] if location in AUX_LANES else []) + (["headways"] if paired else []) + (
        ["spacing"] if paired and spacing else []) + (["blocks"] if blocks else []) + (["behaviour"] if behaves else []) + (
        ["lateral"] if behaves and lateral and BEHAVIOUR_TARGETS[(location, period)].smooth_s is not None else [])
    out = {"network": NETWORK_VERSION, "terms": terms, "seeds": list(seeds), "minutes": minutes}
    rows = behaviour_rows(BEHAVIOUR_TARGETS[(location, period)]) if behaves else None
    return out | ({"behaviour_rows": rows} if rows else {})


def behaviour_rows(target: BehaviourTarget) -> str | None:
    """Which real rows a behaviour target measures, in words, where not all of them (None where
    all): part of a scoring, so a round scored against other rows is another scoring."""
    if target.measured_share >= 1:
        return None
    return f"the first {target.measured_share:.0%} of each period's time less {MEASURED_GUARD_S:g} s"
