"""Configs: presets are complete, round-trip through dicts, and reject unknown names."""

from __future__ import annotations

import json

import pytest

from evf_rl.config import PRESETS, TrainConfig, config_from_dict, preset


@pytest.mark.parametrize("name", sorted(PRESETS))
@pytest.mark.parametrize("kind", ["evf", "savp"])
def test_presets_round_trip_through_json(name, kind):
    cfg = preset(name, model=kind)
    assert cfg.model.kind == kind and cfg.preset == name
    again = config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


def test_paper_preset_matches_the_paper():
    cfg = preset("paper")
    assert cfg.model.image_size == 64
    assert cfg.model.context_frames == 2 and cfg.data.clip_length == 12  # 2 context + 10 predicted
    assert cfg.data.support_size == 5 and cfg.data.batch_size == 8 and cfg.data.objects_per_batch == 1
    assert cfg.optim.lr == 1e-3 and cfg.model.ngf == 32 and cfg.model.z_dim == 8


def test_paper_preset_ramps_beta_from_50k_to_100k():
    from evf_rl.modules import make_world_model
    from evf_rl.objectives import SetELBOLoss

    lc = preset("paper").loss
    assert (lc.beta_warmup_start, lc.beta_warmup_steps, lc.motion_weight) == (50_000, 50_000, 0.0)
    wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2)
    loss = SetELBOLoss(wm, beta=lc.beta, gamma=lc.gamma, beta_warmup_start=lc.beta_warmup_start,
                       beta_warmup_steps=lc.beta_warmup_steps)
    for step, frac in [(0, 0.0), (50_000, 0.0), (75_000, 0.5), (100_000, 1.0), (150_000, 1.0)]:
        loss.set_step(step)
        assert loss.current_beta().item() == pytest.approx(lc.beta * frac)


def test_meta_config_is_the_test_time_rule():
    from evf_rl.config import MetaConfig

    meta = preset("paper").meta
    assert (meta.inner_optimizer, meta.inner_steps, meta.inner_lr) == ("adam", 50, 5e-4)  # SAVP-F's rule
    with pytest.raises(ValueError, match="inner_optimizer"):
        MetaConfig(inner_optimizer="sgd")
    with pytest.raises(ValueError, match="inner_optimizer"):
        config_from_dict({"meta": {"inner_optimizer": "sgd"}})


def test_savp_kwargs_have_no_context():
    kwargs = preset("debug", model="savp").model.world_model_kwargs(action_dim=4)
    assert "context_dim" not in kwargs and kwargs["kind"] == "savp"
    assert preset("debug").model.world_model_kwargs(action_dim=4)["context_dim"] > 0


def test_evf_kwargs_carry_cs_mode_and_the_teacher_heads_frame():
    from evf_rl.modules import make_world_model

    cfg = preset("debug", model="evf")
    cfg.model.context_mode, cfg.model.oracle_frame, cfg.model.context_dim = "mean", "object", 3
    kw = cfg.model.world_model_kwargs(action_dim=4)
    assert (kw["context_mode"], kw["oracle_frame"], kw["context_dim"]) == ("mean", "object", 3)
    wm = make_world_model(**kw)
    assert wm.context_source.mode == "mean" and wm.hparams["oracle_frame"] == "object"


def test_presets_are_fresh_objects():
    a, b = preset("cpu"), preset("cpu")
    a.optim.steps = 1
    assert b.optim.steps != 1


@pytest.mark.parametrize("bad", [{"bogus": 1}, {"model": {"bogus": 1}}])
def test_unknown_fields_are_named(bad):
    with pytest.raises(ValueError, match="bogus"):
        config_from_dict(bad)


def test_unknown_preset_and_kind():
    with pytest.raises(ValueError, match="huge"):
        preset("huge")
    with pytest.raises(ValueError, match="rnn"):
        preset("debug", model="rnn")
    assert isinstance(preset("debug"), TrainConfig)


def test_a_config_saved_with_the_old_extra_dict_loads_into_the_typed_fields():
    from evf_rl.config import config_from_dict, preset

    d = preset("cpu").to_dict()
    model = d["model"]
    moved = {k: model.pop(k) for k in ("nef", "lstm_kernel_size", "encoder_conv_channels", "encoder_feature_dim",
                                       "encoder_hidden_dim")}
    model["extra"] = {**moved, "encoder_conv_channels": list(moved["encoder_conv_channels"])}
    assert config_from_dict(d) == preset("cpu")
    model["extra"]["nef_typo"] = 3
    with pytest.raises(ValueError, match="nef_typo"):
        config_from_dict(d)


def test_the_step_schedule_lowers_the_rate_at_each_milestone_and_survives_json():
    from evf_rl.config import OptimConfig

    optim = OptimConfig(lr=1e-3, lr_milestones=(4000, 4500), lr_decay=0.5)
    assert [optim.lr_at(s) for s in (0, 3999, 4000, 4499, 4500, 9999)] == [1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4, 2.5e-4]
    assert OptimConfig(lr=2e-3).lr_at(10**6) == 2e-3  # no milestones: a constant rate
    cfg = preset("cpu")
    cfg.optim = OptimConfig(lr=1e-3, steps=5000, lr_milestones=(4000,))
    back = config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back.optim.lr_milestones == (4000,) and back.optim.lr_at(4000) == pytest.approx(1e-4)
    for bad in ((4000, 3000), (0,), (10, 10)):
        with pytest.raises(ValueError, match="lr_milestones"):
            OptimConfig(lr_milestones=bad)
    with pytest.raises(ValueError, match="lr_decay"):
        OptimConfig(lr_decay=0.0)
