"""Run a built scenario and turn the recording into the canonical trajectory table.

SUMO itself writes the floating-car data (parquet, restricted to the section's edges and junctions).
A run without a control from Python is the ``sumo`` binary, its teleports read from its warnings
and its collisions from its collision output (:func:`run_binary`); a replay whose end speed is
imposed from Python (:class:`EndSpeedControl`, :class:`EndSpeedTracker`) is stepped at 0.1 s by
libsumo, which notes every vehicle that teleports or collides (:func:`run_libsumo`).
:func:`fcd_to_table` is the adapter from SUMO's frame (straight network along +x, left road edge at
y = 0) to NGSIM's coordinates. Letting SUMO write the rows is what lets a run cost little more
than bare ``sumo``.
"""

from __future__ import annotations

import functools
import re
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gen.table import FRAME_DT_S, V_CLASS, categorical, conform, derive_leaders
from sumo_scenarios.build import Scenario, driver_types, find_binary

FCD_ATTRIBUTES = "x,y,speed,acceleration,lane,type"


@dataclass
class RunStats:
    """Counts from one simulation run."""

    teleported: set[str] = field(default_factory=set)
    collided: set[str] = field(default_factory=set)
    inserted: int = 0
    teleports: int = 0
    collisions: int = 0
    emergency_braking: int = 0
    waiting_to_insert: int = 0
    sign_shown: list[tuple[float, float]] = field(default_factory=list)
    """A replay's tracking sign (control ``"track"``): (simulation time s, speed shown m/s) of
    every step; empty otherwise. Not a count: kept out of :meth:`to_dict`."""

    def to_dict(self) -> dict:
        return {
            "vehicles_inserted": self.inserted,
            "teleports": self.teleports,
            "collisions": self.collisions,
            "emergency_braking": self.emergency_braking,
            "waiting_to_insert_at_end": self.waiting_to_insert,
            "vehicles_teleported": len(self.teleported),
            "vehicles_collided": len(self.collided),
        }


def _internal_edges(net_file: Path) -> list[str]:
    """The network's junction-internal edges (``function="internal"``), sorted."""
    import sumolib.xml

    return sorted({e.id for e in sumolib.xml.parse(str(net_file), "edge")
                   if e.getAttributeSecure("function") == "internal"})


def sumo_command(scenario: Scenario, fcd_file: Path | None, stats_file: Path | None) -> list[str]:
    """The sumo command line of a recorded run (the same for libsumo and the bare binary)."""
    cmd = [find_binary("sumo"), *scenario.sumo_args()]
    if fcd_file is not None:
        cmd += [
            "--fcd-output", str(fcd_file),
            "--fcd-output.acceleration", "true",
            "--fcd-output.attributes", FCD_ATTRIBUTES,
            "--fcd-output.filter-edges.input-file", str(scenario.section_edges_file),
            "--device.fcd.begin", f"{scenario.settings.warmup_s:.1f}",
        ]
    if stats_file is not None:
        cmd += ["--statistic-output", str(stats_file)]
    return cmd


def write_selection(scenario: Scenario) -> set[str]:
    """Section edges plus every junction-internal edge, so tracks have no gap at segment joints;
    written for SUMO's FCD filter and returned as a set of edge ids (the live loop filters alike)."""
    edges = list(scenario.site.section_edges()) + _internal_edges(scenario.net_file)
    scenario.section_edges_file.write_text("\n".join(f"edge:{e}" for e in edges) + "\n")
    return set(edges)


def run_sumo(scenario: Scenario, fcd_file: Path, progress: bool = True) -> RunStats:
    """Run ``scenario`` to its end, writing FCD to ``fcd_file``; return its counts. A run with a
    control stepped from Python (a replay's tracking sign or vehicle speeds) goes through libsumo;
    every other run through the ``sumo`` binary, which steps the same simulation 5-20 % faster than
    libsumo in this process (``bench/gen_bench.py``)."""
    if steps_a_control(scenario):
        return run_libsumo(scenario, fcd_file, progress)
    return run_binary(scenario, fcd_file, progress)


_TELEPORT = re.compile(r"Teleporting vehicle '([^']*)'")
_STEP = re.compile(rb"Step #(\d+(?:\.\d+)?)")


def run_binary(scenario: Scenario, fcd_file: Path, progress: bool = True) -> RunStats:
    """Run ``scenario`` with the ``sumo`` binary, writing FCD to ``fcd_file``; return its counts,
    the teleported vehicles read from its warnings and the collided ones from its collision
    output (what libsumo's per-step lists give, :func:`run_libsumo`)."""
    write_selection(scenario)
    stats = RunStats()
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        stats_file, log, collisions = td / "stats.xml", td / "warnings.txt", td / "collisions.xml"
        cmd = sumo_command(scenario, fcd_file, stats_file) + [
            "--no-warnings", "false", "--error-log", str(log), "--collision-output", str(collisions)]
        if progress:
            cmd += ["--no-step-log", "false", "--step-log.period", "10"]  # piped output comes in 4 KB: ~70 sim s a chunk
        rc = _run_process(cmd, td / "stderr.txt", scenario if progress else None)
        if rc != 0:
            tail = (td / "stderr.txt").read_text(errors="replace").strip().splitlines()[-3:]
            raise RuntimeError(f"sumo exited with {rc}: {' / '.join(tail)}")
        _read_incidents(log, collisions, stats)
        _read_statistics(stats_file, stats)
    return stats


def _run_process(cmd: list[str], stderr: Path, progress: Scenario | None) -> int:
    """``cmd``'s exit code, its stderr written to ``stderr``; with ``progress`` (the scenario it
    runs) a bar follows its step log. An interrupt kills it: the run is not left behind."""
    with open(stderr, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if progress is not None else subprocess.DEVNULL, stderr=err)
        try:
            if progress is not None:
                _follow_step_log(proc, progress)
            return proc.wait()
        finally:
            if proc.poll() is None:  # interrupted: the run is not left behind
                proc.kill()
                proc.wait()


def _follow_step_log(proc: subprocess.Popen, scenario: Scenario) -> None:
    """A progress bar of simulated seconds, moved by the step log ``sumo`` pipes to ``proc``'s
    stdout, until that ends; the bar is cleared however it ends."""
    from tqdm import tqdm

    bar = tqdm(total=int(scenario.end_s), unit="sim s", leave=False,
               desc=f"{scenario.site.name} {scenario.settings.period} s{scenario.seed}")
    try:
        while chunk := proc.stdout.read1(4096):
            steps = _STEP.findall(chunk)
            if steps:
                bar.update(int(float(steps[-1])) - bar.n)
    finally:
        bar.close()


def _read_incidents(log: Path, collisions: Path, stats: RunStats) -> None:
    """The teleported vehicles from ``sumo``'s warnings log and the collided ones from its
    collision output, into ``stats``."""
    if log.exists():
        stats.teleported.update(_TELEPORT.findall(log.read_text(errors="replace")))
    if collisions.exists() and collisions.stat().st_size > 0:
        for c in ET.parse(collisions).getroot().iter("collision"):
            stats.collided.update(v for v in (c.get("collider"), c.get("victim")) if v)


def run_libsumo(scenario: Scenario, fcd_file: Path, progress: bool = True) -> RunStats:
    """Step ``scenario`` with libsumo to its end, writing FCD to ``fcd_file``; return its counts."""
    import libsumo

    write_selection(scenario)
    stats = RunStats()
    with tempfile.TemporaryDirectory() as td:
        stats_file = Path(td) / "stats.xml"
        libsumo.start(sumo_command(scenario, fcd_file, stats_file))
        bar = None
        try:
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=int(scenario.end_s), unit="sim s", desc=f"{scenario.site.name} {scenario.settings.period} s{scenario.seed}", leave=False)
            control = _step_to_end(scenario, stats, bar)
        finally:
            if bar is not None:
                bar.close()  # cleared before an error or interrupt message is printed
            libsumo.close()
        if isinstance(control, EndSpeedTracker):
            stats.sign_shown = control.shown
        _read_statistics(stats_file, stats)
    return stats


CONTROL_EVERY = 10
"""Steps between two updates of a replay's end-speed control (1 s at 0.1 s steps)."""


def _step_to_end(scenario: Scenario, stats: RunStats, bar) -> "EndSpeedControl | EndSpeedTracker | None":
    """Step the started libsumo run to the scenario's end (its end-speed control applied every
    second), the teleported and collided vehicles into ``stats``; returns the control."""
    import libsumo

    steps = int(round(scenario.end_s / 0.1))
    sim = libsumo.simulation
    control = end_control(scenario)
    if control is not None:
        control.apply(0.0)  # the first step before the first second
    for k in range(steps):
        sim.step()
        if control is not None and k % CONTROL_EVERY == CONTROL_EVERY - 1:
            control.apply((k + 1) * 0.1)
        tp = sim.getStartingTeleportIDList()
        if tp:
            stats.teleported.update(tp)
        co = sim.getCollidingVehiclesIDList()
        if co:
            stats.collided.update(co)
        if bar is not None and k % 100 == 99:
            bar.update(10)
    return control


def steps_a_control(scenario: Scenario) -> bool:
    """Whether a run of ``scenario`` needs a control stepped from Python: a replay other than
    its ``"sign"`` (SUMO runs the sign file itself)."""
    return scenario.replay is not None and scenario.replay.control != "sign"


def end_control(scenario: Scenario) -> "EndSpeedControl | EndSpeedTracker | None":
    """The control libsumo applies while it steps ``scenario`` (libsumo started): none where
    :func:`steps_a_control` says so."""
    if not steps_a_control(scenario):
        return None
    rp = scenario.replay
    return EndSpeedControl(scenario) if rp.control == "vehicles" else EndSpeedTracker(scenario)


class EndSpeedControl:
    """A replay's speed at the section's end imposed on the vehicles of the stretch downstream
    of it (:class:`sumo_scenarios.replay.Replay`, control ``"vehicles"``): each vehicle there is
    given the replayed speed of the moment (``vehicle.setSpeed``: no faster than its car
    following allows, its desired speed untouched), and released when it leaves the stretch."""

    def __init__(self, scenario: Scenario):
        rp = scenario.replay
        self.edge = rp.speed_edge
        self.steps = rp.sign_steps(scenario.settings.warmup_s, scenario.end_s)  # (time s, m/s)
        self.next = 0
        self.speed: float | None = None
        self.held: set[str] = set()

    def apply(self, t_s: float) -> None:
        """Bring the control up to simulation time ``t_s``."""
        import libsumo

        changed = False
        while self.next < len(self.steps) and self.steps[self.next][0] <= t_s + 1e-9:
            self.speed = self.steps[self.next][1]
            self.next += 1
            changed = True
        if self.speed is None:
            return
        here = set(libsumo.edge.getLastStepVehicleIDs(self.edge))
        for vid in (here if changed else here - self.held):
            libsumo.vehicle.setSpeed(vid, self.speed)
        for vid in self.held - here:
            try:
                libsumo.vehicle.setSpeed(vid, -1.0)  # back to its own driving
            except libsumo.TraCIException:  # it has left the network
                pass
        self.held = here


class EndSpeedTracker:
    """A replay's sign on the stretch downstream of the section that follows the replayed speed
    by what the vehicles there drive (:class:`sumo_scenarios.replay.Replay`, control ``"track"``).

    A sign lowers the drivers' desired speed, and IDM drivers run well below a low desired speed
    (the sqrt(1 - (v/v0)^delta) term), so a sign showing the replayed speed leaves the stretch
    slower than the road was. The tracker shows the replayed speed times a ratio instead. At the
    end of each of the replay's speed steps the ratio is multiplied by (replayed / measured) to the
    power ``Replay.track_gain`` (measured: the vehicle-weighted mean speed on the stretch, or on its
    first ``Replay.track_measure_m`` metres where that is set, sampled every second of the step; a
    step without a vehicle there leaves the ratio), within
    ``Replay.track_ratio``; the sign shows between ``Replay.min_speed_mps`` and the stretch's speed
    limit, and where it is held at either the ratio is set back to what it shows (no wind-up while
    the limit holds it). A step is applied at the first control call at or after its time (every
    whole second of simulation, and at 0 s). The measure is the stretch downstream of the
    section, never the section itself."""

    def __init__(self, scenario: Scenario):
        """Built once libsumo runs ``scenario`` (it reads the stretch's speed limit)."""
        import libsumo

        rp = scenario.replay
        self.edge = rp.speed_edge
        self.limit = max(libsumo.lane.getMaxSpeed(f"{self.edge}_{i}")
                         for i in range(libsumo.edge.getLaneNumber(self.edge)))
        self.min_speed = rp.min_speed_mps
        self.gain = rp.track_gain
        self.measure_m = rp.track_measure_m
        self.ratio_range = tuple(rp.track_ratio)
        self.steps = rp.sign_steps(scenario.settings.warmup_s, scenario.end_s)  # (time s, m/s)
        self.next = 0
        self.ratio = 1.0
        self.target: float | None = None
        self.v_sum = 0.0
        self.n = 0
        self.shown: list[tuple[float, float]] = []
        """(simulation time s, speed shown m/s) of every step of the sign."""

    def _sample(self) -> None:
        """Add this step's speeds on the stretch (near its upstream end where ``measure_m`` says)."""
        import libsumo

        if self.measure_m > 0:  # the vehicles near the stretch's upstream end only
            near = [vid for vid in libsumo.edge.getLastStepVehicleIDs(self.edge)
                    if libsumo.vehicle.getLanePosition(vid) <= self.measure_m]
            for vid in near:
                self.v_sum += libsumo.vehicle.getSpeed(vid)
                self.n += 1
        elif n := libsumo.edge.getLastStepVehicleNumber(self.edge):
            self.v_sum += n * libsumo.edge.getLastStepMeanSpeed(self.edge)
            self.n += n

    def apply(self, t_s: float) -> None:
        """Sample the stretch's speed and bring the sign up to simulation time ``t_s``."""
        import libsumo

        self._sample()
        lo, hi = self.ratio_range
        while self.next < len(self.steps) and self.steps[self.next][0] <= t_s + 1e-9:
            if self.target is not None and self.n:
                measured = max(self.v_sum / self.n, 0.1)
                self.ratio = min(hi, max(lo, self.ratio * (self.target / measured) ** self.gain))
            self.v_sum, self.n = 0.0, 0
            t, self.target = self.steps[self.next]
            self.next += 1
            shown = min(self.limit, max(self.min_speed, self.target * self.ratio))
            self.ratio = min(hi, max(lo, shown / self.target))  # held by the limit: no wind-up
            libsumo.edge.setMaxSpeed(self.edge, shown)
            self.shown.append((t, round(shown, 3)))


def _read_statistics(path: Path, stats: RunStats) -> None:
    root = ET.parse(path).getroot()
    veh = root.find("vehicles")
    tel = root.find("teleports")
    saf = root.find("safety")
    stats.inserted = int(veh.get("inserted", 0)) if veh is not None else 0
    stats.waiting_to_insert = int(veh.get("waiting", 0)) if veh is not None else 0
    stats.teleports = int(tel.get("total", 0)) if tel is not None else 0
    if saf is not None:
        stats.collisions = int(saf.get("collisions", 0))
        stats.emergency_braking = int(saf.get("emergencyBraking", 0))


@dataclass
class IdState:
    """Numbering kept across calls of the adapter (the live loop adapts frame after frame): SUMO
    id -> NGSIM-style integer, and the reverse."""

    ids: dict[str, int] = field(default_factory=dict)
    sids: list[str] = field(default_factory=list)
    """SUMO ids in numbering order: ``sids[n - 1]`` is vehicle ``n`` (the reverse of ``ids``)."""


@functools.lru_cache(maxsize=16)
def _internal_lane_map(net_file: str, mtime_ns: int) -> dict[str, str]:
    """Junction-internal lane -> the normal lane it leads from (``via`` of each connection)."""
    import sumolib.xml

    return {c.via: f"{c.attr_from}_{c.fromLane}"  # sumolib names the attribute ``from`` attr_from
            for c in sumolib.xml.parse(net_file, "connection") if c.hasAttribute("via")}


def adapter_maps(scenario: Scenario) -> tuple[dict[str, float], dict[str, tuple[float, float, int]]]:
    """(SUMO lane -> NGSIM lane, vType -> (length, width, NGSIM class)) of a scenario. A
    junction-internal lane takes the NGSIM lane it leads from: SUMO changes no lanes on a junction,
    so that is the lane the vehicle was in."""
    site = scenario.site
    lane_map = {k: float(v) for k, v in site.lane_map().items()}
    net = scenario.net_file
    internal = _internal_lane_map(str(net), net.stat().st_mtime_ns) if net.exists() else {}
    lane_map.update({k: lane_map[v] for k, v in internal.items() if v in lane_map})
    types = {t["id"]: (float(t["length"]), float(t["width"]),
                       V_CLASS[t["id"].split("_")[0].replace("moto", "motorcycle")])
             for t in driver_types(scenario.settings, scenario.seed)}
    return lane_map, types


def _vehicle_numbers(codes: np.ndarray, names: np.ndarray, frame: np.ndarray, state: IdState | None) -> np.ndarray:
    """(len(names),) int32 vehicle id of each SUMO id ``names[j]`` (rows' codes ``codes``, at
    ``frame``): numbered by first appearance, ties by SUMO id; with ``state``, carried over from
    earlier calls and extended."""
    first = np.full(len(names), np.iinfo(np.int64).max)
    np.minimum.at(first, codes, frame)
    order = np.lexsort((np.arange(len(names)), first))  # by first frame, ties by SUMO id
    num = np.empty(len(names), np.int32)
    if state is None:
        num[order] = np.arange(1, len(names) + 1)
    else:
        ids = state.ids
        for j in order:
            n = ids.get(names[j])
            if n is None:
                n = ids[names[j]] = len(ids) + 1
                state.sids.append(names[j])
            num[j] = n
    return num


def adapt_fcd(t_s: np.ndarray, sid: np.ndarray, x: np.ndarray, y: np.ndarray, speed: np.ndarray,
              accel: np.ndarray, lane: np.ndarray, vtype: np.ndarray, scenario: Scenario,
              flagged: set[str] = frozenset(), state: IdState | None = None, maps=None) -> dict[str, np.ndarray]:
    """The adapter's core on plain arrays (SUMO's FCD columns): canonical columns (NGSIM
    coordinates, SI units, canonical dtypes) of the rows inside the section, in input order and
    without ``location``/``period``. :func:`fcd_to_table` and the live loop both use it.

    Vehicle ids are numbered by first appearance (ties by SUMO id), as NGSIM numbers them; with
    ``state`` the numbering carries over from earlier calls; ``maps`` (:func:`adapter_maps`) may be
    passed by a caller adapting the same scenario many times."""
    site = scenario.site
    local_y = np.asarray(x, np.float64) - site.origin_x_m
    keep = (local_y > 0.0) & (local_y <= site.section_length_m)  # the upstream edge itself is outside
    if not keep.all():
        local_y, t_s, sid, y, speed, accel, lane, vtype = (
            a[keep] for a in (local_y, np.asarray(t_s), np.asarray(sid), np.asarray(y), np.asarray(speed),
                              np.asarray(accel), np.asarray(lane), np.asarray(vtype)))
    frame = np.rint((np.asarray(t_s, np.float64) - scenario.settings.warmup_s) / FRAME_DT_S).astype(np.int64)

    # strings are factorised once; everything after works on integer codes
    codes, names = pd.factorize(np.asarray(sid, object), sort=True)
    vehicle_id = _vehicle_numbers(codes, names, frame, state)[codes]

    lane_map, types = adapter_maps(scenario) if maps is None else maps
    lcodes, lnames = pd.factorize(np.asarray(lane, object))
    lane_no = np.array([lane_map.get(n, np.nan) for n in lnames], np.float64)[lcodes]
    tcodes, tnames = pd.factorize(np.asarray(vtype, object))
    spec = np.array([types[n] for n in tnames], np.float64).reshape(-1, 3)[tcodes]
    is_flagged = np.isin(names, np.array(sorted(flagged), dtype=object)) if flagged else np.zeros(len(names), bool)
    f32 = np.float32
    n = len(frame)
    return {  # canonical dtypes directly, so conform() has nothing to copy
        "vehicle_id": vehicle_id.astype(np.int32),
        "frame": frame.astype(np.int32),
        "time_s": frame * FRAME_DT_S,
        "local_x_m": (-np.asarray(y, np.float64)).astype(f32),
        "local_y_m": local_y.astype(f32),
        "speed_mps": np.asarray(speed, f32),
        "accel_mps2": np.asarray(accel, f32),
        "lane_id": lane_no,
        "length_m": spec[:, 0].astype(f32),
        "width_m": spec[:, 1].astype(f32),
        "v_class": spec[:, 2].astype(np.int8),
        "preceding_id": np.zeros(n, np.int32),
        "following_id": np.zeros(n, np.int32),
        "space_headway_m": np.full(n, np.nan, f32),
        "time_headway_s": np.full(n, np.nan, f32),
        "flagged": is_flagged[codes],
    }


def fcd_to_table(fcd: pd.DataFrame, scenario: Scenario, flagged: set[str], state: IdState | None = None,
                 leaders: bool = True) -> pd.DataFrame:
    """Adapter: SUMO FCD rows -> canonical trajectory table (NGSIM coordinates, SI units), sorted
    by vehicle and frame, with leaders derived (see :func:`adapt_fcd`)."""
    site = scenario.site
    cols = adapt_fcd(fcd["timestep_time"].to_numpy(), fcd["vehicle_id"].to_numpy(), fcd["vehicle_x"].to_numpy(),
                     fcd["vehicle_y"].to_numpy(), fcd["vehicle_speed"].to_numpy(),
                     fcd["vehicle_acceleration"].to_numpy(), fcd["vehicle_lane"].to_numpy(),
                     fcd["vehicle_type"].to_numpy(), scenario, flagged, state)
    n = len(cols["frame"])
    vids, frame = cols["vehicle_id"].astype(np.int64), cols["frame"].astype(np.int64)
    order = np.argsort(vids * (int(frame.max(initial=0)) + 1) + frame, kind="stable")
    # the columns put in (vehicle, frame) order before the frame is built: one take per column
    df = pd.DataFrame({"location": categorical(site.name, n), "period": categorical(scenario.settings.period, n),
                       **{k: v[order] for k, v in cols.items()}})
    # lanes unknown to the site (none on the shipped networks) take the vehicle's lane before or after
    df["lane_id"] = _fill_within(df["lane_id"].to_numpy(), df["vehicle_id"].to_numpy())
    df = df.dropna(subset=["lane_id"])
    df["lane_id"] = df["lane_id"].to_numpy().astype(np.int8)
    table = conform(df)
    return derive_leaders(table, copy=False) if leaders else table  # the table is this call's own


def _fill_within(values: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Junction-internal lanes have no NGSIM lane: carry each vehicle's last lane forward (and its
    next lane backward for a first row), never across vehicles. Rows sorted by group."""
    n = len(values)
    ok = ~np.isnan(values)
    idx = np.where(ok, np.arange(n), -1)
    last = np.maximum.accumulate(idx)
    fwd = np.where((last >= 0) & (group[np.maximum(last, 0)] == group), values[np.maximum(last, 0)], np.nan)
    idx_b = np.where(ok, np.arange(n), n)
    nxt = np.minimum.accumulate(idx_b[::-1])[::-1]
    nb = np.minimum(nxt, n - 1)
    bwd = np.where((nxt < n) & (group[nb] == group), values[nb], np.nan)
    return np.where(ok, values, np.where(np.isnan(fwd), bwd, fwd))


def record(scenario: Scenario, progress: bool = True, state: IdState | None = None) -> tuple[pd.DataFrame, RunStats]:
    """Run ``scenario`` (:func:`run_sumo`: the ``sumo`` binary, or libsumo where a control is
    stepped) and return its canonical trajectory table and counts (``state``, if given, receives
    the SUMO id -> vehicle id numbering)."""
    with tempfile.TemporaryDirectory() as td:
        fcd_file = Path(td) / "fcd.parquet"
        stats = run_sumo(scenario, fcd_file, progress=progress)
        fcd = pd.read_parquet(fcd_file) if fcd_file.exists() and fcd_file.stat().st_size > 0 else None
    if fcd is None or "vehicle_id" not in fcd.columns or fcd["vehicle_id"].notna().sum() == 0:  # no vehicle was out
        from gen.table import empty_table

        return empty_table(), stats
    return fcd_to_table(fcd, scenario, stats.teleported | stats.collided, state), stats


def record_with_ids(location: str, period: str, seed: int, minutes: float, warmup_s: float | None = None):
    """A SUMO-only recording of a period and its SUMO id -> vehicle id map (closed-loop baseline)."""
    import dataclasses

    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    settings = resolve_period(location, period)
    if warmup_s is not None:
        settings = dataclasses.replace(settings, warmup_s=warmup_s)
    state = IdState()
    with tempfile.TemporaryDirectory() as td:
        table, _ = record(build_scenario(get_site(location), settings, seed, minutes, Path(td)), False, state)
    return table, state.ids
