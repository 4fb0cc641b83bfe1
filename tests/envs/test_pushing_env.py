"""PushingEnv: TorchRL specs, resets to an object and pose, one push per step, goal images."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from evf_rl.envs.objects import catalogue
from evf_rl.envs.pushing import FRAMES_PER_PUSH, VIEW_SIZE, push_actions
from evf_rl.envs.pushing_env import PushingEnv
from evf_rl.envs.video_model_env import masked_l2_reward


@pytest.fixture(scope="module")
def env():
    e = PushingEnv(image_size=32, seed=0)
    yield e
    e.close()


def test_default_env_passes_check_env_specs():
    e = PushingEnv()
    assert e.object_id == catalogue().split("seen")[0]
    check_env_specs(e)
    td = e.reset()
    assert td["pixels"].shape == (3, 64, 64) and td["pixels"].dtype == torch.uint8
    e.close()


def test_every_key_is_an_argument():
    e = PushingEnv(image_size=16, seed=0, pixels_key="image", object_pose_key=("state", "pose"),
                   pusher_mask_key="mask", push_key="clip", init_pose_key="start", action_key="push_action",
                   reward_key="r")
    check_env_specs(e)
    td = e.reset(TensorDict({"start": torch.tensor([0.01, 0.0, 0.2])}, []))
    torch.testing.assert_close(td["state", "pose"], torch.tensor([0.01, 0.0, 0.2]), atol=1e-5, rtol=0)
    out = e.step(td.set("push_action", torch.tensor([0.0, 0.0])))["next"]
    assert out["clip", "image"].shape == (FRAMES_PER_PUSH, 3, 16, 16) and out["clip", "push_action"].shape[-1] == 4
    assert torch.equal(out["clip", "state", "pose"][-1], out["state", "pose"]) and "r" in out.keys()
    assert "pixels" not in out.keys() and out["mask"].shape == (1, 16, 16)
    e.close()


def test_reset_to_object_and_pose_then_push(env):
    pose = torch.tensor([0.02, -0.01, 0.5])
    td = env.reset(TensorDict({"object_id": torch.tensor(7), "init_object_pose": pose}, []))
    assert td["object_id"].item() == 7 and env.object_spec == catalogue().objects[7]
    torch.testing.assert_close(td["object_pose"], pose, atol=1e-5, rtol=0)
    direction = math.pi  # push toward -x, through the centre
    start = env.push_start(direction, 0.0)
    assert start[0] > pose[0]  # starts on the +x side
    out = env.step(td.set("action", torch.tensor([direction / math.pi, 0.0])))["next"]
    push = out["push"]
    assert push["pixels"].shape == (FRAMES_PER_PUSH, 3, 32, 32)
    assert torch.equal(push["pixels"][-1], out["pixels"])
    np.testing.assert_allclose(push["action"][:-1].numpy(), push_actions(start, direction), atol=1e-6)
    moved = out["object_pose"][:2] - pose[:2]
    assert moved[0] < -0.01 and abs(moved[1]) < abs(moved[0])  # moved along the push
    assert torch.equal(push["object_pose"][-1], out["object_pose"])
    # the pusher mask covers the pusher position (row 0 is +y, column 0 is -x)
    x, y = out["pusher_pos"].tolist()
    r, c = int((0.5 - y / VIEW_SIZE) * 32), int((x / VIEW_SIZE + 0.5) * 32)
    assert out["pusher_mask"][0, r, c]
    # reward: the masked pixel L2 to the goal image (default goal: the view centre); distance beside it
    expected = masked_l2_reward(out["pixels"].float() / 255, out["goal_pixels"].float() / 255, out["pusher_mask"])
    assert out["reward"].item() == pytest.approx(expected.item(), abs=1e-7) and out["reward"].item() < 0
    assert out["goal_distance"].item() == pytest.approx(1e3 * float(out["object_pose"][:2].norm()), abs=1e-3)


def test_render_goal_is_the_frame_without_pusher(env):
    env.reset(TensorDict({"object_id": torch.tensor(3)}, []))
    pose = (0.03, 0.01, -0.7)
    env.set_object_pose(pose)
    goal = env.render_goal(pose)
    frame = env.reset(TensorDict({"init_object_pose": torch.tensor(pose)}, []))["pixels"]
    diff = (goal != frame).any(0)
    assert diff.any()  # the pusher is visible in the frame, not in the goal
    assert not (diff & ~env.reset(TensorDict({"init_object_pose": torch.tensor(pose)}, []))["pusher_mask"][0]).any()


def test_rollouts_are_reproducible():
    actions = torch.tensor([[0.1, 0.2], [0.8, -0.5], [-0.5, 0.0]])
    runs = []
    for _ in range(2):
        e = PushingEnv(object_id=12, image_size=16, seed=3)
        td = e.reset()
        frames = []
        for a in actions:
            td = e.step(td.set("action", a))["next"]
            frames.append(td["pixels"])
        runs.append(torch.stack(frames))
        e.close()
    assert torch.equal(runs[0], runs[1])


def test_an_episode_does_not_depend_on_the_pushes_before_its_reset():
    """Methods share one env in `evf-rl plan`: each episode must play as in a fresh env (the contact
    solver's warm start once carried over, moving this episode's pose by ~0.1 rad)."""
    start = TensorDict({"init_object_pose": torch.tensor([-0.0237, 0.0234, 0.9]),
                        "goal_pose": torch.tensor([0.05, 0.0, 0.0])}, [])
    pushes = torch.tensor([[0.6, -0.2], [-0.9, 0.5], [0.2, 0.9]])

    def episode(e):
        td = e.reset(start.clone())
        for a in pushes:
            td = e.step(td.set("action", a))["next"]
        return td["object_pose"]

    fresh, used = PushingEnv(object_id=52, image_size=16, seed=0), PushingEnv(object_id=52, image_size=16, seed=0)
    td = used.reset(TensorDict({"init_object_pose": torch.tensor([0.02, -0.01, 0.5])}, []))
    for a in torch.tensor([[0.3, 0.4], [-0.6, -0.8]]):  # another episode's pushes first
        td = used.step(td.set("action", a))["next"]
    assert float(abs(used._physics.data.qacc_warmstart).max()) > 0
    assert torch.equal(episode(fresh), episode(used))
    fresh.close(), used.close()


def test_goal_through_the_reset_tensordict(env):
    goal = torch.tensor([0.04, -0.02, 0.3])
    td = env.reset(TensorDict({"init_object_pose": torch.tensor([0.0, 0.0, 0.0]), "goal_pose": goal}, []))
    torch.testing.assert_close(td["goal_pixels"], env.render_goal(goal.numpy()))
    assert td["goal_distance"].item() == pytest.approx(1e3 * float(goal[:2].norm()), abs=1e-3)
    np.testing.assert_allclose(env.goal_pose, goal.numpy(), atol=1e-6)
    # the object at the goal pose scores the best reward (0 outside the pusher)
    td = env.reset(TensorDict({"init_object_pose": goal, "goal_pose": goal}, []))
    out = env.step(td.set("action", torch.tensor([0.0, 0.0])))["next"]
    assert out["reward"].item() < 0  # pushed away from it


def test_random_goals_at_the_given_radius_differ_between_resets():
    e = PushingEnv(image_size=16, seed=0, goal_radius=0.09)
    goals = []
    for _ in range(3):
        td = e.reset()
        goals.append(e.goal_pose)
        assert td["goal_distance"].item() == pytest.approx(90.0, abs=0.5)
    assert not np.allclose(goals[0], goals[1])
    with pytest.raises(ValueError, match="goal_radius"):
        PushingEnv(image_size=16, goal_radius=-1.0)
    e.close()


@pytest.mark.parametrize("bad", [[float("nan"), 0.0], [0.0, float("inf")], [0.1]])
def test_non_finite_or_misshapen_actions_are_refused(env, bad):
    td = env.reset()
    with pytest.raises(ValueError, match="push action"):
        env.step(td.set("action", torch.tensor(bad)))


def test_out_of_range_actions_are_clipped():
    runs = []
    for a in ([1.0, 1.0], [3.0, 7.0]):
        e = PushingEnv(object_id=5, image_size=16, seed=1)
        td = e.reset()
        runs.append(e.step(td.set("action", torch.tensor(a)))["next", "pixels"])
        e.close()
    assert torch.equal(runs[0], runs[1])
