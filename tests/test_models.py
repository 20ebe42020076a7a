"""Every registered model on a tiny config, the gradient-reversal layer, checkpoints, metrics."""

import dataclasses

import numpy as np
import pytest
import torch

from gen.scenes import Scenes, WindowConfig, extract_scenes
from model import registry
from model.batch import Normalizer, make_batch
from model.layers import grad_reverse
from model.losses import ego_mse_m, grl_schedule
from model.metrics import MetricsResult, TrajectoryMetrics, horizon_frames
from model.checkpoint import CheckpointError, load_checkpoint
from model.evaluate import evaluate, predict
from model.train import TrainConfig, train
from tests.factories import die_in_evaluation, make_table, straight

NAMES = list(REGISTRY := registry.REGISTRY)


def scenes_fixture(n_veh=8, curved=False) -> Scenes:
    rng = np.random.default_rng(0)
    spec = [(i + 1, 1 + i % 3, 10.0 + 9 * i, 8 + 2 * rng.random()) for i in range(n_veh)]
    tracks = straight(spec, range(0, 400))
    if curved:  # accelerating and braking vehicles and a lane change: constant velocity is not exact
        for vid in tracks:
            acc = 0.4 * (-1) ** vid  # m/s2
            tracks[vid] = [(f, x, y + 0.5 * acc * (f / 10) ** 2 * (0.5 + 0.5 * np.sin(f / 60)), ln) for f, x, y, ln in tracks[vid]]
        tracks[2] = [(f, 1.83 + 3.66 * min(1, max(0, (f - 150) / 40)), 28 + 9 * f / 10 - 0.002 * f * f / 10, 1) for f in range(0, 400)]
    return extract_scenes(make_table(tracks), dataclasses.replace(WindowConfig(), stride_s=0.4, max_agents=6))


@pytest.fixture(scope="module")
def sc():
    return scenes_fixture(curved=True)


def tiny(name):
    return registry.build(name, registry.make_config(name, registry.TINY[name]))


@pytest.mark.parametrize("name", NAMES)
def test_shapes_finite_backward(name, sc):
    torch.manual_seed(0)
    m = tiny(name)
    norm = Normalizer.fit(sc)
    b = make_batch(sc.subset(slice(0, 8)), norm, domain=np.r_[np.zeros(4), np.ones(4)])
    for tf in (True, False):
        out = m(b, teacher_forcing=tf, grl_lambda=0.3)
        assert out.pred.shape == b.fut.shape
        assert torch.isfinite(out.pred).all()
        assert (out.domain_logit is not None) == m.adversarial
        ego = m.egos(b, teacher_forcing=tf, grl_lambda=0.3)
        assert ego.pred.shape == b.fut[:, 0].shape
        assert (ego.domain_logit is not None) == m.adversarial
    if m.trainable:
        loss = ego_mse_m(m.egos(b).pred, b)
        loss.backward()
        assert all(p.grad is None or torch.isfinite(p.grad).all() for p in m.parameters())
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.parameters())


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in NAMES if n != "const_vel"])
def test_overfits_one_batch(name, sc):
    torch.manual_seed(0)
    m = tiny(name)
    norm = Normalizer.fit(sc)
    b = make_batch(sc.subset(slice(0, 8)), norm)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3 if name == "grip" else 1e-3)
    m.train()
    losses = []
    for _ in range(300):  # the training path: egos, free-running, loss in m^2
        loss = ego_mse_m(m.egos(b).pred, b)
        losses.append(float(loss.detach()))
        opt.zero_grad()
        loss.backward()
        opt.step()
    # free-running rollouts learn slower than teacher-forced ones (the Transformers reach ~0.3 here)
    assert min(losses[-20:]) < 0.4 * losses[0], (losses[-20:], losses[0])


@pytest.mark.parametrize("name", NAMES)
def test_masked_values_do_not_change_real_outputs(name, sc):
    torch.manual_seed(0)
    m = tiny(name).eval()
    norm = Normalizer.fit(sc)
    b = make_batch(sc.subset(slice(0, 8)), norm)
    noisy = dataclasses.replace(b, hist=torch.where(b.hist_mask[..., None], b.hist, torch.randn_like(b.hist) * 5),
                                fut=torch.where(b.fut_mask[..., None], b.fut, torch.randn_like(b.fut) * 5))
    with torch.no_grad():
        a, c = m(b).pred, m(noisy).pred
    am = b.agent_mask
    assert torch.allclose(a[am], c[am], atol=1e-5)


def test_gradient_reversal_flips_and_scales():
    x = torch.randn(5, 3, requires_grad=True, dtype=torch.float64)
    w = torch.randn(5, 3, dtype=torch.float64)
    (grad_reverse(x, 0.7) * w).sum().backward()
    assert torch.allclose(x.grad, -0.7 * w)
    # numerically: the forward is the identity
    assert torch.equal(grad_reverse(x, 0.7), x)
    assert grl_schedule(0.0) == 0.0 and grl_schedule(1.0) == pytest.approx(2 / (1 + np.exp(-10)) - 1)


def test_constant_velocity_exact_on_straight_tracks():
    spec = [(1, 2, 0.0, 12.0), (2, 2, 15.0, 9.5), (3, 3, 5.0, 14.0)]
    s = extract_scenes(make_table(straight(spec, range(0, 300))), dataclasses.replace(WindowConfig(), stride_s=0.4))
    m = registry.build("const_vel")
    pred = predict(m, s, Normalizer.fit(s))
    mask = s.fut_mask & s.hist_mask[:, :, -1:]
    assert np.abs(pred - s.fut_pos)[mask].max() < 1e-3
    assert s.agent_id.shape[1] > 1  # neighbours too, not only egos
    ev = evaluate(m, s, Normalizer.fit(s))
    assert ev.ade < 1e-3 and ev.rmse["5s"] < 1e-3


@pytest.mark.parametrize("name", ["gcn_transformer_da", "lstm", "const_vel"])
def test_checkpoint_round_trip_and_resume(tmp_path, name, sc, monkeypatch):
    src, tgt = sc.subset(slice(0, len(sc) // 2)), sc.subset(slice(len(sc) // 2, None))
    cfg = registry.make_config(name, registry.TINY[name])
    tc = TrainConfig(epochs=3, batch_size=16, lr=1e-3)
    dom = np.r_[np.zeros(len(src) // 2), np.ones(len(src) - len(src) // 2)]
    lab = np.arange(len(src)) % 2 == 0
    r = train(name, cfg, src, tgt, tc, tmp_path / "a.pt", domain=dom, labelled=lab, data={"what": "test"}, progress=False)
    m, norm, ck = load_checkpoint(tmp_path / "a.pt")
    assert ck.model == name and ck.data["what"] == "test" and ck.history == 15
    p1 = predict(m, tgt, norm)
    m2, norm2, _ = load_checkpoint(tmp_path / "a.pt")
    assert np.array_equal(p1, predict(m2, tgt, norm2))
    if name == "const_vel":
        return
    assert len(r.history) == 3
    if name == "gcn_transformer_da":
        assert 0.0 <= r.history[-1]["domain_balanced_acc"] <= 1.0
    # killed during epoch 2, resumed: the same final weights as the uninterrupted run
    revive = die_in_evaluation(monkeypatch, 2)  # killed in the second evaluation, after its steps
    with pytest.raises(KeyboardInterrupt):
        train(name, cfg, src, tgt, tc, tmp_path / "b.pt", domain=dom, labelled=lab, progress=False)
    assert torch.load(tmp_path / "b.pt", weights_only=True)["train_state"]["epoch"] == 1
    revive()
    train(name, cfg, src, tgt, tc, tmp_path / "b.pt", domain=dom, labelled=lab, progress=True)  # progress is display only
    mb, nb, _ = load_checkpoint(tmp_path / "b.pt")
    assert np.allclose(predict(mb, tgt, nb), p1, atol=1e-5)


def test_a_graph_transformer_file_without_the_self_term_setting_loads_as_trained(tmp_path, sc):
    """A Graph Embedded Transformer file whose stored config has no ``self_skip`` (written before
    the setting existed) was trained without the self term: it loads as that model."""
    from model.checkpoint import Checkpoint

    cfg = registry.make_config("gcn_transformer", {**registry.TINY["gcn_transformer"], "self_skip": False})
    train("gcn_transformer", cfg, sc, sc, TrainConfig(epochs=1, batch_size=16, lr=1e-3), tmp_path / "a.pt", progress=False)
    ck = Checkpoint.load(tmp_path / "a.pt")
    old = dataclasses.replace(ck, config={k: v for k, v in ck.config.items() if k != "self_skip"})
    old.save(tmp_path / "old.pt")
    m, norm, _ = load_checkpoint(tmp_path / "old.pt")
    m0, norm0, _ = load_checkpoint(tmp_path / "a.pt")
    assert m.skip is None and np.array_equal(predict(m, sc, norm), predict(m0, sc, norm0))


def test_metrics_hand_computed():
    m = TrajectoryMetrics(future=25, dt_s=0.2)
    pred = np.zeros((2, 25, 2))
    true = np.zeros((2, 25, 2))
    true[0, :, 0] = 3.0  # window 0: 3 m off everywhere
    true[1, :, 1] = 4.0  # window 1: 4 m off, but only scored for the first 10 frames
    mask = np.ones((2, 25), bool)
    mask[1, 10:] = False
    m.update(pred, true, mask)
    out = m.compute()
    assert out["rmse"]["0s"] == pytest.approx(np.sqrt((9 + 16) / 2))
    assert out["rmse"]["1s"] == pytest.approx(np.sqrt((9 + 16) / 2))  # frame 4: both counted
    assert out["rmse"]["3s"] == pytest.approx(3.0) and out["count"]["3s"] == 1
    assert out["fde"] == pytest.approx(3.0)
    assert out["ade"] == pytest.approx((25 * 3 + 10 * 4) / 35)
    assert out["windows"] == 2
    r = [out["rmse"][f"{h}s"] for h in range(6)]
    assert out["rmse_average"] == pytest.approx(np.mean(r))
    assert horizon_frames(0.2, 25) == {0: 0, 1: 4, 2: 9, 3: 14, 4: 19, 5: 24}
    res = m.result()  # the typed result is the dict written into result files, key for key
    assert res.to_dict() == out and list(res.to_dict()) == list(out) and MetricsResult.from_dict(out) == res
    assert res.ade == out["ade"] and res.count["3s"] == 1


def test_loss_is_isotropic_in_metres(sc):
    """A 1 m lateral and a 1 m longitudinal error cost the same, whatever the axis scales."""
    norm = Normalizer(scale_x_m=10.0, scale_y_m=150.0)
    b = make_batch(sc.subset(slice(0, 8)), norm)
    true = b.fut[:, 0]
    lat = true + torch.tensor([1.0 / 10.0, 0.0])  # +1 m lateral, in normalised units
    lon = true + torch.tensor([0.0, 1.0 / 150.0])  # +1 m longitudinal
    assert float(ego_mse_m(lat, b)) == pytest.approx(1.0, rel=1e-4)
    assert float(ego_mse_m(lon, b)) == pytest.approx(1.0, rel=1e-4)
    unl = dataclasses.replace(b, labelled=torch.zeros(len(b), dtype=torch.bool))
    assert float(ego_mse_m(lat, unl)) == 0.0  # unlabelled scenes give the regression nothing


def test_crafted_pickle_checkpoint_is_refused_without_running(tmp_path):
    import pickle

    flag = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            import pathlib

            return (pathlib.Path.touch, (flag,))

    bad = tmp_path / "evil.pt"
    torch.save({"format": "trajadapt-checkpoint-2", "x": Payload()}, bad)
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(bad)
    assert not flag.exists()
    (tmp_path / "x.pt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="x.pt"):
        load_checkpoint(tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="directory"):
        load_checkpoint(tmp_path)
    good = tmp_path / "good.pt"
    train("const_vel", registry.make_config("const_vel"), scenes_fixture(), scenes_fixture(), TrainConfig(), good, progress=False)
    (tmp_path / "cut.pt").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="cut.pt"):
        load_checkpoint(tmp_path / "cut.pt")
    del pickle


def test_unknown_model_and_setting():
    with pytest.raises(ValueError, match="unknown model"):
        registry.build("cnn")
    with pytest.raises(ValueError, match="no setting"):
        registry.make_config("lstm", {"heads": 3})


@pytest.mark.parametrize("name", NAMES)
def test_predict_egos_equals_the_full_scene(name, sc):
    """The live loop's ego-only pass gives every ego the path the whole-scene pass gives it."""
    torch.manual_seed(1)
    m = tiny(name).eval()
    with torch.no_grad():
        for p in m.parameters():  # random heads too: a zero-initialised correction would hide everything
            p.normal_(0, 0.3)
    b = make_batch(sc, Normalizer.fit(sc))
    assert b.hist.shape[1] > 1
    with torch.no_grad():
        full = m(b).pred[:, 0]
        ego = m.predict_egos(b)
        torch.testing.assert_close(ego, full, rtol=1e-4, atol=1e-5)
        tf_full, tf_ego = m(b, teacher_forcing=True, grl_lambda=0.5), m.egos(b, teacher_forcing=True, grl_lambda=0.5)
        torch.testing.assert_close(tf_ego.pred, tf_full.pred[:, 0], rtol=1e-4, atol=1e-5)
        if m.adversarial:  # one logit per ego trajectory, the same on both paths
            torch.testing.assert_close(tf_ego.domain_logit, tf_full.domain_logit, rtol=1e-4, atol=1e-5)
        if m.interacts and name != "const_vel":
            # not vacuous: the ego's path does depend on its neighbours
            moved = dataclasses.replace(b, hist=b.hist.clone())
            moved.hist[:, 1:] += 0.05 * moved.hist_mask[:, 1:, :, None]
            assert not torch.allclose(m.predict_egos(moved), ego)
    out = predict(m, sc, Normalizer.fit(sc), egos_only=True)
    np.testing.assert_allclose(out, predict(m, sc, Normalizer.fit(sc))[:, 0], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("name", ["lstm", "gcn_transformer_da"])
def test_bf16_autocast_gives_the_fp32_metrics(name, sc):
    """Training's bf16 forward pass: the same egos' errors as fp32 within 1 % (+1 cm), loss in fp32."""
    from model.precision import autocast, resolve

    assert resolve("fp32", torch.device("cpu")) == "fp32" and resolve("auto", torch.device("cpu")) in ("fp32", "bf16")
    torch.manual_seed(2)
    m = tiny(name).eval()
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0, 0.2)
    norm = Normalizer.fit(sc)
    b = make_batch(sc, norm)
    with torch.no_grad():
        full = m.egos(b).pred
        with autocast("bf16", torch.device("cpu")):
            half = m.egos(b).pred
        loss = ego_mse_m(half, b)
    assert loss.dtype == torch.float32
    err32 = ((full - b.fut[:, 0]) * b.scale_m).norm(dim=-1)  # (B, F) m
    err16 = ((half.float() - b.fut[:, 0]) * b.scale_m).norm(dim=-1)
    ade32, ade16 = float(err32.mean()), float(err16.mean())
    assert abs(ade16 - ade32) < 0.01 * ade32 + 0.01, (ade16, ade32)
    assert float(((half.float() - full) * b.scale_m).norm(dim=-1).max()) < 0.05 * float(err32.max()) + 0.05


def test_domain_accuracy_is_balanced():
    from model.metrics import DomainAccuracy

    acc = DomainAccuracy()
    acc.update(np.full(9, -1.0), np.r_[np.zeros(6), np.ones(3)])  # always "source" on 6 source + 3 target
    assert acc.compute() == pytest.approx(0.5)  # plain accuracy would say 0.67
    acc.update(np.array([1.0]), np.array([1.0]))
    assert acc.compute() == pytest.approx((1.0 + 0.25) / 2)


def test_class_balanced_domain_loss(tmp_path, sc):
    """domain_balance: each domain's windows weigh half in all (chance stays ln 2, a lone target
    window counts as much as all the source's); one domain only trains no domain loss; the option
    at its default leaves the stored config, and so every key written without it, unchanged."""
    from types import SimpleNamespace

    from model.losses import domain_bce
    from model.train import config_dict

    b = SimpleNamespace(domain=torch.tensor([0.0, 0, 0, 1]))  # the loss reads the batch's domains only
    logit = torch.tensor([-2.0, -2.0, -2.0, -2.0])  # "source" for all
    plain = domain_bce(logit, b)
    weights = (0.5 / 0.75, 0.5 / 0.25)
    bal = domain_bce(logit, b, weights)
    l_src, l_tgt = float(torch.nn.functional.softplus(torch.tensor(-2.0))), float(torch.nn.functional.softplus(torch.tensor(2.0)))
    assert float(plain) == pytest.approx((3 * l_src + l_tgt) / 4, rel=1e-6)
    assert float(bal) == pytest.approx((3 * weights[0] * l_src + weights[1] * l_tgt) / 4, rel=1e-6)
    assert float(bal) == pytest.approx((l_src + l_tgt) / 2, rel=1e-6)  # each domain half
    assert float(domain_bce(torch.zeros(4), b, weights)) == pytest.approx(np.log(2), rel=1e-6)

    assert "domain_balance" not in config_dict(TrainConfig())
    assert config_dict(TrainConfig(domain_balance=True))["domain_balance"] is True
    cfg = registry.make_config("gcn_transformer_da", registry.TINY["gcn_transformer_da"])
    tc = TrainConfig(epochs=1, batch_size=8, steps_per_epoch=2, domain_balance=True)
    dom = np.zeros(len(sc))
    dom[::5] = 1
    r = train("gcn_transformer_da", cfg, sc, sc, tc, tmp_path / "b.pt", domain=dom, progress=False)
    assert "train_bce" in r.history[0] and np.isfinite(r.history[0]["train_bce"])
    one = train("gcn_transformer_da", cfg, sc, sc, tc, tmp_path / "one.pt", domain=np.ones(len(sc)), progress=False)
    assert "train_bce" not in one.history[0]  # one domain: nothing to tell apart, no domain loss


def test_source_batch_holds_the_target_share_of_every_batch(tmp_path, sc, monkeypatch):
    """source_batch: every batch holds batch_size target windows and source_batch source windows,
    whatever the domains' sizes; the domain loss's weights follow the batch's share; at 0 the
    stored config is unchanged."""
    import model.train as mt
    from model.train import config_dict

    seen = []
    real = mt.make_batch

    def spy(scenes, norm, dom, lab):
        seen.append(np.asarray(dom).copy())
        return real(scenes, norm, dom, lab)

    monkeypatch.setattr(mt, "make_batch", spy)
    assert "source_batch" not in config_dict(TrainConfig())
    cfg = registry.make_config("gcn_transformer_da", registry.TINY["gcn_transformer_da"])
    dom = np.zeros(len(sc))
    dom[:3] = 1  # 3 target windows among many source ones
    tc = TrainConfig(epochs=1, batch_size=4, steps_per_epoch=5, source_batch=6, domain_balance=True)
    r = mt.train("gcn_transformer_da", cfg, sc, sc, tc, tmp_path / "m.pt", domain=dom, progress=False)
    assert len(seen) == 5 and all(len(d) == 10 and d.sum() == 4 for d in seen)
    assert np.isfinite(r.history[0]["train_bce"])
    seen.clear()
    mt.train("lstm", registry.make_config("lstm", registry.TINY["lstm"]), sc, sc, dataclasses.replace(tc, domain_balance=False),
             tmp_path / "one.pt", domain=np.ones(len(sc)), progress=False)
    assert all(len(d) == 4 for d in seen)  # one domain: plain batches


def test_steps_per_epoch_and_regression_scale(tmp_path, sc):
    from model.train import constant_velocity_mse_m2

    cfg = registry.make_config("lstm", registry.TINY["lstm"])
    small = sc.subset(slice(0, 5))
    r = train("lstm", cfg, small, sc, TrainConfig(epochs=2, batch_size=4, steps_per_epoch=7), tmp_path / "s.pt", progress=False)
    assert [e["steps"] for e in r.history] == [7, 7]  # 5 windows, 7 steps: batches cycle through reshuffles
    ck = torch.load(tmp_path / "s.pt", weights_only=True)
    assert ck["reg_scale_m2"] == pytest.approx(constant_velocity_mse_m2(small, np.ones(5, bool)))
    cv = registry.build("const_vel")
    d2 = ((predict(cv, small, Normalizer.fit(small), egos_only=True) - small.fut_pos[:, 0]) ** 2).sum(-1)
    assert ck["reg_scale_m2"] == pytest.approx(float(d2[small.fut_mask[:, 0]].mean()), rel=1e-4)


@pytest.mark.parametrize("metric", ["rmse_average", "ade"])
def test_the_best_epoch_is_chosen_by_the_validation_metric(tmp_path, sc, metric):
    cfg = registry.make_config("lstm", registry.TINY["lstm"])
    tc = TrainConfig(epochs=4, batch_size=8, lr=3e-3, steps_per_epoch=3, val_metric=metric)
    r = train("lstm", cfg, sc, sc, tc, tmp_path / "m.pt", progress=False)
    col = {"rmse_average": "val_rmse_average_m", "ade": "val_ade_m"}[metric]
    assert r.best_val_m == min(e[col] for e in r.history)
    best = min(range(len(r.history)), key=lambda i: r.history[i][col])
    m, norm, _ = load_checkpoint(tmp_path / "m.pt")  # the kept weights are that epoch's
    assert getattr(evaluate(m, sc, norm), metric) == pytest.approx(r.history[best][col], rel=1e-5)
    with pytest.raises(ValueError, match="unknown validation metric 'fde'"):
        train("lstm", cfg, sc, sc, dataclasses.replace(tc, val_metric="fde"), tmp_path / "x.pt", progress=False)


def test_learning_rate_warmup_then_schedule():
    from model.train import lr_at

    tc = TrainConfig(lr=1e-3, schedule="cosine", warmup_steps=4)
    got = [lr_at(tc, k, 12) for k in range(12)]
    assert got[:4] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3])  # linear to the peak
    assert got[4] == pytest.approx(1e-3) and got[8] == pytest.approx(5e-4)  # the cosine over the other 8 steps
    assert all(a > b for a, b in zip(got[4:], got[5:]))
    assert [lr_at(dataclasses.replace(tc, warmup_steps=0), k, 12) for k in (0, 6)] == pytest.approx([1e-3, 5e-4])
    const = dataclasses.replace(tc, schedule="constant")
    assert [lr_at(const, k, 12) for k in (0, 3, 4, 11)] == pytest.approx([2.5e-4, 1e-3, 1e-3, 1e-3])
    with pytest.raises(ValueError, match="unknown learning-rate schedule"):
        lr_at(dataclasses.replace(tc, schedule="step"), 0, 12)
