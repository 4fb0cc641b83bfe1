"""evf_rl.envs.suite: tasks by name (dm_control.suite conventions), their contract, TorchRL wrapping."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from evf_rl.envs import suite
from evf_rl.envs.objects import catalogue
from evf_rl.envs.pushing import PUSH_DISTANCE

ACTIONS = (np.array([0.5, 0.25]), np.array([-0.75, 0.0]), np.array([0.125, -0.5]))  # exact in float32


def _rollout(env, actions=ACTIONS):
    """Observations and rewards of a reset and ``actions`` (copies)."""
    steps = [env.reset()]
    steps += [env.step(a) for a in actions]
    return [{k: v.copy() for k, v in ts.observation.items()} for ts in steps], [ts.reward for ts in steps[1:]]


def test_registry_follows_dm_control_names():
    assert suite.ALL_TASKS == (("push", "reposition"), ("push", "track"))
    assert suite.TASKS_BY_DOMAIN == {"push": ("reposition", "track")}
    assert set(suite.BENCHMARKING) | set(suite.EXTRA) == set(suite.ALL_TASKS)
    assert not set(suite.BENCHMARKING) & set(suite.EXTRA)
    assert suite.BENCHMARKING == suite.ALL_TASKS


@pytest.mark.parametrize("domain,task", suite.ALL_TASKS)
def test_task_contract(domain, task):
    env = suite.load(domain, task, object_id=3, task_kwargs={"random": 7})
    assert env.physics.spec == catalogue().objects[3]
    action_spec = env.action_spec()
    assert action_spec.shape == (2,)
    np.testing.assert_array_equal(action_spec.minimum, -1.0)
    np.testing.assert_array_equal(action_spec.maximum, 1.0)
    obs_spec = env.observation_spec()
    observations, rewards = _rollout(env)
    for obs in observations:
        assert set(obs) == set(obs_spec) == {"object_pose", "pusher_pos", "goal_pose"}
        for key, value in obs.items():
            assert value.shape == obs_spec[key].shape and value.dtype == obs_spec[key].dtype, key
            assert np.isfinite(value).all(), key
    assert all(np.isfinite(r) and r <= 0 for r in rewards)
    # the same seed gives the same episode; another seed another start
    again_obs, again_rewards = _rollout(suite.load(domain, task, object_id=3, task_kwargs={"random": 7}))
    assert again_rewards == rewards
    for a, b in zip(observations, again_obs):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    other = suite.load(domain, task, object_id=3, task_kwargs={"random": 8}).reset().observation
    assert not np.array_equal(other["object_pose"], observations[0]["object_pose"])


@pytest.mark.parametrize("domain,task", suite.ALL_TASKS)
def test_reward_is_zero_at_the_target_and_minus_the_distance_away(domain, task):
    env = suite.load(domain, task, task_kwargs={"random": 0})
    env.reset()
    target = env.task.target_pose()
    env.physics.set_object_pose(target)
    assert env.task.get_reward(env.physics) == 0.0
    env.physics.set_object_pose(target + np.array([0.03, -0.04, 0.0]))
    assert env.task.get_reward(env.physics) == pytest.approx(-0.05, abs=1e-9)


@pytest.mark.parametrize("domain,task", suite.ALL_TASKS)
def test_an_episode_lasts_its_pushes_and_ends_as_a_time_limit(domain, task):
    env = suite.load(domain, task, task_kwargs={"random": 1})
    ts, steps = env.reset(), 0
    while not ts.last():
        ts = env.step(np.array([0.0, 0.0]))
        steps += 1
    assert steps == env.task.episode_pushes and ts.discount == 1.0
    assert env.step(np.zeros(2)).first()  # dm_control: the next step starts a new episode


def test_reposition_draws_start_and_goal_apart_with_the_same_yaw():
    env = suite.load("push", "reposition", task_kwargs={"random": 4, "goal_distance": 0.06, "start_radius": 0.01})
    for _ in range(3):
        obs = env.reset().observation
        start, goal = env.task.start_pose, obs["goal_pose"]
        assert np.linalg.norm(goal[:2] - start[:2]) == pytest.approx(0.06, abs=1e-12)
        assert goal[2] == start[2]
        assert np.linalg.norm((goal[:2] + start[:2]) / 2) <= 0.01 + 1e-12
        np.testing.assert_allclose(obs["object_pose"][:2], start[:2], atol=1e-12)


def test_replaying_the_track_reference_scores_zero_at_every_push():
    env = suite.load("push", "track", object_id=10, task_kwargs={"random": 2, "num_pushes": 4})
    ts = env.reset()
    reference, actions = env.task.reference_poses, env.task.reference_actions
    assert reference.shape == (5, 3) and actions.shape == (4, 2) and np.abs(actions).max() <= 1
    np.testing.assert_array_equal(ts.observation["object_pose"], reference[0])
    moved = np.linalg.norm(np.diff(reference[:, :2], axis=0), axis=1)
    assert (moved > 0.2 * PUSH_DISTANCE).all()  # every reference push moves the object
    for k, action in enumerate(actions):
        np.testing.assert_array_equal(ts.observation["goal_pose"], reference[k + 1])
        ts = env.step(action)
        assert ts.reward == 0.0
    assert ts.last()
    ts = env.reset()  # a new reference, drawn from the same RandomState
    assert not np.array_equal(env.task.reference_poses, reference)
    assert env.step(-actions[0]).reward < 0


def test_a_suite_push_is_a_pushing_env_push():
    from evf_rl.envs.pushing_env import PushingEnv

    env = suite.load("push", "reposition", object_id=5, task_kwargs={"random": 2})
    observations, _ = _rollout(env)
    pushing = PushingEnv(object_id=5, image_size=16)
    td = pushing.reset()
    pushing.set_object_pose(env.task.start_pose)
    for obs, action in zip(observations[1:], ACTIONS):
        td = pushing.step(td.set("action", torch.tensor(action, dtype=torch.float32)))["next"]
        np.testing.assert_array_equal(pushing.object_pose(), obs["object_pose"])  # bit for bit
    pushing.close()


def test_dm_control_wrapper_passes_check_env_specs():
    from torchrl.envs import DMControlWrapper
    from torchrl.envs.utils import check_env_specs

    env = DMControlWrapper(suite.load("push", "reposition"))
    check_env_specs(env)
    env.set_seed(3)
    first = env.reset()["object_pose"]
    env.set_seed(3)  # TorchRL reseeds the task's RandomState
    torch.testing.assert_close(env.reset()["object_pose"], first, rtol=0, atol=0)
    assert torch.equal(env.rand_step(env.reset())["next", "reward"] <= 0, torch.tensor([True]))


def test_dm_control_wrapper_from_pixels_renders_the_scene():
    from torchrl.envs import DMControlWrapper
    from torchrl.envs.utils import check_env_specs

    from evf_rl.envs.rendering import RasterRenderer

    dm_env = suite.load("push", "track", task_kwargs={"random": 0, "num_pushes": 2})
    env = DMControlWrapper(dm_env, from_pixels=True, pixels_only=False, render_kwargs=dict(height=64, width=64))
    check_env_specs(env)
    td = env.reset()
    assert td["pixels"].shape == (64, 64, 3) and td["pixels"].dtype == torch.uint8
    raster = RasterRenderer(image_size=64)
    raster.set_objects([dm_env.physics.spec])
    pose, pusher = dm_env.physics.object_pose(), dm_env.physics.pusher_pos()
    expected = raster.render(pose[None], pusher[None])[0]  # [3, 64, 64], the dataset's frames
    same = (td["pixels"].permute(2, 0, 1).numpy() == expected).all(0).mean()
    assert same > 0.99, same


@pytest.mark.parametrize("call,match", [
    (lambda: suite.load("cartpole", "balance"), r"unknown domain 'cartpole'; available: \['push'\]"),
    (lambda: suite.load("push", "balance"), r"no task 'balance'; available: \['reposition', 'track'\]"),
    (lambda: suite.load("push", "track", object_id=70), r"object_id must be an int in \[0, 70\)"),
    (lambda: suite.load("push", "track", object_id=-1), r"object_id must be an int in \[0, 70\)"),
    (lambda: suite.load("push", "track", object_id=True), r"object_id .* got True"),
    (lambda: suite.load("push", "track", catalogue="nope"), r"unknown catalogue 'nope'"),
    (lambda: suite.load("push", "track", task_kwargs={"max_pushes": 3}),
     r"no keywords \['max_pushes'\]; accepted: \['random', 'num_pushes', 'start_radius'\]"),
    (lambda: suite.load("push", "reposition", environment_kwargs={"time_limit": 3}),
     r"fixed keys \['time_limit'\]; accepted: \['flat_observation', 'legacy_step'\]"),
    (lambda: suite.load("push", "reposition", task_kwargs={"max_pushes": 0}), r"Reposition: max_pushes .* got 0"),
    (lambda: suite.load("push", "track", task_kwargs={"num_pushes": 2.0}), r"Track: num_pushes .* got 2.0"),
    (lambda: suite.load("push", "track", task_kwargs={"start_radius": -0.1}), r"Track: start_radius"),
    (lambda: suite.load("push", "reposition", task_kwargs={"goal_distance": math.nan}), r"goal_distance"),
])
def test_bad_input_raises_naming_the_choices(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_place_object_parks_the_pusher_clear_of_the_object():
    from evf_rl.envs.push_tasks import place_object
    from evf_rl.envs.pushing import PushingPhysics

    physics = PushingPhysics.from_spec(catalogue().objects[20])
    physics.data.qacc_warmstart[:] = 1.0
    place_object(physics, (0.01, -0.02, 0.7))
    np.testing.assert_allclose(physics.object_pose(), (0.01, -0.02, 0.7), atol=1e-12)
    assert physics.penetration()["pusher"] == 0.0 and not physics.data.qacc_warmstart.any()
    contact = physics.push_start(math.pi / 4, 0.0)  # the pusher waits 2 cm behind this contact
    gap = np.linalg.norm(physics.pusher_pos() - contact)
    assert gap == pytest.approx(0.02, abs=1e-9)


def test_a_non_finite_push_action_is_refused():
    env = suite.load("push", "reposition", task_kwargs={"random": 0})
    env.reset()
    with pytest.raises(ValueError, match=r"Reposition.before_step: push action: expected 2 finite numbers"):
        env.step(np.array([math.nan, 0.0]))


def test_envs_exports_the_suite_lazily_and_defaults_to_egl():
    code = ("import os, sys; os.environ.pop('MUJOCO_GL', None); import evf_rl.envs as envs; "
            "assert 'suite' in envs.__all__ and 'dm_control' not in sys.modules; "
            "print(envs.suite.ALL_TASKS[0], os.environ.get('MUJOCO_GL'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}).stdout
    assert out.split() == ["('push',", "'reposition')", "egl"]
