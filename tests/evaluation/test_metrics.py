"""Tests for evf_rl.evaluation.metrics (PSNR, SSIM)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from evf_rl.evaluation.metrics import DEFAULT_PSNR_MAX_DB, psnr, ssim, to_float_image


def sine_pair() -> tuple[torch.Tensor, torch.Tensor]:
    """The regression pair: two fixed 64x64 sine images built in float64, cast to float32."""
    t = torch.arange(64, dtype=torch.float64)
    y, x = torch.meshgrid(t, t, indexing="ij")
    c = torch.arange(3, dtype=torch.float64).view(3, 1, 1)
    a = 0.5 + 0.5 * torch.sin(0.3 * x + 0.2 * y + c)
    b = (0.5 + 0.45 * torch.sin(0.3 * x + 0.2 * y + c + 0.5) + 0.05 * torch.cos(0.7 * x - 0.4 * y)).clamp(0, 1)
    return a[None].float(), b[None].float()


def reference_ssim(img1: np.ndarray, img2: np.ndarray, data_range: float = 1.0) -> float:
    """float64 SSIM of SVG's finn_ssim: Gaussian 11x11, sigma 1.5, 'valid', per channel, averaged."""
    coords = np.arange(11, dtype=np.float64) - 5.0
    g = np.exp(-(coords**2) / (2 * 1.5**2))
    window = np.outer(g, g)
    window /= window.sum()
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2

    def filt(z: np.ndarray) -> np.ndarray:
        # Zero-padded correlation, then drop the 5-px border: exactly the 'valid' region.
        return ndimage.correlate(z, window, mode="constant")[5:-5, 5:-5]

    values = []
    for ch in range(img1.shape[0]):
        x, y = img1[ch].astype(np.float64), img2[ch].astype(np.float64)
        mu1, mu2 = filt(x), filt(y)
        s11 = filt(x * x) - mu1**2
        s22 = filt(y * y) - mu2**2
        s12 = filt(x * y) - mu1 * mu2
        m = ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1**2 + mu2**2 + c1) * (s11 + s22 + c2))
        values.append(m.mean())
    return float(np.mean(values))


def smooth_pair(shape, seed=0, noise=0.1):
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(shape, generator=g)
    a = torch.nn.functional.avg_pool2d(a.reshape(-1, *shape[-3:]), 3, 1, 1).reshape(shape)
    b = (a + noise * torch.randn(shape, generator=g)).clamp(0, 1)
    return a, b


def test_ssim_matches_float64_reference():
    a, b = smooth_pair((5, 3, 32, 24), seed=1)
    got = ssim(a, b)
    ref = torch.tensor([reference_ssim(a[i].numpy(), b[i].numpy()) for i in range(5)], dtype=torch.float64)
    assert got.shape == (5,)
    torch.testing.assert_close(got.double(), ref, atol=2e-6, rtol=0)
    # The values span a useful range (not all ~1), so the comparison is meaningful.
    assert ref.min() < 0.9


def test_ssim_valid_region_differs_from_border_inclusive_convention():
    # A change confined to the 5-px border is invisible to the valid-region SSIM.
    a = torch.rand(1, 3, 32, 32)
    b = a.clone()
    b[..., :4, :] = 1.0 - b[..., :4, :]
    assert ssim(a, b).item() < 1.0  # the window reaches rows 0..10 from the first valid centre
    c = a.clone()
    c[..., 0, 0] = 1.0 - c[..., 0, 0]
    # Pixel (0, 0) only enters the first valid window, with a tiny Gaussian weight.
    assert ssim(a, c).item() > 0.9999


def test_regression_constants_sine_pair():
    a, b = sine_pair()
    assert ssim(a, b).item() == pytest.approx(0.708459, abs=1e-5)
    assert psnr(a, b).item() == pytest.approx(15.22239, abs=1e-4)
    assert reference_ssim(a[0].numpy(), b[0].numpy()) == pytest.approx(0.708459, abs=1e-5)


def test_identical_images():
    x = torch.rand(2, 3, 3, 16, 16)
    assert torch.allclose(ssim(x, x), torch.ones(2, 3), atol=1e-6)
    assert torch.isinf(psnr(x, x)).all() and (psnr(x, x) > 0).all()
    clamped = psnr(x, x, max_db=DEFAULT_PSNR_MAX_DB)
    assert torch.equal(clamped, torch.full((2, 3), DEFAULT_PSNR_MAX_DB))
    # The clamp leaves ordinary values alone.
    y = (x + 0.05).clamp(0, 1)
    assert torch.equal(psnr(x, y, max_db=100.0), psnr(x, y))


def test_psnr_whole_frame_known_value():
    a = torch.zeros(3, 8, 8)
    b = torch.zeros(3, 8, 8)
    b[0] = 0.3  # only one channel differs: whole-frame mse = 0.09 / 3 = 0.03
    assert psnr(a, b).item() == pytest.approx(10 * math.log10(1 / 0.03), abs=1e-4)


def test_leading_dims_and_chunking():
    a, b = smooth_pair((2, 3, 4, 3, 16, 16), seed=2)
    s_full = ssim(a, b, chunk_size=256)
    s_chunked = ssim(a, b, chunk_size=5)
    p_full = psnr(a, b)
    p_chunked = psnr(a, b, chunk_size=7)
    assert s_full.shape == p_full.shape == (2, 3, 4)
    torch.testing.assert_close(s_chunked, s_full, atol=1e-7, rtol=0)
    torch.testing.assert_close(p_chunked, p_full, atol=1e-6, rtol=0)
    # Element-wise: the value of one frame does not depend on the others in the batch.
    torch.testing.assert_close(ssim(a[1, 2], b[1, 2]), s_full[1, 2])


def test_uint8_and_data_range():
    a, b = smooth_pair((2, 3, 16, 16), seed=3)
    a8 = (a * 255).round().to(torch.uint8)
    b8 = (b * 255).round().to(torch.uint8)
    torch.testing.assert_close(ssim(a8, b8), ssim(a8.float() / 255, b8.float() / 255))
    torch.testing.assert_close(psnr(a8, b8), psnr(a8.float() / 255, b8.float() / 255))
    # Mixed: float prediction against a uint8 target.
    torch.testing.assert_close(psnr(a8.float() / 255, b8), psnr(a8, b8))
    # data_range scales consistently.
    torch.testing.assert_close(ssim(a * 255, b * 255, data_range=255.0), ssim(a, b), atol=1e-5, rtol=0)
    torch.testing.assert_close(psnr(a * 255, b * 255, data_range=255.0), psnr(a, b), atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="data_range must be 1.0"):
        ssim(a8, b8, data_range=255.0)
    assert to_float_image(a8).dtype == torch.float32


def test_float64_inputs_stay_float64():
    a, b = smooth_pair((2, 3, 16, 16), seed=4)
    out = ssim(a.double(), b.double())
    assert out.dtype == torch.float64
    ref = torch.tensor([reference_ssim(a[i].numpy(), b[i].numpy()) for i in range(2)], dtype=torch.float64)
    torch.testing.assert_close(out, ref, atol=1e-10, rtol=0)


def test_errors_name_shapes_and_dtypes():
    a = torch.rand(2, 3, 16, 16)
    with pytest.raises(ValueError, match=r"same shape.*\(2, 3, 16, 16\).*\(2, 3, 16, 8\)"):
        ssim(a, torch.rand(2, 3, 16, 8))
    with pytest.raises(ValueError, match="at least 11x11"):
        ssim(torch.rand(3, 8, 8), torch.rand(3, 8, 8))
    with pytest.raises(TypeError, match="int64"):
        psnr(a.long(), a.long())
    with pytest.raises(ValueError, match="chunk_size"):
        psnr(a, a, chunk_size=0)


def test_non_finite_values_are_refused_before_they_are_averaged():
    from evf_rl.evaluation.metrics import check_finite

    check_finite(torch.tensor([[30.0, 40.0]]), name="psnr")  # finite: nothing raised
    with pytest.raises(ValueError, match=r"^psnr of clip 3: 2 non-finite value\(s\); clamp PSNR with max_db"):
        check_finite(torch.tensor([30.0, math.inf, math.nan]), name="psnr of clip 3")
