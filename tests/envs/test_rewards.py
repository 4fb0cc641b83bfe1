"""The planner's objectives: the paper's masked pixel L2 and the image-moment distance."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from evf_rl.envs.rewards import REWARDS, masked_l2_reward, object_moments_reward, resolve_reward
from evf_rl.envs.scene import VIEW_SIZE
from evf_rl.envs.video_model_env import VideoModelEnv
from evf_rl.testing.toy import ToyVideoWorldModel

S = 32
PX = VIEW_SIZE / S
TABLE = 0.5
NO_PUSHER = torch.zeros(1, S, S, dtype=torch.bool)


def _box(row: int, col: int, height: int, width: int, ink: float = 0.4) -> torch.Tensor:
    """A table frame with a box of ``height x width`` pixels whose top-left pixel is ``(row, col)``."""
    frame = torch.full((3, S, S), TABLE)
    frame[:, row:row + height, col:col + width] = TABLE + ink
    return frame


def test_the_moment_distance_is_the_centroid_offset_squared_in_metres():
    goal = _box(10, 10, 6, 6)
    for drow, dcol in ((0, 3), (4, 0), (2, -5)):
        got = -object_moments_reward(_box(10 + drow, 10 + dcol, 6, 6), goal, NO_PUSHER).item()
        assert got == pytest.approx((drow**2 + dcol**2) * PX**2, rel=1e-5)
    assert object_moments_reward(goal, goal, NO_PUSHER).item() == 0.0


def test_a_quarter_turn_of_an_elongated_object_counts_as_the_orientation_term():
    goal, turned = _box(12, 8, 4, 16), _box(6, 14, 16, 4)  # the same centroid, turned by 90 degrees
    # covariance of an L x W box of pixels: (L^2 - 1) / 12 px^2 along L; a = [(Sxx - Syy) / 2, Sxy]
    sxx, syy = (16**2 - 1) / 12 * PX**2, (4**2 - 1) / 12 * PX**2
    want = (sxx - syy) ** 2 / (sxx + syy)  # a flips sign: |a_turned - a_goal|^2 = (sxx - syy)^2
    assert -object_moments_reward(turned, goal, NO_PUSHER).item() == pytest.approx(want, rel=1e-4)
    # a round object has no orientation: turning it costs nothing
    assert object_moments_reward(_box(10, 10, 6, 6), _box(10, 10, 6, 6), NO_PUSHER).item() == 0.0


def test_a_fainter_object_lowers_the_pixel_cost_but_not_the_moment_cost():
    goal = _box(4, 4, 6, 6)
    far, far_faint = _box(20, 20, 6, 6), _box(20, 20, 6, 6, ink=0.15)
    # the paper's cost prefers the faint drawing of the same, non-overlapping pose ...
    assert masked_l2_reward(far_faint, goal, NO_PUSHER).item() > masked_l2_reward(far, goal, NO_PUSHER).item()
    # ... the moment cost does not: it is the same
    assert object_moments_reward(far_faint, goal, NO_PUSHER).item() == pytest.approx(
        object_moments_reward(far, goal, NO_PUSHER).item(), rel=1e-5)
    # and it still ranks poses by distance, faint or not
    near_faint = _box(8, 8, 6, 6, ink=0.15)
    assert object_moments_reward(near_faint, goal, NO_PUSHER).item() > object_moments_reward(far, goal,
                                                                                             NO_PUSHER).item()


def test_the_pusher_and_faint_noise_do_not_count_and_a_vanished_object_scores_worst():
    goal, pred = _box(10, 10, 6, 6), _box(10, 13, 6, 6)
    want = object_moments_reward(pred, goal, NO_PUSHER).item()
    with_pusher = pred.clone()
    with_pusher[:, 26:30, 2:6] = 0.1  # the pusher, far from the object
    pusher = torch.zeros(1, S, S, dtype=torch.bool)
    pusher[:, 27:29, 3:5] = True  # its mask; the drawn disc's rim is covered by the 1 px margin
    assert object_moments_reward(with_pusher, goal, pusher).item() == pytest.approx(want, rel=1e-5)
    noisy = pred + 0.03 * torch.rand(3, S, S, generator=torch.Generator().manual_seed(0))  # below the floor
    assert object_moments_reward(noisy, goal, NO_PUSHER).item() == pytest.approx(want, rel=0.05)
    empty = torch.full((3, S, S), TABLE)
    assert object_moments_reward(empty, goal, NO_PUSHER).item() == pytest.approx(-VIEW_SIZE**2)
    # batched: one reward per frame
    batch = object_moments_reward(torch.stack([pred, empty]), goal.expand(2, 3, S, S), NO_PUSHER.expand(2, 1, S, S))
    assert batch.shape == (2, 1) and batch[0].item() == pytest.approx(want, rel=1e-5)
    with pytest.raises(ValueError, match=r"\[\.\.\., 3, H, W\]"):
        object_moments_reward(pred[:1], goal[:1], NO_PUSHER)


def test_rewards_resolve_by_name_or_callable_and_the_env_scores_with_the_one_given():
    assert resolve_reward("pixel") is masked_l2_reward and resolve_reward("moments") is object_moments_reward
    assert set(REWARDS) == {"pixel", "moments"}
    with pytest.raises(ValueError, match="'l1'.*moments"):
        resolve_reward("l1")
    calls = []

    def custom(pred, goal, pusher_mask, goal_mask=None):
        calls.append(pred.shape)
        return -pred.mean((-3, -2, -1))[..., None]

    wm = ToyVideoWorldModel(image_size=16, context_dim=3, hidden=4)
    start = TensorDict({"context_pixels": torch.rand(2, 3, 16, 16), "context_action": torch.zeros(2, 4),
                        "context": torch.zeros(3), "goal_pixels": torch.rand(3, 16, 16)}, [])
    rewards = {}
    for reward in ("pixel", "moments", custom):
        env = VideoModelEnv(wm, reward=reward)
        td = env.reset(start.clone())
        td["action"] = torch.tensor([0.5, 0.0])
        out = env.step(td)["next"]
        rewards[reward if isinstance(reward, str) else "custom"] = out["reward"].item()
        frame = out["pixels"]
        fn = resolve_reward(reward)
        assert fn is env.cfg["reward_fn"]
    assert calls and rewards["custom"] == pytest.approx(-frame.mean().item())
    assert not math.isclose(rewards["pixel"], rewards["moments"])
    with pytest.raises(ValueError, match="unknown planner cost"):
        VideoModelEnv(wm, reward="nope")
