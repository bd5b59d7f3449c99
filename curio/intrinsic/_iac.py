"""Intelligent Adaptive Curiosity (IAC): the interest model of the active loop.

This module holds the pure-torch part of the paper's Algorithm 2 (Roa & Kruijff,
after Oudeyer et al.): a binary tree of regions over a box of motor commands,
split by the variance criterion Γ once a region holds more than ``kappa``
samples, a learning progress per region computed from its prediction-error
history, and an epsilon-greedy choice of the next command by learning progress.
It knows nothing of the environment or the world model: the owner feeds it, for
every executed command, the sensory outcome (the rows ``[e_t, p_t]``) and the
prediction error of the region's machine, and learns of splits through
:class:`SplitEvent` callbacks so that it can copy per-region machines and
divide per-region replay buffers.

Conventions used throughout:

* Commands are 1-D tensors ``[d]`` inside the closed box ``[low, high]``; they
  are stored on the CPU in the box's floating dtype.
* Boundary rule: a region split on dimension ``c`` at value ``v`` sends a
  command with ``command[c] < v`` to the *left* child and ``command[c] >= v``
  to the *right* child, both in :meth:`IAC.region_of` and when the parent's
  samples are divided.
* Node ids are unique increasing ints: the root is 0 and every split gives its
  children the next two ids (left first).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from curio._checks import is_int, is_real
import torch
from torch import Tensor

__all__ = [
    "EMPTY_REGION_SCORE",
    "IAC",
    "IACOptions",
    "InterestModel",
    "Region",
    "SplitEvent",
    "learning_progress",
    "windows_from_kappa",
]

# Score of a region that holds no sample yet when candidates are ranked; the
# original smlearning code uses -1e5 so that any visited region wins.
EMPTY_REGION_SCORE: float = -1e5

# The original code sizes the smoothing window theta and the delay tau from the
# split threshold: theta = 0.625 * kappa and tau = 0.375 * kappa (so that
# theta + tau = kappa errors span both windows).
SMOOTHING_FRACTION: float = 0.625
WINDOW_FRACTION: float = 0.375

# Most candidates one greedy choice may draw (each is a [d] command: 10**7 of them is already ~80 MB per dim).
MAX_CANDIDATES: int = 10**7

# Version tag of the layout returned by IAC.state_dict().
_STATE_VERSION: int = 1

# Type of a candidate sampler: (n, generator) -> Tensor [n, d].
CandidateSampler = Callable[[int, torch.Generator], Tensor]


def _round_half_up(x: float) -> int:
    """Rounds half away from zero for non-negative ``x`` (C's ``lround``)."""
    return int(math.floor(x + 0.5))


def windows_from_kappa(kappa: int) -> tuple[int, int]:
    """Sizes the learning-progress windows from the split threshold.

    Follows the original code: smoothing ``theta = round(0.625 * kappa)`` and
    delay ``tau = round(0.375 * kappa)``, rounded half up, each at least 1.

    Args:
        kappa: The split threshold (an int >= 2).

    Returns:
        ``(tau, theta)``.

    Raises:
        ValueError: If ``kappa`` is not an int >= 2.

    Examples:
        >>> windows_from_kappa(11)
        (4, 7)
        >>> windows_from_kappa(4)
        (2, 3)
    """
    if not is_int(kappa) or kappa < 2:
        raise ValueError(f"kappa must be an int >= 2, got {kappa!r}")
    tau = max(1, _round_half_up(WINDOW_FRACTION * kappa))
    theta = max(1, _round_half_up(SMOOTHING_FRACTION * kappa))
    return tau, theta


def learning_progress(errors: Sequence[float] | Tensor, tau: int, theta: int) -> float:
    r"""Learning progress of an error history (the paper's Algorithm 2).

    With the history ``e[0], ..., e[n-1]`` (oldest first) the smoothed mean
    error now is the mean of the last ``theta`` errors and the smoothed mean
    error then is the same mean ``tau`` errors earlier::

        eps_now  = mean(e[n - theta         : n      ])
        eps_then = mean(e[n - theta - tau   : n - tau])
        L        = -(eps_now - eps_then) = eps_then - eps_now

    so a falling error gives a positive progress.

    Short histories: a window that reaches before the first error is cut at
    ``e[0]`` (the mean is taken over the errors available), and while
    ``n <= tau`` there is no earlier window at all and ``L = 0``. With full
    windows (``n >= theta + tau``) this is exactly the formula above.

    Worked example with ``tau = 2``, ``theta = 3`` and errors
    ``[10, 8, 7, 4, 4, 1]``:

    ===  ====================  ====================  =========
    n    eps_now               eps_then              L
    ===  ====================  ====================  =========
    1    --                    --                    0
    2    --                    --                    0
    3    mean(10, 8, 7) = 25/3 mean(10) = 10         5/3
    4    mean(8, 7, 4) = 19/3  mean(10, 8) = 9       8/3
    5    mean(7, 4, 4) = 5     mean(10, 8, 7) = 25/3 10/3
    6    mean(4, 4, 1) = 3     mean(8, 7, 4) = 19/3  10/3
    ===  ====================  ====================  =========

    Args:
        errors: The error history, oldest first.
        tau: The delay between the two windows (an int >= 1).
        theta: The smoothing window (an int >= 1).

    Returns:
        The learning progress as a float.

    Raises:
        ValueError: If ``tau`` or ``theta`` is not an int >= 1, or ``errors``
            is not a 1-D sequence (or tensor) of finite real numbers.

    Examples:
        >>> round(learning_progress([10, 8, 7, 4], tau=2, theta=3), 6)
        2.666667
        >>> learning_progress([10, 8], tau=2, theta=3)
        0.0
    """
    if not is_int(tau) or tau < 1:
        raise ValueError(f"tau must be an int >= 1, got {tau!r}")
    if not is_int(theta) or theta < 1:
        raise ValueError(f"theta must be an int >= 1, got {theta!r}")
    if isinstance(errors, Tensor):
        if errors.ndim != 1 or errors.dtype == torch.bool or errors.is_complex():
            raise ValueError(f"errors must be a 1-D real tensor or a sequence of numbers, got a {errors.dtype} "
                             f"tensor of shape {tuple(errors.shape)}")
        values = errors.tolist()
    elif isinstance(errors, (str, bytes)) or not hasattr(errors, "__iter__"):
        raise ValueError(f"errors must be a 1-D real tensor or a sequence of numbers, got {type(errors).__name__}")
    else:
        values = list(errors)
    if not all(is_real(v) and math.isfinite(v) for v in values):
        raise ValueError("errors must be finite real numbers (no NaN, inf, bool or nested sequence)")
    return _progress(values, tau, theta)


def _progress(values: Sequence[float], tau: int, theta: int) -> float:
    """:func:`learning_progress` of errors already checked (the interest models' own histories)."""
    n = len(values)
    if n <= tau:
        return 0.0
    now = values[max(0, n - theta) : n]
    return _then_mean(values, tau, theta) - sum(now) / len(now)


def _then_mean(values: Sequence[float], tau: int, theta: int) -> float:
    """The mean of the earlier ("then") window of :func:`_progress`: up to ``theta`` errors, ``tau`` before the
    last; ``values`` must hold more than ``tau``."""
    n = len(values)
    then = values[max(0, n - tau - theta) : n - tau]
    return float(sum(then) / len(then))


def _spread(values: Sequence[float], tau: int, theta: int) -> float:
    """The standard deviation (over ``n``, not ``n - 1``) of the errors that both windows of :func:`_progress`
    span: the last ``tau + theta``; ``values`` must hold more than ``tau``."""
    span = values[max(0, len(values) - tau - theta) :]
    mean = sum(span) / len(span)
    return math.sqrt(sum((v - mean) ** 2 for v in span) / len(span))


def _delay(n: int, options: IACOptions) -> int:
    """The delay with which a history of ``n`` errors is read: ``tau``, or half the history when it is young and
    ``young="halved"``."""
    return n // 2 if options.young == "halved" and 2 <= n <= options.tau else options.tau


def _region_progress(values: Sequence[float], options: IACOptions) -> float:
    """A region's learning progress under ``options``: :func:`_progress`, or with ``young="halved"`` the delay cut
    to half a history of 2 to ``tau`` errors."""
    return _progress(values, _delay(len(values), options), options.theta)


# What a greedy choice divides the progress that clears the floor by, for each ``progress`` but the paper's
# (:attr:`IACOptions.progress`): a statistic of the windows it is read from, called as ``f(values, tau, theta)``.
_PROGRESS_SCALE: dict[str, Callable[[Sequence[float], int, int], float]] = {"relative": _then_mean,
                                                                            "standardized": _spread}


def _region_scale(values: Sequence[float], options: IACOptions) -> float:
    """:data:`_PROGRESS_SCALE`'s statistic of the windows that :func:`_region_progress` reads (the earlier
    window's mean, or the spread of both), or 0.0 if it reads none."""
    delay = _delay(len(values), options)
    return _PROGRESS_SCALE[options.progress](values, delay, options.theta) if len(values) > delay else 0.0


@dataclass(frozen=True)
class IACOptions:
    """Validated hyper-parameters of :class:`IAC`.

    Attributes:
        kappa: Split threshold: a region holding more than ``kappa`` samples is
            split (an int >= 2).
        tau: Delay, in errors, between the "now" and "then" smoothing windows
            of the learning progress (an int >= 1).
        theta: Smoothing window, in errors, of the learning progress (an int
            >= 1).
        epsilon: Probability of a random command instead of the greedy choice,
            in ``[0, 1]`` (0.3 in the paper and the original code).
        n_candidates: Number of candidate commands ranked by learning progress
            at each greedy choice (an int in ``[1, MAX_CANDIDATES]``, i.e. at
            most 10**7; 1000 in the original code).
        histories: What the children of a split start from: ``"inherit"``
            (the paper's and the original code's: copies of the parent's error
            and learning-progress histories) or ``"own"`` (the errors of the
            samples that fall in the child, in time order, and the learning
            progress recomputed along them, as R-IAC does).
        pick: Which of the candidates in the best region(s) a greedy choice
            returns: ``"random"`` (the paper's and the original code's: one at
            random) or ``"spread"`` (one of those farthest, in the box-scaled
            command space, from the samples already in their region, so that a
            region chosen again and again is covered evenly, not bunched where
            chance first put its samples; beyond the paper).
        young: How the progress of a history of at most ``tau`` errors,
            which has no earlier window, is read: ``"zero"`` (the paper's and
            the original code's: 0) or ``"halved"`` (a history of 2 to
            ``tau`` errors is read with the delay cut to half its length,
            ``n // 2``, so that it has a sign; beyond the paper). With
            ``histories="own"`` every region a split creates starts from its
            own few samples, and with ``"zero"`` a young region of a learnable
            sector scores 0 until it holds ``tau + 1`` samples, below any
            region whose errors still fall by a little.
        split: What criterion Γ divides: ``"outcomes"`` (the paper's and the
            original code's: the samples' outcome rows) or ``"errors"`` (the
            samples' prediction errors, one number a sample, so that a cut
            falls where the machine predicts unalike; beyond the paper).
        floor: None (the paper's: progress ranked as it is) or a number in
            ``[0, 1]``: a greedy choice scores a region's progress as 0 where
            it is at or below ``floor`` times the mean of all errors so far,
            negative progress included, so that regions where nothing is
            learned tie instead of the one whose tiny errors still fall by a
            little winning (beyond the paper).
        progress: How a greedy choice ranks the progress that clears the
            floor: ``"absolute"`` (the paper's: the fall in error) or
            ``"relative"`` (the fall divided by the mean error of the earlier
            window that it is read from: the fraction by which the region's
            error fell, so that a region whose large errors move by noise does
            not outrank one whose small errors fall steadily; beyond the
            paper). A region whose earlier window is all 0 keeps its
            progress, which is then at most 0. Or ``"standardized"`` (the fall
            divided by the standard deviation of the errors that the two
            windows span: progress in units of the errors' own scatter, so
            that a fall that noise of that size could give often ranks low;
            beyond the paper). A region whose errors there are all equal
            keeps its progress, which is then 0.

    Examples:
        >>> IACOptions(kappa=11, tau=4, theta=7).epsilon
        0.3
        >>> IACOptions(kappa=1, tau=4, theta=7)
        Traceback (most recent call last):
        ...
        ValueError: kappa must be an int >= 2, got 1
    """

    kappa: int
    tau: int
    theta: int
    epsilon: float = 0.3
    n_candidates: int = 1000
    histories: Literal["inherit", "own"] = "inherit"
    pick: Literal["random", "spread"] = "random"
    young: Literal["zero", "halved"] = "zero"
    split: Literal["outcomes", "errors"] = "outcomes"
    floor: float | None = None
    progress: Literal["absolute", "relative", "standardized"] = "absolute"

    def __post_init__(self) -> None:
        if not is_int(self.kappa) or self.kappa < 2:
            raise ValueError(f"kappa must be an int >= 2, got {self.kappa!r}")
        if not is_int(self.tau) or self.tau < 1:
            raise ValueError(f"tau must be an int >= 1, got {self.tau!r}")
        if not is_int(self.theta) or self.theta < 1:
            raise ValueError(f"theta must be an int >= 1, got {self.theta!r}")
        eps = self.epsilon
        if (
            isinstance(eps, bool)
            or not isinstance(eps, (int, float))
            or not math.isfinite(eps)
            or not 0.0 <= eps <= 1.0
        ):
            raise ValueError(f"epsilon must be a number in [0, 1], got {eps!r}")
        object.__setattr__(self, "epsilon", float(eps))
        if not is_int(self.n_candidates) or not 1 <= self.n_candidates <= MAX_CANDIDATES:
            raise ValueError(f"n_candidates must be an int in [1, {MAX_CANDIDATES}], got {self.n_candidates!r}")
        if self.histories not in ("inherit", "own"):
            raise ValueError(f"histories must be 'inherit' or 'own', got {self.histories!r}")
        if self.pick not in ("random", "spread"):
            raise ValueError(f"pick must be 'random' or 'spread', got {self.pick!r}")
        if self.young not in ("zero", "halved"):
            raise ValueError(f"young must be 'zero' or 'halved', got {self.young!r}")
        if self.split not in ("outcomes", "errors"):
            raise ValueError(f"split must be 'outcomes' or 'errors', got {self.split!r}")
        if self.floor is not None:
            f = self.floor
            if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f) or not 0.0 <= f <= 1.0:
                raise ValueError(f"floor must be None or a number in [0, 1], got {f!r}")
            object.__setattr__(self, "floor", float(f))
        if self.progress not in ("absolute", "relative", "standardized"):
            raise ValueError(f"progress must be 'absolute', 'relative' or 'standardized', got {self.progress!r}")


# The options beyond the paper that IAC's repr shows where they differ from their defaults.
_REPR_OPTIONS: tuple[str, ...] = ("pick", "young", "split", "floor", "progress")
_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(IACOptions)}


@dataclass(frozen=True)
class SplitEvent:
    """A region split, as passed to split callbacks and kept in :attr:`IAC.events`.

    Attributes:
        parent: Id of the region that was split (now an inner node).
        left: Id of the left child (``command[dim] < value``).
        right: Id of the right child (``command[dim] >= value``).
        dim: The cut dimension ``c``.
        value: The cut value ``v_c``.
        left_indices: Positions, in the parent's sample list (insertion order,
            the sample being recorded by the triggering :meth:`IAC.update` is
            the last one), of the samples that went left, increasing.
        right_indices: The same for the samples that went right.
    """

    parent: int
    left: int
    right: int
    dim: int
    value: float
    left_indices: tuple[int, ...]
    right_indices: tuple[int, ...]


@dataclass(frozen=True)
class Region:
    """A read-only snapshot of one node of the region tree.

    Attributes:
        id: The node id (0 is the root).
        low: Lower corner of the region's box ``[d]`` (inclusive).
        high: Upper corner ``[d]`` (exclusive, except on the outer box edge).
        parent: Id of the parent node, or None for the root.
        cuts: The cuts from the root down to this node, each
            ``(dim, value, side)`` with ``side`` ``"left"`` (``< value``) or
            ``"right"`` (``>= value``).
        n_samples: Number of samples the node holds (for an inner node: the
            samples it held when it was split).
        sample_ids: Global ids (order of :meth:`IAC.update` calls, from 0) of
            those samples, in insertion order.
        errors: The prediction-error history (inherited part first).
        learning_progress: The current learning progress (the last entry of
            ``lp_history``, or 0.0 before any error).
        lp_history: The learning-progress history, one entry per error.
        children: ``(left, right)`` ids for an inner node, None for a leaf.
    """

    id: int
    low: Tensor
    high: Tensor
    parent: int | None
    cuts: tuple[tuple[int, float, str], ...]
    n_samples: int
    sample_ids: tuple[int, ...]
    errors: tuple[float, ...]
    learning_progress: float
    lp_history: tuple[float, ...]
    children: tuple[int, int] | None

    @property
    def is_leaf(self) -> bool:
        """Whether the node is a current region (has not been split)."""
        return self.children is None


class _Node:
    """Mutable tree node (internal)."""

    __slots__ = ("id", "parent", "low", "high", "cuts", "samples", "errors", "lp", "split")

    def __init__(
        self,
        id: int,
        parent: int | None,
        low: Tensor,
        high: Tensor,
        cuts: list[tuple[int, float, str]],
        errors: list[float],
        lp: list[float],
    ) -> None:
        self.id = id
        self.parent = parent
        self.low = low
        self.high = high
        self.cuts = cuts
        self.samples: list[int] = []
        self.errors = errors
        self.lp = lp
        # (dim, value, left id, right id) once split.
        self.split: tuple[int, float, int, int] | None = None

    def to_state(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "parent": self.parent,
            "low": self.low.clone(),
            "high": self.high.clone(),
            "cuts": [list(c) for c in self.cuts],
            "samples": list(self.samples),
            "errors": list(self.errors),
            "lp": list(self.lp),
            "split": None if self.split is None else list(self.split),
        }

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> _Node:
        node = cls(
            int(s["id"]),
            None if s["parent"] is None else int(s["parent"]),
            s["low"].clone(),
            s["high"].clone(),
            [(int(c[0]), float(c[1]), str(c[2])) for c in s["cuts"]],
            [float(e) for e in s["errors"]],
            [float(v) for v in s["lp"]],
        )
        node.samples = [int(i) for i in s["samples"]]
        if s["split"] is not None:
            d, v, lo, hi = s["split"]
            node.split = (int(d), float(v), int(lo), int(hi))
        return node


def _route(nodes: Sequence[_Node], commands: Tensor) -> Tensor:
    """Leaf ids ``[n]`` of commands ``[n, d]`` in the tree ``nodes`` (no validation; see :meth:`IAC.region_of`)."""
    n = commands.shape[0]
    ids = torch.zeros(n, dtype=torch.long)
    if len(nodes) == 1:
        return ids
    m = len(nodes)
    inner = torch.zeros(m, dtype=torch.bool)
    dims = torch.zeros(m, dtype=torch.long)
    values = torch.zeros(m, dtype=commands.dtype)
    left = torch.zeros(m, dtype=torch.long)
    right = torch.zeros(m, dtype=torch.long)
    for node in nodes:
        if node.split is not None:
            inner[node.id] = True
            dims[node.id], values[node.id] = node.split[0], node.split[1]
            left[node.id], right[node.id] = node.split[2], node.split[3]
    rows = torch.arange(n)
    active = inner[ids]
    while active.any():
        comp = commands[rows, dims[ids]]
        nxt = torch.where(comp < values[ids], left[ids], right[ids])
        ids = torch.where(active, nxt, ids)
        active = inner[ids]
    return ids


_NODE_KEYS = frozenset({"id", "parent", "low", "high", "cuts", "samples", "errors", "lp", "split"})
_EVENT_KEYS = frozenset({"parent", "left", "right", "dim", "value", "left_indices", "right_indices"})


def _node_from_state(i: int, s: object, n_samples: int, box_low: Tensor) -> _Node:
    """Checks the types and ranges of ``state["nodes"][i]`` on its own and builds the node."""
    where = f"state's nodes[{i}]"
    d = box_low.numel()
    if not isinstance(s, dict):
        raise ValueError(f"{where} must be a dict from IAC.state_dict(), got {type(s).__name__}")
    missing = sorted(_NODE_KEYS - set(s))
    if missing:
        raise ValueError(f"{where} lacks the entries {missing}")
    if not is_int(s["id"]) or s["id"] != i:
        raise ValueError(f"{where}.id must be {i} (nodes are listed by id), got {s['id']!r}")
    parent = s["parent"]
    if i == 0 and parent is not None:
        raise ValueError(f"{where}.parent must be None (node 0 is the root), got {parent!r}")
    if i > 0 and (not is_int(parent) or not 0 <= parent < i):
        raise ValueError(f"{where}.parent must be the id of an earlier node, an int in [0, {i}), got {parent!r}")
    for key in ("low", "high"):
        t = s[key]
        if (not isinstance(t, Tensor) or t.shape != (d,) or t.dtype == torch.bool or t.is_complex()
                or not torch.isfinite(t).all()):
            got = f"{t.dtype} tensor {t.tolist() if t.numel() <= 8 else tuple(t.shape)}" if isinstance(t, Tensor) \
                else type(t).__name__
            raise ValueError(f"{where}.{key} must be a finite real tensor [{d}], got {got}")
    cuts = s["cuts"]
    if not isinstance(cuts, (list, tuple)) or any(
        not isinstance(c, (list, tuple)) or len(c) != 3 or not is_int(c[0]) or not is_real(c[1])
        or c[2] not in ("left", "right") for c in cuts
    ):
        raise ValueError(f"{where}.cuts must be a list of [dim, value, 'left' | 'right'], got {cuts!r}")
    samples = s["samples"]
    if not isinstance(samples, (list, tuple)) or any(not is_int(j) or not 0 <= j < n_samples for j in samples):
        raise ValueError(f"state has a malformed region tree (ids, splits or sample ids out of range): "
                         f"{where}.samples must be sample ids, ints in [0, {n_samples})")
    if len(set(samples)) != len(samples):
        raise ValueError(f"{where}.samples holds a sample id twice")
    errors, lp = s["errors"], s["lp"]
    if not isinstance(errors, (list, tuple)) or any(not is_real(e) or not math.isfinite(e) or e < 0 for e in errors):
        raise ValueError(f"{where}.errors must be a list of finite numbers >= 0 (prediction errors)")
    if not isinstance(lp, (list, tuple)) or any(not is_real(v) or not math.isfinite(v) for v in lp):
        raise ValueError(f"{where}.lp must be a list of finite numbers (learning progress)")
    if len(lp) != len(errors):
        raise ValueError(f"{where}.lp must hold one learning progress per error ({len(errors)}), got {len(lp)}")
    split = s["split"]
    if split is not None:
        if not isinstance(split, (list, tuple)) or len(split) != 4 or not all(is_int(x) for x in (split[0], *split[2:])) \
                or not is_real(split[1]):
            raise ValueError(f"{where}.split must be None or [dim, value, left id, right id], got {split!r}")
        dim, value, left, right = split
        if not 0 <= dim < d:
            raise ValueError(f"state has a malformed region tree (ids, splits or sample ids out of range): "
                             f"{where}.split dim must be in [0, {d}), got {dim}")
        if not math.isfinite(value):
            raise ValueError(f"{where}.split value must be finite, got {value!r}")
    return _Node.from_state(s)


def _check_tree(nodes: list[_Node], low: Tensor, high: Tensor, commands: Tensor, kappa: int) -> None:
    """Checks that ``nodes`` (each checked by :func:`_node_from_state`) is a tree grown by :meth:`IAC.update`."""
    m = len(nodes)
    root = nodes[0]
    if not (torch.equal(root.low.to(low.dtype), low) and torch.equal(root.high.to(low.dtype), high)):
        raise ValueError("state's nodes[0] (the root) must span the box: its low and high must be the state's low and high")
    if root.cuts:
        raise ValueError(f"state's nodes[0].cuts must be empty (the root), got {root.cuts!r}")
    for node in nodes:
        i = node.id
        if node.parent is not None:
            ps = nodes[node.parent].split
            if ps is None or i not in (ps[2], ps[3]):
                raise ValueError(f"state's nodes[{i}].parent is {node.parent}, but nodes[{node.parent}].split does not "
                                 f"name {i} as a child")
        if node.split is None:
            continue
        dim, value, lid, rid = node.split
        if not (i < lid < m and rid == lid + 1 < m):
            raise ValueError(f"state has a malformed region tree (ids, splits or sample ids out of range): "
                             f"nodes[{i}].split children must be two consecutive later node ids in ({i}, {m}), "
                             f"got {lid} and {rid}")
        lo, hi = node.low.to(low.dtype), node.high.to(low.dtype)
        if not float(lo[dim]) < value <= float(hi[dim]):
            raise ValueError(f"state's nodes[{i}].split value {value!r} must lie within the node's bounds on dim {dim}, "
                             f"({float(lo[dim])}, {float(hi[dim])}]")
        for cid, side in ((lid, "left"), (rid, "right")):
            child = nodes[cid]
            if child.parent != i:
                raise ValueError(f"state's nodes[{cid}].parent must be {i} (nodes[{i}].split names it), "
                                 f"got {child.parent!r}")
            want_low, want_high = lo.clone(), hi.clone()
            (want_high if side == "left" else want_low)[dim] = value
            if not (torch.equal(child.low.to(low.dtype), want_low) and torch.equal(child.high.to(low.dtype), want_high)):
                raise ValueError(f"state's nodes[{cid}].low and high must be nodes[{i}]'s bounds cut at "
                                 f"dim {dim}, value {value!r} ({side} side)")
            if child.cuts != [*node.cuts, (dim, value, side)]:
                raise ValueError(f"state's nodes[{cid}].cuts must be nodes[{i}]'s cuts and [{dim}, {value!r}, {side!r}]")
        held = set(nodes[lid].samples) | set(nodes[rid].samples)
        if not set(node.samples) <= held:
            raise ValueError(f"state's nodes[{i}].samples must all be held by its children {lid} and {rid}")
    n = commands.shape[0]
    owner = torch.full((n,), -1, dtype=torch.long)
    for node in nodes:
        if node.split is not None:
            continue
        for j in node.samples:
            if owner[j] >= 0:
                raise ValueError(f"state's sample {j} is held by two leaves, nodes[{int(owner[j])}] and nodes[{node.id}] "
                                 "(the leaves' samples must partition all samples)")
            owner[j] = node.id
        if len(node.samples) > kappa and not bool((commands[node.samples] == commands[node.samples[0]]).all()):
            raise ValueError(f"state's nodes[{node.id}] is a leaf with {len(node.samples)} samples of distinct commands, "
                             f"more than options.kappa={kappa}: it would have been split")
    orphans = (owner < 0).nonzero().flatten().tolist()
    if orphans:
        raise ValueError(f"state's sample {orphans[0]} is held by no leaf (the leaves' samples must partition all samples)")
    wrong = (_route(nodes, commands) != owner).nonzero().flatten().tolist()
    if wrong:
        j = wrong[0]
        raise ValueError(f"state's sample {j} is held by nodes[{int(owner[j])}], but its command commands[{j}] lies in "
                         f"region {int(_route(nodes, commands[j : j + 1])[0])}")


def _event_from_state(k: int, e: object, nodes: list[_Node]) -> SplitEvent:
    """Checks ``state["events"][k]`` against the tree (the k-th split made nodes 2k+1 and 2k+2) and builds it."""
    where = f"state's events[{k}]"
    if not isinstance(e, dict) or sorted(_EVENT_KEYS - set(e)):
        raise ValueError(f"{where} must be a dict with the entries {sorted(_EVENT_KEYS)}")
    lid, rid = 2 * k + 1, 2 * k + 2
    if rid >= len(nodes) or e["left"] != lid or e["right"] != rid or not (is_int(e["left"]) and is_int(e["right"])):
        raise ValueError(f"{where} must name the children of the {k}-th split, left {lid} and right {rid}, "
                         f"got {e['left']!r} and {e['right']!r}")
    parent = nodes[lid].parent
    dim, value = nodes[parent].split[:2]
    if not is_int(e["parent"]) or e["parent"] != parent or not is_int(e["dim"]) or e["dim"] != dim \
            or not is_real(e["value"]) or e["value"] != value:
        raise ValueError(f"{where} must be the split of nodes[{parent}] (dim {dim}, value {value!r}), got parent "
                         f"{e['parent']!r}, dim {e['dim']!r}, value {e['value']!r}")
    li, ri = e["left_indices"], e["right_indices"]
    n_parent = len(nodes[parent].samples)
    if not all(isinstance(x, (list, tuple)) and all(is_int(j) for j in x) for x in (li, ri)) \
            or sorted([*li, *ri]) != list(range(n_parent)) or list(li) != sorted(li) or list(ri) != sorted(ri):
        raise ValueError(f"{where}.left_indices and right_indices must divide the positions 0..{n_parent - 1} of "
                         f"nodes[{parent}]'s samples, each increasing")
    for idx, cid, side in ((li, lid, "left"), (ri, rid, "right")):
        if [nodes[parent].samples[j] for j in idx] != nodes[cid].samples[: len(idx)]:
            raise ValueError(f"{where}.{side}_indices must be the positions of the samples nodes[{cid}] received "
                             f"from nodes[{parent}]")
    return SplitEvent(parent, lid, rid, dim, float(value), tuple(li), tuple(ri))


class InterestModel(abc.ABC):
    """Base class of interest models (explauto's shape): choose, then learn.

    An interest model proposes the next motor command with :meth:`sample` and
    is told what happened with :meth:`update`.

    Attributes:
        stateless_choice: True when :meth:`sample`'s draws do not depend on
            what :meth:`update` was told (uniform random choice), so that
            many commands can be drawn ahead, before their pushes are made,
            with the same results as drawn one at a time (see
            :meth:`curio.intrinsic.RegionLearner.next_commands`).
    """

    stateless_choice: bool = False

    @abc.abstractmethod
    def sample(self) -> Tensor:
        """Returns the next motor command to try, a tensor ``[d]``."""

    @abc.abstractmethod
    def update(self, command: Tensor, outcome: Tensor, error: float | Tensor) -> int:
        """Records an executed command, its sensory outcome and prediction error.

        Returns:
            The id of the region that holds the sample.
        """


class IAC(InterestModel):
    """Intelligent Adaptive Curiosity over a box of motor commands.

    The command space ``[low, high]`` (any dimension ``d``) starts as one
    region (id 0). :meth:`update` records a sample in the leaf that contains
    its command; when the leaf then holds more than ``kappa`` samples it is
    split by the paper's criterion Γ: among all dimensions ``c`` and cut values
    ``v_c`` (midpoints between consecutive distinct values of that dimension
    among the region's samples) the cut minimising
    ``n1 * sigma(S1) + n2 * sigma(S2)`` is taken, where ``n1, n2`` are the
    numbers of samples (sequences) on each side, ``S1, S2`` the sets of all
    outcome rows of those samples and ``sigma(S)`` the mean squared distance of
    the rows of ``S`` to their mean. A leaf whose samples all have the same
    command cannot be cut and is left whole. Ties between cuts go to the
    lowest dimension, then the lowest value. With ``split="errors"`` the rows
    are the samples' prediction errors instead (one a sample).

    Each split creates two children (the next two ids) that hold the parent's
    samples divided by the cut (``< v`` left, ``>= v`` right) and inherit
    copies of its error and learning-progress histories (with
    ``histories="own"``: the histories of their own samples). The error of the
    sample being recorded is then appended to the leaf that holds it, after
    the split (the paper's Algorithm 2 splits before computing the error),
    and that leaf's learning progress is recomputed with
    :func:`learning_progress` (with ``young="halved"``, a history of 2 to
    ``tau`` errors with the delay cut to half its length); other regions keep
    their last values.

    :meth:`sample` returns, with probability ``epsilon``, a random command
    (uniform in the box, or one draw of ``candidate_sampler``); otherwise it
    draws ``n_candidates`` candidates and returns one, chosen uniformly at
    random, among those whose region has the highest score: the region's
    learning progress (with ``floor``: 0 where it is at or below the floor;
    with ``progress="relative"``: divided by the mean error it fell from;
    with ``progress="standardized"``: divided by the spread of the errors it
    is read from),
    or :data:`EMPTY_REGION_SCORE` (-1e5) for a region with
    no sample (with ``pick="spread"``: among those of them farthest from the
    samples already in their region). Before the first update every region is empty, so the greedy
    pick is a uniformly random candidate (it still counts as greedy in
    :attr:`last_sample_random`).

    All randomness comes from one ``torch.Generator`` (:attr:`generator`): the
    same seed gives the same samples, and :meth:`state_dict` includes its
    state. Split callbacks (:meth:`add_split_callback`) are called with each
    :class:`SplitEvent` at the end of the :meth:`update` that caused it, after
    the error has been recorded; :attr:`events` lists all splits so far.

    To size ``tau`` and ``theta`` from ``kappa`` as the original code does, use
    :meth:`from_kappa`.

    Args:
        low: Lower corner of the command box, a finite 1-D tensor ``[d]``.
        high: Upper corner ``[d]``, strictly above ``low`` in every dimension.
        kappa: Split threshold (an int >= 2).
        tau: Delay between the learning-progress windows (an int >= 1).
        theta: Smoothing window of the learning progress (an int >= 1).
        epsilon: Probability of a random command, in ``[0, 1]``.
        n_candidates: Candidates ranked per greedy choice (an int in ``[1, 10**7]``).
        seed: Seed of a new CPU generator, an int in [0, 2**64); None seeds
            it non-deterministically.
        candidate_sampler: Optional ``fn(n, generator) -> Tensor [n, d]``
            drawing candidate commands inside the box (e.g. discrete start
            positions and theta in a range); used for both the greedy
            candidates and the random command. It must draw its randomness
            from the generator it is given to keep runs reproducible.
        generator: A CPU ``torch.Generator`` to use instead of ``seed``.
        histories: ``"inherit"`` (the paper's) or ``"own"``: see
            :attr:`IACOptions.histories`.
        pick: ``"random"`` (the paper's) or ``"spread"``: see
            :attr:`IACOptions.pick`.
        young: ``"zero"`` (the paper's) or ``"halved"``: how a history of at
            most ``tau`` errors is read, see :attr:`IACOptions.young`.
        split: ``"outcomes"`` (the paper's) or ``"errors"``: what criterion Γ
            divides, see :attr:`IACOptions.split`.
        floor: None (the paper's) or a number in ``[0, 1]``: progress at or
            below this fraction of the mean error counts as 0, see
            :attr:`IACOptions.floor`.
        progress: ``"absolute"`` (the paper's), ``"relative"`` or
            ``"standardized"``: how a greedy choice ranks progress, see
            :attr:`IACOptions.progress`.

    Raises:
        ValueError: On a malformed box, option or sampler; the message names
            the argument and what is accepted.

    Examples:
        >>> import torch
        >>> iac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)
        >>> for i in range(5):
        ...     command = iac.sample()
        ...     rid = iac.update(command, outcome=command.repeat(3, 1), error=1.0 / (i + 1))
        >>> [r.id for r in iac.regions]
        [1, 2]
        >>> ev = iac.events[0]
        >>> (ev.parent, ev.left, ev.right, len(ev.left_indices) + len(ev.right_indices))
        (0, 1, 2, 5)
        >>> iac.region_of(iac.commands[-1]) == rid
        True

        With a ``floor``, progress at or below that fraction of the mean
        error (here 0.1, below 0.2 x 0.95) scores 0:

        >>> for floor in (None, 0.2):
        ...     quiet = IAC(torch.zeros(1), torch.ones(1), kappa=10, tau=1, theta=1, floor=floor, seed=0)
        ...     for error in (1.0, 0.9):
        ...         _ = quiet.update(torch.tensor([0.5]), outcome=torch.zeros(1, 3), error=error)
        ...     print(round(quiet.interest(0), 6))
        0.1
        0.0
    """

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
        histories: Literal["inherit", "own"] = "inherit",
        pick: Literal["random", "spread"] = "random",
        young: Literal["zero", "halved"] = "zero",
        split: Literal["outcomes", "errors"] = "outcomes",
        floor: float | None = None,
        progress: Literal["absolute", "relative", "standardized"] = "absolute",
    ) -> None:
        self._low, self._high = self._check_box(low, high)
        self._options = IACOptions(
            kappa=kappa, tau=tau, theta=theta, epsilon=epsilon, n_candidates=n_candidates, histories=histories,
            pick=pick, young=young, split=split, floor=floor, progress=progress,
        )
        if candidate_sampler is not None and not callable(candidate_sampler):
            raise ValueError(
                "candidate_sampler must be None or a callable (n, generator) -> Tensor [n, d], "
                f"got {type(candidate_sampler).__name__}"
            )
        self._sampler = candidate_sampler
        if seed is not None and (not is_int(seed) or not 0 <= seed < 2**64):
            raise ValueError(f"seed must be None or an int in [0, 2**64), got {seed!r}")
        if generator is not None:
            if seed is not None:
                raise ValueError("seed and generator are exclusive: pass one of them, not both")
            if not isinstance(generator, torch.Generator) or generator.device.type != "cpu":
                raise ValueError("generator must be a CPU torch.Generator or None")
            self._gen = generator
        else:
            self._gen = torch.Generator()
            if seed is None:
                self._gen.seed()
            else:
                self._gen.manual_seed(seed)
        self._callbacks: list[Callable[[SplitEvent], Any]] = []
        self._reset()

    @classmethod
    def from_kappa(
        cls,
        low: Tensor,
        high: Tensor,
        *,
        kappa: int,
        **kwargs: Any,
    ) -> IAC:
        """Builds an IAC whose windows are sized from ``kappa`` (original code).

        ``tau`` and ``theta`` come from :func:`windows_from_kappa`; the other
        keyword arguments are those of :class:`IAC`.

        Examples:
            >>> import torch
            >>> iac = IAC.from_kappa(torch.zeros(1), torch.ones(1), kappa=11, seed=0)
            >>> (iac.options.tau, iac.options.theta)
            (4, 7)
        """
        if "tau" in kwargs or "theta" in kwargs:
            raise ValueError("from_kappa sizes tau and theta from kappa: do not pass them")
        tau, theta = windows_from_kappa(kappa)
        return cls(low, high, kappa=kappa, tau=tau, theta=theta, **kwargs)

    # ------------------------------------------------------------------ setup

    @staticmethod
    def _check_box(low: Tensor, high: Tensor) -> tuple[Tensor, Tensor]:
        for name, t in (("low", low), ("high", high)):
            if not isinstance(t, Tensor):
                raise ValueError(f"{name} must be a 1-D torch.Tensor, got {type(t).__name__}")
            if t.ndim != 1 or t.numel() == 0:
                raise ValueError(f"{name} must be a non-empty 1-D tensor [d], got shape {tuple(t.shape)}")
            if t.dtype == torch.bool or t.is_complex():
                raise ValueError(f"{name} must be a real tensor, got dtype {t.dtype}")
        if low.shape != high.shape:
            raise ValueError(
                f"low and high must have the same shape [d], got {tuple(low.shape)} and {tuple(high.shape)}"
            )
        dtype = torch.promote_types(low.dtype, high.dtype)
        if not dtype.is_floating_point:
            dtype = torch.get_default_dtype()
        lo = low.detach().to("cpu", dtype).clone()
        hi = high.detach().to("cpu", dtype).clone()
        for name, t in (("low", lo), ("high", hi)):
            if not torch.isfinite(t).all():
                raise ValueError(f"{name} must be finite (no NaN or inf), got {t.tolist()}")
        if not (lo < hi).all():
            raise ValueError(
                f"low must be < high in every dimension, got low={lo.tolist()}, high={hi.tolist()}"
            )
        return lo, hi

    def _reset(self) -> None:
        d = self.dim
        self._nodes: list[_Node] = [_Node(0, None, self._low.clone(), self._high.clone(), [], [], [])]
        self._commands = torch.empty(0, d, dtype=self._low.dtype)
        self._command_list: list[Tensor] = []
        self._outcomes: list[Tensor] = []
        self._errors: list[float] = []
        self._outcome_dim: int | None = None
        self._events: list[SplitEvent] = []
        self._last_random: bool | None = None

    # ------------------------------------------------------------- properties

    @property
    def options(self) -> IACOptions:
        """The hyper-parameters."""
        return self._options

    @property
    def low(self) -> Tensor:
        """Lower corner of the command box ``[d]`` (a copy)."""
        return self._low.clone()

    @property
    def high(self) -> Tensor:
        """Upper corner of the command box ``[d]`` (a copy)."""
        return self._high.clone()

    @property
    def dim(self) -> int:
        """Dimension ``d`` of the commands."""
        return int(self._low.numel())

    @property
    def generator(self) -> torch.Generator:
        """The generator all randomness comes from."""
        return self._gen

    @property
    def candidate_sampler(self) -> CandidateSampler | None:
        """The ``candidate_sampler`` it draws its commands with; None: uniformly in the box."""
        return self._sampler

    @property
    def last_sample_random(self) -> bool | None:
        """Whether the last :meth:`sample` was a random (epsilon) pick; None before any."""
        return self._last_random

    @property
    def n_samples(self) -> int:
        """Number of samples recorded by :meth:`update`."""
        return len(self._errors)

    @property
    def commands(self) -> Tensor:
        """All recorded commands ``[n_samples, d]``, by global sample id."""
        if len(self._command_list) != self._commands.shape[0]:
            self._commands = torch.stack(self._command_list) if self._command_list else self._commands
        return self._commands.clone()

    @property
    def errors(self) -> list[float]:
        """All recorded prediction errors, by global sample id."""
        return list(self._errors)

    @property
    def events(self) -> list[SplitEvent]:
        """All splits so far, oldest first."""
        return list(self._events)

    @property
    def regions(self) -> list[Region]:
        """The current regions (leaves of the tree), by increasing id."""
        return [self._snapshot(n) for n in self._nodes if n.split is None]

    @property
    def n_nodes(self) -> int:
        """Number of nodes of the tree (leaves and inner nodes)."""
        return len(self._nodes)

    def node(self, node_id: int) -> Region:
        """Snapshot of any node of the tree, leaf or inner, by id.

        Raises:
            ValueError: If ``node_id`` is not the id of a node.
        """
        if not is_int(node_id) or not 0 <= node_id < len(self._nodes):
            raise ValueError(f"node_id must be an int in [0, {len(self._nodes)}), got {node_id!r}")
        return self._snapshot(self._nodes[node_id])

    def _snapshot(self, n: _Node) -> Region:
        return Region(
            id=n.id,
            low=n.low.clone(),
            high=n.high.clone(),
            parent=n.parent,
            cuts=tuple(n.cuts),
            n_samples=len(n.samples),
            sample_ids=tuple(n.samples),
            errors=tuple(n.errors),
            learning_progress=n.lp[-1] if n.lp else 0.0,
            lp_history=tuple(n.lp),
            children=None if n.split is None else (n.split[2], n.split[3]),
        )

    def add_split_callback(self, fn: Callable[[SplitEvent], Any]) -> None:
        """Registers ``fn(event)`` to be called with every future :class:`SplitEvent`.

        Callbacks run in registration order at the end of the :meth:`update`
        that split, after its error has been recorded. They are not part of
        :meth:`state_dict`.

        Raises:
            ValueError: If ``fn`` is not callable.
        """
        if not callable(fn):
            raise ValueError(f"fn must be callable, got {type(fn).__name__}")
        self._callbacks.append(fn)

    # ---------------------------------------------------------------- lookups

    def _check_command(self, command: Tensor, name: str = "command") -> Tensor:
        if not isinstance(command, Tensor):
            raise ValueError(f"{name} must be a torch.Tensor [{self.dim}], got {type(command).__name__}")
        if command.shape != (self.dim,):
            raise ValueError(f"{name} must have shape [{self.dim}], got {tuple(command.shape)}")
        if command.dtype == torch.bool or command.is_complex():
            raise ValueError(f"{name} must be a real tensor, got dtype {command.dtype}")
        c = command.detach().to("cpu", self._low.dtype)
        if not torch.isfinite(c).all():
            raise ValueError(f"{name} must be finite, got {c.tolist()}")
        if not ((c >= self._low).all() and (c <= self._high).all()):
            raise ValueError(
                f"{name} must lie in the box [low, high] = [{self._low.tolist()}, {self._high.tolist()}], "
                f"got {c.tolist()}"
            )
        return c.clone()

    def _leaves_of(self, commands: Tensor) -> Tensor:
        """Leaf ids ``[n]`` of commands ``[n, d]`` (no validation)."""
        return _route(self._nodes, commands)

    def region_of(self, command: Tensor) -> int:
        """Id of the leaf region that contains ``command``.

        At every split on dimension ``c`` at value ``v`` a command with
        ``command[c] < v`` goes left and one with ``command[c] >= v`` right.

        Args:
            command: A command ``[d]`` inside the closed box.

        Returns:
            The leaf id.

        Raises:
            ValueError: If ``command`` is not a finite tensor ``[d]`` in the box.
        """
        c = self._check_command(command)
        return int(self._leaves_of(c.unsqueeze(0))[0])

    def regions_of(self, commands: Tensor) -> Tensor:
        """Vectorised :meth:`region_of`: leaf ids ``[n]`` (long) of commands ``[n, d]``.

        Raises:
            ValueError: If ``commands`` is not a finite tensor ``[n, d]`` in the box.
        """
        c = self._check_batch(commands, "commands")
        return self._leaves_of(c)

    def _check_batch(self, commands: object, name: str) -> Tensor:
        if not isinstance(commands, Tensor) or commands.ndim != 2 or commands.shape[1] != self.dim:
            shape = tuple(commands.shape) if isinstance(commands, Tensor) else type(commands).__name__
            raise ValueError(f"{name} must be a tensor [n, {self.dim}], got {shape}")
        if commands.dtype == torch.bool or commands.is_complex():
            raise ValueError(f"{name} must be a real tensor, got dtype {commands.dtype}")
        c = commands.detach().to("cpu", self._low.dtype)
        if not torch.isfinite(c).all():
            raise ValueError(f"{name} must be finite (no NaN or inf)")
        if not ((c >= self._low).all() and (c <= self._high).all()):
            raise ValueError(f"{name} must lie in the box [low, high]")
        return c

    def interest(self, node_id: int) -> float:
        """Score of a node as ranked by :meth:`sample`.

        The region's current learning progress (with a ``floor``, 0 where it
        is at or below the floor, see :attr:`IACOptions.floor`; with
        ``progress="relative"``, divided by the mean error it fell from, with
        ``progress="standardized"``, by the spread of the errors it is read
        from, see :attr:`IACOptions.progress`), or
        :data:`EMPTY_REGION_SCORE` (-1e5) if it holds no sample or is an inner
        node (no candidate can land in an inner node).

        Raises:
            ValueError: If ``node_id`` is not the id of a node.
        """
        n = self._nodes[self.node(node_id).id]  # validates node_id
        if n.split is not None or not n.samples:
            return EMPTY_REGION_SCORE
        return self._lp_score(n, self._floor_bar())

    def _floor_bar(self) -> float | None:
        """The progress at or below which a leaf scores 0 (:attr:`IACOptions.floor`), or None without a floor."""
        floor = self._options.floor
        if floor is None:
            return None
        return floor * sum(self._errors) / len(self._errors) if self._errors else 0.0

    def _lp_score(self, node: _Node, bar: float | None) -> float:
        """A leaf's learning progress as a greedy choice ranks it, given :meth:`_floor_bar`."""
        lp = node.lp[-1] if node.lp else 0.0
        if bar is not None and lp <= bar:
            return 0.0
        if self._options.progress in _PROGRESS_SCALE and lp != 0.0:
            scale = _region_scale(node.errors, self._options)
            return lp / scale if scale > 0.0 else lp
        return lp

    # --------------------------------------------------------------- sampling

    def _draw(self, n: int) -> Tensor:
        if self._sampler is None:
            u = torch.rand(n, self.dim, generator=self._gen, dtype=self._low.dtype)
            return self._low + (self._high - self._low) * u
        out = self._sampler(n, self._gen)
        if not isinstance(out, Tensor) or out.shape != (n, self.dim):
            shape = tuple(out.shape) if isinstance(out, Tensor) else type(out).__name__
            raise ValueError(f"candidate_sampler must return a tensor [{n}, {self.dim}], got {shape}")
        return self._check_batch(out, "candidate_sampler output").clone()

    def sample(self) -> Tensor:
        """Chooses the next command, epsilon-greedily: a random one, else :meth:`_greedy_choice`.

        The one uniform draw that decides comes first, then the random
        command or the greedy choice (IAC's: the highest learning progress;
        a rival interest model overrides :meth:`_greedy_choice`, not this).

        Returns:
            A command ``[d]`` in the box's dtype; :attr:`last_sample_random`
            tells whether it was a random pick.

        Raises:
            ValueError: If the candidate sampler returns a malformed tensor
                (or a rival's greedy choice refuses what it is given).
        """
        is_random = bool(torch.rand((), generator=self._gen).item() < self._options.epsilon)
        command = self._draw(1)[0] if is_random else self._greedy_choice()
        self._last_random = is_random
        return command

    def _greedy_choice(self) -> Tensor:
        """The command of a greedy (not random) choice: IAC's ranks the candidates by learning progress."""
        bar = self._floor_bar()
        return self._greedy_pick(lambda node: self._lp_score(node, bar))

    def _greedy_pick(self, score_of: Callable[[_Node], float]) -> Tensor:
        """Among ``n_candidates`` candidates, one of those whose leaf scores highest (see :attr:`IACOptions.pick`)."""
        cands = self._draw(self._options.n_candidates)
        leaves = self._leaves_of(cands)
        scores = torch.full((len(self._nodes),), EMPTY_REGION_SCORE, dtype=torch.float64)
        for node in self._nodes:
            if node.split is None and node.samples:
                scores[node.id] = score_of(node)
        cand_scores = scores[leaves]
        best = torch.nonzero(cand_scores == cand_scores.max()).flatten()
        if self._options.pick == "spread":
            best = self._farthest(cands, leaves, best)
        pick = torch.randint(best.numel(), (1,), generator=self._gen)
        return cands[best[pick]][0]

    def _farthest(self, cands: Tensor, leaves: Tensor, best: Tensor) -> Tensor:
        """The indices among ``best`` of the candidates farthest (box-scaled) from the samples in their own leaf."""
        span = (self._high - self._low).to(torch.float64)
        commands = self.commands.to(torch.float64)
        gap = torch.full((best.numel(),), math.inf, dtype=torch.float64)
        for leaf in leaves[best].unique().tolist():
            ids = self._nodes[leaf].samples
            if not ids:
                continue  # an empty leaf: every candidate in it is as far as can be
            mine = (leaves[best] == leaf).nonzero().flatten()
            x = (cands[best[mine]].to(torch.float64) - self._low) / span
            y = (commands[torch.tensor(ids)] - self._low) / span
            gap[mine] = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1).min(dim=1).values
        return best[gap == gap.max()]

    # --------------------------------------------------------------- updating

    def _check_outcome(self, outcome: Tensor) -> Tensor:
        if not isinstance(outcome, Tensor):
            raise ValueError(f"outcome must be a torch.Tensor [..., k], got {type(outcome).__name__}")
        if outcome.ndim == 0 or outcome.numel() == 0:
            raise ValueError(f"outcome must be a non-empty tensor [..., k], got shape {tuple(outcome.shape)}")
        if outcome.dtype == torch.bool or outcome.is_complex():
            raise ValueError(f"outcome must be a real tensor, got dtype {outcome.dtype}")
        k = outcome.shape[-1]
        if self._outcome_dim is not None and k != self._outcome_dim:
            raise ValueError(
                f"outcome must have last dimension k={self._outcome_dim} like the earlier samples, got {k}"
            )
        rows = outcome.detach().to("cpu", torch.float64).reshape(-1, k).clone()
        if not torch.isfinite(rows).all():
            raise ValueError("outcome must be finite (no NaN or inf)")
        return rows

    @staticmethod
    def _check_error(error: float | Tensor) -> float:
        if isinstance(error, Tensor):
            if error.numel() != 1:
                raise ValueError(f"error must be a scalar, got a tensor of shape {tuple(error.shape)}")
            if error.dtype == torch.bool or error.is_complex():
                raise ValueError(f"error must be a real number, got a tensor of dtype {error.dtype}")
            value = float(error.detach().reshape(()).item())
        elif is_real(error):
            value = float(error)
        else:
            raise ValueError(f"error must be a finite number >= 0 or a one-element tensor, got {error!r}")
        if not math.isfinite(value):
            raise ValueError(f"error must be finite, got {value}")
        if value < 0:
            raise ValueError(f"error must be >= 0 (a prediction error), got {value}")
        return value

    def update(self, command: Tensor, outcome: Tensor, error: float | Tensor) -> int:
        """Records one executed command with its sensory outcome and error.

        The sample is added to the leaf containing ``command``; if that leaf
        then holds more than ``kappa`` samples it is split (criterion Γ, see
        the class docstring); the error is appended to the leaf that holds the
        sample after the split and its learning progress recomputed; finally
        the split callbacks are called.

        Args:
            command: The executed command ``[d]``, inside the closed box.
            outcome: Its sensory outcome ``[..., k]`` (e.g. ``[T, k]`` rows
                ``[e_t, p_t]``); all rows enter the split variances. ``k`` must
                be the same for every sample.
            error: The scalar prediction error of the region's machine on it.

        Returns:
            The id of the leaf region that holds the sample.

        Raises:
            ValueError: On a malformed ``command``, ``outcome`` or ``error``.
        """
        c = self._check_command(command)
        rows = self._check_outcome(outcome)
        err = self._check_error(error)
        sid = len(self._errors)
        self._command_list.append(c)
        self._outcomes.append(rows)
        self._errors.append(err)
        self._outcome_dim = rows.shape[1]
        leaf = int(self._leaves_of(c.unsqueeze(0))[0])
        self._nodes[leaf].samples.append(sid)
        new_events: list[SplitEvent] = []
        pending = [leaf]
        while pending:
            nid = pending.pop()
            if len(self._nodes[nid].samples) > self._options.kappa:
                event = self._split(nid)
                if event is not None:
                    new_events.append(event)
                    pending.extend([event.left, event.right])
        holder = self._nodes[int(self._leaves_of(c.unsqueeze(0))[0])]
        holder.errors.append(err)
        holder.lp.append(_region_progress(holder.errors, self._options))
        self._events.extend(new_events)
        for event in new_events:
            for fn in self._callbacks:
                fn(event)
        return holder.id

    def _best_cut(self, sample_ids: list[int]) -> tuple[int, int, Tensor] | None:
        """Vectorised search of criterion Γ over a node's samples.

        Returns:
            ``(dim, position, sorted_values)`` of the best cut (between sorted
            positions ``position`` and ``position + 1`` of dimension ``dim``),
            or None if the commands are all equal.
        """
        n = len(sample_ids)
        x = torch.stack([self._command_list[i] for i in sample_ids])  # [n, d]
        if self._options.split == "errors":
            outs = [torch.tensor([[self._errors[i]]], dtype=torch.float64) for i in sample_ids]
        else:
            outs = [self._outcomes[i] for i in sample_ids]
        # Centre the rows on the node's mean to keep the sums of squares well
        # conditioned; variances do not depend on the centre.
        mu = torch.cat(outs).mean(0)
        cnt = torch.tensor([o.shape[0] for o in outs], dtype=torch.float64)  # rows per sample [n]
        s = torch.stack([(o - mu).sum(0) for o in outs])  # [n, k]
        q = torch.stack([((o - mu) ** 2).sum() for o in outs])  # [n]
        order = torch.argsort(x, dim=0, stable=True)  # [n, d]
        xs = torch.gather(x, 0, order)
        c1 = cnt[order].cumsum(0)[:-1]  # [n-1, d]
        s1 = s[order].cumsum(0)[:-1]  # [n-1, d, k]
        q1 = q[order].cumsum(0)[:-1]  # [n-1, d]
        c2, s2, q2 = cnt.sum() - c1, s.sum(0) - s1, q.sum() - q1
        var1 = (q1 / c1 - (s1**2).sum(-1) / c1**2).clamp_min(0.0)
        var2 = (q2 / c2 - (s2**2).sum(-1) / c2**2).clamp_min(0.0)
        n1 = torch.arange(1, n, dtype=torch.float64).unsqueeze(1)
        cost = n1 * var1 + (n - n1) * var2  # [n-1, d]
        valid = xs[1:] > xs[:-1]
        if not valid.any():
            return None
        cost = torch.where(valid, cost, torch.full_like(cost, math.inf))
        flat = int(torch.argmin(cost.T.reshape(-1)))  # first minimum: lowest dim, then value
        dim, pos = divmod(flat, n - 1)
        return dim, pos, xs[:, dim]

    def _split(self, nid: int) -> SplitEvent | None:
        node = self._nodes[nid]
        found = self._best_cut(node.samples)
        if found is None:
            return None
        dim, pos, xs = found
        a, b = xs[pos], xs[pos + 1]
        v = (a + b) / 2
        if not bool(v > a):  # adjacent floats: the midpoint rounded onto a
            v = b
        value = float(v)
        x = torch.stack([self._command_list[i][dim] for i in node.samples])
        goes_left = (x < v).tolist()
        left_idx = tuple(i for i, g in enumerate(goes_left) if g)
        right_idx = tuple(i for i, g in enumerate(goes_left) if not g)
        lid, rid = len(self._nodes), len(self._nodes) + 1
        lhigh = node.high.clone()
        lhigh[dim] = v
        rlow = node.low.clone()
        rlow[dim] = v
        left = _Node(lid, nid, node.low.clone(), lhigh, [*node.cuts, (dim, value, "left")],
                     list(node.errors), list(node.lp))
        right = _Node(rid, nid, rlow, node.high.clone(), [*node.cuts, (dim, value, "right")],
                      list(node.errors), list(node.lp))
        left.samples = [node.samples[i] for i in left_idx]
        right.samples = [node.samples[i] for i in right_idx]
        node.split = (dim, value, lid, rid)
        self._nodes.extend([left, right])
        if self._options.histories == "own":
            self._own_histories(lid, rid)
        return SplitEvent(nid, lid, rid, dim, value, left_idx, right_idx)

    def _own_histories(self, *ids: int) -> None:
        """Rebuild the error and learning-progress histories of regions ``ids`` from their own samples.

        :meth:`update` records the triggering sample's error after the split,
        so it is left out here.
        """
        current = len(self._errors) - 1
        for cid in ids:
            node = self._nodes[cid]
            node.errors = [self._errors[i] for i in node.samples if i != current]
            node.lp = [_region_progress(node.errors[: k + 1], self._options) for k in range(len(node.errors))]

    # ------------------------------------------------------------ persistence

    def state_dict(self) -> dict[str, Any]:
        """The whole state: options, box, tree, samples, histories, events, generator.

        The dict holds only tensors and plain Python values, so it survives
        ``torch.save`` / ``torch.load(weights_only=True)``. Split callbacks and
        the candidate sampler are not included.
        """
        return {
            "version": _STATE_VERSION,
            "options": asdict(self._options),
            "low": self._low.clone(),
            "high": self._high.clone(),
            "generator_state": self._gen.get_state(),
            "commands": self.commands,
            "outcomes": [o.clone() for o in self._outcomes],
            "errors": list(self._errors),
            "outcome_dim": self._outcome_dim,
            "nodes": [n.to_state() for n in self._nodes],
            "events": [
                {**asdict(e), "left_indices": list(e.left_indices), "right_indices": list(e.right_indices)}
                for e in self._events
            ],
            "last_sample_random": self._last_random,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores a :meth:`state_dict`; the IAC then continues exactly as the original.

        Options (kappa and the windows among them), the box and the generator
        state are adopted from ``state``: an IAC restored from another's state
        *becomes* that IAC (the generator object is kept and its state set). A
        state over a command box of another dimension is refused: the command
        space, the candidate sampler and the callbacks of this instance, which
        stay, are of its own dimension.

        The whole state is checked before anything changes (types, shapes,
        finite values, commands inside the box, a consistent region tree whose
        leaves partition the samples, events that match the tree's splits): a
        malformed one raises ``ValueError`` and leaves the IAC as it was.

        Raises:
            ValueError: If ``state`` is not a consistent state dict of this
                class; the message names the entry.
        """
        self._apply_state(self._parse_state(state))

    def _parse_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Validates ``state`` into new objects (nothing of ``self`` changes); see :meth:`load_state_dict`."""
        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            raise ValueError(f"state must be a dict from IAC.state_dict() (version {_STATE_VERSION})")
        kind = state.get("kind", "iac")  # rival models (curio.intrinsic._interest) tag their states
        if kind != getattr(type(self), "_KIND", "iac"):
            raise ValueError(f"state must be a state dict of {type(self).__name__}, got one of kind {kind!r}")
        try:
            raw_options = state["options"]
            if not isinstance(raw_options, dict):
                raise ValueError(f"state's options must be a dict of IACOptions fields, got {type(raw_options).__name__}")
            try:
                options = IACOptions(**raw_options)
            except ValueError as exc:
                raise ValueError(f"state's options are invalid: {exc}") from None
            try:
                low, high = self._check_box(state["low"], state["high"])
            except ValueError as exc:
                raise ValueError(f"state's box is invalid: {exc}") from None
            raw_commands, raw_outcomes, raw_errors = state["commands"], state["outcomes"], state["errors"]
            raw_nodes, raw_events = state["nodes"], state["events"]
            od, lr = state["outcome_dim"], state["last_sample_random"]
            gen_state = state["generator_state"]
            probe = torch.Generator()
            probe.set_state(gen_state)
        except (KeyError, TypeError, AttributeError, RuntimeError, IndexError) as exc:
            raise ValueError(f"state is missing or has malformed entries: {exc}") from None
        d = low.numel()
        if d != self.dim:
            raise ValueError(f"state is of an IAC over a {d}-dimensional command box, this one's is {self.dim}-dimensional")
        # ---- samples: commands, outcomes, errors
        if not isinstance(raw_errors, (list, tuple)):
            raise ValueError(f"state's errors must be a list of numbers, got {type(raw_errors).__name__}")
        if not isinstance(raw_outcomes, (list, tuple)):
            raise ValueError(f"state's outcomes must be a list of tensors, got {type(raw_outcomes).__name__}")
        if (not isinstance(raw_commands, Tensor) or raw_commands.ndim != 2 or raw_commands.dtype == torch.bool
                or raw_commands.is_complex()):
            got = (f"{raw_commands.dtype} tensor of shape {tuple(raw_commands.shape)}" if isinstance(raw_commands, Tensor)
                   else type(raw_commands).__name__)
            raise ValueError(f"state's commands must be a real tensor [n, {d}], got {got}")
        commands = raw_commands.detach().to("cpu", low.dtype)
        if commands.shape != (len(raw_errors), d) or len(raw_outcomes) != len(raw_errors):
            raise ValueError("state has inconsistent numbers of commands, outcomes and errors")
        n = len(raw_errors)
        for i, e in enumerate(raw_errors):
            if not is_real(e) or not math.isfinite(e) or e < 0:
                raise ValueError(f"state holds non-finite commands or errors, or negative errors: errors[{i}] = {e!r}")
        errors = [float(e) for e in raw_errors]
        if not torch.isfinite(commands).all():
            raise ValueError("state holds non-finite commands or errors, or negative errors: commands are not finite")
        outside = ((commands < low) | (commands > high)).any(1).nonzero().flatten().tolist()
        if outside:
            raise ValueError(
                f"state's commands[{outside[0]}] = {commands[outside[0]].tolist()} lies outside the box "
                f"[low, high] = [{low.tolist()}, {high.tolist()}]"
            )
        if (n == 0 and od is not None) or (n > 0 and not is_int(od)):
            raise ValueError(f"state's outcome_dim must be None before any sample, else the int k of the outcomes, got {od!r}")
        outcomes = []
        for i, o in enumerate(raw_outcomes):
            if (not isinstance(o, Tensor) or o.ndim != 2 or o.numel() == 0 or o.dtype == torch.bool
                    or o.is_complex()):
                got = f"{o.dtype} tensor of shape {tuple(o.shape)}" if isinstance(o, Tensor) else type(o).__name__
                raise ValueError(f"state's outcomes[{i}] must be a non-empty real tensor [rows, k], got {got}")
            o = o.detach().to("cpu", torch.float64).clone()
            if not torch.isfinite(o).all():
                raise ValueError(f"state's outcomes[{i}] must be finite (no NaN or inf)")
            if o.shape[1] != od:
                raise ValueError(f"state's outcomes[{i}] has k={o.shape[1]} columns, but its outcome_dim is {od!r}")
            outcomes.append(o)
        if lr is not None and not isinstance(lr, bool):
            raise ValueError(f"state's last_sample_random must be None or a bool, got {lr!r}")
        # ---- the region tree
        if not isinstance(raw_nodes, (list, tuple)) or not raw_nodes:
            raise ValueError("state has a malformed region tree (ids, splits or sample ids out of range): "
                             "nodes must be a non-empty list")
        nodes = [_node_from_state(i, s, n, low) for i, s in enumerate(raw_nodes)]
        _check_tree(nodes, low, high, commands, options.kappa)
        # ---- split events: one per split, in the order of the splits
        if not isinstance(raw_events, (list, tuple)):
            raise ValueError(f"state's events must be a list, got {type(raw_events).__name__}")
        events = [_event_from_state(k, e, nodes) for k, e in enumerate(raw_events)]
        n_splits = sum(node.split is not None for node in nodes)
        if len(events) != n_splits:
            raise ValueError(f"state's events must hold one event per split of its tree ({n_splits}), got {len(events)}")
        return {"options": options, "low": low, "high": high, "gen_state": gen_state, "nodes": nodes,
                "commands": commands, "outcomes": outcomes, "errors": errors,
                "outcome_dim": None if od is None else int(od), "events": events, "last_random": lr}

    def _apply_state(self, parsed: dict[str, Any]) -> None:
        """Sets the state validated by :meth:`_parse_state` (nothing here can fail)."""
        self._gen.set_state(parsed["gen_state"])
        self._options = parsed["options"]
        self._low, self._high = parsed["low"], parsed["high"]
        self._nodes = parsed["nodes"]
        commands = parsed["commands"]
        self._command_list = [c.clone() for c in commands]
        self._commands = commands.clone()
        self._outcomes = parsed["outcomes"]
        self._errors = parsed["errors"]
        self._outcome_dim = parsed["outcome_dim"]
        self._events = parsed["events"]
        self._last_random = parsed["last_random"]

    def __repr__(self) -> str:
        o = self._options
        shown = "".join(f", {name}={getattr(o, name)!r}" for name in _REPR_OPTIONS if getattr(o, name) != _DEFAULTS[name])
        return (
            f"IAC(dim={self.dim}, kappa={o.kappa}, tau={o.tau}, theta={o.theta}, epsilon={o.epsilon}, "
            f"n_candidates={o.n_candidates}{shown}, n_samples={self.n_samples}, n_regions={len(self.regions)})"
        )
