"""Model benchmark: the studies' training step at the standard preset's sizes and the paper's, in
one run, against the current path before issue 34 (the ``model/`` package of ``--ref``, loaded
beside this one) timed interleaved in the same process.

The step is the studies' (:func:`model.train.train`): batch 128 of each scene's ego,
free-running, the preset's precision (``standard``: fp32; the paper sizes run under the ``full``
preset, ``auto``: bf16 where the CPU has AMX/AVX512-BF16), Adam, the regression loss plus the
domain BCE for the adapted model. Per model and size it prints

- training scenes/s of the reference path and of this tree's, each the median of ``--rounds``
  rounds of ``--steps`` steps, alternated so that load on the machine weighs on both alike, and
  their ratio (median of the per-round ratios);
- where a step's time goes (this tree, one step timed in parts): the encoder (everything of the
  forward pass before the decoder: embeddings, graph layers, encoder layers), the decoder (the
  model's rollout method: the 25 free-running steps; for GRIP also its GRU encoder, for CNN-LSTM
  its social convolution), the loss (with what of the forward pass follows the decoder: the domain head), the backward pass split at the decoder's input into decoder
  and encoder, and the optimiser (zero_grad and step);
- achieved GFLOP/s (``torch.utils.flop_counter``) against a 2048^3 matmul of the same dtype timed
  in this script;
- the rate of this tree's step with 2 torch threads against 1 (the studies run one thread per
  worker, two workers on two cores);
- inference seconds for 300 scenes' egos (fp32);
- per size, the adapted GCN-Transformer's step at larger batches (``--batches``): scenes/s at each
  batch size against batch 128's, alternated round by round. Where a step's cost were per-operation
  overhead, doubling the batch would nearly double the scenes/s; where it is work on the data, the
  rate stays flat.

    python bench/model_bench.py [RUN_DIR] [--sizes standard,paper] [--models ...] [--steps 2] [--rounds 3]
        [--threads 1] [--ref REV] [--batches 128,256,512]
"""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

REF = "1c93a2f"
"""The commit whose ``model/`` is the current path issue 34 measures against."""

SIZE_PRESET = {"standard": "standard", "paper": "full"}
"""Size set -> the study preset whose precision its cells train at."""

DECODER = {"transformer": "core.decode_iterative", "gcn_transformer": "core.decode_iterative",
           "gcn_transformer_da": "core.decode_iterative", "lstm": "rollout", "grip": "decode", "cnn_lstm": "decode"}
"""Per model, the method that is the decoder in the step's breakdown."""


def matmul_gflops(n: int = 2048, reps: int = 10, dtype=torch.float32) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def load_ref(rev: str, into: Path):
    """The ``model`` package of git revision ``rev`` as ``model_ref`` (its imports renamed), or None."""
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:model"], capture_output=True, text=True)
    if names.returncode:
        return None
    pkg = into / "model_ref"
    pkg.mkdir()
    for name in names.stdout.split():
        if name.endswith(".py"):
            src = subprocess.run(["git", "show", f"{rev}:model/{name}"], capture_output=True, text=True, check=True).stdout
            (pkg / name).write_text(re.sub(r"(?m)^(\s*)(from|import) model(\.|\s)", r"\1\2 model_ref\3", src))
    sys.path.insert(0, str(into))
    return importlib.import_module("model_ref.registry")


def make_step(m, batch, precision: str, phases: dict | None = None):
    """The studies' training step of model ``m`` on ``batch``; with ``phases`` (a dict), one call
    also records the seconds of each part of the step into it."""
    from model.losses import domain_bce, ego_mse_m
    from model.precision import autocast

    opt = torch.optim.Adam(m.parameters(), lr=1e-4)
    dev = torch.device("cpu")

    def step():
        with autocast(precision, dev):
            out = m.egos(batch, teacher_forcing=False, grl_lambda=0.5)
        loss = ego_mse_m(out.pred, batch)
        if out.domain_logit is not None:
            loss = loss + domain_bce(out.domain_logit, batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    if phases is None:
        return step
    owner_path, _, meth = DECODER[type_name(m)].rpartition(".")
    owner = m.get_submodule(owner_path) if owner_path else m
    inner = getattr(owner, meth)
    marks = {}

    def timed_decoder(first, *args, **kw):
        marks["dec0"] = time.perf_counter()
        if first.requires_grad:
            first.register_hook(lambda g: marks.__setitem__("bwd_split", time.perf_counter()))
        y = inner(first, *args, **kw)
        marks["dec1"] = time.perf_counter()
        return y

    def parts():
        setattr(owner, meth, timed_decoder)
        try:
            t0 = time.perf_counter()
            with autocast(precision, dev):
                out = m.egos(batch, teacher_forcing=False, grl_lambda=0.5)
            t1 = time.perf_counter()
            loss = ego_mse_m(out.pred, batch)
            if out.domain_logit is not None:
                loss = loss + domain_bce(out.domain_logit, batch)
            t2 = time.perf_counter()
            loss.backward()
            t3 = time.perf_counter()
            opt.step()
            opt.zero_grad(set_to_none=True)
            t4 = time.perf_counter()
        finally:
            delattr(owner, meth)
        split = marks.get("bwd_split", t2)
        phases.update(encoder=(marks["dec0"] - t0) + (t3 - split), decoder=(marks["dec1"] - marks["dec0"]) + (split - t2),
                      loss=(t2 - t1) + (t1 - marks["dec1"]), optimiser=t4 - t3, total=t4 - t0)

    return parts


def type_name(m) -> str:
    return getattr(m, "_bench_name")


def rate(step, steps: int, batch: int = 128) -> float:
    """Scenes/s of ``steps`` calls of ``step`` on batches of ``batch``."""
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return batch * steps / (time.perf_counter() - t)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("run", nargs="?", default="data/sumo/i80-0500-0515-s0",
                   help="a gen-scenes run directory; when it is absent, 3 simulated minutes of I-80 5:00-5:15 are "
                        "generated into data/sumo/bench-i80-0500-0515-3min-s0 (once)")
    p.add_argument("--sizes", default="standard,paper")
    p.add_argument("--steps", type=int, default=2, help="steps per timed round")
    p.add_argument("--rounds", type=int, default=3, help="rounds, reference and this tree alternated")
    p.add_argument("--models", default="const_vel,lstm,grip,cnn_lstm,transformer,gcn_transformer,gcn_transformer_da")
    p.add_argument("--threads", type=int, default=1, help="torch threads (the studies: one per worker)")
    p.add_argument("--ref", default=REF, help="git revision of the reference model package ('none': no reference)")
    p.add_argument("--batches", default="128,256,512", help="batch sizes of the adapted model's batch-scaling line ('' for none)")
    a = p.parse_args(argv)
    from gen import load_scenes
    from model import registry
    from model.batch import Normalizer, make_batch
    from model.precision import cpu_has_fast_bf16, resolve
    from study.catalogue import PRESETS

    run = Path(a.run)
    if not (run / "scenes.npz").exists():
        from gen.simulate import RunSpec, run_one

        run = Path("data/sumo/bench-i80-0500-0515-3min-s0")
        if not (run / "scenes.npz").exists():
            run_one(RunSpec("i80", "0500-0515", None, 3.0, 0, run, progress=False))
    sc = load_scenes(run)
    norm = Normalizer.fit(sc)
    rng = np.random.default_rng(0)
    train_b = make_batch(sc.subset(rng.choice(len(sc), 128, replace=False)), norm, domain=rng.integers(0, 2, 128))
    inf_b = make_batch(sc.subset(rng.choice(len(sc), 300, replace=False)), norm)
    agents = float(train_b.agent_mask.sum(1).float().mean())
    td = tempfile.TemporaryDirectory()
    ref = None if a.ref == "none" else load_ref(a.ref, Path(td.name))
    threads = a.threads
    torch.set_num_threads(threads)
    peak = {"fp32": matmul_gflops(), "bf16": matmul_gflops(dtype=torch.bfloat16)}
    dev = torch.device("cpu")
    print(f"torch {torch.__version__}, {threads} threads; scenes from {run} ({agents:.1f} agents per scene); "
          f"CPU bf16 (AMX/AVX512-BF16): {cpu_has_fast_bf16()}; reference path: "
          + (f"model/ of {a.ref}" if ref is not None else "none"))
    print(f"plain matmul 2048^3: fp32 {peak['fp32']:.1f} GFLOP/s, bf16 {peak['bf16']:.1f} GFLOP/s")
    for size in a.sizes.split(","):
        precision = resolve(PRESETS[SIZE_PRESET[size]].precision, dev)
        print(f"\n{size} sizes ({SIZE_PRESET[size]} preset: {precision}); training scenes/s, batch 128, egos, free-running; "
              f"median of {a.rounds} alternated rounds of {a.steps} steps")
        print(f"{'model':20s} {'params':>10s} {'ref/s':>8s} {'now/s':>8s} {'now/ref':>8s} {'GFLOP/s':>8s} {'% mm':>5s} "
              f"{'enc':>5s} {'dec':>5s} {'loss':>5s} {'opt':>5s} {'2thr/1':>6s} {'infer 300 (s)':>13s}")
        for name in a.models.split(","):
            over = registry.SIZES[size][name]
            torch.manual_seed(0)
            m = registry.build(name, registry.make_config(name, over))
            m._bench_name = name
            nparam = sum(q.numel() for q in m.parameters())
            cols = f"{'-':>8s} {'-':>8s} {'-':>8s} {'-':>8s} {'-':>5s} {'-':>5s} {'-':>5s} {'-':>5s} {'-':>5s} {'-':>6s}"
            if m.trainable:
                m.train()
                step = make_step(m, train_b, precision)
                step()
                with FlopCounterMode(display=False) as fc:
                    step()
                mr, step_r = None, None
                if ref is not None and name in ref.REGISTRY:
                    mr = ref.build(name, ref.make_config(name, over))
                    mr.load_state_dict(m.state_dict())
                    mr.train()
                    step_r = make_step(mr, train_b, precision)
                    step_r()
                now, old, ratio = [], [], []
                for _ in range(a.rounds):
                    if step_r is not None:
                        old.append(rate(step_r, a.steps))
                    now.append(rate(step, a.steps))
                    if step_r is not None:
                        ratio.append(now[-1] / old[-1])
                r_now = float(np.median(now))
                gf = fc.get_total_flops() * r_now / 128 / 1e9
                ph: dict = {}
                part = make_step(m, train_b, precision, ph)
                part()
                shares = {k: [] for k in ("encoder", "decoder", "loss", "optimiser")}
                for _ in range(max(1, a.steps)):
                    part()
                    for k in shares:
                        shares[k].append(ph[k] / ph["total"])
                torch.set_num_threads(2)
                r2 = rate(step, a.steps)
                torch.set_num_threads(threads)
                r1 = rate(step, a.steps)
                refs = (f"{np.median(old):8.1f}", f"{np.median(ratio):7.2f}x") if old else (f"{'-':>8s}", f"{'-':>8s}")
                cols = (f"{refs[0]} {r_now:8.1f} {refs[1]} {gf:8.1f} {100 * gf / peak[precision]:4.0f}% "
                        + " ".join(f"{100 * np.median(v):4.0f}%" for v in shares.values()) + f" {r2 / r1:6.2f}")
            m.eval()
            with torch.no_grad():
                m.predict_egos(inf_b)
                t = time.perf_counter()
                for _ in range(a.steps):
                    m.predict_egos(inf_b)
                di = (time.perf_counter() - t) / a.steps
            print(f"{name:20s} {nparam:10d} {cols} {di:13.3f}", flush=True)
        if a.batches and "gcn_transformer_da" in a.models.split(","):
            batch_scaling(size, precision, sc, norm, [int(b) for b in a.batches.split(",")], a.rounds, a.steps)
    return 0


def batch_scaling(size: str, precision: str, sc, norm, batches: list[int], rounds: int, steps: int) -> None:
    """The adapted GCN-Transformer's studies' step at each batch size, scenes/s, alternated."""
    from model import registry
    from model.batch import make_batch

    torch.manual_seed(0)
    m = registry.build("gcn_transformer_da", registry.make_config("gcn_transformer_da", registry.SIZES[size]["gcn_transformer_da"]))
    m._bench_name = "gcn_transformer_da"
    m.train()
    rng = np.random.default_rng(1)
    runs = {}
    for b in batches:
        batch = make_batch(sc.subset(rng.choice(len(sc), b, replace=len(sc) < b)), norm, domain=rng.integers(0, 2, b))
        runs[b] = make_step(m, batch, precision)
        runs[b]()
    rates: dict[int, list[float]] = {b: [] for b in batches}
    for _ in range(rounds):
        for b, step in runs.items():
            rates[b].append(rate(step, steps, b))
    base = float(np.median(rates[batches[0]]))
    print(f"gcn_transformer_da step by batch ({size}): " + ", ".join(
        f"{b}: {np.median(r):.1f} scenes/s = {np.median(r) / base:.2f} x" for b, r in rates.items()), flush=True)


if __name__ == "__main__":
    sys.exit(main())
