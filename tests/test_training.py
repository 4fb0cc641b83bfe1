"""The training loop: end to end on the debug preset, exact resume, non-finite stop, checkpoints."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from evf_rl.config import preset
from evf_rl.evaluation.plots import preview_gif
from evf_rl.training import (
    CHECKPOINT_NAME,
    ELBOUpdate,
    NonFiniteLossError,
    load_checkpoint,
    load_world_model,
    train,
)


def _debug(kind="evf", steps=4):
    cfg = preset("debug", model=kind)
    cfg.optim.steps = steps
    cfg.log.checkpoint_every = 2
    cfg.log.gif_every = 0
    cfg.log.log_every = 2
    return cfg


@pytest.mark.parametrize("kind", ["evf", "savp"])
def test_debug_training_writes_checkpoint_and_logs(tiny_dataset, tmp_path, kind):
    cfg = _debug(kind)
    cfg.log.gif_every = 4
    result = train(cfg, data=tiny_dataset, out=tmp_path / "run", progress=False, preview_writer=preview_gif)
    assert result.steps == 4 and result.checkpoint.is_file()
    state = load_checkpoint(tmp_path / "run")
    assert state["step"] == 4 and state["model_hparams"]["kind"] == kind
    assert (tmp_path / "run" / "previews" / "step_0000004.gif").stat().st_size > 0
    assert any((tmp_path / "run" / "logs").rglob("loss.csv"))
    model = load_world_model(tmp_path / "run")
    assert not model.training
    for k in ("loss", "loss_reconstruction", "loss_kl_z", "loss_kl_context"):
        assert k in result.final_metrics


def test_twins_pushed_alike_train_with_the_twin_difference_term(paired_twins_dataset, tmp_path):
    cfg = _debug("oracle", steps=2)
    cfg.data.objects_per_batch, cfg.data.pair_twins, cfg.loss.twin_weight = 2, True, 1.0
    cfg.data.train_split = cfg.data.eval_split = "seen"
    result = train(cfg, data=paired_twins_dataset[0], out=tmp_path / "run", progress=False)
    assert result.steps == 2 and result.final_metrics["loss_twin"] > 0
    assert load_checkpoint(tmp_path / "run")["config"]["data"]["pair_twins"]


def test_a_two_stage_evf_trains_on_end_to_end_from_its_run(paired_twins_dataset, tmp_path):
    """--init-from a two_stage_world_model run: the model options that make its hparams (c's size, the
    tracking encoder reading the query, c's mean) rebuild it exactly, and training starts from its weights."""
    from evf_rl.checkpoints import save_checkpoint
    from evf_rl.modules import TrackingExperienceEncoder, make_world_model, two_stage_world_model

    cfg = _debug("evf", steps=1)
    cfg.data.objects_per_batch, cfg.data.pair_twins, cfg.loss.twin_weight = 2, True, 1.0
    cfg.data.train_split = cfg.data.eval_split = "seen"
    m = cfg.model
    torch.manual_seed(0)
    oracle = make_world_model(**{**m.world_model_kwargs(action_dim=4, properties_dim=4), "kind": "oracle",
                                 "context_dim": 4, "oracle_frame": "image"})
    enc = TrackingExperienceEncoder(context_dim=4, image_size=m.image_size, feature_dim=m.encoder_feature_dim,
                                    hidden_dim=m.encoder_hidden_dim, query_frames=2)
    two_stage = two_stage_world_model(oracle, enc)
    (tmp_path / "two-stage").mkdir()
    save_checkpoint(tmp_path / "two-stage" / CHECKPOINT_NAME, model=two_stage, optimizer=None, step=0, config=cfg)
    with pytest.raises(ValueError, match="differs"):  # the preset's EVF is another model
        train(cfg, data=paired_twins_dataset[0], out=tmp_path / "plain", init_from=tmp_path / "two-stage",
              progress=False)
    m.context_dim, m.context_mode, m.context_query, m.experience_encoder = 4, "mean", True, "track"
    cfg.optim.lr = 1e-12  # one step that barely moves: the weights it ends with are the two-stage run's
    train(cfg, data=paired_twins_dataset[0], out=tmp_path / "on", init_from=tmp_path / "two-stage", progress=False)
    trained = load_world_model(tmp_path / "on")
    assert trained.hparams["context_mode"] == "mean" and trained.hparams["experience_encoder"] == "track"
    for k, v in two_stage.state_dict().items():
        torch.testing.assert_close(trained.state_dict()[k], v, rtol=0, atol=1e-6)


def test_resume_ends_with_the_same_weights(tiny_dataset, tmp_path):
    straight = train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "a", progress=False)
    train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "b", steps=2, progress=False)
    resumed = train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "b", resume=True, progress=False)
    assert resumed.steps == straight.steps == 4
    a = load_checkpoint(straight.checkpoint)
    b = load_checkpoint(resumed.checkpoint)
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    # the resumed run's CSV holds each step once
    rows = (tmp_path / "b" / "logs").rglob("loss.csv")
    steps = [int(line.split(",")[0]) for f in rows for line in f.read_text().splitlines()]
    assert sorted(steps) == sorted(set(steps))


def test_lr_milestones_equal_a_resume_at_the_lower_rate(tiny_dataset, tmp_path):
    """--lr-milestones 2 over 4 steps = 2 steps, then --resume --lr lr/10; without them the run differs."""
    scheduled = _debug(steps=4)
    scheduled.optim.lr_milestones = (2,)
    a = train(scheduled, data=tiny_dataset, out=tmp_path / "scheduled", progress=False)
    train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "resumed", steps=2, progress=False)
    lowered = _debug(steps=4)
    lowered.optim.lr = scheduled.optim.lr * 0.1
    b = train(lowered, data=tiny_dataset, out=tmp_path / "resumed", resume=True, progress=False)
    constant = train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "constant", progress=False)
    wa, wb, wc = (load_checkpoint(r.checkpoint) for r in (a, b, constant))
    for k, v in wa["model"].items():
        assert torch.equal(v, wb["model"][k]), k
    assert any(not torch.equal(v, wc["model"][k]) for k, v in wa["model"].items())
    assert wa["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-4)
    lr_rows = [line.split(",") for f in (tmp_path / "scheduled" / "logs").rglob("lr.csv")
               for line in f.read_text().splitlines()]
    assert [(int(s), float(v)) for s, v in lr_rows] == [(2, pytest.approx(1e-3)), (4, pytest.approx(1e-4))]
    bad = _debug(steps=4)
    bad.optim.lr_milestones = (3, 1)
    with pytest.raises(ValueError, match="lr_milestones"):
        train(bad, data=tiny_dataset, out=tmp_path / "bad", progress=False)


def test_existing_run_needs_resume(tiny_dataset, tmp_path):
    train(_debug(steps=2), data=tiny_dataset, out=tmp_path / "r", progress=False)
    with pytest.raises(FileExistsError, match="resume"):
        train(_debug(steps=2), data=tiny_dataset, out=tmp_path / "r", progress=False)


class _NaNAt(ELBOUpdate):
    """An update whose loss turns NaN at step 3."""

    def __call__(self, batch, step):
        if step == 3:
            original = self.loss_fn.forward

            def nan_forward(td):
                out = original(td)
                out["loss_reconstruction"] = out["loss_reconstruction"] * float("nan")
                return out

            self.loss_fn.forward = nan_forward
        return super().__call__(batch, step)


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tiny_dataset, tmp_path):
    with pytest.raises(NonFiniteLossError, match="step 3"):
        train(_debug(steps=6), data=tiny_dataset, out=tmp_path / "r", progress=False, make_update=_NaNAt)
    state = load_checkpoint(tmp_path / "r")
    assert state["step"] == 2
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())


def test_corrupt_checkpoint_is_named(tmp_path):
    bad = tmp_path / CHECKPOINT_NAME
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=str(bad)):
        load_checkpoint(bad)
    with pytest.raises(FileNotFoundError, match="evf-rl train"):
        load_checkpoint(tmp_path / "missing")


def test_cli_train_debug_end_to_end(tiny_dataset, tmp_path):
    run = tmp_path / "cli"
    cmd = [sys.executable, "-m", "evf_rl.cli", "train", "--data", str(tiny_dataset), "--model", "evf",
           "--preset", "debug", "--out", str(run), "--steps", "3"]
    proc = subprocess.run([*cmd, "--progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "trained evf (debug) for 3 steps" in proc.stdout
    assert "3/3" in proc.stderr  # --progress draws the bar into a pipe too (default: only on a terminal)
    assert (run / CHECKPOINT_NAME).is_file() and (run / "summary.json").is_file()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "--resume" in again.stderr


def test_runs_saved_before_an_option_existed_still_resume_and_initialise(tiny_dataset, tmp_path):
    """A checkpoint without a later option's key means that option's default; any other change refuses."""
    train(_debug(steps=2), data=tiny_dataset, out=tmp_path / "old", progress=False)
    state = load_checkpoint(tmp_path / "old")
    del state["model_hparams"]["encoder_logvar_init"]  # as written before the option existed
    torch.save(state, tmp_path / "old" / CHECKPOINT_NAME)
    assert train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "old", resume=True, progress=False).steps == 4
    assert train(_debug(steps=1), data=tiny_dataset, out=tmp_path / "new", init_from=tmp_path / "old",
                 progress=False).steps == 1
    changed = _debug(steps=1)
    changed.model.ngf = 6  # another generator width: a different model
    with pytest.raises(ValueError, match="differs"):
        train(changed, data=tiny_dataset, out=tmp_path / "other", init_from=tmp_path / "old", progress=False)


def test_cli_resume_reads_the_runs_saved_config(tiny_dataset, tmp_path, capsys):
    """`train --resume --out RUN` needs no model flags: an oracle run resumes as an oracle."""
    from evf_rl.cli import main
    from evf_rl.training import load_checkpoint

    run = tmp_path / "oracle"
    common = ["train", "--data", str(tiny_dataset), "--out", str(run), "--threads", "1"]
    assert main([*common, "--model", "oracle", "--preset", "debug", "--oracle-frame", "object", "--steps", "2"]) == 0
    assert main([*common, "--resume", "--steps", "3"]) == 0
    assert "trained oracle (debug) for 3 steps" in capsys.readouterr().out
    state = load_checkpoint(run)
    assert state["step"] == 3 and state["config"]["model"]["oracle_frame"] == "object"
    assert main([*common, "--resume", "--model", "savp", "--steps", "4"]) == 2
    assert "--model savp differs" in capsys.readouterr().err
    # a lower learning rate from the resumed step on: Adam's saved state keeps its moments, not its rate
    assert load_checkpoint(run)["optimizer"]["param_groups"][0]["lr"] == 1e-3
    assert main([*common, "--resume", "--lr", "1e-5", "--steps", "4"]) == 0
    state = load_checkpoint(run)
    assert state["step"] == 4 and state["optimizer"]["param_groups"][0]["lr"] == 1e-5
    assert state["config"]["optim"]["lr"] == 1e-5 and state["optimizer"]["state"]


def test_bf16_autocast_trains_finite_with_float32_weights(tiny_dataset, tmp_path):
    from evf_rl.config import preset
    from evf_rl.training import load_checkpoint, train

    cfg = preset("debug", model="evf")
    cfg.log.gif_every = 0
    cfg.precision = "bf16"
    result = train(cfg, data=tiny_dataset, out=tmp_path / "bf16", steps=2, progress=False)
    assert np.isfinite(result.final_metrics["loss"])
    state = load_checkpoint(tmp_path / "bf16")
    assert all(v.dtype == torch.float32 for v in state["model"].values() if v.is_floating_point())
    assert state["config"]["precision"] == "bf16"
    bad = preset("debug", model="evf")
    bad.precision = "fp8"
    with pytest.raises(ValueError, match="precision"):
        train(bad, data=tiny_dataset, out=tmp_path / "bad", steps=1, progress=False)


def test_weight_average_follows_the_hand_computed_warm_up_and_decay():
    """w: 0 -> 1 -> 3; the decays are min(0.5, 2/11) then min(0.5, 3/12): 2/11 and 1/4; from the 8th
    update on (9/18) the long-run 0.5."""
    from evf_rl.training.averaging import WeightAverage, warm_up_ema

    net = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        net.weight.zero_()
    average = WeightAverage(net, decay=0.5)
    assert average.module is not net and not any(p.requires_grad for p in average.module.parameters())
    assert average.updates == 0 and not average.module.training
    with torch.no_grad():
        net.weight.fill_(1.0)
    average.update_parameters(net)
    assert average.module.weight.item() == pytest.approx(9 / 11)  # 2/11 * 0 + 9/11 * 1
    net.weight.data.fill_(3.0)
    average.update_parameters(net)
    assert average.module.weight.item() == pytest.approx(0.25 * 9 / 11 + 0.75 * 3.0)
    state = average.checkpoint_state()
    assert set(state) == {"model", "updates", "decay"} and state["updates"] == 2  # the layout runs have written
    assert list(state["model"]) == ["weight"]  # the model's names: no "module." prefix, no n_averaged
    restored = WeightAverage(torch.nn.Linear(1, 1, bias=False), decay=0.5)
    restored.load_checkpoint_state(state)
    assert restored.updates == 2 and restored.module.weight.item() == average.module.weight.item()
    with pytest.raises(ValueError, match="decay must be in"):
        WeightAverage(net, decay=1.0)
    with pytest.raises(ValueError, match="missing"):
        restored.load_checkpoint_state({"model": state["model"]})
    f = warm_up_ema(0.5)
    assert f(torch.tensor(0.0), torch.tensor(1.0), 3).item() == pytest.approx(1 - 4 / 13)  # the 3rd update's
    assert f(torch.tensor(0.0), torch.tensor(1.0), 8).item() == 0.5  # 9/18: the long-run decay
    assert f(torch.tensor(5), torch.tensor(7), 1).item() == 7  # integer buffers take the model's value


def test_a_weight_average_is_a_run_of_its_own_and_resumes_exactly(tiny_dataset, tmp_path):
    """--ema-decay: the trained weights are those of a run without it; RUN/ema loads as a model whose
    weights are the average, differs from the trained ones, and resuming ends with the same average."""
    from evf_rl.evaluation.methods import methods_from_runs
    from evf_rl.training import EMA_RUN

    def averaged(steps=4):
        cfg = _debug(steps=steps)
        cfg.optim.ema_decay = 0.9
        return cfg

    plain = train(_debug(steps=4), data=tiny_dataset, out=tmp_path / "plain", progress=False)
    straight = train(averaged(), data=tiny_dataset, out=tmp_path / "a", progress=False)
    train(averaged(), data=tiny_dataset, out=tmp_path / "b", steps=2, progress=False)
    resumed = train(averaged(), data=tiny_dataset, out=tmp_path / "b", resume=True, progress=False)
    p, a, b = (load_checkpoint(r.checkpoint) for r in (plain, straight, resumed))
    for k, v in p["model"].items():
        assert torch.equal(v, a["model"][k]), k  # averaging does not change training
    assert a["ema"]["updates"] == b["ema"]["updates"] == 4
    for k, v in a["ema"]["model"].items():
        assert torch.equal(v, b["ema"]["model"][k]), k
    model = load_world_model(tmp_path / "a" / EMA_RUN)
    for k, v in model.state_dict().items():
        assert torch.equal(v, a["ema"]["model"][k]), k
    assert any(v.is_floating_point() and not torch.equal(v, a["model"][k]) for k, v in a["ema"]["model"].items())
    assert load_checkpoint(tmp_path / "a" / EMA_RUN)["step"] == 4
    [method] = methods_from_runs([tmp_path / "a" / EMA_RUN], device=torch.device("cpu"),
                                 bases=lambda kind, algorithm, run: ["EVF"])
    assert method.model.training is False
    assert "ema" not in p  # without --ema-decay a checkpoint keeps no average
    with pytest.raises(ValueError, match="no optimiser state.*--init-from"):
        train(averaged(), data=tiny_dataset, out=tmp_path / "a" / EMA_RUN, resume=True, progress=False)
    with pytest.raises(ValueError, match="ema_decay"):
        averaged().optim.__class__(ema_decay=1.5)


def _reference_average(model: torch.nn.Module, decay: float):
    """The hand-written average this project kept before ``AveragedModel``, verbatim: at the n-th update
    ``d = min(decay, (1 + n) / (10 + n))``, floating tensors ``lerp_`` towards the model's by ``1 - d``,
    integer buffers copied. Returns ``(state, update)``."""
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    updates = [0]

    def update(source: torch.nn.Module) -> None:
        n = updates[0] + 1
        d = min(decay, (1 + n) / (10 + n))
        current = source.state_dict()
        for name, tensor in state.items():
            if tensor.is_floating_point():
                tensor.lerp_(current[name].detach().to(tensor.dtype), 1.0 - d)
            else:
                tensor.copy_(current[name])
        updates[0] += 1

    return state, update


def test_weight_average_equals_the_warm_up_average_over_seeded_steps():
    """40 seeded Adam steps of a net with float and integer buffers (BatchNorm): the average equals the
    reference bit for bit after every step, through the warm-up (d < 0.75 until the 26th update) and
    after it, and a copy restored from the checkpoint's state mid-way ends with the same weights."""
    from evf_rl.training.averaging import WeightAverage

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4), torch.nn.Tanh(), torch.nn.Linear(4, 1))
    optimizer = torch.optim.Adam(net.parameters(), lr=0.05)
    reference, reference_update = _reference_average(net, 0.75)
    average = WeightAverage(net, decay=0.75)
    restored = None
    gen = torch.Generator().manual_seed(1)
    for step in range(40):
        x = torch.randn(8, 3, generator=gen)
        loss = (net(x) - x.sum(1, keepdim=True).sin()).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        average.update_parameters(net)
        reference_update(net)
        if restored is not None:
            restored.update_parameters(net)
        if step == 12:  # what a checkpoint keeps, loaded into a fresh average (a resumed run)
            restored = WeightAverage(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4),
                                                         torch.nn.Tanh(), torch.nn.Linear(4, 1)), decay=0.75)
            restored.load_checkpoint_state(average.checkpoint_state())
        for k, v in average.module.state_dict().items():
            assert torch.equal(v, reference[k]), (step, k)
    assert reference["1.num_batches_tracked"].item() == 40
    for k, v in restored.module.state_dict().items():
        assert torch.equal(v, reference[k]), k
    assert any(not torch.equal(v, net.state_dict()[k]) for k, v in reference.items() if v.is_floating_point())


def test_a_teacher_run_keeps_its_head_in_the_loss_and_resumes_exactly(tiny_dataset, tmp_path):
    """The teacher head is a loss term: its weights are saved with the loss's state and restored on resume."""
    cfg = _debug(steps=2)
    cfg.loss.property_weight = 1.0
    cfg.model.oracle_frame = "object"  # the synthetic squares have one hidden property
    train(cfg, data=tiny_dataset, out=tmp_path / "a", progress=False)
    state = load_checkpoint(tmp_path / "a")
    heads = [k for k in state["loss"] if k.endswith("head.weight")]
    assert heads and "step_count" in state["loss"] and not any("property" in k for k in state["model"])
    cfg4 = _debug(steps=4)
    cfg4.loss.property_weight, cfg4.model.oracle_frame = 1.0, "object"
    train(cfg4, data=tiny_dataset, out=tmp_path / "a", resume=True, progress=False)
    straight = train(cfg4, data=tiny_dataset, out=tmp_path / "b", progress=False)
    resumed, direct = load_checkpoint(tmp_path / "a"), load_checkpoint(straight.checkpoint)
    for key, value in direct["loss"].items():
        assert torch.equal(resumed["loss"][key], value), key
    for key, value in direct["model"].items():
        assert torch.equal(resumed["model"][key], value), key
