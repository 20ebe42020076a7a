"""study sweep on tiny data: trials train on the study's training windows and are scored on its
validation windows only; a rerun trains nothing again; the page lists every trial and size."""

import json

import pytest

from study.cli import main


@pytest.mark.slow
def test_sweep_trials_cost_and_resume(tmp_path, capsys):
    out = tmp_path / "cp"
    trials = "lstm:h64:1e-3:cosine,lstm:h64:1e-4:constant"
    assert main(["sweep", "cross-period", "--preset", "quick", "--trials", trials, "--out", str(out)]) == 0
    js = json.loads((out / "sweep" / "sweep.json").read_text())
    assert sorted((r["trial"]["lr"], r["trial"]["schedule"]) for r in js["trials"]) == [(1e-4, "constant"), (1e-3, "cosine")]
    for r in js["trials"]:
        data = r["key"]["data"]  # the data's keys (train, val) and the selection rule they are scored by
        assert set(data) == {"source", "target", "selection"} and len(data["source"]) == len(data["target"]) == 2
        assert len(r["log"]) == r["epochs"] and all("val_ade_m" in e and "val_rmse_average_m" in e for e in r["log"])
        assert r["val_metric"] == "rmse_average" and r["best_val_m"] == min(e["val_rmse_average_m"] for e in r["log"])
    assert {(c["model"], c["size"]) for c in js["costs"].values()} == {("lstm", "paper"), ("lstm", "h64"), ("const_vel", "paper")}
    md = (out / "sweep" / "sweep.md").read_text()
    assert "Constant velocity on the same validation windows: RMSE average" in md and md.count("| lstm | h64 |") == 3  # 1 cost row + 2 trials
    first = sorted(p.stat().st_mtime_ns for p in (out / "sweep" / "trials").rglob("model.pt"))
    # a cost measured for a config the registry no longer has stays in cost.json, off the page
    cost_f = out / "sweep" / "cost.json"
    costs = json.loads(cost_f.read_text())
    stale = next(k for k in costs if k.startswith("lstm:h64:"))
    cost_f.write_text(json.dumps({**costs, "lstm:h64:0000000000000000": {**costs[stale], "params": 1}}))
    assert main(["sweep", "cross-period", "--preset", "quick", "--trials", trials, "--out", str(out)]) == 0
    assert sorted(p.stat().st_mtime_ns for p in (out / "sweep" / "trials").rglob("model.pt")) == first  # nothing retrained
    js2 = json.loads((out / "sweep" / "sweep.json").read_text())
    assert js2["trials"] == js["trials"] and js2["costs"] == js["costs"]
    assert (out / "sweep" / "sweep.md").read_text().count("| lstm | h64 |") == 3
    # more seeds: only the new seeds train, the page adds their mean and spread
    assert main(["sweep", "cross-period", "--preset", "quick", "--trials", trials, "--seeds", "0,1", "--out", str(out)]) == 0
    assert sorted(p.stat().st_mtime_ns for p in (out / "sweep" / "trials").rglob("model.pt"))[:2] == first
    js3 = json.loads((out / "sweep" / "sweep.json").read_text())
    assert sorted(r["trial"]["seed"] for r in js3["trials"]) == [0, 0, 1, 1]
    md = (out / "sweep" / "sweep.md").read_text()
    assert "## Across seeds" in md and md.count("| lstm:h64:0.001:cosine | 0, 1 |") == 1 and "--seeds 0,1" in md


def test_an_adapted_trial_sets_its_domain_loss_and_keeps_other_keys():
    """grl= and dw= reach the adapted trial's training config and its key; a trial without them
    has the key it had before the options existed (its finished result is found again)."""
    from model.train import TrainConfig
    from study.sweep import Trial, parse_trial, trial_train_config

    t = parse_trial("gcn_transformer_da:d64:1e-3:cosine:grl=0.3:dw=0.1")
    assert (t.grl_max, t.domain_weight) == (0.3, 0.1) and t.name() == "gcn_transformer_da:d64:0.001:cosine:grl=0.3:dw=0.1"
    assert parse_trial(t.name()) == t
    tc = trial_train_config(TrainConfig(), t)
    assert (tc.grl_max, tc.domain_weight, tc.lr, tc.schedule) == (0.3, 0.1, 1e-3, "cosine")
    plain = parse_trial("lstm:paper:1e-3:cosine")
    assert plain.key() == {"model": "lstm", "size": "paper", "lr": 1e-3, "schedule": "cosine"}
    assert t.key()["grl_max"] == 0.3 and Trial("gcn_transformer_da", "d64", 1e-3, "cosine", grl_max=0.3).key().get("domain_weight") is None


def test_a_trial_seed_reaches_training_and_keeps_seed_zero_keys():
    from model.train import TrainConfig
    from study.sweep import expand_seeds, parse_trial, trial_train_config

    t = parse_trial("lstm:paper:1e-3:cosine:seed=2")
    assert t.seed == 2 and t.name() == "lstm:paper:0.001:cosine:seed=2" and parse_trial(t.name()) == t
    assert t.name(seed=False) == "lstm:paper:0.001:cosine" and trial_train_config(TrainConfig(), t).seed == 2
    plain = parse_trial("lstm:paper:1e-3:cosine")
    assert "seed" not in plain.key() and t.key()["seed"] == 2
    assert [u.seed for u in expand_seeds([plain, t], [0, 1])] == [0, 1, 2]  # a named seed is not expanded
    zero = parse_trial("lstm:paper:1e-3:cosine:seed=0")
    assert [u.seed for u in expand_seeds([zero], [1, 2])] == [0] and zero.name().endswith(":seed=0")
    assert zero.key() == plain.key() == expand_seeds([plain], [0])[0].key()  # seed 0 trains as before: one key
    assert trial_train_config(TrainConfig(), plain).seed == 0
    for bad in ("seed=x", "seed=-1", "seed=99999999999"):
        with pytest.raises(ValueError, match="expected model:size"):
            parse_trial("lstm:paper:1e-3:cosine:" + bad)
