"""HiVT's input embeddings (official module and parameter names)."""

from __future__ import annotations

from typing import cast

import torch
from torch import Tensor, nn

from fokd_pyg.nn.layers import init_weights

__all__ = ["MultipleInputEmbedding", "SingleInputEmbedding"]


class SingleInputEmbedding(nn.Module):
    """Three-layer MLP with LayerNorms: ``[..., in_channel]`` -> ``[..., out_channel]``."""

    def __init__(self, in_channel: int, out_channel: int) -> None:
        super().__init__()
        self.embed = nn.Sequential(
            nn.Linear(in_channel, out_channel),
            nn.LayerNorm(out_channel),
            nn.ReLU(inplace=True),
            nn.Linear(out_channel, out_channel),
            nn.LayerNorm(out_channel),
            nn.ReLU(inplace=True),
            nn.Linear(out_channel, out_channel),
            nn.LayerNorm(out_channel),
        )
        self.apply(init_weights)

    def forward(self, x: Tensor) -> Tensor:
        return self.embed(x)


class MultipleInputEmbedding(nn.Module):
    """Sum of per-input MLPs plus optional categorical embeddings, then an output MLP.

    ``out = aggr_embed(sum_i mlp_i(continuous_i) + sum_c categorical_c)``, all inputs
    ``[M, in_i]`` / categorical ``[M, out_channel]``; output ``[M, out_channel]``.
    The inputs are not modified.
    """

    def __init__(self, in_channels: list[int], out_channel: int) -> None:
        super().__init__()
        self.module_list = nn.ModuleList(
            [
                nn.Sequential(
                    nn.Linear(in_channel, out_channel),
                    nn.LayerNorm(out_channel),
                    nn.ReLU(inplace=True),
                    nn.Linear(out_channel, out_channel),
                )
                for in_channel in in_channels
            ]
        )
        self.aggr_embed = nn.Sequential(
            nn.LayerNorm(out_channel),
            nn.ReLU(inplace=True),
            nn.Linear(out_channel, out_channel),
            nn.LayerNorm(out_channel),
        )
        self.apply(init_weights)

    def forward(self, continuous: list[Tensor], categorical: list[Tensor] | None = None) -> Tensor:
        if len(continuous) != len(self.module_list):
            raise ValueError(
                f"expected {len(self.module_list)} continuous inputs, got {len(continuous)}"
            )
        # sum_i W_i h_i + b_i (+ categorical) accumulated in the GEMMs' C operand (addmm).
        mlps = [cast(nn.Sequential, m) for m in self.module_list]
        heads = [cast(nn.Linear, m[3]) for m in mlps]
        out: Tensor = sum(h.bias for h in heads)  # type: ignore[assignment]
        for emb in categorical or []:
            out = emb + out
        for mlp, head, x in zip(mlps, heads, continuous, strict=True):
            hidden = mlp[2](mlp[1](mlp[0](x)))
            out = torch.addmm(out, hidden, head.weight.t())
        return self.aggr_embed(out)
