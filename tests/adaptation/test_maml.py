"""MAML meta-steps: exact meta-gradients on a toy model, real batches, non-finite stops, the training loop."""

from __future__ import annotations

import copy
import functools
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from evf_rl.adaptation import MAMLUpdate, adapt_parameters, finetune, task_indices
from evf_rl.adaptation.maml import disjoint_task_support, finetune_rule
from evf_rl.data import EpisodicDataset
from evf_rl.data.synthetic import write_synthetic_dataset
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss
from evf_rl.training import NonFiniteLossError

S = 16


# ---------------------------------------------------------------- a 1-parameter model, exact maths
class _ToyModel(nn.Module):
    def __init__(self, w: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor(w, dtype=torch.float64))


class _ToyLoss(nn.Module):
    """L(w) = mean((w·a - y)²) over items and time, with a = action[..., 0] and y = pixels (one value per frame)."""

    def __init__(self, w: float) -> None:
        super().__init__()
        self.world_model = _ToyModel(w)
        self.tensor_keys = SimpleNamespace(dataset_size="dataset_size")

    def set_step(self, step: int) -> None:
        pass

    def forward(self, td):
        a, y = td["query", "action"][..., 0], td["query", "pixels"].flatten(2).mean(-1)
        return TensorDict({"loss_mse": (self.world_model.w * a - y).pow(2).mean()}, [])


def _toy_batch(seed=0, K=2, per_task=2, M=3, T=4):
    g = torch.Generator().manual_seed(seed)
    B = K * per_task
    f64 = dict(dtype=torch.float64, generator=g)
    # queries at frames [0, T), [T, 2T), ...; every support set after them: all disjoint, item 0's is used
    q_start = (torch.arange(B) % per_task) * T
    s_start = per_task * T + torch.arange(M).repeat(B, 1) * T
    return TensorDict({
        "object_id": torch.arange(K).repeat_interleave(per_task),
        "dataset_size": torch.full((B,), 5.0),
        "query": {"pixels": torch.randn(B, T, 1, 1, 1, **f64), "action": torch.randn(B, T, 1, **f64),
                  "start": q_start},
        "support": {"pixels": torch.randn(B, M, T, 1, 1, 1, **f64).repeat_interleave(1, 0),
                    "action": torch.randn(B, M, T, 1, **f64), "start": s_start},
    }, [B])


def _toy_meta_objective(w, batch, alpha, steps, second_order):
    """Hand-computed meta-gradient (quadratic losses) and meta-objective of the toy."""
    grads, objective = [], []
    for idx in task_indices(batch["object_id"]):
        a_s, y_s = batch["support", "action"][idx[0], ..., 0], batch["support", "pixels"][idx[0]].flatten(2).mean(-1)
        a_q, y_q = batch["query", "action"][idx, ..., 0], batch["query", "pixels"][idx].flatten(2).mean(-1)
        fast, jac = w, 1.0
        for _ in range(steps):
            fast = fast - alpha * (2 * a_s * (fast * a_s - y_s)).mean()
            jac = jac * (1 - alpha * (2 * a_s**2).mean())  # d fast / d w (Ls'' is constant)
        dq = (2 * a_q * (fast * a_q - y_q)).mean()
        grads.append(dq * (jac if second_order else 1.0))
        objective.append((fast * a_q - y_q).pow(2).mean())
    return float(torch.stack(grads).mean()), float(torch.stack(objective).mean())


@pytest.mark.parametrize("first_order", [True, False])
@pytest.mark.parametrize("inner_steps", [1, 2])
def test_toy_meta_gradient_matches_the_hand_computed_one(first_order, inner_steps):
    batch, w0, alpha = _toy_batch(), 0.3, 0.1
    loss = _ToyLoss(w0)
    update = MAMLUpdate(loss, torch.optim.SGD(loss.world_model.parameters(), lr=1.0), inner_optimizer="sgd",
                        inner_steps=inner_steps, inner_lr=alpha, first_order=first_order, track_adaptation=True)
    out = update(batch, step=0)
    meta_grad = w0 - float(loss.world_model.w.detach())  # SGD with lr 1: the step is the meta-gradient
    expected, objective = _toy_meta_objective(torch.tensor(w0, dtype=torch.float64), batch, alpha, inner_steps,
                                              second_order=not first_order)
    assert meta_grad == pytest.approx(expected, rel=1e-9)
    assert float(out["loss"]) == pytest.approx(objective, rel=1e-9)
    assert int(out["num_tasks"]) == 2
    if not first_order:  # second order is the true derivative of the meta-objective: finite differences agree
        eps = 1e-6
        fd = (_toy_meta_objective(torch.tensor(w0 + eps, dtype=torch.float64), batch, alpha, inner_steps, True)[1]
              - _toy_meta_objective(torch.tensor(w0 - eps, dtype=torch.float64), batch, alpha, inner_steps, True)[1])
        assert meta_grad == pytest.approx(fd / (2 * eps), rel=1e-6)
        fo, _ = _toy_meta_objective(torch.tensor(w0, dtype=torch.float64), batch, alpha, inner_steps, False)
        assert abs(meta_grad - fo) > 1e-3 * abs(fo)  # the inner Hessian really enters


def test_toy_non_finite_losses_stop_before_any_update():
    for where in ("query", "support"):
        batch, loss = _toy_batch(), _ToyLoss(0.3)
        batch[where, "pixels"][2] = float("nan")  # the first item of the second task (whose support is used)
        update = MAMLUpdate(loss, torch.optim.SGD(loss.world_model.parameters(), lr=1.0), inner_steps=2,
                            first_order=False)
        with pytest.raises(NonFiniteLossError, match=f"non-finite MAML {'outer' if where == 'query' else 'inner'}"):
            update(batch, step=3)
        assert float(loss.world_model.w.detach()) == 0.3 and loss.world_model.w.grad is None


def test_task_indices_groups_by_object_in_order():
    assert [t.tolist() for t in task_indices(torch.tensor([5, 5, 2, 2, 2, 9]))] == [[0, 1], [2, 3, 4], [5]]


# ---------------------------------------------------------------- the real model on real batches
@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = write_synthetic_dataset(tmp_path_factory.mktemp("maml-data"), objects=4, unseen=1,
                                   pushes_per_object=3, image_size=S)
    return EpisodicDataset(root, split="seen", clip_length=3, support_size=2, support_length=3,
                           with_actions=True, objects_per_batch=2, seed=0)


def _savp(seed=0):
    torch.manual_seed(seed)
    return make_world_model("savp", action_dim=4, image_size=S, ngf=4, nef=4, z_dim=2)


def _meta_step(model, batch, *, first_order, inner_steps=1, inner_lr=0.05, seed=0, inner_optimizer="sgd"):
    """One meta-step with SGD(lr=1) on a copy: returns the meta-gradient per parameter and the output."""
    model = copy.deepcopy(model)
    before = {k: p.detach().clone() for k, p in model.named_parameters()}
    update = MAMLUpdate(SetELBOLoss(model), torch.optim.SGD(model.parameters(), lr=1.0), inner_steps=inner_steps,
                        inner_lr=inner_lr, inner_optimizer=inner_optimizer, first_order=first_order)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)  # the same z noise for both orders
        out = update(batch, step=0)
    return {k: before[k] - p.detach() for k, p in model.named_parameters()}, out


def test_first_and_second_order_update_the_meta_parameters_and_differ(dataset):
    model, batch = _savp(), dataset.sample(2, generator=np.random.default_rng(0))  # 2 tasks of one query each
    assert len(task_indices(batch["object_id"])) == 2
    g_fo, out_fo = _meta_step(model, batch, first_order=True)
    g_so, out_so = _meta_step(model, batch, first_order=False)
    for out in (out_fo, out_so):
        assert all(torch.isfinite(v).all() for v in out.values())
        assert {"loss", "loss_reconstruction", "loss_kl_z", "inner_loss_before", "meta_grad_norm"} <= set(out.keys())
    for g in (g_fo, g_so):
        assert sum(bool(d.abs().sum() > 0) for d in g.values()) > len(g) // 2
    # Same batch, same noise, same adapted weights (identical outer loss): only the Hessian term differs.
    assert float(out_fo["loss"]) == pytest.approx(float(out_so["loss"]), rel=1e-5)
    diff = torch.cat([(g_so[k] - g_fo[k]).flatten() for k in g_fo]).norm()
    assert diff > 1e-4 * torch.cat([g.flatten() for g in g_fo.values()]).norm()


def test_maml_meta_trains_an_evf_model_including_its_encoder(dataset):
    torch.manual_seed(0)
    model = make_world_model("evf", action_dim=4, image_size=S, ngf=4, nef=4, z_dim=2, context_dim=2,
                             encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=4, encoder_hidden_dim=4)
    g, out = _meta_step(model, dataset.sample(2, generator=np.random.default_rng(2)), first_order=True)
    assert torch.isfinite(out["loss"]) and float(out["loss_kl_context"]) > 0
    assert any(bool(d.abs().sum() > 0) for k, d in g.items() if k.startswith("context_source.encoder."))


def test_inner_adaptation_lowers_the_query_loss_on_average(dataset):
    model = _savp(1)
    loss = SetELBOLoss(model)
    batch = dataset.sample(4, generator=np.random.default_rng(1))
    gains = []
    for idx in task_indices(batch["object_id"]):
        first = int(idx[0])
        support = TensorDict({"pixels": batch["support", "pixels"][first], "action": batch["support", "action"][first]},
                             [batch["support", "pixels"].shape[1]])
        fast, _ = adapt_parameters(loss, support, inner_steps=1, inner_lr=0.05, optimizer="sgd")
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            torch.manual_seed(5)
            before = float(loss(batch[idx])["loss_reconstruction"])
            torch.manual_seed(5)
            with fast.to_module(model):
                after = float(loss(batch[idx])["loss_reconstruction"])
        gains.append(before - after)
    assert np.mean(gains) > 0, gains


def test_missing_support_actions_are_named(dataset):
    batch = dataset.sample(2, generator=np.random.default_rng(0)).exclude(("support", "action"))
    model = _savp()
    update = MAMLUpdate(SetELBOLoss(model), torch.optim.SGD(model.parameters(), lr=1.0))
    with pytest.raises(ValueError, match=r"\('support', 'action'\).*with_actions=True"):
        update(batch, step=0)


def test_train_loop_runs_maml_as_make_update(dataset, tmp_path):
    from evf_rl.config import preset
    from evf_rl.training import load_checkpoint, train

    cfg = preset("debug", model="savp")
    cfg.model.image_size, cfg.model.ngf, cfg.model.z_dim = S, 4, 2
    cfg.data.clip_length = cfg.data.support_length = 3
    cfg.data.support_size, cfg.data.batch_size, cfg.data.objects_per_batch = 2, 2, 2
    cfg.data.support_actions = True
    cfg.optim.steps, cfg.log.gif_every, cfg.log.log_every, cfg.log.checkpoint_every = 1, 0, 1, 1
    make_update = functools.partial(MAMLUpdate, inner_steps=1, inner_lr=1e-2, first_order=True)
    result = train(cfg, data=dataset.path, out=tmp_path / "run", progress=False, make_update=make_update)
    assert result.steps == 1 and np.isfinite(result.final_metrics["loss"])
    assert "inner_loss_before" in result.final_metrics
    assert load_checkpoint(result.checkpoint)["step"] == 1


# ---------------------------------------------------------------- the inner rule is the test-time rule
def _toy_adam_objective(w, batch, lr, steps):
    """Meta-objective of the toy with a fresh Adam (torch's defaults) as the inner loop, by hand."""
    objective = []
    for idx in task_indices(batch["object_id"]):
        a_s, y_s = batch["support", "action"][idx[0], ..., 0], batch["support", "pixels"][idx[0]].flatten(2).mean(-1)
        a_q, y_q = batch["query", "action"][idx, ..., 0], batch["query", "pixels"][idx].flatten(2).mean(-1)
        fast, m, v = w, 0.0, 0.0
        for t in range(1, steps + 1):
            g = (2 * a_s * (fast * a_s - y_s)).mean()
            m, v = 0.9 * m + 0.1 * g, 0.999 * v + 0.001 * g * g
            fast = fast - lr / (1 - 0.9**t) * m / (v.sqrt() / (1 - 0.999**t) ** 0.5 + 1e-8)
        objective.append((fast * a_q - y_q).pow(2).mean())
    return float(torch.stack(objective).mean())


def test_toy_adam_inner_loop_second_order_meta_gradient_is_the_true_derivative():
    batch, w0, lr, steps = _toy_batch(seed=1), 0.3, 0.1, 3
    grads = {}
    for first_order in (False, True):
        loss = _ToyLoss(w0)
        update = MAMLUpdate(loss, torch.optim.SGD(loss.world_model.parameters(), lr=1.0), inner_steps=steps,
                            inner_lr=lr, first_order=first_order)
        assert update.inner_optimizer == "adam"  # the default: finetune's rule
        out = update(batch, step=0)
        grads[first_order] = w0 - float(loss.world_model.w.detach())
        assert float(out["loss"]) == pytest.approx(_toy_adam_objective(torch.tensor(w0, dtype=torch.float64),
                                                                       batch, lr, steps), rel=1e-9)
    eps = 1e-6
    fd = (_toy_adam_objective(torch.tensor(w0 + eps, dtype=torch.float64), batch, lr, steps)
          - _toy_adam_objective(torch.tensor(w0 - eps, dtype=torch.float64), batch, lr, steps)) / (2 * eps)
    assert grads[False] == pytest.approx(fd, rel=1e-5)
    assert abs(grads[False] - grads[True]) > 1e-3 * abs(grads[True])  # differentiating through Adam matters


def test_adam_inner_loop_reproduces_finetune(dataset):
    """Meta-training's inner loop and the test-time adaptation (finetune) give the same adapted weights."""
    model = _savp(2).eval()
    batch = dataset.sample(2, generator=np.random.default_rng(3))
    support = TensorDict({"pixels": batch["support", "pixels"][0], "action": batch["support", "action"][0]}, [2])
    # 2 steps: the second uses Adam's moment state and bias corrections; the weights then agree to
    # float rounding (later steps can amplify rounding through ReLU kinks)
    steps, lr = 2, 1e-3
    adapted = finetune(model, support, steps=steps, lr=lr, beta=1e-3, generator=torch.Generator().manual_seed(7))
    seed = int(torch.randint(0, 2**62, (1,), generator=torch.Generator().manual_seed(7)))  # finetune's noise seed
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        fast, losses = adapt_parameters(SetELBOLoss(model, beta=1e-3), support, inner_steps=steps, inner_lr=lr)
    assert len(losses) == steps
    ref, start = dict(adapted.named_parameters()), dict(model.named_parameters())
    moved = 0
    for key, value in fast.items(include_nested=True, leaves_only=True):
        name = ".".join(key) if isinstance(key, tuple) else key
        torch.testing.assert_close(value.detach(), ref[name].detach(), rtol=1e-5, atol=1e-7)
        moved += int(not torch.equal(value.detach(), start[name].detach()))
    assert moved > len(ref) // 2


def test_finetune_rule_reads_the_meta_config():
    from evf_rl.config import MetaConfig
    import dataclasses

    meta = dataclasses.asdict(MetaConfig(algorithm="fomaml", inner_steps=4, inner_lr=2e-3))
    assert finetune_rule(meta) == {"steps": 4, "lr": 2e-3}
    assert finetune_rule(dataclasses.asdict(MetaConfig())) is None  # not meta-trained
    old = {"algorithm": "maml", "inner_steps": 2, "inner_lr": 5.0}  # saved before the inner loop was Adam
    assert finetune_rule(old) is None


# ---------------------------------------------------------------- adaptation support vs the task's queries
def test_adaptation_support_is_disjoint_from_every_query_of_its_task(dataset, monkeypatch):
    import evf_rl.adaptation.maml as maml_mod

    o = dataset.object_ids[0]
    # item 0: query [0, 3), support [12, 15) [20, 23); item 1: query [12, 15), inside item 0's support,
    # and support [24, 27) [30, 33), disjoint from both queries. Item 0's support may not be used.
    batch = dataset.load([o, o], [0, 12], [[12, 20], [24, 30]])
    seen = []
    real = maml_mod.adapt_parameters

    def spy(loss_fn, support, **kw):
        seen.append(support["pixels"].clone())
        return real(loss_fn, support, **kw)

    monkeypatch.setattr(maml_mod, "adapt_parameters", spy)
    model = _savp()
    update = MAMLUpdate(SetELBOLoss(model), torch.optim.SGD(model.parameters(), lr=1e-3), inner_steps=1)
    out = update(batch, step=0)
    assert len(seen) == 1 and torch.equal(seen[0], batch["support", "pixels"][1])
    assert int(out["dropped_queries"]) == 0 and torch.isfinite(out["loss"])


def test_sampled_tasks_never_adapt_on_their_queries(tmp_path):
    root = write_synthetic_dataset(tmp_path, objects=3, unseen=0, pushes_per_object=2, image_size=S)
    ds = EpisodicDataset(root, split="seen", clip_length=6, support_size=2, support_length=6, with_actions=True,
                         objects_per_batch=2, seed=0)
    update = MAMLUpdate(SetELBOLoss(_savp()), torch.optim.SGD(_savp().parameters(), lr=1.0))
    old_rule_overlaps = 0
    for i in range(30):
        batch = ds.sample(6, generator=i)
        q, s = batch["query", "start"], batch["support", "start"]
        for idx in task_indices(batch["object_id"]):
            first, kept = update._choose_support(batch, idx)
            for k in kept.tolist():
                assert ((s[first] + 6 <= q[k]) | (s[first] >= q[k] + 6)).all(), (i, first, k)
            old_rule_overlaps += int(any(not ((s[int(idx[0])] + 6 <= q[k]) | (s[int(idx[0])] >= q[k] + 6)).all()
                                         for k in idx.tolist()))
    assert old_rule_overlaps > 0  # the first item's support set (the old rule) does overlap other queries


def test_queries_that_every_support_set_overlaps_are_left_out():
    j, keep = disjoint_task_support(torch.tensor([0, 12]), 4, torch.tensor([[12, 20, 28], [0, 20, 28]]), 4)
    assert j == 0 and keep.tolist() == [True, False]  # a tie: the first; item 1's query is inside it
    batch = _toy_batch(K=1, per_task=2)
    batch["query", "start"] = torch.tensor([0, 12])
    batch["support", "start"] = torch.tensor([[12, 20, 28], [0, 20, 28]])
    outs = []
    for td in (batch, batch[[0]]):
        loss = _ToyLoss(0.3)
        outs.append(MAMLUpdate(loss, torch.optim.SGD(loss.world_model.parameters(), lr=1.0), inner_steps=2,
                               inner_lr=0.1)(td, step=0))
    assert int(outs[0]["dropped_queries"]) == 1 and int(outs[1]["dropped_queries"]) == 0
    assert float(outs[0]["loss"]) == pytest.approx(float(outs[1]["loss"]), rel=1e-12)


def test_tasks_of_several_items_need_clip_starts():
    loss = _ToyLoss(0.3)
    update = MAMLUpdate(loss, torch.optim.SGD(loss.world_model.parameters(), lr=1.0), inner_steps=1)
    with pytest.raises(ValueError, match=r"\('query', 'start'\).*disjoint"):
        update(_toy_batch().exclude(("query", "start")), step=0)
    out = update(_toy_batch(per_task=1).exclude(("query", "start"), ("support", "start")), step=0)
    assert int(out["num_tasks"]) == 2  # one item per task: its own support is disjoint from its query


# ---------------------------------------------------------------- from scratch, CLI, evaluation's rule
def test_cli_meta_trains_from_scratch_and_evaluate_adapts_with_its_rule(tiny_dataset, tmp_path, capsys):
    import json

    from evf_rl.cli import build_parser, main
    from evf_rl.evaluation.adaptation_rule import resolve_adaptation_rule
    from evf_rl.training import load_checkpoint

    run = tmp_path / "maml"
    rc = main(["train", "--data", str(tiny_dataset), "--model", "savp", "--preset", "debug", "--out", str(run),
               "--steps", "2", "--meta", "fomaml", "--inner-steps", "2", "--inner-lr", "1e-3",
               "--objects-per-batch", "2", "--threads", "1"])  # no --init-from: from scratch
    assert rc == 0
    assert "adam, 2 steps at lr 0.001" in capsys.readouterr().out
    state = load_checkpoint(run)
    assert state["step"] == 2 and np.isfinite(state["metrics"]["loss"]) and "dropped_queries" in state["metrics"]
    assert state["config"]["meta"] == {"algorithm": "fomaml", "inner_optimizer": "adam", "inner_steps": 2,
                                       "inner_lr": 1e-3}
    assert json.loads((run / "summary.json").read_text())["init_from"] is None

    def resolve(*runs, flags=()):
        args = build_parser().parse_args(["evaluate", "--data", str(tiny_dataset), "--out", str(tmp_path / "e"),
                                          "--runs", *map(str, runs), *flags])
        warnings = resolve_adaptation_rule(args)
        return (args.finetune_steps, args.finetune_lr), warnings

    assert resolve(run) == ((2, 1e-3), [])  # the run's own inner rule
    (steps_lr, warnings) = resolve(run, flags=["--finetune-steps", "50", "--finetune-lr", "5e-4"])
    assert steps_lr == (50, 5e-4) and len(warnings) == 1 and "meta-trained with 2 Adam steps" in warnings[0]
    # a run meta-trained before the inner loop was Adam (SGD): evaluation cannot match it, and says so
    old = copy.deepcopy(state)
    del old["config"]["meta"]["inner_optimizer"]
    (tmp_path / "old").mkdir()
    torch.save(old, tmp_path / "old" / "checkpoint.pt")
    steps_lr, warnings = resolve(tmp_path / "old")
    assert steps_lr == (50, 5e-4) and "SGD inner loop" in warnings[0]
    # plain SAVP (SAVP-F, the paper's 50 steps) next to a MAML run with another rule: separate calls
    plain = copy.deepcopy(state)
    plain["config"]["meta"]["algorithm"] = "none"
    (tmp_path / "plain").mkdir()
    torch.save(plain, tmp_path / "plain" / "checkpoint.pt")
    assert resolve(tmp_path / "plain") == ((50, 5e-4), [])
    with pytest.raises(ValueError, match="separate calls"):
        resolve(tmp_path / "plain", run)
