"""Rival interest models to IAC: R-IAC-style progress, error maximisation, uniform choice, an oracle.

All four share :class:`~curio.intrinsic.IAC`'s box, region tree, sample
bookkeeping, split callbacks (:class:`~curio.intrinsic.SplitEvent`) and
persistence, so that :class:`~curio.intrinsic.RegionLearner` can grow per-region
world models under any of them. They differ in how a region is split and how
the next command is chosen:

=========================  ==========================  ==================================
model                      split                       choice
=========================  ==========================  ==================================
:class:`IAC` (the paper)   variance criterion Γ        epsilon-greedy on learning progress
:class:`RIAC`              largest progress difference  region in proportion to abs(progress)
:class:`ErrorMaxInterest`  variance criterion Γ        epsilon-greedy on recent mean error
:class:`UniformInterest`   Γ, or none (one region)     uniform in the box
:class:`OracleInterest`    variance criterion Γ        epsilon-greedy on a given ``worth``
=========================  ==========================  ==================================

:class:`RIAC` follows Baranes & Oudeyer, "R-IAC: Robust Intrinsically
Motivated Exploration and Active Learning", IEEE TAMD 1(3), 2009, and
explauto's ``interest_model/tree.py`` (``split_mode="best_interest_diff"``,
``progress_measure="abs_deriv"``). :class:`ErrorMaxInterest` is the
"maximise the prediction error" (novelty) drive that Oudeyer, Kaplan & Hafner,
"Intrinsic Motivation Systems for Autonomous Mental Development", IEEE TEC
11(2), 2007, compare IAC against. :class:`OracleInterest` is no curiosity at all: it is
told which commands are worth learning, so that its result bounds what any
interest model with the same epsilon could gain by where it sends its pushes.

Every random draw of every model comes from its one ``torch.Generator``
(:attr:`IAC.generator`, seeded by ``seed`` or passed as ``generator``), whose
state is part of :meth:`state_dict`: the same seed and the same updates give
the same commands, and a restored model continues exactly.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, Literal

import torch
from torch import Tensor

from curio.intrinsic._iac import (
    EMPTY_REGION_SCORE,
    IAC,
    CandidateSampler,
    IACOptions,
    _Node,
    _progress,
)

__all__ = ["ErrorMaxInterest", "OracleInterest", "RIAC", "UniformInterest"]

# Type of an oracle's knowledge: commands [n, d] -> a bool mask [n] of those worth choosing.
CommandMask = Callable[[Tensor], Tensor]

# kappa that never splits: "one region" (the same value RegionLearner uses for split=False).
_NO_SPLIT_KAPPA: int = 2**31 - 1


class _Tagged(IAC):
    """IAC subclass whose state dict names the model (``"kind"``) and holds its extra options."""

    _KIND: str = "iac"

    def _extra_options(self) -> dict[str, Any]:
        return {}

    def _parse_extra_options(self, extra: dict[str, Any]) -> dict[str, Any]:
        """Checks a state dict's extra options and returns them (validated by the subclass); changes nothing."""
        return {}

    def _set_extra_options(self, extra: dict[str, Any]) -> None:
        """Sets the extra options returned by :meth:`_parse_extra_options`."""

    def _check_state_options(self, options: IACOptions, extra: dict[str, Any], n_nodes: int) -> None:
        """Refuses a state whose options this model could not have held together (see the subclasses)."""

    def state_dict(self) -> dict[str, Any]:
        """The state of :meth:`IAC.state_dict`, plus ``"kind"`` and the model's own options.

        Only tensors and JSON-able values: it survives
        ``torch.save`` / ``torch.load(weights_only=True)``.
        """
        state = super().state_dict()
        state["kind"] = self._KIND
        state["extra_options"] = self._extra_options()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores a :meth:`state_dict` of the same class; it then continues exactly as the original.

        The whole state, its extra options included, is checked before
        anything changes (see :meth:`IAC.load_state_dict`).

        Raises:
            ValueError: If ``state`` is not a state dict of this class (another
                interest model's included) or is inconsistent.
        """
        super().load_state_dict(state)

    def _parse_state(self, state: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(state, dict) or state.get("kind") != self._KIND:
            got = state.get("kind", "iac") if isinstance(state, dict) else type(state).__name__
            raise ValueError(
                f"state must be a state dict of {type(self).__name__} (kind {self._KIND!r}), got kind {got!r}"
            )
        extra = state.get("extra_options")
        if not isinstance(extra, dict):
            raise ValueError("state is missing or has a malformed 'extra_options' entry")
        extra = self._parse_extra_options(extra)
        parsed = super()._parse_state(state)
        self._check_state_options(parsed["options"], extra, len(parsed["nodes"]))
        parsed["extra_options"] = extra
        return parsed

    def _apply_state(self, parsed: dict[str, Any]) -> None:
        super()._apply_state(parsed)
        self._set_extra_options(parsed["extra_options"])


class RIAC(_Tagged):
    """R-IAC-style interest: split where progress differs most, choose in proportion to progress.

    After Baranes & Oudeyer 2009 and explauto's ``InterestTree``. The region
    tree, boundary rule and ``kappa`` are those of :class:`IAC`; what differs:

    * **Interest** of a leaf: the absolute learning progress
      ``abs(learning_progress(errors, tau, theta))`` of its *own* samples'
      errors, oldest first (explauto's ``"abs_deriv"``: a region whose error
      rises is as interesting as one whose error falls). With
      ``absolute=False`` the signed progress clipped at 0.
    * **Split** (once a leaf holds more than ``kappa`` samples): among all
      dimensions ``c`` and cut values ``v`` (midpoints between consecutive
      distinct values, as in IAC) the cut maximising
      ``n1 * n2 * |I(S1) - I(S2)|``, where ``n1, n2`` are the numbers of
      samples on each side and ``I(S)`` the interest of the errors of the
      samples in ``S``, in time order (explauto's ``best_interest_diff``, here
      over every cut instead of random ones, so that it draws nothing). Ties
      go to the more balanced cut (larger ``n1 * n2``), then the lowest
      dimension, then the lowest value. The children's error and
      learning-progress histories are rebuilt from their own samples (not
      inherited, as in IAC).
    * **Choice** (:meth:`sample`): with probability ``epsilon`` a random
      command (uniform in the box, or one draw of ``candidate_sampler``);
      otherwise ``n_candidates`` candidates are drawn, a leaf among those that
      hold candidates is chosen with probability proportional to its
      interest, and one of its candidates is returned uniformly at random. If
      every such leaf has interest 0 (e.g. before the first update), a
      uniformly random candidate is returned.

    Args:
        low: Lower corner of the command box, a finite 1-D tensor ``[d]``.
        high: Upper corner ``[d]``, strictly above ``low`` in every dimension.
        kappa: Split threshold (an int >= 2).
        tau: Delay between the learning-progress windows (an int >= 1).
        theta: Smoothing window of the learning progress (an int >= 1).
        epsilon: Probability of a random command, in ``[0, 1]``.
        n_candidates: Candidates drawn per choice (an int >= 1).
        seed: Seed of a new CPU generator; None seeds it non-deterministically.
        candidate_sampler: Optional ``fn(n, generator) -> Tensor [n, d]``
            drawing candidates inside the box (see :class:`IAC`).
        generator: A CPU ``torch.Generator`` to use instead of ``seed``.
        absolute: Interest is the absolute progress (True, R-IAC) or the
            progress clipped at 0 (False).

    Raises:
        ValueError: On a malformed box, option, sampler or ``absolute``; the
            message names the argument.

    Examples:
        >>> import torch
        >>> from curio.intrinsic import RIAC
        >>> model = RIAC(torch.zeros(1), torch.ones(1), kappa=6, tau=2, theta=2, seed=0)
        >>> for i in range(7):  # left half learns (error falls), right half does not
        ...     c = torch.tensor([i / 7.0])
        ...     err = 1.0 / (i + 1) if c < 0.5 else 1.0
        ...     _ = model.update(c, c.repeat(2, 1), err)
        >>> [r.id for r in model.regions], round(model.events[0].value, 4)
        ([1, 2], 0.5)
        >>> model.interest(1) > model.interest(2)
        True
        >>> bool(((model.sample() >= 0) & (model.sample() <= 1)).all())
        True
    """

    _KIND = "riac"

    def __init__(
        self,
        low: Tensor,
        high: Tensor,
        *,
        kappa: int,
        tau: int,
        theta: int,
        epsilon: float = 0.3,
        n_candidates: int = 1000,
        seed: int | None = None,
        candidate_sampler: CandidateSampler | None = None,
        generator: torch.Generator | None = None,
        absolute: bool = True,
    ) -> None:
        if not isinstance(absolute, bool):
            raise ValueError(f"absolute must be a bool, got {absolute!r}")
        self._absolute = absolute
        super().__init__(
            low, high, kappa=kappa, tau=tau, theta=theta, epsilon=epsilon, n_candidates=n_candidates,
            seed=seed, candidate_sampler=candidate_sampler, generator=generator,
        )

    @property
    def absolute(self) -> bool:
        """Whether the interest is the absolute progress (else the progress clipped at 0)."""
        return self._absolute

    def _extra_options(self) -> dict[str, Any]:
        return {"absolute": self._absolute}

    def _parse_extra_options(self, extra: dict[str, Any]) -> dict[str, Any]:
        absolute = extra.get("absolute")
        if not isinstance(absolute, bool):
            raise ValueError(f"state's extra_options.absolute must be a bool, got {absolute!r}")
        return {"absolute": absolute}

    def _set_extra_options(self, extra: dict[str, Any]) -> None:
        self._absolute = extra["absolute"]

    def _progress_interest(self, errors: list[float]) -> float:
        lp = _progress(errors, self._options.tau, self._options.theta)
        return abs(lp) if self._absolute else max(lp, 0.0)

    def _leaf_interest(self, node: _Node) -> float:
        return self._progress_interest(node.errors) if node.errors else 0.0

    def interest(self, node_id: int) -> float:
        """Interest of a node as weighted by :meth:`sample`.

        The absolute (or clipped) learning progress of a leaf's errors; 0.0 for
        a leaf with no sample; :data:`EMPTY_REGION_SCORE` for an inner node.

        Raises:
            ValueError: If ``node_id`` is not the id of a node.
        """
        n = self._nodes[self.node(node_id).id]  # validates node_id
        if n.split is not None:
            return EMPTY_REGION_SCORE
        return self._leaf_interest(n)

    def _best_cut(self, sample_ids: list[int]) -> tuple[int, int, Tensor] | None:
        n = len(sample_ids)
        x = torch.stack([self._command_list[i] for i in sample_ids])  # [n, d]
        ids = torch.tensor(sample_ids)
        errors = torch.tensor([self._errors[i] for i in sample_ids], dtype=torch.float64)
        order = torch.argsort(x, dim=0, stable=True)
        xs = torch.gather(x, 0, order)
        best: tuple[float, int, int, int] | None = None  # (Q, n1 * n2, -dim, -pos) maximised
        best_cut: tuple[int, int] | None = None
        for dim in range(x.shape[1]):
            col = order[:, dim]
            for pos in range(n - 1):
                if not bool(xs[pos + 1, dim] > xs[pos, dim]):
                    continue
                sides = []
                for part in (col[: pos + 1], col[pos + 1 :]):
                    by_time = torch.argsort(ids[part])
                    sides.append(self._progress_interest(errors[part][by_time].tolist()))
                n1 = pos + 1
                key = (n1 * (n - n1) * abs(sides[0] - sides[1]), n1 * (n - n1), -dim, -pos)
                if best is None or key > best:
                    best, best_cut = key, (dim, pos)
        if best_cut is None:
            return None
        dim, pos = best_cut
        return dim, pos, xs[:, dim]

    def _split(self, nid: int) -> Any:
        event = super()._split(nid)
        if event is not None:
            self._own_histories(event.left, event.right)
        return event

    def _greedy_choice(self) -> Tensor:
        """A region in proportion to its interest, then a random candidate in it (all candidates alike if no
        region has any interest)."""
        cands = self._draw(self._options.n_candidates)
        leaves = self._leaves_of(cands)
        present = leaves.unique()
        weights = torch.tensor([self._leaf_interest(self._nodes[int(i)]) for i in present], dtype=torch.float64)
        if float(weights.sum()) > 0.0 and math.isfinite(float(weights.sum())):
            chosen = present[torch.multinomial(weights, 1, generator=self._gen)]
            members = torch.nonzero(leaves == chosen).flatten()
        else:
            members = torch.arange(cands.shape[0])
        pick = torch.randint(members.numel(), (1,), generator=self._gen)
        return cands[members[pick]][0]

    def __repr__(self) -> str:
        return super().__repr__().replace("IAC(", "RIAC(", 1)[:-1] + f", absolute={self._absolute})"


class ErrorMaxInterest(_Tagged):
    """Error maximisation: epsilon-greedy on the region's recent mean prediction error.

    The novelty drive Oudeyer et al. 2007 compare IAC against: go where the
    machine predicts worst. Partition, boundary rule, inherited histories and
    split callbacks are exactly :class:`IAC`'s; only the score differs. The
    score of a leaf is the mean of its last ``theta`` errors (all of them if
    it has fewer), or :data:`EMPTY_REGION_SCORE` for a leaf with no sample.
    :meth:`sample` returns, with probability ``epsilon``, a random command;
    otherwise one, chosen uniformly at random, of the ``n_candidates``
    candidates whose leaf has the highest score (``tau`` is kept for
    :attr:`Region.learning_progress`, which is still recorded).

    Args:
        low: Lower corner of the command box, a finite 1-D tensor ``[d]``.
        high: Upper corner ``[d]``, strictly above ``low`` in every dimension.
        kappa: Split threshold (an int >= 2).
        tau: Delay of the recorded learning progress (an int >= 1).
        theta: Window of the recent mean error (an int >= 1).
        epsilon: Probability of a random command, in ``[0, 1]``.
        n_candidates: Candidates ranked per greedy choice (an int >= 1).
        seed: Seed of a new CPU generator; None seeds it non-deterministically.
        candidate_sampler: Optional ``fn(n, generator) -> Tensor [n, d]`` (see :class:`IAC`).
        generator: A CPU ``torch.Generator`` to use instead of ``seed``.

    Raises:
        ValueError: On a malformed box, option or sampler; the message names the argument.

    Examples:
        >>> import torch
        >>> from curio.intrinsic import ErrorMaxInterest
        >>> model = ErrorMaxInterest(torch.zeros(1), torch.ones(1), kappa=4, tau=1, theta=2,
        ...                          epsilon=0.0, seed=0)
        >>> for x in (0.1, 0.2, 0.3, 0.7, 0.8):  # high error on the right
        ...     c = torch.tensor([x])
        ...     _ = model.update(c, c.repeat(2, 1), 1.0 if x > 0.5 else 0.1)
        >>> [r.id for r in model.regions]
        [1, 2]
        >>> bool(model.sample() >= model.events[0].value)
        True
    """

    _KIND = "error_max"

    def __init__(self, low: Tensor, high: Tensor, **kwargs: Any) -> None:
        _refuse_progress_ranking(kwargs.get("floor"), kwargs.get("progress", "absolute"), "")
        super().__init__(low, high, **kwargs)

    def _check_state_options(self, options: IACOptions, extra: dict[str, Any], n_nodes: int) -> None:
        _refuse_progress_ranking(options.floor, options.progress, "state's options.")

    def _score(self, node: _Node) -> float:
        recent = node.errors[-self._options.theta :]
        return float(sum(recent) / len(recent)) if recent else 0.0

    def interest(self, node_id: int) -> float:
        """Score of a node as ranked by :meth:`sample`: its recent mean error.

        :data:`EMPTY_REGION_SCORE` for an inner node or a leaf with no sample.

        Raises:
            ValueError: If ``node_id`` is not the id of a node.
        """
        n = self._nodes[self.node(node_id).id]  # validates node_id
        if n.split is not None or not n.samples:
            return EMPTY_REGION_SCORE
        return self._score(n)

    def _greedy_choice(self) -> Tensor:
        """One of the candidates whose leaf has the highest recent mean error."""
        return self._greedy_pick(self._score)

    def __repr__(self) -> str:
        return super().__repr__().replace("IAC(", "ErrorMaxInterest(", 1)


def _refuse_progress_ranking(floor: float | None, progress: str, where: str) -> None:
    """Refuses the options that rank learning progress (:attr:`IACOptions.floor`, :attr:`IACOptions.progress`) for an
    :class:`ErrorMaxInterest`, which ranks errors; ``where`` prefixes the option's name in the message."""
    if floor is not None:
        raise ValueError(f"{where}floor must be None for an ErrorMaxInterest (it ranks errors, not learning progress), "
                         f"got {floor!r}")
    if progress != "absolute":
        raise ValueError(f"{where}progress must be 'absolute' for an ErrorMaxInterest (it ranks errors, not learning "
                         f"progress), got {progress!r}")


class UniformInterest(_Tagged):
    """Uniform random choice, with IAC's partition (per-region models) or without it.

    Every :meth:`sample` is a random command (uniform in the box, or one draw
    of ``candidate_sampler``); :attr:`last_sample_random` is always True.
    With ``partition=True`` the regions grow exactly as :class:`IAC` grows
    them (criterion Γ, ``kappa``), so a :class:`~curio.intrinsic.RegionLearner`
    keeps one model per region: "random with the partition". Its draws are
    those of an :class:`IAC` with ``epsilon=1`` and the same seed. With
    ``partition=False`` there is one region (id 0) for ever and ``kappa``,
    if given, is not used: "random, one model".

    Args:
        low: Lower corner of the command box, a finite 1-D tensor ``[d]``.
        high: Upper corner ``[d]``, strictly above ``low`` in every dimension.
        kappa: Split threshold (an int >= 2); required with the partition.
            Without it, None or any int >= 2 (checked, then not used).
        tau: Delay of the recorded learning progress (an int >= 1).
        theta: Smoothing window of the recorded learning progress (an int >= 1).
        epsilon: Not used (every choice is random); accepted so that the class
            has :class:`IAC`'s signature and can be passed as a
            :class:`~curio.intrinsic.RegionLearner` ``interest`` factory.
            Must still be a number in ``[0, 1]``.
        n_candidates: Not used (kept for the same reason; an int >= 1).
        seed: Seed of a new CPU generator; None seeds it non-deterministically.
        candidate_sampler: Optional ``fn(n, generator) -> Tensor [n, d]`` (see :class:`IAC`).
        generator: A CPU ``torch.Generator`` to use instead of ``seed``.
        partition: Grow IAC's regions (True) or keep one region (False).
        split: What criterion Γ divides as the regions grow: ``"outcomes"``
            (IAC's) or ``"errors"`` (the partition of ``IAC(split="errors")``,
            see :attr:`~curio.intrinsic.IACOptions.split`).

    Raises:
        ValueError: On a malformed box, option, sampler, ``partition`` or ``split``.

    Examples:
        >>> import torch
        >>> from curio.intrinsic import UniformInterest
        >>> flat = UniformInterest(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=1,
        ...                        seed=0, partition=False)
        >>> for _ in range(10):
        ...     c = flat.sample()
        ...     _ = flat.update(c, c.repeat(2, 1), 0.5)
        >>> [r.id for r in flat.regions], flat.last_sample_random
        ([0], True)
    """

    _KIND = "uniform"

    def __init__(
        self,
        low: Tensor,
        high: Tensor,
        *,
        kappa: int | None = None,
        tau: int = 1,
        theta: int = 1,
        epsilon: float = 1.0,
        n_candidates: int = 1,
        seed: int | None = None,
        candidate_sampler: CandidateSampler | None = None,
        generator: torch.Generator | None = None,
        partition: bool = True,
        split: Literal["outcomes", "errors"] = "outcomes",
    ) -> None:
        if not isinstance(partition, bool):
            raise ValueError(f"partition must be a bool, got {partition!r}")
        self._partition = partition
        if partition and kappa is None:
            raise ValueError("kappa must be an int >= 2 with partition=True (it is not used without the partition)")
        super().__init__(
            low, high, kappa=_NO_SPLIT_KAPPA if kappa is None else kappa, tau=tau, theta=theta, epsilon=epsilon, n_candidates=n_candidates,
            seed=seed, candidate_sampler=candidate_sampler, generator=generator, split=split,
        )
        self._set_split_threshold()

    # Every sample is one uniform draw from the generator, whatever update was told.
    stateless_choice = True

    def _set_split_threshold(self) -> None:
        # epsilon 1: IAC.sample's one uniform draw then the random command, as an IAC(epsilon=1).
        kappa = self._options.kappa if self._partition else _NO_SPLIT_KAPPA
        self._options = dataclasses.replace(self._options, kappa=kappa, epsilon=1.0)

    @property
    def partition(self) -> bool:
        """Whether the regions grow (else one region)."""
        return self._partition

    def _extra_options(self) -> dict[str, Any]:
        return {"partition": self._partition}

    def _parse_extra_options(self, extra: dict[str, Any]) -> dict[str, Any]:
        partition = extra.get("partition")
        if not isinstance(partition, bool):
            raise ValueError(f"state's extra_options.partition must be a bool, got {partition!r}")
        return {"partition": partition}

    def _check_state_options(self, options: IACOptions, extra: dict[str, Any], n_nodes: int) -> None:
        # What a UniformInterest holds (see _set_split_threshold): epsilon 1, inherited histories, and
        # without the partition the never-splitting kappa and one region.
        if options.epsilon != 1.0:
            raise ValueError(f"state's options.epsilon must be 1.0 for a UniformInterest (every choice is random), "
                             f"got {options.epsilon!r}")
        if options.histories != "inherit":
            raise ValueError(f"state's options.histories must be 'inherit' for a UniformInterest, got {options.histories!r}")
        if not extra["partition"] and (options.kappa != _NO_SPLIT_KAPPA or n_nodes != 1):
            raise ValueError(f"state's extra_options.partition is False (one region), but its options.kappa is "
                             f"{options.kappa} (not {_NO_SPLIT_KAPPA}, which never splits) or its tree has "
                             f"{n_nodes} nodes (not 1)")

    def _set_extra_options(self, extra: dict[str, Any]) -> None:
        self._partition = extra["partition"]

    def __repr__(self) -> str:
        return super().__repr__().replace("IAC(", "UniformInterest(", 1)[:-1] + f", partition={self._partition})"


class OracleInterest(_Tagged):
    """An oracle told which commands are worth learning: a bound on allocation, not curiosity.

    With probability ``epsilon`` :meth:`sample` returns a random command, as every
    model of IAC's family does. Otherwise it draws ``n_candidates`` candidates and
    returns one, uniformly at random, of those that ``worth`` marks. A scenario's
    learnable sector is one example of such a mask.

    Partition, boundary rule, histories and split callbacks are exactly
    :class:`IAC`'s, so a :class:`~curio.intrinsic.RegionLearner` grows the same
    per-region models; only the choice differs. Because of that, the gap between
    its learnable error and uniform choice's with the same partition is the most
    that any interest model with this ``epsilon`` could gain by where its pushes
    go, short of choosing better *within* the worthwhile commands.

    Args:
        low: Lower corner of the command box, a finite 1-D tensor ``[d]``.
        high: Upper corner ``[d]``, strictly above ``low`` in every dimension.
        kappa: Split threshold (an int >= 2).
        tau: Delay of the recorded learning progress (an int >= 1).
        theta: Smoothing window of the recorded learning progress (an int >= 1).
        epsilon: Probability of a random command, in ``[0, 1]``.
        n_candidates: Candidates drawn per greedy choice (an int >= 1).
        seed: Seed of a new CPU generator; None seeds it non-deterministically.
        candidate_sampler: Optional ``fn(n, generator) -> Tensor [n, d]`` (see :class:`IAC`).
        generator: A CPU ``torch.Generator`` to use instead of ``seed``.
        worth: ``fn(commands [n, d]) -> bool tensor [n]``, the commands worth
            choosing (required). Like ``candidate_sampler`` it is not part of
            :meth:`state_dict`: a restored model uses the one it was built with.

    Raises:
        ValueError: On a malformed box, option or sampler, or a ``worth`` that is
            not callable. :meth:`sample` raises it if ``worth`` returns anything
            but a bool tensor ``[n]``, or marks none of the candidates.

    Examples:
        >>> import torch
        >>> from curio.intrinsic import OracleInterest
        >>> right = OracleInterest(torch.zeros(1), torch.ones(1), kappa=4, tau=1, theta=2, epsilon=0.0, seed=0,
        ...                        worth=lambda c: c[:, 0] > 0.5)
        >>> all(bool(right.sample() > 0.5) for _ in range(20)), right.last_sample_random
        (True, False)
    """

    _KIND = "oracle"

    def __init__(
        self,
        low: Tensor,
        high: Tensor,
        *,
        kappa: int,
        tau: int,
        theta: int,
        epsilon: float = 0.3,
        n_candidates: int = 1000,
        seed: int | None = None,
        candidate_sampler: CandidateSampler | None = None,
        generator: torch.Generator | None = None,
        worth: CommandMask | None = None,
    ) -> None:
        if worth is None or not callable(worth):
            raise ValueError("worth must be a callable (commands [n, d]) -> bool tensor [n] marking the commands "
                             f"worth choosing, got {type(worth).__name__}")
        self._worth = worth
        super().__init__(low, high, kappa=kappa, tau=tau, theta=theta, epsilon=epsilon, n_candidates=n_candidates,
                         seed=seed, candidate_sampler=candidate_sampler, generator=generator)

    def _check_mask(self, mask: object, n: int) -> Tensor:
        if not isinstance(mask, Tensor) or mask.dtype != torch.bool or mask.shape != (n,):
            got = f"{mask.dtype} tensor of shape {tuple(mask.shape)}" if isinstance(mask, Tensor) else type(mask).__name__
            raise ValueError(f"worth must return a bool tensor [{n}] (one entry per candidate), got {got}")
        if not bool(mask.any()):
            raise ValueError(f"worth marks none of the {n} candidates: it must mark some of the command space "
                             "(or raise n_candidates)")
        return mask

    def _greedy_choice(self) -> Tensor:
        """A random one of the candidates that ``worth`` marks (a ValueError if it returns a malformed mask or marks
        none)."""
        cands = self._draw(self._options.n_candidates)
        keep = self._check_mask(self._worth(cands), len(cands)).nonzero().flatten()
        return cands[keep[torch.randint(keep.numel(), (1,), generator=self._gen)]][0]

    def __repr__(self) -> str:
        return super().__repr__().replace("IAC(", "OracleInterest(", 1)
