"""Learning curves of a cell: the trainer's per-evaluation log as a small CSV (kept in the results
store beside the result), TensorBoard event files where the ``tensorboard`` package is installed
(optional: event files carry a host name and wall times, so they are never part of a result), and
a study's curves as one PNG."""

from __future__ import annotations

from pathlib import Path

from gen.output import write_text_atomic

CURVE_COLUMNS = ("step", "epoch", "train_mse_m2", "val_rmse_average_m", "val_ade_m", "grl_lambda", "train_bce",
                 "domain_balanced_acc", "prior_entropy")
"""The columns of ``curve.csv`` (empty where a cell logs no such value: the domain columns belong
to the adapted model)."""


def curve_csv(log: list[dict]) -> str:
    """The log (one dict per evaluation) as CSV text, fixed columns, 6 significant digits."""
    rows = [",".join(CURVE_COLUMNS)]
    for e in log:
        step = e.get("step", e.get("epoch", 0) * e.get("steps", 0))
        vals = [step] + [e.get(c) for c in CURVE_COLUMNS[1:]]
        rows.append(",".join("" if v is None else f"{v:.6g}" if isinstance(v, float) else str(v) for v in vals))
    return "\n".join(rows) + "\n"


def read_curve(text: str) -> list[dict]:
    """``curve.csv`` text -> one dict per evaluation (floats; absent values left out)."""
    lines = text.strip().splitlines()
    head = lines[0].split(",")
    return [{k: float(v) for k, v in zip(head, line.split(",")) if v != ""} for line in lines[1:]]


def write_curve(d: Path, log: list[dict]) -> None:
    """``d/curve.csv`` and, where ``torch.utils.tensorboard`` can be imported, event files under
    ``d/tb/``."""
    write_text_atomic(Path(d) / "curve.csv", curve_csv(log))
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # the tensorboard package is optional
        return
    with SummaryWriter(str(Path(d) / "tb")) as w:
        for e in log:
            step = int(e.get("step", e.get("epoch", 0)))
            for c in CURVE_COLUMNS[2:]:
                if e.get(c) is not None:
                    w.add_scalar(c, float(e[c]), step)


def plot_curves(path: Path, curves: dict[str, list[dict]], title: str) -> None:
    """One PNG of the validation Average against the optimiser step, one line per cell (``curves``:
    label -> :func:`read_curve` rows), the adapted cells' reversal weight on a second panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for label, rows in sorted(curves.items()):
        pts = [(r["step"], r["val_rmse_average_m"]) for r in rows if "val_rmse_average_m" in r]
        if pts:
            ax.plot(*zip(*pts), lw=0.8, label=label)
        lam = [(r["step"], r["grl_lambda"]) for r in rows if "grl_lambda" in r]
        if lam:
            ax2.plot(*zip(*lam), lw=0.8, label=label)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("validation RMSE Average (m)")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=5, ncol=2)
    ax2.set_xlabel("optimiser step")
    ax2.set_ylabel("reversal weight (adapted cells)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
