"""Run a built scenario with libsumo and turn the recording into the canonical trajectory table.

SUMO itself writes the floating-car data (parquet, restricted to the section's edges and junctions)
while libsumo steps the simulation at 0.1 s and notes every vehicle that teleports or collides;
:func:`fcd_to_table` is the adapter from SUMO's frame (straight network along +x, left road edge at
y = 0) to NGSIM's coordinates. Letting SUMO write the rows keeps the per-step Python work to two
calls, which is what lets a run cost little more than bare ``sumo``.
"""

from __future__ import annotations

import re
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
    text = net_file.read_text()
    return sorted(set(re.findall(r'<edge id="(:[^"]+)" function="internal"', text)))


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


def write_selection(scenario: Scenario) -> None:
    """Section edges plus every junction-internal edge, so tracks have no gap at segment joints."""
    sel = [f"edge:{e}" for e in scenario.site.section_edges()] + [f"edge:{e}" for e in _internal_edges(scenario.net_file)]
    scenario.section_edges_file.write_text("\n".join(sel) + "\n")


def run_libsumo(scenario: Scenario, fcd_file: Path, progress: bool = True) -> RunStats:
    """Step ``scenario`` with libsumo to its end, writing FCD to ``fcd_file``; return its counts."""
    import libsumo

    write_selection(scenario)
    stats = RunStats()
    with tempfile.TemporaryDirectory() as td:
        stats_file = Path(td) / "stats.xml"
        libsumo.start(sumo_command(scenario, fcd_file, stats_file))
        try:
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=int(scenario.end_s), unit="sim s", desc=f"{scenario.site.name} {scenario.settings.period} s{scenario.seed}", leave=False)
            steps = int(round(scenario.end_s / 0.1))
            sim = libsumo.simulation
            for k in range(steps):
                sim.step()
                tp = sim.getStartingTeleportIDList()
                if tp:
                    stats.teleported.update(tp)
                co = sim.getCollidingVehiclesIDList()
                if co:
                    stats.collided.update(co)
                if bar is not None and k % 100 == 99:
                    bar.update(10)
            if bar is not None:
                bar.close()
        finally:
            libsumo.close()
        _read_statistics(stats_file, stats)
    return stats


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
    """Numbering kept across calls of :func:`fcd_to_table` (the live loop adapts a rolling buffer
    frame after frame): SUMO id -> NGSIM-style integer, and each vehicle's last mainline lane."""

    ids: dict[str, int] = field(default_factory=dict)
    sids: list[str] = field(default_factory=list)
    """SUMO ids in numbering order: ``sids[n - 1]`` is vehicle ``n`` (the reverse of ``ids``)."""
    last_lane: dict[int, float] = field(default_factory=dict)


def fcd_to_table(fcd: pd.DataFrame, scenario: Scenario, flagged: set[str], state: IdState | None = None,
                 leaders: bool = True) -> pd.DataFrame:
    """Adapter: SUMO FCD rows -> canonical trajectory table (NGSIM coordinates, SI units).

    Vehicle ids become integers numbered by first appearance in the section (ties by SUMO id), as
    NGSIM numbers them; rows on junction-internal lanes take the vehicle's last mainline lane.
    With ``state`` the numbering and last lanes carry over from earlier calls (and are updated).
    """
    site = scenario.site
    warm = scenario.settings.warmup_s
    x = fcd["vehicle_x"].to_numpy(np.float64)
    local_y = x - site.origin_x_m
    keep = (local_y > 0.0) & (local_y <= site.section_length_m)  # the upstream edge itself is outside
    fcd = fcd.loc[keep]
    local_y = local_y[keep]
    t = fcd["timestep_time"].to_numpy(np.float64) - warm
    frame = np.rint(t / FRAME_DT_S).astype(np.int64)

    # strings are factorised once; everything after works on integer codes
    codes, names = pd.factorize(fcd["vehicle_id"].to_numpy(), sort=True)
    first = np.full(len(names), np.iinfo(np.int64).max)
    np.minimum.at(first, codes, frame)
    order = np.lexsort((np.arange(len(names)), first))  # by first frame, ties by SUMO id
    num = np.empty(len(names), np.int32)
    if state is None:
        num[order] = np.arange(1, len(names) + 1)
    else:
        for j in order:
            sid = str(names[j])
            if sid not in state.ids:
                state.ids[sid] = len(state.ids) + 1
                state.sids.append(sid)
            num[j] = state.ids[sid]
    vehicle_id = num[codes]

    lane_map = site.lane_map()
    lcodes, lnames = pd.factorize(fcd["vehicle_lane"].to_numpy())
    lane = np.array([lane_map.get(str(n), np.nan) for n in lnames], np.float64)[lcodes]
    types = {t["id"]: t for t in driver_types(scenario.settings, scenario.seed)}
    tcodes, tnames = pd.factorize(fcd["vehicle_type"].to_numpy())
    length = np.array([float(types[c]["length"]) for c in tnames], np.float32)[tcodes]
    width = np.array([float(types[c]["width"]) for c in tnames], np.float32)[tcodes]
    vclass = np.array([V_CLASS[c.split("_")[0].replace("moto", "motorcycle")] for c in tnames], np.int8)[tcodes]
    is_flagged = np.isin(names, np.array(sorted(flagged), dtype=object)) if flagged else np.zeros(len(names), bool)

    f32 = np.float32
    df = pd.DataFrame({  # canonical dtypes directly, so conform() has nothing to copy
        "location": categorical(site.name, len(fcd)),
        "period": categorical(scenario.settings.period, len(fcd)),
        "vehicle_id": vehicle_id.astype(np.int32),
        "frame": frame.astype(np.int32),
        "time_s": frame * FRAME_DT_S,
        "local_x_m": (-fcd["vehicle_y"].to_numpy(np.float64)).astype(f32),
        "local_y_m": local_y.astype(f32),
        "speed_mps": fcd["vehicle_speed"].to_numpy(f32),
        "accel_mps2": fcd["vehicle_acceleration"].to_numpy(f32),
        "lane_id": lane,
        "length_m": length,
        "width_m": width,
        "v_class": vclass,
        "preceding_id": np.zeros(len(fcd), np.int32),
        "following_id": np.zeros(len(fcd), np.int32),
        "space_headway_m": np.full(len(fcd), np.nan, f32),
        "time_headway_s": np.full(len(fcd), np.nan, f32),
        "flagged": is_flagged[codes],
    })
    order = np.argsort(vehicle_id.astype(np.int64) * (int(frame.max(initial=0)) + 1) + frame, kind="stable")
    df = df.iloc[order].reset_index(drop=True)
    lanes = df["lane_id"].to_numpy()
    vids = df["vehicle_id"].to_numpy()
    if state is not None and state.last_lane:
        # a vehicle's first buffered rows on a junction take its lane from before the buffer
        first_row = np.r_[True, vids[1:] != vids[:-1]]
        fill = first_row & np.isnan(lanes)
        lanes = lanes.copy()
        lanes[fill] = [state.last_lane.get(int(v), np.nan) for v in vids[fill]]
    lanes = _fill_within(lanes, vids)
    df["lane_id"] = lanes
    df = df.dropna(subset=["lane_id"])
    df["lane_id"] = df["lane_id"].to_numpy().astype(np.int8)
    if state is not None:
        last_row = np.r_[vids[1:] != vids[:-1], True]
        ok = last_row & ~np.isnan(lanes)
        state.last_lane.update(zip(vids[ok].tolist(), lanes[ok].tolist()))
    table = conform(df)
    return derive_leaders(table) if leaders else table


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
    """Run ``scenario`` with libsumo and return its canonical trajectory table and counts
    (``state``, if given, receives the SUMO id -> vehicle id numbering)."""
    with tempfile.TemporaryDirectory() as td:
        fcd_file = Path(td) / "fcd.parquet"
        stats = run_libsumo(scenario, fcd_file, progress=progress)
        fcd = pd.read_parquet(fcd_file) if fcd_file.exists() and fcd_file.stat().st_size > 0 else None
    if fcd is None or len(fcd) == 0:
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
