"""Python descriptions of the two NGSIM freeway sites, in NGSIM's own coordinates.

A site is a straight chain of mainline :class:`Segment` s plus on- and off-:class:`Ramp` s. Every
position is ``local_y`` in metres, the distance along the recorded section from its upstream
edge (negative upstream of it, beyond ``section_length_m`` downstream of it), and every lane carries
its NGSIM lane number. The SUMO network is laid out straight along +x with the left road edge at
y = 0, so a vehicle's SUMO front position (x, y) maps to NGSIM's ``local_y = x - origin_x_m`` and
``local_x = -y`` (lateral offset from the left edge), with no curve fitting.

The numbers come from the NGSIM CAD drawings and documentation (the lane centre lines of
``geometry/centerlines80.txt`` and ``centerlines101.txt`` in the NGSIM release, from which
``tests/test_sites.py`` re-derives the lane spacing). The product needs no NGSIM file at run time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

FT = 0.3048  # m per ft


@dataclass(frozen=True)
class Segment:
    """A stretch of mainline with a constant lane set."""

    name: str
    """Edge id in the SUMO network."""
    start_m: float
    """local_y of the upstream end, metres (negative: upstream of the section)."""
    end_m: float
    """local_y of the downstream end, metres."""
    lanes: tuple[int, ...]
    """NGSIM lane numbers in SUMO index order, rightmost first (index 0 = rightmost)."""
    speed_mps: float = 29.06
    """Speed limit, m/s (65 mph by default)."""
    bottleneck: bool = False
    """True for the downstream stretch whose lane count and speed a period may reduce."""


@dataclass(frozen=True)
class Ramp:
    """An on-ramp joining the mainline at the start of a segment, or an off-ramp leaving at its end."""

    name: str
    """Edge id in the SUMO network."""
    kind: str
    """``"on"`` or ``"off"``."""
    lane: int
    """NGSIM lane number of the ramp lane."""
    at_segment: str
    """On-ramp: the segment whose rightmost lane it becomes. Off-ramp: the segment it leaves from."""
    length_m: float
    """Length of the ramp edge, metres."""
    speed_mps: float = 20.0
    """Ramp speed limit, m/s."""


@dataclass(frozen=True)
class SiteSpec:
    """One freeway site: geometry, lane numbering and where the recorded section lies."""

    name: str
    """Short name used on the command line (``i80``, ``us101``)."""
    title: str
    """Human-readable name."""
    section_length_m: float
    """Length of the recorded section, metres; local_y runs from 0 to this."""
    lane_width_m: float
    """Lane width, metres."""
    segments: tuple[Segment, ...]
    """Mainline segments from upstream to downstream, contiguous. Mainline vehicles are inserted
    anywhere along the first one where there is room (the loading stretch), so its length, and
    the stretch between it and the section, matter for how traffic arrives."""
    ramps: tuple[Ramp, ...] = ()
    """On- and off-ramps."""
    main_lanes: tuple[int, ...] = ()
    """NGSIM numbers of the through lanes, left to right."""
    lateral_rank: dict[int, int] = field(default_factory=dict)
    """NGSIM lane -> lateral position (1 = leftmost). Lanes with equal or consecutive ranks are
    neighbours in a scene; ramp and auxiliary lanes share the rank of the slot right of the
    mainline that they occupy."""
    hov_lane: int | None = None
    """NGSIM number of a lane reserved for high-occupancy vehicles (I-80: lane 1). It is reserved
    in a run only where the period sets a ``hov_share`` above zero."""

    @property
    def origin_x_m(self) -> float:
        """SUMO x coordinate of the section's upstream edge (local_y = 0)."""
        return -self.segments[0].start_m

    def segment(self, name: str) -> Segment:
        for seg in self.segments:
            if seg.name == name:
                return seg
        raise KeyError(f"site {self.name!r} has no segment {name!r}")

    def lane_map(self) -> dict[str, int]:
        """SUMO lane id (``edge_index``) -> NGSIM lane number, for every lane of the network."""
        out: dict[str, int] = {}
        for seg in self.segments:
            for i, lane in enumerate(seg.lanes):
                out[f"{seg.name}_{i}"] = lane
        for ramp in self.ramps:
            out[f"{ramp.name}_0"] = ramp.lane
        return out

    def section_edges(self) -> list[str]:
        """Edges that lie (partly) inside the recorded section."""
        edges = [s.name for s in self.segments if s.end_m > 0 and s.start_m < self.section_length_m]
        for ramp in self.ramps:
            seg = self.segment(ramp.at_segment)
            pos = seg.start_m if ramp.kind == "on" else seg.end_m
            if 0 <= pos <= self.section_length_m:
                edges.append(ramp.name)
        return edges


def _ranks(main: tuple[int, ...], extra: dict[int, int]) -> dict[int, int]:
    ranks = {lane: i + 1 for i, lane in enumerate(main)}
    ranks.update(extra)
    return ranks


# I-80 eastbound, Emeryville: six lanes (1 = HOV, leftmost), Powell St on-ramp (lane 7) entering
# from the right at the upstream edge and reaching lane 6 at ~180 m; its acceleration lane is taken
# to end at 1,050 ft (~320 m), the middle of the documented 700-1,400 ft range. Section 1,650 ft.
_I80_MAIN = (1, 2, 3, 4, 5, 6)
I80 = SiteSpec(
    name="i80",
    title="I-80 eastbound, Emeryville CA",
    section_length_m=round(1650 * FT, 1),
    lane_width_m=3.66,
    segments=(
        Segment("load", -1000.0, -400.0, (6, 5, 4, 3, 2, 1)),
        Segment("up", -400.0, 0.0, (6, 5, 4, 3, 2, 1)),
        Segment("s0", 0.0, 180.0, (6, 5, 4, 3, 2, 1)),
        Segment("s1", 180.0, 320.0, (7, 6, 5, 4, 3, 2, 1)),
        Segment("s2", 320.0, round(1650 * FT, 1), (6, 5, 4, 3, 2, 1)),
        Segment("down", round(1650 * FT, 1), 800.0, (6, 5, 4, 3, 2, 1)),
        Segment("bn", 800.0, 1000.0, (6, 5, 4, 3, 2, 1), bottleneck=True),
        Segment("exit", 1000.0, 1200.0, (6, 5, 4, 3, 2, 1)),
    ),
    ramps=(Ramp("onramp", "on", 7, "s1", 260.0, speed_mps=20.0),),
    main_lanes=_I80_MAIN,
    lateral_rank=_ranks(_I80_MAIN, {7: 7}),
    hov_lane=1,
)

# US-101 southbound, Los Angeles: five lanes, the Ventura on-ramp (lane 7) joining at ~500 ft to
# form auxiliary lane 6, which leaves as the Cahuenga off-ramp (lane 8) at ~1,400 ft. 2,100 ft.
_US101_MAIN = (1, 2, 3, 4, 5)
US101 = SiteSpec(
    name="us101",
    title="US-101 southbound, Los Angeles CA",
    section_length_m=round(2100 * FT, 1),
    lane_width_m=3.5,
    segments=(
        Segment("load", -1000.0, -400.0, (5, 4, 3, 2, 1)),
        Segment("up", -400.0, 0.0, (5, 4, 3, 2, 1)),
        Segment("s0", 0.0, round(500 * FT, 1), (5, 4, 3, 2, 1)),
        Segment("s1", round(500 * FT, 1), round(1400 * FT, 1), (6, 5, 4, 3, 2, 1)),
        Segment("s2", round(1400 * FT, 1), round(2100 * FT, 1), (5, 4, 3, 2, 1)),
        Segment("down", round(2100 * FT, 1), 940.0, (5, 4, 3, 2, 1)),
        Segment("bn", 940.0, 1140.0, (5, 4, 3, 2, 1), bottleneck=True),
        Segment("exit", 1140.0, 1340.0, (5, 4, 3, 2, 1)),
    ),
    ramps=(
        Ramp("onramp", "on", 7, "s1", 250.0, speed_mps=20.0),
        Ramp("offramp", "off", 8, "s1", 250.0, speed_mps=20.0),
    ),
    main_lanes=_US101_MAIN,
    lateral_rank=_ranks(_US101_MAIN, {6: 6, 7: 6, 8: 6}),
)

SITES: dict[str, SiteSpec] = {I80.name: I80, US101.name: US101}


def get_site(name: str) -> SiteSpec:
    """The site called ``name``; a clear error listing the known ones otherwise."""
    try:
        return SITES[name]
    except KeyError:
        raise ValueError(f"unknown location {name!r}; choose one of {sorted(SITES)}") from None
