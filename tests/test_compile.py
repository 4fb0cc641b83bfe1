"""Compiled training (``TrainConfig.compile``): what is compiled, and that its runs are eager runs."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from evf_rl.config import preset
from evf_rl.data import EpisodicDataset
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss
from evf_rl.training import ELBOUpdate, load_checkpoint, load_world_model, train
from evf_rl.training.update import COMPILED_PARTS, compile_world_model


def _tiny_model():
    torch.manual_seed(0)
    return make_world_model("evf", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2, context_dim=2,
                            encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=4, encoder_hidden_dim=4)


def test_compiling_keeps_the_parameter_names_and_the_module():
    model = _tiny_model()
    names = list(model.state_dict())
    predictor = model.predictor
    assert compile_world_model(model) == list(COMPILED_PARTS)
    assert model.predictor is predictor  # compiled in place, not wrapped
    assert list(model.state_dict()) == names
    assert not any("_orig_mod" in k for k in model.state_dict())
    update = ELBOUpdate(SetELBOLoss(_tiny_model()), torch.optim.Adam(model.parameters()), compile=True)
    assert not update.cuda_graphs  # CUDA graphs only for parameters on CUDA
    assert list(update.loss_fn.world_model.state_dict()) == names


def test_compile_needs_a_world_model_with_the_parts():
    with pytest.raises(ValueError, match="none of"):
        compile_world_model(torch.nn.Linear(2, 2))

    class NoModel(torch.nn.Module):
        def set_step(self, step):
            pass

    with pytest.raises(ValueError, match="no world_model"):
        ELBOUpdate(NoModel(), torch.optim.Adam(torch.nn.Linear(2, 2).parameters()), compile=True)


def _debug(steps: int, compile: bool):
    cfg = preset("debug", model="evf")
    cfg.optim.steps, cfg.compile = steps, compile
    cfg.log.checkpoint_every, cfg.log.gif_every, cfg.log.log_every = 2, 0, 1
    return cfg


def _predictions(run, batch) -> torch.Tensor:
    model = load_world_model(run)  # an eager model
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return model.imagine(batch.clone())["query", "pred_pixels"]


@pytest.mark.slow
def test_a_compiled_run_resumes_in_an_eager_process_as_an_eager_run(tiny_dataset, tmp_path):
    """Compiled steps 1-2, then eager steps 3-4 from its checkpoint, against 4 eager steps. The
    weights are compared through what they predict and the losses the steps logged: the conv biases
    in front of an instance norm have a true gradient of 0, so Adam's first steps move them by ±lr
    whatever sign the rounding gives, in an eager run on another machine as much as here."""
    straight = train(_debug(4, False), data=tiny_dataset, out=tmp_path / "eager", progress=False)
    train(_debug(2, True), data=tiny_dataset, out=tmp_path / "compiled", progress=False)
    half = load_checkpoint(tmp_path / "compiled")
    assert half["step"] == 2 and half["config"]["compile"]
    assert list(half["model"]) == list(load_checkpoint(straight.checkpoint)["model"])  # no _orig_mod.
    resumed = train(_debug(4, False), data=tiny_dataset, out=tmp_path / "compiled", resume=True, progress=False)
    assert resumed.steps == 4
    assert resumed.final_metrics["loss"] == pytest.approx(straight.final_metrics["loss"], rel=1e-4)
    cfg = _debug(4, False).data
    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=cfg.clip_length, support_size=cfg.support_size,
                         support_length=cfg.support_length, seed=0, image_size=32)
    batch = ds.sample(2, generator=0)
    torch.testing.assert_close(_predictions(tmp_path / "compiled", batch), _predictions(tmp_path / "eager", batch),
                               rtol=1e-3, atol=1e-4)
