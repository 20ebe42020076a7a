"""SUMO freeway scenarios: the I-80 and US-101 NGSIM sites and their recorded periods.

First stage of the pipeline ``sumo_scenarios -> gen -> model -> study``. A site is a Python
description (:mod:`sumo_scenarios.sites`), a period is a set of traffic settings
(:mod:`sumo_scenarios.periods`), and :func:`sumo_scenarios.build.build_scenario` writes them to
plain node/edge/connection XML, runs ``netconvert`` and writes routes and a ``.sumocfg``.
"""

from sumo_scenarios.build import Scenario, build_scenario, find_binary
from sumo_scenarios.periods import PERIODS, PeriodSettings, resolve_period
from sumo_scenarios.sites import SITES, Ramp, Segment, SiteSpec, get_site

__all__ = [
    "PERIODS",
    "PeriodSettings",
    "Ramp",
    "SITES",
    "Scenario",
    "Segment",
    "SiteSpec",
    "build_scenario",
    "find_binary",
    "get_site",
    "resolve_period",
]
