"""The world model's parts as TensorDict modules: composed, they are imagine(); each follows the
exploration type; swapped by key."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from evf_rl.modules import ContextualPredictor, GeneratorStep, Posterior, Prior, make_world_model

KW = dict(action_dim=4, image_size=16, ngf=4, z_dim=2, context_dim=3, nef=4, encoder_conv_channels=(4, 4, 4, 4),
          encoder_feature_dim=8, encoder_hidden_dim=8, context_mode="mean")


def _batch():
    g = torch.Generator().manual_seed(0)
    return TensorDict({"query": {"pixels": torch.randint(0, 256, (2, 5, 3, 16, 16), dtype=torch.uint8, generator=g),
                                 "action": torch.rand(2, 5, 4, generator=g)},
                       "support": {"pixels": torch.randint(0, 256, (2, 2, 5, 3, 16, 16), dtype=torch.uint8,
                                                           generator=g)}}, [2])


@pytest.mark.parametrize("context_query", [False, True])
def test_context_source_then_predictor_is_imagine(context_query):
    torch.manual_seed(0)
    wm = make_world_model("evf", context_query=context_query, **KW).eval()
    seq = TensorDictSequential(wm.context_source,
                               ContextualPredictor(wm, num_samples=3, generator=torch.Generator().manual_seed(1)))
    assert seq.in_keys[0] == ("support", "pixels") and ("query", "pred_pixels") in seq.out_keys
    with torch.no_grad():
        composed = seq(_batch())["query", "pred_pixels"]
        direct = wm.imagine(_batch(), num_samples=3, generator=torch.Generator().manual_seed(1))["query", "pred_pixels"]
    assert composed.shape == (2, 3, 4, 3, 16, 16)
    torch.testing.assert_close(composed, direct)


def test_a_module_writing_the_context_key_replaces_the_context_source():
    torch.manual_seed(0)
    wm = make_world_model("evf", **KW).eval()
    fixed = TensorDictModule(lambda px: torch.ones(px.shape[0], 3), in_keys=[("query", "pixels")],
                             out_keys=[("context", "sample")])
    seq = TensorDictSequential(fixed, ContextualPredictor(wm, generator=torch.Generator().manual_seed(1)))
    with torch.no_grad():
        pred = seq(_batch())["query", "pred_pixels"]
        direct = wm.imagine(_batch(), context=torch.ones(2, 3), generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(pred, direct["query", "pred_pixels"])
    savp = make_world_model("savp", **{k: v for k, v in KW.items() if k not in ("context_dim", "context_mode")})
    assert savp.context_source is None
    with pytest.raises(ValueError, match="SAVP"):
        ContextualPredictor(savp)


def test_posterior_and_prior_sample_only_under_exploration():
    wm = make_world_model("evf", **KW)
    td = TensorDict({"prev_pixels": torch.rand(3, 3, 16, 16), "pixels": torch.rand(3, 3, 16, 16),
                     ("context", "sample"): torch.randn(3, 3)}, [3])
    post = wm.posterior
    assert isinstance(post, Posterior) and post.in_keys == ["prev_pixels", "pixels", ("context", "sample")]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = post(td.clone())
        torch.testing.assert_close(out["z"], out["z_loc"])
        assert not Prior(2)(td.clone())["z"].any()  # the prior's mean
    with set_exploration_type(ExplorationType.RANDOM):
        out = post(td.clone())
        assert not torch.allclose(out["z"], out["z_loc"])
        assert Prior(2)(td.clone())["z"].std() > 0
    loc, scale = wm.posterior_z(td["prev_pixels"], td["pixels"], td["context", "sample"])
    torch.testing.assert_close(loc, out["z_loc"])


def test_generator_step_is_the_predictor_step_and_carries_its_state():
    wm = make_world_model("evf", **KW)
    step = wm.generator
    assert isinstance(step, GeneratorStep)
    g = torch.Generator().manual_seed(0)
    td = TensorDict({"pixels": torch.rand(2, 3, 16, 16, generator=g), "first_pixels": torch.rand(2, 3, 16, 16, generator=g),
                     "action": torch.rand(2, 4, generator=g), "z": torch.randn(2, 2, generator=g),
                     ("context", "sample"): torch.randn(2, 3, generator=g)}, [2])
    out = step(td.clone())
    state0 = wm.predictor.initial_state(2)
    expected, state = wm.predictor.step(td["pixels"], td["first_pixels"], td["action"], td["z"],
                                        td["context", "sample"], state0)
    torch.testing.assert_close(out["next_pixels"], expected)
    assert set(out["predictor_state"].keys()) == set(wm.state_shapes())
    again = step(out.clone())  # the second step reads the state the first wrote
    expected2, _ = wm.predictor.step(td["pixels"], td["first_pixels"], td["action"], td["z"],
                                     td["context", "sample"], state)
    torch.testing.assert_close(again["next_pixels"], expected2)
    assert ("predictor_state", "convlstm0_h") in step.out_keys
