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
        assert len(r["epoch_train_s"]) == r["epochs"] and all(s > 0 for s in r["epoch_train_s"])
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


def test_recipe_options_reach_training_and_keep_other_keys():
    """b=, tf= and prec= set the trial's batch, teacher forcing and precision; a trial without
    them keeps the key it had before they existed."""
    from model.train import TrainConfig
    from study.sweep import parse_trial, trial_train_config

    t = parse_trial("transformer:d64:2e-3:cosine:b=256:tf=1:prec=bf16:ep=3")
    assert (t.batch, t.teacher_forcing, t.precision, t.epochs) == (256, True, "bf16", 3)
    assert t.name() == "transformer:d64:0.002:cosine:b=256:tf=1:prec=bf16:ep=3" and parse_trial(t.name()) == t
    tc = trial_train_config(TrainConfig(precision="fp32", epochs=8), t)
    assert (tc.batch_size, tc.teacher_forcing, tc.precision, tc.lr, tc.epochs) == (256, True, "bf16", 2e-3, 3)
    assert trial_train_config(TrainConfig(epochs=8), parse_trial("transformer:d64:1e-3:cosine")).epochs == 8
    plain = parse_trial("transformer:d64:1e-3:cosine")
    assert plain.key() == {"model": "transformer", "size": "d64", "lr": 1e-3, "schedule": "cosine"}
    assert trial_train_config(TrainConfig(precision="fp32"), plain).precision == "fp32"
    assert t.key()["batch"] == 256 and t.key()["teacher_forcing"] is True and t.key()["precision"] == "bf16"
    for bad in ("b=0", "b=x", "tf=2", "prec=fp16", "zz=1", "ep=-1", "ep=1.5"):
        with pytest.raises(ValueError, match="batch|epochs|expected model:size"):
            parse_trial("transformer:d64:1e-3:cosine:" + bad)


def test_seconds_to_the_preset_recipes_best():
    """The section reads each trial against its reference (same model, size and seed at the
    preset's recipe): training seconds to the reference's best, and their ratio."""
    from study.catalogue import PRESETS
    from study.sweep import _time_to_reference

    preset = PRESETS["standard"]

    def result(lr, curve, secs, **opts):
        trial = {"model": "transformer", "size": "d64", "lr": lr, "schedule": preset.schedule, "seed": 0, **opts}
        return {"trial": trial, "best_val_m": min(curve), "log": [{"val_rmse_average_m": v} for v in curve],
                "epoch_train_s": secs}

    ref = result(preset.lr, [3.0, 2.5, 2.2, 2.0], [10.0] * 4)  # its best (2.0) after 40 s
    fast = result(2e-3, [2.6, 1.9, 1.8], [5.0] * 3, batch=256)  # reaches 2.0 at its 2nd epoch: 10 s
    slow = result(1e-4, [3.5, 3.2], [10.0] * 2)  # never reaches it
    lines = _time_to_reference([ref, fast, slow], preset, "rmse_average")
    text = "\n".join(lines)
    assert "| transformer:d64:0.001:cosine | 0 | 2.000 | 40 | 1.00 |" in text
    assert "| transformer:d64:0.002:cosine:b=256 | 0 | 2.000 | 10 | 0.25 |" in text
    assert "| transformer:d64:0.0001:cosine | 0 | 2.000 | not reached | - |" in text
    assert _time_to_reference([fast, slow], preset, "rmse_average") == []  # no reference, no section
    gap = result(2e-3, [2.6, 1.9], [None, 5.0], batch=512)  # an epoch's seconds not kept: no figure
    assert "| transformer:d64:0.002:cosine:b=512 | 0 | 2.000 | - (epoch seconds not all kept) | - |" in "\n".join(
        _time_to_reference([ref, gap], preset, "rmse_average"))
