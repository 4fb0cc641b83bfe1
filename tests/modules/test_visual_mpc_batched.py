"""VisualMPCPolicy's parts, its plans against recorded ones, and batched planning (one planner call)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import InitTracker, SerialEnv, TransformedEnv

from evf_rl.envs.pushing_env import PushingEnv
from evf_rl.modules import make_world_model
from evf_rl.modules.planners import CEMSettings, MPCKeys, PlanningContext, SupportSet, VisualMPCPolicy
from evf_rl.modules.planners.settings import policy_parts

BUDGET = dict(planning_horizon=2, num_candidates=16, top_k=4, optim_steps=2)
START = {"init_object_pose": [0.0, 0.01, 0.3], "goal_pose": [0.04, 0.0, 0.3]}

# Recorded with the policy as it was before it was split into parts and batched (a loop per env, the
# planner's own generator re-seeded per env): (action, imagined reward of the chosen push, stop) per replan.
RECORDED = {
    "evf": [([-0.4462171792984009, 1.0], -0.007906384766101837, False),
            ([0.6176058650016785, -1.0], -0.009203635156154633, False),
            ([-0.24199162423610687, 0.055606916546821594], -0.011327262036502361, False)],
    "evf_online": [([-0.2616683542728424, 1.0], -0.008212212473154068, False),
                   ([0.5339762568473816, -0.4176621735095978], -0.007189387455582619, False),
                   ([0.3645184338092804, -0.07876455783843994], -0.008014542050659657, False)],
    "savp_noop": [([-0.3385733962059021, 0.9388028979301453], -0.008084726519882679, False),
                  ([-1.0, 0.42021340131759644], -0.007671350613236427, True),
                  ([0.3490210771560669, -0.1284281611442566], -0.012380923144519329, False)],
    "oracle": [([0.5228604674339294, -1.0], -0.007567612919956446, False),
               ([-1.0, 0.6277116537094116], -0.010739326477050781, False)],
}


def _tiny(kind: str, **kwargs):
    torch.manual_seed(0)
    return make_world_model(kind, action_dim=4, image_size=32, ngf=4, z_dim=2, nef=4, **kwargs).eval()


def _support() -> torch.Tensor:
    return torch.randint(0, 256, (2, 10, 3, 32, 32), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))


def _env(object_id: int = 3):
    return TransformedEnv(PushingEnv(image_size=32, object_id=object_id, seed=0), InitTracker())


def _episode(policy, pushes: int) -> list:
    env = _env()
    td = env.reset(TensorDict({k: torch.tensor(v) for k, v in START.items()}, []))
    out = []
    for _ in range(pushes):
        td = policy(td)
        out.append((td["action"].tolist(), float(policy.last_imagined_reward.sum()), bool(td["mpc_stop"].any())))
        td = env.step(td)["next"]
    env.close()
    return out


def _policies():
    yield "evf", VisualMPCPolicy(_tiny("evf"), support=_support(), seed=0, **BUDGET)
    # the same model, its parts composed explicitly
    yield "evf_online", VisualMPCPolicy(_tiny("evf"), planner=CEMSettings(**BUDGET), support=SupportSet(online=True),
                                        context=PlanningContext("encoder"), seed=5)
    yield "savp_noop", VisualMPCPolicy(_tiny("savp"), noop_check=True, seed=0, **BUDGET)
    yield "oracle", VisualMPCPolicy(_tiny("oracle", context_dim=4), seed=0, **BUDGET)


def test_the_plans_are_the_recorded_ones():
    for name, policy in _policies():
        got = _episode(policy, len(RECORDED[name]))
        for (action, reward, stop), (want_a, want_r, want_stop) in zip(got, RECORDED[name]):
            torch.testing.assert_close(torch.tensor(action), torch.tensor(want_a), atol=1e-4, rtol=0, msg=name)
            assert reward == pytest.approx(want_r, rel=1e-4, abs=1e-7), name
            assert stop == want_stop, name


def test_a_batch_of_envs_is_planned_in_one_call_as_each_env_alone(monkeypatch):
    goals = torch.tensor([[0.04, 0.0, 0.0], [-0.03, 0.03, 1.0]])
    env = SerialEnv(2, [lambda: _env(3), lambda: _env(8)])
    wm = _tiny("evf")
    batched = VisualMPCPolicy(wm, online_support=True, seed=7, **BUDGET)
    batched.set_support(_support()[:1], index=1)  # env 1 has a given video, env 0 none
    calls = []
    search = batched.planner.search

    def spy(td, **kwargs):
        calls.append(td.batch_size)
        return search(td, **kwargs)

    monkeypatch.setattr(batched.planner, "search", spy)
    td = env.reset(TensorDict({"goal_pose": goals}, [2]))
    observations, actions = [], []
    for _ in range(3):
        observations.append(td.clone())
        td = batched(td)
        actions.append(td["action"].clone())
        td = env.step(td)["next"]
    env.close()
    assert calls == [torch.Size([2])] * 3  # one search per replan, both envs in it
    assert batched.support_size(0) == 2 and batched.support_size(1) == 3  # each env's own pushes
    for i in range(2):  # env i alone: the same seed stream (seed + 1000 * i) and support set
        alone = VisualMPCPolicy(wm, online_support=True, seed=7 + 1000 * i, **BUDGET)
        if i == 1:
            alone.set_support(_support()[:1])
        for obs, want in zip(observations, actions):
            got = alone(obs[i].clone())["action"]
            torch.testing.assert_close(got, want[i], atol=1e-5, rtol=0)


def test_an_env_out_of_view_does_not_stop_the_others():
    env = _env()
    td = env.reset(TensorDict({k: torch.tensor(v) for k, v in START.items()}, []))
    batch = torch.stack([td, td.clone()])
    from evf_rl.modules.planners import object_mask

    mask = object_mask(batch["pixels"][1], batch["pusher_mask"][1])[0]
    batch["pixels"][1][:, mask] = batch["pixels"][1][:, 0, 0][:, None]  # env 1: the object painted away
    policy = VisualMPCPolicy(_tiny("savp"), seed=0, **BUDGET)
    out = policy(batch)
    assert out["mpc_stop"].flatten().tolist() == [False, True] and policy.out_of_view == 1
    assert out["action"][1].abs().sum() == 0 and out["action"][0].abs().sum() > 0
    alone = VisualMPCPolicy(_tiny("savp"), seed=0, **BUDGET)(td.clone())["action"]
    torch.testing.assert_close(out["action"][0], alone, atol=1e-5, rtol=0)
    env.close()


def test_the_flat_options_of_0_1_map_to_the_parts():
    planner, support, context, keys = policy_parts(
        None, None, None, None, {"planning_horizon": 1, "top_k": 3, "online_support": True, "max_support": 2,
                                 "support_length": 5, "goal_key": "goal", "properties_key": "props"})
    assert (planner.planning_horizon, planner.top_k, planner.num_candidates) == (1, 3, 200)
    assert (support.online, support.max_support, support.length) == (True, 2, 5)
    assert keys == MPCKeys(goal="goal") and context.properties_key == "props"
    with pytest.raises(TypeError, match="unexpected arguments \\['z_mode'\\]"):
        VisualMPCPolicy(_tiny("savp"), z_mode="zero")
    with pytest.raises(TypeError, match="SupportSet's options"):
        VisualMPCPolicy(_tiny("evf"), support=SupportSet(), online_support=True)
    with pytest.raises(TypeError, match="MPCKeys"):
        MPCKeys.from_options(goal="goal")
    with pytest.raises(ValueError, match="does not fit"):
        VisualMPCPolicy(_tiny("savp"), context=PlanningContext("encoder"))
    with pytest.raises(ValueError, match="move the model"):
        VisualMPCPolicy(_tiny("savp"), device="meta")


@pytest.mark.slow
def test_compile_plans_as_eager():
    """torch.compile of the imagination step (inductor on a CPU: minutes) gives the same push."""
    env = _env()
    td = env.reset(TensorDict({k: torch.tensor(v) for k, v in START.items()}, []))
    budget = dict(planning_horizon=1, num_candidates=8, top_k=2, optim_steps=1)
    eager = VisualMPCPolicy(_tiny("savp"), seed=0, **budget)(td.clone())["action"]
    compiled = VisualMPCPolicy(_tiny("savp"), seed=0, compile=True, **budget)(td.clone())["action"]
    torch.testing.assert_close(compiled, eager, atol=1e-4, rtol=0)
    env.close()


def test_planning_context_resolves_its_source_from_the_model_and_refuses_a_misfit():
    from evf_rl.modules.planners.planning_context import PlanningContext

    assert PlanningContext().bind(None).source == "none"  # the simulator
    assert PlanningContext().bind(_tiny("savp")).source == "none"
    assert PlanningContext().bind(_tiny("evf")).source == "encoder"
    oracle = PlanningContext().bind(_tiny("oracle"))
    assert oracle.source == "oracle" and oracle.privileged_keys == ["object_properties", "object_pose"]
    with pytest.raises(ValueError, match="source 'oracle' does not fit a 'none' model"):  # SAVP has no c
        PlanningContext("oracle").bind(_tiny("savp"))
    with pytest.raises(ValueError, match="expected 'auto', 'encoder', 'oracle' or 'none'"):
        PlanningContext("pixels")
