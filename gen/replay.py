"""The recorded boundaries of a period, read from the real NGSIM 20 ft x 5 s fields.

:func:`read_replay` turns a period's published fields (:func:`gen.traffic.macro.read_real_fields`; the
folder is the one ``calibrate`` and ``calibration-report`` take as ``--macro``) into the
:class:`sumo_scenarios.replay.Replay` that ``gen-scenes --replay`` runs:

- mainline entries per minute: the mean flow (all lanes) of the band at :data:`UP_BAND` of the
  section, upstream of every ramp;
- on-ramp entries per minute: the flow of the band between the merge and the next diverge (or
  the end) minus the upstream band's, off-ramp exits per minute: that band's flow minus the
  band's downstream of the diverge; both as a centred moving mean over :data:`RAMP_SMOOTH_MIN`
  minutes, at least 0 (minute by minute the difference of two bands mostly measures the
  vehicles stored between them by the waves, not the ramp);
- the speed at the section's end every 5 s: the mean cell speed of the band at :data:`END_BAND`,
  :data:`END_LEAD_S` ahead (the control acts downstream of the section, and the band follows what
  it imposes that much later);
- the insertion lead: the drive from the middle of the loading stretch to the section's
  upstream edge at the upstream band's mean speed, within :data:`LEAD_RANGE_S`;
- the warm-up flows: the median of the first five minutes of each series.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from gen.traffic.macro import macro_files, read_real_fields
from gen.traffic.waves import band_series
from sumo_scenarios.replay import Replay
from sumo_scenarios.sites import get_site

UP_BAND = (0.04, 0.12)
"""Band of the section whose flow gives the mainline entries (fractions of its length)."""
END_BAND = (0.90, 0.975)
"""Band whose speed the sign at the section's end shows (the last row is left out: it holds the
field's edge)."""
END_LEAD_S = 15.0
"""The end speed series shows the band's speed this much earlier than the band sees it, s: the
lag at which the replays' end band follows the series the control imposes (``experiments/replay_controls.py``,
"end band behind the imposed series": 10-19 s over the six periods, both controls, two sets of
drivers), in whole 5 s cells."""
RAMP_MARGIN = 0.05
"""Ramp bands start and end this far (fraction of the section) from a merge or diverge."""
RAMP_SMOOTH_MIN = 5
"""Minutes of the centred moving mean of the ramp volumes."""
LEAD_RANGE_S = (20.0, 150.0)
"""Range of the insertion lead, s."""
WARMUP_MIN = 5
"""The warm-up holds the median of this many first minutes."""


def _per_minute(series: np.ndarray, cells: int) -> np.ndarray:
    n = len(series) // cells
    return np.nanmean(series[:n * cells].reshape(n, cells), axis=1)


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    w = np.ones(k)
    return np.convolve(x, w, mode="same") / np.convolve(np.ones_like(x), w, mode="same")


def ramp_bands(location: str) -> dict[str, tuple[float, float]]:
    """The site's flow bands (fractions of the section): ``up`` (:data:`UP_BAND`), and where it
    has ramps inside the section ``mid`` (merge to diverge) and ``down`` (after the diverge)."""
    site = get_site(location)
    length = site.section_length_m
    merge = [site.segment(r.at_segment).start_m / length for r in site.ramps if r.kind == "on"]
    diverge = [site.segment(r.at_segment).end_m / length for r in site.ramps if r.kind == "off"]
    out = {"up": UP_BAND}
    if merge or diverge:
        lo = (merge[0] if merge else UP_BAND[1]) + RAMP_MARGIN
        hi = (diverge[0] if diverge else 1.0) - RAMP_MARGIN
        out["mid"] = (lo, min(hi, 0.9))
    if diverge:
        out["down"] = (diverge[0] + RAMP_MARGIN, 0.95)
    return out


def read_replay(macro_dir: str | Path, location: str, period: str, end_lead_s: float = END_LEAD_S) -> Replay:
    """The :class:`Replay` of a recorded period from the real fields in ``macro_dir``; the end
    speed series shows the end band's speed ``end_lead_s`` earlier than the band sees it
    (rounded to whole 5 s cells, at least 0)."""
    d = Path(macro_dir)
    stamp = tuple((d / f).stat().st_mtime_ns for f in macro_files(location, period)[:3])
    return _read_replay(str(d.resolve()), location, period, stamp, float(end_lead_s))


@functools.lru_cache(maxsize=8)
def _read_replay(macro_dir: str, location: str, period: str, stamp: tuple, end_lead_s: float) -> Replay:
    f = read_real_fields(macro_dir, location, period)
    site = get_site(location)
    cells = int(round(60.0 / f.cell_s))
    bands = ramp_bands(location)
    flow = {k: _per_minute(band_series(f.flow_vps, *b), cells) * 3600.0 for k, b in bands.items()}  # veh/h
    main = flow["up"]
    on = off = np.zeros(0)
    if any(r.kind == "on" for r in site.ramps):
        on = np.maximum(0.0, _smooth(flow["mid"] - main, RAMP_SMOOTH_MIN))
    if any(r.kind == "off" for r in site.ramps):
        off = np.maximum(0.0, _smooth(flow["mid"] - flow["down"], RAMP_SMOOTH_MIN))
    shift = max(0, int(round(end_lead_s / f.cell_s)))
    ahead = lambda x: np.concatenate([x[shift:], np.repeat(x[-1:], shift)])  # noqa: E731
    end = ahead(band_series(f.speed_mps, *END_BAND))
    up_speed = float(np.nanmean(band_series(f.speed_mps, *UP_BAND)))
    load = site.segments[0]
    lead = float(np.clip(-0.5 * (load.start_m + load.end_m) / max(up_speed, 0.1), *LEAD_RANGE_S))
    rnd = lambda x: tuple(round(float(v), 2) for v in x)  # noqa: E731  (stable digests)
    def warm(x: np.ndarray) -> float:  # the median of the first WARMUP_MIN minutes
        return round(float(np.median(x[:WARMUP_MIN])), 2) if len(x) else 0.0

    return Replay(location, period, main_vph=rnd(main), onramp_vph=rnd(on), offramp_vph=rnd(off),
                  end_speed_mps=rnd(end), interval_s=60.0, speed_step_s=f.cell_s, lead_s=round(lead, 1),
                  warmup_main_vph=warm(main), warmup_onramp_vph=warm(on), warmup_offramp_vph=warm(off))
