"""Tests for evf_rl.evaluation.video (best-of-N, SAVP protocol, and summaries)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from evf_rl.evaluation.lpips import LPIPS
from evf_rl.evaluation.metrics import psnr, ssim
from evf_rl.evaluation.video import BestOfNResult, best_of_n, summarize

B, T, H = 2, 3, 32


@pytest.fixture(scope="module")
def lpips_model() -> LPIPS:
    return LPIPS.from_pretrained()


def smooth(shape, g):
    x = torch.rand(shape, generator=g)
    return torch.nn.functional.avg_pool2d(x.reshape(-1, *shape[-3:]), 5, 1, 2).reshape(shape)


class Bank:
    """A fake world model: a fixed bank of N samples [B, N, T, 3, H, W], served k at a time."""

    def __init__(self, bank: torch.Tensor):
        self.bank = bank
        self.pos = 0
        self.calls: list[int] = []

    def __call__(self, k: int) -> torch.Tensor:
        self.calls.append(k)
        out = self.bank[:, self.pos : self.pos + k]
        self.pos += k
        return out


def test_picks_the_perfect_sample_for_every_metric(lpips_model):
    g = torch.Generator().manual_seed(0)
    target = smooth((B, T, 3, H, H), g)
    n, perfect = 12, 7
    noise_level = torch.linspace(0.05, 0.3, n).view(1, n, 1, 1, 1, 1)
    bank = (target[:, None] + noise_level * torch.randn(B, n, T, 3, H, H, generator=g)).clamp(0, 1)
    bank[:, perfect] = target
    fn = Bank(bank)
    res = best_of_n(fn, target, num_samples=n, chunk=5, lpips_model=lpips_model)
    assert fn.calls == [5, 5, 2]  # incremental: never more than `chunk` samples requested at once
    assert isinstance(res, BestOfNResult) and res.num_samples == n
    for m in ("psnr", "ssim", "lpips"):
        assert res.indices[m].tolist() == [perfect] * B
        assert res.values[m].shape == (B, T) and res.values[m].dtype == torch.float64
    assert torch.equal(res.values["psnr"], torch.full((B, T), 100.0, dtype=torch.float64))
    torch.testing.assert_close(res.values["ssim"], torch.ones(B, T, dtype=torch.float64), atol=1e-6, rtol=0)
    assert torch.equal(res.values["lpips"], torch.zeros(B, T, dtype=torch.float64))
    assert not any(k.endswith("oracle_per_step") for k in res.values)
    td = res.to_tensordict()
    assert td.batch_size == torch.Size([B]) and td["psnr_index"].tolist() == [perfect] * B


def test_uint8_target_and_second_best_without_perfect_sample():
    g = torch.Generator().manual_seed(1)
    target = smooth((B, T, 3, 16, 16), g)
    target8 = (target * 255).round().to(torch.uint8)
    n = 6
    levels = torch.tensor([0.3, 0.2, 0.05, 0.25, 0.1, 0.4]).view(1, n, 1, 1, 1, 1)
    bank = (target8.float()[:, None] / 255 + levels * torch.randn(B, n, T, 3, 16, 16, generator=g)).clamp(0, 1)
    res = best_of_n(Bank(bank), target8, num_samples=n, chunk=4, metrics=("psnr", "ssim"))
    assert res.indices["psnr"].tolist() == [2, 2] and res.indices["ssim"].tolist() == [2, 2]
    expected = psnr(bank[:, 2], target8).double()
    torch.testing.assert_close(res.values["psnr"], expected)


def test_choice_is_per_metric():
    # Sample 0: a brightness offset (structure intact: high SSIM, mediocre PSNR).
    # Sample 1: fine noise of smaller MSE (better PSNR, much worse SSIM).
    g = torch.Generator().manual_seed(2)
    target = 0.25 + 0.5 * smooth((B, T, 3, 16, 16), g)
    offset = target + 0.1
    noisy = (target + 0.07 * torch.randn(target.shape, generator=g)).clamp(0, 1)
    bank = torch.stack([offset, noisy], dim=1)
    # Preconditions on the constructed case, so the test cannot pass vacuously.
    assert (psnr(noisy, target).mean(-1) > psnr(offset, target).mean(-1)).all()
    assert (ssim(offset, target).mean(-1) > ssim(noisy, target).mean(-1)).all()
    res = best_of_n(Bank(bank), target, num_samples=2, chunk=1, metrics=("psnr", "ssim"))
    assert res.indices["psnr"].tolist() == [1, 1]
    assert res.indices["ssim"].tolist() == [0, 0]
    torch.testing.assert_close(res.values["ssim"], ssim(offset, target).double())


def test_time_averaged_choice_and_per_step_oracle():
    # Sample 0 is excellent at step 0 and slightly worse later; sample 1 the opposite, so the
    # time average favours sample 0 while a per-step oracle mixes them.
    g = torch.Generator().manual_seed(3)
    target = smooth((1, 3, 3, 16, 16), g)
    noise = torch.randn(target.shape, generator=g)
    s0 = target + noise * torch.tensor([0.001, 0.05, 0.05]).view(1, 3, 1, 1, 1)
    s1 = target + noise * torch.tensor([0.2, 0.04, 0.04]).view(1, 3, 1, 1, 1)
    bank = torch.stack([s0, s1], dim=1)
    res = best_of_n(Bank(bank), target, num_samples=2, chunk=2, metrics=("psnr",), oracle_per_step=True)
    p0, p1 = psnr(s0, target).double(), psnr(s1, target).double()
    assert p0.mean() > p1.mean() and (p1[:, 1:] > p0[:, 1:]).all()
    assert res.indices["psnr"].tolist() == [0]
    torch.testing.assert_close(res.values["psnr"], p0)
    torch.testing.assert_close(res.values["psnr_oracle_per_step"], torch.maximum(p0, p1))
    assert (res.values["psnr_oracle_per_step"] >= res.values["psnr"]).all()


def test_oracle_for_lpips_takes_the_minimum(lpips_model):
    g = torch.Generator().manual_seed(4)
    target = smooth((1, 2, 3, H, H), g)
    bank = (target[:, None] + 0.1 * torch.randn(1, 4, 2, 3, H, H, generator=g)).clamp(0, 1)
    res = best_of_n(Bank(bank), target, num_samples=4, chunk=3, metrics=("lpips",),
                    oracle_per_step=True, lpips_model=lpips_model)
    per = lpips_model(bank, target[:, None].expand_as(bank)).double()  # [1, 4, 2]
    assert res.indices["lpips"].item() == per.mean(-1).argmin(1).item()
    torch.testing.assert_close(res.values["lpips_oracle_per_step"], per.amin(1), atol=1e-6, rtol=0)


def test_ties_keep_the_first_sample():
    target = torch.rand(B, T, 3, 16, 16)
    bank = target[:, None].expand(B, 5, T, 3, 16, 16) * 0.5
    res = best_of_n(Bank(bank), target, num_samples=5, chunk=2, metrics=("psnr", "ssim"))
    assert res.indices["psnr"].tolist() == [0, 0] and res.indices["ssim"].tolist() == [0, 0]


def test_seed_is_passed_to_sample_fn_and_reproducible():
    target = torch.rand(B, T, 3, 16, 16)

    def sample_fn(k, generator=None):
        return torch.rand(B, k, T, 3, 16, 16, generator=generator)

    a = best_of_n(sample_fn, target, num_samples=8, chunk=3, metrics=("psnr",), seed=5)
    b = best_of_n(sample_fn, target, num_samples=8, chunk=3, metrics=("psnr",), seed=5)
    assert torch.equal(a.values["psnr"], b.values["psnr"])
    with pytest.raises(TypeError, match="generator"):
        best_of_n(lambda k: sample_fn(k), target, num_samples=2, metrics=("psnr",), seed=1)


def test_input_validation():
    target = torch.rand(B, T, 3, 16, 16)
    with pytest.raises(ValueError, match=r"sample_fn\(2\) must return.*\(2, 2, 3, 3, 16, 16\)"):
        best_of_n(lambda k: torch.rand(B, T, 3, 16, 16), target, num_samples=2, metrics=("psnr",))
    with pytest.raises(ValueError, match="metrics"):
        best_of_n(lambda k: None, target, metrics=("mse",))
    with pytest.raises(ValueError, match=r"target must be a tensor \[B, T', 3, H, W\]"):
        best_of_n(lambda k: None, target[0], metrics=("psnr",))


def test_summarize_standard_error():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(7, 4))
    s = summarize(torch.from_numpy(v))
    np.testing.assert_allclose(s.mean.numpy(), v.mean(0))
    np.testing.assert_allclose(s.se.numpy(), v.std(0, ddof=1) / math.sqrt(7))
    assert s.mean_over_steps == pytest.approx(v.mean())
    assert s.se_over_steps == pytest.approx(v.mean(1).std(ddof=1) / math.sqrt(7))
    assert s.last == pytest.approx(v[:, -1].mean())
    assert s.last_se == pytest.approx(v[:, -1].std(ddof=1) / math.sqrt(7))
    assert s.num_clips == 7
    one = summarize(torch.ones(1, 3))
    assert torch.isnan(one.se).all() and one.mean.tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="non-finite"):
        summarize(torch.tensor([[1.0, math.inf]]))
    with pytest.raises(ValueError, match=r"\[num_clips, T'\]"):
        summarize(torch.ones(3))


def test_the_best_sample_is_chosen_per_clip():
    """Three clips whose perfect sample sits at different indices: one index for the batch would fail."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand(3, 4, 3, 16, 16, generator=g)
    noise = torch.rand(3, 5, 4, 3, 16, 16, generator=g)
    samples = (target[:, None] * 0.5 + noise * 0.5).clamp(0, 1)
    perfect = [4, 0, 2]  # clip b's exact prediction is its sample perfect[b]
    for b, k in enumerate(perfect):
        samples[b, k] = target[b]

    res = best_of_n(lambda k, _done=[0]: _serve(samples, k, _done), target, num_samples=5, chunk=2,
                    metrics=("psnr", "ssim"))
    assert res.indices["psnr"].tolist() == perfect and res.indices["ssim"].tolist() == perfect
    assert torch.all(res.values["psnr"] == res.values["psnr"].max())  # every clip got its capped perfect score


def _serve(samples: torch.Tensor, k: int, done: list[int]) -> torch.Tensor:
    out = samples[:, done[0]:done[0] + k]
    done[0] += k
    return out


def test_per_step_metrics_score_each_sample_of_each_clip_frame_by_frame(lpips_model):
    from evf_rl.evaluation.video import per_step_metrics

    g = torch.Generator().manual_seed(3)
    target = smooth((B, T, 3, H, H), g)
    pred = smooth((B, 2, T, 3, H, H), g)
    pred[1, 0] = target[1]  # clip 1's first sample is exact
    got = per_step_metrics(pred, target, ("psnr", "ssim", "lpips"), lpips_model=lpips_model, psnr_max_db=50.0,
                           metric_chunk=2)
    assert all(v.shape == (B, 2, T) and v.dtype == torch.float64 for v in got.values())
    for b in range(B):
        for k in range(2):
            torch.testing.assert_close(got["psnr"][b, k], psnr(pred[b, k], target[b], max_db=50.0).double())
            torch.testing.assert_close(got["ssim"][b, k], ssim(pred[b, k], target[b]).double())
    assert got["psnr"][1, 0].tolist() == [50.0] * T and got["lpips"][1, 0].abs().max() < 1e-6
