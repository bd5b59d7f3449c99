"""The two parts of an interest model: the partition (which region a push trains) and the chooser (which push next).

:class:`~curio.intrinsic.RegionLearner` keeps one world model per region of a
*partition* and asks a *chooser* for every next command:

* A **chooser** is anything with the four methods of :class:`Chooser`
  (explauto's interest-model shape: ``sample()`` / ``update()``, plus a state
  that survives ``torch.save``). It may know nothing of regions: ALP-GMM
  (:class:`~curio.intrinsic.AlpGmm`) fits a mixture over commands, uniform
  choice draws from the command space.
* The **partition** is a region tree: :class:`RegionTree` grows IAC's tree
  (criterion Γ on the outcomes or on the errors, the split threshold
  ``kappa``, inherited or own histories) without choosing anything, or, with
  ``kappa=None``, stays one region.

The models of IAC's family (:class:`~curio.intrinsic.IAC`,
:class:`~curio.intrinsic.RIAC`, :class:`~curio.intrinsic.ErrorMaxInterest`,
:class:`~curio.intrinsic.UniformInterest`,
:class:`~curio.intrinsic.OracleInterest`) are both at once: each grows a
region tree and chooses from the regions of that same tree, so a learner
given one of them uses its tree as the partition. IAC as the paper defines
it is that composition: criterion Γ on the outcomes, inherited histories, and
the epsilon-greedy choice by learning progress over the tree's regions.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

from torch import Tensor

from curio.intrinsic._interest import _NO_SPLIT_KAPPA, _Tagged

__all__ = ["Chooser", "RegionTree"]


@runtime_checkable
class Chooser(Protocol):
    """What :class:`~curio.intrinsic.RegionLearner` needs of a chooser: four methods.

    * ``sample()`` returns the next command, a tensor ``[d]`` inside the
      command space's box (drawn with the chooser's own generator, so that the
      same seed and the same updates give the same commands).
    * ``update(command, outcome, error)`` is told every executed command
      ``[d]``, its sensory outcome ``[T - 1, k]`` (the rows the partition
      splits by) and the region model's prediction error (a float >= 0), in
      the order of the pushes. Its return value is not read.
    * ``state_dict()`` returns everything needed to continue exactly, as
      tensors and plain values (``torch.save`` / ``torch.load(weights_only=True)``);
      ``load_state_dict(state)`` restores it, refusing (``ValueError``) a state
      of another configuration and changing nothing then.

    Optional attributes the learner reads when present: ``last_sample_random``
    (whether the last command was a random pick, for the history) and
    ``stateless_choice`` (True when ``sample()`` does not depend on
    ``update()``, so that commands may be drawn ahead).

    Examples:
        >>> import torch
        >>> from curio.intrinsic import IAC
        >>> isinstance(IAC(torch.zeros(1), torch.ones(1), kappa=4, tau=1, theta=2, seed=0), Chooser)
        True
        >>> isinstance(object(), Chooser)
        False
    """

    def sample(self) -> Tensor:
        """The next command ``[d]``."""
        ...

    def update(self, command: Tensor, outcome: Tensor, error: float) -> Any:
        """Learns of one executed command, its outcome and its prediction error."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """The state to continue from."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores a :meth:`state_dict` of the same configuration."""
        ...


class RegionTree(_Tagged):
    """IAC's region tree alone: the partition of a learner whose chooser knows no regions.

    It grows exactly as :class:`~curio.intrinsic.IAC`'s tree grows (the same
    criterion Γ, boundary rule, histories and split events), and it chooses
    nothing: :meth:`sample` refuses. With ``kappa=None`` it is one region for
    ever. It draws no random number.

    Args:
        low: Lower corner of the command box, a finite 1-D tensor ``[d]``.
        high: Upper corner ``[d]``, strictly above ``low`` in every dimension.
        kappa: Split threshold (an int >= 2), or None: one region.
        tau: Delay of the recorded learning progress (an int >= 1).
        theta: Smoothing window of the recorded learning progress (an int >= 1).
        split: What criterion Γ divides: ``"outcomes"`` (the paper's) or
            ``"errors"`` (see :attr:`~curio.intrinsic.IACOptions.split`).
        histories: ``"inherit"`` (the paper's) or ``"own"`` (see
            :attr:`~curio.intrinsic.IACOptions.histories`).
        epsilon: Not used; accepted, with ``n_candidates``, ``seed`` and
            ``candidate_sampler``, so that the class is a learner's
            ``partition`` factory (see :class:`~curio.intrinsic.RegionLearner`).
        n_candidates: Not used.
        seed: Not used.
        candidate_sampler: Not used.

    Raises:
        ValueError: On a malformed box or option; the message names the argument.

    Examples:
        >>> import torch
        >>> tree = RegionTree(torch.zeros(1), torch.ones(1), kappa=3)
        >>> for x in (0.1, 0.2, 0.8, 0.9):
        ...     _ = tree.update(torch.tensor([x]), torch.tensor([[x > 0.5] * 2], dtype=torch.float64), 1.0)
        >>> [r.id for r in tree.regions], tree.events[0].value
        ([1, 2], 0.5)
        >>> RegionTree(torch.zeros(1), torch.ones(1)).n_nodes  # kappa=None: one region
        1
    """

    _KIND = "tree"

    def __init__(
        self,
        low: Tensor,
        high: Tensor,
        *,
        kappa: int | None = None,
        tau: int = 1,
        theta: int = 1,
        split: Literal["outcomes", "errors"] = "outcomes",
        histories: Literal["inherit", "own"] = "inherit",
        epsilon: float | None = None,
        n_candidates: int | None = None,
        seed: int | None = None,
        candidate_sampler: Any = None,
    ) -> None:
        del epsilon, n_candidates, seed, candidate_sampler  # a learner passes them to every factory; a tree draws nothing
        super().__init__(low, high, kappa=_NO_SPLIT_KAPPA if kappa is None else kappa, tau=tau, theta=theta,
                         epsilon=0.0, n_candidates=1, seed=0, split=split, histories=histories)

    def sample(self) -> Tensor:
        """Refuses: a region tree partitions the commands, it does not choose them.

        Raises:
            ValueError: Always.
        """
        raise ValueError("a RegionTree partitions the commands and chooses none: give the learner a chooser "
                         "(RegionLearner(interest=...)) and this tree as its partition")

    def __repr__(self) -> str:
        return super().__repr__().replace("IAC(", "RegionTree(", 1)
