"""Domain adaptation as the paper's reference gives it: the adapted twin starts from the same
weights, the reversal's sign and scale on the encoder's gradient, Ganin's schedule, the classifier
clipped apart, per-frame alignment, the stopping rule, and the domain probe."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from gen.scenes import Scenes, WindowConfig, extract_scenes
from model import registry
from model.batch import Normalizer, make_batch
from model.losses import domain_bce, prior_entropy
from model.train import TrainConfig, plateaued, train
from model.metrics import balanced_accuracy, roc_auc
from study.probe import domain_probe
from tests.factories import die_in_evaluation, make_table, straight
from tests.test_models import scenes_fixture


def tiny_cfg(name, **kw):
    return registry.make_config(name, {**registry.TINY[name], **kw})


@pytest.fixture(scope="module")
def sc():
    return scenes_fixture(curved=True)


@pytest.mark.parametrize("seed", [0, 3])
def test_the_adapted_twin_starts_from_the_same_shared_weights(seed):
    torch.manual_seed(seed)
    ref = registry.build("gcn_transformer", tiny_cfg("gcn_transformer"))
    after_ref = torch.rand(3)
    torch.manual_seed(seed)
    da = registry.build("gcn_transformer_da", tiny_cfg("gcn_transformer_da"))
    after_da = torch.rand(3)
    a, b = ref.state_dict(), da.state_dict()
    assert set(b) - set(a) and all(k.startswith("disc.") for k in set(b) - set(a))
    assert set(a) <= set(b)
    for k in a:  # every shared tensor equal, not only the LayerNorms and zeroed heads
        assert torch.equal(a[k], b[k]), k
    assert torch.equal(after_ref, after_da)  # the classifier draws from its own stream
    torch.manual_seed(seed + 1)
    other = registry.build("gcn_transformer_da", tiny_cfg("gcn_transformer_da")).state_dict()
    assert not torch.equal(other["disc.net.0.weight"], b["disc.net.0.weight"])  # seeded by the seed


def domain_grads(model, b, lam):
    model.zero_grad(set_to_none=True)
    out = model.egos(b, grl_lambda=lam)
    domain_bce(out.domain_logit, b, mask=out.domain_mask).backward()
    ids = {id(p) for p in model.domain_parameters()}
    enc = [p.grad.clone() if p.grad is not None else torch.zeros_like(p) for p in model.parameters() if id(p) not in ids]
    cls = [p.grad.clone() for p in model.domain_parameters()]
    return enc, cls


@pytest.mark.parametrize("align", ["mean", "frames"])
def test_reversal_flips_and_scales_the_encoders_gradient(sc, align):
    torch.manual_seed(0)
    m = registry.build("gcn_transformer_da", tiny_cfg("gcn_transformer_da", domain_align=align)).eval()
    norm = Normalizer.fit(sc)
    b = make_batch(sc.subset(slice(0, 12)), norm, domain=np.r_[np.zeros(6), np.ones(6)])
    plain_enc, plain_cls = domain_grads(m, b, -1.0)  # lambda -1: the plain gradient passes through
    assert sum(float(g.abs().sum()) for g in plain_enc) > 0  # the domain loss reaches the encoder
    for lam in (0.0, 0.3, 2.0):
        enc, cls = domain_grads(m, b, lam)
        for g, g0 in zip(enc, plain_enc):
            torch.testing.assert_close(g, -lam * g0, rtol=1e-4, atol=1e-6 * (1 + float(g0.abs().max())))
        for g, g0 in zip(cls, plain_cls):  # the classifier itself descends its loss at any lambda
            torch.testing.assert_close(g, g0, rtol=1e-5, atol=1e-7)


def test_per_frame_alignment_and_its_loss(sc):
    torch.manual_seed(0)
    m = registry.build("gcn_transformer_da", tiny_cfg("gcn_transformer_da", domain_align="frames")).eval()
    norm = Normalizer.fit(sc)
    b = make_batch(sc.subset(slice(0, 8)), norm, domain=np.r_[np.zeros(4), np.ones(4)])
    ego, full = m.egos(b), m(b)
    H = b.hist.shape[2]
    assert ego.domain_logit.shape == (8, H) and torch.equal(ego.domain_mask, b.hist_mask[:, 0])
    torch.testing.assert_close(ego.domain_logit, full.domain_logit, rtol=1e-4, atol=1e-5)
    # the loss: each trajectory's BCE is the mean over its observed frames
    logit = torch.tensor([[0.5, -1.0, 3.0], [2.0, 0.0, 0.0]])
    mask = torch.tensor([[True, True, False], [True, False, False]])
    bb = dataclasses.replace(b, domain=torch.tensor([1.0, 0.0]))
    sp = torch.nn.functional.softplus
    want = ((sp(-torch.tensor(0.5)) + sp(torch.tensor(1.0))) / 2 + sp(torch.tensor(2.0))) / 2
    assert float(domain_bce(logit, bb, mask=mask)) == pytest.approx(float(want), rel=1e-6)
    with pytest.raises(ValueError, match="domain_align"):
        registry.build("gcn_transformer_da", tiny_cfg("gcn_transformer_da", domain_align="tokens"))


def test_ganin_schedule_over_the_whole_run_and_separate_clipping(tmp_path, sc, monkeypatch):
    import model.train as mt

    clipped = []
    real_clip = torch.nn.utils.clip_grad_norm_
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", lambda ps, n: clipped.append([id(p) for p in ps]) or real_clip(ps, n))
    cfg = tiny_cfg("gcn_transformer_da")
    tc = TrainConfig(epochs=3, batch_size=8, steps_per_epoch=2, grl_max=0.4, clip_grad_norm=1.0, patience=99)
    dom = (np.arange(len(sc)) % 3 == 0).astype(float)
    r = train("gcn_transformer_da", cfg, sc, sc.subset(slice(0, 8)), tc, tmp_path / "m.pt", domain=dom, progress=False)
    total = 3 * 2
    for e in r.history:  # the last step's weight of each epoch: p = step / the whole run's steps
        p = (e["epoch"] * 2 - 1) / total
        assert e["grl_lambda"] == pytest.approx(0.4 * (2 / (1 + math.exp(-10 * p)) - 1))
        assert e["prior_entropy"] == pytest.approx(prior_entropy(dom.mean()))
    model = registry.build("gcn_transformer_da", cfg)
    dom_ids = {id(p) for p in model.domain_parameters()}
    assert len(clipped) == 2 * total  # two clips a step: the predictor's parameters, the classifier's
    sizes = {len(c) for c in clipped}
    assert sizes == {len(list(model.parameters())) - len(dom_ids), len(dom_ids)}
    assert mt.config_dict(TrainConfig()).get("grl_ramp_steps") == 0


def test_prior_entropy_is_the_bce_floor():
    q = 0.37
    assert prior_entropy(q) == pytest.approx(-(q * math.log(q) + (1 - q) * math.log(1 - q)))
    assert prior_entropy(q) == pytest.approx(0.659, abs=1e-3) and prior_entropy(0.5) == pytest.approx(math.log(2))
    assert prior_entropy(q, (0.5 / (1 - q), 0.5 / q)) == pytest.approx(math.log(2))  # balanced weights
    # the best constant logit reaches it
    b = type("B", (), {"domain": torch.tensor([1.0] * 37 + [0.0] * 63)})
    best = torch.full((100,), math.log(q / (1 - q)))
    assert float(domain_bce(best, b)) == pytest.approx(prior_entropy(q), rel=1e-5)


def test_plateau_rule_on_hand_made_curves():
    assert not plateaued([10.0, 9.0])  # 1 recent value (9) is > 1 % below 10
    assert plateaued([10.0, 9.95])  # 0.5 % only
    falling = [10.0 * 0.97 ** k for k in range(20)]
    assert not plateaued(falling)  # still 3 % per evaluation
    flat = falling[:10] + [falling[9]] * 10
    assert plateaued(flat)  # the last 4 of 20 brought nothing
    assert not plateaued(flat, min_evals=25)
    assert plateaued(falling[:10] + [falling[9] * 0.995] * 10)  # under 1 %: converged
    assert not plateaued([float("nan")] * 5)  # nothing finite: the cap ends it
    k = math.ceil(0.2 * 11)  # 3 recent values of 11
    curve = [5.0] * 8 + [5.0, 5.0, 4.9]
    assert not plateaued(curve) and k == 3  # 2 % in the last 3: not converged


def two_domain_scenes() -> tuple[Scenes, Scenes]:
    """Two plainly different synthetic domains: slow traffic (8-10 m/s) and fast (25-30 m/s)."""
    rng = np.random.default_rng(1)
    out = []
    for lo, hi, loc in ((8.0, 10.0, "i80"), (25.0, 30.0, "us101")):
        spec = [(i + 1, 1 + i % 3, 10.0 + 14 * i, lo + (hi - lo) * rng.random()) for i in range(8)]
        out.append(extract_scenes(make_table(straight(spec, range(0, 300)), location=loc),
                                  dataclasses.replace(WindowConfig(), stride_s=0.4, max_agents=6)))
    return out[0], out[1]


def test_at_reversal_0_the_classifier_and_the_probe_separate_two_domains(tmp_path):
    from model.checkpoint import load_checkpoint

    a, b = two_domain_scenes()
    half = lambda s, first: s.subset(np.arange(len(s)) % 2 == (0 if first else 1))  # noqa: E731
    tr = Scenes.concat([half(a, True), half(b, True)])
    dom = np.r_[np.zeros(len(half(a, True))), np.ones(len(half(b, True)))]
    tc = TrainConfig(epochs=1, batch_size=16, steps_per_epoch=25, lr=3e-3, grl_max=0.0, domain_weight=3.0)
    train("gcn_transformer_da", tiny_cfg("gcn_transformer_da"), tr, tr.subset(slice(0, 8)), tc, tmp_path / "da.pt", domain=dom,
          progress=False)
    model, norm, ck = load_checkpoint(tmp_path / "da.pt", "cpu")
    assert all(e["grl_lambda"] == 0.0 for e in ck.train_state["log"])
    test = Scenes.concat([half(a, False), half(b, False)])
    tdom = np.r_[np.zeros(len(half(a, False))), np.ones(len(half(b, False)))]
    with torch.no_grad():  # the in-model classifier on held-out egos
        logit = model.egos(make_batch(test, norm)).domain_logit.numpy()
    assert roc_auc(logit, tdom) > 0.95
    p = domain_probe(model, (half(a, True), half(b, True)), (half(a, False), half(b, False)), norm)
    assert p.auc > 0.95 and p.balanced_accuracy > 0.9 and p.test_windows == len(test)
    # constant velocity has no latent; a domain without windows gives no probe
    assert domain_probe(registry.build("const_vel"), (a, b), (a, b), norm) is None
    assert domain_probe(model, (a, b), (a, a.subset(slice(0, 0))), norm) is None


@pytest.mark.parametrize("name", [n for n in registry.REGISTRY if n != "const_vel"])
def test_every_learned_model_has_an_ego_latent(name, sc):
    torch.manual_seed(0)
    m = registry.build(name, tiny_cfg(name)).eval()
    b = make_batch(sc.subset(slice(0, 5)), Normalizer.fit(sc))
    with torch.no_grad():
        z = m.ego_latent(b)
    assert z.ndim == 2 and z.shape[0] == 5 and torch.isfinite(z).all()


def test_auc_and_balanced_accuracy_by_hand():
    y = np.array([0, 0, 1, 1])
    assert roc_auc(np.array([0.1, 0.4, 0.35, 0.8]), y) == pytest.approx(0.75)
    assert roc_auc(np.array([1.0, 1.0, 1.0, 1.0]), y) == pytest.approx(0.5)  # ties count half
    assert roc_auc(np.array([-1.0, -2.0, 3.0, 4.0]), y) == 1.0
    assert balanced_accuracy(np.array([-1.0, 1.0, 1.0, 1.0]), np.array([0, 0, 1, 1])) == pytest.approx(0.75)
    assert math.isnan(roc_auc(np.zeros(3), np.zeros(3)))


def test_resume_mid_cell_gives_the_unbroken_runs_weights_and_bytes(tmp_path, sc, monkeypatch):
    name = "gcn_transformer_da"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    cfg = tiny_cfg(name)
    tc = TrainConfig(epochs=3, batch_size=8, steps_per_epoch=3, lr=1e-3, stop="plateau", clip_grad_norm=1.0)
    dom = (np.arange(len(sc)) % 2).astype(float)
    val = sc.subset(slice(0, 6))
    train(name, cfg, sc, val, tc, tmp_path / "a" / "model.pt", domain=dom, progress=False)
    revive = die_in_evaluation(monkeypatch, 2)  # killed in the second evaluation, after its steps
    with pytest.raises(KeyboardInterrupt):
        train(name, cfg, sc, val, tc, tmp_path / "b" / "model.pt", domain=dom, progress=False)
    assert torch.load(tmp_path / "b" / "model.pt", weights_only=True)["train_state"]["epoch"] == 1
    revive()
    train(name, cfg, sc, val, tc, tmp_path / "b" / "model.pt", domain=dom, progress=False)
    a, b = (torch.load(tmp_path / f / "model.pt", weights_only=True) for f in ("a", "b"))
    for k in a["last_state"]:
        assert torch.equal(a["last_state"][k], b["last_state"][k]), k
    assert a["train_state"]["log"] == b["train_state"]["log"]
    # a cell's checkpoint is always model.pt: the same bytes (torch names the archive after the file)
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()
