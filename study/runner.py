"""The studies as data: cells (setting x labelled fraction x model x seed), each its own resumable
unit writing its own result file, per-window errors and checkpoint; tables render from the result
files of the run's own cells alone.

Domains come from the user's NGSIM files (``--ngsim``, the paper's protocol) or, without them, from
simulated periods of ``gen-scenes``, and every output says which. Splits (:mod:`study.splits`):
simulated domains train, validate and test on independent simulation seeds; real domains on
contiguous time blocks with a one-window guard (a third of the source and half of the target held
out for testing, as in the paper). Every vehicle with a complete window is the ego of its own scene;
losses and scores are on egos, so each (vehicle, window) is trained and scored once, with its
neighbours as context.

A cell is keyed by everything its result depends on (the scenes it trains and is tested on, the
preset, the labelled fraction, the model and training configs), never by display flags; a cell
with other settings is never reused: it gets its own directory.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from gen.output import write_text_atomic
from gen.scenes import Scenes, WindowConfig, extract_scenes, load_scenes
from model import registry
from model.checkpoint import load_checkpoint
from model.evaluate import domain_accuracy, domain_auc, ego_errors
from model.precision import pick_device, resolve
from model.train import TrainConfig, config_dict, train
from model.metrics import TrajectoryMetrics
from study.curves import write_curve
from study.paired import ErrorSums, WindowErrors
from study.probe import domain_probe
from study.splits import (DomainSplit, duplicate_share, labelled_vehicles, leak_share, mask_unlabelled, seen_positions,
                          seen_vehicle_frames, time_blocks, vehicle_keys)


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

TEST_FRACTION = {"source": 1 / 3, "target": 1 / 2}
"""Share of each real domain's time held out for testing (the paper's shares)."""

SIM_SEEDS = {"source": (0, 1, (2, 3, 4)), "target": (10, 11, (12, 13, 14))}
"""Simulation seeds of the (train, validation, test) runs of a simulated domain: the test set is
three independent runs, so the intervals' bootstrap can resample runs (:mod:`study.paired`)."""

SIMULATED = "sumo (simulated)"
"""The provenance of a simulated domain (a real one names its NGSIM source)."""

AUGMENT_SEED = 100
"""First simulation seed of the augmentation runs (one per congestion level, training only)."""

PROTOCOL_VERSION = 3
"""Part of every cell key and data cache key: raise it when a change to the splits, windows,
training or scoring code changes results under unchanged configs, so no stale cell is reused.
3: the adapted model's classifier built from its own generator (the paired cells start from the
same weights), Ganin's reversal schedule over the whole run, the classifier clipped apart, one
selection rule and a class-balanced domain loss in every study (:data:`SELECTION`)."""

SELECTION = "target validation where labelled, else source"
"""The one selection rule of every study, whatever the target's provenance: a cell with labelled
target windows picks its epoch (and stops) on the target's labelled validation windows alone (the
question is the target's error, and the source's windows would otherwise outnumber them); a cell
without (source-only, labelled share 0) on the source's. The adapted model's domain loss is
class-balanced in every study (:attr:`model.train.TrainConfig.domain_balance`), so its floor is
ln 2 whatever the target's share."""


@dataclass(frozen=True)
class Preset:
    """Data volume and training length of a study run."""

    minutes: float = 15.0
    """Simulated minutes per run when no real files are given."""
    warmup_s: float = 300.0
    """Simulation warm-up, s."""
    stride_s: float = 8.0
    """Seconds between the current frames of a vehicle's windows."""
    val_fraction: float = 0.1
    """Share of a real domain's training time held out (as a later block) for validation."""
    val_windows: int = 0
    """At most this many validation windows per domain, evenly spaced over the validation set
    (0 = all): early stopping scores them after every epoch."""
    test_windows: int = 0
    """At most this many test windows per domain, evenly spaced over the test set (0 = all)."""
    epochs: int = 100
    """Maximum epochs."""
    steps_per_epoch: int = 100
    """Optimiser steps (batches of 128) per epoch, the same for every setting whatever its data."""
    lr: float = 1e-4
    """Adam learning rate (paper: 1e-4), the peak under a cosine schedule."""
    model_lr: tuple[tuple[str, float], ...] = ()
    """``(model, rate)`` pairs: the models whose measured best rate (``study sweep``) differs from
    ``lr``."""
    schedule: str = "constant"
    """Learning-rate schedule (:attr:`model.train.TrainConfig.schedule`)."""
    warmup_steps: int = 0
    """Linear learning-rate warm-up steps before the schedule (:attr:`model.train.TrainConfig.warmup_steps`)."""
    clip_grad_norm: float = 0.0
    """Gradient-norm clipping (0 = none)."""
    sizes: str = "paper"
    """Model sizes: a key of :data:`model.registry.SIZES` (``paper``, ``standard``, ``tiny``)."""
    precision: str = "auto"
    """Training forward-pass precision (:mod:`model.precision`): ``auto`` is resolved on the
    machine (bf16 where it runs fast) before it enters the cell key."""
    augment_minutes: float = 15.0
    """Simulated minutes per congestion level for --augment-source."""
    grl_max: float = 1.0
    """The adapted model's maximum reversal weight (:attr:`model.train.TrainConfig.grl_max`), a
    recipe parameter ``study sweep`` chooses on validation (its ``grl=`` trials)."""
    domain_weight: float = 1.0
    """The adapted model's domain-loss weight (:attr:`model.train.TrainConfig.domain_weight`),
    chosen by ``study sweep`` on validation (its ``dw=`` trials)."""
    stop: str = "patience"
    """Stopping rule (:attr:`model.train.TrainConfig.stop`): ``patience`` or ``plateau`` (train to
    convergence; ``epochs`` x ``steps_per_epoch`` is then only a safety cap)."""
    min_epochs: int = 0
    """No stopping before this many evaluations (:attr:`model.train.TrainConfig.min_epochs`)."""


def preset_train_config(preset: Preset, teacher_forcing: bool, precision: str, model: str | None = None) -> TrainConfig:
    """The training settings of a preset's cells of ``model`` (the seed is the cell's; without a
    model, the preset's common rate); the domain loss class-balanced (:data:`SELECTION`)."""
    lr = dict(preset.model_lr).get(model, preset.lr)
    return TrainConfig(epochs=preset.epochs, lr=lr, schedule=preset.schedule, warmup_steps=preset.warmup_steps,
                       clip_grad_norm=preset.clip_grad_norm,
                       steps_per_epoch=preset.steps_per_epoch, teacher_forcing=teacher_forcing, precision=precision,
                       grl_max=preset.grl_max, domain_weight=preset.domain_weight, stop=preset.stop,
                       min_epochs=preset.min_epochs, domain_balance=True)


PRESETS = {
    "full": Preset(),
    "standard": Preset(minutes=15.0, warmup_s=300.0, stride_s=2.0, epochs=8, steps_per_epoch=50, lr=1e-3, schedule="cosine",
                         warmup_steps=40, clip_grad_norm=1.0, val_windows=2000, test_windows=20000, sizes="standard", precision="fp32"),
    # train to convergence: the standard data and sizes, a constant rate after the warm-up, an
    # evaluation every 100 steps until the validation Average has not improved by 1 % over the last
    # 20 % of evaluations (at least 10 of them); 6000 steps only a safety cap
    "converged": Preset(minutes=15.0, warmup_s=300.0, stride_s=2.0, epochs=60, steps_per_epoch=100, lr=1e-3,
                        schedule="constant", warmup_steps=40, clip_grad_norm=1.0, val_windows=2000, test_windows=20000,
                        sizes="standard", precision="fp32", stop="plateau", min_epochs=10),
    "quick": Preset(minutes=1.0, warmup_s=60.0, stride_s=2.0, epochs=4, steps_per_epoch=12, lr=1e-3, sizes="tiny", precision="fp32",
                    augment_minutes=0.5),
}

SETTINGS = {
    "source+target": "trained on the source and the target training sets (target labels: the labelled vehicles)",
    "source+sim+target": "as source+target, plus simulated source-site trajectories at several congestion levels",
    "source-only": "trained on the source training set alone",
    "target-only": "trained on the labelled target vehicles alone",
}
"""What each setting trains on."""

THINNED = "thinned-source+target"
"""The setting of ``--thin-source``: source + target, the source's neighbourhoods thinned to the
target's density (:meth:`StudyData.thin_keep`, :meth:`gen.scenes.Scenes.thin_neighbours`)."""

THIN_MODELS = ("gcn_transformer", "gcn_transformer_da")
"""The models of the thinned setting: the interacting reference and its adapted form."""

REFERENCE_MODEL = "gcn_transformer"
"""Trained on source only, on target only and on both without adaptation: the references the
adapted model (``gcn_transformer_da``) is compared with."""


@dataclass
class StudyConfig:
    """Everything a study run's results depend on."""

    study: str
    """The study: cross-period, cross-city or sim-to-real."""
    out: Path
    """Output directory: tables, cells, the data cache."""
    ngsim: list[Path] = field(default_factory=list)
    """The user's NGSIM files (the real domains, the paper's protocol); without them the domains are
    simulated."""
    augment_levels: list[float] = field(default_factory=list)
    """Congestion levels in [0, 1] of simulated source-site runs added to training, given as
    ``sumo[:L1,L2,...]`` (``sumo`` alone: 0.2, 0.5, 0.8)."""
    models: list[str] = field(default_factory=lambda: list(registry.REGISTRY))
    """Registry names of the models, comma-separated."""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Training seeds of every cell, comma-separated."""
    preset: str = "full"
    """Data volume, model sizes and training length: full (15-minute domains, paper sizes, up to 100
    epochs), standard (15-minute domains, the sizes and recipe of the measured sweep, 400 steps) or
    quick (1-minute domains, tiny models, seconds of training)."""
    labelled: list[float] = field(default_factory=lambda: [0.0, 0.1, 1.0])
    """Labelled shares of the target vehicles, each in [0, 1], comma-separated; the others' futures
    are masked everywhere. The default is the paper's regime, a target "with limited data": none,
    a tenth and all of its vehicles labelled."""
    teacher_forcing: bool = False
    """Ablation: train every model with teacher forcing (default: every model free-running)."""
    volume: list[float] = field(default_factory=list)
    """The data-volume curve instead of the settings: the labelled target training windows plus K
    times as many simulated source-site windows, for each K given (e.g. 0,1,3,10,30), for the
    adapted GCN-Transformer and the LSTM among --models; early stopping on the target's validation
    windows. Each step of a K > 0 cell trains on a batch of target windows, as K = 0's do, plus as
    many simulated ones (:func:`volume_source_batch`)."""
    cache: Path | None = None
    """Directory of the simulated runs and real-data windows; results do not depend on it, so
    studies may share one."""
    store: Path | None = None
    """A results store (a directory committed in the repository, e.g. ``results/<run>``): finished
    cells found there under the same key are copied in, not rerun, and every cell this run
    finishes is written to it (:mod:`study.store`: results, error sums and curves, no checkpoint)."""
    thin_source: bool = False
    """Add the setting thinned-source+target for the GCN-Transformer and its adapted form: the
    simulated source's neighbourhoods thinned to the target training scenes' mean vehicles per
    scene (each source vehicle hidden as a neighbour in every scene with one probability), the
    same windows otherwise."""


@dataclass(frozen=True)
class Cell:
    """One trained model: a setting, a labelled share (None where no target label is used), a
    model and a seed."""

    setting: str
    model: str
    seed: int
    labelled: float | None

    def title(self) -> str:
        lab = "" if self.labelled is None else f", labelled {self.labelled:g}"
        return f"{self.setting}{lab}, {self.model}, seed {self.seed}"


@dataclass
class StudyData:
    """The study's split domains and where they came from."""

    source: DomainSplit
    target: DomainSplit
    augment: Scenes | None
    """Simulated augmentation scenes (training only), or None."""
    augment_label: str = ""
    leaks: dict = field(default_factory=dict)
    """Test set -> :func:`study.splits.leak_share` against every training and validation scene."""

    def thin_keep(self) -> float:
        """The share of source vehicles kept as neighbours in thinned-source+target: the target
        training scenes' mean neighbours per scene over the source's (at most 1)."""
        def neighbours(sc: Scenes) -> float:
            return float((sc.agent_id[:, 1:] > 0).sum(1).mean()) if len(sc) else 0.0

        src = neighbours(self.source.train)
        return 1.0 if src <= 0 else min(1.0, neighbours(self.target.train) / src)


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def same_key(stored, key: dict) -> bool:
    """Whether a key read back from a result file is ``key``: compared as JSON holds it (a tuple
    is stored as a list), so a finished result is found again after a restart."""
    return stored == json.loads(json.dumps(key, sort_keys=True, default=str))


def scenes_digest(sc: Scenes | None) -> str:
    """Content hash of scenes (what a cell's result depends on)."""
    h = hashlib.sha256()
    if sc is not None:
        for f in sorted(fields(sc), key=lambda f: f.name):
            v = np.asarray(getattr(sc, f.name))
            h.update(f.name.encode())
            h.update(np.ascontiguousarray(v.astype("U24") if v.dtype.kind == "U" else v).tobytes())
        h.update(f"{sc.history}/{sc.dt_s}".encode())
    return h.hexdigest()[:16]


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _simulated(domain: Domain, preset: Preset, seed: int, cache: Path, congestion: float | None = None) -> Scenes:
    """Scenes of one simulated run (cached under a name keyed by its settings)."""
    from gen.simulate import RunSpec, run_one

    minutes = preset.minutes if congestion is None else preset.augment_minutes
    tag = f"c{congestion:.2f}" if congestion is not None else "p"
    key = _hash({"minutes": minutes, "warmup_s": preset.warmup_s, "stride_s": preset.stride_s})
    spec = RunSpec(domain.location, None if congestion is not None else domain.period, congestion, minutes, seed,
                   cache / f"sumo-{domain.key()}-{tag}-s{seed}-{key}", window=WindowConfig(stride_s=preset.stride_s),
                   progress=False, warmup_s=preset.warmup_s)
    run_one(spec)
    return load_scenes(spec.out)


def _real(domain: Domain, paths: list[Path], preset: Preset, cache: Path) -> Scenes:
    """Scenes of a real period from the user's NGSIM files (cached by the files' contents)."""
    from gen.ngsim_read import read_ngsim

    key = _hash({"files": [file_digest(p) for p in paths], "d": asdict(domain), "s": preset.stride_s,
                 "window": asdict(WindowConfig(stride_s=preset.stride_s)), "protocol": PROTOCOL_VERSION})
    f = cache / f"ngsim-{domain.key()}-{key}.npz"
    if f.exists():
        return Scenes.load(f)
    table, _ = read_ngsim(paths, domain.location)
    table = table[table["period"].astype(str) == domain.period]
    if len(table) == 0:
        raise ValueError(f"--ngsim files hold no rows of {domain.location} {domain.period}")
    sc = extract_scenes(table, WindowConfig(stride_s=preset.stride_s), source="ngsim")
    if len(sc) == 0:
        raise ValueError(f"--ngsim files hold no complete 8 s window of {domain.location} {domain.period}")
    f.parent.mkdir(parents=True, exist_ok=True)
    sc.save(f)
    return sc


def _real_split(role: str, domain: Domain, sc: Scenes, preset: Preset) -> DomainSplit:
    tr, va, te = time_blocks(sc, TEST_FRACTION[role], preset.val_fraction)
    rule = (f"real: contiguous time blocks of the period, the last {TEST_FRACTION[role]:.0%} of its time for testing, "
            f"the last {preset.val_fraction:.0%} of the rest for validation, one 8 s window of guard between blocks")
    return DomainSplit(role, domain.label, "ngsim (real)", rule, sc.subset(tr), sc.subset(va), sc.subset(te))


def preset_text(domain: Domain) -> str:
    """The installed preset a simulated domain's runs are made with, as its fitted parameters
    (``sumo_scenarios/presets.json``; "none" where the period has no preset)."""
    from sumo_scenarios.periods import read_presets

    params = read_presets().get((domain.location, domain.period), {})
    return ", ".join(f"{k} {v:g}" for k, v in sorted(params.items())) or "none"


def _sim_split(role: str, domain: Domain, preset: Preset, cache: Path) -> DomainSplit:
    a, b, c = SIM_SEEDS[role]
    rule = (f"simulated: independent SUMO runs, seed {a} for training, {b} for validation, "
            f"{', '.join(map(str, c))} for testing, of the period's preset ({preset_text(domain)})")
    test = Scenes.concat([_simulated(domain, preset, s, cache) for s in c])
    return DomainSplit(role, domain.label, SIMULATED, rule, _simulated(domain, preset, a, cache),
                       _simulated(domain, preset, b, cache), test)


def _even_index(n: int, most: int) -> np.ndarray:
    """The indices of at most ``most`` (> 0) of ``n`` items, evenly spaced over their order."""
    return np.arange(n) if n <= most else np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))


def evenly(sc: Scenes, most: int) -> Scenes:
    """At most ``most`` of ``sc``'s windows, evenly spaced over its order (0 = all)."""
    if most <= 0 or len(sc) <= most:
        return sc
    return sc.subset(_even_index(len(sc), most))


def evenly_of(parts: list[Scenes], most: int) -> Scenes:
    """``evenly(Scenes.concat(parts), most)``, without building the whole concatenation: at most
    ``most`` windows (0: none) evenly spaced over the parts' windows in order."""
    n = sum(len(p) for p in parts)
    idx = np.zeros(0, np.int64) if most <= 0 else _even_index(n, most)
    starts = np.cumsum([0] + [len(p) for p in parts])
    return Scenes.concat([p.subset(idx[(idx >= a) & (idx < b)] - a) for p, a, b in zip(parts, starts[:-1], starts[1:])])


def cap(split: DomainSplit, preset: Preset) -> DomainSplit:
    """``split`` with the preset's caps on validation and test windows."""
    return replace(split, val=evenly(split.val, preset.val_windows), test=evenly(split.test, preset.test_windows))


def load_domains(cfg: StudyConfig) -> StudyData:
    """The study's source and target domains split leak-free, the augmentation, and the leak check."""
    preset = PRESETS[cfg.preset]
    if cfg.study == "sim-to-real" and not cfg.ngsim:
        raise ValueError("study sim-to-real needs --ngsim PATH (the real US-101 files or the metric subset)")
    cache = cfg.cache or cfg.out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    src_d, tgt_d = STUDIES[cfg.study]
    if cfg.study == "sim-to-real":
        src = _sim_split("source", src_d, preset, cache)
        tgt = _real_split("target", tgt_d, _real(tgt_d, cfg.ngsim, preset, cache), preset)
    elif cfg.ngsim:
        src = _real_split("source", src_d, _real(src_d, cfg.ngsim, preset, cache), preset)
        tgt = _real_split("target", tgt_d, _real(tgt_d, cfg.ngsim, preset, cache), preset)
    else:
        src, tgt = _sim_split("source", src_d, preset, cache), _sim_split("target", tgt_d, preset, cache)
    aug, aug_label = None, ""
    if cfg.augment_levels:
        aug = Scenes.concat([_simulated(src_d, preset, AUGMENT_SEED + i, cache, lv) for i, lv in enumerate(cfg.augment_levels)])
        aug_label = (f"sumo (simulated), {src_d.location} at congestion levels {cfg.augment_levels}, "
                     f"seeds {AUGMENT_SEED}..{AUGMENT_SEED + len(cfg.augment_levels) - 1} (training only, every future labelled)")
        if tgt_d.location == src_d.location:
            from sumo_scenarios.periods import resolve_period

            lv = resolve_period(tgt_d.location, tgt_d.period).congestion
            near = [x for x in cfg.augment_levels if x >= lv - 0.15]
            if near:
                aug_label += (f"; the target period sits at congestion {lv:.2f} of the same site, so levels {near} simulate "
                              "target-like traffic: this setting trains on labelled simulated target-domain data whatever "
                              "--labelled-target says")
    src, tgt = cap(src, preset), cap(tgt, preset)
    for d in (src, tgt):
        for part in ("train", "val", "test"):
            if len(getattr(d, part)) == 0:
                raise ValueError(f"the {d.role} domain ({d.label}, {d.provenance}) has no {part} scenes: "
                                 "give longer recordings or more simulated minutes")
    seen = [src.train, src.val, tgt.train, tgt.val, aug]
    leaks = {}
    positions, vehicles = seen_positions(seen), seen_vehicle_frames(seen)  # once for both test sets
    for name, test in (("source_test", src.test), ("target_test", tgt.test)):
        leaks[name] = {**leak_share(test, seen_vehicles=vehicles), "duplicated_windows": duplicate_share(test, seen_keys=positions)}
        if leaks[name]["windows"] > 0 or leaks[name]["duplicated_windows"] > 0:
            raise RuntimeError(f"the {name} split leaks: {leaks[name]['windows']:.1%} of its windows are seen in training or "
                               f"validation, {leaks[name]['duplicated_windows']:.1%} duplicate a seen trajectory")
    return StudyData(src, tgt, aug, aug_label, leaks)


VOLUME_MODELS = ("gcn_transformer_da", "lstm")
"""The models of the data-volume curve (the adapted model and one recurrent model)."""


def volume_setting(k: float) -> str:
    return f"target+{k:g}x-sim"


def volume_of(setting: str) -> float | None:
    """K of a data-volume setting ``target+Kx-sim``, else None."""
    if setting.startswith("target+") and setting.endswith("x-sim"):
        return float(setting[len("target+"):-len("x-sim")])
    return None


def volume_source_batch(cell: Cell, batch_size: int) -> int:
    """A data-volume cell with simulated windows (K > 0) trains on batches of ``batch_size``
    labelled target windows plus as many simulated ones (:attr:`model.train.TrainConfig.source_batch`):
    every K sees the target's windows as often as K = 0 does, and the simulated windows come on top;
    K sets only how many distinct simulated windows there are. Other cells: 0 (one mixed batch)."""
    k = volume_of(cell.setting)
    return batch_size if k is not None and k > 0 else 0


def cells(cfg: StudyConfig) -> list[Cell]:
    """Every cell of the study: each model in each setting at each labelled share and seed, plus
    the references of the adapted model (source-only; target-only where labels exist; and the
    paired GCN-Transformer on the same data, added where it was not asked for). With
    ``cfg.volume``, the data-volume cells instead."""
    if cfg.volume:
        models = [m for m in VOLUME_MODELS if m in cfg.models]
        return [Cell(volume_setting(k), m, s, f) for f in cfg.labelled if f > 0 for k in cfg.volume for m in models
                for s in cfg.seeds]
    settings = ["source+target"] + (["source+sim+target"] if cfg.augment_levels else [])
    models = list(cfg.models)
    if "gcn_transformer_da" in models and REFERENCE_MODEL not in models:
        models.insert(models.index("gcn_transformer_da"), REFERENCE_MODEL)
    out = [Cell(s, m, k, f) for f in cfg.labelled for s in settings for m in models for k in cfg.seeds]
    if cfg.thin_source:
        out += [Cell(THINNED, m, k, f) for f in cfg.labelled for m in THIN_MODELS if m in models for k in cfg.seeds]
    if "gcn_transformer_da" in cfg.models:
        out += [Cell("source-only", REFERENCE_MODEL, k, None) for k in cfg.seeds]
        out += [Cell("target-only", REFERENCE_MODEL, k, f) for f in cfg.labelled if f > 0 for k in cfg.seeds]
    return out


@dataclass
class CellData:
    """What one cell trains on."""

    train: Scenes
    val: Scenes
    domain: np.ndarray
    labelled: np.ndarray
    info: dict


def cell_data(cell: Cell, data: StudyData) -> CellData:
    """The training and validation scenes of ``cell`` (labels per target vehicle, see
    :func:`study.splits.mask_unlabelled`)."""
    src, tgt = data.source, data.target
    if cell.setting == "source-only":
        return CellData(src.train, src.val, np.zeros(len(src.train)), np.ones(len(src.train), bool),
                        {"target_labelled_vehicles": 0, "target_vehicles": 0})
    lab_set = labelled_vehicles([tgt.train, tgt.val], cell.labelled, cell.seed)
    t_tr, lab_tr = mask_unlabelled(tgt.train, lab_set)
    t_va, lab_va = mask_unlabelled(tgt.val, lab_set)
    n_veh = len(np.unique(np.concatenate([vehicle_keys(tgt.train), vehicle_keys(tgt.val)])))
    info = {"target_labelled_vehicles": len(lab_set), "target_vehicles": int(n_veh),
            "target_labelled_windows": int(lab_tr.sum()), "target_windows": int(len(t_tr))}
    k = volume_of(cell.setting)
    if k is not None:  # the labelled target windows plus k times as many simulated windows
        t_lab = t_tr.subset(np.flatnonzero(lab_tr))
        pool = [src.train] + ([data.augment] if data.augment is not None else [])
        if data.source.provenance != SIMULATED:
            raise ValueError("the data-volume curve adds simulated windows: its source domain must be simulated")
        sim = evenly_of(pool, int(round(k * len(t_lab))))
        info.update(sim_windows=len(sim), sim_multiple=len(sim) / max(1, len(t_lab)), sim_pool=sum(map(len, pool)))
        return CellData(Scenes.concat([sim, t_lab]), t_va.subset(np.flatnonzero(lab_va)),
                        np.r_[np.zeros(len(sim)), np.ones(len(t_lab))], np.ones(len(sim) + len(t_lab), bool), info)
    if cell.setting == "target-only":
        return CellData(t_tr.subset(np.flatnonzero(lab_tr)), t_va.subset(np.flatnonzero(lab_va)),
                        np.ones(int(lab_tr.sum())), np.ones(int(lab_tr.sum()), bool), info)
    src_train = src.train
    if cell.setting == THINNED:
        keep = data.thin_keep()
        src_train = src.train.thin_neighbours(keep)
        info.update(thin_keep=keep, source_agents_per_scene=src_train.vehicles_per_scene(),
                    target_agents_per_scene=t_tr.vehicles_per_scene())
    parts, dom, lab = [src_train], [np.zeros(len(src_train))], [np.ones(len(src_train), bool)]
    if cell.setting == "source+sim+target":
        parts.append(data.augment)
        dom.append(np.zeros(len(data.augment)))
        lab.append(np.ones(len(data.augment), bool))
    parts.append(t_tr)
    dom.append(np.ones(len(t_tr)))
    lab.append(lab_tr)
    t_val = t_va.subset(np.flatnonzero(lab_va))
    only_target = len(t_val) > 0  # the one selection rule (SELECTION)
    val = t_val if only_target else src.val
    info["selection"] = "target validation" if only_target else "source validation"
    return CellData(Scenes.concat(parts), val, np.concatenate(dom), np.concatenate(lab), info)


def preset_key(preset: Preset) -> dict:
    """The preset's part of a cell's key: its settings without the per-model rates, of which a
    cell's own is in its training config (so setting another model's rate retrains nothing)."""
    return {k: v for k, v in asdict(preset).items() if k != "model_lr"}


def cell_key(cfg: StudyConfig, cell: Cell, digests: dict, mcfg, tc: TrainConfig) -> dict:
    """Everything the cell's result depends on (and nothing else)."""
    return ({"protocol": PROTOCOL_VERSION, "study": cfg.study, "preset": preset_key(PRESETS[cfg.preset]), "setting": cell.setting, "model": cell.model,
            "seed": cell.seed, "labelled": cell.labelled, "model_config": asdict(mcfg), "train_config": config_dict(tc),
            "data": {k: v for k, v in digests.items()
                     if k != "augment" or cell.setting == "source+sim+target" or volume_of(cell.setting) is not None},
            "selection": SELECTION}
            # K = 0 trains on the target alone: one domain, so the trainer leaves the domain loss off
            | ({"domain_loss": "off: one domain"} if volume_of(cell.setting) == 0 and getattr(mcfg, "adversarial", False) else {}))


def cell_dir(out: Path, cell: Cell, key: dict) -> Path:
    lab = "" if cell.labelled is None else f"lab{cell.labelled:g}-"
    return out / "cells" / cell.setting / cell.model / f"{lab}seed{cell.seed}-{_hash(key)}"


def _evaluate(model, norm, sc: Scenes) -> tuple[dict, WindowErrors]:
    d2, scored = ego_errors(model, sc, norm)
    m = TrajectoryMetrics(sc.future, sc.dt_s)
    m.update_sq(d2, scored)
    res = m.compute()
    res["vehicles"] = int(len(np.unique(vehicle_keys(sc)))) if len(sc) else 0
    return res, WindowErrors(d2, scored, vehicle_keys(sc), sc.frame.astype(np.int64), sc.dt_s)


def run_cell(cfg: StudyConfig, cell: Cell, data: StudyData, d: Path, key: dict, mcfg, tc: TrainConfig, progress: bool) -> dict:
    """Train and evaluate one cell into ``d``; returns its result."""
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

    res = train(cell.model, mcfg, cd.train, cd.val, tc, d / "model.pt", domain=cd.domain, labelled=cd.labelled,
                data={"study": cfg.study, "setting": cell.setting, "labelled": cell.labelled,
                      "source": data.source.provenance, "target": data.target.provenance}, progress=progress,
                on_epoch=trained_s)
    wall = trained_s() if res.wall_s > 0 else before
    model, norm, _ = load_checkpoint(d / "model.pt")
    t2 = time.perf_counter()
    out = {"key": key, "cell": asdict(cell), "train_data": cd.info, "epochs": res.epochs_run,
           "log": res.history, "train_wall_s": wall}
    for part, split in (("source_test", data.source), ("target_test", data.target)):
        out[part], err = _evaluate(model, norm, split.test)
        err.save(d / f"{part}_errors.npz")
        ErrorSums.of(err).save(d / f"{part}_sums.npz")  # the results store's form
    if model.adversarial:
        both = Scenes.concat([data.source.test, data.target.test])
        dom = np.r_[np.zeros(len(data.source.test)), np.ones(len(data.target.test))]
        out["domain_accuracy_test"] = domain_accuracy(model, both, dom, norm)
        out["domain_auc_test"] = domain_auc(model, both, dom, norm)
    probe = domain_probe(model, (data.source.val, data.target.val), (data.source.test, data.target.test), norm)
    if probe is not None:
        out["domain_probe"] = asdict(probe)
    out["eval_wall_s"] = time.perf_counter() - t2
    write_curve(d, res.history)
    write_text_atomic(d / "result.json", json.dumps(out, indent=2, sort_keys=True))
    return out


def _split_summary(s: DomainSplit) -> dict:
    def part(sc: Scenes) -> dict:
        n = len(sc)
        return {"windows": n, "vehicles": int(len(np.unique(vehicle_keys(sc)))) if n else 0,
                "agents_per_scene": sc.vehicles_per_scene()}

    return {"label": s.label, "provenance": s.provenance, "rule": s.rule,
            "train": part(s.train), "val": part(s.val), "test": part(s.test)}


def run_cell_unit(data: StudyData, job: tuple) -> dict:
    """One missing cell as a unit of the executor (:mod:`gen.executor`): ``job`` is ``(cfg, cell,
    d, key, mcfg, tc, progress, tag)``; trains and evaluates into ``d`` in place (:func:`run_cell`)
    and returns the result. ``data`` is sent to each worker once."""
    cfg, cell, d, key, mcfg, tc, progress, tag = job
    print(f"{tag} {cell.title()}", file=sys.stderr, flush=True)
    return run_cell(cfg, cell, data, d, key, mcfg, tc, progress)


def run_study(cfg: StudyConfig, progress: bool = True, executor=None) -> Path:
    """Run every missing cell, then render the tables. Returns the output directory.

    ``executor`` (a :class:`gen.executor.ExecutorSpec`, default local and serial) runs the missing
    cells; each writes its own directory in place, so the executor never changes a file."""
    from gen.executor import ExecutorSpec, map_units
    from study.store import restore_cell
    t0 = time.perf_counter()
    preset = PRESETS[cfg.preset]
    data = load_domains(cfg)
    digests = {"source": [scenes_digest(x) for x in (data.source.train, data.source.val, data.source.test)],
               "target": [scenes_digest(x) for x in (data.target.train, data.target.val, data.target.test)],
               "augment": scenes_digest(data.augment)}
    splits = {"source": _split_summary(data.source), "target": _split_summary(data.target),
              "augment": {"label": data.augment_label, "windows": 0 if data.augment is None else len(data.augment)}}
    lk = ", ".join(f"{k.replace('_', ' ')} {v['windows']:.1%} of {v['test_windows']} windows "
                   f"({v['duplicated_windows']:.1%} duplicated)" for k, v in data.leaks.items())
    print(f"study {cfg.study}: source {data.source.provenance}: {len(data.source.train)} training / {len(data.source.val)} "
          f"validation / {len(data.source.test)} test windows; target {data.target.provenance}: {len(data.target.train)} / "
          f"{len(data.target.val)} / {len(data.target.test)}"
          + (f"; simulated augmentation {len(data.augment)}" if data.augment is not None else "")
          + f"; leak share (test windows seen in training or validation): {lk}", file=sys.stderr)
    todo = cells(cfg)
    precision = resolve(preset.precision, pick_device("auto"))
    base_tc = preset_train_config(preset, cfg.teacher_forcing, precision)
    results, jobs = [], []
    for i, cell in enumerate(todo):
        mcfg = registry.make_config(cell.model, registry.SIZES[preset.sizes][cell.model])
        tc = replace(preset_train_config(preset, cfg.teacher_forcing, precision, cell.model), seed=cell.seed)
        tc = replace(tc, source_batch=volume_source_batch(cell, tc.batch_size))
        key = cell_key(cfg, cell, digests, mcfg, tc)
        d = cell_dir(cfg.out, cell, key)
        done = d / "result.json"
        if cfg.store is not None:  # a cell another machine finished: its small files, from the store
            restore_cell(Path(cfg.store), cfg.out, d, key)
        if done.exists() and all((d / f"{part}_errors.npz").exists() or (d / f"{part}_sums.npz").exists()
                                 for part in ("source_test", "target_test")):
            r = json.loads(done.read_text())
            if same_key(r.get("key"), key):
                results.append((cell, d, r))
                continue
        results.append((cell, d, None))
        jobs.append((len(results) - 1, (cfg, cell, d.absolute(), key, mcfg, tc, progress, f"[{i + 1}/{len(todo)}]")))
    executor = executor or ExecutorSpec()
    if executor.kind != "local" or (executor.workers or 1) > 1:
        jobs = [(k, job[:6] + (False,) + job[7:]) for k, job in jobs]  # progress bars: one serial worker only
    outs = map_units(executor, run_cell_unit, [job for _, job in jobs], shared=data, torch=True, outputs=cfg.out,
                     gpu=lambda job: registry.build(job[1].model, job[4], 1).trainable)
    for (k, job), r in zip(jobs, outs):
        results[k] = (job[1], results[k][1], r)
    from study.store import store_run
    from study.tables import render

    summary = {"study": cfg.study, "preset": cfg.preset, "preset_settings": asdict(PRESETS[cfg.preset]),
               "labelled": cfg.labelled, "seeds": cfg.seeds, "models": cfg.models, "teacher_forcing": cfg.teacher_forcing,
               "ngsim": [str(p) for p in cfg.ngsim], "augment_levels": cfg.augment_levels, "volume": cfg.volume,
               "thin_source": cfg.thin_source, "precision": precision, "train_config": config_dict(base_tc),
               "selection": "target",
               "splits": splits, "leaks": data.leaks, "wall_s": time.perf_counter() - t0}
    render(cfg.out, summary, results)
    if cfg.store is not None:
        store_run(cfg.out, Path(cfg.store))
    return cfg.out
