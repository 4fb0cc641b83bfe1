"""VisualMPCPolicy: visual MPC as a TensorDict policy on PushingEnv, from images alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, SerialEnv, StepCounter, TransformedEnv

from evf_rl.envs.pushing import MAX_PUSH_OFFSET, ray_push_start
from evf_rl.envs.pushing_env import PushingEnv
from evf_rl.envs.rewards import resolve_reward
from evf_rl.modules import make_world_model
from evf_rl.modules.planners import MaskPushStart, VisualMPCPolicy, mask_centroid, object_mask

PRIVILEGED = ["object_pose", "object_properties", "object_id", "sim_state", "sim_pushed", "goal_distance",
              ("push", "object_pose")]
SMALL = dict(planning_horizon=1, num_candidates=8, top_k=2, optim_steps=1)


def _tiny(kind: str = "savp", **kwargs):
    torch.manual_seed(0)
    return make_world_model(kind, action_dim=4, image_size=32, ngf=4, z_dim=2, nef=4, **kwargs).eval()


@pytest.fixture()
def env():
    e = PushingEnv(image_size=64, object_id=4, seed=0)
    yield e
    e.close()


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.3), (0.04, -0.03, 2.0), (-0.05, 0.02, -1.2)])
def test_the_object_is_found_in_the_frame(env, pose):
    td = env.reset(TensorDict({"init_object_pose": torch.tensor(pose)}, []))
    mask = object_mask(td["pixels"], td["pusher_mask"])
    assert not (mask & td["pusher_mask"]).any()
    xy = mask_centroid(mask)
    # the footprint's area centroid is the body origin: within a pixel (4.7 mm at 64 px)
    assert float(torch.linalg.norm(xy - torch.tensor(pose[:2]))) < 0.3 / 64
    with pytest.raises(ValueError, match="empty"):
        mask_centroid(torch.zeros(1, 8, 8, dtype=torch.bool))


def test_push_starts_from_the_mask_match_the_simulators_ray_cast(env):
    td = env.reset(TensorDict({"init_object_pose": torch.tensor([0.02, 0.01, 0.7])}, []))
    starts = MaskPushStart()
    starts.observe(object_mask(td["pixels"], td["pusher_mask"]))
    directions = torch.linspace(-math.pi, math.pi, 9)[:-1]
    for offset in (0.0, 0.01, -0.015):
        got = starts(directions, torch.full_like(directions, offset), torch.zeros(8, 2))
        for d, g in zip(directions.tolist(), got):
            want = ray_push_start(env.physics, d, offset)
            # the mask is pixel-quantised: within 1.5 px of the exact ray cast
            assert float(np.linalg.norm(g.numpy() - want)) < 1.5 * 0.3 / 64, (d, offset)


@pytest.mark.parametrize("cost", ["pixel", "moments"])
def test_rollout_with_the_simulator_ceiling_reduces_the_goal_distance(cost):
    env = TransformedEnv(PushingEnv(image_size=64, object_id=52, seed=0), InitTracker())
    policy = VisualMPCPolicy.simulator_ceiling(image_size=32, render_size=64, planning_horizon=1,
                                               num_candidates=24, top_k=4, optim_steps=2, cost=cost)
    assert policy.simulator.reward_fn is resolve_reward(cost)  # the simulator plans with the policy's cost
    goal = torch.tensor([0.04, 0.0, 0.0])
    td = env.reset(TensorDict({"init_object_pose": torch.tensor([-0.01, 0.0, 0.0]), "goal_pose": goal}, []))
    start_mm = td["goal_distance"].item()
    roll = env.rollout(3, policy, auto_reset=False, tensordict=td)
    final_mm = roll["next", "goal_distance"][-1].item()
    assert start_mm == pytest.approx(50.0, abs=0.5)
    assert final_mm < 0.6 * start_mm, (start_mm, roll["next", "goal_distance"].flatten().tolist())
    env.close()


def test_rollout_with_a_learned_model_and_every_kind():
    env = TransformedEnv(PushingEnv(image_size=64, seed=0, goal_radius=0.05), InitTracker())
    for kind, extra in (("savp", {}), ("evf", {}), ("oracle", {"context_dim": 4})):
        wm = _tiny(kind, **extra)
        cost = "moments" if kind == "evf" else "pixel"
        policy = VisualMPCPolicy(wm, noop_check=kind == "evf", cost=cost, **SMALL)
        # the planner, its not-pushing check and the plan comparison all score with the one cost
        assert policy.model_env.cfg["reward_fn"] is policy.reward_fn is resolve_reward(cost)
        assert policy.still_env is None or policy.still_env.cfg["reward_fn"] is policy.reward_fn
        roll = env.rollout(2, policy)
        assert roll["action"].shape == (2, 2) and roll["action"].abs().max() <= 1
        assert policy.last_imagined.shape == (3, 32, 32)
    env.close()


def test_nothing_in_the_policy_reads_simulator_state():
    env = TransformedEnv(PushingEnv(image_size=64, seed=1, goal_radius=0.05), InitTracker())
    td = env.reset()
    wm = _tiny("evf")
    support = torch.randint(0, 255, (2, 10, 3, 64, 64), dtype=torch.uint8)
    actions = []
    for obs in (td, td.exclude(*PRIVILEGED)):
        policy = VisualMPCPolicy(wm, support=support, **SMALL)
        actions.append(policy(obs.clone())["action"])
    torch.testing.assert_close(actions[0], actions[1], rtol=0, atol=0)
    # the oracle is the labelled exception: it needs the privileged properties
    oracle = VisualMPCPolicy(_tiny("oracle", context_dim=4), **SMALL)
    with pytest.raises(KeyError, match="privileged"):
        oracle(td.exclude("object_properties"))
    with pytest.raises(ValueError, match="look-alike control"):
        VisualMPCPolicy(_tiny("oracle", context_dim=4, oracle_properties="look-alike"), **SMALL)
    env.close()


def test_the_warm_start_resets_at_each_episode_start(monkeypatch):
    env = TransformedEnv(PushingEnv(image_size=64, seed=0, goal_radius=0.05), InitTracker())
    policy = VisualMPCPolicy(_tiny(), planning_horizon=2, num_candidates=8, top_k=2, optim_steps=1)
    warm = []
    original = policy.planner.initial_mean

    def spy(previous, **kwargs):
        warm.append(previous is not None)
        return original(previous, **kwargs)

    monkeypatch.setattr(policy.planner, "initial_mean", spy)
    env.rollout(3, policy)  # episode 1: cold, warm, warm
    env.rollout(2, policy)  # episode 2 starts cold again (is_init), then warm
    assert warm == [False, True, True, False, True]
    env.close()


def test_a_collector_runs_episodes_with_different_goals():
    def make_env():
        return TransformedEnv(PushingEnv(image_size=32, seed=0, goal_radius=0.05), InitTracker(),
                              ).append_transform(StepCounter(max_steps=2))

    policy = VisualMPCPolicy(_tiny(), **SMALL)
    collector = Collector(make_env, policy, frames_per_batch=4, total_frames=4)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch["is_init"].flatten().tolist() == [True, False, True, False]
    goals = batch["goal_pixels"]
    assert torch.equal(goals[0], goals[1]) and not torch.equal(goals[0], goals[2])


def test_batched_envs_plan_each_element_with_its_own_goal():
    env = SerialEnv(2, lambda: TransformedEnv(PushingEnv(image_size=32, object_id=3, seed=0), InitTracker()))
    goals = torch.tensor([[0.04, 0.0, 0.0], [-0.04, 0.0, 0.0]])
    td = env.reset(TensorDict({"goal_pose": goals}, [2]))
    assert not torch.equal(td["goal_pixels"][0], td["goal_pixels"][1])
    policy = VisualMPCPolicy(_tiny(), **SMALL)
    out = policy(td)
    assert out["action"].shape == (2, 2) and set(policy._state) == {0, 1}
    env.close()


def test_online_support_grows_with_the_executed_pushes_and_restarts():
    env = TransformedEnv(PushingEnv(image_size=64, seed=0, goal_radius=0.05), InitTracker())
    policy = VisualMPCPolicy(_tiny("evf"), online_support=True, max_support=2, **SMALL)
    sizes = []
    td = env.reset()
    for _ in range(4):
        td = policy(td)
        sizes.append(policy.support_size())
        td = env.step(td)["next"]
    assert sizes == [0, 1, 2, 2]  # nothing at the start, one video per executed push, capped
    env.rollout(1, policy)
    assert policy.support_size() == 0
    env.close()


def test_candidates_imagined_in_chunks_give_the_same_push(monkeypatch):
    env = TransformedEnv(PushingEnv(image_size=64, seed=2, goal_radius=0.05), InitTracker())
    td = env.reset()
    wm = _tiny("evf")
    support = torch.randint(0, 255, (2, 10, 3, 64, 64), dtype=torch.uint8)
    budget = dict(planning_horizon=1, num_candidates=8, top_k=2, optim_steps=2)
    whole = VisualMPCPolicy(wm, support=support, **budget)(td.clone())["action"]
    chunked = VisualMPCPolicy(wm, support=support, candidate_batch=3, **budget)  # 8 = 3 + 3 + 2
    seen = []
    step = chunked.model_env.step

    def spy(tensordict):
        seen.append(tensordict.batch_size[-1])
        return step(tensordict)

    monkeypatch.setattr(chunked.model_env, "step", spy)
    torch.testing.assert_close(chunked(td.clone())["action"], whole, rtol=0, atol=1e-6)
    assert seen and max(seen) <= 3 and 2 in seen  # the candidates really went through in chunks
    env.close()


def test_bad_settings_and_inputs_are_refused():
    wm = _tiny()
    with pytest.raises(ValueError, match="exactly one"):
        VisualMPCPolicy()
    with pytest.raises(ValueError, match="execute"):
        VisualMPCPolicy(wm, execute="median")
    with pytest.raises(ValueError, match="candidate_batch"):
        VisualMPCPolicy(wm, candidate_batch=0)
    with pytest.raises(ValueError, match="support pixels"):
        VisualMPCPolicy(_tiny("evf"), support=torch.zeros(3, 32, 32))
    with pytest.raises(KeyError, match="missing observation keys"):
        VisualMPCPolicy(wm, **SMALL)(TensorDict({"pixels": torch.zeros(3, 32, 32, dtype=torch.uint8)}, []))


def test_the_push_action_unit_is_shared():
    env = PushingEnv(image_size=32, seed=0)
    assert env.action_spec.space.low.tolist() == [-1.0, -1.0] and env.action_spec.space.high.tolist() == [1.0, 1.0]
    policy = VisualMPCPolicy(_tiny(), **SMALL)
    assert policy.model_env.cfg["max_offset"] == MAX_PUSH_OFFSET
    assert torch.equal(policy.model_env.action_spec.space.low, env.action_spec.space.low)
    env.close()


def _make_small_env():
    return TransformedEnv(PushingEnv(image_size=32, object_id=3, seed=0), InitTracker())


def test_parallel_envs_run_episodes_with_different_goals():
    from torchrl.envs import ParallelEnv

    env = ParallelEnv(2, _make_small_env)
    try:
        goals = torch.tensor([[0.04, 0.0, 0.0], [-0.04, 0.02, 0.0]])
        td = env.reset(TensorDict({"goal_pose": goals}, [2]))
        assert not torch.equal(td["goal_pixels"][0], td["goal_pixels"][1])
        roll = env.rollout(2, VisualMPCPolicy(_tiny(), **SMALL), auto_reset=False, tensordict=td)
        assert roll["action"].shape == (2, 2, 2) and torch.isfinite(roll["next", "goal_distance"]).all()
    finally:
        env.close()


def test_imagine_shows_what_each_push_does_and_leaves_the_plan_alone():
    # the simulator ceiling imagines by simulating: its imagined frame is the real env's next frame
    env = TransformedEnv(PushingEnv(image_size=64, object_id=52, seed=0), InitTracker())
    start = TensorDict({"init_object_pose": torch.tensor([0.0, 0.0, 0.4]), "goal_pose": torch.tensor([0.04, 0.0, 0.4])},
                       [])
    td = env.reset(start.clone())
    ceiling = VisualMPCPolicy.simulator_ceiling(image_size=32, render_size=64, **SMALL)
    actions = torch.tensor([[0.0, 0.0], [0.5, 0.3], [-0.75, -0.5]])
    seen = ceiling.imagine(td, actions)
    assert seen.batch_size == (3,) and seen["pixels"].shape == (3, 3, 32, 32)
    for a, frame in zip(actions, seen["pixels"]):
        real = env.reset(start.clone())
        real["action"] = a.clone()
        nxt = env.step(real)["next"]["pixels"].float().div(255)
        off = (frame - torch.nn.functional.avg_pool2d(nxt, 2)).abs().amax(0) > 2 / 255
        assert off.float().mean() < 0.01  # the same frame up to a few edge pixels of the pusher
    assert seen["reward"].argmax() == 0  # of the three, pushing straight toward +x (the goal) scores best
    # a learned model: the plan after imagine() is the plan without it (no warm start, no state kept)
    obs = env.reset(start.clone())
    plans = []
    for look_first in (False, True):
        policy = VisualMPCPolicy(_tiny(), seed=3, **SMALL)
        if look_first:
            assert policy.imagine(obs, actions[:, None])["reward"].shape == (3,)  # [N, H, 2] plans too
        plans.append(policy(obs.clone())["action"])
    torch.testing.assert_close(plans[0], plans[1], rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"\[N, 2\]"):
        policy.imagine(obs, torch.zeros(3))
    env.close()


def test_an_object_out_of_view_stops_the_policy_instead_of_failing(env):
    td = TransformedEnv(env, InitTracker()).reset()
    policy = VisualMPCPolicy(_tiny(), **SMALL)
    seen = policy(td.clone())
    assert not bool(seen["mpc_stop"].any()) and policy.out_of_view == 0
    # the object pushed out of the frame: paint its pixels with the table's colour
    gone = td.clone()
    mask = object_mask(gone["pixels"], gone["pusher_mask"])[0]
    table = gone["pixels"][:, 0, 0].clone()  # a corner of the table
    gone["pixels"][:, mask] = table[:, None]
    assert not object_mask(gone["pixels"], gone["pusher_mask"]).any()
    out = policy(gone)
    assert bool(out["mpc_stop"].all()) and policy.out_of_view == 1
    assert out["action"].shape == seen["action"].shape
    assert policy.last_imagined.shape == (3, 32, 32)


def test_context_is_the_c_the_plan_uses_and_reads_the_observed_frames():
    from evf_rl.modules import TrackingExperienceEncoder, two_stage_world_model

    env = TransformedEnv(PushingEnv(image_size=64, object_id=4, seed=0), InitTracker())
    rest = env.reset(TensorDict({"init_object_pose": torch.tensor([0.0, 0.0, 0.6])}, []))
    assert VisualMPCPolicy(_tiny(), **SMALL).context(rest) is None  # SAVP has no c
    # the oracle: the true properties, the centre of mass turned by the observed yaw
    oracle = _tiny("oracle", context_dim=4, oracle_frame="image")
    c = VisualMPCPolicy(oracle, **SMALL).context(rest)
    props, yaw = rest["object_properties"].float(), float(rest["object_pose"][2])
    turned = torch.tensor([math.cos(yaw) * props[0] - math.sin(yaw) * props[1],
                           math.sin(yaw) * props[0] + math.cos(yaw) * props[1]])
    torch.testing.assert_close(c, torch.cat([turned, props[2:4]]))
    # an EVF whose encoder reads the query's frames: c changes with the observation, and is what the plan uses
    torch.manual_seed(0)
    evf = two_stage_world_model(oracle, TrackingExperienceEncoder(context_dim=4, image_size=32, feature_dim=8,
                                                                  hidden_dim=8, query_frames=2)).eval()
    support = torch.randint(0, 256, (2, 5, 3, 32, 32), dtype=torch.uint8)
    policy = VisualMPCPolicy(evf, support=support, **SMALL)
    assert torch.equal(VisualMPCPolicy(evf, **SMALL).context(rest), torch.zeros(4))  # no support: the prior's mean
    first = policy.context(rest)
    rest["action"] = torch.tensor([0.25, 0.0])
    pushed = env.step(policy(rest.clone()).set("action", rest["action"]))["next"]
    torch.testing.assert_close(policy.context(rest), first, rtol=0, atol=0)  # deterministic, no state kept
    after = policy.context(pushed)
    assert not torch.allclose(after, first)  # the pushed object's frames set the query's orientation
    policy(pushed.clone())
    torch.testing.assert_close(policy._last_reset["context"][0], after)
    with pytest.raises(ValueError, match="one observation"):
        policy.context(rest.unsqueeze(0))
    env.close()
