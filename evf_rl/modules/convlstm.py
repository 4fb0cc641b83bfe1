"""Convolutional LSTM cell with instance normalisation, as in SAVP.

Dimension legend: ``N`` batch (all leading dims flattened), ``C`` input channels, ``F`` hidden
channels, ``H, W`` spatial size.

Reference: Lee et al., "Stochastic Adversarial Video Prediction" (2018), ``BasicConv2DLSTMCell``
in ``video_prediction/rnn_ops.py``; EVF paper §Model Architectures (the generator g_θ is SAVP).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ConvLSTMCell"]


class ConvLSTMCell(nn.Module):
    """A ConvLSTM cell whose four gates come from one convolution over ``[x, h]``.

    The gate tensor (order i, j, f, o as in SAVP) is instance-normalised, the forget gate gets a
    bias of ``forget_bias`` and the new cell state is instance-normalised before the output:

    ``c' = IN(c * σ(f + forget_bias) + σ(i) * tanh(j))``, ``h' = tanh(c') * σ(o)``.

    The convolution has no bias because the instance norm that follows carries the affine shift.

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
        self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One step.

        Args:
            x: input ``[N, C, H, W]``.
            state: ``(h, c)``, each ``[N, F, H, W]``, or ``None`` for zeros.

        Returns:
            ``(h', (h', c'))``, each ``[N, F, H, W]``.
        """
        N, C, H, W = x.shape
        if C != self.in_channels:
            raise ValueError(f"ConvLSTMCell: expected {self.in_channels} input channels, got {C}")
        h, c = self.initial_state(x) if state is None else state
        gates = self.gate_norm(self.gates(torch.cat([x, h], dim=1)))  # [N, 4F, H, W]
        i, j, f, o = gates.chunk(4, dim=1)
        c = c * torch.sigmoid(f + self.forget_bias) + torch.sigmoid(i) * torch.tanh(j)
        c = self.cell_norm(c)
        h = torch.tanh(c) * torch.sigmoid(o)
        return h, (h, c)
