"""A goal-directed planner over any command space: random shooting and the cross-entropy method.

:class:`GoalPlanner` is a TensorDict module (a policy a
``torchrl.collectors.Collector`` can run): it reads a goal at ``goal_key``
(any batch of goals), scores candidate commands by ``cost(outcome_model(commands), goal)``
and writes the best command, the environment's action for it and its
predicted cost. Every round's candidates of every goal are scored in one
batched call of the outcome model (a single world model, a stack, or a
region ensemble behind it). Random shooting is one round of
``population`` commands drawn by the command space's sampler; the
cross-entropy method (CEM) then refits a Gaussian to each goal's elite
commands and draws the next rounds from it, clipped to the space's box.

A ``Collector`` calls its policy at every step: on the push, whose command is
read at the first step of an episode and held, only that first plan acts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from curio._checks import is_int, is_real
from curio.planning._seeds import stream_generator

__all__ = ["PlannerOptions", "GoalPlanner", "PlanResult"]

NestedKey = str | tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class PlannerOptions:
    """How :class:`GoalPlanner` searches.

    Attributes:
        method: ``"cem"`` (the cross-entropy method) or ``"random"`` (random
            shooting: one round, the best of ``population`` random commands).
        population: candidate commands per goal and round.
        iterations: rounds of CEM (random shooting has one).
        elite_fraction: share of a round's candidates the next round's Gaussian is fitted to.
        min_std: floor of the Gaussian's standard deviation, as a share of the box's width per dimension.
        seed: the planner's seed (its candidates come from a stream of it).
    """

    method: Literal["cem", "random"] = "cem"
    population: int = 250
    iterations: int = 4
    elite_fraction: float = 0.1
    min_std: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in ("cem", "random"):
            raise ValueError(f"method must be 'cem' or 'random', got {self.method!r}")
        for name in ("population", "iterations"):
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not is_real(self.elite_fraction) or not 0 < self.elite_fraction <= 1:
            raise ValueError(f"elite_fraction must lie in (0, 1], got {self.elite_fraction!r}")
        if not is_real(self.min_std) or not 0 <= self.min_std:
            raise ValueError(f"min_std must be a number >= 0, got {self.min_std!r}")
        if not is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")

    @property
    def rounds(self) -> int:
        """Rounds of candidates: ``iterations`` for CEM, one for random shooting."""
        return self.iterations if self.method == "cem" else 1

    @property
    def candidates(self) -> int:
        """Candidates scored per goal in all."""
        return self.population * self.rounds


@dataclasses.dataclass
class PlanResult:
    """What :meth:`GoalPlanner.plan` found for goals ``[B, G]``.

    Attributes:
        command: the best command of each goal ``[B, dim]``.
        cost: its predicted cost ``[B]``.
        outcome: its predicted outcome ``[B, ...]``.
    """

    command: Tensor
    cost: Tensor
    outcome: Tensor


class GoalPlanner(TensorDictModuleBase):
    """Chooses, for each goal, the command whose predicted outcome costs least.

    Args:
        outcome_model: commands ``[K, dim]`` to predicted outcomes ``[K, ...]``
            in one call (for the push: :class:`curio.planning.PushOutcomeModel`).
        space: the command space (a :class:`curio.intrinsic.CommandSpace`:
            ``low``/``high``, ``sampler`` and ``action``).
        cost: ``cost(outcomes [B, K, ...], goals [B, G]) -> [B, K]`` (for the push: :class:`curio.planning.GoalCost`).
        options: the search (:class:`PlannerOptions`).
        goal_key: where the goal ``[..., G]`` is read.
        command_key: where the chosen command ``[..., dim]`` is written.
        action_key: where the environment's action for it is written (None: not written).
        cost_key: where its predicted cost ``[..., 1]`` is written (None: not written).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from curio.intrinsic import BoxCommandSpace
        >>> space = BoxCommandSpace([-1.0, -1.0], [1.0, 1.0])
        >>> def outcome(c):  # a known model: the outcome is twice the command
        ...     return 2 * c
        >>> def cost(y, g):
        ...     return (y - g.unsqueeze(-2)).pow(2).sum(-1)
        >>> planner = GoalPlanner(outcome, space, cost, PlannerOptions(population=200, iterations=5))
        >>> td = planner(TensorDict({"goal": torch.tensor([[1.0, -0.5]])}, batch_size=[1]))
        >>> [round(v, 2) for v in td["command"][0].tolist()], td["action"].dtype
        ([0.5, -0.25], torch.float32)
    """

    def __init__(
        self,
        outcome_model: Callable[[Tensor], Tensor],
        space: Any,
        cost: Callable[[Tensor, Tensor], Tensor],
        options: PlannerOptions | None = None,
        *,
        goal_key: NestedKey = "goal",
        command_key: NestedKey = "command",
        action_key: NestedKey | None = "action",
        cost_key: NestedKey | None = "planned_cost",
    ) -> None:
        super().__init__()
        if not callable(outcome_model) or not callable(cost):
            raise ValueError("outcome_model and cost must be callables")
        for name in ("low", "high", "sampler", "action"):
            if not hasattr(space, name):
                raise ValueError(f"space must be a command space with low, high, sampler and action; it has no {name!r}")
        options = options if options is not None else PlannerOptions()
        if not isinstance(options, PlannerOptions):
            raise ValueError(f"options must be a PlannerOptions, got {type(options).__name__}")
        self.outcome_model, self.space, self.cost, self.options = outcome_model, space, cost, options
        self.goal_key, self.command_key, self.action_key, self.cost_key = goal_key, command_key, action_key, cost_key
        self.in_keys = [goal_key]
        self.out_keys = [k for k in (command_key, action_key, cost_key) if k is not None]
        self._generator = stream_generator(options.seed, "planner candidates")

    def reset_generator(self, seed: int | None = None) -> None:
        """Restart the candidates' stream (of ``seed``, default the options' seed)."""
        self._generator = stream_generator(self.options.seed if seed is None else seed, "planner candidates")

    def _score(self, commands: Tensor, goals: Tensor) -> tuple[Tensor, Tensor]:
        """Costs ``[B, K]`` and outcomes ``[B, K, ...]`` of candidates ``[B, K, dim]``: one call of the outcome model."""
        B, K, dim = commands.shape
        outcomes = self.outcome_model(commands.reshape(B * K, dim))
        outcomes = outcomes.reshape(B, K, *outcomes.shape[1:])
        return self.cost(outcomes, goals), outcomes

    @torch.no_grad()
    def plan(self, goals: Tensor) -> PlanResult:
        """The best command of each goal ``[B, G]`` (a goal ``[G]`` is a batch of one)."""
        goals = torch.as_tensor(goals)
        if goals.ndim == 1:
            goals = goals[None]
        if goals.ndim != 2 or not len(goals):
            raise ValueError(f"goals must be [G] or [B, G] with B >= 1, got shape {tuple(goals.shape)}")
        opts, B = self.options, len(goals)
        low, high = self.space.low.to(torch.float64), self.space.high.to(torch.float64)
        n_elite = max(1, round(opts.elite_fraction * opts.population))
        floor = opts.min_std * (high - low)
        best_cost = torch.full((B,), float("inf"), dtype=torch.float64)
        best_cmd: Tensor | None = None
        best_out: Tensor | None = None
        mean = std = None
        for r in range(opts.rounds):
            if r == 0:
                cands = self.space.sampler(B * opts.population, self._generator).to(torch.float64)
                cands = cands.reshape(B, opts.population, -1)
            else:
                noise = torch.randn(B, opts.population, len(low), generator=self._generator, dtype=torch.float64)
                cands = torch.minimum(torch.maximum(mean[:, None] + std[:, None] * noise, low), high)
            costs, outcomes = self._score(cands, goals)
            costs = torch.nan_to_num(costs.to(torch.float64), nan=float("inf"))
            k = costs.argmin(1)
            rows = torch.arange(B)
            better = costs[rows, k] < best_cost
            if best_cmd is None:
                best_cmd, best_out = cands[rows, k].clone(), outcomes[rows, k].clone()
                best_cost = costs[rows, k].clone()
            else:
                best_cmd[better], best_out[better] = cands[rows, k][better], outcomes[rows, k][better]
                best_cost = torch.where(better, costs[rows, k], best_cost)
            elite = cands.gather(1, costs.topk(n_elite, 1, largest=False).indices[..., None].expand(-1, -1, cands.shape[-1]))
            mean, std = elite.mean(1), torch.maximum(elite.std(1, correction=0), floor)
        return PlanResult(best_cmd, best_cost, best_out)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        goals = tensordict.get(self.goal_key, None)
        if goals is None:
            raise KeyError(f"GoalPlanner: the tensordict has no goal at {self.goal_key!r}")
        lead = goals.shape[:-1]
        result = self.plan(goals.reshape(-1, goals.shape[-1]))
        command = result.command.reshape(*lead, -1)
        tensordict.set(self.command_key, command.to(goals.dtype))
        if self.action_key is not None:
            actions = torch.stack([self.space.action(c) for c in result.command])
            tensordict.set(self.action_key, actions.reshape(*lead, *actions.shape[1:]))
        if self.cost_key is not None:
            tensordict.set(self.cost_key, result.cost.reshape(*lead, 1).to(goals.dtype))
        return tensordict
