"""Property-based tests of the public boundaries: bad input gets a clear error that names it.

Every case either works or raises ``ValueError`` / ``KeyError`` (never an IndexError, a shape error
from deep inside torch, or a silent NaN), and the message names the argument or key at fault.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, event, given, settings, strategies as st
from tensordict import TensorDict

from evf_rl.data import EpisodicDataset
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

REFUSED, ACCEPTED = "bad input: refused with a clear error", "valid input: accepted"
_DATASET_ARGS = ("clip_length", "support_size", "support_length", "batch_size", "objects_per_batch", "image_size",
                 "split")


@FAST
@given(clip_length=st.integers(-3, 60), support_size=st.integers(-2, 12), support_length=st.integers(-2, 60),
       batch_size=st.integers(-1, 6), objects_per_batch=st.integers(-1, 5),
       image_size=st.sampled_from([None, -4, 0, 3, 8, 16, 32, 64]))
def test_episodic_dataset_arguments(tiny_dataset, clip_length, support_size, support_length, batch_size,
                                    objects_per_batch, image_size):
    kw = dict(clip_length=clip_length, support_size=support_size, support_length=support_length,
              batch_size=batch_size, objects_per_batch=objects_per_batch, image_size=image_size, seed=0)
    try:
        ds = EpisodicDataset(tiny_dataset, split="all", **kw)
    except ValueError as err:
        assert any(name in str(err) for name in _DATASET_ARGS), err
        event(REFUSED)
        return
    if batch_size < objects_per_batch:
        with pytest.raises(ValueError, match="objects_per_batch"):
            ds.sample()
        event(REFUSED)
        return
    event(ACCEPTED)
    td = ds.sample()
    assert td["query", "pixels"].shape[:2] == (batch_size, clip_length)
    assert td["support", "pixels"].shape[1:3] == (support_size, support_length)


def test_episodic_dataset_batch_that_objects_do_not_divide(tiny_dataset):
    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=4, support_size=1, support_length=4,
                         batch_size=3, objects_per_batch=2)
    ids = ds.sample()["object_id"].tolist()  # split as evenly as possible: 2 + 1
    assert sorted(ids.count(i) for i in set(ids)) == [1, 2]


def _model(kind="evf"):
    torch.manual_seed(0)
    return make_world_model(kind, action_dim=4, image_size=16, ngf=4, z_dim=2, nef=4, context_dim=2,
                            encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=4, encoder_hidden_dim=4)


def _batch(B=2, T=5, M=2, Ts=4, S=16, dtype=torch.uint8):
    g = torch.Generator().manual_seed(0)
    pix = lambda *s: (torch.randint(0, 256, s, generator=g, dtype=torch.uint8) if dtype == torch.uint8
                      else torch.rand(s, generator=g).to(dtype))  # noqa: E731
    return TensorDict({
        "query": {"pixels": pix(B, T, 3, S, S), "action": torch.rand(B, T, 4, generator=g)},
        "support": {"pixels": pix(B, M, Ts, 3, S, S)},
        "dataset_size": torch.full((B,), 10),
    }, [B])


@settings(FAST, max_examples=40)
@given(B=st.integers(1, 3), T=st.integers(0, 6), M=st.integers(0, 3), Ts=st.integers(0, 5),
       S=st.sampled_from([16, 16, 16, 8, 32]),  # repeats weight the draws toward valid inputs
       dtype=st.sampled_from([torch.uint8, torch.uint8, torch.float32, torch.int64]),
       drop=st.sampled_from([None, None, None, ("query", "pixels"), ("query", "action"), ("support", "pixels")]))
def test_world_model_and_loss_inputs(B, T, M, Ts, S, dtype, drop):
    model = _model()
    td = _batch(B, T, M, Ts, S, dtype)
    if drop is not None:
        td = td.exclude(drop)
    # training needs two query frames (one transition) and a non-empty support set
    ok = drop is None and S == 16 and dtype != torch.int64 and T >= 2 and M >= 1 and Ts >= 1
    try:
        out = SetELBOLoss(model)(td)
    except (ValueError, KeyError) as err:
        msg = str(err)
        assert not ok, f"valid input refused: {msg}"
        assert any(word in msg for word in ("pixels", "action", "support", "query", "context", "shape", "dtype")), msg
        event(REFUSED)
        return
    event(ACCEPTED)
    assert ok, f"bad input accepted: B={B} T={T} M={M} Ts={Ts} S={S} dtype={dtype} drop={drop}"
    assert all(torch.isfinite(v).all() for k, v in out.items() if k.startswith("loss_"))


@FAST
@given(a0=st.floats(allow_nan=True, allow_infinity=True, width=32),
       a1=st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_push_actions_are_clipped_or_refused(pushing_env, a0, a1):
    td = pushing_env.reset()
    action = torch.tensor([a0, a1], dtype=torch.float32)
    if not torch.isfinite(action).all():
        with pytest.raises(ValueError, match="push action"):
            pushing_env.step(td.set("action", action))
        event(REFUSED)
        return
    event(ACCEPTED if action.abs().max() <= 1 else "out of range: clipped")
    out = pushing_env.step(td.set("action", action))["next"]
    assert torch.isfinite(out["object_pose"]).all() and torch.isfinite(out["reward"]).all()


@FAST
@given(horizon=st.integers(-1, 3), steps=st.integers(-1, 3), candidates=st.integers(-1, 30),
       top_k=st.integers(-1, 12), min_std=st.floats(-0.5, 1.5), max_std=st.floats(-0.5, 1.5))
def test_planner_settings(horizon, steps, candidates, top_k, min_std, max_std):
    from evf_rl.testing.toy import QuadraticToyEnv
    from evf_rl.modules.planners import VisualCEMPlanner

    env = QuadraticToyEnv(target=[0.1, 0.2])
    try:
        planner = VisualCEMPlanner(env, horizon, steps, candidates, top_k, min_std=min_std, max_std=max_std, seed=0)
    except ValueError as err:
        assert any(w in str(err) for w in ("top_k", "num_candidates", "planning_horizon", "optim_steps", "min_std",
                                           "max_std")), err
        event(REFUSED)
        return
    event(ACCEPTED)
    action = planner(env.reset())["action"]
    assert torch.isfinite(action).all() and action.abs().max() <= 1


def test_nan_returns_never_become_elites():
    from evf_rl.modules.planners import cem_optimize

    def objective(a):  # NaN wherever the first action is positive; otherwise prefer large first actions
        r = a[..., 0, 0].clone()
        return torch.where(r > 0, torch.full_like(r, math.nan), r)

    res = cem_optimize(objective, torch.zeros(1, 1), torch.ones(1, 1), num_candidates=64, top_k=8, iterations=4,
                       low=-1.0, high=1.0, generator=torch.Generator().manual_seed(0))
    assert res.best_action.item() <= 0 and math.isfinite(res.best_return.item())
    assert res.mean.item() <= 0


@pytest.fixture(scope="module")
def pushing_env():
    from evf_rl.envs import PushingEnv

    env = PushingEnv(image_size=16, seed=0)
    yield env
    env.close()


@pytest.mark.parametrize("argv, words", [
    (["generate", "--out", "{tmp}/d", "--pushes-per-object", "-1"], "pushes_per_object"),
    (["generate", "--out", "{tmp}/d", "--objects", "0"], "objects"),
    (["generate", "--out", "{tmp}/d", "--num-shards", "2", "--shard-index", "5"], "shard_index"),
    (["train", "--data", "{tmp}/missing", "--out", "{tmp}/r", "--preset", "debug"], "missing"),
    (["plan", "--out", "{tmp}/p", "--seeds", "0", "--methods", "no-motion"], "seeds"),
    (["plan", "--out", "{tmp}/p", "--runs", "{tmp}/not-a-run"], "not-a-run"),
])
def test_cli_refuses_bad_arguments_with_a_message(tmp_path, capsys, argv, words):
    from evf_rl.cli import main

    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    assert rc not in (0, None)
    captured = capsys.readouterr()
    assert words in captured.err + captured.out, captured


@pytest.mark.parametrize("T", [0, 1, 2, 3])
def test_imagine_needs_at_least_one_transition(T):
    model = _model()
    td = _batch(T=T)
    if T >= 2:  # frames 1..T-1: the context's are teacher-forced, the rest imagined
        assert model.imagine(td, num_samples=1)["query", "pred_pixels"].shape[2] == T - 1
        return
    with pytest.raises(ValueError, match="time steps"):
        model.imagine(td, num_samples=1)
