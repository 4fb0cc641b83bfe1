"""The generator g_θ: an SAVP-style action-, z- and context-conditioned ConvLSTM video predictor.

Dimension legend: ``B`` batch, ``T`` time, ``N`` flattened leading dims, ``C`` channels (3), ``H, W``
image size ``S``, ``A`` action dim, ``Dz`` latent dim, ``Dc`` context dim, ``U = A + Dz + Dc`` the width
of the conditioning vector, ``K`` CDNA kernels, ``k`` CDNA kernel size.

Architecture (SAVP, 64×64 branch, at every image size that is a multiple of 8, ≥ 16):

====== ================================================ ===================
layer  input (each + tiled conditioning, U channels)     output
====== ================================================ ===================
enc0   [I_t, I_0]                conv5 → pool → IN → ReLU → ConvLSTM   ngf  @ S/2
enc1   enc0                      conv3 → pool → IN → ReLU → ConvLSTM   2ngf @ S/4
enc2   enc1                      conv3 → pool → IN → ReLU → ConvLSTM   4ngf @ S/8
dec0   enc2                      up → conv3 → IN → ReLU → ConvLSTM     2ngf @ S/4
dec1   [dec0, enc1]              up → conv3 → IN → ReLU → ConvLSTM     ngf  @ S/2
dec2   [dec1, enc0]              up → conv3 → IN → ReLU               ngf  @ S
====== ================================================ ===================

The output frame is ``Σ_m mask_m · candidate_m`` over ``K + 3`` candidates: ``K`` CDNA transforms of
the current frame (kernels from the enc2 ConvLSTM state, identity-offset, lower-bounded at 1e-12 and
normalised to sum 1), the current frame, the first frame (the SNA skip) and a generated "scratch"
image; the masks are a softmax over candidates of a head that also sees the candidates.

Conditioning (``conditioning``): ``"concat"`` is the paper's: ``[a_t, LSTM(z_t), c]`` tiled over
space and concatenated to every conv and ConvLSTM input. The instance norm that follows each conv
subtracts a spatially constant input map again (it only shifts each channel by a constant), so
with little training the network learns to ignore it. ``"film"`` keeps the concatenation and in
addition predicts a per-channel scale and shift of every conv block's instance norm from the same
vector (feature-wise linear modulation, i.e. a conditional instance norm,
``IN(x) · (1 + γ(u)) + β(u)``; γ and β start at zero, so an untrained FiLM model equals the concat
one), which normalisation cannot erase.

Interaction (``interaction_dim = M > 0``, an addition to SAVP, off by default): FiLM and the CDNA
layer are linear in ``[a_t, LSTM(z_t), c]``, so the action and the context enter the motion kernels
and the norms' scale and shift as a sum: how strongly a push turns the object cannot depend on
where its hidden weight sits. A two-layer MLP (``U → M → M``, ReLU, PyTorch's default init) over the
same vector gives products of action and context; its output is appended to the vector that FiLM and
the CDNA layer read (width ``U + M``). The tiled maps keep the ``U`` raw entries, so the convs cost
the same.

One deliberate addition to SAVP: the CDNA dense layer reads ``[flatten(enc2 state), cond]`` rather
than the state alone. The instance norm after every conv and on the ConvLSTM gates removes a
spatially constant input (the tiled conditioning) everywhere except near the zero-padded borders,
so without it the action reaches the motion kernels only through border effects (a tiny model
then failed to learn action-dependent motion in a few hundred steps; with it, it does).

Initialisation (SAVP): conv and linear weights truncated normal (std 0.02), biases zero, norms
γ = 1, β = 0; the z LSTM keeps the PyTorch default. With this init the CDNA kernels start as
near-identity and the masks near-uniform, so an untrained model roughly copies its input frame.

Speed (the numerics are those of the layout above, to float rounding): the tiled maps are never built;
each conditioned conv adds their share from the vector (:func:`~evf_rl.modules.convlstm.constant_map_conv`,
a third to three quarters of those convs' FLOPs at SAVP's widths), and the convolutions run on
channels-last activations (oneDNN's fast layout). :meth:`VideoPredictor.forward` is one step, the
graph that ``torch.compile`` should see (the unrolled rollout is too large to compile).

Reference: EVF paper §Model Architectures; SAVP ``SAVPCell`` (``video_prediction/models/savp_model.py``).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from evf_rl.modules.convlstm import ConvLSTMCell, constant_map_conv

__all__ = ["VideoPredictor", "scheduled_sampling_probability"]

RELU_SHIFT = 1e-12


def scheduled_sampling_probability(step: int | torch.Tensor, k: float = 900.0) -> float | torch.Tensor:
    """Probability of feeding the ground-truth frame at training step ``step`` (inverse sigmoid).

    ``p = k / (k + exp(step / k))``, forced to 0 once below 1e-3 (SAVP).

    Args:
        step: the training step, a Python int or a 0-d tensor (the loss's step counter: then ``p`` is
            computed on its device, without reading the step back to the host).
        k: the schedule's scale (SAVP: 900).

    Returns:
        ``p``, a float for an int ``step``, a float32 0-d tensor for a tensor ``step``.

    Examples:
        >>> round(scheduled_sampling_probability(0), 4)
        0.9989
        >>> scheduled_sampling_probability(20000)
        0.0
        >>> scheduled_sampling_probability(torch.tensor(20000))
        tensor(0.)
    """
    if isinstance(step, torch.Tensor):
        p = k / (k + torch.exp(step.to(torch.float32) / k))  # exp overflows to inf: p = 0
        return torch.where(p >= 1e-3, p, torch.zeros_like(p))
    x = step / k
    if x > 700:  # exp overflow guard; p is 0 long before
        return 0.0
    p = k / (k + math.exp(x))
    return p if p >= 1e-3 else 0.0


def _init_savp(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            nn.init.trunc_normal_(m.weight, std=0.02, a=-0.04, b=0.04)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class _ConvBlock(nn.Module):
    """conv → (2×2 avg-pool | ×2 bilinear upsample before the conv | none) → IN (→ FiLM) → ReLU.

    The conv's last ``c_in - C`` input channels are the tiled conditioning, given as ``tiled``
    ``[N, U]`` (:func:`~evf_rl.modules.convlstm.constant_map_conv`; upsampling a constant map leaves
    it constant). With ``film_dim > 0`` the normalised maps are modulated by ``1 + γ(u)`` and shifted
    by ``β(u)``, both linear in ``film`` ``[N, film_dim]`` (zero-initialised).
    """

    def __init__(self, c_in: int, c_out: int, kernel_size: int, resample: str, film_dim: int = 0) -> None:
        super().__init__()
        self.resample = resample
        self.conv = nn.Conv2d(c_in, c_out, kernel_size, padding=kernel_size // 2)
        self.norm = nn.InstanceNorm2d(c_out, affine=True)
        self.film = nn.Linear(film_dim, 2 * c_out) if film_dim > 0 else None

    def forward(self, x: torch.Tensor, *, tiled: torch.Tensor | None = None,
                film: torch.Tensor | None = None) -> torch.Tensor:
        if self.resample == "up":
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
        C = x.shape[1]
        w, b = self.conv.weight, self.conv.bias
        x = F.conv2d(x, w[:, :C], b, padding=self.conv.padding)
        if tiled is not None:
            x = x + constant_map_conv(tiled, w[:, C:], (x.shape[-2], x.shape[-1]))
        if self.resample == "down":
            x = F.avg_pool2d(x, 2)
        x = self.norm(x)
        if self.film is not None:
            gamma, beta = self.film(film)[:, :, None, None].chunk(2, dim=1)  # [N, c_out, 1, 1] each
            x = x * (1.0 + gamma) + beta
        return F.relu(x)


class VideoPredictor(nn.Module):
    """SAVP generator conditioned on ``[a_t, LSTM(z_t), c]`` in every conv and ConvLSTM input.

    Args:
        action_dim: ``A``.
        z_dim: ``Dz`` (≥ 1); z goes through an LSTM cell whose state carries over time (SAVP ``rnn_z``).
        context_dim: ``Dc``; 0 gives the SAVP baseline (no context input).
        image_size: ``S``, a multiple of 8, at least 16 (64 default; 16 and 32 are test sizes).
        channels: image channels.
        ngf: base width; layers are ngf/2ngf/4ngf/2ngf/ngf (SAVP: 32).
        lstm_kernel_size: ConvLSTM kernel (SAVP: 5).
        num_cdna_kernels: ``K`` (SAVP: 4).
        cdna_kernel_size: ``k`` (SAVP: 5).
        schedule_sampling_k: ``None`` (default) feeds ground truth on the context frames only and the
            model's own predictions afterwards; a float ``k`` (SAVP: 900) enables scheduled sampling
            in :meth:`rollout` with ``P(GT) = k / (k + exp(step / k))`` drawn per batch item.
        conditioning: ``"concat"`` (the paper's tiled concatenation) or ``"film"`` (concatenation
            plus FiLM of every conv block's instance norm; see the module docstring).
        interaction_dim: ``M``, the width of the interaction MLP whose output FiLM and the CDNA layer
            also read (see the module docstring); 0 (default): none, SAVP's linear conditioning.

    Examples:
        >>> g = VideoPredictor(action_dim=4, z_dim=2, context_dim=3, image_size=16, ngf=4)
        >>> frames, action = torch.rand(2, 4, 3, 16, 16), torch.rand(2, 4, 4)
        >>> pred = g.rollout(frames, action, torch.randn(2, 3, 2), torch.randn(2, 3), context_frames=2)
        >>> pred.shape
        torch.Size([2, 3, 3, 16, 16])

    Reference: EVF §Model Architectures; SAVP §2 (``SAVPCell``).
    """

    def __init__(
        self,
        *,
        action_dim: int,
        z_dim: int = 8,
        context_dim: int = 0,
        image_size: int = 64,
        channels: int = 3,
        ngf: int = 32,
        lstm_kernel_size: int = 5,
        num_cdna_kernels: int = 4,
        cdna_kernel_size: int = 5,
        schedule_sampling_k: float | None = None,
        conditioning: Literal["concat", "film"] = "concat",
        interaction_dim: int = 0,
    ) -> None:
        super().__init__()
        if conditioning not in ("concat", "film"):
            raise ValueError(f"conditioning: expected 'concat' or 'film', got {conditioning!r}")
        if interaction_dim < 0:
            raise ValueError(f"interaction_dim must be >= 0, got {interaction_dim}")
        if image_size % 8 != 0 or image_size < 16:
            raise ValueError(f"image_size must be a multiple of 8 and >= 16, got {image_size}")
        if z_dim < 1:
            raise ValueError(f"z_dim must be >= 1, got {z_dim}")
        if cdna_kernel_size % 2 != 1:
            raise ValueError(f"cdna_kernel_size must be odd, got {cdna_kernel_size}")
        self.action_dim, self.z_dim, self.context_dim = action_dim, z_dim, context_dim
        self.image_size, self.channels, self.ngf = image_size, channels, ngf
        self.num_cdna_kernels, self.cdna_kernel_size = num_cdna_kernels, cdna_kernel_size
        self.schedule_sampling_k, self.conditioning = schedule_sampling_k, conditioning
        self.interaction_dim = interaction_dim
        U = action_dim + z_dim + context_dim
        self.cond_dim = U
        g, lk = ngf, lstm_kernel_size
        fd = U + interaction_dim if conditioning == "film" else 0  # FiLM reads [u, MLP(u)]
        self.z_lstm = nn.LSTMCell(z_dim, z_dim)
        self.enc0 = _ConvBlock(2 * channels + U, g, 5, "down", fd)
        self.enc1 = _ConvBlock(g + U, 2 * g, 3, "down", fd)
        self.enc2 = _ConvBlock(2 * g + U, 4 * g, 3, "down", fd)
        self.dec0 = _ConvBlock(4 * g + U, 2 * g, 3, "up", fd)
        self.dec1 = _ConvBlock(4 * g + U, g, 3, "up", fd)  # [dec0, enc1]
        self.dec2 = _ConvBlock(2 * g + U, g, 3, "up", fd)  # [dec1, enc0]
        self.lstms = nn.ModuleList(
            [ConvLSTMCell(c + U, c, lk) for c in (g, 2 * g, 4 * g, 2 * g, g)]
        )  # after enc0, enc1, enc2, dec0, dec1
        K, k = num_cdna_kernels, cdna_kernel_size
        bottom = image_size // 8
        self.cdna = nn.Linear(4 * g * bottom * bottom + U + interaction_dim, K * k * k)
        self.scratch_features = _ConvBlock(g, g, 3, "none", fd)
        self.scratch_out = nn.Conv2d(g, channels, 3, padding=1)
        self.mask_features = _ConvBlock(g, g, 3, "none", fd)
        self.mask_out = nn.Conv2d(g + (K + 3) * channels, K + 3, 3, padding=1)
        self.interaction = None
        if interaction_dim > 0:
            self.interaction = nn.Sequential(
                nn.Linear(U, interaction_dim), nn.ReLU(), nn.Linear(interaction_dim, interaction_dim)
            )
        _init_savp(self)
        if self.interaction is not None:  # the default init: SAVP's std 0.02 would start it near zero
            for m in self.interaction:
                if isinstance(m, nn.Linear):
                    m.reset_parameters()
        for m in self.modules():  # FiLM starts as the identity: an untrained FiLM model is the concat one
            if isinstance(m, _ConvBlock) and m.film is not None:
                nn.init.zeros_(m.film.weight)
                nn.init.zeros_(m.film.bias)

    # ----------------------------------------------------------------------------------------- state
    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes of every recurrent tensor, keyed as in :meth:`initial_state`."""
        g, S = self.ngf, self.image_size
        sizes = [(g, S // 2), (2 * g, S // 4), (4 * g, S // 8), (2 * g, S // 4), (g, S // 2)]
        shapes: dict[str, tuple[int, ...]] = {}
        for i, (c, s) in enumerate(sizes):
            shapes[f"convlstm{i}_h"] = (c, s, s)
            shapes[f"convlstm{i}_c"] = (c, s, s)
        shapes["z_lstm_h"] = (self.z_dim,)
        shapes["z_lstm_c"] = (self.z_dim,)
        return shapes

    def initial_state(
        self, batch_size: int | tuple[int, ...], *, device=None, dtype: torch.dtype | None = None
    ) -> dict[str, torch.Tensor]:
        """Zero recurrent state ``{name: [*batch_size, *shape]}`` (SAVP: no learned initial state)."""
        bs = (batch_size,) if isinstance(batch_size, int) else tuple(batch_size)
        dtype = dtype if dtype is not None else torch.get_default_dtype()
        return {k: torch.zeros(*bs, *s, device=device, dtype=dtype) for k, s in self.state_shapes().items()}

    # ------------------------------------------------------------------------------------------ step
    def modulation(self, cond: torch.Tensor) -> torch.Tensor:
        """The vector FiLM and the CDNA layer read: ``cond`` ``[N, U]``, with the interaction MLP's
        output appended when ``interaction_dim > 0`` (``[N, U + M]``)."""
        if self.interaction is None:
            return cond
        return torch.cat([cond, self.interaction(cond)], dim=-1)

    def _cdna(self, frame: torch.Tensor, bottom: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``K`` CDNA transforms of ``frame`` ``[N, C, H, W]`` -> ``[N, K, C, H, W]``."""
        N, C, H, W = frame.shape
        K, k = self.num_cdna_kernels, self.cdna_kernel_size
        kernels = self.cdna(torch.cat([bottom.flatten(1), cond], dim=1)).view(N, K, k, k)
        identity = torch.zeros(k, k, device=frame.device, dtype=frame.dtype)
        identity[k // 2, k // 2] = 1.0
        kernels = F.relu(kernels + identity - RELU_SHIFT) + RELU_SHIFT
        kernels = kernels / kernels.sum(dim=(-2, -1), keepdim=True)
        # one grouped conv for all samples: group (n, c) holds the K kernels of sample n
        weight = kernels[:, None].expand(N, C, K, k, k).reshape(N * C * K, 1, k, k)
        p = k // 2  # replicate padding from edge copies (inductor mis-strides replication_pad2d's backward)
        rows = torch.cat([frame[:, :, :1].expand(N, C, p, W), frame, frame[:, :, -1:].expand(N, C, p, W)], dim=2)
        padded = torch.cat([rows[..., :1].expand(-1, -1, -1, p), rows, rows[..., -1:].expand(-1, -1, -1, p)], dim=3)
        padded = padded.reshape(1, N * C, H + 2 * p, W + 2 * p)
        out = F.conv2d(padded, weight, groups=N * C)  # [1, N*C*K, H, W]
        return out.view(N, C, K, H, W).transpose(1, 2)

    def step(
        self,
        frame: torch.Tensor,
        first_frame: torch.Tensor,
        action: torch.Tensor,
        z: torch.Tensor,
        context: torch.Tensor | None,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One step, :meth:`forward`, on inputs made contiguous here, outside a compiled graph (after
        ``predictor.compile()``): every step of a rollout then has the same strides, and compiles once."""
        c = None if context is None else context.contiguous()
        return self(frame.contiguous(), first_frame.contiguous(), action.contiguous(), z.contiguous(), c,
                    {k: v.contiguous() for k, v in state.items()})

    def forward(
        self,
        frame: torch.Tensor,
        first_frame: torch.Tensor,
        action: torch.Tensor,
        z: torch.Tensor,
        context: torch.Tensor | None,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Predict the next frame from the current one; leading dims of all inputs are batch dims.

        ``predictor.compile()`` compiles it in place (the parameter names, and so the checkpoints, stay
        those of the eager module); :meth:`rollout` calls it through :meth:`step`.

        Args:
            frame: current frame ``I_t`` ``[..., C, H, W]`` float in [0, 1] (GT or generated).
            first_frame: ``I_0`` ``[..., C, H, W]``.
            action: ``a_t`` ``[..., A]``.
            z: ``z_t`` ``[..., Dz]``.
            context: ``c`` ``[..., Dc]``, or ``None`` when ``context_dim == 0``.
            state: recurrent state as from :meth:`initial_state` (``[..., *shape]`` per entry).

        Returns:
            ``(pred_frame [..., C, H, W] in [0, 1], new_state)``.
        """
        lead = frame.shape[:-3]
        N = math.prod(lead)
        C, H, W = frame.shape[-3:]
        if (C, H, W) != (self.channels, self.image_size, self.image_size):
            raise ValueError(
                f"frame: expected [..., {self.channels}, {self.image_size}, {self.image_size}], got {tuple(frame.shape)}"
            )
        if (context is None) != (self.context_dim == 0):
            raise ValueError(
                f"context: expected {'None' if self.context_dim == 0 else f'[..., {self.context_dim}]'}, "
                f"got {None if context is None else tuple(context.shape)}"
            )
        cl = torch.channels_last  # the convolutions' fast layout on CPU (oneDNN) and GPU

        def flat_(v: torch.Tensor) -> torch.Tensor:
            v = v.reshape(N, *v.shape[len(lead):])
            return v.contiguous(memory_format=cl) if v.ndim == 4 else v

        flat = {k: flat_(v) for k, v in state.items()}
        # the frames stay contiguous: the CDNA convolves their (n, c) planes
        frame, first_frame = frame.reshape(N, C, H, W), first_frame.reshape(N, C, H, W)
        zh, zc = self.z_lstm(z.reshape(N, -1), (flat["z_lstm_h"], flat["z_lstm_c"]))
        parts = [action.reshape(N, -1), zh] + ([] if context is None else [context.reshape(N, -1)])
        cond = torch.cat(parts, dim=-1)  # [N, U], tiled
        mod = self.modulation(cond)  # read by FiLM and the CDNA layer
        new = {"z_lstm_h": zh, "z_lstm_c": zc}

        def lstm(i: int, x: torch.Tensor) -> torch.Tensor:
            h, (h, c) = self.lstms[i](x, (flat[f"convlstm{i}_h"], flat[f"convlstm{i}_c"]), cond=cond)
            new[f"convlstm{i}_h"], new[f"convlstm{i}_c"] = h, c
            return h

        frames = torch.cat([frame, first_frame], 1).contiguous(memory_format=cl)  # [N, 2C, S, S]
        e0 = lstm(0, self.enc0(frames, tiled=cond, film=mod))  # [N, g, S/2, S/2]
        e1 = lstm(1, self.enc1(e0, tiled=cond, film=mod))  # [N, 2g, S/4, S/4]
        e2 = lstm(2, self.enc2(e1, tiled=cond, film=mod))  # [N, 4g, S/8, S/8]
        d0 = lstm(3, self.dec0(e2, tiled=cond, film=mod))  # [N, 2g, S/4, S/4]
        d1 = lstm(4, self.dec1(torch.cat([d0, e1], 1), tiled=cond, film=mod))  # [N, g, S/2, S/2]
        d2 = self.dec2(torch.cat([d1, e0], 1), tiled=cond, film=mod)  # [N, g, S, S]

        scratch = torch.sigmoid(self.scratch_out(self.scratch_features(d2, film=mod)))  # [N, C, S, S]
        candidates = torch.cat(
            [self._cdna(frame, e2, mod), frame[:, None], first_frame[:, None], scratch[:, None]], dim=1
        )  # [N, K+3, C, S, S]
        logits = self.mask_out(torch.cat([self.mask_features(d2, film=mod), candidates.flatten(1, 2)], 1))
        masks = torch.softmax(logits, dim=1)  # [N, K+3, S, S]
        pred = (masks[:, :, None] * candidates).sum(1)  # [N, C, S, S]
        pred = pred.reshape(*lead, C, H, W)
        return pred.contiguous(), {k: v.reshape(*lead, *v.shape[1:]).contiguous() for k, v in new.items()}

    # --------------------------------------------------------------------------------------- rollout
    def rollout(
        self,
        frames: torch.Tensor,
        action: torch.Tensor,
        z: torch.Tensor,
        context: torch.Tensor | None = None,
        *,
        context_frames: int = 2,
        sampling_step: int | torch.Tensor | None = None,
        state: dict[str, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Unroll over time: step ``t`` predicts frame ``t+1``, for ``t = 0 .. T-2``.

        The input frame at step ``t`` is the ground truth for ``t < context_frames`` (teacher
        forcing), otherwise the previous prediction; with ``schedule_sampling_k`` set, the module in
        training mode and ``sampling_step`` given, each batch item is fed its ground truth with the
        scheduled probability wherever ``frames`` has it.

        Args:
            frames: ground-truth frames ``[B, T_f, C, H, W]`` float in [0, 1], ``T_f >= context_frames``
                (``T_f`` may be shorter than ``T``: later frames are only used by scheduled sampling).
            action: ``[B, T, A]``; ``T`` sets the number of predicted frames ``T - 1``.
            z: ``[B, T-1, Dz]``.
            context: ``[B, Dc]`` or ``None``.
            context_frames: number of ground-truth frames always fed.
            sampling_step: training step for scheduled sampling, an int or a 0-d tensor (the loss's
                counter; with a tensor the draws are made whatever ``p`` is, so that nothing waits
                for the device).
            state: initial recurrent state (default zeros).
            generator: random generator for the scheduled-sampling draws.

        Returns:
            predicted frames ``[B, T-1, C, H, W]`` in [0, 1].
        """
        B, T_f, C, H, W = frames.shape
        T = action.shape[1]
        if T_f < min(context_frames, T - 1):
            raise ValueError(f"frames: expected at least {context_frames} frames, got {T_f}")
        if z.shape[:2] != (B, T - 1):
            raise ValueError(f"z: expected [{B}, {T - 1}, {self.z_dim}], got {tuple(z.shape)}")
        p_gt: float | torch.Tensor = 0.0
        if self.schedule_sampling_k is not None and self.training and sampling_step is not None:
            p_gt = scheduled_sampling_probability(sampling_step, self.schedule_sampling_k)
        # a tensor p (a tensor step) is never read back: each item is drawn for, even when p = 0
        sample = isinstance(p_gt, torch.Tensor) or p_gt > 0.0
        state = self.initial_state(B, device=frames.device, dtype=frames.dtype) if state is None else state
        first, preds = frames[:, 0], []
        for t in range(T - 1):
            if t == 0 or t < context_frames:
                frame = frames[:, t]
            elif t < T_f and sample:
                use_gt = torch.rand(B, generator=generator, device=frames.device) < p_gt  # per batch item
                frame = torch.where(use_gt[:, None, None, None], frames[:, t], preds[-1])
            else:
                frame = preds[-1]
            pred, state = self.step(frame, first, action[:, t], z[:, t], context, state)
            preds.append(pred)
        return torch.stack(preds, dim=1)  # [B, T-1, C, H, W]
