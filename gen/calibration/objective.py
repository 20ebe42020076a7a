"""The calibration objective: how far one run's macroscopic figures are from the real period's.

Every term is a relative error, so the terms add without units. Objectives are compared only
within one scoring (:func:`scoring`: network version, terms, seeds and minutes).
:func:`spacing_error` scores the spacing-speed relation (:mod:`gen.spacing`) against the real
car-following pairs; a round adds it with ``--spacing`` (the term ``spacing`` of its scoring).
"""

from __future__ import annotations

import numpy as np

from gen.macro import AUX_LANES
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
    (:func:`gen.macro.block_speed_kmh`) against the real, over the blocks both sample: how the
    section moves through the quarter-hour, which the means and the along-section profile do not
    see (a queue that reaches upstream only late). No block sampled on both sides counts 0.5."""
    a, b = np.asarray(sim_blocks, np.float64), np.asarray(real_blocks, np.float64)
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return 0.5
    return float(0.5 * np.sqrt(np.mean((a[ok] - b[ok]) ** 2)) / np.mean(b[ok]))


def describe() -> str:
    """The objective in words (the three terms' docstrings), as a results file records it."""
    return " ".join(f.__doc__.strip().replace("\n    ", " ") for f in (objective, aux_error, headway_error))


DRIVER_PERIODS = (("i80", "0400-0415"),)
"""Periods with real car-following pairs (``shared/ngsim/i80_0400-0415_carfollowing_pairs.parquet``)."""


def scoring(location: str, period: str, seeds: list[int], minutes: float, pairs, spacing: bool = False,
            blocks: bool = False) -> dict:
    """How a round's objectives are made: network version, objective terms, seeds and minutes.
    Objectives of two scorings are not comparable (another seed set alone moves a noisy mean).
    With ``spacing`` the period with pairs adds :func:`spacing_error` (term ``spacing``); with
    ``blocks`` every period adds :func:`block_error` (term ``blocks``)."""
    paired = pairs is not None and (location, period) in DRIVER_PERIODS
    terms = ["macro"] + (["aux"] if location in AUX_LANES else []) + (["headways"] if paired else []) + (
        ["spacing"] if paired and spacing else []) + (["blocks"] if blocks else [])
    return {"network": NETWORK_VERSION, "terms": terms, "seeds": list(seeds), "minutes": minutes}
