"""Builders the tests share (plain functions, imported by the tests and used by the fixtures of
``conftest.py``): hand-built canonical tables, straight tracks, a tiny freeway site and tiny period
settings, the shared real files with a skip where they are absent, and readers for the NGSIM CAD
lane geometry the site descriptions are checked against."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gen.table import FT_M, conform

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


def tiny_site(n_lanes: int = 2, section_m: float = 150.0, with_ramp: bool = False):
    """A small straight freeway: ``n_lanes`` lanes, a short section, optional on-ramp."""
    from sumo_scenarios.sites import Ramp, Segment, SiteSpec

    lanes = tuple(range(n_lanes, 0, -1))
    merge = (n_lanes + 1,) + lanes
    segs = [Segment("up", -100.0, 0.0, lanes), Segment("s0", 0.0, section_m / 2, lanes)]
    if with_ramp:
        segs.append(Segment("s1", section_m / 2, section_m, merge))
    else:
        segs.append(Segment("s1", section_m / 2, section_m, lanes))
    segs += [
        Segment("down", section_m, section_m + 60.0, lanes),
        Segment("bn", section_m + 60.0, section_m + 120.0, lanes, bottleneck=True),
        Segment("exit", section_m + 120.0, section_m + 160.0, lanes),
    ]
    main = tuple(range(1, n_lanes + 1))
    ramps = (Ramp("onramp", "on", n_lanes + 1, "s1", 80.0),) if with_ramp else ()
    return SiteSpec(
        name="tiny",
        title="tiny test freeway",
        section_length_m=section_m,
        lane_width_m=3.5,
        segments=tuple(segs),
        ramps=ramps,
        main_lanes=main,
        lateral_rank={**{lane: i + 1 for i, lane in enumerate(main)}, n_lanes + 1: n_lanes + 1},
    )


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


def read_polylines(path: str | Path) -> dict[str, np.ndarray]:
    """name -> (K, 2) points in state-plane feet. Format: a header word, a count, then per line a
    kind word, a name, a point count and the ``x y`` pairs."""
    toks = Path(path).read_text().split()
    out: dict[str, np.ndarray] = {}
    i = 2
    while i < len(toks):
        name, k = toks[i + 1], int(toks[i + 2])
        i += 3
        out[name] = np.asarray(toks[i : i + 2 * k], float).reshape(k, 2)
        i += 2 * k
    return out


def lateral_offsets_m(centres: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """Mean distance of each named centre line from the first, metres, over the stretch where all
    are present (distance from each point of the first line to the nearest point of the other)."""
    ref = centres[names[0]]
    offs = []
    for n in names:
        other = centres[n]
        d = np.sqrt(((ref[:, None, :] - other[None, :, :]) ** 2).sum(-1)).min(axis=1)
        offs.append(np.median(d) * FT_M)
    return np.asarray(offs)

def tiny_field(path: Path) -> Path:
    """A readable stand-in for a published field file (a 2 x 2 table of ones, gzipped): enough for
    the commands' up-front checks, which open every field; the fake scores read none."""
    import gzip

    path.write_bytes(gzip.compress(b"1 1\n1 1\n", mtime=0))
    return path


def die_in_evaluation(monkeypatch, n: int):
    """The trainer killed (Ctrl-C) in its ``n``-th validation, after that evaluation's steps: a
    cell interrupted mid-training, to be resumed. Returns a function that puts the real one back."""
    import model.train as mt

    real_val, calls = mt._validate, []

    def dying_val(*a, **k):
        calls.append(1)
        if len(calls) == n:
            raise KeyboardInterrupt
        return real_val(*a, **k)

    monkeypatch.setattr(mt, "_validate", dying_val)
    return lambda: monkeypatch.setattr(mt, "_validate", real_val)
