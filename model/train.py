"""One trainer for every model: source and target scenes, optional domain-adversarial loss,
validation-based early stopping, resumable self-describing checkpoints, CPU or CUDA.

A checkpoint holds the model name and config, the window and normalisation settings, the training
config and a description of the data, so :func:`load_checkpoint` rebuilds the model from the file
alone. Training after an interruption resumes from the last finished epoch and reproduces the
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
from model.losses import domain_bce, grl_schedule, masked_mse
from model.metrics import DomainAccuracy, TrajectoryMetrics

CHECKPOINT_FORMAT = "trajadapt-checkpoint-1"


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (paper: Adam 1e-4 without annealing, batch 128)."""

    epochs: int = 100
    """Maximum epochs."""
    batch_size: int = 128
    """Scenes per batch."""
    lr: float = 1e-4
    """Adam learning rate, constant."""
    patience: int = 10
    """Epochs without validation improvement before stopping."""
    seed: int = 0
    """Seed for initialisation, splits, shuffles and dropout."""
    device: str = "auto"
    """``auto`` (CUDA when present, else CPU), ``cpu`` or ``cuda``."""
    target_labelled_fraction: float = 1.0
    """Share of target training vehicles whose futures enter the regression loss; 0 is
    unsupervised adaptation (the domain classifier still sees every target scene)."""
    grl_gamma: float = 10.0
    """Gradient-reversal ramp 2/(1+exp(-gamma p))-1 over training progress p."""
    grl_max: float = 1.0
    """Final gradient-reversal weight."""
    domain_weight: float = 1.0
    """Weight of the BCE domain loss beside the MSE."""
    val_fraction: float = 0.1
    """Share of training vehicles (per domain) held out for validation."""
    max_batches_per_epoch: int = 0
    """Cap on batches per epoch (0 = all); for quick runs."""
    progress: bool = True
    """Show a progress bar per epoch."""


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def split_by_vehicle(scenes: Scenes, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (rest, held) with about ``fraction`` of the ego vehicles held out; each vehicle's
    windows fall on one side only (vehicles are keyed by location, period, seed and id)."""
    if len(scenes) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    key = np.char.add(np.char.add(np.char.add(scenes.location.astype(str), "/"), scenes.period.astype(str)),
                      np.char.add("/", np.char.add(scenes.seed.astype(str), np.char.add("/", scenes.agent_id[:, 0].astype(str)))))
    uniq, inv = np.unique(key, return_inverse=True)
    rng = np.random.default_rng([seed, 104729])
    held_v = rng.permutation(len(uniq))[: int(round(fraction * len(uniq)))]
    held = np.isin(inv, held_v)
    return np.flatnonzero(~held), np.flatnonzero(held)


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


def _save(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def train(
    model_name: str,
    model_config,
    source: Scenes,
    target: Scenes | None,
    cfg: TrainConfig,
    checkpoint: Path,
    data: dict | None = None,
) -> TrainResult:
    """Train ``model_name`` on source (+ target) scenes; write/resume ``checkpoint``."""
    t0 = time.perf_counter()
    checkpoint = Path(checkpoint)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    device = pick_device(cfg.device)
    torch.manual_seed(cfg.seed)
    future = source.future
    model = registry.build(model_name, model_config, future).to(device)

    parts, domains, labelled = [source], [np.zeros(len(source))], [np.ones(len(source), bool)]
    if target is not None and len(target):
        parts.append(target)
        domains.append(np.ones(len(target)))
        lab_idx, _ = split_by_vehicle(target, 1.0 - cfg.target_labelled_fraction, cfg.seed + 1)
        lab = np.zeros(len(target), bool)
        lab[lab_idx] = True
        labelled.append(lab)
    allsc = Scenes.concat(parts)
    dom = np.concatenate(domains)
    lab = np.concatenate(labelled)
    tr_idx, va_idx = split_by_vehicle(allsc, cfg.val_fraction, cfg.seed)
    va_idx = va_idx[lab[va_idx]]  # validation scores labelled futures only
    norm = Normalizer.fit(allsc.subset(tr_idx))
    train_set, val_set = allsc.subset(tr_idx), allsc.subset(va_idx)
    dom_tr, lab_tr = dom[tr_idx], lab[tr_idx]

    meta = {
        "format": CHECKPOINT_FORMAT,
        "model": model_name,
        "config": asdict(model.cfg),
        "future": future,
        "history": source.history,
        "dt_s": source.dt_s,
        "norm": norm.to_dict(),
        "train_config": asdict(cfg),
        "data": {**(data or {}), "train_scenes": int(len(train_set)), "val_scenes": int(len(val_set)),
                 "source_scenes": int(len(source)), "target_scenes": int(0 if target is None else len(target))},
    }
    state = {"epoch": 0, "best_val": math.inf, "bad_epochs": 0, "log": [], "done": False}
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr) if model.trainable else None
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if checkpoint.exists():
        ck = torch.load(checkpoint, map_location=device, weights_only=False)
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
        state.update(done=True, best_val=_val_ade(model, val_set, norm, device, cfg.batch_size))
        _save(checkpoint, {**meta, "state_dict": model.state_dict(), "last_state": None, "optimizer": None,
                           "train_state": state, "done": True})
        return TrainResult(checkpoint, 0, state["best_val"], [], time.perf_counter() - t0)

    n_batches = math.ceil(len(train_set) / cfg.batch_size)
    if cfg.max_batches_per_epoch:
        n_batches = min(n_batches, cfg.max_batches_per_epoch)
    total_steps = max(1, cfg.epochs * n_batches)
    while state["epoch"] < cfg.epochs and state["bad_epochs"] < cfg.patience:
        ep = state["epoch"]
        rng = np.random.default_rng([cfg.seed, ep])
        torch.manual_seed(cfg.seed * 100_003 + ep)
        model.train()
        sums = {"mse": 0.0, "bce": 0.0, "n": 0}
        acc = DomainAccuracy()
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=n_batches, desc=f"{model_name} epoch {ep + 1}", leave=False, file=sys.stderr)
        for k, idx in enumerate(_batches(len(train_set), cfg.batch_size, rng)):
            if k >= n_batches:
                break
            batch = make_batch(train_set.subset(idx), norm, dom_tr[idx], lab_tr[idx]).to(device)
            lam = grl_schedule((ep * n_batches + k) / total_steps, cfg.grl_gamma, cfg.grl_max)
            out = model(batch, teacher_forcing=True, grl_lambda=lam)
            loss = mse = masked_mse(out.pred, batch)
            if out.domain_logit is not None:
                bce = domain_bce(out.domain_logit, batch)
                loss = loss + cfg.domain_weight * bce
                sums["bce"] += float(bce.detach())
                acc.update(out.domain_logit.detach().cpu().numpy(), batch.domain.cpu().numpy())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sums["mse"] += float(mse.detach())
            sums["n"] += 1
            if bar is not None:
                bar.set_postfix(mse=f"{sums['mse'] / sums['n']:.4g}")
                bar.update(1)
        if bar is not None:
            bar.close()
        val = _val_ade(model, val_set, norm, device, cfg.batch_size)
        entry = {"epoch": ep + 1, "train_mse": sums["mse"] / max(1, sums["n"]), "val_ade_m": val}
        if model.adversarial:
            entry["train_bce"] = sums["bce"] / max(1, sums["n"])
            entry["domain_acc"] = acc.compute()
        state["log"].append(entry)
        if cfg.progress:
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
    """Accuracy of an adversarial model's domain classifier on ``scenes``."""
    device = next(model.parameters()).device
    model.eval()
    acc = DomainAccuracy()
    for idx in _batches(len(scenes), batch_size, None):
        b = make_batch(scenes.subset(idx), norm, domain[idx]).to(device)
        out = model(b)
        acc.update(out.domain_logit.cpu().numpy(), b.domain.cpu().numpy())
    return acc.compute()


def evaluate(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> dict:
    """Metrics of :mod:`model.metrics` on ``scenes`` (agents observed at the current frame)."""
    m = TrajectoryMetrics(scenes.future, scenes.dt_s)
    if len(scenes):
        pred = predict(model, scenes, norm, batch_size=batch_size)
        mask = scenes.fut_mask & scenes.hist_mask[:, :, -1:]
        m.update(pred, scenes.fut_pos, mask)
    return m.compute()


def _val_ade(model, val: Scenes, norm: Normalizer, device, batch_size: int) -> float:
    if len(val) == 0:
        return float("nan")
    return evaluate(model, val, norm, batch_size)["ade"]


def load_checkpoint(path: str | Path, device: str = "auto"):
    """(model, normalizer, checkpoint dict) from a self-describing checkpoint."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if ck.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a trajadapt checkpoint (format {ck.get('format')!r})")
    cfg = registry.make_config(ck["model"], ck["config"])
    model = registry.build(ck["model"], cfg, ck["future"])
    model.load_state_dict(ck["state_dict"])
    model.to(pick_device(device)).eval()
    return model, Normalizer(**ck["norm"]), ck
