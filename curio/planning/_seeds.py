"""Random streams of the planner, derived from the caller's seed and the stream's use."""

from __future__ import annotations

import torch

from curio import seeds
from curio._checks import is_int

__all__ = ["stream_generator"]


def stream_generator(seed: int, use: str) -> torch.Generator:
    """A CPU ``torch.Generator`` of the stream ``use`` of ``seed`` (:func:`curio.seeds.stream_generator`).

    Two uses of one seed give independent streams; one use of one seed always the same stream.

    Args:
        seed: the caller's seed (a non-negative int).
        use: what the stream is for (e.g. ``"candidates"``).

    Examples:
        >>> a = torch.rand(2, generator=stream_generator(0, "candidates"))
        >>> b = torch.rand(2, generator=stream_generator(0, "candidates"))
        >>> c = torch.rand(2, generator=stream_generator(0, "goals"))
        >>> bool((a == b).all()), bool((a == c).any())
        (True, False)
    """
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if not isinstance(use, str) or not use:
        raise ValueError(f"use must be a non-empty string naming the stream, got {use!r}")
    return seeds.stream_generator(seed, use)
