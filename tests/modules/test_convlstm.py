"""Tests for evf_rl.modules.convlstm."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from evf_rl.modules import ConvLSTMCell


def _reference_step(cell: ConvLSTMCell, x, h, c):
    """SAVP's BasicConv2DLSTMCell written out: gates i, j, f, o; forget bias; IN on gates and cell."""
    gates = F.conv2d(torch.cat([x, h], 1), cell.gates.weight, padding=cell.gates.padding)
    gn = cell.gate_norm
    gates = F.instance_norm(gates, weight=gn.weight, bias=gn.bias, eps=gn.eps)
    i, j, f, o = gates.chunk(4, 1)
    c = c * torch.sigmoid(f + 1.0) + torch.sigmoid(i) * torch.tanh(j)
    cn = cell.cell_norm
    c = F.instance_norm(c, weight=cn.weight, bias=cn.bias, eps=cn.eps)
    return torch.tanh(c) * torch.sigmoid(o), c


def test_shapes_and_zero_state():
    cell = ConvLSTMCell(3, 5, kernel_size=3)
    x = torch.rand(2, 3, 8, 8)
    out, (h, c) = cell(x, None)
    assert out.shape == h.shape == c.shape == (2, 5, 8, 8)
    assert torch.equal(out, h)
    out2, _ = cell(x, (torch.zeros(2, 5, 8, 8), torch.zeros(2, 5, 8, 8)))
    torch.testing.assert_close(out, out2)


def test_matches_reference_with_random_affine():
    torch.manual_seed(0)
    cell = ConvLSTMCell(2, 4, kernel_size=5)
    with torch.no_grad():  # non-trivial norm affines so that the gate order matters
        for p in (cell.gate_norm.weight, cell.gate_norm.bias, cell.cell_norm.weight, cell.cell_norm.bias):
            p.copy_(torch.randn_like(p))
    assert cell.forget_bias == 1.0
    x, h, c = torch.rand(2, 2, 6, 6), torch.randn(2, 4, 6, 6), torch.randn(2, 4, 6, 6)
    out, (h1, c1) = cell(x, (h, c))
    ref_h, ref_c = _reference_step(cell, x, h, c)
    torch.testing.assert_close(h1, ref_h)
    torch.testing.assert_close(c1, ref_c)


def test_state_carries_information_and_gradients_flow():
    torch.manual_seed(0)
    cell = ConvLSTMCell(3, 4, kernel_size=3)
    x0, x1 = torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8)
    _, s = cell(x0, None)
    out_a, _ = cell(x1, s)
    out_b, _ = cell(x1, None)
    assert not torch.allclose(out_a, out_b)
    out_a.square().sum().backward()
    for name, p in cell.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_validation():
    with pytest.raises(ValueError, match="odd"):
        ConvLSTMCell(3, 4, kernel_size=4)
    with pytest.raises(ValueError, match="input channels"):
        ConvLSTMCell(3, 4)(torch.rand(1, 2, 8, 8), None)
