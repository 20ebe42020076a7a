"""The studies as data: cells (setting x model x seed), each its own resumable unit writing its own
result file and checkpoint; tables render from the result files alone.

Domains come from the user's NGSIM files (``--ngsim``, the paper's protocol) or, without them, from
simulated periods of ``gen-scenes`` -- and every output says which. Splits follow the paper: a third
of the source and half of the target held out for testing, by vehicle.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gen.scenes import Scenes, WindowConfig, extract_scenes, load_scenes
from model import registry
from model.train import TrainConfig, domain_accuracy, evaluate, load_checkpoint, split_by_vehicle, train


@dataclass(frozen=True)
class Domain:
    """One traffic domain: a site and period, real or simulated."""

    location: str
    period: str
    label: str

    def key(self) -> str:
        return f"{self.location}-{self.period}"


STUDIES: dict[str, tuple[Domain, Domain]] = {
    "cross-period": (Domain("i80", "0400-0415", "I-80 4:00-4:15 pm"), Domain("i80", "0500-0515", "I-80 5:00-5:15 pm")),
    "cross-city": (Domain("i80", "0400-0415", "I-80 uncongested"), Domain("us101", "0750-0805", "US-101 uncongested")),
    "sim-to-real": (Domain("us101", "0750-0805", "US-101 uncongested (SUMO)"), Domain("us101", "0750-0805", "US-101 uncongested (NGSIM)")),
}


@dataclass(frozen=True)
class Preset:
    """Data volume and training length of a study run."""

    minutes: float = 15.0
    """Simulated minutes per domain when no real files are given."""
    warmup_s: float = 300.0
    """Simulation warm-up, s."""
    stride_s: float = 8.0
    """Scene stride, s."""
    epochs: int = 100
    """Maximum epochs."""
    max_batches_per_epoch: int = 0
    """Batches per epoch cap (0 = all)."""
    tiny_models: bool = False
    """Use the registry's shrunken model sizes."""
    augment_minutes: float = 15.0
    """Simulated minutes per congestion level for --augment-source."""


PRESETS = {
    "full": Preset(),
    "quick": Preset(minutes=1.0, warmup_s=60.0, stride_s=2.0, epochs=4, max_batches_per_epoch=12, tiny_models=True,
                    augment_minutes=0.5),
}


@dataclass
class StudyConfig:
    """Everything a study run depends on."""

    study: str
    out: Path
    ngsim: list[Path] = field(default_factory=list)
    augment_levels: list[float] = field(default_factory=list)
    models: list[str] = field(default_factory=lambda: list(registry.REGISTRY))
    seeds: int = 3
    preset: str = "full"
    target_labelled_fraction: float = 1.0
    progress: bool = True


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _simulated(domain: Domain, preset: Preset, seed: int, cache: Path, congestion: float | None = None) -> Scenes:
    """Scenes of a simulated period (cached by its settings)."""
    from gen.cli import RunSpec, run_one

    spec = RunSpec(domain.location, None if congestion is not None else domain.period, congestion,
                   preset.minutes if congestion is None else preset.augment_minutes, seed,
                   cache / f"sumo-{domain.key()}-{'c%.2f' % congestion if congestion is not None else 'p'}-s{seed}-{_hash(asdict(preset))}",
                   window=WindowConfig(stride_s=preset.stride_s), progress=False, warmup_s=preset.warmup_s)
    run_one(spec)
    return load_scenes(spec.out)


def _real(domain: Domain, paths: list[Path], preset: Preset, cache: Path) -> Scenes:
    """Scenes of a real period from the user's NGSIM files (cached by file sizes and times)."""
    from gen.ngsim import read_ngsim

    key = _hash({"files": [(str(p), p.stat().st_size, p.stat().st_mtime) for p in paths], "d": asdict(domain), "s": preset.stride_s})
    f = cache / f"ngsim-{domain.key()}-{key}.npz"
    if f.exists():
        return Scenes.load(f)
    table, _ = read_ngsim(paths, domain.location)
    table = table[table["period"].astype(str) == domain.period]
    if len(table) == 0:
        raise ValueError(f"--ngsim files hold no rows of {domain.location} {domain.period}")
    sc = extract_scenes(table, WindowConfig(stride_s=preset.stride_s), source="ngsim")
    f.parent.mkdir(parents=True, exist_ok=True)
    sc.save(f)
    return sc


def load_domains(cfg: StudyConfig) -> dict:
    """Source, target and (optionally) simulated augmentation scenes, with their provenance."""
    preset = PRESETS[cfg.preset]
    cache = cfg.out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    src_d, tgt_d = STUDIES[cfg.study]
    if cfg.study == "sim-to-real":
        if not cfg.ngsim:
            raise ValueError("study sim-to-real needs --ngsim PATH (the real US-101 files or the metric subset)")
        src, tgt = _simulated(src_d, preset, 0, cache), _real(tgt_d, cfg.ngsim, preset, cache)
        prov = {"source": "sumo (simulated)", "target": "ngsim (real)"}
    elif cfg.ngsim:
        src, tgt = _real(src_d, cfg.ngsim, preset, cache), _real(tgt_d, cfg.ngsim, preset, cache)
        prov = {"source": "ngsim (real)", "target": "ngsim (real)"}
    else:
        src, tgt = _simulated(src_d, preset, 0, cache), _simulated(tgt_d, preset, 1, cache)
        prov = {"source": "sumo (simulated: no --ngsim files given)", "target": "sumo (simulated: no --ngsim files given)"}
    aug = None
    if cfg.augment_levels:
        aug = Scenes.concat([_simulated(src_d, preset, 100 + i, cache, lv) for i, lv in enumerate(cfg.augment_levels)])
        prov["augment"] = f"sumo (simulated), {src_d.location} at congestion levels {cfg.augment_levels}"
    return {"source": src, "target": tgt, "augment": aug, "provenance": prov, "domains": (src_d, tgt_d)}


REFERENCE_MODEL = "gcn_transformer"
"""Trained on source only and on target only, as the two ends of the gap adaptation should close."""


def cells(cfg: StudyConfig) -> list[tuple[str, str, int]]:
    settings = ["real-source"] + (["real+sim-source"] if cfg.augment_levels else [])
    out = [(s, m, k) for s in settings for m in cfg.models for k in range(cfg.seeds)]
    if "gcn_transformer_da" in cfg.models:  # references for the share of the gap closed
        out += [(s, REFERENCE_MODEL, k) for s in ("source-only", "target-only") for k in range(cfg.seeds)]
    return out


def run_study(cfg: StudyConfig) -> Path:
    """Run every missing cell, then render the tables. Returns the output directory."""
    t0 = time.perf_counter()
    preset = PRESETS[cfg.preset]
    data = load_domains(cfg)
    src, tgt = data["source"], data["target"]
    s_tr, s_te = split_by_vehicle(src, 1 / 3, 0)
    t_tr, t_te = split_by_vehicle(tgt, 1 / 2, 0)
    counts = {"source_train": len(s_tr), "source_test": len(s_te), "target_train": len(t_tr), "target_test": len(t_te),
              "augment": 0 if data["augment"] is None else len(data["augment"])}
    print(f"study {cfg.study}: source {data['provenance']['source']}: {counts['source_train']} training / "
          f"{counts['source_test']} test scenes; target {data['provenance']['target']}: {counts['target_train']} / "
          f"{counts['target_test']}" + (f"; simulated augmentation {counts['augment']}" if counts["augment"] else ""), file=sys.stderr)
    todo = cells(cfg)
    for i, (setting, name, seed) in enumerate(todo):
        d = cfg.out / "cells" / setting / name / f"seed{seed}"
        if (d / "result.json").exists():
            continue
        print(f"[{i + 1}/{len(todo)}] {setting} {name} seed {seed}", file=sys.stderr)
        d.mkdir(parents=True, exist_ok=True)
        source, target = src.subset(s_tr), tgt.subset(t_tr)
        if setting == "real+sim-source":
            source = Scenes.concat([source, data["augment"]])
        elif setting == "source-only":
            target = None
        elif setting == "target-only":
            source, target = target, None
        mcfg = registry.make_config(name, registry.TINY[name] if preset.tiny_models else None)
        tc = TrainConfig(epochs=preset.epochs, seed=seed, max_batches_per_epoch=preset.max_batches_per_epoch,
                         target_labelled_fraction=cfg.target_labelled_fraction, progress=cfg.progress)
        t1 = time.perf_counter()
        res = train(name, mcfg, source, target, tc, d / "model.pt",
                    data={"study": cfg.study, "setting": setting, **data["provenance"]})
        model, norm, _ = load_checkpoint(d / "model.pt")
        out = {"study": cfg.study, "setting": setting, "model": name, "seed": seed, "provenance": data["provenance"],
               "source_test": evaluate(model, src.subset(s_te), norm), "target_test": evaluate(model, tgt.subset(t_te), norm),
               "epochs": res.epochs_run, "train_wall_s": time.perf_counter() - t1}
        if model.adversarial:
            both = Scenes.concat([src.subset(s_te), tgt.subset(t_te)])
            dom = np.r_[np.zeros(len(s_te)), np.ones(len(t_te))]
            out["domain_accuracy_test"] = domain_accuracy(model, both, dom, norm)
        tmp = d / "result.json.tmp"
        tmp.write_text(json.dumps(out, indent=2, sort_keys=True))
        tmp.replace(d / "result.json")
    from study.tables import render

    render(cfg.out, {"study": cfg.study, "preset": cfg.preset, "counts": counts, "provenance": data["provenance"],
                     "domains": [dataclasses.asdict(x) for x in data["domains"]], "wall_s": time.perf_counter() - t0})
    return cfg.out
