"""HiVT (Zhou et al., CVPR 2022) on PyG: map-based teacher or mapless student."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.fx.experimental._config as fx_config
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.nn.contract import MAP_NODES, Recipe, check_input
from fokd_pyg.nn.hivt.decoder import MLPDecoder
from fokd_pyg.nn.hivt.gated_attention import GatedAttention
from fokd_pyg.nn.hivt.global_interactor import GlobalInteractor
from fokd_pyg.nn.hivt.inputs import HiVTInputs, prepare_inputs
from fokd_pyg.nn.hivt.local_encoder import LocalEncoder

#: ``edge_chunk`` of a compiled network: every edge set in one piece.
UNCHUNKED = 2**62

__all__ = ["HiVT"]


class HiVT(nn.Module):
    """Hierarchical Vector Transformer, parameter-for-parameter the official model.

    Local encoder (agent-agent attention at every observed step in each agent's own
    frame, temporal transformer with a CLS token, agent-map attention), global
    interactor (rotation-invariant relative poses), multimodal MLP decoder. Module and
    parameter names are the official ones (see :mod:`fokd_pyg.nn.hivt.official`).

    Parameters (official counts): HiVT-64 653,369 (local encoder 365,056: agent-agent
    86,016, temporal 202,752, agent-lane 76,288; global interactor 250,816; decoder
    37,497); HiVT-128 2,559,993.

    ``input="mapless"`` (the mapless student) attends to agent-proxy nodes instead of lane
    segments (:data:`~fokd_pyg.nn.contract.MAP_NODES`). Only the categorical embeddings
    differ: a proxy carries its source agent's type (6 codes) and its age
    ``T_obs - 1 - time_step`` (``T_obs - 1`` codes) instead of ``is_intersection`` (2),
    ``turn_direction`` (3) and ``traffic_control`` (2): with
    ``T_obs = 20`` that is ``(6 + 19 - 7) * D`` more parameters, +1,152 for HiVT-64
    (654,521 in all, +0.18 %) and +2,304 for HiVT-128 (2,562,297).

    Input: a :class:`~fokd_pyg.graph.SceneGraph` or a batch of them (read only, never
    modified). Output ``dict``:

    * ``loc [N, K, T_fut, 2]``: Laplace location, in each agent's own frame (rotated by
      its heading, origin at its position at ``T_obs - 1``);
    * ``scale [N, K, T_fut, 2]``: Laplace scale ``b = ELU + 1 + 1e-3`` (positive);
    * ``pi [N, K]``: mode logits.

    Taps (:class:`~fokd_pyg.nn.taps.Tap`; every mask is ``[N]`` = agent observed at
    ``T_obs - 1``, identical for teacher and student):

    * ``agent``: temporal encoder output ``[N, D]``;
    * ``map``: aggregated agent-map attention message before the gated update ``[N, D]``
      (zero rows for agents with no map node within the radius);
    * ``fusion``: agent-map encoder output (the local embedding) ``[N, D]``;
    * ``global``: normalised global interactor output before the multi-mode projection
      ``[N, D]``;
    * ``decoder_hidden``: the decoder's shared hidden feature ``[N, K, D]``.

    Speed: the attention layers are message-passing layers over one edge set for all
    steps, and the agent-map layer groups its edges by agent in blocks (see
    ``docs/performance.md``); :meth:`compile_network` compiles the network after input
    preparation for inference.

    Args:
        embed_dim: ``D`` (64 or 128 in the paper).
        input: ``"map"`` (map-based teacher) or ``"mapless"`` (mapless student).
        num_modes: ``K``.
        historical_steps: ``T_obs``.
        future_steps: ``T_fut``.
        num_heads: Attention heads.
        dropout: Dropout rate.
        num_temporal_layers: Temporal transformer layers.
        num_global_layers: Global interactor layers.
        local_radius: Agent-agent and agent-map radius in metres.
        node_dim: Size of a displacement / map vector (2).
        edge_dim: Size of a relative position (2).
    """

    output_distribution = "laplace"
    distill_taps = ("agent", "map", "fusion", "global")
    decoder_hidden_tap = "decoder_hidden"
    #: The paper's HiVT weights: lambda_fd 10 -> 0.1 at epoch 10; lambda_od 1, divided
    #: by 10 at epochs 10, 20 and 40.
    paper_schedules = ("10,0.1@10", "1,0.1@10,0.01@20,0.001@40")
    recipes = {
        "default": Recipe(
            lr=5e-3,
            epochs=16,
            warmup_epochs=1,
            source="chosen on a tuning split of Argoverse 1 mini train: a few thousand steps "
            "need a higher lr, and a one-epoch warm-up makes the teacher read its lanes",
        ),
        "paper": Recipe(lr=5e-4, epochs=64, source="HiVT and FOKD papers"),
    }

    def __init__(
        self,
        embed_dim: int = 64,
        input: str = "map",
        num_modes: int = 6,
        historical_steps: int = 20,
        future_steps: int = 30,
        num_heads: int = 8,
        dropout: float = 0.1,
        num_temporal_layers: int = 4,
        num_global_layers: int = 3,
        local_radius: float = 50.0,
        node_dim: int = 2,
        edge_dim: int = 2,
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.input = check_input(input, "HiVT")
        #: The node type the agent-map layer attends to (``lane`` or ``proxy``).
        self.map_nodes = MAP_NODES[input]
        self.num_modes = num_modes
        self.historical_steps = historical_steps
        self.future_steps = future_steps
        self.local_radius = float(local_radius)
        self.local_encoder = LocalEncoder(
            historical_steps,
            node_dim,
            edge_dim,
            embed_dim,
            num_heads,
            dropout,
            num_temporal_layers,
            self.map_nodes,
        )
        self.global_interactor = GlobalInteractor(
            historical_steps, embed_dim, edge_dim, num_modes, num_heads, num_global_layers, dropout
        )
        self.decoder = MLPDecoder(embed_dim, embed_dim, future_steps, num_modes)
        al = self.local_encoder.al_encoder
        self._category_sizes = [getattr(al, name).shape[0] for name in al.category_names]
        self._compiled_network: Callable[[HiVTInputs], tuple[Tensor, Tensor, Tensor]] | None = None

    @property
    def requires_map(self) -> bool:
        """True for the map-based teacher (``input="map"``)."""
        return self.input == "map"

    def forward(self, data: HeteroData) -> dict[str, Tensor]:
        """Predict every agent's future; see the class docstring for the output."""
        inputs = prepare_inputs(
            data, self.map_nodes, self.historical_steps, self.local_radius, self._category_sizes
        )
        loc, scale, pi = (self._compiled_network or self.network)(inputs)
        return {
            "loc": loc.transpose(0, 1).contiguous(),
            "scale": scale.transpose(0, 1).contiguous(),
            "pi": pi,
        }

    def __getstate__(self) -> dict[str, Any]:
        # a compiled network is bound to this module's parameters: copies and unpickled
        # models run eager (compile them again)
        state = super().__getstate__()
        state["_compiled_network"] = None
        return state

    def network(self, inputs: HiVTInputs) -> tuple[Tensor, Tensor, Tensor]:
        """Local encoder, global interactor and decoder on prepared inputs: ``loc`` and
        ``scale [K, N, T_fut, 2]``, ``pi [N, K]``. Everything with data-dependent shapes
        or checks (edge building, input validation) happens before, in
        :func:`~fokd_pyg.nn.hivt.inputs.prepare_inputs`, so this is one graph for
        ``torch.compile`` (see :meth:`compile_network`)."""
        local_embed = self.local_encoder(inputs)
        global_embed = self.global_interactor(local_embed, inputs)
        return self.decoder(local_embed, global_embed, inputs.current)

    def compile_network(self, **options: Any) -> HiVT:
        """Run :meth:`network` through ``torch.compile(dynamic=True, **options)`` from
        now on (input preparation stays eager); returns ``self``.

        Meant for inference latency: the first calls compile (about a minute on two CPU
        threads, once more when a scene first brings a new shape case, such as an
        empty edge set), then the graph runs without Python overhead. Outputs equal the
        eager ones to float rounding. The per-edge pipelines stop working in chunks of
        :attr:`~fokd_pyg.nn.hivt.gated_attention.GatedAttention.edge_chunk` edges (a chunk
        count is a branch, and each branch a recompilation). Attaching a
        :class:`~fokd_pyg.nn.taps.TapRecorder` to a compiled model recompiles it.
        """
        for module in self.modules():
            if isinstance(module, GatedAttention):
                module.edge_chunk = UNCHUNKED
        compiled = torch.compile(self.network, dynamic=True, **options)

        def network(inputs: HiVTInputs) -> tuple[Tensor, Tensor, Tensor]:
            # No duck shaping: sizes that happen to be equal in the first scene (say 20
            # global edges and T_obs = 20) would share a symbol, and one specialised
            # would recompile the graph for every scene that breaks the coincidence.
            with fx_config.patch(use_duck_shape=False):  # type: ignore[attr-defined]
                return compiled(inputs)

        self._compiled_network = network
        return self
