"""A replayed quarter-hour: the boundary conditions of one recorded period, as time series.

A :class:`Replay` drives a run's boundaries with what was recorded instead of stationary demand
and a constant bottleneck (:func:`sumo_scenarios.build.build_scenario` writes it):

- **upstream**: the mainline entries per minute (all lanes; split over the lanes by the period's
  ``lane_share``), inserted ``lead_s`` before they are due at the section's upstream edge, so
  that they reach it in the minute they were counted there;
- **ramps**: the on-ramp entries and off-ramp exits per minute, where the site has the ramp;
- **downstream**: the speed at the section's end every ``speed_step_s``, imposed on the stretch
  just downstream of the section (``speed_edge``), with the bottleneck opened (all lanes at the
  site's speed limit). ``control`` says how. ``"track"`` (the default) is a sign on its lanes that
  libsumo moves so that the vehicles there drive the replayed speed
  (:class:`gen.sumo_run.EndSpeedTracker`). ``"sign"`` writes a SUMO variable speed sign showing
  the replayed speed, which plain ``sumo`` runs as libsumo does; it lowers the drivers' desired
  speed, and IDM drivers below a low desired speed keep wider gaps and drive slower than the sign
  (with the shipped drivers the section's end runs at 0.53-0.58 of the replayed speed).
  ``"vehicles"`` instead sets the speed of every vehicle on that stretch while libsumo steps the
  run (each no faster than its car following allows, its desired speed untouched;
  :class:`gen.sumo_run.EndSpeedControl`).

Before the recorded minutes (the warm-up) the flows hold the values of ``warmup_*``, and the end
speed follows the record's last warm-up's length (repeated where the warm-up is longer than the
record): the recorded waves, so that the run starts as congested as the road was, not with a
section that a constant end speed would have left without waves. The series are read from the
real NGSIM fields by :func:`gen.replay.read_replay`; this module needs no data file.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from sumo_scenarios.keys import content_key


CONTROLS = ("track", "sign", "vehicles")
"""How a replay imposes the speed at the section's end (:attr:`Replay.control`; the first is the default)."""


@dataclass(frozen=True)
class Replay:
    """Recorded boundary series of one period (index 0 = the first recorded minute or step)."""

    location: str
    """Site name."""
    period: str
    """NGSIM period name."""
    main_vph: tuple[float, ...]
    """Mainline entries per minute, vehicles per hour, all through lanes together."""
    onramp_vph: tuple[float, ...] = ()
    """On-ramp entries per minute, veh/h (empty: the site has no on-ramp)."""
    offramp_vph: tuple[float, ...] = ()
    """Off-ramp exits per minute, veh/h (empty: the site has no off-ramp)."""
    end_speed_mps: tuple[float, ...] = ()
    """Speed at the section's end per ``speed_step_s``, m/s: the variable speed sign's steps."""
    interval_s: float = 60.0
    """Length of one entry of the flow series, s."""
    speed_step_s: float = 5.0
    """Length of one entry of ``end_speed_mps``, s."""
    lead_s: float = 60.0
    """Seconds by which insertions precede their minute (the drive from the loading stretch to
    the section's upstream edge)."""
    speed_edge: str = "down"
    """Edge whose lanes carry the variable speed sign."""
    control: str = CONTROLS[0]
    """How the end speed is imposed: ``"track"`` (a sign on the lanes of ``speed_edge`` that libsumo
    moves until the vehicles there drive the replayed speed), ``"sign"`` (a variable speed sign
    showing it) or ``"vehicles"`` (libsumo sets the speed of each vehicle on it)."""
    track_gain: float = 0.3
    """``"track"``: share of the log speed error (replayed over measured) the sign's ratio to the
    replayed speed takes per speed step."""
    track_ratio: tuple[float, float] = (0.5, 5.0)
    """``"track"``: lowest and highest ratio of the sign's speed to the replayed one."""
    track_measure_m: float = 0.0
    """``"track"``: the measured part of ``speed_edge``, m from its upstream end (the vehicles
    whose front is at most that far in); 0 measures the whole edge."""
    min_speed_mps: float = 1.0
    """Lowest speed the sign shows, m/s (a sign at 0 would stop the road and teleport its queue)."""
    warmup_main_vph: float = 0.0
    """Mainline entries per hour during the warm-up."""
    warmup_onramp_vph: float = 0.0
    """On-ramp entries per hour during the warm-up."""
    warmup_offramp_vph: float = 0.0
    """Off-ramp exits per hour during the warm-up."""

    def sign_steps(self, warmup_s: float, end_s: float) -> list[tuple[float, float]]:
        """(simulation time s, speed m/s) of each step of the sign before ``end_s``: during the
        warm-up the record's last ``warmup_s`` (cyclically, where the warm-up is the longer), then
        the record from ``warmup_s`` on; each speed at least ``min_speed_mps``."""
        v = self.end_speed_mps
        n, step = len(v), self.speed_step_s
        pre = int(round(warmup_s / step))
        out = [((k - pre) * step + warmup_s, v[(k - pre) % n]) for k in range(pre)]
        out += [(warmup_s + k * step, x) for k, x in enumerate(v)]
        return [(round(t, 3), max(self.min_speed_mps, x)) for t, x in out if t < end_s]


    @property
    def duration_s(self) -> float:
        """Seconds the flow series cover."""
        return len(self.main_vph) * self.interval_s

    def to_dict(self) -> dict:
        return asdict(self)

    def digest(self) -> str:
        """Hash of every value (what a run's key holds: the series, not where they were read)."""
        return content_key(self.to_dict())


def replay_settings(settings, site):
    """``settings`` as a replay runs them: the bottleneck opened (all its lanes at the site's
    speed limit), since the replayed speed at the section's end sets the downstream condition."""
    import dataclasses

    bn = next(s for s in site.segments if s.bottleneck)
    return dataclasses.replace(settings, bottleneck_lanes=len(bn.lanes), bottleneck_speed_mps=bn.speed_mps)
