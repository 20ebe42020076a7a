"""Model benchmark at the paper's sizes on this machine: training scenes/s (batch 128) and
inference latency for a batch of 300 scenes (a congested section's worth), with each model's
achieved GFLOP/s (counted by ``torch.utils.flop_counter``) against a plain fp32 matmul timed in the
same script. Constant velocity is the baseline row.

Training is timed three ways in the same run: ``all-agents TF`` (every agent of every scene
predicted with teacher forcing, loss over all of them: the baseline), ``egos TF`` (each scene's ego
only, teacher forcing) and ``egos FR`` (each scene's ego, free-running: the studies' protocol), with
the ratio of the last two to the baseline.

    python bench/model_bench.py [RUN_DIR] [--steps 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode


def matmul_gflops(n: int = 2048, reps: int = 10, dtype=torch.float32) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def flops(fn) -> int:
    with FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops()


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("run", nargs="?", default="data/sumo/i80-0500-0515-s0",
                   help="a gen-scenes run directory; when it is absent, 3 simulated minutes of I-80 5:00-5:15 are "
                        "generated into data/sumo/bench-i80-0500-0515-3min-s0 (once)")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--models", default="const_vel,lstm,grip,cnn_lstm,transformer,gcn_transformer,gcn_transformer_da")
    a = p.parse_args(argv)
    from gen import load_scenes
    from model import registry
    from model.batch import Normalizer, make_batch
    from model.losses import domain_bce, ego_mse_m

    run = Path(a.run)
    if not (run / "scenes.npz").exists():
        from gen.simulate import RunSpec, run_one

        run = Path("data/sumo/bench-i80-0500-0515-3min-s0")
        run_one(RunSpec("i80", "0500-0515", None, 3.0, 0, run, progress=False))
    sc = load_scenes(run)
    from model.precision import autocast, cpu_has_fast_bf16
    norm = Normalizer.fit(sc)
    rng = np.random.default_rng(0)
    train_b = make_batch(sc.subset(rng.choice(len(sc), 128, replace=False)), norm, domain=rng.integers(0, 2, 128))
    inf_b = make_batch(sc.subset(rng.choice(len(sc), 300, replace=False)), norm)
    agents = float(train_b.agent_mask.sum(1).float().mean())
    peak = matmul_gflops()
    peak16 = matmul_gflops(dtype=torch.bfloat16)
    dev = torch.device("cpu")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; scenes from {run} ({agents:.1f} agents per scene); "
          f"CPU bf16 (AMX/AVX512-BF16): {cpu_has_fast_bf16()}")
    print(f"plain matmul 2048^3: fp32 {peak:.1f} GFLOP/s, bf16 {peak16:.1f} GFLOP/s ({peak16 / peak:.1f} x)")
    print("training scenes/s (batch 128): all-agents TF = every agent, teacher forcing, fp32 (the baseline); egos TF / FR = "
          "each scene's ego, teacher forcing / free-running, fp32; FR bf16 = free-running under bf16 autocast; x = ratio "
          "to the baseline; GFLOP/s of FR bf16 against the bf16 matmul")
    print(f"{'model':22s} {'params':>9s} {'all-agents TF/s':>16s} {'egos TF/s':>10s} {'egos FR/s':>10s} {'FR bf16/s':>10s} "
          f"{'FR x':>6s} {'bf16 x':>7s} {'bf16 GFLOP/s':>13s} {'% matmul':>9s} {'infer 300 (s)':>14s} {'infer GFLOP/s':>14s} {'% matmul':>9s}")
    for name in a.models.split(","):
        torch.manual_seed(0)
        m = registry.build(name)
        nparam = sum(q.numel() for q in m.parameters())
        if m.trainable:
            opt = torch.optim.Adam(m.parameters(), lr=1e-4)

            def all_agents():
                out = m(train_b, teacher_forcing=True, grl_lambda=0.5)
                mk = train_b.target_mask
                loss = (((out.pred - train_b.fut) * train_b.scale_m) ** 2).sum(-1)[mk].mean()
                if out.domain_logit is not None:
                    loss = loss + domain_bce(out.domain_logit, train_b)
                return loss

            def egos(tf, precision="fp32"):
                def f():
                    with autocast(precision, dev):
                        out = m.egos(train_b, teacher_forcing=tf, grl_lambda=0.5)
                    loss = ego_mse_m(out.pred, train_b)
                    if out.domain_logit is not None:
                        loss = loss + domain_bce(out.domain_logit, train_b)
                    return loss
                return f

            m.train()
            rates, f_fr = [], 0
            for loss_fn in (all_agents, egos(True), egos(False), egos(False, "bf16")):
                def step():
                    loss = loss_fn()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()

                step()
                f_step = flops(step)
                t = time.perf_counter()
                for _ in range(a.steps):
                    step()
                dt = (time.perf_counter() - t) / a.steps
                rates.append(128 / dt)
                f_fr = f_step / dt / 1e9
            tr = (f"{rates[0]:16.1f} {rates[1]:10.1f} {rates[2]:10.1f} {rates[3]:10.1f} {rates[2] / rates[0]:6.2f} "
                  f"{rates[3] / rates[0]:7.2f} {f_fr:13.1f} {100 * f_fr / peak16:8.0f}%")
        else:
            tr = f"{'-':>16s} {'-':>10s} {'-':>10s} {'-':>10s} {'-':>6s} {'-':>7s} {'-':>13s} {'-':>9s}"
        m.eval()
        with torch.no_grad():
            m(inf_b)
            f_inf = flops(lambda: m(inf_b))
            t = time.perf_counter()
            for _ in range(a.steps):
                m(inf_b)
            di = (time.perf_counter() - t) / a.steps
        print(f"{name:22s} {nparam:9d} {tr} {di:14.3f} {f_inf / di / 1e9:14.1f} {100 * f_inf / di / 1e9 / peak:8.0f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
