"""Live-loop benchmark on the congested I-80 period, this machine's CPU: per-step latency of scene
building plus prediction (p50, p95) against the number of vehicles in the section, and the
real-time factor of the whole loop, for constant velocity (every 0.2 s) and the adapted
GCN-Transformer at the paper's size (every 1 s, and every 0.2 s over a shorter stretch).
Targets: constant velocity >= 20 x real time; the adapted model at one prediction per simulated
second >= 1 x real time.

    python bench/live_bench.py [--minutes 2] [--da-s 30] [--da-fast-s 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--da-s", type=float, default=30.0, help="simulated seconds for the adapted model at 1 s")
    p.add_argument("--da-fast-s", type=float, default=10.0, help="simulated seconds for the adapted model at 0.2 s")
    p.add_argument("--warmup-s", type=float, default=300.0)
    a = p.parse_args(argv)
    import dataclasses

    from gen.scenes import WindowConfig, extract_scenes
    from gen.sumo_run import record
    from model import registry
    from model.checkpoint import load_checkpoint
    from model.train import TrainConfig, train
    from study.live import LiveConfig, run_scenario
    from sumo_scenarios import build_scenario, get_site, resolve_period

    site = get_site("i80")
    settings = dataclasses.replace(resolve_period("i80", "congested"), warmup_s=a.warmup_s)
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        sc = build_scenario(site, settings, 0, 1.0, td / "warm")
        table, _ = record(sc, progress=False)
        scenes = extract_scenes(table, WindowConfig())
        cks = {}
        for name in ("const_vel", "gcn_transformer_da"):
            train(name, registry.make_config(name), scenes, scenes,
                  TrainConfig(epochs=1, steps_per_epoch=1), td / f"{name}.pt", progress=False)
            cks[name] = td / f"{name}.pt"
        # the floor: libsumo stepping the same scenario with no subscription and no Python work
        scn = build_scenario(site, settings, 0, a.minutes, td / "bare")
        bare = _bare_rtf(scn)
        print(f"bare libsumo, same scenario: {bare:.2f} x real time over the recorded {a.minutes * 60:.0f} s")
        runs = [("const_vel", 0.2, a.minutes), ("gcn_transformer_da", 1.0, a.da_s / 60), ("gcn_transformer_da", 0.2, a.da_fast_s / 60)]
        print(f"I-80 congested, {a.warmup_s:.0f} s warm-up; one process, {__import__('torch').get_num_threads()} torch threads")
        print(f"{'model':20s} {'every':>6s} {'sim s':>6s} {'RTF':>7s} {'p50 ms':>8s} {'p95 ms':>8s} {'vehicles':>9s}")
        for name, every, minutes in runs:
            model, norm, ck = load_checkpoint(cks[name])
            scn = build_scenario(site, settings, 0, minutes, td / f"run-{name}-{every}")
            res = run_scenario(LiveConfig(cks[name], predict_every_s=every, progress=False, overlay_s=0), scn, model, norm, ck)
            rec_s = minutes * 60
            # real-time factor of the recorded part: simulated seconds per wall second, warm-up excluded
            lat = np.asarray(res.step_latency_ms)
            veh = np.asarray(res.section_vehicles)
            print(f"{name:20s} {every:6.1f} {rec_s:6.0f} {res.rtf:7.2f} {np.percentile(lat, 50):8.1f} "
                  f"{np.percentile(lat, 95):8.1f} {veh.mean():9.0f}   ({res.rtf / bare:.2f} of bare libsumo)")
            # latency against the number of vehicles in the section: quartile bins of the count
            edges = np.unique(np.percentile(veh, [0, 25, 50, 75, 100]).round())
            parts = []
            for lo, hi in zip(edges[:-1], edges[1:]):
                sel = (veh >= lo) & (veh <= hi)
                if sel.any():
                    parts.append(f"{lo:.0f}-{hi:.0f} veh: p50 {np.percentile(lat[sel], 50):.1f} / "
                                 f"p95 {np.percentile(lat[sel], 95):.1f} ms")
            print(f"{'':20s} " + "; ".join(parts))
    return 0


def _bare_rtf(scenario) -> float:
    """Real-time factor of plain ``simulation.step()`` calls over the recorded part (warm-up excluded)."""
    import time

    import libsumo

    from gen.sumo_run import sumo_command

    libsumo.start(sumo_command(scenario, None, None))
    try:
        warm_steps = int(round(scenario.settings.warmup_s / 0.1))
        for _ in range(warm_steps):
            libsumo.simulation.step()
        t0 = time.perf_counter()
        for _ in range(int(round(scenario.end_s / 0.1)) - warm_steps):
            libsumo.simulation.step()
        wall = time.perf_counter() - t0
    finally:
        libsumo.close()
    return (scenario.end_s - scenario.settings.warmup_s) / wall


if __name__ == "__main__":
    sys.exit(main())
