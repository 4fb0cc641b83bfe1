"""Tests for evf_rl.evaluation.sampling: seeds, per-step scores, and one method's scores over an evaluation's clips.

(:class:`~evf_rl.evaluation.sampling.Sampler` and :func:`~evf_rl.evaluation.sampling.make_draw` are tested
with the protocol in test_prediction.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tqdm.auto import tqdm

from evf_rl.evaluation.methods import Method
from evf_rl.evaluation.metrics import psnr
from evf_rl.evaluation.prediction_settings import EvaluateSettings
from evf_rl.evaluation.sampling import VARIANTS, derive_seed, finite_or_none, model_kind, score_method, step_metrics


def test_derived_seeds_are_reproducible_32_bit_and_differ_by_purpose():
    assert derive_seed(0, 5, 1) == derive_seed(0, 5, 1) == int(np.random.SeedSequence([0, 5, 1]).generate_state(1)[0])
    assert len({derive_seed(0, 5, purpose) for purpose in (1, 2, 3)} | {derive_seed(1, 5, 1)}) == 4
    assert all(0 <= derive_seed(s, 7) < 2**32 for s in range(5))


def test_non_finite_values_are_written_as_none():
    assert finite_or_none(np.float32(2.5)) == 2.5 and type(finite_or_none(np.float32(2.5))) is float
    assert finite_or_none(math.inf) is None and finite_or_none(math.nan) is None and finite_or_none(-math.inf) is None


def test_a_models_kind_comes_from_its_hparams_then_its_kind_attribute():
    class Named(torch.nn.Module):
        kind = "evf"

    class Both(Named):
        hparams = {"kind": "oracle"}

    assert model_kind(Both()) == "oracle" and model_kind(Named()) == "evf"
    assert model_kind(torch.nn.Linear(1, 1)) is None and model_kind(None) is None


def test_step_metrics_score_every_sample_at_every_frame_and_refuse_another_shape():
    target = torch.zeros(2, 3, 3, 16, 16, dtype=torch.uint8)
    samples = torch.zeros(2, 2, 3, 3, 16, 16)
    samples[0, 1, 2] = 0.5  # MSE 0.25 on one frame of one sample: 10 log10(4) dB; the rest are exact
    values = step_metrics(samples, target, ("psnr", "ssim"), None)
    assert set(values) == {"psnr", "ssim"}
    v = values["psnr"]
    assert v.shape == (2, 2, 3) and v.dtype == torch.float64 and v.device.type == "cpu"
    assert v[0, 1, 2].item() == pytest.approx(10 * math.log10(4))
    assert (v.flatten().tolist().count(100.0)) == 11  # identical frames clamped at 100 dB
    torch.testing.assert_close(values["ssim"][1], torch.ones(2, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"predictions must be \[B, k, K, 3, H, W\] = \(2, 2, 3, 3, 16, 16\)"):
        step_metrics(samples[:, :, :2], target, ("psnr",), None)


def test_copy_last_frame_is_scored_on_its_last_context_frame_at_every_horizon(tiny_dataset, tmp_path):
    """copy-last-frame draws one sample, so best of N, the single sample and the mean over N coincide, and
    each is the PSNR of the last context frame against every predicted frame (computed here directly)."""
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="unseen", clip_length=5, support_size=0, with_actions=True)
    oid = ds.object_ids[0]
    starts = np.array([0, 10])
    td = ds.load([oid, oid], starts, [[20], [20]], clip_length=5, support_length=4)
    settings = EvaluateSettings(data=tiny_dataset, out=tmp_path, samples=3, chunk=2, support_size=1)
    with tqdm(total=2, disable=True) as bar:
        entry, values, gif = score_method(
            Method(label="copy-last-frame", base="copy-last-frame"), settings=settings, objects=[oid],
            batches={oid: td}, queries={oid: starts}, context_frames=2, horizons=(1, 3), metrics=("psnr",),
            lpips_model=None, gif_objects=[oid], device=torch.device("cpu"), bar=bar)
    pixels = td["query", "pixels"].float() / 255
    expected = psnr(pixels[:, 1:2].expand(-1, 3, -1, -1, -1), pixels[:, 2:], max_db=100.0).double().numpy()
    assert entry["num_samples"] == 1 and not entry["finetuned"] and entry["base"] == "copy-last-frame"
    for h in (1, 3):
        clip = entry["horizons"][str(h)]["per_clip"]["psnr"]
        assert set(clip) >= {*VARIANTS, "best_index"}
        assert clip["best"] == clip["single"] == clip["mean_over_n"] == pytest.approx(expected[:, :h].mean(1).tolist())
        assert clip["best_index"] == [0, 0]
        assert values[h, "single", "psnr"] == pytest.approx(expected[:, :h].mean(1))
    assert entry["per_clip"] == entry["horizons"]["3"]["per_clip"]  # the longest horizon at the top level
    np.testing.assert_allclose(entry["per_clip"]["psnr"]["single_per_step"], expected)
    assert "single_per_step" not in entry["horizons"]["1"]["per_clip"]["psnr"]
    assert entry["metrics"]["psnr"]["num_clips"] == 2
    assert values["per_step", "psnr"] == pytest.approx(expected)
    (row,) = gif  # the first clip: its 2 context frames, then the last one copied 3 times
    assert row.shape == (5, 3, 32, 32) and torch.equal(row[:2], td["query", "pixels"][0, :2])
    assert all(torch.equal(row[t], td["query", "pixels"][0, 1]) for t in (2, 3, 4))
