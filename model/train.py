"""One trainer for every model: the egos' futures in metres, optional domain-adversarial loss,
validation-based early stopping, resumable self-describing checkpoints, CPU or CUDA.

Every scene is one vehicle's window (its ego); the regression loss, validation and evaluation are
on egos, so each (vehicle, window) is trained and scored exactly once, with its neighbours as
context. Which scenes train, validate and test is the caller's business (:mod:`study.splits`
makes leak-free ones); the trainer takes a training set with a domain (0 source, 1 target) and a
labelled flag per scene, and a validation set of labelled scenes.

After every epoch the trainer writes a :class:`model.checkpoint.Checkpoint` (the format, and
:func:`~model.checkpoint.load_checkpoint`, live there; inference and metrics in
:mod:`model.evaluate`). Training after an interruption resumes from the last finished epoch and
reproduces the uninterrupted run (shuffles and dropout are seeded per epoch).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from gen.scenes import Scenes
from model import registry
from model.batch import Normalizer, make_batch
from model.checkpoint import Checkpoint
from model.evaluate import evaluate
from model.losses import domain_bce, ego_mse_m, grl_schedule, prior_entropy
from model.metrics import DomainAccuracy
from model.precision import autocast, pick_device, resolve


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (paper: Adam 1e-4 without annealing, batch 128)."""

    epochs: int = 100
    """Maximum epochs."""
    batch_size: int = 128
    """Scenes (egos) per batch."""
    lr: float = 1e-4
    """Adam learning rate (the peak, under ``schedule = cosine``)."""
    schedule: str = "constant"
    """Learning-rate schedule: ``constant`` (the paper's) or ``cosine`` (from ``lr`` down to 0 over the
    maximum epochs' steps after the warm-up, stepped per batch)."""
    warmup_steps: int = 0
    """Optimiser steps over which the rate rises linearly from 0 to ``lr`` before the schedule
    (the cosine then runs over the remaining steps); 0 = none."""
    clip_grad_norm: float = 0.0
    """Clip the gradient's global norm to this value before each step; 0 = no clipping. A domain
    classifier's parameters are clipped apart (their own norm, at the same value), so its gradient
    neither takes the predictor's clipping budget nor is scaled down by the predictor's."""
    patience: int = 10
    """Epochs without validation improvement before stopping (``stop = patience``)."""
    stop: str = "patience"
    """Stopping rule: ``patience`` (stop after ``patience`` epochs without a new best) or
    ``plateau`` (:func:`plateaued`: stop once the best validation figure of the last
    ``plateau_share`` of the evaluations is not ``plateau_tol`` below the best before them; the
    maximum epochs then only a safety cap). An "epoch" is ``steps_per_epoch`` steps: the
    evaluation schedule is fixed in steps."""
    plateau_share: float = 0.2
    """``stop = plateau``: the share of the evaluations so far that must bring an improvement."""
    plateau_tol: float = 0.01
    """``stop = plateau``: the relative improvement that counts (0.01 = 1 %)."""
    min_epochs: int = 0
    """No stopping rule ends training before this many epochs (evaluations)."""
    val_metric: str = "rmse_average"
    """The validation figure that picks the kept epoch and drives early stopping: ``rmse_average``
    (the mean of the horizon RMSEs 0..5 s, the paper's Average, in step with the squared-error
    loss) or ``ade``. The egos' errors are heavy-tailed (most vehicles cruise, a few meet a
    wave), so a model that cuts the squared error can raise the median error and with it the
    ADE: selected by ADE, such a model is kept at an epoch nearer constant velocity. Both figures
    are logged every epoch."""
    seed: int = 0
    """Seed for initialisation, shuffles and dropout."""
    device: str = "auto"
    """``auto`` (CUDA when present, else CPU), ``cpu`` or ``cuda``."""
    precision: str = "fp32"
    """Forward-pass precision in training: ``fp32``, ``bf16`` (autocast; losses in fp32) or
    ``auto`` (bf16 where the device runs it fast: :mod:`model.precision`). Callers that key
    results by this config resolve ``auto`` first (:func:`model.precision.resolve`)."""
    teacher_forcing: bool = False
    """Feed the decoders the true previous positions in training. Off (the default), every model
    family trains free-running, on the rollouts it is scored on, so no family is favoured or
    hurt by exposure bias; on is the ablation (the paper's Transformers train this way)."""
    grl_gamma: float = 10.0
    """Gradient-reversal schedule ``grl_max`` x (2/(1+exp(-gamma p))-1) over the training progress
    p (Ganin and Lempitsky, 2015: gamma = 10, p over the whole run)."""
    grl_max: float = 1.0
    """Final (maximum) gradient-reversal weight."""
    grl_ramp_steps: int = 0
    """Optimiser steps p runs over (p = step / this, then held at 1); 0 = the whole run, the
    maximum epochs' steps (Ganin's). A fixed count, so early stopping cannot move it: the value
    reached is logged per epoch."""
    domain_weight: float = 1.0
    """Weight of the BCE domain loss beside the regression loss. The regression loss is the egos'
    MSE in m^2 divided by constant velocity's MSE on the same labelled training windows (a fixed
    number per run), so it starts near 1 beside a BCE near 0.69 whatever the traffic's scale."""
    steps_per_epoch: int = 0
    """Optimiser steps per epoch: 0 = one pass over the training set; N = N batches drawn from
    successive reshuffles of it, so settings with more or fewer training windows train for the
    same number of steps."""
    domain_balance: bool = False
    """Class-balanced domain loss: each window's BCE weighs 1 / (2 x its domain's share of the
    training windows), so both domains count half however few target windows there are (a real
    target of a few per cent of the windows otherwise leaves the classifier, and the reversed
    gradient, on the source). Off: every window weighs the same. With one domain only in the
    training set, the domain loss is off either way (nothing to tell apart)."""
    source_batch: int = 0
    """Where both domains are in training: every batch holds ``batch_size`` target windows and
    this many source windows, each domain drawn from its own permutations (so the target's
    presentations per step do not depend on how many source windows there are); 0 = batches of
    ``batch_size`` drawn from all windows together. Without source windows it has no effect."""


KEY_OPTIONAL = {"domain_balance": False, "source_batch": 0, "stop": "patience", "plateau_share": 0.2,
                "plateau_tol": 0.01, "min_epochs": 0}
"""Training options left out of :func:`config_dict` at these values, so configs and result keys
written before the option existed still read as the same config."""


def config_dict(cfg: TrainConfig) -> dict:
    """``cfg`` as the dict that checkpoints and result keys store (:data:`KEY_OPTIONAL` fields at
    their defaults left out)."""
    return {k: v for k, v in asdict(cfg).items() if k not in KEY_OPTIONAL or v != KEY_OPTIONAL[k]}


@dataclass
class TrainResult:
    checkpoint: Path
    epochs_run: int
    best_val_m: float
    """The best epoch's validation figure (``TrainConfig.val_metric``), m."""
    history: list[dict]
    wall_s: float


def _epoch_batches(n: int, size: int, steps: int, rng: np.random.Generator):
    """``steps`` batches of indices from successive permutations of ``range(n)``."""
    need = steps * size
    order = np.concatenate([rng.permutation(n) for _ in range(max(1, math.ceil(need / max(n, 1))))])
    for k in range(steps):
        idx = order[k * size : (k + 1) * size]
        if len(idx):
            yield idx


def plateaued(vals: list[float], share: float = 0.2, tol: float = 0.01, min_evals: int = 0) -> bool:
    """Whether a validation curve (lower is better, one value per evaluation) has converged: the
    best of its last ``ceil(share x n)`` values is not ``tol`` (relative) below the best of the
    values before them. Needs at least ``max(min_evals, 2)`` values; nan counts as no value (a
    curve with no finite value before its recent part never plateaus: the step cap ends it)."""
    n = len(vals)
    if n < max(min_evals, 2):
        return False
    k = min(n - 1, max(1, math.ceil(share * n)))
    v = np.where(np.isfinite(vals), np.asarray(vals, np.float64), np.inf)
    before, recent = v[: n - k].min(), v[n - k :].min()
    return bool(np.isfinite(before) and not recent < before * (1.0 - tol))


def should_stop(cfg: "TrainConfig", state: dict) -> bool:
    """The stopping rule of ``cfg`` on the trainer's ``state`` (the epochs' log and patience)."""
    if state["epoch"] >= cfg.epochs:
        return True
    if state["epoch"] < cfg.min_epochs:
        return False
    if cfg.stop == "plateau":
        return plateaued([e[VAL_METRICS[cfg.val_metric]] for e in state["log"]], cfg.plateau_share, cfg.plateau_tol,
                         cfg.min_epochs)
    return state["bad_epochs"] >= cfg.patience


def constant_velocity_mse_m2(scenes: Scenes, labelled: np.ndarray) -> float:
    """Constant velocity's MSE (m^2) on the labelled egos' futures of ``scenes`` (1.0 if none):
    the fixed scale of the regression loss."""
    H = scenes.history
    ego = scenes.pos[:, 0].astype(np.float64)  # (S, T, 2) m
    vel = ego[:, H - 1] - ego[:, H - 2]  # (S, 2) m per frame
    k = np.arange(1, scenes.future + 1)[None, :, None]
    pred = ego[:, H - 1 : H] + k * vel[:, None]  # (S, F, 2) m, F future frames
    m = scenes.fut_mask[:, 0] & np.asarray(labelled, bool)[:, None]
    if not m.any():
        return 1.0
    return float(max(((pred - ego[:, H:]) ** 2).sum(-1)[m].mean(), 1e-6))


def _check(cfg: TrainConfig) -> None:
    """``ValueError`` before any work for an unknown schedule, stopping rule or validation metric."""
    lr_at(cfg, 0, 1)  # an unknown schedule fails before any work
    if cfg.stop not in ("patience", "plateau"):
        raise ValueError(f"unknown stopping rule {cfg.stop!r}; choose patience or plateau")
    if cfg.val_metric not in VAL_METRICS:
        raise ValueError(f"unknown validation metric {cfg.val_metric!r}; choose one of {', '.join(VAL_METRICS)}")


@dataclass
class _TrainData:
    """The training set's per-scene domains and labels and what the losses make of them."""

    dom: np.ndarray
    """(S,) 0 source / 1 target."""
    lab: np.ndarray
    """(S,) whether the ego's future enters the regression loss."""
    norm: Normalizer
    reg_scale: float
    """Constant velocity's MSE on the labelled egos, m^2: the regression loss's scale."""
    both_domains: bool
    mixed: bool
    """Each batch: ``batch_size`` target plus ``source_batch`` source windows."""
    dom_w: tuple[float, float]
    """Per-domain weights of the BCE (source, target)."""
    prior_bce: float
    """The domain BCE's floor without domain signal."""


def _train_data(train_set: Scenes, domain, labelled, cfg: TrainConfig) -> _TrainData:
    dom_tr = np.zeros(len(train_set), np.float32) if domain is None else np.asarray(domain, np.float32)
    lab_tr = np.ones(len(train_set), bool) if labelled is None else np.asarray(labelled, bool)
    if len(dom_tr) != len(train_set) or len(lab_tr) != len(train_set):
        raise ValueError("domain and labelled need one value per training scene")
    norm = Normalizer.fit(train_set)
    reg_scale = constant_velocity_mse_m2(train_set, lab_tr)
    both_domains = 0 < dom_tr.sum() < len(dom_tr)
    mixed = cfg.source_batch > 0 and both_domains  # each batch: batch_size target + source_batch source windows
    # per-domain weights of the BCE (source, target), from the target's share of what a batch holds
    share_t = cfg.batch_size / (cfg.batch_size + cfg.source_batch) if mixed else float(dom_tr.mean())
    dom_w = (0.5 / (1 - share_t), 0.5 / share_t) if cfg.domain_balance and both_domains else (1.0, 1.0)
    return _TrainData(dom_tr, lab_tr, norm, reg_scale, both_domains, mixed, dom_w, prior_entropy(share_t, dom_w))


@dataclass
class _Loop:
    """What every epoch of one training run shares."""

    model: object
    opt: torch.optim.Optimizer
    cfg: TrainConfig
    train_set: Scenes
    td: _TrainData
    device: torch.device
    precision: str
    n_batches: int
    ramp_steps: int
    pred_params: list
    dom_params: list

    def batches(self, rng: np.random.Generator):
        """One epoch's batches of training-scene indices."""
        cfg, dom = self.cfg, self.td.dom
        if self.td.mixed:
            t_idx, s_idx = np.flatnonzero(dom == 1), np.flatnonzero(dom == 0)
            return (np.concatenate([t_idx[a], s_idx[b]]) for a, b in zip(
                _epoch_batches(len(t_idx), cfg.batch_size, self.n_batches, rng),
                _epoch_batches(len(s_idx), cfg.source_batch, self.n_batches, rng)))
        return _epoch_batches(len(self.train_set), cfg.batch_size, self.n_batches, rng)

    def step(self, ep: int, k: int, idx: np.ndarray, sums: dict, acc: DomainAccuracy) -> float:
        """One optimiser step on the batch ``idx``; adds to ``sums`` and ``acc``; returns the
        reversal weight it used."""
        cfg, td, model, opt = self.cfg, self.td, self.model, self.opt
        batch = make_batch(self.train_set.subset(idx), td.norm, td.dom[idx], td.lab[idx]).to(self.device)
        lam = grl_schedule((ep * self.n_batches + k) / self.ramp_steps, cfg.grl_gamma, cfg.grl_max)
        with autocast(self.precision, self.device):
            out = model.egos(batch, teacher_forcing=cfg.teacher_forcing, grl_lambda=lam)  # pred (B, F, 2), F future frames
        mse = ego_mse_m(out.pred, batch)  # m^2, fp32
        loss = mse / td.reg_scale
        if out.domain_logit is not None and td.both_domains:
            bce = domain_bce(out.domain_logit, batch, td.dom_w, out.domain_mask)
            loss = loss + cfg.domain_weight * bce
            sums["bce"] += float(bce.detach())
            acc.update(out.trajectory_logit().detach().float().cpu().numpy(), batch.domain.cpu().numpy())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.clip_grad_norm > 0:  # the predictor and the domain classifier apart
            torch.nn.utils.clip_grad_norm_(self.pred_params, cfg.clip_grad_norm)
            if self.dom_params:
                torch.nn.utils.clip_grad_norm_(self.dom_params, cfg.clip_grad_norm)
        for group in opt.param_groups:
            group["lr"] = lr_at(cfg, ep * self.n_batches + k, cfg.epochs * self.n_batches)
        opt.step()
        sums["mse"] += float(mse.detach())
        sums["n"] += 1
        return lam

    def epoch(self, ep: int, name: str, progress: bool) -> tuple[dict, DomainAccuracy, float]:
        """Train epoch ``ep`` (seeded by the seed and the epoch, so a resumed run repeats it);
        returns the loss sums, the domain accuracy and the last reversal weight."""
        rng = np.random.default_rng([self.cfg.seed, ep])
        torch.manual_seed(self.cfg.seed * 100_003 + ep)
        self.model.train()
        sums = {"mse": 0.0, "bce": 0.0, "n": 0}
        acc = DomainAccuracy()
        lam = 0.0
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=self.n_batches, desc=f"{name} epoch {ep + 1}", leave=False, file=sys.stderr)
        for k, idx in enumerate(self.batches(rng)):
            lam = self.step(ep, k, idx, sums, acc)
            if bar is not None:
                bar.set_postfix(mse_m2=f"{sums['mse'] / sums['n']:.4g}")
                bar.update(1)
        if bar is not None:
            bar.close()
        return sums, acc, lam

    def entry(self, ep: int, scores: dict, sums: dict, acc: DomainAccuracy, lam: float) -> dict:
        """Epoch ``ep``'s log entry: training loss, validation figures, steps, domain figures."""
        entry = {"epoch": ep + 1, "train_mse_m2": sums["mse"] / max(1, sums["n"]),
                 **{VAL_METRICS[k]: v for k, v in scores.items()}, "steps": self.n_batches,
                 "step": (ep + 1) * self.n_batches}
        if self.model.adversarial and self.td.both_domains:
            entry["train_bce"] = sums["bce"] / max(1, sums["n"])
            entry["domain_balanced_acc"] = acc.compute()
            entry["grl_lambda"] = lam
            entry["prior_entropy"] = self.td.prior_bce
        return entry


def _loop(model, opt, cfg: TrainConfig, train_set: Scenes, td: _TrainData, device, precision: str) -> _Loop:
    n_batches = cfg.steps_per_epoch or math.ceil((int((td.dom == 1).sum()) if td.mixed else len(train_set)) / cfg.batch_size)
    ramp_steps = max(1, cfg.grl_ramp_steps or cfg.epochs * n_batches)
    dom_params = model.domain_parameters()
    ids = {id(p) for p in dom_params}
    pred_params = [p for p in model.parameters() if id(p) not in ids]
    return _Loop(model, opt, cfg, train_set, td, device, precision, n_batches, ramp_steps, pred_params, dom_params)


def _resume(checkpoint: Path, meta: Checkpoint, model, opt) -> Checkpoint | None:
    """The checkpoint at ``checkpoint`` where one exists, refused unless it is of ``meta``'s model,
    config and training settings; an unfinished one's last weights and optimiser state are loaded
    into ``model`` and ``opt``."""
    if not checkpoint.exists():
        return None
    ck = Checkpoint.load(checkpoint)
    if ck.model != meta.model or ck.config != meta.config or ck.train_config != meta.train_config:
        raise ValueError(f"{checkpoint}: exists with other model or settings; remove it or choose another path")
    if not ck.done:
        model.load_state_dict(ck.last_state)
        if opt is not None and ck.optimizer:
            opt.load_state_dict(ck.optimizer)
    return ck


def _keep_best(state: dict, val: float, no_validation: bool, model, best_state: dict) -> dict:
    """After an epoch scored ``val``: the weights to keep (this epoch's where it is a new best, or
    where there is no validation data: the latest), with ``state``'s best and patience count updated."""
    if no_validation or val < state["best_val"] - 1e-6:
        # (a diverged epoch's nan never compares below the best, so it is never kept)
        state["best_val"], state["bad_epochs"] = val, 0
        return {k: v.detach().clone() for k, v in model.state_dict().items()}
    state["bad_epochs"] += 1
    return best_state


def train(
    model_name: str,
    model_config,
    train_set: Scenes,
    val_set: Scenes,
    cfg: TrainConfig,
    checkpoint: Path,
    domain: np.ndarray | None = None,
    labelled: np.ndarray | None = None,
    data: dict | None = None,
    progress: bool = True,
    on_epoch=None,
) -> TrainResult:
    """Train ``model_name`` on ``train_set``; early-stop on the egos' validation figure
    (``cfg.val_metric``) over ``val_set``; write or resume ``checkpoint``.

    ``domain`` (S,) 0 source / 1 target per training scene (all 0 if not given); ``labelled`` (S,)
    whether the scene's ego future enters the regression loss (all if not given; unlabelled
    scenes still train the domain classifier). ``val_set`` must hold labelled scenes only.
    ``data`` (plain values) describes the data in the checkpoint; ``progress`` shows bars;
    ``on_epoch(entry)`` is called with each epoch's log entry once its checkpoint is written, the
    entry's ``train_s`` added: the seconds of the epoch's training steps (the checkpoint stays
    free of times, so the same seed writes the same bytes)."""
    t0 = time.perf_counter()
    checkpoint = Path(checkpoint)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    device = pick_device(cfg.device)
    precision = resolve(cfg.precision, device)
    _check(cfg)
    torch.manual_seed(cfg.seed)
    model = registry.build(model_name, model_config, train_set.future).to(device)
    td = _train_data(train_set, domain, labelled, cfg)
    meta = Checkpoint(
        model=model_name, config=asdict(model.cfg), future=train_set.future, history=train_set.history,
        dt_s=train_set.dt_s, norm=td.norm, state_dict={}, reg_scale_m2=td.reg_scale, train_config=config_dict(cfg),
        data={**(data or {}), "train_scenes": int(len(train_set)), "val_scenes": int(len(val_set)),
              "train_target_scenes": int(td.dom.sum()), "train_labelled_scenes": int(td.lab.sum())},
    )
    state = {"epoch": 0, "best_val": math.inf, "bad_epochs": 0, "log": [], "done": False}
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr) if model.trainable else None
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if (ck := _resume(checkpoint, meta, model, opt)) is not None:
        if ck.done:
            return TrainResult(checkpoint, ck.train_state["epoch"], ck.train_state["best_val"], ck.train_state["log"], 0.0)
        best_state, state = ck.state_dict, ck.train_state

    def save(best: dict, done: bool) -> None:
        last, opt_state = (model.state_dict(), opt.state_dict()) if opt is not None else (None, None)
        dataclasses.replace(meta, state_dict=best, last_state=last, optimizer=opt_state, train_state=state,
                            done=done).save(checkpoint)

    if not model.trainable:
        state.update(done=True, best_val=_validate(model, val_set, td.norm, cfg)[cfg.val_metric])
        save(model.state_dict(), True)
        return TrainResult(checkpoint, 0, state["best_val"], [], time.perf_counter() - t0)

    loop = _loop(model, opt, cfg, train_set, td, device, precision)
    while not should_stop(cfg, state):
        ep = state["epoch"]
        t_ep = time.perf_counter()
        sums, acc, lam = loop.epoch(ep, model_name, progress)
        train_s = time.perf_counter() - t_ep  # the epoch's training steps only (not its validation)
        scores = _validate(model, val_set, td.norm, cfg)
        val = scores[cfg.val_metric]
        entry = loop.entry(ep, scores, sums, acc, lam)
        state["log"].append(entry)
        if progress:
            print(f"{model_name} epoch {ep + 1}: " + ", ".join(f"{k}={v:.4g}" for k, v in entry.items() if k != "epoch"), file=sys.stderr)
        best_state = _keep_best(state, val, len(val_set) == 0, model, best_state)
        state["epoch"] = ep + 1
        state["done"] = should_stop(cfg, state)
        save(best_state, state["done"])
        if on_epoch is not None:  # the entry with the epoch's training seconds (kept out of the checkpoint)
            on_epoch({**entry, "train_s": train_s})
    if not state["done"]:
        state["done"] = True
        save(best_state, True)
    return TrainResult(checkpoint, state["epoch"], state["best_val"], state["log"], time.perf_counter() - t0)


def lr_at(cfg: TrainConfig, step: int, total: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) of ``total``: the linear warm-up
    over ``cfg.warmup_steps``, then the schedule over the remaining steps."""
    if cfg.schedule not in ("constant", "cosine"):
        raise ValueError(f"unknown learning-rate schedule {cfg.schedule!r}; choose constant or cosine")
    w = max(0, cfg.warmup_steps)
    if step < w:
        return cfg.lr * (step + 1) / w
    if cfg.schedule == "constant":
        return cfg.lr
    step, total = step - w, max(1, total - w)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))


VAL_METRICS = {"rmse_average": "val_rmse_average_m", "ade": "val_ade_m"}
"""The validation figures early stopping can select by (:attr:`TrainConfig.val_metric`) -> their
key in each epoch's log entry."""


def _validate(model, val: Scenes, norm: Normalizer, cfg: TrainConfig) -> dict[str, float]:
    """The validation figures of :data:`VAL_METRICS`, m (nan without validation data)."""
    if len(val) == 0:
        return {k: float("nan") for k in VAL_METRICS}
    r = evaluate(model, val, norm, cfg.batch_size)
    return {k: getattr(r, k) for k in VAL_METRICS}
