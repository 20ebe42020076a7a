"""The domain probe: how much of the domain a trained model's ego latent still tells, whatever the
model and whether it was adapted or not.

A fresh logistic classifier reads the frozen latent of each ego (:meth:`model.base.Predictor.ego_latent`,
the vector the model predicts from) and is fitted to tell the source's windows from the target's
on the validation windows of both domains, then scored on the test windows: the area under the
ROC curve (0.5: the latent tells nothing; 1: it separates the domains) and the balanced accuracy
at logit 0 (the fit weighs both domains equally, so 0 is its decision point). Unlike the adapted
model's own classifier, which plays a game against the encoder and can read chance while the
domains stay separable, the probe is trained after the fact with nothing pushing back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gen.scenes import Scenes
from model.batch import Normalizer, make_batch
from model.evaluate import index_batches
from model.metrics import balanced_accuracy, roc_auc


@dataclass
class ProbeResult:
    """A domain probe's scores on the test windows."""

    auc: float
    """Area under the ROC curve of the probe's logit (target = positive) on the test windows."""
    balanced_accuracy: float
    """Mean of the two domains' recalls at logit 0 on the test windows."""
    fit_windows: int
    """Validation windows (both domains) the probe was fitted on."""
    test_windows: int
    """Test windows (both domains) it was scored on."""
    dim: int
    """Width of the latent."""


@torch.no_grad()
def ego_latents(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> np.ndarray | None:
    """(S, d) float64 the frozen ego latents of ``scenes`` (eval mode), or None for a model without one."""
    device = next((p.device for p in model.parameters()), torch.device("cpu"))
    model.eval()
    out = []
    for idx in index_batches(len(scenes), batch_size):
        z = model.ego_latent(make_batch(scenes.subset(idx), norm).to(device))
        if z is None:
            return None
        out.append(z.float().cpu().numpy().astype(np.float64))
    return np.concatenate(out) if out else None


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-3, iters: int = 200) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """A class-balanced, L2-regularised logistic regression of ``y`` (0/1) on ``x`` (S, d),
    features standardised on ``x``; returns (weights (d,), bias, feature means, feature scales).
    Fitted with L-BFGS in float64 (a convex problem: the result does not depend on a seed)."""
    mu, sd = x.mean(0), x.std(0)
    sd = np.where(sd > 1e-12, sd, 1.0)
    X = torch.from_numpy((x - mu) / sd)
    Y = torch.from_numpy(y.astype(np.float64))
    share = float(Y.mean())
    wts = torch.where(Y > 0.5, 0.5 / max(share, 1e-12), 0.5 / max(1 - share, 1e-12))  # each domain half
    w = torch.zeros(X.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=1.0, max_iter=iters, line_search_fn="strong_wolfe", tolerance_grad=1e-9)

    def closure():
        opt.zero_grad()
        loss = (torch.nn.functional.binary_cross_entropy_with_logits(X @ w + b, Y, weight=wts)
                + l2 * (w * w).sum())
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    return w.detach().numpy(), float(b.detach()), mu, sd


def domain_probe(model, fit: tuple[Scenes, Scenes], test: tuple[Scenes, Scenes], norm: Normalizer) -> ProbeResult | None:
    """Fit the probe on the (source, target) scenes ``fit`` and score it on ``test``; None for a
    model without a latent or where a domain has no window."""
    if any(len(s) == 0 for s in (*fit, *test)):
        return None
    parts = [ego_latents(model, s, norm) for s in (*fit, *test)]
    if any(p is None for p in parts):
        return None
    xf, yf = np.concatenate(parts[:2]), np.r_[np.zeros(len(parts[0])), np.ones(len(parts[1]))]
    xt, yt = np.concatenate(parts[2:]), np.r_[np.zeros(len(parts[2])), np.ones(len(parts[3]))]
    w, b, mu, sd = fit_logistic(xf, yf)
    logit = ((xt - mu) / sd) @ w + b
    return ProbeResult(roc_auc(logit, yt), balanced_accuracy(logit, yt), int(len(xf)), int(len(xt)), int(xf.shape[1]))
