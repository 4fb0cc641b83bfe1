"""Behaviour of the CEM/iCEM planner on a toy env with a known quadratic optimum."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.planners import CEMPlanner

from evf_rl.testing.toy import QuadraticToyEnv
from evf_rl.modules.planners import VisualCEMPlanner, cem_optimize, colored_noise


TARGET = [0.5, -0.25]


def _planner(env, **kw):
    args = {"planning_horizon": 3, "optim_steps": 8, "num_candidates": 200, "top_k": 10, "min_std": 0.01, "seed": 0}
    args.update(kw)
    return VisualCEMPlanner(env, **args)


def test_finds_quadratic_optimum():
    env = QuadraticToyEnv(target=TARGET)
    planner = _planner(env)
    td = planner(env.reset())
    # optimum: reach the target with the first action, then stay (zero actions)
    torch.testing.assert_close(td["action"], torch.tensor(TARGET), atol=0.03, rtol=0)
    assert planner.last_plan.shape == (3, 2)
    assert planner.last_plan[1:].abs().max() < 0.1
    assert planner.last_return.item() > -0.01
    assert planner.last_best_return.item() >= planner.last_return.item() - 1e-6


def test_icem_finds_quadratic_optimum():
    env = QuadraticToyEnv(target=TARGET)
    planner = _planner(env, noise_beta=2.0, keep_elites_frac=0.3, momentum=0.1)
    td = planner(env.reset())
    torch.testing.assert_close(td["action"], torch.tensor(TARGET), atol=0.05, rtol=0)


def test_batched_start_states():
    env = QuadraticToyEnv(target=TARGET)
    planner = _planner(env)
    start = TensorDict({"state": torch.tensor([[0.0, 0.0], [0.3, 0.25]])}, batch_size=[2])
    td = planner(start)
    expected = torch.tensor(TARGET) - start["state"]
    torch.testing.assert_close(td["action"], expected, atol=0.03, rtol=0)


def test_actions_stay_in_bounds(monkeypatch):
    env = QuadraticToyEnv(target=[3.0, -0.2])  # out of reach along x
    seen = []
    step = env._step

    def recording_step(td):
        seen.append(td["action"].clone())
        return step(td)

    monkeypatch.setattr(env, "_step", recording_step)
    planner = _planner(env, init_std=3.0, max_std=3.0, candidate_batch=None)  # wide: clamping must do the work
    td = planner(env.reset())
    actions = torch.stack(seen)
    assert actions.shape[1:] == (200, 2) and len(seen) == 3 * 8
    assert actions.min() >= -1.0 and actions.max() <= 1.0
    assert (actions.abs() == 1.0).any()  # clamping happened
    torch.testing.assert_close(td["action"], torch.tensor([1.0, -0.2]), atol=0.03, rtol=0)


def test_warm_start_shifts_plan():
    env = QuadraticToyEnv(target=TARGET)
    planner = _planner(env, planning_horizon=4, init_std=1.0)
    td = env.reset()
    planner(td)
    first = planner.last_plan.clone()
    # with (almost) no exploration the next plan is the initial mean: the shifted previous plan
    planner.init_std = planner.min_std = planner.max_std = 1e-6
    planner(td)
    torch.testing.assert_close(planner.last_plan[:-1], first[1:], atol=1e-4, rtol=0)
    torch.testing.assert_close(planner.last_plan[-1], torch.zeros(2), atol=1e-4, rtol=0)
    # reset_plan() forgets it; so does a change of batch shape
    planner.reset_plan()
    planner(td)
    torch.testing.assert_close(planner.last_plan, torch.zeros(4, 2), atol=1e-4, rtol=0)
    planner.init_std, planner.min_std, planner.max_std = 1.0, 0.01, 1.0
    planner(td)
    planner.init_std = planner.min_std = planner.max_std = 1e-6
    planner(td.expand(3).clone())
    torch.testing.assert_close(planner.last_plan, torch.zeros(3, 4, 2), atol=1e-4, rtol=0)


def test_same_seed_same_plan():
    env = QuadraticToyEnv(target=TARGET)
    kw = {"optim_steps": 2, "noise_beta": 1.0}
    a = _planner(env, seed=7, **kw)(env.reset())["action"]
    b = _planner(env, seed=7, **kw)(env.reset())["action"]
    c = _planner(env, seed=8, **kw)(env.reset())["action"]
    torch.testing.assert_close(a, b, atol=0, rtol=0)
    assert not torch.equal(a, c)
    planner = _planner(env, seed=7, **kw)
    planner(env.reset())
    planner.set_seed(7)
    planner.reset_plan()
    torch.testing.assert_close(planner(env.reset())["action"], a, atol=0, rtol=0)


def test_candidate_batch_gives_the_same_plan():
    env = QuadraticToyEnv(target=TARGET)
    whole = _planner(env, optim_steps=3)(env.reset())["action"]
    chunked = _planner(env, optim_steps=3, candidate_batch=64)(env.reset())["action"]  # 200 = 3 * 64 + 8
    torch.testing.assert_close(chunked, whole)


def test_top_k_below_two_raises():
    env = QuadraticToyEnv(target=TARGET)
    with pytest.raises(ValueError, match="top_k >= 2"):
        VisualCEMPlanner(env, 3, 2, 20, 1)
    with pytest.raises(ValueError, match="top_k >= 2"):
        cem_optimize(lambda a: a.sum((-2, -1)), torch.zeros(2, 1), torch.ones(2, 1), num_candidates=5, top_k=1,
                     iterations=1)  # fmt: skip


def test_action_key_remap():
    env = QuadraticToyEnv(target=TARGET, action_key="push")
    planner = _planner(env, action_key="push")
    td = planner(env.reset())
    assert "action" not in td.keys()
    torch.testing.assert_close(td["push"], torch.tensor(TARGET), atol=0.03, rtol=0)
    with pytest.raises(KeyError, match="action"):
        VisualCEMPlanner(env, 3, 2, 20, 2)  # default "action" is not this env's key


def test_drop_in_for_torchrl_cem_and_no_grad():
    env = QuadraticToyEnv(target=TARGET)
    planner = VisualCEMPlanner(env, 3, 4, 50, 5)  # TorchRL CEMPlanner's positional arguments
    assert isinstance(planner, CEMPlanner)
    assert (planner.num_candidates, planner.top_k) == (50, 5)
    assert VisualCEMPlanner(env, 3, 4).num_candidates == 200 and VisualCEMPlanner(env, 3, 4).top_k == 10
    # the reward depends on a tensor that requires grad: planning must not build a graph through it
    env.world_model.module.target.requires_grad_(True)
    td = planner(env.reset())
    assert not td["action"].requires_grad
    assert planner.last_return.grad_fn is None and planner.last_plan.grad_fn is None


def test_colored_noise_statistics():
    gen = torch.Generator().manual_seed(0)
    white = colored_noise((2000, 16), beta=0.0, generator=gen)
    red = colored_noise((2000, 16), beta=2.0, generator=gen)
    for x in (white, red):
        assert abs(x.var().item() - 1.0) < 0.1

    def lag1(x):
        x = x - x.mean(-1, keepdim=True)
        return ((x[:, 1:] * x[:, :-1]).mean() / x.var()).item()

    assert abs(lag1(white)) < 0.1 and lag1(red) > 0.5


def _recording(target):
    calls = []

    def f(a):
        r = -((a - target) ** 2).sum((-2, -1))
        calls.append((a.clone(), r.clone()))
        return r

    return f, calls


def test_icem_keep_elites_carries_the_previous_best_sequences():
    f, calls = _recording(torch.tensor([0.3, -0.2]))
    cem_optimize(f, torch.zeros(4, 2), torch.ones(4, 2), num_candidates=50, top_k=10, iterations=3, low=-1.0,
                 high=1.0, keep_elites=3, generator=torch.Generator().manual_seed(0))
    for (prev_a, prev_r), (a, _) in zip(calls, calls[1:]):
        best = prev_a[prev_r.topk(3).indices]
        torch.testing.assert_close(a[-3:], best)  # the last samples are last round's 3 best
    f0, calls0 = _recording(torch.tensor([0.3, -0.2]))
    cem_optimize(f0, torch.zeros(4, 2), torch.ones(4, 2), num_candidates=50, top_k=10, iterations=2, low=-1.0,
                 high=1.0, generator=torch.Generator().manual_seed(0))
    best0 = calls0[0][0][calls0[0][1].topk(3).indices]
    assert not torch.allclose(calls0[1][0][-3:], best0)  # plain CEM draws them afresh


def test_icem_colored_noise_makes_sampled_sequences_smooth_in_time():
    def lag1(beta):
        f, calls = _recording(torch.zeros(2))
        cem_optimize(f, torch.zeros(32, 2), torch.full((32, 2), 0.3), num_candidates=400, top_k=10, iterations=1,
                     noise_beta=beta, generator=torch.Generator().manual_seed(0))
        x = calls[0][0]  # [N, T, A]
        x = x - x.mean(1, keepdim=True)
        return float((x[:, 1:] * x[:, :-1]).sum() / (x * x).sum())

    assert abs(lag1(0.0)) < 0.1 and lag1(2.0) > 0.5


def test_icem_momentum_blends_the_refit_with_the_old_mean():
    mean0 = torch.full((3, 2), 0.5)
    frozen = cem_optimize(lambda a: -(a**2).sum((-2, -1)), mean0, torch.ones(3, 2), num_candidates=50, top_k=5,
                          iterations=3, momentum=1.0, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(frozen.mean, mean0)  # momentum 1: the mean never moves
    f, calls = _recording(torch.zeros(2))
    half = cem_optimize(f, mean0, torch.ones(3, 2), num_candidates=50, top_k=5, iterations=1, momentum=0.5,
                        generator=torch.Generator().manual_seed(0))
    a, r = calls[0]
    torch.testing.assert_close(half.mean, 0.5 * mean0 + 0.5 * a[r.topk(5).indices].mean(0))


def test_icem_include_mean_scores_the_mean_in_the_last_iteration_only():
    f, calls = _recording(torch.tensor([0.3, -0.2]))
    res = cem_optimize(f, torch.zeros(4, 2), torch.ones(4, 2), num_candidates=30, top_k=5, iterations=3, low=-1.0,
                       high=1.0, include_mean=True, generator=torch.Generator().manual_seed(0))
    a_prev, r_prev = calls[1]
    mean_before_last = a_prev[r_prev.topk(5).indices].mean(0)
    torch.testing.assert_close(calls[2][0][0], mean_before_last)  # the last round's first candidate is the mean
    assert not torch.allclose(calls[1][0][0], calls[0][0][calls[0][1].topk(5).indices].mean(0))
    assert res.best_return >= float(f(mean_before_last[None])[0]) - 1e-6  # best is never worse than that mean
    f0, calls0 = _recording(torch.tensor([0.3, -0.2]))
    cem_optimize(f0, torch.zeros(4, 2), torch.ones(4, 2), num_candidates=30, top_k=5, iterations=3, low=-1.0,
                 high=1.0, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(calls0[2][0][0], calls0[1][0][calls0[1][1].topk(5).indices].mean(0))


def test_execute_best_returns_the_best_sampled_sequence_and_mean_the_mean():
    env = QuadraticToyEnv(target=TARGET)
    mean_planner = _planner(env, optim_steps=1, num_candidates=20, top_k=4)
    best_planner = _planner(env, optim_steps=1, num_candidates=20, top_k=4, execute="best")
    a_mean = mean_planner(env.reset())["action"]
    a_best = best_planner(env.reset())["action"]
    torch.testing.assert_close(a_mean, mean_planner.last_plan[0])
    torch.testing.assert_close(a_best, best_planner.last_best_plan[0])
    assert best_planner.executed_plan is best_planner.last_best_plan and mean_planner.executed_plan is mean_planner.last_plan
    assert not torch.allclose(a_mean, a_best)  # one noisy iteration: the mean of 4 elites is not the best sample
    with pytest.raises(ValueError, match="execute"):
        _planner(env, execute="median")


def test_icem_with_few_samples_beats_cem_with_as_few_on_the_toy_problem():
    """Fails if iCEM's options are ignored: with 12 samples per round, iCEM's executed plan beats CEM's."""
    def cost(**kw):
        out = []
        for seed in range(8):
            env = QuadraticToyEnv(target=TARGET)
            planner = _planner(env, optim_steps=3, num_candidates=12, top_k=4, seed=seed, **kw)
            planner(env.reset())
            out.append(-float(planner.imagine(env.reset(), planner.executed_plan)["next", "reward"].sum()))
        return sum(out) / len(out)

    cem = cost()
    icem = cost(noise_beta=2.0, keep_elites_frac=0.5, momentum=0.1, include_mean=True, execute="best")
    assert icem < cem, (icem, cem)


def test_agrees_with_torchrl_cem_planner_on_a_shared_problem():
    """Drop-in: on the same env and budget both planners find the same optimum (up to sampling)."""
    env = QuadraticToyEnv(target=TARGET)
    stock = CEMPlanner(env, planning_horizon=3, optim_steps=8, num_candidates=200, top_k=10)
    torch.manual_seed(0)
    with torch.no_grad():
        a_stock = stock(env.reset())["action"]
    a_visual = _planner(env)(env.reset())["action"]
    torch.testing.assert_close(a_stock, torch.tensor(TARGET), atol=0.05, rtol=0)
    torch.testing.assert_close(a_visual, a_stock, atol=0.05, rtol=0)


def test_video_model_env_reset_names_bad_shapes():
    from evf_rl.testing.toy import ToyVideoWorldModel
    from evf_rl.envs.video_model_env import VideoModelEnv

    env = VideoModelEnv(ToyVideoWorldModel(image_size=16, context_dim=3, hidden=4))
    good = {"context_pixels": torch.rand(2, 3, 16, 16), "context_action": torch.zeros(2, 4),
            "context": torch.zeros(3), "goal_pixels": torch.rand(3, 16, 16)}
    env.reset(TensorDict(good, []))
    with pytest.raises(ValueError, match="context_pixels"):
        env.reset(TensorDict({**good, "context_pixels": torch.rand(2, 3, 8, 8)}, []))
    with pytest.raises(KeyError, match="goal_pixels"):
        env.reset(TensorDict({k: v for k, v in good.items() if k != "goal_pixels"}, []))
    with pytest.raises(KeyError, match="context"):
        env.reset(TensorDict({k: v for k, v in good.items() if k != "context"}, []))


def test_more_iterations_lower_the_cost_on_a_video_model_env():
    """On a VideoModelEnv whose goal is the imagined result of a known push, the final plan's cost
    falls with every doubling of CEM iterations (mean over 5 planner seeds)."""
    from evf_rl.testing.toy import ToyVideoWorldModel
    from evf_rl.envs.video_model_env import VideoModelEnv

    torch.manual_seed(0)
    env = VideoModelEnv(ToyVideoWorldModel(image_size=16, context_dim=3, hidden=4))
    g = torch.Generator().manual_seed(0)
    raw = TensorDict({"context_pixels": torch.rand(2, 3, 16, 16, generator=g), "context_action": torch.zeros(2, 4),
                      "context": torch.zeros(3), "goal_pixels": torch.rand(3, 16, 16, generator=g)}, [])
    td = env.reset(raw)
    td["action"] = torch.tensor([0.6, -0.3])
    raw["goal_pixels"] = env.step(td)["next", "pixels"]
    start = env.reset(raw)

    def cost(iterations: int) -> float:
        total = 0.0
        for seed in range(5):
            planner = VisualCEMPlanner(env, planning_horizon=1, optim_steps=iterations, num_candidates=32, top_k=4,
                                       seed=seed)
            planner(start.clone())
            total -= float(planner.imagine(start.clone(), planner.last_plan)["next", "reward"].sum())
        return total / 5

    costs = [cost(i) for i in (1, 2, 4)]
    assert costs[0] > costs[1] > costs[2], costs
