"""Shared fixtures: tiny SUMO runs built in tmp_path. The builders they use live in
:mod:`tests.factories`."""

from __future__ import annotations

import pytest

from tests.factories import tiny_settings


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """(scenario, table, stats) of a 1-minute run on the tiny two-lane freeway with an on-ramp."""
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from tests.factories import tiny_site

    d = tmp_path_factory.mktemp("tiny")
    # a 300 m section with a one-lane bottleneck downstream: slow enough for full 8 s windows
    settings = tiny_settings(main_vph=3000.0, bottleneck_lanes=1, bottleneck_speed_mps=8.0)
    sc = build_scenario(tiny_site(section_m=300.0, with_ramp=True), settings, seed=3, minutes=1.0, directory=d)
    table, stats = record(sc, progress=False)
    return sc, table, stats
