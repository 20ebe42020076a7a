"""The catalogue of the studies: their domains, presets, settings and protocol constants, and the
config of a study run (:class:`StudyConfig`). Everything here is data; :mod:`study.data` loads the
domains, :mod:`study.cells` makes the cells, :mod:`study.runner` runs them and :mod:`study.tables`
renders them.

Domains come from the user's NGSIM files (``--ngsim``, the paper's protocol) or, without them, from
simulated periods of ``gen-scenes``, and every output says which. Splits (:mod:`study.splits`):
simulated domains train, validate and test on independent simulation seeds; real domains on
contiguous time blocks with a one-window guard (a third of the source and half of the target held
out for testing, as in the paper).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from model import registry
from model.train import TrainConfig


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
    plateau_share: float = 0.2
    """``stop = plateau``: the share of the evaluations so far that must bring a 1 % improvement
    (:attr:`model.train.TrainConfig.plateau_share`)."""
    grl_ramp_steps: int = 0
    """Optimiser steps the adapted model's reversal weight ramps over (Ganin's schedule; 0: the
    step cap, :attr:`model.train.TrainConfig.grl_ramp_steps`)."""


def preset_train_config(preset: Preset, teacher_forcing: bool, precision: str, model: str | None = None) -> TrainConfig:
    """The training settings of a preset's cells of ``model`` (the seed is the cell's; without a
    model, the preset's common rate); the domain loss class-balanced (:data:`SELECTION`)."""
    lr = dict(preset.model_lr).get(model, preset.lr)
    return TrainConfig(epochs=preset.epochs, lr=lr, schedule=preset.schedule, warmup_steps=preset.warmup_steps,
                       clip_grad_norm=preset.clip_grad_norm,
                       steps_per_epoch=preset.steps_per_epoch, teacher_forcing=teacher_forcing, precision=precision,
                       grl_max=preset.grl_max, domain_weight=preset.domain_weight, stop=preset.stop,
                       min_epochs=preset.min_epochs, plateau_share=preset.plateau_share,
                       grl_ramp_steps=preset.grl_ramp_steps, domain_balance=True)


PRESETS = {
    "full": Preset(),
    "standard": Preset(minutes=15.0, warmup_s=300.0, stride_s=2.0, epochs=8, steps_per_epoch=50, lr=1e-3, schedule="cosine",
                         warmup_steps=40, clip_grad_norm=1.0, val_windows=2000, test_windows=20000, sizes="standard", precision="fp32"),
    # train to convergence: the standard data and sizes, a constant rate after the warm-up, an
    # evaluation every 100 steps until the best validation Average of the last half of the
    # evaluations is not 1 % below the best of the first half (at least 20 of them: the
    # evaluations move by about 4 % from one to the next, so a shorter span stops on noise);
    # the reversal weight at full strength by step 2000, before any stop; 6000 steps a safety cap
    "converged": Preset(minutes=15.0, warmup_s=300.0, stride_s=2.0, epochs=60, steps_per_epoch=100, lr=1e-3,
                        schedule="constant", warmup_steps=40, clip_grad_norm=1.0, val_windows=2000, test_windows=20000,
                        sizes="standard", precision="fp32", stop="plateau", min_epochs=20, plateau_share=0.5,
                        grl_ramp_steps=2000),
    "quick": Preset(minutes=1.0, warmup_s=60.0, stride_s=2.0, epochs=4, steps_per_epoch=12, lr=1e-3, sizes="tiny", precision="fp32",
                    augment_minutes=0.5),
}

SETTINGS = {
    "source+target": "trained on the source and the target training sets (target labels: the labelled vehicles)",
    "source+sim+target": "as source+target, plus simulated source-site trajectories at several congestion levels",
    "source-only": "trained on the source training set alone",
    "target-only": "trained on the labelled target vehicles alone",
    "noisy-source+target": "as source+target, the simulated source's positions observed with NGSIM's tracking noise",
}
"""What each setting trains on."""

THINNED = "thinned-source+target"
"""The setting of ``--thin-source``: source + target, the source's neighbourhoods thinned to the
target's density (:meth:`StudyData.thin_keep`, :meth:`gen.scenes.Scenes.thin_neighbours`)."""

NOISY = "noisy-source+target"
"""The setting of ``--noisy-source``: source + target, the simulated source's training run made with
NGSIM's observation noise on its positions (``gen-scenes --observation-noise ngsim``,
:data:`gen.ngsim.noise.NGSIM_NOISE`), the same traffic otherwise (the same SUMO seed)."""

NOISE_MODEL = "ngsim"
"""The observation-noise model of the noisy setting (:data:`gen.ngsim.noise.NOISE_MODELS`)."""

THIN_MODELS = ("gcn_transformer", "gcn_transformer_da")
"""The models of the thinned setting: the interacting reference and its adapted form."""

REFERENCE_MODEL = "gcn_transformer"
"""Trained on source only, on target only and on both without adaptation: the references the
adapted model (``gcn_transformer_da``) is compared with."""


VOLUME_MODELS = ("gcn_transformer_da", "lstm")
"""The models of the data-volume curve (the adapted model and one recurrent model)."""


def volume_setting(k: float) -> str:
    return f"target+{k:g}x-sim"


def volume_of(setting: str) -> float | None:
    """K of a data-volume setting ``target+Kx-sim``, else None."""
    if setting.startswith("target+") and setting.endswith("x-sim"):
        return float(setting[len("target+"):-len("x-sim")])
    return None


PRESET_KEY_OPTIONAL = {"plateau_share": 0.2, "grl_ramp_steps": 0}
"""Preset settings left out of :func:`preset_key` at these values, so the keys of cells written
before the setting existed still read as the same preset."""


def preset_key(preset: Preset) -> dict:
    """The preset's part of a cell's key: its settings without the per-model rates, of which a
    cell's own is in its training config (so setting another model's rate retrains nothing), and
    without :data:`PRESET_KEY_OPTIONAL`'s at their defaults."""
    return {k: v for k, v in asdict(preset).items()
            if k != "model_lr" and not (k in PRESET_KEY_OPTIONAL and v == PRESET_KEY_OPTIONAL[k])}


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
    noisy_source: bool = False
    """Add the setting noisy-source+target for the GCN-Transformer and its adapted form: the
    simulated source's training run made again with NGSIM's observation noise on its positions
    (gen-scenes --observation-noise ngsim), the same traffic otherwise."""
    thin_source: bool = False
    """Add the setting thinned-source+target for the GCN-Transformer and its adapted form: the
    simulated source's neighbourhoods thinned to the target training scenes' mean vehicles per
    scene (each source vehicle hidden as a neighbour in every scene with one probability), the
    same windows otherwise."""
