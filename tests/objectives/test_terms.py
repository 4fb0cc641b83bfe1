"""The optional set-ELBO terms: motion weighting, the twin difference, the teacher head."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from evf_rl.modules import make_world_model
from evf_rl.objectives import MotionWeight, PropertyRegression, SetELBOLoss, TwinDifference


class _FixedModel(torch.nn.Module):
    """A stand-in world model that writes fixed outputs: every term is computable by hand."""

    def __init__(self, pred, z_loc, z_scale):
        super().__init__()
        self.context_dim = 0
        self.out = dict(pred=pred, z_loc=z_loc, z_scale=z_scale)
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def observe(self, td, step=None):
        o = self.out
        td["query", "pred_pixels"] = o["pred"] + self.dummy
        td["query", "z_loc"], td["query", "z_scale"] = o["z_loc"], o["z_scale"]
        return td


def _motion_case():
    """One clip of 3 RGB frames of 1x4 pixels. Frame 1: pixel 0 turns on; frame 2: pixel 1 changes by
    0.5 and pixel 2 by 0.01 (below the 0.02 threshold): moving = {(t=1, px 0), (t=2, px 1)}."""
    frames = torch.zeros(1, 3, 3, 1, 4)
    frames[:, 1:, :, :, 0] = 1.0
    frames[:, 2, :, :, 1] = 0.5
    frames[:, 2, :, :, 2] = 0.01
    err = torch.zeros(1, 2, 3, 1, 4)
    err[:, 0, :, :, 0] = 0.1  # only the moving pixels are wrong
    err[:, 1, :, :, 1] = 0.1
    return frames, err


def _fixed(pred):
    return _FixedModel(pred, torch.zeros(pred.shape[0], pred.shape[1], 1), torch.ones(pred.shape[0], pred.shape[1], 1))


@pytest.mark.parametrize("w", [1.0, 3.0])
def test_motion_weight_scales_the_error_of_moving_pixels(w):
    frames, err = _motion_case()
    wm = _fixed(frames[:, 1:] + err)
    td = TensorDict({"query": {"pixels": frames}}, [1])
    plain = SetELBOLoss(wm, beta=0.0)(td)["loss_reconstruction"].item()
    assert plain == pytest.approx(0.1 * 6 / 24)  # 6 wrong values out of 2 frames x 3 channels x 4 pixels
    weighted = SetELBOLoss(wm, beta=0.0, pixel_weight=MotionWeight(w))(td)["loss_reconstruction"].item()
    assert weighted == pytest.approx((1 + w) * plain)  # still a mean over all 24 values
    mask = MotionWeight(w).moving(td, frames)
    assert mask.shape == (1, 2, 1, 1, 4) and mask.flatten().tolist() == [1, 0, 0, 0, 0, 1, 0, 0]
    err2 = err.clone()  # an error on a still pixel is not weighted
    err2[:, 1, :, :, 3] = 0.2
    got = SetELBOLoss(_fixed(frames[:, 1:] + err2), beta=0.0, pixel_weight=MotionWeight(w))(td)
    assert got["loss_reconstruction"].item() == pytest.approx(((1 + w) * 0.6 + 0.6) / 24)
    l2 = SetELBOLoss(wm, beta=0.0, pixel_weight=MotionWeight(w), reconstruction="l2")(td)["loss_reconstruction"]
    assert l2.item() == pytest.approx((1 + w) * 0.01 * 6 / 24)


def test_motion_weight_excludes_pusher_pixels():
    frames, err = _motion_case()
    wm = _fixed(frames[:, 1:] + err)
    pusher = torch.zeros(1, 3, 1, 1, 4, dtype=torch.bool)
    pusher[:, 2, :, :, 1] = True  # the pusher covers pixel 1 at frame 2: its change is the robot's
    pusher[:, 0, :, :, 0] = True  # at frame 0 only: pixel 0's change into frame 1 stays weighted
    td = TensorDict({"query": {"pixels": frames, "pusher_mask": pusher}}, [1])
    w = 3.0
    out = SetELBOLoss(wm, beta=0.0, pixel_weight=MotionWeight(w))(td)["loss_reconstruction"].item()
    assert out == pytest.approx(((1 + w) * 0.3 + 0.3) / 24)
    remapped = SetELBOLoss(wm, beta=0.0, pixel_weight=MotionWeight(w, pusher_mask_key=("query", "robot")))
    assert remapped(td)["loss_reconstruction"].item() == pytest.approx((1 + w) * 0.6 / 24)  # absent: excludes nothing
    td2 = TensorDict({"query": {"pixels": frames, "robot": pusher}}, [1])
    assert remapped(td2)["loss_reconstruction"].item() == pytest.approx(out)
    with pytest.raises(ValueError, match="robot"):
        remapped(TensorDict({"query": {"pixels": frames, "robot": pusher[:, :, :, :, :2]}}, [1]))
    with pytest.raises(ValueError, match="weight"):
        MotionWeight(-1.0)


def test_a_zero_motion_weight_is_exactly_the_plain_loss():
    frames, err = _motion_case()
    wm = _fixed(frames[:, 1:] + err)
    td = TensorDict({"query": {"pixels": frames}}, [1])
    assert torch.equal(SetELBOLoss(wm, pixel_weight=MotionWeight(0.0))(td)["loss_reconstruction"],
                       SetELBOLoss(wm)(td)["loss_reconstruction"])


def test_twin_difference_pays_for_drawing_the_twins_apart():
    # 4 clips of 2 frames (1 predicted) of 1x1x1 "images": twins (0, 2) and (1, 3); targets 0, 0.5, 0.4, 0.1
    target = torch.tensor([0.0, 0.5, 0.4, 0.1]).reshape(4, 1, 1, 1, 1)
    frames = torch.cat([torch.zeros(4, 1, 1, 1, 1), target], dim=1)
    td = TensorDict({"query": {"pixels": frames}, "twin_index": torch.tensor([2, 3, 0, 1])}, [4])
    hedge = torch.tensor([0.2, 0.3, 0.2, 0.3]).reshape(4, 1, 1, 1, 1)  # each pair's average: no difference drawn
    loss = SetELBOLoss(_fixed(hedge), beta=0.0, terms=[TwinDifference(2.0)])
    assert loss(td)["loss_twin"].item() == pytest.approx(2.0 * 0.4)  # |0 - (0 - 0.4)| = |0 - (0.5 - 0.1)| = 0.4
    assert "loss_twin" in loss.out_keys and "twin_index" in loss.in_keys
    shifted = SetELBOLoss(_fixed(target + 0.1), beta=0.0, terms=[TwinDifference(2.0)])  # the difference drawn exactly
    assert shifted(td)["loss_twin"].item() == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="must pair"):  # half a paired batch (a micro-batch)
        SetELBOLoss(_fixed(hedge[:2]), terms=[TwinDifference(1.0)])(td[:2])
    with pytest.raises(ValueError, match="pair_twins=True"):
        loss(td.exclude("twin_index"))
    with pytest.raises(ValueError, match="weight must be > 0"):
        TwinDifference(0.0)


def test_property_regression_regresses_the_true_properties_in_the_image_frame():
    torch.manual_seed(0)
    wm = make_world_model("evf", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2, context_dim=3,
                          encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=8, encoder_hidden_dim=8)
    g = torch.Generator().manual_seed(0)
    td = TensorDict({"query": {"pixels": torch.rand(2, 4, 3, 16, 16, generator=g), "action": torch.rand(2, 4, 4, generator=g),
                               "object_pose": torch.rand(2, 4, 3, generator=g) * 3},
                     "support": {"pixels": torch.rand(2, 2, 3, 3, 16, 16, generator=g)},
                     "object_properties": torch.rand(2, 4, generator=g), "dataset_size": torch.full((2,), 10.0)}, [2])
    term = PropertyRegression(3, 4, weight=0.5)
    oracle = make_world_model("oracle", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2, context_dim=4)
    torch.testing.assert_close(term.target(td), oracle.oracle_context(td))  # the oracle's frame
    loss = SetELBOLoss(wm, terms=[term])
    assert "object_properties" in loss.in_keys and ("query", "object_pose") in loss.in_keys
    torch.manual_seed(1)
    out = loss(td)
    torch.manual_seed(1)
    loc = wm.observe(td.copy())["context", "loc"]
    expected = (term.head(loc) - term.target(td)).pow(2).mean()
    torch.testing.assert_close(out["loss_property"], 0.5 * expected)
    torch.testing.assert_close(out["property_mse"], expected)
    out["loss_property"].backward()
    assert wm.experience_encoder.loc.weight.grad.abs().sum() > 0  # the teacher signal reaches E
    assert term.head.weight.grad.abs().sum() > 0
    assert "loss_property" not in SetELBOLoss(wm)(td).keys()  # off unless plugged in
    with pytest.raises(ValueError, match="frame"):
        PropertyRegression(3, 1, frame="image")
