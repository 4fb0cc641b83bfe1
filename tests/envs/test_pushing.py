"""Physics plausibility, the push primitive, action/mask helpers and the renderers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from evf_rl.envs.objects import FAMILIES, catalogue
from evf_rl.envs.pushing import (FRAME_SUBSTEPS, FRAMES_PER_PUSH, PUSH_SPEED, VIEW_SIZE, PushingPhysics,
                                 push_actions, pusher_mask_from_xy, recentre_if_drifted, sample_push)
from evf_rl.envs.push_tasks import make_environment
from evf_rl.envs.rendering import RasterRenderer, shaded_rgb
from evf_rl.testing import TiledRenderer


@pytest.mark.parametrize("family", ["box", "triangle", "L", "omni"])
def test_pushes_are_plausible(family):
    spec = next(o for o in catalogue().objects if o.family == family)
    physics = PushingPhysics.from_spec(spec)
    rng = np.random.default_rng(0)
    physics.set_object_pose((0.0, 0.0, 0.4))
    moved = []
    for _ in range(3):
        physics.advance((0.0, 0.0))
        recentre_if_drifted(physics)
        direction, start = sample_push(physics, rng)
        physics.set_pusher(start)
        # starts at contact: the pusher starts outside the object, within a few mm of it
        assert physics.penetration()["pusher"] == 0.0
        before = physics.object_pose()
        velocity = PUSH_SPEED * np.array([math.cos(direction), math.sin(direction)])
        for _ in range(FRAMES_PER_PUSH - 1):
            physics.advance(velocity)
            pen = physics.penetration()
            assert pen["floor"] <= 2e-3 and pen["pusher"] <= 2e-3, pen
            assert physics.tilt() < math.radians(5)
            pose = physics.object_pose()
            assert np.all(np.abs(pose[:2]) + spec.footprint_radius <= VIEW_SIZE / 2 + 0.01)  # in view
        after = physics.object_pose()
        moved.append(np.hypot(*(after[:2] - before[:2])))
        # the pusher went straight along the push direction
        travel = physics.pusher_pos() - start
        assert abs(np.cross(travel, velocity / PUSH_SPEED)) < 3e-3 and np.linalg.norm(travel) > 0.04
    assert min(moved) > 0.005, moved


def _state(physics: PushingPhysics) -> np.ndarray:
    d = physics.data.ptr
    return np.concatenate([d.qpos, d.qvel, d.act, d.ctrl, d.qacc_warmstart, d.qacc])


@pytest.mark.parametrize("legacy_step", [True, False])
def test_execute_push_is_bit_identical_to_dm_control_stepping(legacy_step):
    # the push loop calls MuJoCo directly; a frame must be exactly physics.step(FRAME_SUBSTEPS), in
    # dm_control's legacy stepping (mj_step2, mj_step, mj_step1: the default) and in its plain one
    spec = next(o for o in catalogue().objects if o.family == "L")
    fast, slow = PushingPhysics.from_spec(spec), PushingPhysics.from_spec(spec)
    for physics in (fast, slow):
        physics.legacy_step = legacy_step
        physics.set_object_pose((0.01, -0.02, 0.7))
    direction, start = sample_push(fast, np.random.default_rng(3))
    poses, pusher = fast.execute_push(start, direction)
    slow.set_pusher(start)
    want_poses, want_pusher = [slow.object_pose()], [slow.pusher_pos()]
    for _ in range(FRAMES_PER_PUSH - 1):
        slow.set_pusher_velocity(PUSH_SPEED * np.array([math.cos(direction), math.sin(direction)]))
        slow.step(FRAME_SUBSTEPS)
        want_poses.append(slow.object_pose())
        want_pusher.append(slow.pusher_pos())
    assert np.hypot(*(poses[-1, :2] - poses[0, :2])) > 0.005  # it was pushed
    np.testing.assert_array_equal(poses, want_poses)
    np.testing.assert_array_equal(pusher, want_pusher)
    np.testing.assert_array_equal(_state(fast), _state(slow))  # every bit, the solver's warm start included
    fast.advance((0.0, 0.0))
    slow.set_pusher_velocity((0.0, 0.0))
    slow.step(FRAME_SUBSTEPS)
    np.testing.assert_array_equal(_state(fast), _state(slow))


def test_push_start_rejects_grazing_and_touches_on_contact():
    spec = next(o for o in catalogue().objects if o.family == "box")
    physics = PushingPhysics.from_spec(spec)
    physics.set_object_pose((0.0, 0.0, 0.0))
    assert physics.push_start(0.0, offset=spec.footprint_radius + 0.02) is None  # misses
    start = physics.push_start(0.0, 0.0)  # push along +x: starts left of the box, 5 mm off its face
    assert start[0] == pytest.approx(-spec.params["width"] / 2 - 0.01 - 0.005, abs=1e-4)
    assert start[1] == pytest.approx(0.0, abs=1e-9)


def test_push_actions_follow_the_contract():
    a = push_actions((0.0, -0.05), math.pi / 2)
    assert a.shape == (FRAMES_PER_PUSH - 1, 4) and a.dtype == np.float32
    np.testing.assert_allclose(a[:, 2:], [[0.0, 1.0]] * 11, atol=1e-6)
    np.testing.assert_allclose(np.diff(a[:, 1]) * VIEW_SIZE / 2, PUSH_SPEED * 0.09, rtol=1e-5)
    assert np.all(np.abs(push_actions((0.3, 0.3), 0.0)) <= 1.0)


def test_pusher_mask_matches_pixel_convention():
    s = 32
    xy = torch.tensor([[0.0, 0.0], [0.1, 0.1]])
    m = pusher_mask_from_xy(xy, s)
    assert m.shape == (2, 1, s, s) and m.dtype == torch.bool
    rows, cols = torch.nonzero(m[1, 0], as_tuple=True)
    # col = (x / VIEW + 0.5) * S, row = (0.5 - y / VIEW) * S
    assert cols.float().mean().item() + 0.5 == pytest.approx((0.1 / VIEW_SIZE + 0.5) * s, abs=0.6)
    assert rows.float().mean().item() + 0.5 == pytest.approx((0.5 - 0.1 / VIEW_SIZE) * s, abs=0.6)
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        pusher_mask_from_xy(torch.zeros(3), s)


def test_tiled_crops_match_single_view_and_physics_render():
    cat = catalogue()
    specs = [next(o for o in cat.objects if o.family == f) for f in FAMILIES[:4]]
    poses = np.array([[0.01, -0.02, 0.3], [0.0, 0.03, -1.0], [-0.02, 0.0, 2.0], [0.02, 0.02, 0.0]])
    pusher = np.array([[0.1, 0.0], [0.0, -0.1], [-0.1, 0.05], [0.08, 0.08]])
    tiled = TiledRenderer(image_size=32, grid=2)
    tiled.set_objects(specs)
    frames = tiled.render(poses, pusher)
    assert frames.shape == (4, 3, 32, 32) and frames.dtype == np.uint8
    single = TiledRenderer(image_size=32, grid=1)
    for i, spec in enumerate(specs):
        single.set_objects([spec])
        one = single.render(poses[i:i + 1], pusher[i:i + 1])[0]
        assert (one != frames[i]).any(0).sum() <= 2  # same look (rasterisation may differ on an edge pixel)
        physics = PushingPhysics.from_spec(spec, image_size=32)
        physics.set_object_pose(poses[i])
        physics.set_pusher(pusher[i])
        ref = physics.render(32, 32, camera_id="top").transpose(2, 0, 1)
        assert (ref != one).any(0).sum() <= 2
    # hidden pusher: only the pusher's pixels change
    hidden = tiled.render(poses, None)
    diff = (hidden != frames).any(1)
    mask = pusher_mask_from_xy(torch.as_tensor(pusher), 32)[:, 0].numpy()
    assert diff.any() and not (diff & ~mask).any()
    tiled.close()
    single.close()


def _random_scenes(rng, specs):
    poses = np.c_[rng.uniform(-0.04, 0.04, (len(specs), 2)), rng.uniform(-math.pi, math.pi, len(specs))]
    along = rng.uniform(0.05, 0.1, (len(specs), 1))
    return poses, poses[:, :2] + along * np.c_[np.cos(poses[:, 2]), np.sin(poses[:, 2])]


@pytest.mark.parametrize("size", [16, 64])
def test_raster_frames_equal_the_gl_frames(size):
    cat = catalogue()
    specs = [next(o for o in cat.objects if o.family == f) for f in FAMILIES] * 2  # every family, 16 arenas
    poses, pusher = _random_scenes(np.random.default_rng(size), specs)
    poses[-1, :2] = 0.13  # partly outside the view
    pusher[-2] = np.nan  # a hidden pusher
    gl = TiledRenderer(image_size=size, grid=4)
    gl.set_objects(specs)
    raster = RasterRenderer(image_size=size, chunk=5)  # several vectorised passes
    raster.set_objects(specs)
    want, got = gl.render(poses, pusher), raster.render(poses, pusher)
    gl.close()
    assert got.shape == want.shape == (16, 3, size, size) and got.dtype == np.uint8
    differ = (got != want).any(1)
    # the same pixels up to centres lying exactly on an edge (GL snaps vertices to 1/256 pixel)
    assert differ.sum() <= max(3, 1e-4 * differ.size), differ.sum()
    row, col = int((0.5 - poses[0, 1] / VIEW_SIZE) * size), int((poses[0, 0] / VIEW_SIZE + 0.5) * size)
    assert (got[0, :, row, col] == shaded_rgb(specs[0].rgba, 0.3)).all()  # the box's centre has its colour


def test_raster_frames_do_not_depend_on_the_chunking():
    cat = catalogue()
    specs = [next(o for o in cat.objects if o.family == f) for f in FAMILIES]  # L, T, omni: several parts
    poses, pusher = _random_scenes(np.random.default_rng(1), specs * 3)
    pusher[4] = np.nan
    for arenas in ([specs[-1]], specs * 3):  # one object drawn at every pose, or one object per arena
        frames = []
        for chunk in (1, 7, 64):
            raster = RasterRenderer(image_size=24, chunk=chunk)
            raster.set_objects(arenas)
            frames.append(raster.render(poses, pusher))
        assert frames[0].shape == (24, 3, 24, 24) and len(np.unique(frames[0])) > 3
        np.testing.assert_array_equal(frames[1], frames[0])
        np.testing.assert_array_equal(frames[2], frames[0])


def test_raster_arenas_broadcast_empty_and_errors():
    spec = catalogue().objects[5]
    raster = RasterRenderer(image_size=32)
    poses, pusher = _random_scenes(np.random.default_rng(0), [spec] * 3)
    raster.set_objects([spec])  # one arena drawn at every pose
    many = raster.render(poses, pusher)
    raster.set_objects([spec] * 3)
    np.testing.assert_array_equal(raster.render(poses, pusher), many)
    for i in range(3):  # each frame depends only on its own arena
        raster.set_objects([spec])
        np.testing.assert_array_equal(raster.render(poses[i:i + 1], pusher[i:i + 1])[0], many[i])
    raster.set_objects([None])
    empty = raster.render(np.zeros((1, 3)), None)[0]
    assert (empty == shaded_rgb((0.55, 0.55, 0.58), 0.0)[:, None, None]).all()  # only floor
    raster.set_objects([spec, spec])
    with pytest.raises(ValueError, match="3 poses for 2 arenas"):
        raster.render(poses, pusher)
    with pytest.raises(RuntimeError, match="set_objects"):
        RasterRenderer(image_size=32).render(poses, pusher)
    with pytest.raises(ValueError, match="image_size >= 8"):
        RasterRenderer(image_size=4)


def test_dm_control_environment_runs_one_push_per_episode():
    env = make_environment(catalogue().objects[0], seed=1)
    ts = env.reset()
    steps = 0
    while True:
        ts = env.step(ts.observation["push_velocity"])
        steps += 1
        if ts.last():
            break
    assert steps == FRAMES_PER_PUSH - 1
    assert np.isfinite(ts.reward) and ts.reward <= 0
