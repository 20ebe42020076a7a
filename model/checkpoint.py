"""The checkpoint format: one self-describing file per trained model.

A checkpoint holds the model name and config, the window (history and future frames, time step),
the normalisation, the regression scale, the training config and a description of the data, all
as plain values, beside the weights (best and last), the optimiser state and the trainer's
progress. It loads with ``torch.load(weights_only=True)``, so opening one never runs code from it,
and :meth:`Checkpoint.build_model` rebuilds the model from the file alone.

On disk it is a dict tagged ``format: trajadapt-checkpoint-2`` (:meth:`Checkpoint.to_dict`);
in memory a :class:`Checkpoint`. The trainer (:mod:`model.train`) writes it; inference
(:mod:`model.evaluate`), the studies and the live loop read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from model import registry
from model.base import Predictor
from model.batch import Normalizer
from model.precision import pick_device

CHECKPOINT_FORMAT = "trajadapt-checkpoint-2"


class CheckpointError(ValueError):
    """A file that is not a loadable trajadapt checkpoint."""


@dataclass
class Checkpoint:
    """A trained (or training) model as stored in one file."""

    model: str
    """Registry name of the model (:mod:`model.registry`)."""
    config: dict
    """The model's config as plain values (``asdict`` of its config dataclass)."""
    future: int
    """Predicted future frames."""
    history: int
    """Observed history frames."""
    dt_s: float
    """Time between scene frames, s."""
    norm: Normalizer
    """The normalisation fitted on the training scenes."""
    state_dict: dict
    """The weights to use: those of the best validation epoch."""
    reg_scale_m2: float = 1.0
    """The regression loss's fixed scale: constant velocity's MSE on the labelled training
    windows, m^2."""
    train_config: dict = field(default_factory=dict)
    """The training config as plain values (``asdict`` of :class:`model.train.TrainConfig`)."""
    data: dict = field(default_factory=dict)
    """A description of the training data, plain values (the caller's, plus scene counts)."""
    last_state: dict | None = None
    """The weights after the last finished epoch (resuming continues from these); None for models
    without training."""
    optimizer: dict | None = None
    """The optimiser state after the last finished epoch; None for models without training."""
    train_state: dict = field(default_factory=dict)
    """The trainer's progress: ``epoch``, ``best_val`` (m), ``bad_epochs``, ``log`` (one dict per
    epoch), ``done``."""
    done: bool = False
    """Training finished: resuming returns at once."""
    path: Path | None = field(default=None, compare=False)
    """The file this was read from (for messages; not stored)."""

    def to_dict(self) -> dict:
        """The stored form: plain values and tensors, in the file's key order."""
        return {"format": CHECKPOINT_FORMAT, "model": self.model, "config": self.config, "future": self.future,
                "history": self.history, "dt_s": self.dt_s, "norm": self.norm.to_dict(),
                "reg_scale_m2": self.reg_scale_m2, "train_config": self.train_config, "data": self.data,
                "state_dict": self.state_dict, "last_state": self.last_state, "optimizer": self.optimizer,
                "train_state": self.train_state, "done": self.done}

    def save(self, path: str | Path) -> None:
        """Write to ``path`` atomically (a temporary name beside it, then renamed): an interrupted
        write never leaves a truncated checkpoint under the real name."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(_canonical(self.to_dict()), tmp)
        tmp.replace(path)

    @staticmethod
    def load(path: str | Path) -> "Checkpoint":
        """Read ``path``, unpickled with ``weights_only=True`` (tensors and plain values only: a
        file carrying code is refused, never run); any unreadable file is one-line
        :class:`CheckpointError`."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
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
        try:
            optional = {k: ck[k] for k in ("reg_scale_m2", "train_config", "data", "last_state", "optimizer",
                                           "train_state", "done") if k in ck}
            return Checkpoint(model=ck["model"], config=ck["config"], future=ck["future"], history=ck["history"],
                              dt_s=ck["dt_s"], norm=Normalizer(**ck["norm"]), state_dict=ck["state_dict"],
                              **optional, path=path)
        except (KeyError, TypeError) as e:
            raise _inconsistent(path, e) from None

    def check_window(self, history: int, future: int, dt_s: float, user: str = "the live run") -> None:
        """Refuse windows other than the ones it was trained on (``user`` names who asks), before
        anything is built for them."""
        if self.history != history or self.future != future or abs(self.dt_s - dt_s) > 1e-9:
            raise ValueError(
                f"checkpoint was trained on {self.history} history + {self.future} future frames at "
                f"{self.dt_s} s; {user} uses {history} + {future} at {dt_s} s"
            )

    def build_model(self, device: str | torch.device = "auto") -> Predictor:
        """The model with its best weights, in eval mode on ``device`` (``auto``: CUDA when
        present)."""
        try:
            cfg = registry.stored_config(self.model, self.config)
            model = registry.build(self.model, cfg, self.future)
            model.load_state_dict(self.state_dict)
        except (KeyError, TypeError, RuntimeError, ValueError) as e:
            raise _inconsistent(self.path, e) from None
        device = device if isinstance(device, torch.device) else pick_device(device)
        return model.to(device).eval()


def _inconsistent(path: Path | None, e: Exception) -> CheckpointError:
    return CheckpointError(f"checkpoint {path}: inconsistent contents ({type(e).__name__}: {str(e)[:200]})")


def _canonical(obj, seen: dict | None = None):
    """``obj`` rebuilt so that its pickle depends on its values alone: the pickler writes an object
    met twice as a reference, so a value shared in memory (an epoch's validation figure that is
    also the best one) would give other bytes than the same values read back from a file (a
    resumed run). Equal strings, floats and ints become one object each; tensors are kept."""
    seen = {} if seen is None else seen
    if isinstance(obj, dict):
        return {_canonical(k, seen): _canonical(v, seen) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        out = [_canonical(v, seen) for v in obj]
        return out if isinstance(obj, list) else tuple(out)
    if type(obj) in (str, float, int):
        return seen.setdefault((type(obj), repr(obj)), obj)
    return obj


def load_checkpoint(path: str | Path, device: str = "auto") -> tuple[Predictor, Normalizer, Checkpoint]:
    """(model, normalizer, checkpoint) from a self-describing checkpoint file; never runs code
    from the file (see :meth:`Checkpoint.load`)."""
    ck = Checkpoint.load(path)
    return ck.build_model(device), ck.norm, ck
