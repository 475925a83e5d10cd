"""HiVT's global interactor: attention among agents with rotation-invariant edge embeddings."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fokd_pyg.nn.frames import rotate_into
from fokd_pyg.nn.hivt.embedding import MultipleInputEmbedding
from fokd_pyg.nn.hivt.gated_attention import GatedAttention
from fokd_pyg.nn.hivt.inputs import HiVTInputs
from fokd_pyg.nn.layers import init_weights
from fokd_pyg.nn.taps import Tap

__all__ = ["GlobalInteractor", "GlobalInteractorLayer"]


class GlobalInteractorLayer(GatedAttention):
    """One global layer: keys / values are node plus edge projections (official names)."""

    def __init__(self, embed_dim: int, num_heads: int = 8, dropout: float = 0.1) -> None:
        super().__init__(embed_dim, num_heads, dropout)
        self.lin_q_node = nn.Linear(embed_dim, embed_dim)
        self.lin_k_node = nn.Linear(embed_dim, embed_dim)
        self.lin_k_edge = nn.Linear(embed_dim, embed_dim)
        self.lin_v_node = nn.Linear(embed_dim, embed_dim)
        self.lin_v_edge = nn.Linear(embed_dim, embed_dim)

    def forward(self, x: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
        """``x [N, D]``, ``edge_index [2, E]``, ``edge_attr [E, D]`` -> ``[N, D]``."""
        normed = self.norm1(x)
        query = self.heads(self.lin_q_node(normed))
        key_node, value_node = self.lin_k_node(normed), self.lin_v_node(normed)
        src = edge_index[0]

        def key_value(part: slice | Tensor) -> tuple[Tensor, Tensor]:
            edge, src_part = edge_attr[part], src[part]
            key = key_node.index_select(0, src_part) + self.lin_k_edge(edge)
            value = value_node.index_select(0, src_part) + self.lin_v_edge(edge)
            return self.heads(key), self.heads(value)

        x = x + self.attention_block(query, key_value, normed, edge_index, x.shape[0])
        return self.feed_forward(x)


class GlobalInteractor(nn.Module):
    """Agent-agent attention at the current step, ``num_layers`` deep, then ``K`` heads.

    The edge ``j -> i`` is embedded from ``pos_j - pos_i`` in agent ``i``'s frame and
    ``(cos, sin)`` of ``heading_j - heading_i``: invariant to a rigid motion of the scene.
    Tap ``global``: the normalised interactor output ``[N, D]`` before the multi-mode
    projection.

    Args:
        historical_steps: ``T_obs``.
        embed_dim: ``D``.
        edge_dim: Size of a relative position (2).
        num_modes: ``K``.
        num_heads: Attention heads.
        num_layers: Interactor layers.
        dropout: Dropout rate.
    """

    def __init__(
        self,
        historical_steps: int,
        embed_dim: int,
        edge_dim: int,
        num_modes: int = 6,
        num_heads: int = 8,
        num_layers: int = 3,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.historical_steps = historical_steps
        self.embed_dim = embed_dim
        self.num_modes = num_modes
        self.rel_embed = MultipleInputEmbedding([edge_dim, edge_dim], embed_dim)
        self.global_interactor_layers = nn.ModuleList(
            [GlobalInteractorLayer(embed_dim, num_heads, dropout) for _ in range(num_layers)]
        )
        self.norm = nn.LayerNorm(embed_dim)
        self.multihead_proj = nn.Linear(embed_dim, num_modes * embed_dim)
        self.tap_global = Tap("global")
        self.apply(init_weights)

    def forward(self, local_embed: Tensor, inputs: HiVTInputs) -> Tensor:
        """``local_embed [N, D]`` -> per-mode global embeddings ``[K, N, D]``."""
        src, dst = inputs.global_edge_index
        now = inputs.pos[:, -1]
        c, s = inputs.cos.index_select(0, dst), inputs.sin.index_select(0, dst)
        rel_pos = rotate_into(now.index_select(0, src) - now.index_select(0, dst), c, s)
        rel_theta = inputs.heading.index_select(0, src) - inputs.heading.index_select(0, dst)
        rel_dir = torch.stack((torch.cos(rel_theta), torch.sin(rel_theta)), -1)
        rel_embed = self.rel_embed([rel_pos, rel_dir])
        x = local_embed
        for layer in self.global_interactor_layers:
            x = layer(x, inputs.global_edge_index, rel_embed)
        x = self.tap_global(self.norm(x), inputs.current)
        x = self.multihead_proj(x).view(-1, self.num_modes, self.embed_dim)
        return x.transpose(0, 1)
