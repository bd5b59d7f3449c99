"""The random streams of the curiosity experiment, each derived from (seed, purpose, method).

Every random draw of a run comes from one of the streams of :data:`PURPOSES`.
A stream's seed is :func:`curio.seeds.stream_seed` of the experiment's seed,
the purpose and the method's canonical spec (:func:`curio.experiments.method_spec`:
``active`` and ``iac`` are one method): it depends on nothing else. Adding a method or a seed to a run,
changing the order of its methods, or starting its seeds at another offset
reseeds nothing that was there before, and seed 3's D_0, offline model and
loops are the same in every run that holds seed 3.

Examples:
    >>> stream_seed(3, "d0") == stream_seed(3, "d0")
    True
    >>> stream_seed(3, "learner", "active") != stream_seed(3, "learner", "random")
    True
    >>> 0 <= stream_seed(3, "environment", "active", bits=32) < 2**32
    True
"""

from __future__ import annotations

import torch

from curio import seeds
from curio._checks import is_int
from curio.experiments._methods import method_spec

__all__ = ["PURPOSES", "stream_seed", "torch_generator"]

PURPOSES: dict[str, str] = {
    "d0": "the commands (and scenario draws) of a seed's D_0",
    "heldout": "the commands (and scenario draws) of the held-out set (seeded by heldout_seed)",
    "offline_init": "the initial weights of a seed's offline model",
    "offline_split": "which pushes of D_0 the offline training holds out for early stopping",
    "offline_fit": "the offline training's shuffles",
    "learner": "a loop's learner: its choice of commands and its replay sampling",
    "environment": "a loop's environment draws (the scenario's noise)",
    "consolidation": "a loop's consolidation pass after its last push",
    "reconsolidation": "a consolidation pass re-run on a finished loop with another setting",
    "replay_order": "the order in which a finished loop's pushes are replayed ('shuffled')",
    "replay_learner": "the learner that replays a finished loop's pushes",
}
"""What each stream is for, by name (the ``purpose`` of :func:`stream_seed`)."""


def stream_seed(seed: int, purpose: str, method: str = "", *, bits: int = 63) -> int:
    """The seed of the stream of ``purpose`` for the experiment's ``seed`` and ``method``.

    Args:
        seed: the experiment's seed (an int >= 0).
        purpose: what the stream is for, one of :data:`PURPOSES`.
        method: the method the stream belongs to, a spec or an older name ("" for the streams
            of a seed that every method shares: D_0, the held-out set, the offline model).
        bits: the seed's size: an int in ``[0, 2**bits)`` (32 for numpy's ``RandomState`` and MuJoCo
            tasks, 63 for torch generators and curio's learners).

    Raises:
        ValueError: ``seed`` is not an int >= 0, ``purpose`` is not one of :data:`PURPOSES`, or ``bits`` is
            not an int in [1, 64].
        TypeError: ``method`` is not a string.

    Examples:
        >>> stream_seed(0, "d0") != stream_seed(0, "heldout")
        True
        >>> stream_seed(0, "dinner")
        Traceback (most recent call last):
        ...
        ValueError: purpose must be one of ['d0', 'heldout', 'offline_init', 'offline_split', 'offline_fit', 'learner', \
'environment', 'consolidation', 'reconsolidation', 'replay_order', 'replay_learner'], got 'dinner'
    """
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {list(PURPOSES)}, got {purpose!r}")
    if not isinstance(method, str):
        raise TypeError(f"method must be a string, got {type(method).__name__}")
    if not is_int(bits) or not 1 <= bits <= 64:
        raise ValueError(f"bits must be an int in [1, 64], got {bits!r}")
    return seeds.stream_seed(seed, purpose, method_spec(method) if method else "", bits=bits)


def torch_generator(seed: int, purpose: str, method: str = "") -> torch.Generator:
    """A CPU ``torch.Generator`` seeded with :func:`stream_seed` of the same arguments.

    Examples:
        >>> a, b = torch_generator(1, "offline_init"), torch_generator(1, "offline_init")
        >>> bool((torch.rand(3, generator=a) == torch.rand(3, generator=b)).all())
        True
    """
    return torch.Generator().manual_seed(stream_seed(seed, purpose, method))
