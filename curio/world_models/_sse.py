"""The per-sequence error E_i of the paper (its own module: the model and the metrics both use it)."""

from __future__ import annotations

import torch

__all__ = ["sse_per_sequence"]


def sse_per_sequence(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``E_i = 1/(2 n_i) sum_t sum_d (y - y')^2`` of each sequence of ``[.., N, L, D]`` tensors.

    Examples:
        >>> sse_per_sequence(torch.ones(2, 4, 6), torch.zeros(2, 4, 6))
        tensor([3., 3.])
    """
    if prediction.shape != target.shape or prediction.dim() < 3:
        raise ValueError(
            f"sse_per_sequence: prediction and target must both be [.., N, L, D], got {tuple(prediction.shape)} "
            f"and {tuple(target.shape)}"
        )
    return 0.5 * (prediction - target).pow(2).sum((-1, -2)) / prediction.shape[-2]
