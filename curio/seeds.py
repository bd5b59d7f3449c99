"""Seeds of independent random streams, derived from a seed and what the stream is for.

A stream's seed comes from :class:`numpy.random.SeedSequence` with the
caller's seed as its entropy and the stream's purpose as its spawn key: words
(each turned into an int by SHA-256, the same in every process and on every
machine) or ints >= 0, in order. Two streams of different purposes are
independent, and a stream's seed depends on nothing but its seed and its
purpose: not on the order in which streams are made, nor on how many there are.

Examples:
    >>> from curio.seeds import stream_seed, stream_generator
    >>> stream_seed(3, "d0") == stream_seed(3, "d0"), stream_seed(3, "d0") != stream_seed(4, "d0")
    (True, True)
    >>> len({stream_seed(3, "learner", "iac"), stream_seed(3, "learner", "uniform"), stream_seed(3, "learner")})
    3
    >>> import torch
    >>> a, b = stream_generator(1, "weights"), stream_generator(1, "weights")
    >>> bool((torch.rand(3, generator=a) == torch.rand(3, generator=b)).all())
    True
"""

from __future__ import annotations

import functools
import hashlib
from typing import TYPE_CHECKING

import numpy as np

from curio._checks import is_int

if TYPE_CHECKING:
    import torch

__all__ = ["stream_seed", "stream_generator"]


@functools.cache
def _word(text: str) -> int:
    """A stable 256-bit integer of ``text`` (SHA-256 of its UTF-8 bytes)."""
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest(), "little")


def stream_seed(seed: int, *purpose: str | int, bits: int = 64) -> int:
    """The seed of the stream of ``seed`` that serves ``purpose``.

    Args:
        seed: the caller's seed, an int >= 0.
        *purpose: what the stream is for: strings (e.g. ``"normalisation"``; ``""`` is a word too) or ints >= 0,
            in order; at least one.
        bits: the seed's size, an int in [1, 64]: the result is in ``[0, 2**bits)`` (32 for numpy's
            ``RandomState`` and MuJoCo tasks, 63 or 64 for torch generators).

    Raises:
        ValueError: ``seed`` is not an int >= 0, ``purpose`` is empty or holds anything but strings and
            ints >= 0, or ``bits`` is not an int in [1, 64].

    Examples:
        >>> 0 <= stream_seed(0, "environment", bits=32) < 2**32
        True
        >>> stream_seed(0)
        Traceback (most recent call last):
        ...
        ValueError: purpose must be one or more strings or ints >= 0, got ()
    """
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if not purpose or not all(isinstance(p, str) or (is_int(p) and p >= 0) for p in purpose):
        raise ValueError(f"purpose must be one or more strings or ints >= 0, got {purpose!r}")
    if not is_int(bits) or not 1 <= bits <= 64:
        raise ValueError(f"bits must be an int in [1, 64], got {bits!r}")
    key = tuple(_word(p) if isinstance(p, str) else int(p) for p in purpose)
    return int(np.random.SeedSequence(int(seed), spawn_key=key).generate_state(1, np.uint64)[0]) >> (64 - bits)


def stream_generator(seed: int, *purpose: str | int) -> torch.Generator:
    """A CPU ``torch.Generator`` seeded with :func:`stream_seed` of the same arguments (63 bits)."""
    import torch

    return torch.Generator().manual_seed(stream_seed(seed, *purpose, bits=63))
