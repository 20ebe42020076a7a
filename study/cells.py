"""The cells of a study (setting x labelled fraction x model x seed), each its own resumable unit:
which cells a run has, what each trains on, its key and directory, the job the runner hands the
executor (:class:`CellJob`) and its result (:class:`CellResult`, its ``result.json``).

A cell is keyed by everything its result depends on (the scenes it trains and is tested on, the
preset, the labelled fraction, the model and training configs), never by display flags; a cell
with other settings is never reused: it gets its own directory.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from gen.output import write_text_atomic
from gen.scenes import Scenes
from model.train import TrainConfig, config_dict
from study.catalogue import (NOISY, PRESETS, PROTOCOL_VERSION, REFERENCE_MODEL, SELECTION, SIMULATED, THIN_MODELS, THINNED,
                             VOLUME_MODELS, StudyConfig, preset_key, volume_of, volume_setting)
from study.data import StudyData, evenly_of
from study.splits import labelled_vehicles, mask_unlabelled, vehicle_keys
from sumo_scenarios.keys import content_key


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
    if cfg.noisy_source:
        out += [Cell(NOISY, m, k, f) for f in cfg.labelled for m in THIN_MODELS if m in models for k in cfg.seeds]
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
    if cell.setting == NOISY:
        src_train = data.noisy_source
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


def same_key(stored, key: dict) -> bool:
    """Whether a key read back from a result file is ``key``: compared as JSON holds it (a tuple
    is stored as a list), so a finished result is found again after a restart."""
    return stored == json.loads(json.dumps(key, sort_keys=True, default=str))


def cell_key(cfg: StudyConfig, cell: Cell, digests: dict, mcfg, tc: TrainConfig) -> dict:
    """Everything the cell's result depends on (and nothing else)."""
    return ({"protocol": PROTOCOL_VERSION, "study": cfg.study, "preset": preset_key(PRESETS[cfg.preset]), "setting": cell.setting, "model": cell.model,
            "seed": cell.seed, "labelled": cell.labelled, "model_config": asdict(mcfg), "train_config": config_dict(tc),
            "data": {k: v for k, v in digests.items()
                     if (k != "augment" or cell.setting == "source+sim+target" or volume_of(cell.setting) is not None)
                     and (k != "noisy_source" or cell.setting == NOISY)},
            "selection": SELECTION}
            # K = 0 trains on the target alone: one domain, so the trainer leaves the domain loss off
            | ({"domain_loss": "off: one domain"} if volume_of(cell.setting) == 0 and getattr(mcfg, "adversarial", False) else {}))


def cell_dir(out: Path, cell: Cell, key: dict) -> Path:
    lab = "" if cell.labelled is None else f"lab{cell.labelled:g}-"
    return out / "cells" / cell.setting / cell.model / f"{lab}seed{cell.seed}-{content_key(key)}"


@dataclass(frozen=True)
class CellJob:
    """One missing cell as the runner hands it to the executor (:func:`study.runner.run_cell_unit`)."""

    cfg: StudyConfig
    cell: Cell
    dir: Path
    """The cell's directory (absolute: a worker may run elsewhere), written in place."""
    key: dict
    """:func:`cell_key`, written into its result."""
    model_config: object
    """The model's config (:func:`model.registry.make_config`)."""
    train_config: TrainConfig
    progress: bool
    """Progress bars (a display flag: never in the key)."""
    tag: str
    """``[i/n]``: the cell's place in the run, printed as it starts."""


OPTIONAL = ("key", "train_data", "epochs", "log", "train_wall_s", "domain_accuracy_test", "domain_auc_test",
            "domain_probe", "eval_wall_s")
"""The fields of a result file that a cell's tables may do without (None: absent from the file)."""


@dataclass
class CellResult:
    """A finished cell's result: what its ``result.json`` holds, and where the cell lies."""

    cell: Cell
    dir: Path
    """The cell's directory (its per-window errors and sums beside the result file); not in the file."""
    source_test: dict
    """The source test set's metrics (:meth:`model.metrics.TrajectoryMetrics.compute`, plus vehicles)."""
    target_test: dict
    """The target test set's, the same way."""
    key: dict | None = None
    """:func:`cell_key`: what the result depends on."""
    train_data: dict | None = None
    """What the cell trained on (:attr:`CellData.info`)."""
    epochs: int | None = None
    """Epochs run."""
    log: list[dict] | None = None
    """One entry per evaluation (:attr:`model.train.TrainResult.history`)."""
    train_wall_s: float | None = None
    """Training seconds over every invocation that trained the cell."""
    domain_accuracy_test: float | None = None
    """The adapted model's classifier's balanced accuracy on the test egos of both domains."""
    domain_auc_test: float | None = None
    """Its AUC there."""
    domain_probe: dict | None = None
    """:class:`study.probe.ProbeResult` as a dict, for every model with a latent."""
    eval_wall_s: float | None = None
    """Test evaluation seconds."""

    def part(self, name: str) -> dict:
        """The metrics of the test set ``name`` (``source_test`` or ``target_test``)."""
        return {"source_test": self.source_test, "target_test": self.target_test}[name]

    def to_dict(self) -> dict:
        """The result file's content (the absent fields left out)."""
        out = {"cell": asdict(self.cell), "source_test": self.source_test, "target_test": self.target_test}
        return out | {k: getattr(self, k) for k in OPTIONAL if getattr(self, k) is not None}

    def write(self) -> None:
        """Write ``result.json`` into the cell's directory."""
        write_text_atomic(self.dir / "result.json", json.dumps(self.to_dict(), indent=2, sort_keys=True))

    @classmethod
    def from_dict(cls, record: dict, d: Path) -> CellResult:
        """The result of the cell in ``d`` from its file's content (``TypeError`` where it is not a
        cell's result: its cell or a test set missing or malformed); fields the tables do not read
        are left out."""
        if not isinstance(record.get("cell"), dict):
            raise TypeError("no cell")
        known = {f.name for f in fields(cls)} - {"cell", "dir"}
        return cls(cell=Cell(**record["cell"]), dir=Path(d), **{k: v for k, v in record.items() if k in known})

    @classmethod
    def read(cls, d: Path) -> CellResult:
        """The result in ``d/result.json``."""
        return cls.from_dict(json.loads((Path(d) / "result.json").read_text()), d)
