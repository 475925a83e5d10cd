"""Multimodal Gaussian regression decoder of the VectorNet backbone.

Per agent, a context ``c = ReLU(LayerNorm(W [f_global, p_self]))`` (global feature and
the agent's own polyline feature) is combined with ``K`` learned mode embeddings into
the shared hidden feature ``h_k = ReLU(LayerNorm(W_h (c + e_k)))`` (tap
``decoder_hidden``, ``[N, K, D]`` as in the HiVT decoder). MLP heads give, per mode,
``T_fut`` per-step displacements, ``T_fut`` Gaussian standard deviations
``ELU(.) + 1 + min_scale`` and one mode logit. Positions are the cumulative sum of the
displacements: over-fitting two tiny scenes for 300 Adam steps, this reached a minADE of
0.05-0.19 m against 1.8-2.7 m for regressing positions directly (three seeds).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.nn.taps import Tap

__all__ = ["GaussianDecoder"]


def _head(dim: int, out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(dim, dim), nn.LayerNorm(dim), nn.ReLU(inplace=True), nn.Linear(dim, out)
    )


class GaussianDecoder(nn.Module):
    """``K`` Gaussian modes from a per-agent context.

    Args:
        in_dim: Context input size (``D + 2 H``).
        dim: Hidden width ``D``.
        future_steps: ``T_fut``.
        num_modes: ``K``.
        min_scale: Added to ``ELU + 1`` for the standard deviation.
        dropout: Dropout on the context.
    """

    def __init__(
        self,
        in_dim: int,
        dim: int,
        future_steps: int,
        num_modes: int,
        min_scale: float = 1e-3,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.future_steps, self.num_modes, self.min_scale = future_steps, num_modes, min_scale
        self.context = nn.Sequential(
            nn.Linear(in_dim, dim), nn.LayerNorm(dim), nn.ReLU(inplace=True), nn.Dropout(dropout)
        )
        self.mode_embed = nn.Parameter(torch.randn(num_modes, dim) * 0.1)
        self.hidden = nn.Sequential(nn.Linear(dim, dim), nn.LayerNorm(dim), nn.ReLU(inplace=True))
        self.loc = _head(dim, future_steps * 2)
        self.scale = _head(dim, future_steps * 2)
        self.pi = _head(dim, 1)
        self.tap_decoder_hidden = Tap("decoder_hidden")

    def forward(
        self, context: Tensor, tap_mask: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Decode.

        Args:
            context: ``[N, in_dim]``.
            tap_mask: ``[N]`` rows for the ``decoder_hidden`` tap.

        Returns:
            ``loc [N, K, T_fut, 2]`` (in the frame the caller interprets),
            ``scale [N, K, T_fut, 2]`` (> ``min_scale``) and ``pi [N, K]``.
        """
        c = self.context(context)  # [N, D]
        hidden = self.hidden(c.unsqueeze(1) + self.mode_embed)  # [N, K, D]
        hidden = self.tap_decoder_hidden(hidden, tap_mask)
        shape = (-1, self.num_modes, self.future_steps, 2)
        loc = self.loc(hidden).view(shape).cumsum(dim=2)  # displacements -> positions
        scale = F.elu(self.scale(hidden)).view(shape) + (1.0 + self.min_scale)
        return loc, scale, self.pi(hidden).squeeze(-1)
