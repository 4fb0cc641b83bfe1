"""Tests for evf_rl.objectives.set_elbo (SetELBOLoss)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss
from evf_rl.objectives.set_elbo import gaussian_kl_standard


def _model(kind="evf", **kw):
    torch.manual_seed(0)
    args = dict(image_size=16, ngf=4, nef=4, z_dim=2)
    if kind == "evf":
        args.update(context_dim=3, encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=8, encoder_hidden_dim=8)
    args.update(kw)
    return make_world_model(kind, action_dim=4, **args)


def _batch(B=2, T=4, M=2, T_s=3, S=16) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {
            "query": {
                "pixels": torch.randint(0, 256, (B, T, 3, S, S), generator=g, dtype=torch.uint8),
                "action": torch.rand(B, T, 4, generator=g) * 2 - 1,
            },
            "support": {"pixels": torch.randint(0, 256, (B, M, T_s, 3, S, S), generator=g, dtype=torch.uint8)},
            "dataset_size": torch.tensor([10.0, 40.0])[:B],
        },
        batch_size=[B],
    )


def _total(out: TensorDict) -> torch.Tensor:
    return sum(v for k, v in out.items() if k.startswith("loss_"))


def test_terms_match_their_definitions():
    wm = _model()
    loss = SetELBOLoss(wm, beta=0.5, gamma=2.0)
    td = _batch()
    torch.manual_seed(3)
    out = loss(td)
    assert ("query", "pred_pixels") not in td.keys(True)  # the caller's batch is not written to
    for k in ("loss_reconstruction", "loss_kl_z", "loss_kl_context", "psnr", "kl_z_raw", "kl_context_raw", "beta"):
        assert out[k].shape == () and torch.isfinite(out[k]), k
    for k in ("psnr", "kl_z_raw", "kl_context_raw", "beta"):
        assert not out[k].requires_grad, k
    torch.manual_seed(3)
    ref = wm.observe(td.copy(), step=0)
    target = td["query", "pixels"][:, 1:].float() / 255
    torch.testing.assert_close(out["loss_reconstruction"], (ref["query", "pred_pixels"] - target).abs().mean())
    kl_z = gaussian_kl_standard(ref["query", "z_loc"], ref["query", "z_scale"])
    assert kl_z.shape == (2, 3)
    torch.testing.assert_close(out["loss_kl_z"], 0.5 * kl_z.mean())
    kl_c = gaussian_kl_standard(ref["context", "loc"], ref["context", "scale"])
    # per predicted frame: divided by |D| and by the T-1 = 3 predicted frames, like rec and KL(z)
    torch.testing.assert_close(out["loss_kl_context"], (2.0 * kl_c / (torch.tensor([10.0, 40.0]) * 3)).mean())
    torch.testing.assert_close(out["kl_context_raw"], kl_c.mean())
    # closed-form KL against torch.distributions
    loc, scale = torch.randn(4, 3), torch.rand(4, 3) + 0.1
    n = torch.distributions.Normal
    ref_kl = torch.distributions.kl_divergence(n(loc, scale), n(0.0, 1.0)).sum(-1)
    torch.testing.assert_close(gaussian_kl_standard(loc, scale), ref_kl)


def test_gradients_reach_every_parameter():
    wm = _model()
    loss = SetELBOLoss(wm, beta=1e-2, gamma=1e-2)
    _total(loss(_batch())).backward()
    for group in (wm.experience_encoder, wm.frame_encoder, wm.predictor):
        grads = {n: p.grad for n, p in group.named_parameters()}
        missing = [n for n, g in grads.items() if g is None]
        assert not missing, missing
        zero = [n for n, g in grads.items() if not g.abs().sum() > 0]
        assert not zero, zero


def test_savp_has_exactly_zero_context_term():
    wm = _model("savp")
    out = SetELBOLoss(wm).forward(_batch().exclude("support", "dataset_size"))
    assert out["loss_kl_context"].item() == 0.0 and out["kl_context_raw"].item() == 0.0
    _total(out).backward()
    assert all(p.grad is not None for p in wm.parameters())


def test_zero_weights_zero_their_terms():
    out = SetELBOLoss(_model(), beta=0.0, gamma=0.0)(_batch().exclude("dataset_size"))  # |D| unused when γ = 0
    assert out["loss_kl_z"].item() == 0.0 and out["kl_z_raw"] > 0
    assert out["loss_kl_context"].item() == 0.0 and out["kl_context_raw"] > 0
    with pytest.raises(ValueError, match="dataset_size"):
        SetELBOLoss(_model(), gamma=1.0)(_batch().exclude("dataset_size"))


def test_beta_warmup_follows_the_step_counter():
    loss = SetELBOLoss(_model(), beta=1e-2, beta_warmup_steps=100, beta_warmup_start=50)
    # 0 before the start, linear from step 50 to step 150, full weight after
    for step, frac in [(0, 0.0), (49, 0.0), (50, 0.0), (51, 0.01), (75, 0.25), (100, 0.5), (149, 0.99),
                       (150, 1.0), (151, 1.0), (10_000, 1.0)]:
        loss.set_step(step)
        assert loss.current_beta().item() == pytest.approx(1e-2 * frac)
    loss.set_step(100)
    out = loss(_batch())
    assert out["beta"].item() == pytest.approx(5e-3)
    torch.testing.assert_close(out["loss_kl_z"], 5e-3 * out["kl_z_raw"])
    loss.set_step(20)
    assert loss(_batch())["loss_kl_z"].item() == 0.0
    assert "step_count" in loss.state_dict()
    assert SetELBOLoss(_model(), beta=1e-2).current_beta().item() == pytest.approx(1e-2)
    no_start = SetELBOLoss(_model(), beta=1e-2, beta_warmup_steps=100)  # start 0: ramp over steps 0..100
    no_start.set_step(25)
    assert no_start.current_beta().item() == pytest.approx(2.5e-3)


class _FixedModel(torch.nn.Module):
    """A stand-in world model that writes fixed outputs: every loss term is computable by hand."""

    def __init__(self, pred, z_loc, z_scale, c_loc=None, c_scale=None):
        super().__init__()
        self.context_dim = 0 if c_loc is None else c_loc.shape[-1]
        self.out = dict(pred=pred, z_loc=z_loc, z_scale=z_scale, c_loc=c_loc, c_scale=c_scale)
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def observe(self, td, step=None):
        o = self.out
        td["query", "pred_pixels"] = o["pred"] + self.dummy
        td["query", "z_loc"], td["query", "z_scale"] = o["z_loc"], o["z_scale"]
        if o["c_loc"] is not None:
            td["context", "loc"], td["context", "scale"] = o["c_loc"], o["c_scale"]
        return td


def test_total_loss_on_a_hand_computed_case():
    # B = 2 clips of T = 3 frames (T-1 = 2 predicted), 1x1x2 "images", all targets 0.
    B, T = 2, 3
    pred = torch.full((B, T - 1, 1, 1, 2), 0.25)  # L1 = 0.25 everywhere
    z_loc = torch.tensor([[[1.0], [0.0]], [[0.0], [2.0]]])  # KL(N(mu, 1) || N(0, 1)) = mu^2 / 2: 0.5, 0, 0, 2
    c_loc = torch.tensor([[2.0], [4.0]])  # KL(c) = 2 and 8
    wm = _FixedModel(pred, z_loc, torch.ones(B, T - 1, 1), c_loc, torch.ones(B, 1))
    td = TensorDict({"query": {"pixels": torch.zeros(B, T, 1, 1, 2)}, "dataset_size": torch.tensor([4.0, 8.0])}, [B])
    out = SetELBOLoss(wm, beta=0.1, gamma=0.5)(td)
    assert out["loss_reconstruction"].item() == pytest.approx(0.25)
    assert out["loss_kl_z"].item() == pytest.approx(0.1 * (0.5 + 0 + 0 + 2) / 4)  # 0.0625
    # γ·KL(c) / (|D|·(T-1)), averaged over b: (0.5·2/(4·2) + 0.5·8/(8·2)) / 2 = (0.125 + 0.25) / 2
    assert out["loss_kl_context"].item() == pytest.approx(0.1875)
    assert out["kl_context_raw"].item() == pytest.approx(5.0)
    assert _total(out).item() == pytest.approx(0.25 + 0.0625 + 0.1875)  # = 0.5
    assert SetELBOLoss(wm, beta=0.1, gamma=0.0)(td)["loss_kl_context"].item() == 0.0


def test_loss_samples_z_and_c_inside_forward():
    wm = _model()
    loss = SetELBOLoss(wm)
    assert loss.deterministic_sampling_mode == ExplorationType.RANDOM
    td = _batch()
    outs = []
    for _ in range(2):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            outs.append(loss(td))
    assert outs[0]["loss_reconstruction"] != outs[1]["loss_reconstruction"]
    # the distributions themselves are deterministic functions of the batch (z's depends on the c sample)
    a, b = wm.observe(td.copy()), wm.observe(td.copy())
    torch.testing.assert_close(a["context", "loc"], b["context", "loc"])
    assert not torch.allclose(a["context", "sample"], b["context", "sample"])
    assert not torch.allclose(a["query", "z_loc"], b["query", "z_loc"])
    savp = _model("savp")
    savp_loss, plain = SetELBOLoss(savp), _batch().exclude("support")
    assert savp_loss(plain)["loss_reconstruction"] != savp_loss(plain)["loss_reconstruction"]
    torch.testing.assert_close(savp.observe(plain.copy())["query", "z_loc"], savp.observe(plain.copy())["query", "z_loc"])


def test_l2_reconstruction_and_bad_options():
    loss = SetELBOLoss(_model("savp"), reconstruction="l2")
    td = _batch().exclude("support")
    torch.manual_seed(0)
    out = loss(td)
    torch.manual_seed(0)
    ref = loss.world_model.observe(td.copy())
    err = ref["query", "pred_pixels"] - td["query", "pixels"][:, 1:].float() / 255
    torch.testing.assert_close(out["loss_reconstruction"], err.pow(2).mean())
    with pytest.raises(ValueError, match="reconstruction"):
        SetELBOLoss(_model("savp"), reconstruction="l0")


def test_nested_key_remapping():
    wm = _model(
        pixels_key=("obs", "frames"), action_key=("obs", "act"), support_pixels_key=("exp", "frames"),
        pred_pixels_key=("out", "pred"), z_loc_key=("out", "zl"), z_scale_key=("out", "zs"),
        context_loc_key=("out", "cl"), context_scale_key=("out", "cs"), context_sample_key=("out", "c"),
    )  # fmt: skip
    loss = SetELBOLoss(wm)
    assert loss.tensor_keys.pixels == ("obs", "frames") and loss.tensor_keys.pred_pixels == ("out", "pred")
    loss.set_keys(dataset_size=("meta", "n"))
    b = _batch()
    td = TensorDict(
        {
            "obs": {"frames": b["query", "pixels"], "act": b["query", "action"]},
            "exp": {"frames": b["support", "pixels"]},
            "meta": {"n": b["dataset_size"]},
        },
        batch_size=[2],
    )
    out = loss(td)
    assert out["loss_kl_context"] > 0
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(bogus="x")
    loss.set_keys(context_loc=("elsewhere", "cl"))  # a shared key moves on the model too
    assert wm.context_loc_key == ("elsewhere", "cl") and loss(td)["loss_kl_context"] > 0
    loss.set_keys(context_loc=("out", "cl"), dataset_size="missing")
    with pytest.raises(ValueError, match="dataset_size"):
        loss(td)


def _moving_square(B: int, T: int, S: int = 16, size: int = 4, gen=None):
    """A white square on a black canvas that moves by the action's velocity, one of {-1, 0, 1}² pixels.

    The action is the one-hot code of the velocity (9 classes) times 5: the CDNA kernels are a linear
    function of the action, so a one-hot code lets even a tiny model represent every move, and the
    scale lets Adam grow the kernel logits in few steps.
    """
    pos0 = torch.randint(0, S - size + 1, (B, 1, 2), generator=gen)
    code = torch.randint(0, 9, (B, T), generator=gen)
    vel = torch.stack([code // 3 - 1, code % 3 - 1], dim=-1)  # [B, T, 2] (row, col)
    offsets = torch.cat([torch.zeros(B, 1, 2, dtype=torch.long), vel[:, :-1].cumsum(1)], 1)
    pos = (pos0 + offsets).clamp(0, S - size)  # [B, T, 2]
    ar = torch.arange(S)
    rows = (ar >= pos[..., :1]) & (ar < pos[..., :1] + size)  # [B, T, S]
    cols = (ar >= pos[..., 1:]) & (ar < pos[..., 1:] + size)
    img = (rows[..., :, None] & cols[..., None, :]).float()  # [B, T, S, S]
    return img[:, :, None].expand(B, T, 3, S, S).contiguous(), 5.0 * torch.nn.functional.one_hot(code, 9).float()


def test_tiny_model_beats_copy_last_frame_on_a_moving_square():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    wm = make_world_model("savp", action_dim=9, image_size=16, ngf=4, nef=4, z_dim=2, context_frames=1)
    loss = SetELBOLoss(wm, beta=1e-2)
    opt = torch.optim.Adam(wm.parameters(), lr=3e-3)
    for _ in range(100):
        frames, action = _moving_square(8, 3, gen=gen)
        out = loss(TensorDict({"query": {"pixels": frames, "action": action}}, batch_size=[8]))
        opt.zero_grad()
        _total(out).backward()
        opt.step()
    frames, action = _moving_square(64, 3, gen=gen)
    with torch.no_grad():  # prior z, from the single context frame only
        pred = wm.imagine(TensorDict({"query": {"pixels": frames[:, :1], "action": action}}, batch_size=[64]))
    err_model = (pred["query", "pred_pixels"] - frames[:, 1:]).abs().mean()
    err_copy = (frames[:, :1] - frames[:, 1:]).abs().mean()
    assert err_model < 0.85 * err_copy, (err_model.item(), err_copy.item())


@pytest.mark.parametrize("kind", ["evf", "savp"])
def test_declared_keys_are_what_it_reads_and_writes(kind):
    loss = SetELBOLoss(_model(kind))
    batch = _batch()
    only_in = batch.select(*loss.in_keys)  # the loss runs on exactly its declared inputs
    out = loss(only_in)
    assert sorted(out.keys()) == sorted(loss.out_keys)
    assert ("dataset_size" in loss.in_keys) == (kind == "evf")
    missing = loss.in_keys[-1]
    with pytest.raises((KeyError, ValueError)):
        loss(only_in.exclude(missing))


def test_free_nats_pay_only_the_kl_above_them():
    wm = _model("savp")
    td = _batch()
    plain = SetELBOLoss(wm, beta=1.0)
    torch.manual_seed(5)
    ref = plain(td)
    kl = float(ref["kl_z_raw"])
    free = SetELBOLoss(wm, beta=1.0, free_nats=kl * 100)  # every frame's KL is below the free nats
    torch.manual_seed(5)
    out = free(td)
    assert float(out["kl_z_raw"]) == pytest.approx(kl)  # the diagnostic stays the plain KL
    assert float(out["loss_kl_z"]) == pytest.approx(kl * 100)
    wm.zero_grad()
    out["loss_kl_z"].backward()
    assert all(p.grad is None or not p.grad.any() for p in wm.frame_encoder.parameters())  # no gradient below
    with pytest.raises(ValueError, match="free_nats"):
        SetELBOLoss(wm, free_nats=-1.0)


def test_the_step_counter_advances_itself_in_training_mode_only():
    loss = SetELBOLoss(_model("savp"), beta=1e-2, beta_warmup_steps=10)
    td = _batch().exclude("support")
    betas = [loss(td)["beta"].item() for _ in range(3)]  # no set_step: the counter moves by itself
    assert betas == pytest.approx([0.0, 1e-3, 2e-3]) and int(loss.step_count) == 3
    loss.eval()
    loss(td)
    assert int(loss.step_count) == 3  # evaluation does not advance the schedule
    loss.train()
    loss.set_step(5)  # the override
    assert loss(td)["beta"].item() == pytest.approx(5e-3) and int(loss.step_count) == 6


def test_non_positive_dataset_size_is_refused():
    td = _batch()
    td["dataset_size"] = torch.tensor([10.0, 0.0])
    with pytest.raises(RuntimeError, match="positive"):
        SetELBOLoss(_model(), gamma=1.0)(td)


def test_set_keys_reaches_the_world_model():
    wm = _model("savp")
    loss = SetELBOLoss(wm)
    loss.set_keys(pixels=("obs", "frames"), pred_pixels=("out", "pred"))
    assert wm.pixels_key == ("obs", "frames") and wm.pred_pixels_key == ("out", "pred")
    assert ("obs", "frames") in loss.in_keys
    b = _batch()
    td = TensorDict({"obs": {"frames": b["query", "pixels"]}, "query": {"action": b["query", "action"]}}, [2])
    assert loss(td)["loss_reconstruction"] > 0


@pytest.mark.slow
def test_the_loss_compiles_without_a_graph_break():
    """torch.compile captures the whole loss (world model's rollout included) as one graph, and runs a step."""
    import torch._dynamo

    wm = _model("evf")
    loss = SetELBOLoss(wm, beta_warmup_steps=10)
    td = _batch()
    torch._dynamo.reset()
    explanation = torch._dynamo.explain(loss)(td)
    assert explanation.graph_break_count == 0, [b.reason for b in explanation.break_reasons]
    compiled = torch.compile(loss, backend="aot_eager")
    out = compiled(td)
    _total(out).backward()
    assert all(p.grad is not None for p in wm.parameters())
