"""Write a site and a period to SUMO input files and build the network with ``netconvert``.

The site (:mod:`sumo_scenarios.sites`) becomes plain ``.nod.xml``/``.edg.xml``/``.con.xml`` files,
built by ``netconvert`` (found through ``sumolib.checkBinary`` inside the ``eclipse-sumo`` wheel, so
``SUMO_HOME`` need not be set). The period (:mod:`sumo_scenarios.periods`) becomes a route file of
driver types drawn with the run's seed and Poisson flows per lane and ramp, and a ``.sumocfg`` ties
them together. The same site, period and seed always give the same files. A replayed period
(:class:`sumo_scenarios.replay.Replay`) gets flows per minute instead of stationary ones, and with
its ``sign`` control a variable speed sign file (``site.add.xml``) on the stretch downstream of
the section (its ``track`` and ``vehicles`` controls act while libsumo steps the run instead).
"""

from __future__ import annotations

import re

import dataclasses
import functools
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from sumo_scenarios.periods import PeriodSettings
from sumo_scenarios.replay import CONTROLS, Replay
from sumo_scenarios.sites import Segment, SiteSpec

STEP_LENGTH_S = 0.1  # SUMO step, s: NGSIM's 10 Hz
LANE_CHANGE_DURATION_S = 3.0  # continuous lane changes instead of SUMO's instant jump


def find_binary(name: str) -> str:
    """Path of a SUMO binary (``sumo``, ``netconvert``, ``sumo-gui``) from the eclipse-sumo wheel."""
    if "SUMO_HOME" not in os.environ:
        try:
            import sumo  # the eclipse-sumo wheel exposes its own SUMO_HOME

            os.environ["SUMO_HOME"] = sumo.SUMO_HOME
        except (ImportError, AttributeError):
            pass
    import sumolib

    path = sumolib.checkBinary(name)
    if not Path(path).exists() and not any(
        (Path(d) / path).exists() for d in os.environ.get("PATH", "").split(os.pathsep)
    ):
        raise FileNotFoundError(f"SUMO binary {name!r} not found; install the eclipse-sumo wheel")
    return path


@dataclass(frozen=True)
class Scenario:
    """The files of one built scenario."""

    site: SiteSpec
    settings: PeriodSettings
    seed: int
    end_s: float
    """Simulation end time, s (warm-up plus the recorded minutes)."""
    directory: Path
    net_file: Path
    route_file: Path
    config_file: Path
    section_edges_file: Path
    replay: Replay | None = None
    """The recorded boundaries this run replays (None: stationary demand, constant bottleneck)."""
    additional_file: Path | None = None
    """SUMO additional file (the replay's variable speed sign), None where there is none."""

    def sumo_args(self) -> list[str]:
        """Arguments for ``sumo``/libsumo that run this scenario headless."""
        return ["-c", str(self.config_file)]


def _xml(path: Path, root: str, rows: list[str]) -> None:
    rows = [r for r in rows if r]
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(f"<{root}>\n" + "\n".join(rows) + f"\n</{root}>\n")
    tmp.replace(path)


def _attrs(**kw) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items())


def _bottlenecked(site: SiteSpec, settings: PeriodSettings) -> list[Segment]:
    """Segments with the period's bottleneck applied: the bottleneck and everything after it keep
    only their leftmost ``bottleneck_lanes`` lanes and take the bottleneck speed."""
    out, after = [], False
    for seg in site.segments:
        if seg.bottleneck:
            after = True
            n = max(1, min(settings.bottleneck_lanes, len(seg.lanes)))
            seg = dataclasses.replace(seg, lanes=seg.lanes[-n:], speed_mps=settings.bottleneck_speed_mps)
        elif after:
            n = max(1, min(settings.bottleneck_lanes, len(seg.lanes)))
            seg = dataclasses.replace(seg, lanes=seg.lanes[-n:])
        out.append(seg)
    return out


def write_network(site: SiteSpec, settings: PeriodSettings, directory: Path) -> Path:
    """Write node/edge/connection XML for ``site`` and build ``site.net.xml`` with netconvert."""
    directory.mkdir(parents=True, exist_ok=True)
    segs = _bottlenecked(site, settings)
    w = site.lane_width_m
    x0 = site.origin_x_m
    nodes = [f'  <node {_attrs(id="n0", x=f"{segs[0].start_m + x0:.2f}", y="0.00")}/>']
    for i, seg in enumerate(segs):
        nodes.append(f'  <node {_attrs(id=f"n{i + 1}", x=f"{seg.end_m + x0:.2f}", y="0.00")}/>')
    node_of_start = {seg.name: f"n{i}" for i, seg in enumerate(segs)}
    node_of_end = {seg.name: f"n{i + 1}" for i, seg in enumerate(segs)}
    by_name = {s.name: s for s in segs}

    hov = site.hov_lane if settings.hov_share > 0 else None
    edges = []
    for i, s in enumerate(segs):
        attrs = _attrs(id=s.name, **{"from": node_of_start[s.name]}, to=node_of_end[s.name], numLanes=len(s.lanes),
                       speed=f"{s.speed_mps:.2f}", width=w, spreadType="right")
        if hov in s.lanes and i > 0:  # reserved after the loading stretch: vehicles inserted there move out
            edges.append(f'  <edge {attrs}><lane {_attrs(index=s.lanes.index(hov), allow="hov")}/></edge>')
        else:
            edges.append(f"  <edge {attrs}/>")
    cons: list[str] = []
    for a, b in zip(segs, segs[1:]):
        for i, lane in enumerate(a.lanes):
            if lane in b.lanes:
                cons.append(f'  <connection {_attrs(**{"from": a.name}, to=b.name, fromLane=i, toLane=b.lanes.index(lane))}/>')
    for ramp in site.ramps:
        seg = by_name[ramp.at_segment]
        if ramp.kind == "on":
            x_end = seg.start_m + x0
            y = -(len(seg.lanes) - 1) * w  # left edge of the segment's new rightmost lane
            start = (x_end - ramp.length_m, y - w)
            shape = f"{start[0]:.2f},{start[1]:.2f} {x_end - 0.5 * ramp.length_m:.2f},{y:.2f} {x_end:.2f},{y:.2f}"
            nodes.append(f'  <node {_attrs(id=f"{ramp.name}_start", x=f"{start[0]:.2f}", y=f"{start[1]:.2f}")}/>')
            edges.append(f'  <edge {_attrs(id=ramp.name, **{"from": f"{ramp.name}_start"}, to=node_of_start[seg.name], numLanes=1, speed=f"{ramp.speed_mps:.2f}", width=w, spreadType="right", shape=shape)}/>')
            cons.append(f'  <connection {_attrs(**{"from": ramp.name}, to=seg.name, fromLane=0, toLane=0)}/>')
        else:
            x_start = seg.end_m + x0
            y = -(len(seg.lanes) - 1) * w  # left edge of the segment's rightmost lane
            end = (x_start + ramp.length_m, y - w)
            shape = f"{x_start:.2f},{y:.2f} {x_start + 0.5 * ramp.length_m:.2f},{y:.2f} {end[0]:.2f},{end[1]:.2f}"
            nodes.append(f'  <node {_attrs(id=f"{ramp.name}_end", x=f"{end[0]:.2f}", y=f"{end[1]:.2f}")}/>')
            edges.append(f'  <edge {_attrs(id=ramp.name, **{"from": node_of_end[seg.name]}, to=f"{ramp.name}_end", numLanes=1, speed=f"{ramp.speed_mps:.2f}", width=w, spreadType="right", shape=shape)}/>')
            cons.append(f'  <connection {_attrs(**{"from": seg.name}, to=ramp.name, fromLane=0, toLane=0)}/>')
    _xml(directory / "site.nod.xml", "nodes", nodes)
    _xml(directory / "site.edg.xml", "edges", edges)
    _xml(directory / "site.con.xml", "connections", cons)
    net = directory / "site.net.xml"
    tmp = directory / "site.net.xml.tmp"
    cmd = [
        find_binary("netconvert"),
        "--node-files", str(directory / "site.nod.xml"),
        "--edge-files", str(directory / "site.edg.xml"),
        "--connection-files", str(directory / "site.con.xml"),
        "--offset.disable-normalization", "true",
        "--no-turnarounds", "true",
        "--junctions.corner-detail", "0",
        "--no-internal-links", "false",
        "--output-file", str(tmp),
        "--no-warnings", "true",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed for site {site.name!r}:\n{res.stderr.strip()}")
    # netconvert has no option to leave out its header comment (a timestamp and the temporary
    # directory's paths): cut it, so one seed gives the same bytes
    text = tmp.read_text()
    tmp.write_text(re.sub(r"<!-- generated on .*?-->\n*", "", text, count=1, flags=re.S))
    tmp.replace(net)
    return net


def _lognormal(rng: np.random.Generator, spec: tuple[float, float, float, float]) -> float:
    median, sd, lo, hi = spec
    return float(np.clip(median * np.exp(sd * rng.standard_normal()), lo, hi))


@functools.lru_cache(maxsize=64)
def _driver_types(settings: PeriodSettings, seed: int) -> tuple:
    return tuple(_draw_driver_types(settings, seed))


def driver_types(settings: PeriodSettings, seed: int) -> list[dict]:
    """vType attribute dicts of a run (cached: the live loop's adapter asks for them often)."""
    return [dict(t) for t in _driver_types(settings, seed)]


def _strata(d, seed: int) -> dict[str, np.ndarray]:
    """The stratified autos' length, minGap, tau, accel and decel (``DriverDistribution.stratified``):
    the midpoints of ``n_types`` equal-probability strata of each distribution (clipped as the
    random draw is), each parameter's in an order drawn with ``seed``."""
    from statistics import NormalDist

    n = d.n_types
    rng = np.random.default_rng([seed, 104729])
    mid = np.array([NormalDist().inv_cdf((k + 0.5) / n) for k in range(n)])

    def z() -> np.ndarray:
        return mid[rng.permutation(n)]

    def lognormal(spec) -> np.ndarray:
        median, sd, lo, hi = spec
        return np.clip(median * np.exp(sd * z()), lo, hi)

    return {"length": np.clip(4.57 + 0.64 * z(), 3.4, 6.2), "minGap": lognormal(d.min_gap_m), "tau": lognormal(d.tau_s),
            "accel": lognormal(d.accel_mps2), "decel": lognormal(d.decel_mps2)}


def _draw_driver_types(settings: PeriodSettings, seed: int) -> list[dict]:
    """vType attribute dicts drawn from the period's driver distribution with ``seed`` (the autos'
    length and IDM terms stratified where the distribution says so: :func:`_strata`).

    Type ids start with the NGSIM class name (``auto``, ``truck``, ``moto``), which the recorder
    maps to NGSIM's ``v_Class`` codes 2, 3 and 1.
    """
    rng = np.random.default_rng([seed, 7919])
    d = settings.drivers
    sf_mean, sf_sd = d.speed_factor
    auto_share = 1.0 - settings.truck_share - settings.moto_share
    strata = _strata(d, seed) if d.stratified else {}  # replaces five draws below, still made: the rest keep theirs
    types = []
    for k in range(d.n_types):
        types.append({
            "id": f"auto_{k:02d}", "vClass": "passenger",
            "length": f"{np.clip(rng.normal(4.57, 0.64), 3.4, 6.2):.2f}", "width": "1.80",
            "minGap": f"{_lognormal(rng, d.min_gap_m):.2f}", "tau": f"{_lognormal(rng, d.tau_s):.2f}",
            "accel": f"{_lognormal(rng, d.accel_mps2):.2f}", "decel": f"{_lognormal(rng, d.decel_mps2):.2f}",
            "lcSpeedGain": f"{np.exp(np.log(d.lc_speed_gain[0]) + d.lc_speed_gain[1] * rng.standard_normal()):.2f}",
            "lcCooperative": f"{rng.uniform(*d.lc_cooperative):.2f}",
            "speedFactor": f"normc({sf_mean},{sf_sd},0.5,1.5)",
            "probability": f"{auto_share / d.n_types:.6f}",
        })
        types[-1].update({key: f"{v[k]:.2f}" for key, v in strata.items()})
        if d.lc_keep_right is not None:
            types[-1]["lcKeepRight"] = f"{d.lc_keep_right:.2f}"
        if d.lc_strategic is not None:
            types[-1]["lcStrategic"] = f"{d.lc_strategic:.2f}"
    if settings.hov_share > 0:  # the same drivers in high-occupancy vehicles (ids stay ``auto_...``)
        for t in list(types):
            p = float(t["probability"])
            types.append(dict(t, id=t["id"].replace("auto_", "auto_hov"), vClass="hov", probability=f"{p * settings.hov_share:.6f}"))
            t["probability"] = f"{p * (1 - settings.hov_share):.6f}"
    for k in range(3):
        types.append({
            "id": f"truck_{k}", "vClass": "truck", "length": f"{rng.uniform(12.0, 20.0):.2f}", "width": "2.50",
            "minGap": "2.50", "tau": f"{rng.uniform(1.2, 1.8):.2f}", "accel": "1.00", "decel": "2.50",
            "maxSpeed": "25.0", "lcSpeedGain": "0.30", "lcCooperative": "1.00",
            "speedFactor": "normc(0.95,0.05,0.5,1.2)", "probability": f"{settings.truck_share / 3:.6f}",
        })
    types.append({
        "id": "moto_0", "vClass": "motorcycle", "length": "2.20", "width": "0.80", "minGap": "1.50",
        "tau": "0.90", "accel": "3.50", "decel": "4.00", "lcSpeedGain": "2.00", "lcCooperative": "0.50",
        "speedFactor": "normc(1.1,0.1,0.5,1.5)", "probability": f"{settings.moto_share:.6f}",
    })
    for t in types:  # the calibrated drivers' IDM exponent and action step on the autos; trucks and motorcycles keep 4
        auto = t["id"].startswith("auto")
        delta = f"{d.idm_delta:g}" if auto else "4"
        lc_model = "LC2013" if d.lateral_resolution_m is None else "SL2015"  # the sublane model's own
        t.update({"carFollowModel": "IDM", "delta": delta, "emergencyDecel": "9.0", "laneChangeModel": lc_model})
        if auto and d.action_step_s is not None:
            t["actionStepLength"] = f"{d.action_step_s:.1f}"
        if auto:
            t.update(behaviour_attrs(d))
    return types


PARAM_PREFIX = "param:"
"""A vType dict key ``param:KEY`` is written as the child ``<param key="KEY" value=.../>``
(SUMO reads device settings from a vType's generic parameters)."""


LC_ATTRS = (("lc_assertive", "lcAssertive"), ("lc_impatience", "lcImpatience"), ("lc_sigma", "lcSigma"),
            ("lc_speed_gain_right", "lcSpeedGainRight"), ("lc_overtake_right", "lcOvertakeRight"))
"""Driver-distribution fields written as the autos' lane-change attributes of the same value."""


def behaviour_attrs(d) -> dict[str, str]:
    """The autos' behaviour settings of a driver distribution as vType attributes and
    ``param:`` keys (:data:`PARAM_PREFIX`): the driver-state device and its error process, and
    LC2013's assertiveness, impatience and lateral imperfection; only those set."""
    out = {}
    for field, attr in LC_ATTRS:
        if getattr(d, field) is not None:
            out[attr] = f"{getattr(d, field):.3f}"
    if d.awareness is not None:
        out[PARAM_PREFIX + "has.driverstate.device"] = "true"
        out[PARAM_PREFIX + "device.driverstate.initialAwareness"] = f"{d.awareness:.3f}"
        for field, key in (("error_time_scale", "errorTimeScaleCoefficient"), ("error_noise", "errorNoiseIntensityCoefficient")):
            if getattr(d, field) is not None:
                out[PARAM_PREFIX + "device.driverstate." + key] = f"{getattr(d, field):.3f}"
    return out


def vtype_row(t: dict) -> str:
    """One ``<vType>`` element of a vType dict: attributes, and a ``<param>`` child per
    :data:`PARAM_PREFIX` key."""
    attrs = {k: v for k, v in t.items() if not k.startswith(PARAM_PREFIX)}
    params = [(k[len(PARAM_PREFIX):], v) for k, v in t.items() if k.startswith(PARAM_PREFIX)]
    if not params:
        return f"    <vType {_attrs(**attrs)}/>"
    kids = "".join(f"\n      <param {_attrs(key=k, value=v)}/>" for k, v in params)
    return f"    <vType {_attrs(**attrs)}>{kids}\n    </vType>"


def _route_parts(site: SiteSpec, settings: PeriodSettings, seed: int):
    """What both route writers start from: the driver-type rows, the first and last segments,
    the off- and on-ramps, and the through lanes' shares (summing to 1)."""
    rows = ['  <vTypeDistribution id="mix">']
    rows += [vtype_row(t) for t in driver_types(settings, seed)]
    rows.append("  </vTypeDistribution>")
    share = np.asarray(settings.lane_share, float)
    return (rows, site.segments[0], site.segments[-1], [r for r in site.ramps if r.kind == "off"],
            [r for r in site.ramps if r.kind == "on"], share / share.sum())


def write_routes(site: SiteSpec, settings: PeriodSettings, seed: int, end_s: float, path: Path) -> Path:
    """Driver types and Poisson flows per through lane and per ramp, to ``path``."""
    rows, first, last, off, on, share = _route_parts(site, settings, seed)
    for lane_no, s in zip(site.main_lanes, share):
        idx = first.lanes.index(lane_no)
        vph = settings.main_vph * s
        # the two right lanes send offramp_share of their vehicles to the off-ramp
        to_off = settings.offramp_share * vph if off and idx < 2 else 0.0
        rows.append(_flow(f"main_L{lane_no}", first.name, last.name, vph - to_off, idx, end_s, MAIN_DEPART_POS))
        if to_off > 0:
            rows.append(_flow(f"main_L{lane_no}_off", first.name, off[0].name, to_off, idx, end_s, MAIN_DEPART_POS))
    for ramp in on:
        weave = 0.2 if off else 0.0
        rows.append(_flow(f"{ramp.name}_main", ramp.name, last.name, settings.onramp_vph * (1 - weave), 0, end_s))
        if weave:
            rows.append(_flow(f"{ramp.name}_off", ramp.name, off[0].name, settings.onramp_vph * weave, 0, end_s))
    _xml(path, "routes", rows)
    return path


def replay_intervals(replay: Replay, warmup_s: float, end_s: float) -> list[tuple[str, float, float, int]]:
    """(name, begin s, end s, index) of each interval of the replay's flows in simulation time:
    the warm-up (index -1) up to ``warmup_s - lead_s``, then one per recorded minute, each
    ``lead_s`` before the minute it is counted in; clipped to [0, ``end_s``], empty ones dropped."""
    start = warmup_s - replay.lead_s
    out = [("w", 0.0, start, -1)]
    out += [(f"m{k:02d}", start + k * replay.interval_s, start + (k + 1) * replay.interval_s, k)
            for k in range(len(replay.main_vph))]
    clipped = [(n, max(0.0, b), min(end_s, e), k) for n, b, e, k in out]
    return [c for c in clipped if c[2] > c[1]]


def write_replay_routes(site: SiteSpec, settings: PeriodSettings, seed: int, end_s: float, replay: Replay,
                        path: Path) -> Path:
    """Driver types and the replay's flows: per through lane and per recorded minute the minute's
    mainline entries times the lane's share, evenly spaced; the on-ramp entries and off-ramp exits
    of each minute where the site has the ramps (as :func:`write_routes`, the two right lanes feed
    the off-ramp and a fifth of the on-ramp's vehicles weave to it). Each stream's count is
    rounded on its running total, so no fraction of a vehicle is lost from minute to minute."""
    rows, first, last, off, on, share = _route_parts(site, settings, seed)
    expected: dict[str, float] = {}  # stream -> vehicles due so far
    placed: dict[str, int] = {}  # stream -> vehicles written so far

    def counted(stream: str, name: str, src: str, dst: str, vph: float, lane: int, begin: float, end: float,
                depart_pos: str = "base") -> str:
        """A flow of this interval's vehicles of ``stream``, evenly spaced over [begin, end)."""
        expected[stream] = expected.get(stream, 0.0) + max(0.0, vph) * (end - begin) / 3600.0
        n = int(round(expected[stream])) - placed.get(stream, 0)
        if n <= 0:
            return ""
        placed[stream] = placed.get(stream, 0) + n
        return "  <flow " + _attrs(id=f"{stream}_{name}", type="mix", begin=f"{begin:.2f}", end=f"{end:.2f}", number=n,
                                   **{"from": src}, to=dst, departLane=lane, departSpeed="max",
                                   departPos=depart_pos) + "/>"

    def at(series: tuple[float, ...], k: int, warm: float) -> float:
        return warm if k < 0 else (series[k] if k < len(series) else 0.0)

    for name, begin, end, k in replay_intervals(replay, settings.warmup_s, end_s):
        main = at(replay.main_vph, k, replay.warmup_main_vph)
        to_off = at(replay.offramp_vph, k, replay.warmup_offramp_vph) if off else 0.0
        for lane_no, s in zip(site.main_lanes, share):
            idx = first.lanes.index(lane_no)
            vph = main * s
            lane_off = min(vph, 0.5 * to_off) if off and idx < 2 else 0.0
            rows.append(counted(f"main_L{lane_no}", name, first.name, last.name, vph - lane_off, idx, begin, end,
                                MAIN_DEPART_POS))
            if off and idx < 2:
                rows.append(counted(f"main_L{lane_no}_off", name, first.name, off[0].name, lane_off, idx, begin, end,
                                    MAIN_DEPART_POS))
        for ramp in on:
            vph = at(replay.onramp_vph, k, replay.warmup_onramp_vph)
            weave = 0.2 if off else 0.0
            rows.append(counted(f"{ramp.name}_main", name, ramp.name, last.name, vph * (1 - weave), 0, begin, end))
            if weave:
                rows.append(counted(f"{ramp.name}_off", name, ramp.name, off[0].name, vph * weave, 0, begin, end))
    _xml(path, "routes", rows)  # intervals in time order: SUMO reads flows sorted by begin
    return path


def write_speed_signs(site: SiteSpec, settings: PeriodSettings, replay: Replay, end_s: float, path: Path) -> Path:
    """The replay's variable speed sign on every lane of ``replay.speed_edge``, stepping as
    :meth:`sumo_scenarios.replay.Replay.sign_steps` says."""
    seg = next(s for s in _bottlenecked(site, settings) if s.name == replay.speed_edge)
    lanes = " ".join(f"{seg.name}_{i}" for i in range(len(seg.lanes)))
    rows = [f"  <variableSpeedSign {_attrs(id='replay_end', lanes=lanes)}>"]
    rows += [f'    <step {_attrs(time=f"{t:.2f}", speed=f"{v:.2f}")}/>'
             for t, v in replay.sign_steps(settings.warmup_s, end_s)]
    rows.append("  </variableSpeedSign>")
    _xml(path, "additional", rows)
    return path


NETWORK_VERSION = 2
"""Bumped whenever the networks or the way traffic is inserted change, so calibration rounds made
on another version are set aside instead of being compared with new ones (2: a loading stretch
upstream with ``random_free`` insertion)."""

MAIN_DEPART_POS = "random_free"
"""Where mainline vehicles enter the first (loading) segment: any free position along it. With
``base`` (the edge's start) SUMO's insertion check for IDM drivers admits only ~1,400 veh/h per
lane, below the US-101 flows (measured: section flow stuck at ~7,000 veh/h whatever the demand,
8,750 veh/h with ``random_free`` at the same demand)."""


def _flow(fid: str, src: str, dst: str, vph: float, lane: int, end_s: float, depart_pos: str = "base") -> str:
    if vph < 0.5:  # no demand: no flow (an exponential period needs a positive rate)
        return ""
    rate = vph / 3600.0  # vehicles per second
    return "  <flow " + _attrs(
        id=fid, type="mix", begin="0", end=f"{end_s:.1f}", period=f"exp({rate:.6f})",
        **{"from": src}, to=dst, departLane=lane, departSpeed="max", departPos=depart_pos,
    ) + "/>"


def lane_shapes(net_file: Path) -> dict[str, np.ndarray]:
    """Every lane of a built network (junction-internal ones included): id -> (P, 2) shape, SUMO x/y."""
    return {lane_id: np.array([[float(v) for v in p.split(",")[:2]] for p in shape.split()])
            for lane_id, shape in re.findall(r'<lane id="([^"]+)"[^>]*? shape="([^"]+)"', Path(net_file).read_text())}


def build_scenario(
    site: SiteSpec, settings: PeriodSettings, seed: int, minutes: float, directory: Path, replay: Replay | None = None
) -> Scenario:
    """Write network, routes and configuration for one run into ``directory`` (with ``replay``,
    the recorded boundaries' flows and speed sign instead of stationary demand)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    end_s = settings.warmup_s + minutes * 60.0
    net = write_network(site, settings, directory)
    add = None
    if replay is None:
        routes = write_routes(site, settings, seed, end_s, directory / "site.rou.xml")
    else:
        routes = write_replay_routes(site, settings, seed, end_s, replay, directory / "site.rou.xml")
        if replay.control == "sign":
            add = write_speed_signs(site, settings, replay, end_s, directory / "site.add.xml")
        elif replay.control not in CONTROLS:
            raise ValueError(f"replay control {replay.control!r}: not one of {', '.join(CONTROLS)}")
    additional = f'\n    <additional-files value="{add.name}"/>' if add is not None else ""
    res = settings.drivers.lateral_resolution_m  # sublanes move vehicles laterally themselves
    duration = settings.drivers.lane_change_duration_s or LANE_CHANGE_DURATION_S
    lateral = (f'<lanechange.duration value="{duration}"/>' if res is None else
               f'<lateral-resolution value="{res:.2f}"/>')
    sel = directory / "section_edges.txt"
    sel.write_text("".join(f"edge:{e}\n" for e in site.section_edges()))
    cfg = directory / "site.sumocfg"
    body = f"""<configuration>
  <input>
    <net-file value="{net.name}"/>
    <route-files value="{routes.name}"/>{additional}
  </input>
  <time>
    <begin value="0"/>
    <end value="{end_s:.1f}"/>
    <step-length value="{STEP_LENGTH_S}"/>
  </time>
  <processing>
    {lateral}
    <collision.action value="warn"/>
    <collision.mingap-factor value="0"/>
    <time-to-teleport value="120"/>
  </processing>
  <random_number>
    <seed value="{seed}"/>
  </random_number>
  <report>
    <no-step-log value="true"/>
    <no-warnings value="true"/>
    <duration-log.disable value="true"/>
  </report>
</configuration>
"""
    tmp = cfg.with_suffix(".sumocfg.tmp")
    tmp.write_text(body)
    tmp.replace(cfg)
    return Scenario(site, settings, seed, end_s, directory, net, routes, cfg, sel, replay, add)
