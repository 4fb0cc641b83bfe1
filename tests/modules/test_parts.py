"""The world model's halves as TensorDict modules: composed, they are imagine(); swapped by key."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential

from evf_rl.modules import ContextEncoder, ContextualPredictor, make_world_model

KW = dict(action_dim=4, image_size=16, ngf=4, z_dim=2, context_dim=3, nef=4, encoder_conv_channels=(4, 4, 4, 4),
          encoder_feature_dim=8, encoder_hidden_dim=8, context_mode="mean")


def _batch():
    g = torch.Generator().manual_seed(0)
    return TensorDict({"query": {"pixels": torch.randint(0, 256, (2, 5, 3, 16, 16), dtype=torch.uint8, generator=g),
                                 "action": torch.rand(2, 5, 4, generator=g)},
                       "support": {"pixels": torch.randint(0, 256, (2, 2, 5, 3, 16, 16), dtype=torch.uint8,
                                                           generator=g)}}, [2])


@pytest.mark.parametrize("context_query", [False, True])
def test_encoder_then_predictor_is_imagine(context_query):
    torch.manual_seed(0)
    wm = make_world_model("evf", context_query=context_query, **KW).eval()
    seq = TensorDictSequential(ContextEncoder(wm),
                               ContextualPredictor(wm, num_samples=3, generator=torch.Generator().manual_seed(1)))
    assert seq.in_keys[0] == ("support", "pixels") and ("query", "pred_pixels") in seq.out_keys
    with torch.no_grad():
        composed = seq(_batch())["query", "pred_pixels"]
        direct = wm.imagine(_batch(), num_samples=3, generator=torch.Generator().manual_seed(1))["query", "pred_pixels"]
    assert composed.shape == (2, 3, 4, 3, 16, 16)
    torch.testing.assert_close(composed, direct)


def test_a_module_writing_the_context_key_replaces_the_encoder():
    torch.manual_seed(0)
    wm = make_world_model("evf", **KW).eval()
    fixed = TensorDictModule(lambda px: torch.ones(px.shape[0], 3), in_keys=[("query", "pixels")],
                             out_keys=[("context", "sample")])
    seq = TensorDictSequential(fixed, ContextualPredictor(wm, generator=torch.Generator().manual_seed(1)))
    with torch.no_grad():
        pred = seq(_batch())["query", "pred_pixels"]
        direct = wm.imagine(_batch(), context=torch.ones(2, 3), generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(pred, direct["query", "pred_pixels"])
    with pytest.raises(ValueError, match="no experience encoder"):
        ContextEncoder(make_world_model("savp", **{k: v for k, v in KW.items() if k not in ("context_dim",)}))
