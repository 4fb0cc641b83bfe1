"""VideoModelEnv: specs, recurrent state, reset warm-up, push expansion and the masked-L2 reward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from evf_rl.envs.pushing import VIEW_SIZE, push_actions, pusher_mask_from_xy
from evf_rl.testing.toy import ToyVideoWorldModel
from evf_rl.envs.video_model_env import VideoModelEnv, masked_l2_reward, push_frame_actions
from evf_rl.modules.planners import VisualCEMPlanner

S = 16


def _reset_td(context_dim: int, *, tc: int = 2, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(
        {
            "context_pixels": (torch.rand(tc, 3, S, S, generator=g) * 255).to(torch.uint8),
            "context_action": torch.rand(tc, 4, generator=g) * 2 - 1,
            "goal_pixels": torch.rand(3, S, S, generator=g),
        }
    )
    if context_dim:
        td["context"] = torch.randn(context_dim, generator=g)
    return td


@pytest.mark.parametrize("context_dim", [3, 0], ids=["evf", "savp"])
@pytest.mark.parametrize("action_mode", ["push", "frame"])
def test_check_env_specs_toy(context_dim, action_mode):
    env = VideoModelEnv(ToyVideoWorldModel(image_size=S, context_dim=context_dim, hidden=4), action_mode=action_mode)
    check_env_specs(env)
    assert ("context" in env.observation_spec.keys()) == (context_dim > 0)
    assert env.action_spec.shape == ((2,) if action_mode == "push" else (4,))
    # every recurrent tensor of the predictor is in the observation spec (else it would be frozen)
    for name in env.wm.predictor.state_shapes():
        assert ("predictor_state", name) in env.observation_spec.keys(True, True)


@pytest.mark.parametrize("kind", ["evf", "savp"])
def test_real_world_model(kind):
    from evf_rl.modules import make_world_model

    wm = make_world_model(kind, action_dim=4, image_size=S, ngf=4, nef=4, encoder_conv_channels=(4, 4, 4, 4),
                          encoder_feature_dim=8, encoder_hidden_dim=8)  # fmt: skip
    env = VideoModelEnv(wm)
    check_env_specs(env)
    raw = _reset_td(0)
    if kind == "evf":
        raw["support_pixels"] = torch.rand(2, 3, 3, S, S)
    td = env.reset(raw)
    if kind == "evf":  # the context is the experience encoder's mean over the support videos
        with torch.no_grad():
            expected = wm.encode_context(raw["support_pixels"][None])[0][0]
        torch.testing.assert_close(td["context"], expected)
    else:
        assert "context" not in td.keys()
    planner = VisualCEMPlanner(env, planning_horizon=1, optim_steps=1, num_candidates=4, top_k=2, seed=0)
    out = planner(td)
    assert out["action"].shape == (2,) and out["action"].abs().max() <= 1.0
    assert torch.isfinite(planner.last_return)


def test_recurrent_state_evolves_and_context_constant():
    env = VideoModelEnv(ToyVideoWorldModel(image_size=S, context_dim=3, hidden=4), action_mode="frame")
    td = env.reset(_reset_td(3))
    td["action"] = torch.tensor([0.1, 0.2, 1.0, 0.0])
    rollout = env.rollout(3, policy=lambda t: t.set("action", torch.tensor([0.1, 0.2, 1.0, 0.0])),
                          tensordict=td, auto_reset=False, trust_policy=True)  # fmt: skip
    h = rollout["next", "predictor_state", "c"]
    assert not torch.equal(h[0], td["predictor_state", "c"]) and not torch.equal(h[1], h[0])
    assert not torch.equal(rollout["next", "pixels"][1], rollout["next", "pixels"][0])
    torch.testing.assert_close(rollout["next", "context"], td["context"].expand(3, 3))
    torch.testing.assert_close(rollout["next", "goal_pixels"][-1], td["goal_pixels"])


def test_reset_warm_up_teacher_forcing():
    wm = ToyVideoWorldModel(image_size=S, context_dim=3, hidden=4)
    env = VideoModelEnv(wm)
    raw = _reset_td(3, tc=3)
    td = env.reset(raw)
    frames = raw["context_pixels"].float()[None] / 255
    actions, ctx = raw["context_action"][None], raw["context"][None]
    state = wm.predictor.initial_state(1, device="cpu", dtype=torch.float32)
    with torch.no_grad():
        for t in range(2):
            z, _ = wm.posterior_z(frames[:, t], frames[:, t + 1], ctx)
            _, state = wm.predictor.step(frames[:, t], frames[:, 0], actions[:, t], z, ctx, state)
    for k, v in state.items():
        torch.testing.assert_close(td["predictor_state", k], v[0])
    torch.testing.assert_close(td["pixels"], frames[0, -1])
    torch.testing.assert_close(td["first_pixels"], frames[0, 0])
    # the context can come from support videos; an EVF model without any context is an error
    raw2 = raw.exclude("context")
    raw2["support_pixels"] = torch.rand(2, 3, 3, S, S)
    torch.testing.assert_close(env.reset(raw2)["context"], wm.encode_context(raw2["support_pixels"][None])[0][0])
    with pytest.raises(KeyError, match="context"):
        env.reset(raw.exclude("context"))


def test_reward_is_minus_masked_l2():
    # residual_scale=0: the imagined frame is the current frame, so the reward is known exactly
    env = VideoModelEnv(ToyVideoWorldModel(image_size=S, context_dim=0, hidden=4, residual_scale=0.0),
                        action_mode="frame")  # fmt: skip
    td = env.reset(_reset_td(0))
    frame = td["pixels"].clone()
    xy = torch.tensor([0.03, -0.06])  # the pusher's position in the next frame
    mask = pusher_mask_from_xy(xy, S)  # [1, S, S]
    assert 0 < mask.sum() < S * S
    goal = torch.where(mask, 1.0 - frame, frame)  # differs from the prediction only under the pusher
    td["goal_pixels"] = goal
    td["action"] = torch.cat([xy / (VIEW_SIZE / 2), torch.tensor([1.0, 0.0])])
    reward = env.step(td)["next", "reward"]
    torch.testing.assert_close(reward, torch.zeros(1), atol=1e-7, rtol=0)
    # one pixel off outside the mask: -delta² / (C H W)
    r, c = torch.nonzero(~mask[0])[0].tolist()
    goal2 = goal.clone()
    goal2[1, r, c] = frame[1, r, c] + 0.5
    td["goal_pixels"] = goal2
    reward = env.step(td)["next", "reward"]
    torch.testing.assert_close(reward, torch.tensor([-(0.5**2) / (3 * S * S)]), atol=1e-6, rtol=0)
    # the pusher elsewhere: the differences under the old mask count again
    td["goal_pixels"] = goal
    td["action"] = torch.tensor([-0.8, 0.8, 0.0, 0.0])
    expected = masked_l2_reward(frame, goal, pusher_mask_from_xy(torch.tensor([-0.12, 0.12]), S))
    reward = env.step(td)["next", "reward"]
    torch.testing.assert_close(reward, expected)
    assert reward.item() < -1e-3


def test_push_mode_expands_to_the_data_push_actions():
    env = VideoModelEnv(ToyVideoWorldModel(image_size=S, context_dim=0, hidden=4))
    td = env.reset(_reset_td(0))
    td["push_centre"] = torch.tensor([0.02, -0.01])
    td["action"] = torch.tensor([0.5, 0.2])  # direction pi/2 (+y), offset 0.2 * max_offset to the left
    per_frame = env.per_frame_actions(td)
    assert per_frame.shape == (12, 4)
    direction, offset = math.pi / 2, 0.2 * env.cfg["max_offset"]
    start = np.array([0.02 - offset, -0.01 - 0.07])
    torch.testing.assert_close(per_frame[0], torch.tensor([*(start / (VIEW_SIZE / 2)), 0.0, 0.0]).float())
    torch.testing.assert_close(per_frame[1:], torch.from_numpy(push_actions(start, direction)), atol=1e-6, rtol=0)
    torch.testing.assert_close(
        push_frame_actions(torch.from_numpy(start[None]).float(), torch.tensor([direction]))[0, 1:],
        torch.from_numpy(push_actions(start, direction)),
        atol=1e-6,
        rtol=0,
    )
    # one env step imagines the whole push: a different push gives a different frame
    a = env.step(td.clone())["next", "pixels"]
    td["action"] = torch.tensor([-0.5, 0.0])
    b = env.step(td.clone())["next", "pixels"]
    assert not torch.allclose(a, b)


def test_planner_objective_matches_env_rollout():
    env = VideoModelEnv(ToyVideoWorldModel(image_size=S, context_dim=3, hidden=4))
    td = env.reset(_reset_td(3))
    planner = VisualCEMPlanner(env, planning_horizon=2, optim_steps=2, num_candidates=16, top_k=4, seed=0)
    action = planner(td)["action"]
    assert action.shape == (2,) and planner.last_plan.shape == (2, 2)
    imagined = planner.imagine(td)
    plan = iter(planner.last_plan)
    ref = env.rollout(2, policy=lambda t: t.set("action", next(plan)), tensordict=td.clone(), auto_reset=False,
                      trust_policy=True)  # fmt: skip
    torch.testing.assert_close(imagined["next", "reward"], ref["next", "reward"])
    torch.testing.assert_close(imagined["next", "pixels"], ref["next", "pixels"])
    # the same scores as the batched search: evaluating the plan as one candidate
    objective = planner._objective(td.unsqueeze(-1).expand(1))
    torch.testing.assert_close(objective(planner.last_plan[None]), ref["next", "reward"].sum()[None])


def test_physics_push_start_fn_falls_back_to_circle():
    from evf_rl.envs.video_model_env import circle_push_start, physics_push_start_fn

    class _Physics:  # ray casts hit only for pushes along +x
        def push_start(self, direction, offset=0.0):
            return np.array([-0.05, offset, 0.0]) if abs(direction) < 1e-6 else None

    fn = physics_push_start_fn(_Physics(), fallback_radius=0.07)
    direction, offset, centre = torch.tensor([0.0, 1.0]), torch.tensor([0.01, 0.02]), torch.zeros(2, 2)
    start = fn(direction, offset, centre)
    torch.testing.assert_close(start[0], torch.tensor([-0.05, 0.01]))
    torch.testing.assert_close(start[1], circle_push_start(direction, offset, centre, radius=0.07)[1])
