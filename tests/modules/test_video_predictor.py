"""Tests for evf_rl.modules.video_predictor (the generator g_θ)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from evf_rl.modules import VideoPredictor, scheduled_sampling_probability


def _predictor(**kw) -> VideoPredictor:
    torch.manual_seed(0)
    args = dict(action_dim=4, z_dim=2, context_dim=3, image_size=16, ngf=4)
    args.update(kw)
    return VideoPredictor(**args)


def _inputs(B=2, T=4, S=16, A=4, Dz=2, Dc=3):
    g = torch.Generator().manual_seed(1)
    frames = torch.rand(B, T, 3, S, S, generator=g)
    action = torch.rand(B, T, A, generator=g) * 2 - 1
    z = torch.randn(B, T - 1, Dz, generator=g)
    context = torch.randn(B, Dc, generator=g) if Dc else None
    return frames, action, z, context


def test_step_shapes_range_and_state():
    g = _predictor()
    state = g.initial_state(2, device="cpu", dtype=torch.float32)
    assert set(state) == set(g.state_shapes())
    for k, shape in g.state_shapes().items():
        assert state[k].shape == (2, *shape) and not state[k].any(), k
    frames, action, z, context = _inputs()
    pred, new = g.step(frames[:, 1], frames[:, 0], action[:, 1], z[:, 1], context, state)
    assert pred.shape == (2, 3, 16, 16)
    assert pred.min() >= 0 and pred.max() <= 1
    assert set(new) == set(state)
    for k, shape in g.state_shapes().items():
        assert new[k].shape == (2, *shape), k
    assert all(new[k].abs().sum() > 0 for k in new)


def test_step_treats_leading_dims_as_batch():
    g = _predictor()
    frames, action, z, context = _inputs(B=6)
    state = g.initial_state((2, 3))
    un = lambda x: x.reshape(2, 3, *x.shape[1:])  # noqa: E731
    pred, new = g.step(un(frames[:, 0]), un(frames[:, 0]), un(action[:, 0]), un(z[:, 0]), un(context), state)
    flat_pred, flat_new = g.step(frames[:, 0], frames[:, 0], action[:, 0], z[:, 0], context, g.initial_state(6))
    assert pred.shape == (2, 3, 3, 16, 16)
    torch.testing.assert_close(pred.reshape(6, 3, 16, 16), flat_pred)
    torch.testing.assert_close(new["convlstm2_h"].reshape(6, -1), flat_new["convlstm2_h"].reshape(6, -1))


@pytest.mark.parametrize("context_dim", [3, 0])
def test_rollout_matches_manual_stepping(context_dim):
    g = _predictor(context_dim=context_dim)
    frames, action, z, context = _inputs(T=5, Dc=context_dim)
    out = g.rollout(frames, action, z, context, context_frames=2)
    assert out.shape == (2, 4, 3, 16, 16)
    state, preds, frame = g.initial_state(2), [], frames[:, 0]
    for t in range(4):
        frame = frames[:, t] if t < 2 else preds[-1]  # teacher forcing on the 2 context frames only
        pred, state = g.step(frame, frames[:, 0], action[:, t], z[:, t], context, state)
        preds.append(pred)
    torch.testing.assert_close(out, torch.stack(preds, 1))


def test_rollout_longer_than_frames_and_at_32px():
    g = _predictor(image_size=32)
    frames, action, z, context = _inputs(T=6, S=32)
    out = g.rollout(frames[:, :2], action, z, context, context_frames=2)  # only the context frames given
    assert out.shape == (2, 5, 3, 32, 32)
    torch.testing.assert_close(out, g.rollout(frames, action, z, context, context_frames=2))


def test_conditioning_changes_the_prediction():
    g = _predictor()
    frames, action, z, context = _inputs()
    base = g.rollout(frames, action, z, context)
    assert not torch.allclose(base, g.rollout(frames, -action, z, context))
    assert not torch.allclose(base, g.rollout(frames, action, -z, context))
    assert not torch.allclose(base, g.rollout(frames, action, z, -context))


def test_cdna_identity_offset_and_normalisation():
    g = _predictor()
    frames, action, z, context = _inputs()
    frame = frames[:, 0]
    cond = torch.randn(2, g.cond_dim)
    bottom = torch.randn(2, 4 * g.ngf, 2, 2)
    with torch.no_grad():
        g.cdna.weight.zero_()
        g.cdna.bias.zero_()
    out = g._cdna(frame, bottom, cond)  # zero logits + identity offset: each kernel is the identity
    assert out.shape == (2, g.num_cdna_kernels, 3, 16, 16)
    torch.testing.assert_close(out, frame[:, None].expand_as(out))
    with torch.no_grad():
        g.cdna.bias.normal_()
    const = torch.full_like(frame, 0.3)
    torch.testing.assert_close(g._cdna(const, bottom, cond), torch.full_like(out, 0.3))  # kernels sum to 1


def test_scheduled_sampling():
    assert scheduled_sampling_probability(0) == pytest.approx(900 / 901)
    assert scheduled_sampling_probability(20_000) == 0.0
    assert 0.4 < scheduled_sampling_probability(6100) < 0.6
    g = _predictor(schedule_sampling_k=900.0)
    frames, action, z, context = _inputs(T=5)
    free = g.rollout(frames, action, z, context)
    assert torch.equal(g.rollout(frames, action, z, context, sampling_step=50_000), free)  # p = 0
    # p ~ 1: every step is fed the ground truth
    forced = g.rollout(frames, action, z, context, sampling_step=0, generator=torch.Generator().manual_seed(0))
    state, preds = g.initial_state(2), []
    for t in range(4):
        pred, state = g.step(frames[:, t], frames[:, 0], action[:, t], z[:, t], context, state)
        preds.append(pred)
    torch.testing.assert_close(forced, torch.stack(preds, 1))
    g.eval()  # never in eval mode
    assert torch.equal(g.rollout(frames, action, z, context, sampling_step=0), free)


def test_validation():
    with pytest.raises(ValueError, match="image_size"):
        VideoPredictor(action_dim=4, image_size=20)
    g = _predictor()
    frames, action, z, context = _inputs()
    state = g.initial_state(2)
    with pytest.raises(ValueError, match="context"):
        g.step(frames[:, 0], frames[:, 0], action[:, 0], z[:, 0], None, state)
    with pytest.raises(ValueError, match="frame"):
        g.step(frames[:, 0, :, :8], frames[:, 0], action[:, 0], z[:, 0], context, state)
    with pytest.raises(ValueError, match="z"):
        g.rollout(frames, action, z[:, :2], context)


@pytest.mark.parametrize("conditioning", ["concat", "film"])
def test_interaction_lets_the_motion_kernels_depend_on_action_times_context(conditioning):
    """Linear conditioning makes the action's and the context's effects on the CDNA kernels (and on
    FiLM's scale) add up; the interaction MLP gives a non-zero mixed difference."""
    gen = torch.Generator().manual_seed(3)
    a1, a2 = torch.randn(2, 4, generator=gen), torch.randn(2, 4, generator=gen)
    c1, c2 = torch.randn(2, 3, generator=gen), torch.randn(2, 3, generator=gen)
    zh = torch.randn(2, 2, generator=gen)
    bottom = torch.randn(2, 4 * 4, 2, 2, generator=gen)

    def mixed_difference(g: VideoPredictor, layer) -> torch.Tensor:
        def out(a, c):
            return layer(g.modulation(torch.cat([a, zh, c], -1)))
        return out(a1, c1) - out(a1, c2) - out(a2, c1) + out(a2, c2)

    for dim in (0, 16):
        g = _predictor(interaction_dim=dim, conditioning=conditioning)
        with torch.no_grad():
            kernels = mixed_difference(g, lambda u: g.cdna(torch.cat([bottom.flatten(1), u], 1)))
            if conditioning == "film":
                torch.nn.init.normal_(g.enc0.film.weight)  # trained FiLM weights are not zero
                film = mixed_difference(g, g.enc0.film)
        if dim == 0:
            assert kernels.abs().max() < 1e-5
            if conditioning == "film":
                assert film.abs().max() < 1e-4
        else:
            assert kernels.abs().max() > 1e-3
            if conditioning == "film":
                assert film.abs().max() > 1e-2
    assert g.cdna.in_features == 4 * 4 * 2 * 2 + g.cond_dim + 16


def test_interaction_trains_and_keeps_the_tiled_width():
    g0, g = _predictor(conditioning="film"), _predictor(conditioning="film", interaction_dim=8)
    assert g.lstms[0].in_channels == g0.lstms[0].in_channels  # the tiled maps keep U entries
    frames, action, z, context = _inputs()
    g.rollout(frames, action, z, context).mean().backward()
    params = list(g.interaction.parameters())
    assert params and all(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
    with pytest.raises(ValueError, match="interaction_dim"):
        VideoPredictor(action_dim=4, image_size=16, interaction_dim=-1)


# ------------------------------------------------------------------------------------------------
# The step written out with torch.nn.functional over the module's own parameters, as the generator
# was before its eager speed-ups (channels-last convolutions, a pooled mean, the CDNA transforms as
# one batched convolution, the conditioning's conv contribution added per channel); the module must
# keep computing exactly this.
def _ref_norm(norm, x):
    return F.instance_norm(x, weight=norm.weight, bias=norm.bias, eps=norm.eps)


def _ref_block(blk, x, mod):
    if blk.resample == "up":
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
    x = F.conv2d(x, blk.conv.weight, blk.conv.bias, padding=blk.conv.padding)
    if blk.resample == "down":
        x = F.avg_pool2d(x, 2)
    x = _ref_norm(blk.norm, x)
    if blk.film is not None:
        gamma, beta = F.linear(mod, blk.film.weight, blk.film.bias)[:, :, None, None].chunk(2, dim=1)
        x = x * (1.0 + gamma) + beta
    return F.relu(x)


def _ref_lstm(cell, x, h, c):
    gates = _ref_norm(cell.gate_norm, F.conv2d(torch.cat([x, h], 1), cell.gates.weight, padding=cell.gates.padding))
    i, j, f, o = gates.chunk(4, 1)
    c = _ref_norm(cell.cell_norm, c * torch.sigmoid(f + cell.forget_bias) + torch.sigmoid(i) * torch.tanh(j))
    return torch.tanh(c) * torch.sigmoid(o), c


def _ref_tile(cond, h):
    N, _, H, W = h.shape
    return torch.cat([h, cond[:, :, None, None].expand(N, cond.shape[1], H, W)], dim=1)


def _ref_cdna(g, frame, bottom, mod):
    N, C, H, W = frame.shape
    K, k = g.num_cdna_kernels, g.cdna_kernel_size
    kernels = F.linear(torch.cat([bottom.flatten(1), mod], 1), g.cdna.weight, g.cdna.bias).view(N, K, k, k)
    identity = torch.zeros(k, k)
    identity[k // 2, k // 2] = 1.0
    kernels = F.relu(kernels + identity - 1e-12) + 1e-12
    kernels = kernels / kernels.sum(dim=(-2, -1), keepdim=True)
    weight = kernels[:, None].expand(N, C, K, k, k).reshape(N * C * K, 1, k, k)
    padded = F.pad(frame, [k // 2] * 4, mode="replicate").reshape(1, N * C, H + k - 1, W + k - 1)
    return F.conv2d(padded, weight, groups=N * C).view(N, C, K, H, W).transpose(1, 2)


def _reference_step(g, frame, first, action, z, context, state):
    zh, zc = g.z_lstm(z, (state["z_lstm_h"], state["z_lstm_c"]))
    cond = torch.cat([action, zh] + ([] if context is None else [context]), -1)
    mod = cond if g.interaction is None else torch.cat([cond, g.interaction(cond)], -1)
    new = {"z_lstm_h": zh, "z_lstm_c": zc}

    def lstm(i, x):
        h, c = _ref_lstm(g.lstms[i], _ref_tile(cond, x), state[f"convlstm{i}_h"], state[f"convlstm{i}_c"])
        new[f"convlstm{i}_h"], new[f"convlstm{i}_c"] = h, c
        return h

    e0 = lstm(0, _ref_block(g.enc0, _ref_tile(cond, torch.cat([frame, first], 1)), mod))
    e1 = lstm(1, _ref_block(g.enc1, _ref_tile(cond, e0), mod))
    e2 = lstm(2, _ref_block(g.enc2, _ref_tile(cond, e1), mod))
    d0 = lstm(3, _ref_block(g.dec0, _ref_tile(cond, e2), mod))
    d1 = lstm(4, _ref_block(g.dec1, _ref_tile(cond, torch.cat([d0, e1], 1)), mod))
    d2 = _ref_block(g.dec2, _ref_tile(cond, torch.cat([d1, e0], 1)), mod)
    scratch = torch.sigmoid(F.conv2d(_ref_block(g.scratch_features, d2, mod), g.scratch_out.weight,
                                     g.scratch_out.bias, padding=1))
    candidates = torch.cat([_ref_cdna(g, frame, e2, mod), frame[:, None], first[:, None], scratch[:, None]], 1)
    features = torch.cat([_ref_block(g.mask_features, d2, mod), candidates.flatten(1, 2)], 1)
    masks = torch.softmax(F.conv2d(features, g.mask_out.weight, g.mask_out.bias, padding=1), dim=1)
    return (masks[:, :, None] * candidates).sum(1), new


def _randomised(g: VideoPredictor) -> VideoPredictor:
    """Non-trivial norm affines and FiLM weights, so that every path shows in the output."""
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for name, p in g.named_parameters():
            if "norm" in name or "film" in name:
                p.copy_(p + 0.3 * torch.randn(p.shape, generator=gen))
    return g


@pytest.mark.parametrize("kw", [dict(), dict(conditioning="film", interaction_dim=6), dict(context_dim=0),
                                dict(image_size=32, ngf=8, lstm_kernel_size=3, conditioning="film")])
def test_step_and_gradients_equal_the_reference_step(kw):
    g = _randomised(_predictor(**kw))
    S, Dc = g.image_size, g.context_dim
    frames, action, z, context = _inputs(B=3, T=3, S=S, Dc=Dc)
    state = {k: torch.randn(3, *s, generator=torch.Generator().manual_seed(2)) for k, s in g.state_shapes().items()}
    args = (frames[:, 1], frames[:, 0], action[:, 1], z[:, 1], context, state)
    pred, new = g.step(*args)
    ref_pred, ref_new = _reference_step(g, *args)
    torch.testing.assert_close(pred, ref_pred, rtol=1e-4, atol=1e-5)
    for k in ref_new:
        torch.testing.assert_close(new[k], ref_new[k], rtol=1e-4, atol=1e-5, msg=k)
    # the gradients of every parameter agree too (what training sees), relative to each one's scale (the
    # biases of the convs before an instance norm have a true gradient of 0: rounding noise on both sides)
    weights = torch.rand(pred.shape, generator=torch.Generator().manual_seed(3))
    grads = torch.autograd.grad((pred * weights).sum() + new["convlstm2_c"].sum(), list(g.parameters()))
    ref = torch.autograd.grad((ref_pred * weights).sum() + ref_new["convlstm2_c"].sum(), list(g.parameters()))
    for (name, _), a, b in zip(g.named_parameters(), grads, ref):
        assert (a - b).abs().max() <= 1e-4 * b.abs().max() + 1e-5, name


def test_scheduled_sampling_with_a_tensor_step_equals_the_int_step():
    """The loss passes its step counter as a 0-d tensor: the same draws, the same frames, no host read."""
    for step in (0, 6100, 20_000):
        p = scheduled_sampling_probability(torch.tensor(step))
        assert isinstance(p, torch.Tensor) and p.ndim == 0
        assert float(p) == pytest.approx(scheduled_sampling_probability(step), abs=1e-6)
    g = _predictor(schedule_sampling_k=900.0)
    frames, action, z, context = _inputs(B=6, T=6)
    for step in (6100, 50_000):  # p ~ 0.5 (a mix of both) and p = 0 (the tensor path still draws)
        as_int = g.rollout(frames, action, z, context, sampling_step=step, generator=torch.Generator().manual_seed(4))
        as_tensor = g.rollout(frames, action, z, context, sampling_step=torch.tensor(step),
                              generator=torch.Generator().manual_seed(4))
        torch.testing.assert_close(as_tensor, as_int)
    free = g.rollout(frames, action, z, context)
    half = g.rollout(frames, action, z, context, sampling_step=torch.tensor(6100),
                     generator=torch.Generator().manual_seed(4))
    assert not torch.allclose(half, free)  # some items were fed the ground truth


def test_rollout_with_a_tensor_step_traces_without_graph_breaks():
    """No Python branching on tensors, no .item(): dynamo captures a scheduled-sampling rollout whole."""
    g = _predictor(schedule_sampling_k=900.0)
    frames, action, z, context = _inputs(T=3)  # step 1 is scheduled-sampled (context_frames=1)
    explanation = torch._dynamo.explain(g.rollout)(frames, action, z, context, context_frames=1,
                                                   sampling_step=torch.tensor(3000))
    assert explanation.graph_break_count == 0, explanation.break_reasons
    assert explanation.graph_count == 1
