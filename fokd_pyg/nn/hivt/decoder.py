"""HiVT's multimodal MLP decoder: Laplace location and scale per step, mode logits."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.nn.layers import init_weights
from fokd_pyg.nn.taps import Tap

__all__ = ["MLPDecoder"]


class MLPDecoder(nn.Module):
    """Official ``MLPDecoder`` (``uncertain=True``): parameter names and mathematics.

    Tap ``decoder_hidden``: the shared hidden feature ``aggr_embed(...)`` that feeds the
    location and scale heads, as ``[N, K, D]`` (mask ``[N]``).

    Args:
        local_channels: Local embedding size.
        global_channels: Global embedding size.
        future_steps: ``T_fut``.
        num_modes: ``K``.
        min_scale: Added to the Laplace scale ``ELU(.) + 1``.
    """

    def __init__(
        self,
        local_channels: int,
        global_channels: int,
        future_steps: int,
        num_modes: int,
        min_scale: float = 1e-3,
    ) -> None:
        super().__init__()
        self.input_size = global_channels
        self.hidden_size = local_channels
        self.future_steps = future_steps
        self.num_modes = num_modes
        self.min_scale = min_scale
        hidden = local_channels
        self.aggr_embed = nn.Sequential(
            nn.Linear(global_channels + hidden, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True)
        )
        self.loc = nn.Sequential(
            nn.Linear(hidden, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, future_steps * 2),
        )
        self.scale = nn.Sequential(
            nn.Linear(hidden, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, future_steps * 2),
        )
        self.pi = nn.Sequential(
            nn.Linear(hidden + global_channels, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, 1),
        )
        self.tap_decoder_hidden = Tap("decoder_hidden")
        self.apply(init_weights)

    def forward(
        self, local_embed: Tensor, global_embed: Tensor, tap_mask: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Decode.

        Args:
            local_embed: ``[N, D]``.
            global_embed: ``[K, N, D]``.
            tap_mask: ``[N]`` rows for the ``decoder_hidden`` tap.

        Returns:
            ``loc [K, N, T_fut, 2]``, ``scale [K, N, T_fut, 2]`` (> ``min_scale``) and
            ``pi [N, K]`` mode logits.
        """
        k = self.num_modes
        local = local_embed.expand(k, *local_embed.shape)
        pi = self.pi(torch.cat((local, global_embed), dim=-1)).squeeze(-1).t()
        out = self.aggr_embed(torch.cat((global_embed, local), dim=-1))
        out = self.tap_decoder_hidden(out.transpose(0, 1), tap_mask).transpose(0, 1)
        loc = self.loc(out).view(k, -1, self.future_steps, 2)
        scale = F.elu(self.scale(out)).view(k, -1, self.future_steps, 2) + (1.0 + self.min_scale)
        return loc, scale, pi
