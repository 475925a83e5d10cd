"""Building blocks of LaneGCN: linear / 1D-convolution layers with ``GroupNorm(1, n)``.

Every normalisation of LaneGCN is a one-group ``GroupNorm``: it normalises each row
(``[M, n]`` input) or each sequence (``[M, n, T]`` input) over all its channels, so a row's
output never depends on the other rows of a batch. On rows it is :class:`RowNorm`.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["ConvNorm1d", "LinearNorm", "LinearRes", "PointEmbed", "ResBlock1d", "RowNorm"]


class RowNorm(nn.GroupNorm):
    """``GroupNorm(1, dim)`` of rows ``[M, dim] -> [M, dim]``, computed as a layer norm.

    On a 2-D input a one-group ``GroupNorm`` normalises each row over its ``dim``
    features (biased variance, ``eps`` inside the square root) and applies a
    per-feature affine: that is ``F.layer_norm`` over the last axis, PyTorch's kernel
    for exactly this case, which computes it here (what that changes in speed is
    measured by ``benchmarks/lanegcn_vs_official.py``). Parameters, ``state_dict`` and
    ``isinstance(..., nn.GroupNorm)`` stay those of LaneGCN's ``GroupNorm``; any other
    input shape goes to ``GroupNorm`` itself.

    Args:
        dim: Features ``dim``.
    """

    def __init__(self, dim: int) -> None:
        super().__init__(1, dim)

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2:
            return F.layer_norm(x, (self.num_channels,), self.weight, self.bias, self.eps)
        return super().forward(x)


class LinearNorm(nn.Module):
    """``x [M, in_dim] -> GroupNorm(1)(x W^T) [M, out_dim]`` (no bias), then ReLU if ``act``.

    Args:
        in_dim: Input width.
        out_dim: Output width.
        act: Apply a ReLU after the norm.
    """

    def __init__(self, in_dim: int, out_dim: int, act: bool = True) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim, bias=False)
        self.norm = RowNorm(out_dim)
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        out = self.norm(self.linear(x))
        return F.relu(out) if self.act else out


class LinearRes(nn.Module):
    """Residual MLP ``relu(norm2(W2 relu(norm1(W1 x))) + x)``: ``[M, dim] -> [M, dim]``.

    Args:
        dim: Width (input and output).
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.linear1 = nn.Linear(dim, dim, bias=False)
        self.norm1 = RowNorm(dim)
        self.linear2 = nn.Linear(dim, dim, bias=False)
        self.norm2 = RowNorm(dim)

    def forward(self, x: Tensor) -> Tensor:
        out = F.relu(self.norm1(self.linear1(x)))
        return F.relu(self.norm2(self.linear2(out)) + x)


class ConvNorm1d(nn.Module):
    """Kernel-3 convolution (no bias) and ``GroupNorm(1)``: ``[M, in_dim, T] -> [M, out_dim, T]``.

    Args:
        in_dim: Input channels.
        out_dim: Output channels.
        act: Apply a ReLU after the norm.
    """

    def __init__(self, in_dim: int, out_dim: int, act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv1d(in_dim, out_dim, kernel_size=3, padding=1, bias=False)
        self.norm = nn.GroupNorm(1, out_dim)
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        out = self.norm(self.conv(x))
        return F.relu(out) if self.act else out


class ResBlock1d(nn.Module):
    """1D residual block: two kernel-3 convolutions, the first with ``stride``.

    ``[M, in_dim, T] -> [M, out_dim, ceil(T / stride)]``. The shortcut is a strided 1x1
    convolution with its norm where the shape changes (``stride != 1`` or
    ``in_dim != out_dim``), the identity otherwise.

    Args:
        in_dim: Input channels.
        out_dim: Output channels.
        stride: Temporal stride of the first convolution (and of the shortcut).
    """

    def __init__(self, in_dim: int, out_dim: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(in_dim, out_dim, 3, stride=stride, padding=1, bias=False)
        self.norm1 = nn.GroupNorm(1, out_dim)
        self.conv2 = nn.Conv1d(out_dim, out_dim, 3, padding=1, bias=False)
        self.norm2 = nn.GroupNorm(1, out_dim)
        self.skip_conv: nn.Conv1d | None = None
        self.skip_norm: nn.GroupNorm | None = None
        if stride != 1 or in_dim != out_dim:
            self.skip_conv = nn.Conv1d(in_dim, out_dim, 1, stride=stride, bias=False)
            self.skip_norm = nn.GroupNorm(1, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        out = F.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        if self.skip_conv is not None and self.skip_norm is not None:
            x = self.skip_norm(self.skip_conv(x))
        return F.relu(out + x)


class PointEmbed(nn.Module):
    """A 2D vector to a feature: ``LinearNorm(relu(W v + b))``, ``[M, 2] -> [M, dim]``.

    LaneGCN embeds lane-node positions and segment vectors with it (``act=False``) and
    the relative positions of its attention layers and goal scorer (``act=True``).

    Args:
        dim: Output width.
        act: ReLU after the final norm.
    """

    def __init__(self, dim: int, act: bool) -> None:
        super().__init__()
        self.lin1 = nn.Linear(2, dim)
        self.lin2 = LinearNorm(dim, dim, act=act)

    def forward(self, v: Tensor) -> Tensor:
        return self.lin2(F.relu(self.lin1(v)))
