"""Frame-level image metrics for video prediction: PSNR and SSIM.

Dimension legend: ``...`` arbitrary leading dims (e.g. ``B, T`` or ``B, N, T``), ``C`` channels
(3 for RGB), ``H, W`` height and width.

Conventions (those of SAVP/EVF and SVG, so that numbers compare with the papers):

- **PSNR** is computed over the *whole frame* (all channels and pixels at once),
  ``10 * log10(data_range**2 / mse)``, like ``tf.image.psnr`` used by SAVP/EVF. SVG's ``finn_psnr``
  averages per-channel PSNRs instead, which differs by up to ~0.08 dB; we do not do that.
  Identical frames have ``mse == 0`` and PSNR ``+inf``. :func:`psnr` returns ``inf`` for them by
  default (it is the exact value); pass ``max_db`` to clamp (:func:`evf_rl.evaluation.best_of_n`
  clamps at :data:`DEFAULT_PSNR_MAX_DB` = 100 dB so that averages over frames and clips stay finite).
- **SSIM** follows Wang et al. 2004 as used by SAVP (``tf.image.ssim``) and SVG (``finn_ssim``):
  Gaussian window 11x11, sigma 1.5, K1 = 0.01, K2 = 0.03, the SSIM map over the *valid* region
  only (no padding, so an ``H x W`` frame gives an ``(H-10) x (W-10)`` map), averaged per channel,
  then over channels. torchmetrics' ``structural_similarity_index_measure`` pads and averages the
  border too and reads ~0.02 higher on 64x64 frames; do not mix the two.

Inputs may be float (any range, ``data_range`` gives its span) or ``uint8`` (converted to float in
[0, 1]; ``data_range`` must then be 1.0). Both functions flatten the leading dims and work through
the frames in chunks of ``chunk_size`` so that memory stays bounded for long videos.

Reference: paper §4 (evaluation, "PSNR, SSIM and LPIPS"); SAVP (Lee et al. 2018) evaluation code.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["DEFAULT_PSNR_MAX_DB", "check_finite", "to_float_image", "psnr", "ssim"]

#: Clamp used when PSNR values are aggregated (identical frames would otherwise give ``inf``).
DEFAULT_PSNR_MAX_DB = 100.0

_SSIM_WINDOW = 11
_SSIM_SIGMA = 1.5
_SSIM_K1 = 0.01
_SSIM_K2 = 0.03


def to_float_image(x: torch.Tensor, *, name: str = "input") -> torch.Tensor:
    """Returns ``x`` as a floating-point image tensor; ``uint8`` is mapped to [0, 1].

    Args:
        x: image tensor, ``uint8`` in [0, 255] or floating point.
        name: argument name used in error messages.

    Returns:
        A floating-point tensor (float32 for ``uint8`` input, otherwise the input's dtype).

    Examples:
        >>> to_float_image(torch.full((3, 2, 2), 255, dtype=torch.uint8)).max().item()
        1.0
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dtype == torch.uint8:
        return x.float().div_(255.0)
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a uint8 or floating-point tensor, got dtype {x.dtype}")
    return x


def _check_pair(
    pred: torch.Tensor, target: torch.Tensor, *, data_range: float, min_size: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    if not isinstance(pred, torch.Tensor) or not isinstance(target, torch.Tensor):
        raise TypeError(
            f"pred and target must be torch.Tensors, got {type(pred).__name__} and {type(target).__name__}"
        )
    if pred.shape != target.shape:
        raise ValueError(
            f"pred and target must have the same shape [..., C, H, W], got {tuple(pred.shape)} and "
            f"{tuple(target.shape)}"
        )
    if pred.dim() < 3:
        raise ValueError(f"expected images of shape [..., C, H, W], got shape {tuple(pred.shape)}")
    if min(pred.shape[-2:]) < min_size:
        raise ValueError(
            f"frames must be at least {min_size}x{min_size} pixels, got {tuple(pred.shape[-2:])}"
        )
    if (pred.dtype == torch.uint8 or target.dtype == torch.uint8) and data_range != 1.0:
        raise ValueError(
            f"uint8 inputs are converted to [0, 1], so data_range must be 1.0, got {data_range}"
        )
    if not data_range > 0:
        raise ValueError(f"data_range must be positive, got {data_range}")
    pred = to_float_image(pred, name="pred")
    target = to_float_image(target, name="target")
    dtype = torch.promote_types(pred.dtype, target.dtype)
    return pred.to(dtype), target.to(dtype)


def _check_chunk_size(chunk_size: int) -> None:
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")


def psnr(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    data_range: float = 1.0,
    max_db: float | None = None,
    chunk_size: int = 1024,
) -> torch.Tensor:
    """Peak signal-to-noise ratio over whole frames, ``10 * log10(data_range**2 / mse)``.

    The MSE is taken over channels and pixels together (``tf.image.psnr``), not per channel.

    Args:
        pred: predicted frames ``[..., C, H, W]``, float or ``uint8``.
        target: ground-truth frames, same shape as ``pred``.
        data_range: span of the pixel values (1.0 for [0, 1] images).
        max_db: if given, values are clamped to at most ``max_db`` (identical frames then give
            ``max_db`` instead of ``inf``). If ``None`` (default), identical frames give ``+inf``.
        chunk_size: number of frames processed at once.

    Returns:
        PSNR in dB, shape ``[...]``, in the (promoted) float dtype of the inputs.

    Examples:
        >>> a = torch.zeros(2, 3, 8, 8); b = torch.full((2, 3, 8, 8), 0.1)
        >>> [round(v, 3) for v in psnr(a, b).tolist()]
        [20.0, 20.0]
        >>> psnr(a, a)
        tensor([inf, inf])
        >>> psnr(a, a, max_db=100.0)
        tensor([100., 100.])
    """
    _check_chunk_size(chunk_size)
    pred, target = _check_pair(pred, target, data_range=data_range)
    lead = pred.shape[:-3]
    p = pred.reshape(-1, *pred.shape[-3:])
    t = target.reshape(-1, *target.shape[-3:])
    out = []
    for start in range(0, p.shape[0], chunk_size):
        diff = p[start : start + chunk_size] - t[start : start + chunk_size]
        mse = diff.pow(2).flatten(1).mean(1)
        # mse == 0 gives log10(inf) = inf exactly, no warning with torch.
        out.append(10.0 * torch.log10(data_range**2 / mse))
    values = torch.cat(out) if out else p.new_zeros(0)
    if max_db is not None:
        values = values.clamp(max=max_db)
    return values.reshape(lead)


def _gaussian_window(
    size: int, sigma: float, *, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    coords = torch.arange(size, dtype=torch.float64) - (size - 1) / 2.0
    g = torch.exp(-(coords**2) / (2.0 * sigma**2))
    return (g / g.sum()).to(dtype=dtype, device=device)


def _filter_valid(x: torch.Tensor, window: torch.Tensor) -> torch.Tensor:
    # Separable 'valid' Gaussian filter, depth-wise over channels; x: [N, C, H, W].
    channels = x.shape[1]
    k = window.numel()
    x = F.conv2d(x, window.view(1, 1, k, 1).expand(channels, 1, k, 1), groups=channels)
    return F.conv2d(x, window.view(1, 1, 1, k).expand(channels, 1, 1, k), groups=channels)


def ssim(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    data_range: float = 1.0,
    chunk_size: int = 256,
) -> torch.Tensor:
    """Structural similarity (Gaussian 11x11, sigma 1.5, valid region), per frame.

    The SSIM map is computed per channel over the valid region (no padding), averaged over the
    map, then over channels: the SAVP (``tf.image.ssim``) / SVG (``finn_ssim``) / scikit-image
    (``gaussian_weights=True, use_sample_covariance=False``) convention. Note that torchmetrics'
    SSIM pads and includes the border, reading higher on small frames; it is not comparable.

    Args:
        pred: predicted frames ``[..., C, H, W]``, float or ``uint8``; ``H, W >= 11``.
        target: ground-truth frames, same shape as ``pred``.
        data_range: span of the pixel values (1.0 for [0, 1] images).
        chunk_size: number of frames processed at once (peak memory is a few times
            ``chunk_size * C * H * W`` floats).

    Returns:
        SSIM per frame, shape ``[...]``; 1.0 for identical frames.

    Examples:
        >>> x = torch.rand(2, 4, 3, 32, 32)
        >>> ssim(x, x).shape
        torch.Size([2, 4])
        >>> bool(torch.allclose(ssim(x, x), torch.ones(2, 4)))
        True
    """
    _check_chunk_size(chunk_size)
    pred, target = _check_pair(pred, target, data_range=data_range, min_size=_SSIM_WINDOW)
    lead = pred.shape[:-3]
    p = pred.reshape(-1, *pred.shape[-3:])
    t = target.reshape(-1, *target.shape[-3:])
    window = _gaussian_window(_SSIM_WINDOW, _SSIM_SIGMA, dtype=p.dtype, device=p.device)
    c1 = (_SSIM_K1 * data_range) ** 2
    c2 = (_SSIM_K2 * data_range) ** 2
    out = []
    for start in range(0, p.shape[0], chunk_size):
        x = p[start : start + chunk_size]
        y = t[start : start + chunk_size]
        n = x.shape[0]
        # One depth-wise filter pass over the five moments stacked along channels.
        stacked = torch.cat([x, y, x * x, y * y, x * y], dim=1)
        mu_x, mu_y, e_xx, e_yy, e_xy = _filter_valid(stacked, window).chunk(5, dim=1)
        mu_xx, mu_yy, mu_xy = mu_x * mu_x, mu_y * mu_y, mu_x * mu_y
        sigma_x = e_xx - mu_xx
        sigma_y = e_yy - mu_yy
        sigma_xy = e_xy - mu_xy
        cs_map = (2.0 * sigma_xy + c2) / (sigma_x + sigma_y + c2)
        ssim_map = ((2.0 * mu_xy + c1) / (mu_xx + mu_yy + c1)) * cs_map
        out.append(ssim_map.reshape(n, ssim_map.shape[1], -1).mean(-1).mean(-1))
    values = torch.cat(out) if out else p.new_zeros(0)
    return values.reshape(lead)


def check_finite(values: torch.Tensor, *, name: str) -> None:
    """Raises ``ValueError`` when ``values`` holds a non-finite entry (before metric values are averaged).

    Args:
        values: metric values, any shape.
        name: what they are, for the message (e.g. ``"psnr of the predictions"``).

    Raises:
        ValueError: naming ``name`` and the count of non-finite values, with the hint to clamp PSNR
            (identical frames give ``inf``).

    Examples:
        >>> check_finite(torch.tensor([30.0, 40.0]), name="psnr")
        >>> check_finite(torch.tensor([30.0, float("inf")]), name="psnr")
        Traceback (most recent call last):
        ...
        ValueError: psnr: 1 non-finite value(s); clamp PSNR with max_db (e.g. 100.0) before aggregating
    """
    if not torch.isfinite(values).all():
        bad = (~torch.isfinite(values)).sum().item()
        raise ValueError(
            f"{name}: {bad} non-finite value(s); clamp PSNR with max_db "
            f"(e.g. {DEFAULT_PSNR_MAX_DB}) before aggregating"
        )

