"""Convolutional LSTM cell with instance normalisation, as in SAVP.

Dimension legend: ``N`` batch (all leading dims flattened), ``C`` input channels, ``F`` hidden
channels, ``H, W`` spatial size, ``U`` spatially constant input channels, ``O`` output channels,
``k`` kernel size.

Spatially constant inputs (the generator's tiled ``[a_t, z_t, c]``) need not be tiled: a zero-padded
convolution of a constant map is, at each pixel, the sum of the kernel taps that fall inside the image
times the constant, so :func:`constant_map_conv` gives the convolution's share of ``U`` constant
maps from the ``[N, U]`` vector at ``1/k²`` of the cost of convolving the tiled maps (at SAVP's
sizes these channels are a third to three quarters of every conditioned convolution's input).

Reference: Lee et al., "Stochastic Adversarial Video Prediction" (2018), ``BasicConv2DLSTMCell``
in ``video_prediction/rnn_ops.py``; EVF paper §Model Architectures (the generator g_θ is SAVP).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ConvLSTMCell", "constant_map_conv"]


def constant_map_conv(values: torch.Tensor, weight: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """The stride-1, zero-padded (``padding = k // 2``) convolution of spatially constant maps.

    Equal to ``F.conv2d(values[:, :, None, None].expand(N, U, H, W), weight, padding=k // 2)``
    without building the maps: each output pixel sums the taps that fall inside the image.

    Args:
        values: the constants ``[N, U]``.
        weight: the kernels that read them ``[O, U, k, k]``, ``k`` odd.
        size: ``(H, W)``.

    Returns:
        ``[N, O, H, W]``, in channels-last memory (the layout the convolutions use).

    Examples:
        >>> v, w = torch.randn(2, 3), torch.randn(4, 3, 3, 3)
        >>> tiled = F.conv2d(v[:, :, None, None].expand(2, 3, 5, 6), w, padding=1)
        >>> torch.allclose(constant_map_conv(v, w, (5, 6)), tiled, atol=1e-5)
        True
    """
    N, U = values.shape
    O, _, k, _ = weight.shape
    H, W = size
    p = k // 2
    # inside[(h, w), (i, j)]: whether tap (i, j) of output pixel (h, w) reads a pixel of the image
    ones = F.pad(values.new_ones(1, 1, H, W), [p] * 4)[0, 0]  # [H + 2p, W + 2p], zero padding
    inside = ones.unfold(0, k, 1).unfold(1, k, 1).reshape(H * W, k * k)  # [HW, k²]
    per_tap = (values @ weight.transpose(0, 1).reshape(U, O * k * k)).view(N, O, k * k)  # [N, O, k²]
    out = torch.matmul(inside, per_tap.transpose(1, 2))  # [N, HW, O]
    return out.view(N, H, W, O).permute(0, 3, 1, 2)


class ConvLSTMCell(nn.Module):
    """A ConvLSTM cell whose four gates come from one convolution over ``[x, h]``.

    The gate tensor (order i, j, f, o as in SAVP) is instance-normalised, the forget gate gets a
    bias of ``forget_bias`` and the new cell state is instance-normalised before the output:

    ``c' = IN(c * σ(f + forget_bias) + σ(i) * tanh(j))``, ``h' = tanh(c') * σ(o)``.

    The convolution has no bias because the instance norm that follows carries the affine shift.

    The last ``U`` input channels may be given as a vector ``cond`` ``[N, U]`` of spatially constant
    maps (``x`` then holds the first ``in_channels - U``): the result is that of ``x`` with ``cond``
    tiled and concatenated, at a fraction of the cost (:func:`constant_map_conv`).

    Args:
        in_channels: channels of the input ``x``.
        hidden_channels: channels ``F`` of ``h`` and ``c``.
        kernel_size: odd kernel size of the gate convolution (SAVP: 5).
        forget_bias: added to the forget gate pre-activation (SAVP: 1.0).
        eps: instance-norm epsilon.

    Examples:
        >>> cell = ConvLSTMCell(in_channels=3, hidden_channels=4, kernel_size=3)
        >>> x = torch.rand(2, 3, 8, 8)
        >>> h, (h, c) = cell(x, None)
        >>> h.shape, c.shape
        (torch.Size([2, 4, 8, 8]), torch.Size([2, 4, 8, 8]))

    Reference: EVF §Model Architectures ("a convolutional LSTM"); SAVP ``BasicConv2DLSTMCell``.
    """

    def __init__(
        self,
        in_channels: int,
        hidden_channels: int,
        kernel_size: int = 5,
        *,
        forget_bias: float = 1.0,
        eps: float = 1e-5,
    ) -> None:
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        self.in_channels = in_channels
        self.hidden_channels = hidden_channels
        self.forget_bias = forget_bias
        self.gates = nn.Conv2d(
            in_channels + hidden_channels, 4 * hidden_channels, kernel_size, padding=kernel_size // 2, bias=False
        )
        self.gate_norm = nn.InstanceNorm2d(4 * hidden_channels, affine=True, eps=eps)
        self.cell_norm = nn.InstanceNorm2d(hidden_channels, affine=True, eps=eps)

    def initial_state(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Zero ``(h, c)`` matching the batch and spatial size of ``x`` ``[N, C, H, W]``."""
        N, _, H, W = x.shape
        zeros = x.new_zeros(N, self.hidden_channels, H, W)
        return zeros, zeros.clone()

    def forward(
        self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None, cond: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One step.

        Args:
            x: input ``[N, C, H, W]`` (``C = in_channels - U``).
            state: ``(h, c)``, each ``[N, F, H, W]``, or ``None`` for zeros.
            cond: the last ``U`` input channels as spatially constant values ``[N, U]`` (None: ``U = 0``).

        Returns:
            ``(h', (h', c'))``, each ``[N, F, H, W]``.
        """
        N, C, H, W = x.shape
        U = 0 if cond is None else cond.shape[1]
        if C + U != self.in_channels:
            raise ValueError(f"ConvLSTMCell: expected {self.in_channels} input channels, got {C}"
                             + (f" + {U} constant ones" if U else ""))
        h, c = self.initial_state(x) if state is None else state
        w = self.gates.weight  # input channels [x, cond, h]
        if cond is None:
            gates = F.conv2d(torch.cat([x, h], dim=1), w, padding=self.gates.padding)
        else:
            w_maps = torch.cat([w[:, :C], w[:, C + U:]], dim=1)
            gates = F.conv2d(torch.cat([x, h], dim=1), w_maps, padding=self.gates.padding)
            gates = gates + constant_map_conv(cond, w[:, C:C + U], (H, W))
        gates = self.gate_norm(gates)  # [N, 4F, H, W]
        i, j, f, o = gates.chunk(4, dim=1)
        c = c * torch.sigmoid(f + self.forget_bias) + torch.sigmoid(i) * torch.tanh(j)
        c = self.cell_norm(c)
        h = torch.tanh(c) * torch.sigmoid(o)
        return h, (h, c)
