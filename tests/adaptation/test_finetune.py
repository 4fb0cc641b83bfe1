"""SAVP-F finetuning: lowers the support ELBO, leaves the input model alone, is reproducible, fails clearly."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from evf_rl.adaptation import finetune, support_as_queries
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss

S, T, M, A = 16, 3, 2, 4


def _savp(seed=0):
    torch.manual_seed(seed)
    return make_world_model("savp", action_dim=A, image_size=S, ngf=4, nef=4, z_dim=2)


def _support(seed=0, m=M):
    g = torch.Generator().manual_seed(seed)
    # A bright square sliding right by one pixel per frame: learnable structure, not noise.
    pixels = torch.zeros(m, T, 3, S, S, dtype=torch.uint8)
    for i in range(m):
        r = int(torch.randint(2, 10, (1,), generator=g))
        for t in range(T):
            pixels[i, t, :, r : r + 4, 3 + i + t : 7 + i + t] = 200
    action = torch.zeros(m, T, A)
    action[..., 2] = 1.0
    return TensorDict({"pixels": pixels, "action": action}, batch_size=[m])


def _elbo(model, support, seed=123):
    loss = SetELBOLoss(model)
    with torch.no_grad(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)  # the same z noise for every model compared
        out = loss(support_as_queries(support, model))
    return float(sum(v for k, v in out.items() if k.startswith("loss_")))


def _state(model):
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def test_finetune_lowers_support_elbo_and_leaves_the_model_untouched():
    model, support = _savp(), _support()
    before = _state(model)
    adapted = finetune(model, support, steps=4, lr=1e-2, generator=torch.Generator().manual_seed(0))
    assert adapted is not model and not adapted.training
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), f"finetune modified the input model's {k}"
    assert all(p.grad is None for p in model.parameters())
    assert _elbo(adapted, support) < 0.7 * _elbo(model, support)
    changed = [k for k, v in adapted.state_dict().items() if not torch.equal(v, before[k])]
    assert len(changed) > len(before) // 2  # the whole generator is finetuned, not a few tensors


def test_finetune_is_deterministic_under_a_generator_and_keeps_the_global_rng():
    model, support = _savp(), _support(m=3)
    rng = torch.get_rng_state()
    runs = [finetune(model, support, steps=2, lr=1e-2, batch_size=1, generator=torch.Generator().manual_seed(s))
            for s in (7, 7, 8)]
    assert torch.equal(torch.get_rng_state(), rng)
    a, b, c = (dict(r.named_parameters()) for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_finetune_adapts_an_evf_model_through_its_context():
    torch.manual_seed(0)
    model = make_world_model("evf", action_dim=A, image_size=S, ngf=4, nef=4, z_dim=2, context_dim=2,
                             encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=4, encoder_hidden_dim=4)
    adapted = finetune(model, _support(), steps=1, lr=1e-2, generator=torch.Generator().manual_seed(0))
    enc, enc0 = dict(adapted.experience_encoder.named_parameters()), dict(model.experience_encoder.named_parameters())
    assert any(not torch.equal(enc[k], enc0[k]) for k in enc), "the experience encoder was not finetuned"


def test_support_as_queries_gives_every_item_the_whole_set_for_evf():
    model = make_world_model("evf", action_dim=A, image_size=S, ngf=4, nef=4, z_dim=2, context_dim=2,
                             encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=4, encoder_hidden_dim=4)
    support = _support(m=3)
    td = support_as_queries(support, model, dataset_size=7)
    assert td["support", "pixels"].shape == (3, 3, T, 3, S, S)
    assert torch.equal(td["support", "pixels"][2], support["pixels"])
    assert torch.equal(td["query", "pixels"], support["pixels"])
    assert td["dataset_size"].tolist() == [7.0, 7.0, 7.0]


def test_finetune_errors_name_the_problem():
    model, support = _savp(), _support()
    with pytest.raises(ValueError, match="needs their actions.*with_actions=True"):
        finetune(model, support.exclude("action"), steps=1)
    with pytest.raises(ValueError, match=r"batch size \[M\]"):
        finetune(model, support[None].expand(2, M), steps=1)  # a whole batch["support"], not one item's
    with pytest.raises(ValueError, match=r"'pixels'.*\[M, T>=2, 3, 16, 16\].*got shape \[2, 3, 3, 8, 8\]"):
        finetune(model, TensorDict({"pixels": torch.zeros(M, T, 3, 8, 8, dtype=torch.uint8),
                                    "action": support["action"]}, [M]), steps=1)
    with pytest.raises(ValueError, match=r"'action'.*expected shape \[2, 3, 4\].*got shape \[2, 3, 2\]"):
        finetune(model, TensorDict({"pixels": support["pixels"], "action": torch.zeros(M, T, 2)}, [M]), steps=1)
    with pytest.raises(ValueError, match=r"batch_size must be in \[1, 2\]"):
        finetune(model, support, steps=1, batch_size=3)
    with pytest.raises(ValueError, match="beta given both"):
        finetune(model, support, steps=1, beta=1e-3, loss_kwargs={"beta": 1e-2})
    with pytest.raises(TypeError, match="TensorDict"):
        finetune(model, {"pixels": support["pixels"]}, steps=1)


def test_finetune_stops_on_a_non_finite_loss():
    from evf_rl.training import NonFiniteLossError

    support = _support()
    support["pixels"] = support["pixels"].float().div(255).index_fill_(0, torch.tensor([0]), float("nan"))
    with pytest.raises(NonFiniteLossError, match="step 0"):
        finetune(_savp(), support, steps=2)
