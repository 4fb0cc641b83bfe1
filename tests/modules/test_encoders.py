"""Tests for evf_rl.modules.encoders (q_ψ and E_φ)."""

from __future__ import annotations

import math

import pytest
import torch

from evf_rl.modules import ExperienceEncoder, FrameEncoder


def _exp_encoder(**kw) -> ExperienceEncoder:
    torch.manual_seed(0)
    args = dict(context_dim=3, image_size=16, conv_channels=(4, 4, 4, 4), feature_dim=8, hidden_dim=8)
    args.update(kw)
    return ExperienceEncoder(**args)


def test_frame_encoder_shapes_leading_dims_and_context():
    torch.manual_seed(0)
    q = FrameEncoder(z_dim=2, context_dim=3, nef=4)
    prev, cur, ctx = torch.rand(2, 3, 3, 16, 16), torch.rand(2, 3, 3, 16, 16), torch.randn(2, 3, 3)
    loc, scale = q(prev, cur, context=ctx)
    assert loc.shape == scale.shape == (2, 3, 2) and (scale > 0).all()
    flat_loc, _ = q(prev.flatten(0, 1), cur.flatten(0, 1), context=ctx.flatten(0, 1))
    torch.testing.assert_close(loc.flatten(0, 1), flat_loc)
    assert not torch.allclose(loc, q(prev, cur, context=-ctx)[0])  # the posterior sees c
    with pytest.raises(ValueError, match="context"):
        q(prev, cur)


def test_frame_encoder_with_action_and_logvar_clip():
    torch.manual_seed(0)
    q = FrameEncoder(z_dim=2, action_dim=4, nef=4)
    prev, cur, act = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16), torch.rand(2, 4)
    assert not torch.allclose(q(prev, cur, act)[0], q(prev, cur, -act)[0])
    with torch.no_grad():
        q.logvar.bias.fill_(100.0)
    _, scale = q(prev, cur, act)
    torch.testing.assert_close(scale, torch.full_like(scale, math.exp(5.0)), rtol=1e-3, atol=0)
    with torch.no_grad():
        q.logvar.bias.fill_(-100.0)
    torch.testing.assert_close(q(prev, cur, act)[1], torch.full_like(scale, math.exp(-5.0)), rtol=1e-3, atol=0)
    with pytest.raises(ValueError, match="action"):
        q(prev, cur)


def test_experience_encoder_shapes_variable_m_and_length():
    enc = _exp_encoder()
    for M, T in [(2, 5), (1, 3), (4, 7)]:
        loc, scale = enc(torch.rand(2, M, T, 3, 16, 16))
        assert loc.shape == scale.shape == (2, 3) and (scale > 0).all()
    enc32 = _exp_encoder(image_size=32)
    assert enc32(torch.rand(1, 2, 3, 3, 32, 32))[0].shape == (1, 3)


def test_experience_encoder_is_a_mean_over_videos():
    enc = _exp_encoder()
    s = torch.rand(2, 3, 4, 3, 16, 16)
    loc, scale = enc(s)
    loc_p, scale_p = enc(s[:, [2, 0, 1]])
    torch.testing.assert_close(loc, loc_p)
    torch.testing.assert_close(scale, scale_p)
    # duplicating every video leaves the sample mean unchanged
    torch.testing.assert_close(loc, enc(torch.cat([s, s], 1))[0])
    # the order of frames matters (LSTM over time)
    assert not torch.allclose(loc, enc(s.flip(2))[0])
    # different objects (batch items) get different contexts
    assert not torch.allclose(loc[0], loc[1])


def test_experience_encoder_with_actions():
    enc = _exp_encoder(action_dim=4)
    s, a = torch.rand(2, 2, 4, 3, 16, 16), torch.rand(2, 2, 4, 4)
    assert not torch.allclose(enc(s, a)[0], enc(s, -a)[0])
    with pytest.raises(ValueError, match="support_action"):
        enc(s)
    with pytest.raises(ValueError, match="support_action"):
        _exp_encoder()(s, a)
    with pytest.raises(ValueError, match="image_size"):
        ExperienceEncoder(image_size=24)


def test_experience_encoder_motion_input_sees_frame_differences():
    torch.manual_seed(0)
    kw = dict(context_dim=3, image_size=16, conv_channels=(4, 4, 4, 4), feature_dim=8, hidden_dim=8)
    with_motion, without = ExperienceEncoder(**kw, motion_input=True), ExperienceEncoder(**kw)
    assert with_motion.convs[0].in_channels == 6 and without.convs[0].in_channels == 3
    a, b, c = torch.rand(3, 1, 3, 16, 16)
    # the features of frame b depend on the frame before it only with motion_input
    f1, f2 = (with_motion._frame_features(torch.stack([x, b], 1)) for x in (a, c))
    assert not torch.allclose(f1[:, 1], f2[:, 1])
    g1, g2 = (without._frame_features(torch.stack([x, b], 1)) for x in (a, c))
    torch.testing.assert_close(g1[:, 1], g2[:, 1])
    # a video's first frame has no predecessor: its difference is zero
    h = with_motion._frame_features(torch.stack([b, a], 1))[:, 0]
    torch.testing.assert_close(h, with_motion._frame_features(torch.stack([b, b], 1))[:, 0])
    q = ExperienceEncoder(**kw, motion_input=True, query_frames=2)
    assert q(torch.rand(1, 2, 5, 3, 16, 16), query_pixels=torch.rand(1, 2, 3, 16, 16))[0].shape == (1, 3)
