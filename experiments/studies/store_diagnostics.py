"""Training-length and stopping diagnostics of a study's results store: what docs/studies.md says
of a plateau-stopped run, from the committed cells alone.

    python experiments/studies/store_diagnostics.py results/cross-city-converged

Prints, over the trained cells: evaluations run and how many stopped at the minimum, the kept
evaluation, the evaluation-to-evaluation change of the validation Average (median and largest),
training seconds per step and how many cells' training loss was still falling at the stop,
the reversal weight at stop, per seed group whether its worst target-test seed is its
shortest-trained, per DA / no-DA seed pair whether the longer-trained model is the better one,
the adapted model's classifier AUC per cell, source + target minus target-only at labelled 1 for
both models (paired, :func:`study.paired.paired_by_seed`), and each setting's mean best
validation Average.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from study.paired import paired_by_seed
from study.tables import cell_sums


def main(argv=None) -> int:
    store = Path((argv or sys.argv[1:])[0])
    cells = {}
    for f in sorted(store.glob("cells/*/*/*/result.json")):
        r = json.loads(f.read_text())
        c = r["cell"]
        cells[(c["setting"], c["model"], c["labelled"], c["seed"])] = (r, f.parent)
    trained = {k: v for k, v in cells.items() if k[1] != "const_vel"}
    min_epochs = next(iter(trained.values()))[0]["key"]["train_config"].get("min_epochs", 0)
    epochs = [r["epochs"] for r, _ in trained.values()]
    kept, jumps = [], []
    for r, _ in trained.values():
        v = np.array([e["val_rmse_average_m"] for e in r["log"]])
        kept.append(int(v.argmin()) + 1)
        jumps += list(np.abs(np.diff(v)) / v[:-1])
    print(f"{len(trained)} trained cells: {min(epochs)}-{max(epochs)} evaluations, {sum(e == min_epochs for e in epochs)} at the "
          f"minimum of {min_epochs}; kept evaluation {min(kept)}-{max(kept)}; validation Average from one evaluation to the next: "
          f"median {100 * np.median(jumps):.1f} %, largest {100 * max(jumps):.1f} %")
    per_step = [r["train_wall_s"] / (r["epochs"] * r["log"][0]["steps"]) for r, _ in trained.values()]
    falling = sum(r["log"][-1]["train_mse_m2"] < r["log"][-4]["train_mse_m2"] for r, _ in trained.values() if len(r["log"]) >= 4)
    print(f"training seconds per step {min(per_step):.2f}-{max(per_step):.2f}; training loss at the last evaluation below "
          f"its value three evaluations earlier in {falling} of {len(trained)} cells")
    lam = [r["log"][-1].get("grl_lambda") for k, (r, _) in trained.items() if k[1] == "gcn_transformer_da"]
    if lam:
        print(f"reversal weight at stop: {min(lam):.2f}-{max(lam):.2f}")
    groups = defaultdict(dict)
    for k, (r, _) in trained.items():
        groups[k[:3]][k[3]] = (r["epochs"], r["target_test"]["rmse_average"])
    worst_short = sum(g[max(g, key=lambda s: g[s][1])][0] == min(e for e, _ in g.values()) for g in groups.values())
    print(f"seed groups whose worst target-test seed is (one of) the shortest-trained: {worst_short} of {len(groups)}")
    longer, pairs = 0, 0
    for (setting, model, lab), g in groups.items():
        if model != "gcn_transformer_da" or (setting, "gcn_transformer", lab) not in groups:
            continue
        h = groups[(setting, "gcn_transformer", lab)]
        for s in set(g) & set(h):
            if g[s][0] != h[s][0]:
                pairs += 1
                longer += (g[s][0] > h[s][0]) == (g[s][1] < h[s][1])
    print(f"DA / no-DA seed pairs of unequal length in which the longer-trained is better on the target test: {longer} of {pairs}")
    auc = sorted(r["domain_auc_test"] for k, (r, _) in trained.items() if k[1] == "gcn_transformer_da")
    print("adapted model's own classifier, test AUC per cell: " + ", ".join(f"{a:.3f}" for a in auc))

    def sums(setting, model, lab):
        return {k[3]: cell_sums(d, "target_test") for k, (_, d) in cells.items() if k[:3] == (setting, model, lab)}

    for model in ("gcn_transformer", "gcn_transformer_da"):
        p = paired_by_seed(sums("source+target", model, 1.0), sums("target-only", "gcn_transformer", 1.0))
        if p is not None:
            print(f"source+target {model} minus target-only gcn_transformer, labelled 1, target-test Average: "
                  f"{p.mean['average']:+.3f} [{p.low['average']:+.3f}, {p.high['average']:+.3f}] m")
    for key, g in sorted(groups.items(), key=str):
        best = [min(e["val_rmse_average_m"] for e in cells[(*key, s)][0]["log"]) for s in g]
        print(f"{key[0]} {key[1]} labelled {key[2]}: mean best validation Average {np.mean(best):.3f} m, "
              f"evaluations {[g[s][0] for s in sorted(g)]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
