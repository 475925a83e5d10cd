"""Rotations between the scene frame and each agent's own frame.

HiVT works in per-agent frames: agent ``i``'s frame has its origin at the agent's
current position and its +x axis along the agent's heading ``theta_i``. A vector ``v``
(row, ``[2]``) given in the scene frame has agent-frame coordinates ``v @ R_i`` with
``R_i = rotation_matrix(theta_i) = [[cos, -sin], [sin, cos]]`` (a rotation by
``-theta_i`` applied to a row vector, the official HiVT convention).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["from_agent_frame", "rotate_into", "rotation_matrix", "to_agent_frame"]


def rotation_matrix(heading: Tensor) -> Tensor:
    """Rotation matrices ``[N, 2, 2]`` ``[[cos, -sin], [sin, cos]]`` of the angles ``[N]``.

    ``v @ rotation_matrix(theta)`` expresses the scene-frame row vector ``v`` in the frame
    rotated by ``theta``.
    """
    cos, sin = torch.cos(heading), torch.sin(heading)
    return torch.stack((torch.stack((cos, -sin), -1), torch.stack((sin, cos), -1)), -2)


def _check(vectors: Tensor, heading: Tensor) -> None:
    if heading.dim() != 1:
        raise ValueError(f"heading must be [N], got shape {tuple(heading.shape)}")
    if vectors.dim() < 2 or vectors.shape[0] != heading.shape[0] or vectors.shape[-1] != 2:
        raise ValueError(
            f"vectors must be [N, ..., 2] with N = {heading.shape[0]}, got {tuple(vectors.shape)}"
        )


def to_agent_frame(vectors: Tensor, heading: Tensor) -> Tensor:
    """Scene-frame vectors ``[N, ..., 2]`` in each agent's frame (rotated by ``-heading[N]``).

    Only rotates: subtract the agent's position first for points. Returns a new tensor
    ``[N, ..., 2]``; the input is not modified.
    """
    _check(vectors, heading)
    rot = rotation_matrix(heading.to(vectors.dtype))
    flat = vectors.reshape(vectors.shape[0], -1, 2)
    return torch.bmm(flat, rot).reshape(vectors.shape)


def from_agent_frame(vectors: Tensor, heading: Tensor) -> Tensor:
    """Inverse of :func:`to_agent_frame`: agent-frame vectors ``[N, ..., 2]`` in the scene frame."""
    _check(vectors, heading)
    rot = rotation_matrix(heading.to(vectors.dtype))
    flat = vectors.reshape(vectors.shape[0], -1, 2)
    return torch.bmm(flat, rot.transpose(1, 2)).reshape(vectors.shape)


def rotate_into(vectors: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Row vectors ``[M, 2]`` in frames of angle ``theta`` given ``cos, sin [M]``: ``[M, 2]``.

    Row ``m`` becomes ``vectors[m] @ rotation_matrix(theta_m)``, written elementwise so that
    a per-edge rotation is two fused multiply-adds instead of a batched 2x2 matmul.
    """
    vx, vy = vectors[..., 0], vectors[..., 1]
    return torch.stack((vx * cos + vy * sin, vy * cos - vx * sin), -1)
