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


# ------------------------------------------------------------------------------------ the oracle


def _oracle_batch(B=2, T=4, S=16) -> TensorDict:
    td = _batch(B=B, T=T, S=S)
    g = torch.Generator().manual_seed(1)
    td["object_properties"] = torch.rand(B, 4, generator=g) * 2 - 1
    td["query", "object_pose"] = torch.rand(B, T, 3, generator=g)
    return td


def test_oracle_reads_the_properties_not_the_support_set():
    oracle = _model("oracle", context_dim=4, oracle_frame="object")
    assert oracle.kind == "oracle" and oracle.experience_encoder is None and not oracle.context_is_inferred
    assert "object_properties" in oracle.in_keys and ("support", "pixels") not in oracle.in_keys
    td = _oracle_batch()
    out = oracle(td.clone())
    torch.testing.assert_close(out["context", "sample"], td["object_properties"])
    assert ("context", "loc") not in out.keys(True)
    # another support set changes nothing; other properties change the prediction
    other = td.clone()
    other["support", "pixels"] = torch.zeros_like(other["support", "pixels"])
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    a = oracle.imagine(td.clone(), num_samples=2, generator=g1)["query", "pred_pixels"]
    b = oracle.imagine(other, num_samples=2, generator=g2)["query", "pred_pixels"]
    torch.testing.assert_close(a, b)
    swapped = td.clone()
    swapped["object_properties"] = swapped["object_properties"].flip(0)
    c = oracle.imagine(swapped, num_samples=2, generator=torch.Generator().manual_seed(3))["query", "pred_pixels"]
    assert not torch.allclose(a, c)


def test_constant_oracle_is_the_same_model_blind_to_the_properties():
    """The control of the oracle: same parameters, same recipe, c = 0 whatever the object."""
    true, constant = _model("oracle", context_dim=4), _model("oracle", context_dim=4, oracle_properties="constant")
    assert constant.kind == "oracle" and constant.hparams["oracle_properties"] == "constant"
    assert [p.shape for p in true.parameters()] == [p.shape for p in constant.parameters()]
    rebuilt = make_world_model(**constant.hparams)
    assert rebuilt.context_source.properties == "constant"
    td = _oracle_batch()
    torch.testing.assert_close(constant(td.clone())["context", "sample"], torch.zeros(2, 4))
    swapped = td.clone()
    swapped["object_properties"] = swapped["object_properties"].flip(0)
    swapped["query", "object_pose"] = swapped["query", "object_pose"].flip(0)

    def predict(model, batch):
        return model.imagine(batch.clone(), num_samples=2, generator=torch.Generator().manual_seed(3))[
            "query", "pred_pixels"]

    torch.testing.assert_close(predict(constant, td), predict(constant, swapped))
    assert not torch.allclose(predict(true, td), predict(true, swapped))
    with pytest.raises(ValueError, match="oracle_properties: expected 'true' or 'constant' or 'pose' or 'look-alike', got 'mean'"):
        _model("oracle", context_dim=4, oracle_properties="mean")


def test_pose_oracle_reads_the_first_yaw_and_none_of_the_properties():
    """The pose control: c = (cos, sin) of the query's first yaw, whatever the properties; the same parameters."""
    true, pose = _model("oracle", context_dim=4), _model("oracle", context_dim=4, oracle_properties="pose")
    assert [p.shape for p in true.parameters()] == [p.shape for p in pose.parameters()]
    assert make_world_model(**pose.hparams).context_source.properties == "pose"
    td = _oracle_batch()
    yaw = td["query", "object_pose"][:, 0, 2]
    expected = torch.stack([yaw.cos(), yaw.sin(), torch.zeros(2), torch.zeros(2)], dim=-1)
    torch.testing.assert_close(pose(td.clone())["context", "sample"], expected)
    other_properties = td.clone()
    other_properties["object_properties"] = other_properties["object_properties"].flip(0)
    torch.testing.assert_close(pose(other_properties)["context", "sample"], expected)
    turned = td.clone()
    turned["query", "object_pose"][:, 0, 2] += 0.5
    assert not torch.allclose(pose(turned)["context", "sample"], expected)
    with pytest.raises(ValueError, match="properties='pose'"):
        _model("oracle", context_dim=1, oracle_frame="object", oracle_properties="pose")


def test_look_alike_oracle_reads_the_group_mean_turned_like_the_true_properties():
    """The look-alike control: c = the look-alike group's mean properties in the image frame, whatever the
    object's own; the same parameters and the same turn as the true oracle."""
    true = _model("oracle", context_dim=4)
    look = _model("oracle", context_dim=4, oracle_properties="look-alike")
    assert [p.shape for p in true.parameters()] == [p.shape for p in look.parameters()]
    assert make_world_model(**look.hparams).context_source.properties == "look-alike"
    assert "look_alike_properties" in look.in_keys and "object_properties" not in look.in_keys
    td = _oracle_batch()
    td["look_alike_properties"] = td["object_properties"].flip(0)
    expected = true.oracle_context(td.set("object_properties", td["look_alike_properties"].clone()))
    other_properties = td.clone().set("object_properties", torch.zeros(2, 4))
    torch.testing.assert_close(look(other_properties)["context", "sample"], expected)
    with pytest.raises(ValueError, match="'look_alike_properties': missing"):
        look.oracle_context(td.exclude("look_alike_properties"))


def test_oracle_image_frame_turns_the_centre_of_mass_by_the_first_yaw():
    oracle = _model("oracle", context_dim=4)
    td = _oracle_batch()
    td["object_properties"] = torch.tensor([[0.5, 0.0, 0.3, 0.7], [0.0, -0.4, 0.1, 0.2]])
    td["query", "object_pose"][:, 0, 2] = torch.tensor([torch.pi / 2, torch.pi])
    c = oracle.oracle_context(td)
    torch.testing.assert_close(c, torch.tensor([[0.0, 0.5, 0.3, 0.7], [0.0, 0.4, 0.1, 0.2]]), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="object_properties"):
        oracle(_batch())  # no properties in the batch: a clear error naming the key


def test_oracle_has_no_context_kl_and_round_trips_its_hparams():
    from evf_rl.objectives import SetELBOLoss

    oracle = _model("oracle", context_dim=4, conditioning="film")
    loss = SetELBOLoss(oracle)(_oracle_batch())
    assert float(loss["loss_kl_context"]) == 0.0
    again = make_world_model(**oracle.hparams)
    assert again.hparams == oracle.hparams and again.kind == "oracle"
    with pytest.raises(ValueError, match="context_dim"):
        make_world_model("evf", action_dim=4, context_dim=0, **TINY)


# ------------------------------------------------------------------ conditioning and query context


def test_interaction_dim_reaches_the_generator_and_older_hparams_still_build():
    oracle = _model("oracle", context_dim=4, conditioning="film", interaction_dim=8)
    assert oracle.predictor.interaction[0].in_features == 4 + 2 + 4  # [a, LSTM(z), c]
    again = make_world_model(**oracle.hparams)
    assert again.hparams["interaction_dim"] == 8 and again.predictor.interaction is not None
    again.load_state_dict(oracle.state_dict())
    older = {k: v for k, v in _model("savp").hparams.items() if k != "interaction_dim"}  # saved before the option
    assert make_world_model(**older).predictor.interaction is None


def test_film_starts_as_concat_and_its_parameters_get_gradients():
    concat, film = _model("evf", conditioning="concat"), _model("evf", conditioning="film")
    missing, unexpected = film.load_state_dict(concat.state_dict(), strict=False)
    assert not unexpected and missing and all(".film." in k for k in missing)
    td = _batch()
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    a = concat.imagine(td.clone(), num_samples=2, generator=g1)["query", "pred_pixels"]
    b = film.imagine(td.clone(), num_samples=2, generator=g2)["query", "pred_pixels"]
    torch.testing.assert_close(a, b)  # zero-initialised FiLM is the identity
    film(td.clone())["query", "pred_pixels"].mean().backward()
    film_params = [p for n, p in film.named_parameters() if ".film." in n]
    assert film_params and all(p.grad is not None and p.grad.abs().sum() > 0 for p in film_params)


def test_query_conditioned_encoder_reads_the_query_context_frames():
    wm = _model("evf", context_query=True)
    assert wm.experience_encoder.query_frames == wm.context_frames
    td = _batch()
    loc = wm(td.clone())["context", "loc"]
    other = td.clone()
    other["query", "pixels"][:, : wm.context_frames] = 0
    assert not torch.allclose(loc, wm(other)["context", "loc"])
    later = td.clone()  # frames after the context never reach the encoder
    later["query", "pixels"][:, wm.context_frames:] = 0
    torch.testing.assert_close(loc, wm(later)["context", "loc"])
    # without a query, the encoder uses the first support video's first frames
    sup = td["support", "pixels"]
    torch.testing.assert_close(wm.encode_context(sup)[0], wm.encode_context(sup, None, sup[:, 0])[0])
    plain = _model("evf")
    assert plain.experience_encoder.query_head is None


class _MeanColourEncoder(torch.nn.Module):
    """A user's own E(c|S): the support set's mean colour per channel through a linear layer."""

    def __init__(self, context_dim: int = 3) -> None:
        super().__init__()
        self.loc = torch.nn.Linear(3, context_dim)
        self.logvar = torch.nn.Parameter(torch.zeros(context_dim))
        self.calls = 0

    def forward(self, support_pixels, support_action=None, query_pixels=None):
        self.calls += 1
        assert support_pixels.is_floating_point() and support_action is None and query_pixels is None
        loc = self.loc(support_pixels.mean(dim=(1, 2, 4, 5)))  # [B, Dc]
        return loc, torch.exp(0.5 * self.logvar).expand_as(loc)


def test_user_supplied_experience_encoder_is_used_and_trains_one_step():
    from evf_rl.objectives import SetELBOLoss

    enc = _MeanColourEncoder()
    wm = _model(experience_encoder=enc)
    assert wm.experience_encoder is enc and wm.hparams["experience_encoder"] == "custom"
    assert not any(n.startswith("context_source.encoder.convs") for n, _ in wm.named_parameters())
    before = {n: p.detach().clone() for n, p in wm.named_parameters()}
    optim = torch.optim.Adam(wm.parameters(), lr=1e-2)
    losses = SetELBOLoss(wm)(_batch())
    sum(v for k, v in losses.items() if k.startswith("loss_")).backward()
    assert enc.loc.weight.grad is not None and enc.loc.weight.grad.abs().sum() > 0
    optim.step()
    assert enc.calls == 1
    changed = {n for n, p in wm.named_parameters() if not torch.equal(p, before[n])}
    assert {"context_source.encoder.loc.weight", "context_source.encoder.logvar"} <= changed
    assert any(n.startswith("generator.predictor.") for n in changed)
    # c depends on the support set only through the user's encoder: same mean colour, same c.
    td = _batch()
    shuffled = td.clone()
    shuffled["support", "pixels"] = td["support", "pixels"].flip(-1)
    loc = wm.encode_context(td["support", "pixels"])[0]
    torch.testing.assert_close(wm.encode_context(shuffled["support", "pixels"])[0], loc)
    # A checkpoint of such a model reloads into a model built with the same module, not from hparams alone.
    with pytest.raises(ValueError, match="passing that module again"):
        make_world_model(**wm.hparams)
    _model(experience_encoder=_MeanColourEncoder()).load_state_dict(wm.state_dict())
    with pytest.raises(ValueError, match="no experience encoder"):
        _model("savp", experience_encoder=_MeanColourEncoder())
    with pytest.raises(ValueError, match="'conv', 'track' or an nn.Module"):
        _model(experience_encoder="resnet")


def test_track_experience_encoder_by_name_round_trips():
    from evf_rl.modules import TrackingExperienceEncoder

    wm = _model(experience_encoder="track")
    assert isinstance(wm.experience_encoder, TrackingExperienceEncoder)
    rebuilt = make_world_model(**wm.hparams)
    rebuilt.load_state_dict(wm.state_dict())
    td = _batch()
    torch.testing.assert_close(rebuilt.encode_context(td["support", "pixels"])[0],
                               wm.encode_context(td["support", "pixels"])[0])
    assert _model().hparams["experience_encoder"] == "conv"


def test_two_stage_world_model_keeps_the_oracles_generator_and_reads_c_from_the_encoder():
    from evf_rl.modules import TrackingExperienceEncoder, two_stage_world_model

    oracle = _model("oracle", context_dim=2, oracle_frame="object", encoder_feature_dim=8, encoder_hidden_dim=8)
    enc = TrackingExperienceEncoder(context_dim=2, image_size=16, feature_dim=8, hidden_dim=8)
    wm = two_stage_world_model(oracle, enc)
    assert wm.kind == "evf" and wm.experience_encoder is enc and wm.hparams["context_mode"] == "mean"
    assert wm.hparams["experience_encoder"] == "track" and wm.context_source.query_frames == 0
    oracle_sd = oracle.state_dict()
    for k, v in wm.state_dict().items():
        if not k.startswith("context_source.encoder."):
            assert torch.equal(v, oracle_sd[k]), k
    rebuilt = make_world_model(**wm.hparams)  # a named encoder: hparams alone rebuild the run
    rebuilt.load_state_dict(wm.state_dict())
    td = _batch()
    loc = wm.encode_context(td["support", "pixels"])[0]
    out = wm.imagine(td.clone(), num_samples=1, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(out["context", "sample"], loc[:, None].expand_as(out["context", "sample"])
                               if out["context", "sample"].ndim == 3 else loc)
    with pytest.raises(ValueError, match="expected an oracle"):
        two_stage_world_model(_model(), enc)
    custom = two_stage_world_model(oracle, _MeanColourEncoder(context_dim=2))
    assert custom.hparams["experience_encoder"] == "custom"


def test_mean_context_feeds_the_generator_its_loc_exactly():
    wm = _model(context_mode="mean")
    td = _batch()
    seen = {}
    rollout = wm.predictor.rollout

    def spy(pixels, action, z, context, **kw):
        seen["context"] = context.clone()
        return rollout(pixels, action, z, context, **kw)

    wm.predictor.rollout = spy
    out = wm.observe(td)
    loc, _ = wm.encode_context(td["support", "pixels"], None, td["query", "pixels"][:, :2])
    assert torch.equal(seen["context"], out["context", "loc"])
    assert torch.equal(out["context", "sample"], loc)
    sampled = _model(context_mode="sample")
    sampled.predictor.rollout = spy
    out = sampled.observe(_batch())
    assert not torch.equal(seen["context"], out["context", "loc"])  # the default draws c
