"""HiVT's local encoder: agent-agent attention, temporal transformer, agent-map attention.

Every agent works in its own frame (rotation ``R_i`` by its heading, see
:mod:`fokd_pyg.nn.frames`). The agent-agent layer runs once over all ``T * N``
agent-step nodes (node ``t * N + i``) with the edges of every step in one edge set,
which is the official per-step loop written as one message-passing call.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fokd_pyg.nn.frames import rotate_into
from fokd_pyg.nn.hivt.embedding import MultipleInputEmbedding, SingleInputEmbedding
from fokd_pyg.nn.hivt.gated_attention import GatedAttention
from fokd_pyg.nn.hivt.inputs import HiVTInputs
from fokd_pyg.nn.hivt.temporal_encoder import TemporalEncoder
from fokd_pyg.nn.layers import init_weights
from fokd_pyg.nn.taps import Tap
from fokd_pyg.nn.target_blocks import TargetBlocks

__all__ = ["AAEncoder", "ALEncoder", "LocalEncoder", "MAP_CATEGORIES"]

#: Categorical attributes of the map nodes the agent-map layer attends to:
#: map node type -> ((parameter name, number of codes or None for ``T_obs - 1``), ...).
MAP_CATEGORIES: dict[str, tuple[tuple[str, int | None], ...]] = {
    "lane": (
        ("is_intersection_embed", 2),
        ("turn_direction_embed", 3),
        ("traffic_control_embed", 2),
    ),
    "proxy": (("agent_type_embed", 6), ("age_embed", None)),
}


class AAEncoder(GatedAttention):
    """Agent-agent attention at every observed step, in each target agent's frame.

    Args:
        historical_steps: ``T`` observed steps.
        node_dim: Size of a displacement (2).
        edge_dim: Size of a relative position (2).
        embed_dim: ``D``.
        num_heads: Attention heads.
        dropout: Dropout rate.
    """

    def __init__(
        self,
        historical_steps: int,
        node_dim: int,
        edge_dim: int,
        embed_dim: int,
        num_heads: int = 8,
        dropout: float = 0.1,
    ) -> None:
        super().__init__(embed_dim, num_heads, dropout)
        self.center_embed = SingleInputEmbedding(node_dim, embed_dim)
        self.nbr_embed = MultipleInputEmbedding([node_dim, edge_dim], embed_dim)
        self.lin_q = nn.Linear(embed_dim, embed_dim)
        self.lin_k = nn.Linear(embed_dim, embed_dim)
        self.lin_v = nn.Linear(embed_dim, embed_dim)
        self.bos_token = nn.Parameter(torch.empty(historical_steps, embed_dim))
        nn.init.normal_(self.bos_token, mean=0.0, std=0.02)
        self.apply(init_weights)

    def forward(
        self,
        x: Tensor,
        bos_mask: Tensor,
        cos: Tensor,
        sin: Tensor,
        edge_index: Tensor,
        rel: Tensor,
        dst_agent: Tensor,
    ) -> Tensor:
        """Per-step agent embeddings.

        Args:
            x: ``[N, T, 2]`` displacements, scene frame.
            bos_mask: ``[N, T]`` bool, steps that start a track segment.
            cos: ``[N]`` cosine of each agent's heading.
            sin: ``[N]`` sine of each agent's heading.
            edge_index: ``[2, E]`` over agent-step nodes ``t * N + i``.
            rel: ``[E, 2]`` source minus target position, scene frame.
            dst_agent: ``[E]`` target agent of every edge.

        Returns:
            ``[T, N, D]``.
        """
        num, steps = x.shape[0], x.shape[1]
        x_steps = x.transpose(0, 1)  # [T, N, 2]
        center = self.center_embed(rotate_into(x_steps, cos, sin))
        center = torch.where(bos_mask.t().unsqueeze(-1), self.bos_token.unsqueeze(-2), center)
        center = center.reshape(steps * num, -1)
        x_flat = x_steps.reshape(steps * num, -1)

        def key_value(part: slice | Tensor) -> tuple[Tensor, Tensor]:
            dst = dst_agent[part]
            c, s = cos.index_select(0, dst), sin.index_select(0, dst)
            x_src = x_flat.index_select(0, edge_index[0, part])
            nbr = self.nbr_embed([rotate_into(x_src, c, s), rotate_into(rel[part], c, s)])
            return self.heads(self.lin_k(nbr)), self.heads(self.lin_v(nbr))

        normed = self.norm1(center)
        query = self.heads(self.lin_q(normed))
        center = center + self.attention_block(query, key_value, normed, edge_index, steps * num)
        return self.feed_forward(center).view(steps, num, -1)


class ALEncoder(GatedAttention):
    """Agent-map attention: each agent attends to nearby lane segments or agent proxies.

    A map node ``m`` seen from agent ``i`` is embedded from its vector and its position
    relative to the agent (both in the agent's frame) plus learned embeddings of its
    categorical attributes (:data:`MAP_CATEGORIES`): lanes use ``is_intersection``,
    ``turn_direction``, ``traffic_control`` (official); proxies use the source agent's
    type (6 codes) and the proxy's age ``T_obs - 1 - time_step`` (``T_obs - 1`` codes).
    The aggregated message is tapped as ``map`` before the gated update.

    Args:
        node_dim: Size of a map vector (2).
        edge_dim: Size of a relative position (2).
        embed_dim: ``D``.
        num_heads: Attention heads.
        dropout: Dropout rate.
        map_nodes: ``"lane"`` or ``"proxy"``.
        historical_steps: ``T_obs`` (sizes the proxy age embedding).
    """

    def __init__(
        self,
        node_dim: int,
        edge_dim: int,
        embed_dim: int,
        num_heads: int = 8,
        dropout: float = 0.1,
        map_nodes: str = "lane",
        historical_steps: int = 20,
    ) -> None:
        super().__init__(embed_dim, num_heads, dropout)
        if map_nodes not in MAP_CATEGORIES:
            raise ValueError(
                f"map_nodes must be one of {sorted(MAP_CATEGORIES)}, got {map_nodes!r}"
            )
        self.map_nodes = map_nodes
        self.lane_embed = MultipleInputEmbedding([node_dim, edge_dim], embed_dim)
        self.lin_q = nn.Linear(embed_dim, embed_dim)
        self.lin_k = nn.Linear(embed_dim, embed_dim)
        self.lin_v = nn.Linear(embed_dim, embed_dim)
        self.category_names: list[str] = []
        for name, codes in MAP_CATEGORIES[map_nodes]:
            size = historical_steps - 1 if codes is None else codes
            self.register_parameter(name, nn.Parameter(torch.empty(size, embed_dim)))
            nn.init.normal_(getattr(self, name), mean=0.0, std=0.02)
            self.category_names.append(name)
        self.tap_map = Tap("map")
        self.apply(init_weights)

    def forward(
        self,
        x_agent: Tensor,
        map_vector: Tensor,
        categories: list[Tensor],
        edge_index: Tensor,
        rel: Tensor,
        cos: Tensor,
        sin: Tensor,
        tap_mask: Tensor | None = None,
        blocks: TargetBlocks | None = None,
    ) -> Tensor:
        """Agent features after attending to the map.

        Args:
            x_agent: ``[N, D]`` agent features.
            map_vector: ``[M, 2]`` map node vectors, scene frame.
            categories: One ``[M]`` long code tensor per categorical attribute.
            edge_index: ``[2, E]`` (map node, agent).
            rel: ``[E, 2]`` map node position minus agent position, scene frame.
            cos: ``[N]`` cosine of each agent's heading.
            sin: ``[N]`` sine of each agent's heading.
            tap_mask: ``[N]`` bool rows for the ``map`` tap.
            blocks: ``edge_index`` grouped by agent (:func:`target_blocks`); the
                attention then runs blocked (:meth:`blocked_attention_block`, the same
                function). None: per edge.

        Returns:
            ``[N, D]``.
        """
        if len(categories) != len(self.category_names):
            raise ValueError(
                f"{self.map_nodes} map needs {len(self.category_names)} categorical inputs "
                f"({self.category_names}), got {len(categories)}"
            )
        src, dst = edge_index
        table, code = self.category_table(categories)
        edge_code = code.index_select(0, src)

        def embed(edges: slice | Tensor) -> Tensor:
            """``[e, D]`` embeddings of the edges ``edges`` (a slice or edge indices)."""
            dst_part = dst[edges]
            c, s = cos.index_select(0, dst_part), sin.index_select(0, dst_part)
            vector = rotate_into(map_vector.index_select(0, src[edges]), c, s)
            category = table.index_select(0, edge_code[edges])
            return self.lane_embed([vector, rotate_into(rel[edges], c, s)], [category])

        def key_value(part: slice | Tensor) -> tuple[Tensor, Tensor]:
            emb = embed(part)
            return self.heads(self.lin_k(emb)), self.heads(self.lin_v(emb))

        normed = self.norm1(x_agent)
        query = self.heads(self.lin_q(normed))
        if blocks is None:
            update = self.attention_block(
                query, key_value, normed, edge_index, map_vector.shape[0], tap_mask
            )
        else:
            update = self.blocked_attention_block(
                query,
                lambda slots: embed(blocks.edge[slots]),
                self.lin_k,
                self.lin_v,
                normed,
                blocks,
                tap_mask,
            )
        return self.feed_forward(x_agent + update)

    def category_table(self, categories: list[Tensor]) -> tuple[Tensor, Tensor]:
        """Sum of the categorical embeddings for every code combination, and node codes.

        Returns ``table [C, D]`` (``C`` = product of the code counts, row-major) and
        ``code [M]`` with ``table[code[m]] = sum_c embed_c[categories[c][m]]``: one gather
        per edge instead of one per attribute, and a tiny table to scatter gradients into.
        """
        table = getattr(self, self.category_names[0])
        code = categories[0]
        for name, values in zip(self.category_names[1:], categories[1:], strict=True):
            embed = getattr(self, name)
            table = (table.unsqueeze(1) + embed.unsqueeze(0)).reshape(-1, embed.shape[1])
            code = code * embed.shape[0] + values
        return table, code

    def aggregated(self, inputs: Tensor, tap_mask: Tensor | None) -> Tensor:
        return self.tap_map(inputs, tap_mask)


class LocalEncoder(nn.Module):
    """Agent-agent encoder, temporal encoder and agent-map encoder (official names).

    Taps: ``agent`` (temporal encoder output ``[N, D]``), ``map`` (in
    :class:`ALEncoder`), ``fusion`` (agent-map encoder output ``[N, D]``).
    """

    def __init__(
        self,
        historical_steps: int,
        node_dim: int,
        edge_dim: int,
        embed_dim: int,
        num_heads: int = 8,
        dropout: float = 0.1,
        num_temporal_layers: int = 4,
        map_nodes: str = "lane",
    ) -> None:
        super().__init__()
        self.aa_encoder = AAEncoder(
            historical_steps, node_dim, edge_dim, embed_dim, num_heads, dropout
        )
        self.temporal_encoder = TemporalEncoder(
            historical_steps, embed_dim, num_heads, num_temporal_layers, dropout
        )
        self.al_encoder = ALEncoder(
            node_dim, edge_dim, embed_dim, num_heads, dropout, map_nodes, historical_steps
        )
        self.tap_agent = Tap("agent")
        self.tap_fusion = Tap("fusion")

    def forward(self, inputs: HiVTInputs) -> Tensor:
        """Local embeddings ``[N, D]`` of every agent (see :class:`HiVTInputs`)."""
        out = self.aa_encoder(
            inputs.x,
            inputs.bos_mask,
            inputs.cos,
            inputs.sin,
            inputs.aa_edge_index,
            inputs.aa_rel,
            inputs.aa_dst,
        )
        out = self.temporal_encoder(out, inputs.padding_mask)
        out = self.tap_agent(out, inputs.current)
        out = self.al_encoder(
            out,
            inputs.map_vector,
            inputs.map_categories,
            inputs.map_edge_index,
            inputs.map_rel,
            inputs.cos,
            inputs.sin,
            inputs.current,
            inputs.map_blocks,
        )
        return self.tap_fusion(out, inputs.current)
