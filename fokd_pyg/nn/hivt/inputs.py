"""What HiVT reads from a :class:`~fokd_pyg.graph.SceneGraph` (or a batch of them).

:func:`prepare_inputs` gathers the agent fields, builds the agent-agent edges of every
observed step and the global-interaction edges (both from one all-pairs set per
scene), and selects the map the agent-map layer attends to: ``lane`` nodes (teacher) or
``proxy`` nodes (mapless student). Nothing in ``data`` is modified.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from fokd_pyg.nn.hivt.edges import agent_step_edges, current_pairs, scene_pairs
from fokd_pyg.nn.target_blocks import TargetBlocks, target_blocks

__all__ = ["MAP_BLOCK_SIZE", "HiVTInputs", "prepare_inputs"]

#: Block size of the agent-map attention's edge blocks (agents have some 300 map
#: nodes within 50 m in Argoverse 1; 16 and 32 ran alike, 8 slower).
MAP_BLOCK_SIZE = 16

#: Categorical fields of each map source, in the order of ``MAP_CATEGORIES``.
_MAP_FIELDS: dict[str, tuple[str, ...]] = {
    "lane": ("is_intersection", "turn_direction", "traffic_control"),
    "proxy": ("agent_type", "time_step"),
}


@dataclass
class HiVTInputs:
    """Tensors of one (batched) forward pass; ``N`` agents, ``T`` observed steps.

    Attributes:
        x: ``[N, T, 2]`` displacements, scene frame.
        pos: ``[N, T, 2]`` positions, scene frame.
        padding_mask: ``[N, T]`` True where unobserved.
        bos_mask: ``[N, T]``.
        heading: ``[N]`` agent heading.
        cos: ``[N]`` ``cos(heading)``.
        sin: ``[N]`` ``sin(heading)``.
        current: ``[N]`` bool, observed at the current step ``T - 1``.
        aa_edge_index: ``[2, E_aa]`` agent-agent edges over agent-step nodes ``t * N + i``.
        aa_rel: ``[E_aa, 2]`` source minus target position at the edge's step.
        aa_dst: ``[E_aa]`` target agent of each agent-agent edge.
        global_edge_index: ``[2, E_g]`` pairs of agents both observed now, same scene.
        map_vector: ``[M, 2]`` map node vectors.
        map_categories: ``[M]`` long codes, one tensor per categorical attribute.
        map_edge_index: ``[2, E_m]`` (map node, agent) within the radius.
        map_rel: ``[E_m, 2]`` map node position minus the agent's current position.
        map_blocks: ``map_edge_index`` grouped by agent in blocks of
            :data:`MAP_BLOCK_SIZE` (:func:`~fokd_pyg.nn.target_blocks.target_blocks`),
            for the blocked agent-map attention (None: the per-edge attention, the
            same function).
    """

    x: Tensor
    pos: Tensor
    padding_mask: Tensor
    bos_mask: Tensor
    heading: Tensor
    cos: Tensor
    sin: Tensor
    current: Tensor
    aa_edge_index: Tensor
    aa_rel: Tensor
    aa_dst: Tensor
    global_edge_index: Tensor
    map_vector: Tensor
    map_categories: list[Tensor]
    map_edge_index: Tensor
    map_rel: Tensor
    map_blocks: TargetBlocks | None


def _scene_ids(data: HeteroData) -> str:
    ids = getattr(data, "scene_id", None)
    if ids is None:
        return "<unknown>"
    return ", ".join(map(str, ids)) if isinstance(ids, (list, tuple)) else str(ids)


def _codes(values: Tensor, num: int, field: str, data: HeteroData) -> Tensor:
    values = values.long()
    if values.numel() and (int(values.min()) < 0 or int(values.max()) >= num):
        raise ValueError(
            f"{field} codes must lie in [0, {num}), got [{int(values.min())}, "
            f"{int(values.max())}] (scenes {_scene_ids(data)})"
        )
    return values


def _map_inputs(
    data: HeteroData,
    map_nodes: str,
    historical_steps: int,
    agent_now: Tensor,
    radius: float,
    category_sizes: list[int],
) -> tuple[Tensor, list[Tensor], Tensor, Tensor]:
    edge_type = (map_nodes, "to", "agent")
    if map_nodes not in data.node_types or edge_type not in data.edge_types:
        teacher = map_nodes == "lane"
        input = "map" if teacher else "mapless"
        role = "a map-based teacher" if teacher else "a mapless student"
        raise ValueError(
            f"HiVT(input={input!r}) is {role} and needs {map_nodes!r} nodes and "
            f"{edge_type} edges, but the batch has none (scenes {_scene_ids(data)})"
        )
    store = data[map_nodes]
    categories = []
    for field, size in zip(_MAP_FIELDS[map_nodes], category_sizes, strict=True):
        values = store[field]
        if field == "time_step":  # proxy age: steps before the current one
            values = (historical_steps - 1) - values.long()
            field = "proxy age (T_obs - 1 - time_step)"
        categories.append(_codes(values, size, f"{map_nodes}.{field}", data))
    edge_index = data[edge_type].edge_index
    rel = store.position[edge_index[0]] - agent_now[edge_index[1]]
    keep = torch.linalg.vector_norm(rel, dim=-1) < radius
    if not bool(keep.all()):
        edge_index, rel = edge_index[:, keep], rel[keep]
    return store.vector, categories, edge_index, rel


def prepare_inputs(
    data: HeteroData,
    map_nodes: str,
    historical_steps: int,
    radius: float,
    category_sizes: list[int],
) -> HiVTInputs:
    """Collect a forward pass's tensors from ``data`` (not modified).

    Args:
        data: A :class:`~fokd_pyg.graph.SceneGraph` or a batch of them.
        map_nodes: ``"lane"`` or ``"proxy"``.
        historical_steps: ``T_obs`` the model was built for.
        radius: Agent-agent and agent-map distance cut (strict).
        category_sizes: Number of codes of each categorical map attribute.

    Raises:
        ValueError: ``data`` lacks the map nodes the model reads, has the wrong number
            of observed steps or out-of-range categorical codes (names the scenes).
    """
    agent = data["agent"]
    x = agent.x
    if x.dim() != 3 or x.shape[1] != historical_steps or x.shape[2] != 2:
        raise ValueError(
            f"agent.x must be [N, {historical_steps}, 2], got {tuple(x.shape)} "
            f"(scenes {_scene_ids(data)})"
        )
    num = x.shape[0]
    pos = agent.pos[:, :historical_steps]
    padding = agent.padding_mask[:, :historical_steps]
    observed = ~padding
    current = observed[:, -1]
    heading = agent.heading
    batch = agent.batch if "batch" in agent else torch.zeros(num, dtype=torch.long, device=x.device)
    pairs = scene_pairs(batch)
    aa_edge_index, aa_rel, aa_dst = agent_step_edges(pairs, pos, observed, radius)
    vector, categories, map_edge_index, map_rel = _map_inputs(
        data, map_nodes, historical_steps, pos[:, -1], radius, category_sizes
    )
    return HiVTInputs(
        x=x,
        pos=pos,
        padding_mask=padding,
        bos_mask=agent.bos_mask,
        heading=heading,
        cos=torch.cos(heading),
        sin=torch.sin(heading),
        current=current,
        aa_edge_index=aa_edge_index,
        aa_rel=aa_rel,
        aa_dst=aa_dst,
        global_edge_index=current_pairs(pairs, current),
        map_vector=vector,
        map_categories=categories,
        map_edge_index=map_edge_index,
        map_rel=map_rel,
        map_blocks=target_blocks(map_edge_index, num, MAP_BLOCK_SIZE),
    )
