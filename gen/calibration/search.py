"""The search box every round draws from, and the random search: the seeded random draws and the
refinement around the best (``--search random``, the search of every shipped round; the default
search is Optuna's, :mod:`gen.calibration.optuna_round`, over the same box).

A round draws :func:`candidates` from :func:`search_box` with a generator seeded by the round's
seed and the period's name, then perturbs the best trial (``around``); the driver stage draws
:func:`driver_candidates` around a period's fit. The draws depend only on their arguments, so a
recorded round's command draws its trials again.
"""

from __future__ import annotations

import numpy as np

from sumo_scenarios.periods import FITTED_PARAMS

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

SPACING_SEARCH = {"idm_delta": (1.0, 4.0)}
"""Drawn as well where the spacing-speed relation is scored (``--spacing``): the autos' IDM
acceleration exponent, which bends the equilibrium spacing-speed line (4 is IDM's default)."""

LANE_CHANGE_SEARCH = {"lc_speed_gain": (0.3, 1.5), "lc_keep_right": (0.1, 1.0), "lc_strategic": (0.5, 5.0)}
"""Drawn as well where the lanes' use is scored (US-101, :func:`gen.calibration.objective.aux_error`):
LC2013's median speed-gain eagerness, keep-right eagerness and strategic lookahead of the autos."""

BEHAVIOUR_SEARCH = {"awareness": (0.1, 1.0), "error_noise": (0.2, 1.0), "lc_speed_gain": (0.5, 10.0),
                    "lc_assertive": (0.5, 5.0), "lc_speed_gain_right": (0.1, 1.0), "lc_keep_right": (0.0, 1.0),
                    "lane_change_duration_s": (2.0, 7.0), "lc_sigma": (0.0, 0.8)}
"""Drawn as well where the behaviour is scored (``--behaviour``): the driver-state device's
awareness and error intensity (perception errors of gap and speed difference), the lane-change
model's speed-gain eagerness, assertiveness, right-side speed gain and keep-right eagerness, the
duration of a lane change and the lateral drift within the lane (``lcSigma``); its ranges replace :data:`LANE_CHANGE_SEARCH`'s for the keys both hold."""

DRIVER_SEARCH = {"tau_s_factor": (0.8, 1.2), "tau_sd": (0.15, 0.6), "min_gap_m": (1.0, 3.0)}
"""The driver stage's box: a factor of the fitted median T, T's log-spread, the median s0."""

PARAMS = FITTED_PARAMS
"""Every parameter a trial may set (:func:`sumo_scenarios.periods.with_params`)."""

BOX_KEYS = tuple(dict.fromkeys(tuple(SEARCH) + tuple(JOINT_DRIVERS) + tuple(HOV_SEARCH) + tuple(RAMP_SEARCH)
                               + tuple(LANE_CHANGE_SEARCH) + tuple(SPACING_SEARCH) + tuple(BEHAVIOUR_SEARCH)))
"""The ranges ``--box`` may replace."""

START_KEYS = ("main_vph", "onramp_vph", "bottleneck_lanes", "bottleneck_speed_mps", "tau_s")
"""What a ``--start`` candidate must set (the refinement perturbs them)."""


def search_box(drivers: bool = False, hov: bool = False, ramps: bool = False, lanes: bool = False,
               box: dict | None = None, spacing: bool = False, behaviour: bool = False) -> dict:
    """A round's search box: :data:`SEARCH`, plus :data:`JOINT_DRIVERS` with ``drivers``,
    :data:`HOV_SEARCH` with ``hov``, :data:`RAMP_SEARCH` with ``ramps``,
    :data:`LANE_CHANGE_SEARCH` with ``lanes``, :data:`SPACING_SEARCH` with ``spacing`` and
    :data:`BEHAVIOUR_SEARCH` with ``behaviour``, with any range replaced by ``box``'s."""
    full = SEARCH | (JOINT_DRIVERS if drivers else {}) | (HOV_SEARCH if hov else {}) | (RAMP_SEARCH if ramps else {}) | (
        LANE_CHANGE_SEARCH if lanes else {}) | (SPACING_SEARCH if spacing else {}) | (BEHAVIOUR_SEARCH if behaviour else {})
    return full | {k: v for k, v in (box or {}).items() if k in full}


def candidates(base, n_lanes: int, rng: np.random.Generator, n: int, around: dict | None = None,
               drivers: bool = False, hov: bool = False, ramps: bool = False, lanes: bool = False,
               box: dict | None = None, spacing: bool = False, behaviour: bool = False) -> list[dict]:
    """``n`` random draws from :func:`search_box` (of the same arguments), or, ``around`` a
    trial's parameters, ``n`` small perturbations of them."""
    search = search_box(drivers, hov, ramps, lanes, box, spacing, behaviour)
    extra = {k: v for k, v in search.items() if k not in SEARCH}
    limits = search_box(True, True, True, True, box, True, behaviour)  # a behaviour round's ranges where it draws them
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
