"""Run a study: load its data, run every missing cell (each its own resumable unit writing its own
result file, per-window errors and checkpoint) on an executor, then render the tables from the
result files of the run's own cells alone.

The catalogue of studies and presets is :mod:`study.catalogue`, the data :mod:`study.data`, the
cells, their keys and results :mod:`study.cells`, the tables :mod:`study.tables`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from gen.executor import ExecutorSpec, map_units
from gen.ngsim.noise import NGSIM_NOISE_ROWS, NOISE_MODELS
from gen.output import write_text_atomic
from gen.scenes import Scenes
from model import registry
from model.checkpoint import load_checkpoint
from model.evaluate import domain_accuracy, domain_auc, ego_errors
from model.metrics import TrajectoryMetrics
from model.precision import pick_device, resolve
from model.train import config_dict, train
from study.catalogue import NOISE_MODEL, PRESETS, StudyConfig, preset_train_config
from study.cells import CellJob, CellResult, cell_data, cell_dir, cell_key, cells, same_key, volume_source_batch
from study.curves import write_curve
from study.data import StudyData, data_digests, load_domains, splits_summary
from study.paired import ErrorSums, WindowErrors
from study.probe import domain_probe
from study.splits import vehicle_keys
from study.store import keep_cell, restore_cell, store_run
from study.tables import render

PARTS = ("source_test", "target_test")


def _evaluate(model, norm, sc: Scenes) -> tuple[dict, WindowErrors]:
    d2, scored = ego_errors(model, sc, norm)
    m = TrajectoryMetrics(sc.future, sc.dt_s)
    m.update_sq(d2, scored)
    res = m.compute()
    res["vehicles"] = int(len(np.unique(vehicle_keys(sc)))) if len(sc) else 0
    return res, WindowErrors(d2, scored, vehicle_keys(sc), sc.frame.astype(np.int64), sc.dt_s)


def run_cell(job: CellJob, data: StudyData) -> CellResult:
    """Train and evaluate one cell into ``job.dir``; returns its result (also written there)."""
    cfg, cell, d = job.cfg, job.cell, job.dir
    d.mkdir(parents=True, exist_ok=True)
    cd = cell_data(cell, data)
    # training time over every invocation that trained the cell (the checkpoint stays free of it,
    # so a cell's files hold the same bytes for the same seed)
    wall_f = d / "train_wall_s.json"
    before = float(json.loads(wall_f.read_text())["train_wall_s"]) if wall_f.is_file() else 0.0
    t1 = time.perf_counter()

    def trained_s(_entry=None) -> float:
        s = before + time.perf_counter() - t1
        write_text_atomic(wall_f, json.dumps({"train_wall_s": s}) + "\n")
        return s

    res = train(cell.model, job.model_config, cd.train, cd.val, job.train_config, d / "model.pt", domain=cd.domain,
                labelled=cd.labelled, data={"study": cfg.study, "setting": cell.setting, "labelled": cell.labelled,
                                            "source": data.source.provenance, "target": data.target.provenance},
                progress=job.progress, on_epoch=trained_s)
    wall = trained_s() if res.wall_s > 0 else before
    model, norm, _ = load_checkpoint(d / "model.pt")
    t2 = time.perf_counter()
    tests = {}
    for part, split in zip(PARTS, (data.source, data.target)):
        tests[part], err = _evaluate(model, norm, split.test)
        err.save(d / f"{part}_errors.npz")
        ErrorSums.of(err).save(d / f"{part}_sums.npz")  # the results store's form
    out = CellResult(cell, d, tests["source_test"], tests["target_test"], key=job.key, train_data=cd.info,
                     epochs=res.epochs_run, log=res.history, train_wall_s=wall)
    if model.adversarial:
        both = Scenes.concat([data.source.test, data.target.test])
        dom = np.r_[np.zeros(len(data.source.test)), np.ones(len(data.target.test))]
        out.domain_accuracy_test = domain_accuracy(model, both, dom, norm)
        out.domain_auc_test = domain_auc(model, both, dom, norm)
    probe = domain_probe(model, (data.source.val, data.target.val), (data.source.test, data.target.test), norm)
    if probe is not None:
        out.domain_probe = asdict(probe)
    out.eval_wall_s = time.perf_counter() - t2
    write_curve(d, res.history)
    out.write()
    return out


def run_cell_unit(data: StudyData, job: CellJob) -> CellResult:
    """One missing cell as a unit of the executor (:mod:`gen.executor`): trains and evaluates into
    ``job.dir`` in place (:func:`run_cell`) and returns the result. ``data`` is sent to each worker
    once."""
    print(f"{job.tag} {job.cell.title()}", file=sys.stderr, flush=True)
    result = run_cell(job, data)
    if job.cfg.store is not None:  # stored as it finishes: a run stopped before its end keeps its finished cells
        keep_cell(Path(job.cfg.store), job.cfg.out, job.dir)
    return result


def _announce(cfg: StudyConfig, data: StudyData) -> None:
    """The data's one line on stderr: windows per split and the leak shares."""
    lk = ", ".join(f"{k.replace('_', ' ')} {v['windows']:.1%} of {v['test_windows']} windows "
                   f"({v['duplicated_windows']:.1%} duplicated)" for k, v in data.leaks.items())
    print(f"study {cfg.study}: source {data.source.provenance}: {len(data.source.train)} training / {len(data.source.val)} "
          f"validation / {len(data.source.test)} test windows; target {data.target.provenance}: {len(data.target.train)} / "
          f"{len(data.target.val)} / {len(data.target.test)}"
          + (f"; simulated augmentation {len(data.augment)}" if data.augment is not None else "")
          + f"; leak share (test windows seen in training or validation): {lk}", file=sys.stderr)


def _finished(job: CellJob) -> CellResult | None:
    """The cell's result where its directory holds a finished one under its key (restored from the
    results store first, where the run has one), else None."""
    d = job.dir
    if job.cfg.store is not None:  # a cell another machine finished: its small files, from the store
        restore_cell(Path(job.cfg.store), job.cfg.out, d, job.key)
    done = d / "result.json"
    if done.exists() and all((d / f"{part}_errors.npz").exists() or (d / f"{part}_sums.npz").exists() for part in PARTS):
        r = json.loads(done.read_text())
        if same_key(r.get("key"), job.key):
            if job.cfg.store is not None:  # finished here by a run that stopped before storing it
                keep_cell(Path(job.cfg.store), job.cfg.out, d, replace=False)
            return CellResult.from_dict(r, d)
    return None


def plan(cfg: StudyConfig, digests: dict, precision: str, progress: bool) -> list[CellJob]:
    """The job of every cell of the study, in order (``dir`` relative to where ``cfg.out`` is)."""
    preset = PRESETS[cfg.preset]
    todo = cells(cfg)
    jobs = []
    for i, cell in enumerate(todo):
        mcfg = registry.make_config(cell.model, registry.SIZES[preset.sizes][cell.model])
        tc = replace(preset_train_config(preset, cfg.teacher_forcing, precision, cell.model), seed=cell.seed)
        tc = replace(tc, source_batch=volume_source_batch(cell, tc.batch_size))
        key = cell_key(cfg, cell, digests, mcfg, tc)
        jobs.append(CellJob(cfg, cell, cell_dir(cfg.out, cell, key), key, mcfg, tc, progress, f"[{i + 1}/{len(todo)}]"))
    return jobs


def run_study(cfg: StudyConfig, progress: bool = True, executor: ExecutorSpec | None = None) -> Path:
    """Run every missing cell, then render the tables. Returns the output directory.

    ``executor`` (a :class:`gen.executor.ExecutorSpec`, default local and serial) runs the missing
    cells; each writes its own directory in place, so the executor never changes a file."""
    t0 = time.perf_counter()
    data = load_domains(cfg)
    _announce(cfg, data)
    precision = resolve(PRESETS[cfg.preset].precision, pick_device("auto"))
    executor = executor or ExecutorSpec()
    # progress bars: one serial worker only
    progress = progress and executor.kind == "local" and (executor.workers or 1) <= 1
    jobs = plan(cfg, data_digests(data), precision, progress)
    results = [_finished(job) for job in jobs]
    missing = [replace(job, dir=job.dir.absolute()) for job, r in zip(jobs, results) if r is None]
    outs = iter(map_units(executor, run_cell_unit, missing, shared=data, torch=True, outputs=cfg.out,
                          gpu=lambda job: registry.build(job.cell.model, job.model_config, 1).trainable))
    # a result as the run reports it: its directory as the cell's own path under cfg.out
    results = [r if r is not None else replace(next(outs), dir=job.dir) for job, r in zip(jobs, results)]
    render(cfg.out, run_summary(cfg, data, precision, time.perf_counter() - t0), results)
    if cfg.store is not None:
        store_run(cfg.out, Path(cfg.store))
    return cfg.out


def run_summary(cfg: StudyConfig, data: StudyData, precision: str, wall_s: float) -> dict:
    """What ``tables.json`` says of the run: its settings, splits, leaks and wall time."""
    base_tc = preset_train_config(PRESETS[cfg.preset], cfg.teacher_forcing, precision)
    return {"study": cfg.study, "preset": cfg.preset, "preset_settings": asdict(PRESETS[cfg.preset]),
            "labelled": cfg.labelled, "seeds": cfg.seeds, "models": cfg.models, "teacher_forcing": cfg.teacher_forcing,
            "ngsim": [str(p) for p in cfg.ngsim], "augment_levels": cfg.augment_levels, "volume": cfg.volume,
            "thin_source": cfg.thin_source, "noisy_source": cfg.noisy_source,
            **({"observation_noise": {**NOISE_MODELS[NOISE_MODEL].record(), "fitted_on": NGSIM_NOISE_ROWS}}
               if cfg.noisy_source else {}), "precision": precision, "train_config": config_dict(base_tc),
            "selection": "target", "splits": splits_summary(data), "leaks": data.leaks, "wall_s": wall_s}
