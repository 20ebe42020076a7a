"""The measured sweep behind a preset's model sizes and training recipe: validation error against
model size, learning rate and schedule, on the preset's own study data, never on a test set.

Two parts, both written under ``<study out>/sweep/``:

- **cost**: per model and named size (:data:`model.registry.LADDER`), the parameters, the training
  seconds per step (batch 128, free-running, the preset's precision, one torch thread: one worker of
  a two-worker run on two cores) and the inference rate, timed on batches of the study's training
  scenes;
- **trials**: model x size x (learning rate, schedule; for the adapted model also the final
  gradient-reversal weight and the domain-loss weight), each trained like a ``source+target`` cell
  (labelled share 1, the preset's epochs and steps; seed 0 unless ``--seeds`` asks for more) and
  scored on the target's validation windows after every epoch (the learning curve; the studies'
  selection rule, :data:`study.catalogue.SELECTION`); where a
  trial ran on several seeds, ``sweep.md`` adds their mean and spread.

Each trial is its own resumable unit (``trials/<model>/<size>-<schedule>-lr<lr>-<key>/``, keyed by
everything its result depends on); ``sweep.md`` and ``sweep.json`` render from the trials asked for.

    study sweep cross-period --preset standard [--trials lstm:paper:1e-3:cosine,...] [--seeds 0,1,2] [--workers 2]
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from gen.args import SEED_MAX
from gen.executor import ExecutorSpec, cores, map_units, set_torch_threads
from gen.output import write_npz, write_text_atomic
from model import registry
from model.train import VAL_METRICS, TrainConfig, config_dict
from study.catalogue import PRESETS, PROTOCOL_VERSION, SELECTION, StudyConfig, preset_key, preset_train_config
from study.cells import Cell, cell_data, same_key
from study.data import load_domains, scenes_digest
from sumo_scenarios.keys import content_key


@dataclass(frozen=True)
class Trial:
    """One sweep point: a model at a named size with a learning rate and schedule."""

    model: str
    size: str
    lr: float
    schedule: str
    grl_max: float = 1.0
    """The adapted model's final gradient-reversal weight (:attr:`model.train.TrainConfig.grl_max`)."""
    domain_weight: float = 1.0
    """The adapted model's domain-loss weight (:attr:`model.train.TrainConfig.domain_weight`)."""
    seed: int | None = None
    """The training seed (:attr:`model.train.TrainConfig.seed`); None: each of the sweep's seeds."""
    batch: int = 128
    """Windows per batch (:attr:`model.train.TrainConfig.batch_size`)."""
    teacher_forcing: bool = False
    """Train the decoder on the true previous positions (:attr:`model.train.TrainConfig.teacher_forcing`)."""
    precision: str = ""
    """The training forward pass's precision, ``fp32`` or ``bf16``; empty: the preset's."""
    epochs: int = 0
    """Epochs of the preset's steps each (the schedule runs over them); 0: the preset's."""

    def name(self, seed: bool = True) -> str:
        """``model:size:lr:schedule`` with the options that differ from their defaults (the seed
        left out with ``seed`` false: the name of the configuration the seeds share)."""
        extra = "".join(f":{tag}={_fmt(getattr(self, f))}" for tag, (f, _) in OPTIONS.items()
                        if getattr(self, f) != TRIAL_DEFAULTS[f])
        return f"{self.model}:{self.size}:{self.lr:g}:{self.schedule}{extra}" + (
            f":seed={self.seed}" if seed and self.seed is not None else "")

    def key(self) -> dict:
        """The trial as its result key holds it (options at their defaults left out, seed 0 or
        none included, so the keys of trials without them stay as they were)."""
        return {k: v for k, v in asdict(self).items()
                if not (k in TRIAL_DEFAULTS and v == TRIAL_DEFAULTS[k]) and not (k == "seed" and v is None)}

    def config(self) -> tuple:
        """What the trial's seeds share: every field but the seed."""
        return tuple(v for k, v in asdict(self).items() if k != "seed")


ADAPTATION_OPTIONS = {"grl": "grl_max", "dw": "domain_weight"}
"""The adapted model's ``:tag=value`` parts of a trial name and the fields they set."""

RECIPE_OPTIONS = {"b": "batch", "tf": "teacher_forcing", "prec": "precision", "ep": "epochs"}
"""The training recipe's ``:tag=value`` parts of a trial name and the fields they set."""


def _bool01(v: str) -> bool:
    if v not in ("0", "1"):
        raise ValueError(v)
    return v == "1"


def _precision(v: str) -> str:
    if v not in ("fp32", "bf16"):
        raise ValueError(v)
    return v


OPTIONS = {**{tag: (f, float) for tag, f in ADAPTATION_OPTIONS.items()},
           "b": ("batch", int), "tf": ("teacher_forcing", _bool01), "prec": ("precision", _precision), "ep": ("epochs", int)}
"""Every optional ``:tag=value`` part of a trial name (the seed apart): the field and its parser."""

TRIAL_DEFAULTS = {"grl_max": 1.0, "domain_weight": 1.0, "seed": 0, "batch": 128, "teacher_forcing": False, "precision": "",
                  "epochs": 0}


def _fmt(v) -> str:
    return str(int(v)) if isinstance(v, bool) else f"{v:g}" if isinstance(v, (int, float)) else str(v)


DEFAULT_TRIALS = (
    # the recipe (every trial: linear warm-up over the preset's 40 steps, gradient norm clipped at 1):
    # the Graph Embedded Transformer's peak rate, then each other family at a rate of its kind
    [Trial("gcn_transformer", "d64", lr, "cosine") for lr in (3e-4, 1e-3)]
    + [Trial("gcn_transformer", "d64-noskip", 1e-3, "cosine")]  # the graph embedding without the self term
    + [Trial("transformer", "d64", lr, "cosine") for lr in (3e-4, 1e-3)]
    + [Trial("grip", "c32", lr, "cosine") for lr in (3e-3, 1e-3)] + [Trial("grip", "paper", 1e-3, "cosine")]
    + [Trial("cnn_lstm", "paper", lr, "cosine") for lr in (3e-3, 1e-3)]
    + [Trial("lstm", "paper", lr, "cosine") for lr in (3e-3, 1e-3)]
)
"""The sweep of the standard preset (docs/models.md)."""


@dataclass
class SweepConfig:
    """What a sweep run depends on."""

    study: str
    """The study whose data the sweep trains on (its source+target training and validation sets)."""
    out: Path
    """The study's output directory (its data cache is reused; the sweep writes under ``sweep/``)."""
    preset: str = "standard"
    """The preset whose data, epochs and steps the trials use."""
    trials: list[Trial] = field(default_factory=lambda: list(DEFAULT_TRIALS))
    """Trials as ``model:size:lr:schedule[:grl=G][:dw=W]``, comma-separated (``grl``/``dw``: the
    adapted model's final reversal weight and domain-loss weight)."""
    ngsim: list[Path] = field(default_factory=list)
    """The user's NGSIM files, as for the study."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Training seeds of every trial, comma-separated."""
    workers: int = 1
    """Trials trained in parallel (one torch thread each on a two-core machine)."""


def parse_trial(text: str) -> Trial:
    try:
        model, size, lr, schedule, *opts = text.split(":")
        extra = {}
        for o in opts:
            tag, v = o.split("=")
            if tag == "seed":
                extra["seed"] = int(v)
                if not 0 <= extra["seed"] <= SEED_MAX:
                    raise ValueError
            else:
                f, parse = OPTIONS[tag]
                extra[f] = parse(v)
        t = Trial(model, size, float(lr), schedule, **extra)
    except (ValueError, KeyError):
        raise ValueError(f"trial {text!r}: expected model:size:lr:schedule[:grl=G][:dw=W][:b=B][:tf=0|1][:prec=fp32|bf16][:ep=E]"
                         f"[:seed=S] (S in [0, {SEED_MAX}]), e.g. lstm:paper:1e-3:cosine "
                         "or gcn_transformer_da:d64:2e-3:cosine:b=256:prec=bf16") from None
    if size not in registry.LADDER.get(model, {}):
        raise ValueError(f"trial {text!r}: model {model!r} has no size {size!r}; "
                         f"sizes: {sorted(registry.LADDER.get(model, {}))}")
    if schedule not in ("constant", "cosine") or not 0 < t.lr < 1:
        raise ValueError(f"trial {text!r}: the schedule must be constant or cosine and the rate in (0, 1)")
    adapted = getattr(registry.make_config(model, registry.LADDER[model][size]), "adversarial", False)
    if t.key().keys() & set(ADAPTATION_OPTIONS.values()) and not adapted:
        raise ValueError(f"trial {text!r}: grl= and dw= set the adapted model's domain loss; {model!r} has none")
    if not (0 <= t.grl_max <= 10 and 0 <= t.domain_weight <= 10):
        raise ValueError(f"trial {text!r}: grl and dw must lie in [0, 10]")
    if not 1 <= t.batch <= 8192:
        raise ValueError(f"trial {text!r}: the batch (b=) must lie in [1, 8192]")
    if not 0 <= t.epochs <= 1000:
        raise ValueError(f"trial {text!r}: the epochs (ep=) must lie in [1, 1000] (0: the preset's)")
    return t


def expand_seeds(trials: list[Trial], seeds: list[int]) -> list[Trial]:
    """Each trial on each of ``seeds``; a trial that names its seed (``:seed=S``) runs on that one only."""
    out = []
    for t in trials:
        for s in ([t.seed] if t.seed is not None else seeds):
            if (u := replace(t, seed=s)) not in out:
                out.append(u)
    return out


def _study_cfg(cfg: SweepConfig) -> StudyConfig:
    return StudyConfig(study=cfg.study, out=cfg.out, ngsim=cfg.ngsim, preset=cfg.preset)


def cost(model: str, size: str, scenes, steps: int = 3) -> dict:
    """Parameters, training s/step (batch 128, free-running; fp32 and under bf16 autocast) and fp32
    inference scenes/s of one size."""
    import torch

    from model.batch import Normalizer, make_batch
    from model.losses import domain_bce, ego_mse_m
    from model.precision import autocast

    torch.manual_seed(0)
    m = registry.build(model, registry.make_config(model, registry.LADDER[model][size]))
    norm = Normalizer.fit(scenes)
    rng = np.random.default_rng(0)
    b = make_batch(scenes.subset(rng.choice(len(scenes), 128, replace=False)), norm, domain=rng.integers(0, 2, 128))
    out = {"params": int(sum(p.numel() for p in m.parameters()))}
    dev = torch.device("cpu")
    for prec in (["fp32", "bf16"] if m.trainable else []):
        opt = torch.optim.Adam(m.parameters(), lr=1e-3)
        m.train()

        def step():
            with autocast(prec, dev):
                o = m.egos(b, grl_lambda=0.5)
            loss = ego_mse_m(o.pred, b) + (domain_bce(o.domain_logit, b) if o.domain_logit is not None else 0)
            opt.zero_grad()
            loss.backward()
            opt.step()

        step()
        t = time.perf_counter()
        for _ in range(steps):
            step()
        out[f"train_s_per_step_{prec}"] = (time.perf_counter() - t) / steps
    m.eval()
    with torch.no_grad():
        m.predict_egos(b)
        t = time.perf_counter()
        for _ in range(steps):
            m.predict_egos(b)
        out["infer_scenes_per_s"] = 128 * steps / (time.perf_counter() - t)
    return out


def trial_train_config(tc, t: Trial):
    """The preset's training settings with the trial's rate, schedule, domain-loss and recipe options."""
    return replace(tc, lr=t.lr, schedule=t.schedule, grl_max=t.grl_max, domain_weight=t.domain_weight,
                   seed=t.seed or 0, batch_size=t.batch, teacher_forcing=t.teacher_forcing,
                   precision=t.precision or tc.precision, epochs=t.epochs or tc.epochs)


def _trial_key(cfg: SweepConfig, t: Trial, digests: dict, tc) -> dict:
    # the trial's own rate replaces the preset's per-model rates (chosen from trials like this one)
    preset = preset_key(PRESETS[cfg.preset])
    return {"protocol": PROTOCOL_VERSION, "study": cfg.study, "preset": preset, "trial": t.key(),
            "model_config": asdict(registry.make_config(t.model, registry.LADDER[t.model][t.size])),
            "train_config": config_dict(tc), "data": digests}


@dataclass(frozen=True)
class TrialJob:
    """One trial's unit of work, as a worker process receives it."""

    trial: Trial
    directory: Path
    """The trial's directory (``trials/<model>/<size>-<schedule>-lr<lr>-<key>/``)."""
    key: dict
    """Everything its result depends on (:func:`_trial_key`)."""
    train_config: TrainConfig
    """Its :class:`model.train.TrainConfig` (:func:`trial_train_config`)."""
    data_dir: Path
    """The training and validation windows every trial of the sweep trains on."""


def _run_trial(job: TrialJob) -> dict:
    """Train one trial into its directory (a top-level function: it runs in a worker process)."""
    t, d, key, tc, data_dir = job.trial, job.directory, job.key, job.train_config, job.data_dir
    from gen.scenes import Scenes
    from model.train import train

    done = d / "result.json"
    if done.exists():
        finished = json.loads(done.read_text())
        if same_key(finished.get("key"), key):
            return finished
    train_set, val_set = Scenes.load(data_dir / "train.npz"), Scenes.load(data_dir / "val.npz")
    with np.load(data_dir / "labels.npz") as z:
        domain, labelled = z["domain"], z["labelled"]
    d.mkdir(parents=True, exist_ok=True)
    mcfg = registry.make_config(t.model, registry.LADDER[t.model][t.size])
    # each epoch's training seconds, over every invocation that trained the trial (kept beside the
    # checkpoint, which stays free of times)
    times_f = d / "epoch_train_s.json"
    times = json.loads(times_f.read_text()) if times_f.is_file() else []

    def timed(entry: dict) -> None:
        # epoch k's seconds at index k - 1; an epoch whose seconds were not kept (a trial stopped
        # between its checkpoint and this file, or trained before the file existed) stays None
        i = entry["epoch"] - 1
        times[i:] = [None] * (i - len(times)) + [entry["train_s"]]
        write_text_atomic(times_f, json.dumps(times) + "\n")

    t0 = time.perf_counter()
    res = train(t.model, mcfg, train_set, val_set, tc, d / "model.pt", domain=domain, labelled=labelled, progress=False,
                on_epoch=timed)
    out = {"key": key, "trial": asdict(t), "best_val_m": res.best_val_m, "val_metric": tc.val_metric, "epochs": res.epochs_run, "log": res.history,
           "wall_s": time.perf_counter() - t0, "epoch_train_s": times[: len(res.history)]}
    tmp = d / "result.json.tmp"
    tmp.write_text(json.dumps(out, indent=2, sort_keys=True))
    tmp.replace(done)
    print(f"sweep: {t.name()} best validation {tc.val_metric} {res.best_val_m:.3f} m after {res.epochs_run} epochs "
          f"({out['wall_s']:.0f} s)", file=sys.stderr, flush=True)
    return out


def run_sweep(cfg: SweepConfig) -> Path:
    """Every missing trial, then ``sweep.md`` / ``sweep.json``. Returns the sweep directory."""
    from model.precision import pick_device, resolve

    preset = PRESETS[cfg.preset]
    scfg = _study_cfg(cfg)
    data = load_domains(scfg)
    digests = {"source": [scenes_digest(x) for x in (data.source.train, data.source.val)],
               "target": [scenes_digest(x) for x in (data.target.train, data.target.val)]}
    precision = resolve(preset.precision, pick_device("auto"))
    digests["selection"] = SELECTION  # the studies' one protocol: selection rule and balanced domain loss
    tc = preset_train_config(preset, False, precision)
    root = cfg.out / "sweep"
    root.mkdir(parents=True, exist_ok=True)
    # cost of every size of every model asked for (one thread, as one of two workers)
    cost_f = root / "cost.json"
    costs = json.loads(cost_f.read_text()) if cost_f.exists() else {}
    set_torch_threads(max(1, cores() // 2))
    models = sorted({t.model for t in cfg.trials} | {"const_vel"})
    current = []  # the sizes as the registry has them now (cost.json may hold older configs too)
    for m in models:
        for size in registry.LADDER[m]:
            k = f"{m}:{size}:{content_key(asdict(registry.make_config(m, registry.LADDER[m][size])))}"
            current.append(k)
            if k not in costs:
                costs[k] = {"model": m, "size": size, **cost(m, size, data.source.train)}
                tmp = cost_f.with_suffix(".tmp")
                tmp.write_text(json.dumps(costs, indent=2, sort_keys=True))
                tmp.replace(cost_f)
                print(f"sweep cost: {m} {size}: {costs[k]}", file=sys.stderr, flush=True)
    # what every trial trains on, written once for the workers (named by its content)
    cd = cell_data(Cell("source+target", "lstm", 0, 1.0), data)
    data_dir = root / "data" / content_key(digests)
    if not (data_dir / "labels.npz").exists():
        data_dir.mkdir(parents=True, exist_ok=True)
        cd.train.save(data_dir / "train.npz")
        cd.val.save(data_dir / "val.npz")
        write_npz(data_dir / "labels.npz", {"domain": cd.domain, "labelled": cd.labelled})
    jobs = []
    for t in expand_seeds(cfg.trials, cfg.seeds):
        key = _trial_key(cfg, t, digests, tc)  # the preset's config: the trial's own options are in t.key()
        d = root / "trials" / t.model / f"{t.size}-{t.schedule}-lr{t.lr:g}-{content_key(key)}"
        jobs.append(TrialJob(t, d, key, trial_train_config(tc, t), data_dir))
    # each worker gets cores // workers torch threads (gen.executor)
    results = map_units(ExecutorSpec(workers=cfg.workers), _run_trial, jobs, torch=True)
    # constant velocity on the validation windows: the floor every trial is read against
    from model.batch import Normalizer
    from model.evaluate import ego_errors
    from model.metrics import TrajectoryMetrics

    d2, scored = ego_errors(registry.build("const_vel"), cd.val, Normalizer.fit(cd.train))  # (S, F) m^2, scored
    acc = TrajectoryMetrics(cd.val.future, cd.val.dt_s)
    acc.update_sq(d2, scored)
    cv = acc.result()
    e5 = np.sqrt(d2[scored[:, -1], -1])  # each window's error at the last future frame (5 s), m
    tail = {"median_m": float(np.median(e5)), "p90_m": float(np.percentile(e5, 90))} if len(e5) else {}
    render(root, cfg, preset, precision, {k: costs[k] for k in current}, results, cv, tc.val_metric, len(cd.train),
           len(cd.val), tail)
    return root


def render(root: Path, cfg: SweepConfig, preset, precision: str, costs: dict, results: list[dict], cv, metric: str,
           n_train: int, n_val: int, cv_tail: dict | None = None) -> None:
    """``sweep.md`` and ``sweep.json``: the cost table and the trials ranked by the validation
    figure early stopping selects by (``metric``), beside constant velocity's (``cv``)."""
    steps = preset.epochs * preset.steps_per_epoch
    cv_score = getattr(cv, metric)
    col = VAL_METRICS[metric]
    lines = [f"# Sweep: {cfg.study}, preset {cfg.preset}", "",
             f"Trained like `source+target` cells (labelled share 1, seed {', '.join(map(str, cfg.seeds))} unless a trial "
             f"names its own) on {n_train} training windows; scored on "
             f"{n_val} validation windows of the target (the studies' selection rule) after every epoch (no test window is used). Up to "
             f"{preset.epochs} epochs of {preset.steps_per_epoch} steps (batch 128, free-running, {precision} forward pass "
             "unless a trial names b=, tf= or prec=), "
             f"gradient-norm clip {preset.clip_grad_norm:g}; the best epoch by validation `{metric}`. Constant velocity on "
             f"the same validation windows: RMSE average {cv.rmse_average:.3f} m, ADE {cv.ade:.3f} m"
             + (f"; its error at 5 s has median {cv_tail['median_m']:.2f} m and 90th percentile {cv_tail['p90_m']:.2f} m "
                "(heavy-tailed: the squared error, and so the RMSE, is dominated by the tail)" if cv_tail else "") + ".", "",
             "## Cost per size (one torch thread)", "",
             "| model | size | parameters | train s/step fp32 | bf16 | projected cell training (fp32), s | inference scenes/s |",
             "|---|---|---|---|---|---|---|"]
    for k in sorted(costs, key=lambda k: (costs[k]["model"], costs[k]["params"])):
        c = costs[k]
        sps, s16 = c.get("train_s_per_step_fp32"), c.get("train_s_per_step_bf16")
        lines.append(f"| {c['model']} | {c['size']} | {c['params']:,} | {'-' if sps is None else f'{sps:.3f}'} | "
                     f"{'-' if s16 is None else f'{s16:.3f}'} | {'-' if sps is None else f'{sps * steps:.0f}'} | "
                     f"{c['infer_scenes_per_s']:.0f} |")
    lines += ["", f"## Trials (validation {metric}, m)", "",
              f"| model | size | lr | schedule | best validation {metric} | vs constant velocity | ADE at that epoch | epochs | "
              f"wall s | curve ({metric} per epoch) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: (r["trial"]["model"], r["best_val_m"])):
        t = r["trial"]
        best = min(r["log"], key=lambda e: e[col]) if r["log"] else {"val_ade_m": float("nan")}
        curve = " ".join(f"{e[col]:.3f}" for e in r["log"])
        opts = [f"{tag} {_fmt(t.get(f, TRIAL_DEFAULTS[f]))}" for tag, f in {**ADAPTATION_OPTIONS, **RECIPE_OPTIONS, "seed": "seed"}.items()
                if t.get(f, TRIAL_DEFAULTS[f]) != TRIAL_DEFAULTS[f]]
        last = r["log"][-1] if r["log"] else {}
        if "domain_balanced_acc" in last:
            opts.append(f"domain acc {last['domain_balanced_acc']:.2f} at the last epoch")
        name = t["model"] + (f" ({', '.join(opts)})" if opts else "")
        lines.append(f"| {name} | {t['size']} | {t['lr']:g} | {t['schedule']} | {r['best_val_m']:.3f} | "
                     f"{100 * (r['best_val_m'] / cv_score - 1):+.1f} % | {best['val_ade_m']:.3f} | {r['epochs']} | "
                     f"{r['wall_s']:.0f} | {curve} |")
    groups: dict[tuple, list[dict]] = {}  # the trials of one configuration over its seeds
    for r in results:
        groups.setdefault(Trial(**{**TRIAL_DEFAULTS, **r["trial"]}).config(), []).append(r)
    if any(len(g) > 1 for g in groups.values()):
        lines += ["", f"## Across seeds (best validation {metric}, m)", "",
                  "| trial | seeds | mean | std | min - max | vs constant velocity (mean) |", "|---|---|---|---|---|---|"]
        def mean(g):  # NaN figures last
            m = float(np.mean([r["best_val_m"] for r in g]))
            return (m != m, m)

        for g in sorted(groups.values(), key=mean):
            name = Trial(**{**TRIAL_DEFAULTS, **g[0]["trial"]}).name(seed=False)
            v = np.array([r["best_val_m"] for r in g])
            seeds = ", ".join(str(r["trial"].get("seed", 0)) for r in sorted(g, key=lambda r: r["trial"].get("seed", 0)))
            lines.append(f"| {name} | {seeds} | {v.mean():.3f} | {f'{v.std(ddof=1):.3f}' if len(v) > 1 else '-'} | "
                         f"{v.min():.3f} - {v.max():.3f} | {100 * (v.mean() / cv_score - 1):+.1f} % |")
    lines += _time_to_reference(results, preset, metric)
    cmd = "study sweep " + cfg.study + f" --preset {cfg.preset}" + "".join(f" --ngsim {p}" for p in cfg.ngsim)
    if cfg.seeds != [0]:
        cmd += " --seeds " + ",".join(map(str, cfg.seeds))
    lines += ["", f"Command: `{cmd} --trials {','.join(t.name() for t in cfg.trials)}`", ""]
    tmp = root / "sweep.md.tmp"
    tmp.write_text("\n".join(lines))
    tmp.replace(root / "sweep.md")
    tmp = root / "sweep.json.tmp"
    tmp.write_text(json.dumps({"study": cfg.study, "preset": cfg.preset, "precision": precision, "val_metric": metric,
                               "const_vel_val": cv.to_dict(), "const_vel_val_5s_error": cv_tail or {},
                               "costs": costs, "trials": results}, indent=2, sort_keys=True))
    tmp.replace(root / "sweep.json")


def _time_to_reference(results: list[dict], preset, metric: str) -> list[str]:
    """The section that reads recipes by validation error per training second: per trial, the
    training seconds until its first epoch at or below the best validation figure of its
    reference (the same model, size and seed trained with the preset's recipe: its rate, schedule,
    batch 128, free-running, the preset's precision), against the reference's own seconds to that
    best. Empty where no trial has its reference among the results, or no epoch times were kept."""
    col = VAL_METRICS[metric]

    def is_reference(t: dict) -> bool:
        return (all(t.get(f, TRIAL_DEFAULTS[f]) == TRIAL_DEFAULTS[f] for f in (*RECIPE_OPTIONS.values(), *ADAPTATION_OPTIONS.values()))
                and t["lr"] == dict(preset.model_lr).get(t["model"], preset.lr) and t["schedule"] == preset.schedule)

    def timed(r: dict) -> bool:  # every epoch's training seconds kept
        secs = r.get("epoch_train_s") or []
        return len(secs) == len(r["log"]) > 0 and all(x is not None for x in secs)

    def seconds_to(r: dict, target: float) -> float | None:
        s = 0.0
        for e, sec in zip(r["log"], r["epoch_train_s"]):
            s += sec
            if e[col] <= target:
                return s
        return None

    refs = {(r["trial"]["model"], r["trial"]["size"], r["trial"].get("seed", 0)): r for r in results if is_reference(r["trial"])}
    rows = []
    for r in sorted(results, key=lambda r: (r["trial"]["model"], r["trial"]["size"], r["trial"].get("seed", 0))):
        t = r["trial"]
        ref = refs.get((t["model"], t["size"], t.get("seed", 0)))
        if ref is None:
            continue
        if not (timed(r) and timed(ref)):
            rows.append(f"| {Trial(**{**TRIAL_DEFAULTS, **t}).name(seed=False)} | {t.get('seed', 0)} | "
                        f"{ref['best_val_m']:.3f} | - (epoch seconds not all kept) | - |")
            continue
        ref_s = seconds_to(ref, ref["best_val_m"])
        got = seconds_to(r, ref["best_val_m"])
        name = Trial(**{**TRIAL_DEFAULTS, **t}).name(seed=False)
        rows.append(f"| {name} | {t.get('seed', 0)} | {ref['best_val_m']:.3f} | " + ("not reached | - |" if got is None or not ref_s else
                                                             f"{got:.0f} | {got / ref_s:.2f} |"))
    if not rows:
        return []
    return ["", f"## Training seconds to the preset recipe's best validation {metric}", "",
            "Per trial, the seconds of training steps (validation not counted) until its first epoch at or below the best "
            f"validation {metric} of the same model, size and seed trained with the preset's recipe (its rate and "
            "schedule, batch 128, free-running, the preset's precision); the ratio is against that reference's own "
            "seconds to its best (1.00 for the reference itself). Seconds are wall time: compare ratios within one run.", "",
            f"| trial | seed | reference best {metric}, m | seconds to it | vs reference |", "|---|---|---|---|---|", *rows]
