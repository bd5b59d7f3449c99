"""Seeds of independent random streams, derived from a seed and what the stream is for.

A stream's seed comes from :class:`numpy.random.SeedSequence` with the caller's
seed as its entropy and the stream's purpose (words, or ints such as another
seed) as its spawn key, each word turned into an int by CRC-32. Two streams
with different purposes are independent, and a stream's seed depends on
nothing but its seed and its purpose: not on the order in which streams are
made nor on how many there are.
"""

from __future__ import annotations

import zlib

import numpy as np

from curio._checks import is_int

__all__ = ["stream_seed"]


def stream_seed(seed: int, *purpose: str | int) -> int:
    """A 64-bit seed for the stream of ``seed`` that serves ``purpose``.

    Args:
        seed: the caller's seed, an int >= 0.
        *purpose: what the stream is for: words (e.g. ``"normalisation"``) or
            ints >= 0, in order; at least one.

    Returns:
        An int in ``[0, 2**64)``, for ``torch.Generator().manual_seed`` or
        ``numpy.random.default_rng``.

    Raises:
        ValueError: ``seed`` is not an int >= 0, or ``purpose`` is empty or
            holds anything but words and ints >= 0.

    Examples:
        >>> stream_seed(3, "normalisation") == stream_seed(3, "normalisation")
        True
        >>> len({stream_seed(3, "normalisation"), stream_seed(3, "chooser"), stream_seed(4, "chooser")})
        3
    """
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if not purpose or not all((isinstance(p, str) and p) or (is_int(p) and p >= 0) for p in purpose):
        raise ValueError(f"purpose must be one or more words or ints >= 0, got {purpose!r}")
    key = tuple(zlib.crc32(p.encode()) if isinstance(p, str) else int(p) for p in purpose)
    words = np.random.SeedSequence(int(seed), spawn_key=key).generate_state(2, np.uint32)
    return int(words[0]) | int(words[1]) << 32
