"""Shape checks shared by the losses and the metrics."""

from __future__ import annotations

from torch import Tensor

__all__ = ["check_modes_and_target"]


def check_modes_and_target(
    modes: Tensor, target: Tensor, names: tuple[str, str], rows: str = "N"
) -> tuple[int, int, int]:
    """Check multimodal trajectories ``[R, K, T, 2]`` against targets ``[R, T, 2]``.

    Args:
        modes: Predicted trajectories.
        target: Ground truth.
        names: How the two arguments are called in error messages.
        rows: Name of the first axis in error messages (``N`` agents, ``B`` scenes).

    Returns:
        ``(R, K, T)``.
    """
    if modes.dim() != 4 or modes.shape[-1] != 2:
        raise ValueError(f"{names[0]} must be [{rows}, K, T, 2], got {list(modes.shape)}")
    r, k, t, _ = modes.shape
    if target.shape != (r, t, 2):
        raise ValueError(
            f"{names[1]} must be [{r}, {t}, 2] to match {names[0]} {list(modes.shape)}, "
            f"got {list(target.shape)}"
        )
    return r, k, t
