"""The mapless DenseTNT student, and the registry entry that builds teacher or student."""

from __future__ import annotations

import inspect
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.nn.contract import check_input
from fokd_pyg.nn.densetnt.encoder import DenseTNTEncoder
from fokd_pyg.nn.densetnt.model import PAPER_SCHEDULES, RECIPES, DenseTNT
from fokd_pyg.nn.densetnt.vectors import focal_frame, focal_index
from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.taps import Tap
from fokd_pyg.nn.vectornet.decoder import GaussianDecoder
from fokd_pyg.nn.vectornet.polylines import scene_ids

__all__ = ["TRAIN_AGENTS", "DenseTNTBackbone", "MaplessDenseTNT"]

#: ``train_agents`` values: whose futures the training loss reads.
TRAIN_AGENTS = ("focal", "all")


class MaplessDenseTNT(nn.Module):
    """DenseTNT's encoder without lanes and a ``K``-mode Gaussian regression decoder.

    Every agent track, in its scene's focal frame (origin at the focal agent, its
    direction along +y), is encoded by DenseTNT's polyline subgraph; the two-head global
    graph has no lane keys: its "map" branch is a second agent branch (every agent
    polyline again, through its own key / value projections) in the same softmax, so
    the ``agent`` / ``map`` / ``fusion`` taps decompose as the teacher's, head by head.
    The decoder (:class:`~fokd_pyg.nn.vectornet.decoder.GaussianDecoder`) reads
    ``[f_global, p_self]`` and gives ``K`` modes of ``T`` positions (cumulative
    displacements from the agent), Gaussian standard deviations and logits.

    Parameters (``hidden_dim=128``, ``num_modes=6``, ``future_steps=30``): 382,073:
    subgraph 182,912, global graph 82,560 (49,536 and the second branch's 33,024),
    decoder 116,601.

    Output: ``loc [N, K, T, 2]`` (in each agent's own frame), ``scale [N, K, T, 2]``,
    ``pi [N, K]``. Taps (masks ``[N]``: agent observed at ``T_obs - 1``): ``agent``,
    ``map``, ``fusion`` ``[N, D]`` and ``decoder_hidden`` ``[N, K, D]``.

    Args:
        input: ``"mapless"`` (the registry's ``"map"`` builds the teacher).
        hidden_dim: ``D`` (128).
        num_modes: ``K``.
        future_steps: ``T_fut``.
        historical_steps: ``T_obs``, checked against the data.
        depth: Subgraph attention layers (3).
        official_padding: The official subgraph padding (see :mod:`.subgraph`).
        min_scale: Smallest standard deviation.
        dropout: Dropout on the decoder context.
        train_agents: ``"focal"`` (default: DenseTNT predicts the focal agent) or
            ``"all"``: whose futures :meth:`targets` leaves valid.
    """

    output_distribution = "gaussian"
    distill_taps = DenseTNT.distill_taps
    decoder_hidden_tap = "decoder_hidden"
    paper_schedules = PAPER_SCHEDULES
    recipes = RECIPES

    def __init__(
        self,
        input: str = "mapless",
        hidden_dim: int = 128,
        num_modes: int = 6,
        future_steps: int = 30,
        historical_steps: int = 20,
        depth: int = 3,
        official_padding: bool = False,
        min_scale: float = 1e-3,
        dropout: float = 0.0,
        train_agents: str = "focal",
    ) -> None:
        super().__init__()
        if input != "mapless":
            raise ValueError(
                f"MaplessDenseTNT is the mapless student (input='mapless'), got "
                f"{input!r}; the map-based teacher is DenseTNT"
            )
        if train_agents not in TRAIN_AGENTS:
            raise ValueError(f"train_agents must be one of {TRAIN_AGENTS}, got {train_agents!r}")
        self.hidden_dim, self.num_modes = hidden_dim, num_modes
        self.future_steps, self.historical_steps = future_steps, historical_steps
        self.train_agents = train_agents
        self.encoder = DenseTNTEncoder(hidden_dim, depth, False, official_padding)
        self.decoder = GaussianDecoder(
            2 * hidden_dim, hidden_dim, future_steps, num_modes, min_scale, dropout
        )
        self.tap_agent, self.tap_map, self.tap_fusion = Tap("agent"), Tap("map"), Tap("fusion")

    @property
    def requires_map(self) -> bool:
        return False

    def forward(self, data: HeteroData) -> dict[str, Tensor]:
        """Predict every agent's future; see the class docstring for the output."""
        agent = data["agent"]
        if agent.x.shape[1] != self.historical_steps:
            raise ValueError(
                f"MaplessDenseTNT(historical_steps={self.historical_steps}) got agent.x with "
                f"{agent.x.shape[1]} observed steps (scenes {scene_ids(data)})"
            )
        if "y" in agent and agent.y.shape[1] != self.future_steps:
            raise ValueError(
                f"MaplessDenseTNT(future_steps={self.future_steps}) got agent.y with "
                f"{agent.y.shape[1]} future steps (scenes {scene_ids(data)})"
            )
        frame = focal_frame(data)
        enc = self.encoder(data, frame)
        mask = ~agent.padding_mask[:, self.historical_steps - 1]
        self.tap_agent(enc.graph.agent_feature, mask)
        self.tap_map(enc.graph.map_feature, mask)
        fused = self.tap_fusion(enc.graph.global_feature, mask)
        loc, scale, pi = self.decoder(torch.cat([fused, enc.agent], -1), mask)
        turn = agent.heading - frame[1][enc.agent_batch]  # agent +x in the focal frame
        num = loc.shape[0]
        loc = to_agent_frame(loc.reshape(num, -1, 2), turn).view(loc.shape)
        return {"loc": loc, "scale": scale, "pi": pi}

    def targets(self, data: HeteroData) -> tuple[Tensor, Tensor]:
        """``(y [N, T_fut, 2], valid [N, T_fut])`` in the agents' frames; with
        ``train_agents="focal"`` only the focal agents' steps are valid."""
        y, valid = agent_frame_targets(data)
        if self.train_agents == "all":
            return y, valid
        focal = torch.zeros(valid.shape[0], dtype=torch.bool, device=valid.device)
        focal[focal_index(data)] = True
        return y, valid & focal.unsqueeze(-1)


class DenseTNTBackbone:
    """Registry entry of ``densetnt``: ``DenseTNTBackbone(input="map", ...)`` is a
    :class:`DenseTNT` teacher, ``input="mapless"`` a :class:`MaplessDenseTNT`
    student (the two differ in output law and decoder, so they are two classes); the
    class attributes are the ones the registry reads without building. Arguments of the
    other class only (the teacher's goal decoding, e.g. ``optimiser_steps``; the
    student's ``min_scale``, ``dropout``, ``train_agents``) are dropped, so that a student
    can be built from its teacher's ``model_kwargs``; an argument of neither is an error."""

    paper_schedules = PAPER_SCHEDULES
    recipes = RECIPES

    def __new__(cls, input: str = "map", **kwargs: object) -> nn.Module:  # type: ignore[misc]
        if check_input(input, "DenseTNT") == "map":
            kept = {k: v for k, v in kwargs.items() if k not in _STUDENT_ONLY}
            return DenseTNT(input, **kept)  # type: ignore[arg-type]
        kept = {k: v for k, v in kwargs.items() if k not in _TEACHER_ONLY}
        return MaplessDenseTNT(input, **kept)  # type: ignore[arg-type]


def _arguments(model: Callable[..., nn.Module]) -> set[str]:
    return set(inspect.signature(model).parameters) - {"input"}


#: Arguments of one model that the other has not (a student inherits its teacher's
#: ``model_kwargs``: the goal decoding's settings mean nothing to it, and the reverse).
_TEACHER_ONLY = _arguments(DenseTNT) - _arguments(MaplessDenseTNT)
_STUDENT_ONLY = _arguments(MaplessDenseTNT) - _arguments(DenseTNT)
