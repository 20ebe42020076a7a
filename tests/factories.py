"""Builders the tests share (plain functions, imported by the tests and used by the fixtures of
``conftest.py``): hand-built canonical tables, straight tracks, tiny period settings, and the
shared real files with a skip where they are absent."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gen.table import conform

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
NGSIM_DIR = SHARED / "ngsim"


def need_shared(*parts: str) -> Path:
    """Path under ../shared, or skip the test with the reason where it is absent (a user's clone)."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs {p} (the project's shared/ folder beside the checkout), absent here")
    return p


def tiny_settings(**kw):
    from sumo_scenarios.periods import PeriodSettings

    base = PeriodSettings("tiny", "tiny", "tiny test", 0.5, 2400.0, (0.5, 0.5), 300.0,
                          bottleneck_lanes=2, bottleneck_speed_mps=20.0, warmup_s=20.0)
    return dataclasses.replace(base, **kw)


def make_table(tracks: dict[int, list[tuple[int, float, float, int]]], location="i80", period="0400-0415") -> pd.DataFrame:
    """Canonical table from hand-built tracks: vehicle -> [(frame, local_x_m, local_y_m, lane)]."""
    rows = []
    for vid, pts in tracks.items():
        for f, x, y, lane in pts:
            rows.append({"location": location, "period": period, "vehicle_id": vid, "frame": f, "time_s": f / 10,
                         "local_x_m": x, "local_y_m": y, "speed_mps": 10.0, "accel_mps2": 0.0, "lane_id": lane,
                         "length_m": 4.5, "width_m": 1.8, "v_class": 2, "preceding_id": 0, "following_id": 0,
                         "space_headway_m": np.nan, "time_headway_s": np.nan, "flagged": False})
    return conform(pd.DataFrame(rows))


def straight(vid_lane_y0_v: list[tuple[int, int, float, float]], frames: range, lane_w: float = 3.66):
    """Tracks of vehicles driving straight at constant speed: (vehicle, lane, y at frame 0, m/s)."""
    out = {}
    for vid, lane, y0, v in vid_lane_y0_v:
        out[vid] = [(f, (lane - 0.5) * lane_w, y0 + v * f / 10, lane) for f in frames]
    return out


class SerialPool:
    """A process pool's ``map`` run in this process (tests of the calibration stages)."""

    map = staticmethod(lambda f, xs: [f(x) for x in xs])



def tiny_field(path: Path) -> Path:
    """A readable stand-in for a published field file (a 2 x 2 table of ones, gzipped): enough for
    the commands' up-front checks, which open every field; the fake scores read none."""
    import gzip

    path.write_bytes(gzip.compress(b"1 1\n1 1\n", mtime=0))
    return path
