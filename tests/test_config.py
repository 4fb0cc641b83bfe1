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


def test_savp_kwargs_have_no_context():
    kwargs = preset("debug", model="savp").model.world_model_kwargs(action_dim=4)
    assert "context_dim" not in kwargs and kwargs["kind"] == "savp"
    assert preset("debug").model.world_model_kwargs(action_dim=4)["context_dim"] > 0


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
