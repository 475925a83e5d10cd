"""LaneGCN's distance-gated attention and its fusion blocks A2M, M2A and A2A.

:func:`radius_edges` joins, scene by scene, every context node to every target node at
most ``radius`` metres away (``sqrt(dx^2 + dy^2) <= radius``, as LaneGCN): A2M reads
actors within 7 m of a lane node, M2A lane nodes within 6 m of an actor, A2A actors
within 100 m of an actor (itself included).

:class:`FusionAttention` (a :class:`~torch_geometric.nn.conv.MessagePassing` layer) is
LaneGCN's attention block. Over an edge ``j -> i`` (context ``j``, target ``i``) the
message is

``m_ij = W_m LinearNorm([rel(p_i - p_j), q_i, x_j])``, ``q_i = LinearNorm(x_i)``,

with ``rel`` a :class:`~.layers.PointEmbed` of the relative position; the messages are
summed (no softmax: the radius is the gate) and the target updates as

``h_i = relu(norm(W_a x_i + sum_j m_ij))``, ``x_i' = relu(LinearNorm(h_i) + x_i)``.

LaneGCN skips ``norm`` when the context is empty; here that holds per scene (a target
whose scene has no context node at all), so a batch gives what its scenes give one by
one. (The official code decides it for the whole batch, and offsets the context indices
of later scenes wrongly once a scene has no edge.)

Blocks: :class:`A2M` (actors -> lane nodes, after fusing the four lane attributes into
the node feature), :class:`M2A` (lane nodes -> actors) and :class:`A2A` (actors ->
actors), two attention layers each.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn.conv import MessagePassing

from fokd_pyg.nn.lanegcn.layers import LinearNorm, PointEmbed, RowNorm

__all__ = ["A2A", "A2M", "FusionAttention", "FusionBlock", "M2A", "empty_context", "radius_edges"]


def radius_edges(
    target_pos: Tensor,
    target_batch: Tensor,
    source_pos: Tensor,
    source_batch: Tensor,
    radius: float,
    num_scenes: int,
    target_mask: Tensor | None = None,
    source_mask: Tensor | None = None,
) -> Tensor:
    """Context -> target pairs of the same scene at most ``radius`` apart.

    Args:
        target_pos: ``[N_t, 2]`` target positions; ``target_batch [N_t]`` their scenes.
        source_pos: ``[N_s, 2]`` context positions; ``source_batch [N_s]`` their scenes.
        radius: Largest distance (inclusive).
        num_scenes: Number of scenes ``B``.
        target_mask: ``[N_t]`` bool, targets that may receive (None: all).
        source_mask: ``[N_s]`` bool, context nodes that may send (None: all).

    Returns:
        ``edge_index [2, E]`` (context index, target index), sorted by scene, then
        target, then context.
    """
    edges = []
    for b in range(num_scenes):
        t_sel = target_batch == b
        s_sel = source_batch == b
        if target_mask is not None:
            t_sel = t_sel & target_mask
        if source_mask is not None:
            s_sel = s_sel & source_mask
        t_idx, s_idx = t_sel.nonzero().view(-1), s_sel.nonzero().view(-1)
        if t_idx.numel() == 0 or s_idx.numel() == 0:
            continue
        diff = target_pos[t_idx].unsqueeze(1) - source_pos[s_idx].unsqueeze(0)
        close = torch.sqrt((diff**2).sum(-1)) <= radius
        ti, si = close.nonzero(as_tuple=True)
        edges.append(torch.stack([s_idx[si], t_idx[ti]]))
    if not edges:
        return torch.zeros(2, 0, dtype=torch.long, device=target_pos.device)
    return torch.cat(edges, dim=1)


def empty_context(
    target_batch: Tensor, source_batch: Tensor, num_scenes: int, source_mask: Tensor | None = None
) -> Tensor:
    """``[N_t]`` bool: the target's scene has no (unmasked) context node."""
    if source_mask is not None:
        source_batch = source_batch[source_mask]
    count = torch.bincount(source_batch, minlength=num_scenes)
    return count[target_batch] == 0


class FusionAttention(MessagePassing):
    """One LaneGCN attention layer (see the module docstring).

    Args:
        dim: Target width (``n_agt``).
        context_dim: Context width (``n_ctx``).
    """

    def __init__(self, dim: int, context_dim: int) -> None:
        super().__init__(aggr="add")
        self.rel_embed = PointEmbed(context_dim, act=True)
        self.query = LinearNorm(dim, context_dim)
        self.msg_in = LinearNorm(3 * context_dim, dim)
        self.msg_out = nn.Linear(dim, dim, bias=False)
        self.self_lin = nn.Linear(dim, dim, bias=False)
        self.norm = RowNorm(dim)
        self.out = LinearNorm(dim, dim, act=False)

    def forward(
        self,
        x: Tensor,
        context: Tensor,
        pos: Tensor,
        context_pos: Tensor,
        edge_index: Tensor,
        empty: Tensor,
    ) -> Tensor:
        """Update the targets.

        Args:
            x: ``[N_t, dim]`` target features; ``pos [N_t, 2]`` their positions.
            context: ``[N_s, context_dim]``; ``context_pos [N_s, 2]``.
            edge_index: ``[2, E]`` (context, target), e.g. from :func:`radius_edges`.
            empty: ``[N_t]`` bool, the target's scene has no context (:func:`empty_context`).

        Returns:
            ``[N_t, dim]``.
        """
        q = self.query(x)
        agg = self.propagate(
            edge_index,
            x=(context, x),
            q=q,
            pos=(context_pos, pos),
            size=(context.shape[0], x.shape[0]),
        )
        h = self.self_lin(x) + agg
        h = F.relu(torch.where(empty.unsqueeze(-1), h, self.norm(h)))
        return F.relu(self.out(h) + x)

    def message(self, x_j: Tensor, q_i: Tensor, pos_i: Tensor, pos_j: Tensor) -> Tensor:
        rel = self.rel_embed(pos_i - pos_j)
        return self.msg_out(self.msg_in(torch.cat([rel, q_i, x_j], dim=-1)))


class FusionBlock(nn.Module):
    """``num_layers`` :class:`FusionAttention` layers over one edge set (M2A, A2A).

    Args:
        dim: Target width.
        context_dim: Context width.
        num_layers: Layers (2).
    """

    def __init__(self, dim: int, context_dim: int, num_layers: int = 2) -> None:
        super().__init__()
        self.layers = nn.ModuleList([FusionAttention(dim, context_dim) for _ in range(num_layers)])

    def forward(
        self,
        x: Tensor,
        context: Tensor | None,
        pos: Tensor,
        context_pos: Tensor,
        edge_index: Tensor,
        empty: Tensor,
    ) -> Tensor:
        """As :meth:`FusionAttention.forward`; ``context=None`` attends to the targets
        themselves as they are updated (A2A)."""
        for layer in self.layers:
            x = layer(x, x if context is None else context, pos, context_pos, edge_index, empty)
        return x


class M2A(FusionBlock):
    """Lane nodes -> actors (within 6 m): ``[N, D] -> [N, D]``."""


class A2A(FusionBlock):
    """Actors -> actors (within 100 m): ``[N, D] -> [N, D]``; call with ``context=None``."""


class A2M(FusionBlock):
    """Actors -> lane nodes (within 7 m), after ``meta``: ``LinearNorm([x, attributes])``.

    Args:
        dim: Lane-node width.
        context_dim: Actor width.
        num_meta: Lane attributes (4).
        num_layers: Attention layers (2).
    """

    def __init__(self, dim: int, context_dim: int, num_meta: int = 4, num_layers: int = 2) -> None:
        super().__init__(dim, context_dim, num_layers)
        self.meta = LinearNorm(dim + num_meta, dim)

    def forward(  # type: ignore[override]
        self,
        x: Tensor,
        meta: Tensor,
        context: Tensor,
        pos: Tensor,
        context_pos: Tensor,
        edge_index: Tensor,
        empty: Tensor,
    ) -> Tensor:
        """``x [L, D]`` lane nodes and ``meta [L, num_meta]`` attributes; the rest as
        :meth:`FusionBlock.forward` with the actors as context."""
        x = self.meta(torch.cat([x, meta], dim=-1))
        return super().forward(x, context, pos, context_pos, edge_index, empty)
