"""Tests for evf_rl.modules.video_predictor (the generator g_θ)."""

from __future__ import annotations

import pytest
import torch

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
