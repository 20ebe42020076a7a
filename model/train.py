"""One trainer for every model: the egos' futures in metres, optional domain-adversarial loss,
validation-based early stopping, resumable self-describing checkpoints, CPU or CUDA.

Every scene is one vehicle's window (its ego); the regression loss, validation and evaluation are
on egos, so each (vehicle, window) is trained and scored exactly once, with its neighbours as
context. Which scenes train, validate and test is the caller's business (:mod:`study.splits`
makes leak-free ones); the trainer takes a training set with a domain (0 source, 1 target) and a
labelled flag per scene, and a validation set of labelled scenes.

A checkpoint holds the model name and config, the window and normalisation settings, the training
config and a description of the data as plain values (it loads with ``torch.load(weights_only=True)``,
so opening one never runs code from it), and :func:`load_checkpoint` rebuilds the model from the
file alone. Training after an interruption resumes from the last finished epoch and reproduces the
uninterrupted run (shuffles and dropout are seeded per epoch).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from gen.scenes import Scenes
from model import registry
from model.batch import Normalizer, make_batch, to_metres
from model.losses import domain_bce, ego_mse_m, grl_schedule
from model.metrics import DomainAccuracy, TrajectoryMetrics
from model.precision import autocast, resolve

CHECKPOINT_FORMAT = "trajadapt-checkpoint-2"


class CheckpointError(ValueError):
    """A file that is not a loadable trajadapt checkpoint."""


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (paper: Adam 1e-4 without annealing, batch 128)."""

    epochs: int = 100
    """Maximum epochs."""
    batch_size: int = 128
    """Scenes (egos) per batch."""
    lr: float = 1e-4
    """Adam learning rate, constant."""
    patience: int = 10
    """Epochs without validation improvement before stopping."""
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
    """Gradient-reversal ramp 2/(1+exp(-gamma p))-1 over ramp progress p."""
    grl_max: float = 1.0
    """Final gradient-reversal weight."""
    grl_ramp_epochs: int = 10
    """Epochs over which the reversal weight ramps to ``grl_max`` (p = step / (this x batches per
    epoch), capped by ``epochs``); a fixed count, so early stopping cannot leave it half-way
    unknowingly: the value reached is logged per epoch."""
    domain_weight: float = 1.0
    """Weight of the BCE domain loss beside the regression loss. The regression loss is the egos'
    MSE in m^2 divided by constant velocity's MSE on the same labelled training windows (a fixed
    number per run), so it starts near 1 beside a BCE near 0.69 whatever the traffic's scale."""
    steps_per_epoch: int = 0
    """Optimiser steps per epoch: 0 = one pass over the training set; N = N batches drawn from
    successive reshuffles of it, so settings with more or fewer training windows train for the
    same number of steps."""


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@dataclass
class TrainResult:
    checkpoint: Path
    epochs_run: int
    best_val_ade_m: float
    history: list[dict]
    wall_s: float


def _batches(n: int, size: int, rng: np.random.Generator | None):
    order = rng.permutation(n) if rng is not None else np.arange(n)
    for s in range(0, n, size):
        yield order[s : s + size]


def _epoch_batches(n: int, size: int, steps: int, rng: np.random.Generator):
    """``steps`` batches of indices from successive permutations of ``range(n)``."""
    need = steps * size
    order = np.concatenate([rng.permutation(n) for _ in range(max(1, math.ceil(need / max(n, 1))))])
    for k in range(steps):
        idx = order[k * size : (k + 1) * size]
        if len(idx):
            yield idx


def constant_velocity_mse_m2(scenes: Scenes, labelled: np.ndarray) -> float:
    """Constant velocity's MSE (m^2) on the labelled egos' futures of ``scenes`` (1.0 if none):
    the fixed scale of the regression loss."""
    H = scenes.history
    ego = scenes.pos[:, 0].astype(np.float64)  # (S, T, 2) m
    vel = ego[:, H - 1] - ego[:, H - 2]  # (S, 2) m per frame
    k = np.arange(1, scenes.future + 1)[None, :, None]
    pred = ego[:, H - 1 : H] + k * vel[:, None]  # (S, F, 2)
    m = scenes.fut_mask[:, 0] & np.asarray(labelled, bool)[:, None]
    if not m.any():
        return 1.0
    return float(max(((pred - ego[:, H:]) ** 2).sum(-1)[m].mean(), 1e-6))


def _save(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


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
) -> TrainResult:
    """Train ``model_name`` on ``train_set``; early-stop on the egos' ADE over ``val_set``; write
    or resume ``checkpoint``.

    ``domain`` (S,) 0 source / 1 target per training scene (all 0 if not given); ``labelled`` (S,)
    whether the scene's ego future enters the regression loss (all if not given; unlabelled
    scenes still train the domain classifier). ``val_set`` must hold labelled scenes only.
    ``data`` (plain values) describes the data in the checkpoint; ``progress`` shows bars."""
    t0 = time.perf_counter()
    checkpoint = Path(checkpoint)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    device = pick_device(cfg.device)
    precision = resolve(cfg.precision, device)
    torch.manual_seed(cfg.seed)
    model = registry.build(model_name, model_config, train_set.future).to(device)
    dom_tr = np.zeros(len(train_set), np.float32) if domain is None else np.asarray(domain, np.float32)
    lab_tr = np.ones(len(train_set), bool) if labelled is None else np.asarray(labelled, bool)
    if len(dom_tr) != len(train_set) or len(lab_tr) != len(train_set):
        raise ValueError("domain and labelled need one value per training scene")
    norm = Normalizer.fit(train_set)
    reg_scale = constant_velocity_mse_m2(train_set, lab_tr)

    meta = {
        "format": CHECKPOINT_FORMAT,
        "model": model_name,
        "config": asdict(model.cfg),
        "future": train_set.future,
        "history": train_set.history,
        "dt_s": train_set.dt_s,
        "norm": norm.to_dict(),
        "reg_scale_m2": reg_scale,
        "train_config": asdict(cfg),
        "data": {**(data or {}), "train_scenes": int(len(train_set)), "val_scenes": int(len(val_set)),
                 "train_target_scenes": int(dom_tr.sum()), "train_labelled_scenes": int(lab_tr.sum())},
    }
    state = {"epoch": 0, "best_val": math.inf, "bad_epochs": 0, "log": [], "done": False}
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr) if model.trainable else None
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if checkpoint.exists():
        ck = _read(checkpoint)
        if ck.get("model") != model_name or ck.get("config") != meta["config"] or ck.get("train_config") != meta["train_config"]:
            raise ValueError(f"{checkpoint}: exists with other model or settings; remove it or choose another path")
        if ck.get("done"):
            return TrainResult(checkpoint, ck["train_state"]["epoch"], ck["train_state"]["best_val"], ck["train_state"]["log"], 0.0)
        model.load_state_dict(ck["last_state"])
        best_state = ck["state_dict"]
        if opt is not None and ck.get("optimizer"):
            opt.load_state_dict(ck["optimizer"])
        state = ck["train_state"]

    if not model.trainable:
        state.update(done=True, best_val=_val_ade(model, val_set, norm, cfg.batch_size))
        _save(checkpoint, {**meta, "state_dict": model.state_dict(), "last_state": None, "optimizer": None,
                           "train_state": state, "done": True})
        return TrainResult(checkpoint, 0, state["best_val"], [], time.perf_counter() - t0)

    n_batches = cfg.steps_per_epoch or math.ceil(len(train_set) / cfg.batch_size)
    ramp_steps = max(1, min(cfg.epochs, cfg.grl_ramp_epochs) * n_batches)
    while state["epoch"] < cfg.epochs and state["bad_epochs"] < cfg.patience:
        ep = state["epoch"]
        rng = np.random.default_rng([cfg.seed, ep])
        torch.manual_seed(cfg.seed * 100_003 + ep)
        model.train()
        sums = {"mse": 0.0, "bce": 0.0, "n": 0}
        acc = DomainAccuracy()
        lam = 0.0
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_batches, desc=f"{model_name} epoch {ep + 1}", leave=False, file=sys.stderr)
        for k, idx in enumerate(_epoch_batches(len(train_set), cfg.batch_size, n_batches, rng)):
            batch = make_batch(train_set.subset(idx), norm, dom_tr[idx], lab_tr[idx]).to(device)
            lam = grl_schedule((ep * n_batches + k) / ramp_steps, cfg.grl_gamma, cfg.grl_max)
            with autocast(precision, device):
                out = model.egos(batch, teacher_forcing=cfg.teacher_forcing, grl_lambda=lam)  # pred (B, F, 2)
            mse = ego_mse_m(out.pred, batch)  # m^2, fp32
            loss = mse / reg_scale
            if out.domain_logit is not None:
                bce = domain_bce(out.domain_logit, batch)
                loss = loss + cfg.domain_weight * bce
                sums["bce"] += float(bce.detach())
                acc.update(out.domain_logit.detach().float().cpu().numpy(), batch.domain.cpu().numpy())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sums["mse"] += float(mse.detach())
            sums["n"] += 1
            if bar is not None:
                bar.set_postfix(mse_m2=f"{sums['mse'] / sums['n']:.4g}")
                bar.update(1)
        if bar is not None:
            bar.close()
        val = _val_ade(model, val_set, norm, cfg.batch_size)
        entry = {"epoch": ep + 1, "train_mse_m2": sums["mse"] / max(1, sums["n"]), "val_ade_m": val, "steps": n_batches}
        if model.adversarial:
            entry["train_bce"] = sums["bce"] / max(1, sums["n"])
            entry["domain_balanced_acc"] = acc.compute()
            entry["grl_lambda"] = lam
        state["log"].append(entry)
        if progress:
            print(f"{model_name} epoch {ep + 1}: " + ", ".join(f"{k}={v:.4g}" for k, v in entry.items() if k != "epoch"), file=sys.stderr)
        if not math.isfinite(val) or val < state["best_val"] - 1e-6:  # no validation data: keep the latest
            state["best_val"], state["bad_epochs"] = val, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            state["bad_epochs"] += 1
        state["epoch"] = ep + 1
        state["done"] = state["epoch"] >= cfg.epochs or state["bad_epochs"] >= cfg.patience
        _save(checkpoint, {**meta, "state_dict": best_state, "last_state": model.state_dict(),
                           "optimizer": opt.state_dict(), "train_state": state, "done": state["done"]})
    if not state["done"]:
        state["done"] = True
        _save(checkpoint, {**meta, "state_dict": best_state, "last_state": model.state_dict(),
                           "optimizer": opt.state_dict(), "train_state": state, "done": True})
    return TrainResult(checkpoint, state["epoch"], state["best_val"], state["log"], time.perf_counter() - t0)


@torch.no_grad()
def predict(model, scenes: Scenes, norm: Normalizer, device=None, batch_size: int = 256,
            egos_only: bool = False) -> np.ndarray:
    """(S, N, F, 2) predicted positions in metres (section coordinates) for every agent, or with
    ``egos_only`` (S, F, 2) for each scene's ego (:meth:`Predictor.predict_egos`)."""
    device = device or next((p.device for p in model.parameters()), torch.device("cpu"))
    model.eval()
    if egos_only and not getattr(model, "interacts", True):
        scenes = scenes.first_agents(1)  # the ego's path needs no neighbour: batch the egos alone
    shape = scenes.fut_pos.shape
    out = np.zeros((shape[0],) + shape[2:] if egos_only else shape, np.float32)
    for idx in _batches(len(scenes), batch_size, None):
        b = make_batch(scenes.subset(idx), norm).to(device)
        if egos_only:
            out[idx] = to_metres(model.predict_egos(b)[:, None], b, norm)[:, 0].cpu().numpy()
        else:
            out[idx] = to_metres(model(b).pred, b, norm).cpu().numpy()
    return out


@torch.no_grad()
def domain_accuracy(model, scenes: Scenes, domain: np.ndarray, norm: Normalizer, batch_size: int = 256) -> float:
    """Accuracy of an adversarial model's domain classifier on the egos' trajectories of ``scenes``."""
    device = next(model.parameters()).device
    model.eval()
    acc = DomainAccuracy()
    for idx in _batches(len(scenes), batch_size, None):
        b = make_batch(scenes.subset(idx), norm, domain[idx]).to(device)
        out = model.egos(b)
        acc.update(out.domain_logit.float().cpu().numpy(), b.domain.cpu().numpy())
    return acc.compute()


def ego_errors(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """(squared error (S, F) m^2, scored (S, F) bool) of each scene's ego at every future frame:
    the per-window errors the metrics and the bootstrap intervals are made of."""
    if len(scenes) == 0:
        return np.zeros((0, scenes.future), np.float64), np.zeros((0, scenes.future), bool)
    pred = predict(model, scenes, norm, batch_size=batch_size, egos_only=True)  # (S, F, 2) m
    d2 = ((pred.astype(np.float64) - scenes.fut_pos[:, 0]) ** 2).sum(-1)  # (S, F) m^2
    mask = scenes.fut_mask[:, 0] & scenes.hist_mask[:, 0, -1:]
    return np.where(mask, d2, 0.0), mask


def evaluate(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> dict:
    """Metrics of :mod:`model.metrics` on the egos of ``scenes``: each window scored once."""
    m = TrajectoryMetrics(scenes.future, scenes.dt_s)
    d2, mask = ego_errors(model, scenes, norm, batch_size)
    m.update_sq(d2, mask)
    return m.compute()


def _val_ade(model, val: Scenes, norm: Normalizer, batch_size: int) -> float:
    if len(val) == 0:
        return float("nan")
    return evaluate(model, val, norm, batch_size)["ade"]


def _read(path: Path) -> dict:
    """The checkpoint's contents, unpickled with ``weights_only=True`` (tensors and plain values
    only: a file carrying code is refused, never run)."""
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path}: is a directory, not a checkpoint file")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a foreign, truncated or code-carrying file: one clear line
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"checkpoint {path}: cannot be read as a trajadapt checkpoint ({type(e).__name__}: {msg[:200]})") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        fmt = ck.get("format") if isinstance(ck, dict) else type(ck).__name__
        raise CheckpointError(f"checkpoint {path}: not a {CHECKPOINT_FORMAT} file (format {fmt!r})")
    return ck


def load_checkpoint(path: str | Path, device: str = "auto"):
    """(model, normalizer, checkpoint dict) from a self-describing checkpoint; never runs code
    from the file (see :func:`_read`)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    ck = _read(path)
    try:
        cfg = registry.make_config(ck["model"], ck["config"])
        model = registry.build(ck["model"], cfg, ck["future"])
        model.load_state_dict(ck["state_dict"])
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: inconsistent contents ({type(e).__name__}: {str(e)[:200]})") from None
    model.to(pick_device(device)).eval()
    return model, Normalizer(**ck["norm"]), ck
