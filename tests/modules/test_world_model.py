"""Tests for evf_rl.modules.world_model (EVFWorldModel, make_world_model)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from evf_rl.modules import EVFWorldModel, make_world_model


TINY = dict(
    image_size=16, ngf=4, nef=4, z_dim=2, encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=8,
    encoder_hidden_dim=8,
)  # fmt: skip


def _model(kind="evf", **kw) -> EVFWorldModel:
    torch.manual_seed(0)
    args = dict(TINY)
    if kind == "evf":
        args["context_dim"] = 3
    else:
        for k in ("encoder_conv_channels", "encoder_feature_dim", "encoder_hidden_dim"):
            args.pop(k)
    args.update(kw)
    return make_world_model(kind, action_dim=4, **args)


def _batch(B=2, T=4, M=2, T_s=5, S=16, support_action=False) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    d = {
        "query": {
            "pixels": torch.randint(0, 256, (B, T, 3, S, S), generator=g, dtype=torch.uint8),
            "action": torch.rand(B, T, 4, generator=g) * 2 - 1,
        },
        "support": {"pixels": torch.randint(0, 256, (B, M, T_s, 3, S, S), generator=g, dtype=torch.uint8)},
        "dataset_size": torch.full((B,), 20.0),
        "object_id": torch.arange(B),
    }
    if support_action:
        d["support"]["action"] = torch.rand(B, M, T_s, 4, generator=g)
    return TensorDict(d, batch_size=[B])


def test_observe_shapes_evf():
    wm = _model()
    assert (wm.action_dim, wm.image_size, wm.z_dim, wm.context_dim, wm.context_frames) == (4, 16, 2, 3, 2)
    td = wm(_batch())
    assert td["query", "pred_pixels"].shape == (2, 3, 3, 16, 16)
    assert td["query", "pred_pixels"].dtype == torch.float32
    assert 0 <= td["query", "pred_pixels"].min() and td["query", "pred_pixels"].max() <= 1
    assert td["query", "z_loc"].shape == td["query", "z_scale"].shape == (2, 3, 2)
    for k in ("loc", "scale", "sample"):
        assert td["context", k].shape == (2, 3)
    assert set(wm.out_keys) <= set(td.keys(include_nested=True, leaves_only=True))


def test_observe_shapes_savp_and_no_context_parameters():
    wm = _model("savp")
    assert wm.kind == "savp" and wm.context_dim == 0 and wm.experience_encoder is None
    assert not any("experience" in n for n, _ in wm.named_parameters())
    assert wm.frame_encoder.context_dim == 0 and wm.predictor.context_dim == 0
    td = _batch().exclude("support")
    out = wm.observe(td)
    assert out["query", "pred_pixels"].shape == (2, 3, 3, 16, 16)
    assert "context" not in out.keys()
    with pytest.raises(ValueError, match="SAVP"):
        wm.encode_context(torch.rand(2, 2, 3, 3, 16, 16))
    evf = _model()
    n_evf = sum(p.numel() for p in evf.parameters())
    n_ctx = sum(p.numel() for p in evf.experience_encoder.parameters())
    assert n_evf - n_ctx > sum(p.numel() for p in wm.parameters())  # and c enters g_θ and q_ψ too


def test_observe_uses_the_support_set_and_uint8_equals_float():
    wm = _model()
    td = _batch()
    torch.manual_seed(1)
    a = wm.observe(td.clone())["query", "pred_pixels"]
    torch.manual_seed(1)
    f = td.clone()
    f["query", "pixels"] = f["query", "pixels"].float() / 255
    f["support", "pixels"] = f["support", "pixels"].float() / 255
    torch.testing.assert_close(wm.observe(f)["query", "pred_pixels"], a)
    other = td.clone()
    other["support", "pixels"] = 255 - other["support", "pixels"]
    torch.manual_seed(1)
    assert not torch.allclose(wm.observe(other)["query", "pred_pixels"], a)


def test_imagine_longer_horizon_and_num_samples():
    wm = _model()
    td = _batch(T=4)
    long = td.exclude("query")
    long["query"] = TensorDict(
        {"pixels": td["query", "pixels"][:, :2], "action": torch.rand(2, 9, 4) * 2 - 1}, batch_size=[2]
    )  # only the context frames, 8 predicted frames (training length 3)
    out = wm.imagine(long.clone())
    assert out["query", "pred_pixels"].shape == (2, 8, 3, 16, 16)
    out = wm.imagine(long.clone(), num_samples=3, generator=torch.Generator().manual_seed(0))
    pred = out["query", "pred_pixels"]
    assert pred.shape == (2, 3, 8, 3, 16, 16)
    assert out["context", "sample"].shape == (2, 3, 3)
    assert not torch.allclose(pred[:, 0], pred[:, 1])  # samples differ
    again = wm.imagine(long.clone(), num_samples=3, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(again["query", "pred_pixels"], pred)  # reproducible under a seed
    savp = _model("savp")
    assert savp.imagine(long.exclude("support"), num_samples=2)["query", "pred_pixels"].shape == (2, 2, 8, 3, 16, 16)


def test_imagine_context_options():
    wm = _model(context_mode="mean")
    td = _batch()
    out = wm.imagine(td.clone(), num_samples=2)
    ctx = out["context", "sample"]
    torch.testing.assert_close(ctx[:, 0], out["context", "loc"])
    torch.testing.assert_close(ctx[:, 1], out["context", "loc"])
    given = torch.randn(2, 3)
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    a = wm.imagine(td.exclude("support"), context=given, generator=g())["query", "pred_pixels"]
    b = wm.imagine(td.exclude("support"), context=-given, generator=g())["query", "pred_pixels"]
    assert a.shape == (2, 3, 3, 16, 16) and not torch.allclose(a, b)
    with pytest.raises(ValueError, match="context"):
        wm.imagine(td.clone(), context=torch.randn(2, 4))
    with pytest.raises(ValueError, match="context_mode"):
        _model(context_mode="median")


def test_imagine_first_z_from_posterior():
    """With 2 context frames z_0 comes from q(z | I_0, I_1, c): changing I_1 changes the first prediction."""
    wm = _model(context_frames=2)
    td = _batch()
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    a = wm.imagine(td.clone(), generator=g())["query", "pred_pixels"]
    changed = td.clone()
    changed["query", "pixels"][:, 1] = 255 - changed["query", "pixels"][:, 1]
    b = wm.imagine(changed, generator=g())["query", "pred_pixels"]
    assert not torch.allclose(a[:, 0], b[:, 0])  # step 0 sees only I_0, so only z_0 can carry I_1
    wm1 = _model(context_frames=1)
    a = wm1.imagine(td.clone(), generator=g())["query", "pred_pixels"]
    b = wm1.imagine(changed, generator=g())["query", "pred_pixels"]
    torch.testing.assert_close(a, b)  # one context frame: all z from the prior, I_1 unused


def test_encode_context_and_posterior_z():
    wm = _model(support_action=True)
    loc, scale = wm.encode_context(torch.rand(2, 3, 6, 3, 16, 16), torch.rand(2, 3, 6, 4))
    assert loc.shape == scale.shape == (2, 3)
    with pytest.raises(ValueError, match="support_pixels"):
        wm.encode_context(torch.rand(2, 6, 3, 16, 16))
    td = wm(_batch(support_action=True))
    assert td["context", "loc"].shape == (2, 3)
    with pytest.raises(ValueError, match="'support', 'action'"):
        wm(_batch())
    z_loc, z_scale = wm.posterior_z(torch.rand(5, 3, 16, 16), torch.rand(5, 3, 16, 16), torch.randn(5, 3))
    assert z_loc.shape == z_scale.shape == (5, 2)


def test_hparams_round_trip():
    for wm in (_model(), _model("savp"), _model(pixels_key=("obs", "px"), schedule_sampling_k=900.0)):
        hp = wm.hparams
        rebuilt = make_world_model(**hp)
        assert rebuilt.hparams == hp
        rebuilt.load_state_dict(wm.state_dict())  # same architecture, strict
        assert type(rebuilt) is EVFWorldModel
    import json

    hp = json.loads(json.dumps(_model(pixels_key=("obs", "px")).hparams))  # tuples become lists
    assert make_world_model(**hp).pixels_key == ("obs", "px")
    with pytest.raises(ValueError, match="context_dim"):
        make_world_model("savp", action_dim=4, context_dim=3)
    with pytest.raises(ValueError, match="kind"):
        make_world_model("dreamer", action_dim=4)


def test_key_remapping():
    wm = _model(
        pixels_key=("obs", "frames"), action_key="act", support_pixels_key=("exp", "frames"),
        pred_pixels_key=("out", "pred"), z_loc_key=("out", "zl"), z_scale_key=("out", "zs"),
        context_sample_key=("out", "c"), context_loc_key=("out", "cl"), context_scale_key=("out", "cs"),
    )  # fmt: skip
    b = _batch()
    td = TensorDict(
        {"obs": {"frames": b["query", "pixels"]}, "act": b["query", "action"], "exp": {"frames": b["support", "pixels"]}},
        batch_size=[2],
    )
    out = wm(td)
    assert out["out", "pred"].shape == (2, 3, 3, 16, 16)
    assert out["out", "zl"].shape == (2, 3, 2) and out["out", "c"].shape == (2, 3)
    assert ("obs", "frames") in wm.in_keys and ("out", "pred") in wm.out_keys
    with pytest.raises(ValueError, match="'act'"):
        wm(b)
    with pytest.raises(ValueError, match="'obs', 'frames'"):
        wm(TensorDict({"act": b["query", "action"]}, batch_size=[2]))


@pytest.mark.parametrize(
    "mutate, key",
    [
        (lambda td: td.del_(("query", "pixels")), "'query', 'pixels'"),
        (lambda td: td.set(("query", "pixels"), td["query", "pixels"].long()), "'query', 'pixels'"),
        (lambda td: td.set(("query", "pixels"), td["query", "pixels"][..., :8, :8]), "'query', 'pixels'"),
        (lambda td: td.set(("query", "action"), td["query", "action"][..., :2]), "'query', 'action'"),
        (lambda td: td.set(("query", "action"), td["query", "action"][:, :3]), "'query', 'pixels'"),
        (lambda td: td.del_(("support", "pixels")), "'support', 'pixels'"),
        (lambda td: td.set(("support", "pixels"), td["support", "pixels"][:, 0]), "'support', 'pixels'"),
    ],
)
def test_input_validation_names_the_key(mutate, key):
    wm = _model()
    td = _batch()
    mutate(td)
    with pytest.raises(ValueError, match=key) as err:
        wm.observe(td)
    assert "expected" in str(err.value)
