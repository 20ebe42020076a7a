"""Executor benchmark: one small study's cells on 1 and 2 workers, locally and on a local Ray
instance, in one script run, printed as walls and speed-ups; plus Ray's own cost (starting the
instance, and the overhead per task of no-op tasks).

    python bench/executor_bench.py [--models lstm] [--seeds 4] [--steps-per-epoch 60] [--noop 200]

The cells are the quick preset's (1-minute simulated cross-period domains, tiny models) trained
for 4 epochs of ``--steps-per-epoch`` steps (the quick preset's 12 make cells of a few seconds,
which measures process start-up more than cells): each configuration trains the same cells into a
fresh directory beside one shared data cache, so every row does the same work. Torch threads follow the executor's rule (one
worker: every core; two: one thread each).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def cell_jobs(cfg, data, preset):
    """The study's cells as the runner's executor units (as :func:`study.runner.run_study` makes them)."""
    from model import registry
    from model.precision import pick_device, resolve
    from study.catalogue import preset_train_config
    from study.cells import CellJob, cell_dir, cell_key, cells
    from study.data import data_digests

    digests = data_digests(data)
    precision = resolve(preset.precision, pick_device("auto"))
    todo = cells(cfg)
    jobs = []
    for i, cell in enumerate(todo):
        mcfg = registry.make_config(cell.model, registry.SIZES[preset.sizes][cell.model])
        tc = replace(preset_train_config(preset, cfg.teacher_forcing, precision, cell.model), seed=cell.seed)
        key = cell_key(cfg, cell, digests, mcfg, tc)
        jobs.append(CellJob(cfg, cell, cell_dir(cfg.out, cell, key).absolute(), key, mcfg, tc, False, f"[{i + 1}/{len(todo)}]"))
    return jobs


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--models", default="lstm")
    p.add_argument("--seeds", type=int, default=4, help="cells per model (training seeds 0..N-1)")
    p.add_argument("--steps-per-epoch", type=int, default=60, help="training steps per epoch of each cell (4 epochs)")
    p.add_argument("--noop", type=int, default=200, help="no-op tasks timed for Ray's overhead per task")
    a = p.parse_args(argv)
    import ray

    from gen.executor import ExecutorSpec, _noop, cores, map_units
    from study.catalogue import PRESETS, StudyConfig
    from study.data import load_domains
    from study.runner import run_cell_unit

    preset = replace(PRESETS["quick"], steps_per_epoch=a.steps_per_epoch)

    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        base = StudyConfig(study="cross-period", out=td / "data", models=a.models.split(","), seeds=list(range(a.seeds)),
                           preset="quick")
        t = time.perf_counter()
        data = load_domains(base)
        print(f"data: {len(data.source.train)} + {len(data.target.train)} training windows ({time.perf_counter() - t:.1f} s)",
              file=sys.stderr)
        rows, ray_start = {}, 0.0
        for kind, workers in (("local", 1), ("local", 2), ("ray", 1), ("ray", 2)):
            if kind == "ray" and not ray.is_initialized():  # started after the local rows, which it would slow
                t = time.perf_counter()
                ray.init(num_cpus=cores(), include_dashboard=False, logging_level="ERROR")
                ray_start = time.perf_counter() - t
            cfg = replace(base, out=td / f"{kind}-{workers}")
            jobs = cell_jobs(cfg, data, preset)
            t = time.perf_counter()
            map_units(ExecutorSpec(kind, workers=workers), run_cell_unit, jobs, shared=data, torch=True)
            rows[kind, workers] = (len(jobs), time.perf_counter() - t)
            print(f"{kind} x {workers}: {len(jobs)} cells in {rows[kind, workers][1]:.1f} s", file=sys.stderr)
        t = time.perf_counter()
        map_units(ExecutorSpec(), _noop, range(a.noop))
        serial = time.perf_counter() - t
        t = time.perf_counter()
        map_units(ExecutorSpec("ray", workers=2), _noop, range(a.noop))
        on_ray = time.perf_counter() - t
        ray.shutdown()
    print(f"cross-period quick cells ({a.models}, seeds 0..{a.seeds - 1}, {preset.epochs} x {preset.steps_per_epoch} steps), "
          f"{cores()} cores, {os.cpu_count()} CPUs seen:")
    print("| executor | workers | cells | wall s | speed-up over 1 worker |")
    print("|---|---|---|---|---|")
    for (kind, workers), (n, wall) in rows.items():
        print(f"| {kind} | {workers} | {n} | {wall:.1f} | {rows[kind, 1][1] / wall:.2f} x |")
    print(f"ray, 1 worker against local, 1 worker: {rows['local', 1][1] / rows['ray', 1][1]:.2f} x; "
          f"2 workers: {rows['local', 2][1] / rows['ray', 2][1]:.2f} x")
    print(f"Ray: starting a local instance {ray_start:.1f} s; {a.noop} no-op tasks, 2 in flight, "
          f"{on_ray / a.noop * 1e3:.1f} ms per task (in this process: {serial / a.noop * 1e6:.1f} us)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
