"""Shared building blocks: weight initialisation, fused linear layers and fast dropout.

HiVT's graph-attention layer built on them is
:class:`~fokd_pyg.nn.hivt.gated_attention.GatedAttention`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "Dropout",
    "dropout_multiplier",
    "fused_linear",
    "fused_params",
    "init_weights",
    "keep_mask",
    "keep_scale",
]


def init_weights(module: nn.Module) -> None:
    """HiVT's initialisation: Xavier-uniform linear / attention weights, zero biases,
    unit LayerNorms, N(0, 0.02) embeddings. Use as ``model.apply(init_weights)``."""
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Embedding):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, nn.MultiheadAttention):
        if module.in_proj_weight is not None:
            bound = math.sqrt(6.0 / (2 * module.embed_dim))
            nn.init.uniform_(module.in_proj_weight, -bound, bound)
        if module.in_proj_bias is not None:
            nn.init.zeros_(module.in_proj_bias)
        nn.init.xavier_uniform_(module.out_proj.weight)
        if module.out_proj.bias is not None:
            nn.init.zeros_(module.out_proj.bias)


def fused_params(*layers: nn.Linear) -> tuple[Tensor, Tensor]:
    """Stacked ``(weight [sum(out), in], bias [sum(out)])`` of linear layers on one input."""
    weight = torch.cat([layer.weight for layer in layers], 0)
    bias = torch.cat([layer.bias for layer in layers], 0)
    return weight, bias


def fused_linear(x: Tensor, *layers: nn.Linear) -> Tensor:
    """``cat([layer(x) for layer in layers], -1)`` as one matmul: ``[..., sum(out)]``."""
    return F.linear(x, *fused_params(*layers))


#: Resolution of :func:`keep_mask`'s drop probability: 16-bit random numbers.
MASK_LEVELS = 1 << 16


def keep_mask(shape: tuple[int, ...] | torch.Size, p: float, like: Tensor) -> Tensor:
    """Bool mask of ``shape``, each element independently False (dropped) with
    probability ``round(p * 2^16) / 2^16`` (0.1 -> 0.100006), on ``like``'s device.

    On the CPU it draws 64-bit integers and uses three 16-bit fields of each (the fourth
    has a fixed top bit), a third of the generator calls of one ``rand`` per element and
    about 2.5x faster; elsewhere ``rand`` per element against the same quantised level.
    """
    numel = math.prod(shape)
    drop_levels = round(p * MASK_LEVELS)
    if drop_levels <= 0 or drop_levels >= MASK_LEVELS:  # keep all / drop all
        return torch.full(tuple(shape), drop_levels <= 0, dtype=torch.bool, device=like.device)
    if like.device.type != "cpu":
        rand = torch.rand(shape, device=like.device)
        return rand >= drop_levels / MASK_LEVELS
    draws = torch.empty((numel + 2) // 3, dtype=torch.int64).random_()
    fields = draws.view(torch.int16).view(-1, 4)[:, :3]  # uniform over [-2^15, 2^15)
    keep = fields >= drop_levels - MASK_LEVELS // 2
    return keep.view(-1)[:numel].view(shape)


def keep_scale(p: float) -> float:
    """``1 / P(keep)`` of :func:`keep_mask`: survivors scaled so the mean is unchanged
    (0 where everything is dropped: there are no survivors)."""
    kept = MASK_LEVELS - round(p * MASK_LEVELS)
    return MASK_LEVELS / kept if kept > 0 else 0.0


def dropout_multiplier(x: Tensor, p: float) -> Tensor:
    """``keep_mask * keep_scale`` as a tensor of ``x``'s shape and dtype: ``x * it`` is
    dropout in one multiplication (and one in the backward)."""
    return keep_mask(x.shape, p, x).to(x.dtype).mul_(keep_scale(p))


class Dropout(nn.Dropout):
    """:class:`torch.nn.Dropout` drawing its keep-mask with :func:`keep_mask`.

    Each element is zeroed with probability ``p`` rounded to a multiple of ``2^-16``,
    survivors scaled by the inverse keep probability (:func:`keep_scale`), so the
    expectation is unchanged, as ``nn.Dropout``; the mask costs about a third of
    ``bernoulli_`` on the CPU. Identity in eval mode or with ``p = 0``.
    """

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.p == 0.0:
            return x
        if self.p == 1.0:
            return x * 0.0
        return x * dropout_multiplier(x, self.p)
