"""The active loop of the paper's section 6: IAC over commands, region models, replay buffers.

:class:`RegionLearner` owns an :class:`~curio.intrinsic.IAC` interest model
over a command space (any :class:`CommandSpace`; the push's is
:class:`curio.envs.PushCommandSpace`), one world model, one optimiser and one
torchrl replay buffer per leaf region. :class:`CuriosityPolicy`
is the TensorDict policy a ``torchrl.collectors.Collector`` runs: at each
episode start it asks the learner for the next command and holds it. Each
finished push goes back through :meth:`RegionLearner.observe`, which puts it in
its region's buffer, updates that region's model (forward and backward passes
on replayed pushes, the new one always included), records the prediction error
with the interest model, and on a split gives both children a copy of the
parent's model and optimiser and divides the parent's buffer by the cut.
:class:`RegionEnsemble` routes each sequence to its region's model.

Algorithm 2 of Roa & Kruijff, "Offline and active gradient-based learning
strategies in a pushing scenario", after Oudeyer et al., "Intrinsic Motivation
Systems for Autonomous Mental Development" (2007).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import numbers
from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.data import LazyTensorStorage, ReplayBuffer

from curio._checks import is_int, is_real
from curio.intrinsic._iac import IAC, SplitEvent, windows_from_kappa
from curio.intrinsic._parts import Chooser, RegionTree
from curio.world_models import LSTMWorldModel, TrainConfig, make_optimizer, open_loop_forecast, pose_errors
from curio.world_models import sequence_errors as _sequence_errors
from curio.world_models import fit, train_on_batches, train_on_sequences

__all__ = ["CommandSpace", "BoxCommandSpace", "LearnerOptions", "RegionLearner", "CuriosityPolicy", "RegionEnsemble"]

NestedKey = str | tuple[str, ...]
MOTOR_KEY = ("next", "motor_command")  # the push's keys: the learner's defaults
OUTCOME_KEYS = (("next", "effector_pose"), ("next", "polyflap_pose"))
TARGET_KEY = ("next", "polyflap_pose")


@runtime_checkable
class WorldModel(Protocol):
    """What :class:`RegionLearner` needs of a region's world model, beyond being a ``torch.nn.Module``.

    The module's ``parameters()`` are what each region's optimiser updates and
    its ``state_dict()`` / ``load_state_dict()`` what the learner's state holds.
    Beyond those:

    * ``in_keys``: the entries it reads of a push ``[N, T]`` (the learner
      refuses pushes that lack one); ``out_keys[0]``: where its TensorDict
      forward writes its prediction of the target's *next* value at each step
      (``[N, T, k]``, read by :class:`RegionEnsemble`).
    * ``clone()``: an independent deep copy (a split gives each child one).
    * ``loss(batch)``: a differentiable scalar on pushes ``[N, T]``; one
      update of a region's model is one optimiser step on it.
    * ``sequence_errors(batch)``: one error per push ``[N]`` (>= 0), the
      prediction error the chooser and the partition are told.

    :class:`~curio.world_models.LSTMWorldModel` is trained and scored by
    :func:`~curio.world_models.train_on_sequences` and
    :func:`~curio.world_models.sequence_errors` instead, and is the only model
    :meth:`RegionLearner.consolidate` trains. ``examples/curiosity_gru.py``
    runs the loop with a GRU.
    """

    in_keys: list
    out_keys: list

    def clone(self) -> WorldModel:
        """A deep copy."""
        ...

    def loss(self, batch: TensorDictBase) -> Tensor:
        """A differentiable scalar on pushes ``[N, T]``."""
        ...

    def sequence_errors(self, batch: TensorDictBase) -> Tensor:
        """One error per push ``[N]``."""
        ...


def _check_world_model(model: Any) -> None:
    """Refuses a model that is neither an :class:`~curio.world_models.LSTMWorldModel` nor a :class:`WorldModel` module."""
    if isinstance(model, LSTMWorldModel):
        model.features.check_fitted()
    elif not (isinstance(model, torch.nn.Module) and isinstance(model, WorldModel)):
        raise ValueError("model must be an LSTMWorldModel or a torch.nn.Module with in_keys, out_keys, clone(), "
                         f"loss(batch) and sequence_errors(batch) (curio.intrinsic.WorldModel), got {type(model).__name__}")


def _model_update(model: Any, optimizer: torch.optim.Optimizer, batch: TensorDictBase, grad_clip: float | None) -> None:
    """One update of a region's model on pushes ``[N, T]``."""
    if isinstance(model, LSTMWorldModel):
        train_on_sequences(model, optimizer, batch, grad_clip=grad_clip)
        return
    optimizer.zero_grad()
    model.loss(batch).backward()
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    optimizer.step()


def _model_errors(model: Any, batch: TensorDictBase) -> Tensor:
    """The per-push errors ``[N]`` of a region's model on pushes ``[N, T]``."""
    if isinstance(model, LSTMWorldModel):
        return _sequence_errors(model, batch)
    with torch.no_grad():
        return model.sequence_errors(batch).detach()


@runtime_checkable
class CommandSpace(Protocol):
    """What the active loop needs of a command space: a box, a sampler and two maps.

    IAC partitions the box ``[low, high]`` of command vectors ``c`` (``[dim]``,
    float64). :class:`RegionLearner` draws candidates with :meth:`sampler`,
    turns the chosen command into the environment's action with :meth:`action`,
    reads the command a finished episode was made with from what the
    environment recorded at the learner's ``command_key``
    (:meth:`from_recorded`), and logs :meth:`describe` in its history. The
    push's space is :class:`curio.envs.PushCommandSpace`; any object with these
    members will do (see ``examples/curiosity_other_env.py``).
    """

    low: Tensor
    high: Tensor

    @property
    def dim(self) -> int:
        """Size of a command vector."""
        ...

    def sampler(self, n: int, generator: torch.Generator) -> Tensor:
        """``n`` random commands ``[n, dim]`` drawn with ``generator``."""
        ...

    def action(self, command: Tensor) -> Tensor:
        """The environment's action for a command vector (held for the episode)."""
        ...

    def from_recorded(self, value: Tensor) -> Tensor:
        """Command vectors ``[..., dim]`` from what the environment records at the command key."""
        ...

    def describe(self, command: Tensor) -> dict[str, Any]:
        """A few plain values naming the command, for the learner's history."""
        ...


class BoxCommandSpace:
    """A :class:`CommandSpace` whose commands are the environment's actions: a box of continuous actions.

    Commands are drawn uniformly in ``[low, high]``; the action of a command is
    the command itself (as ``dtype``), and an environment records it as it is.

    Args:
        low: the box's lower corner ``[d]``.
        high: its upper corner ``[d]`` (above ``low`` in every dimension).
        dtype: the dtype of the actions (the environment's action spec).

    Examples:
        >>> space = BoxCommandSpace([-1.0, 0.0], [1.0, 2.0])
        >>> c = space.sampler(3, torch.Generator().manual_seed(0))
        >>> c.shape, bool(((c >= space.low) & (c <= space.high)).all())
        (torch.Size([3, 2]), True)
        >>> space.action(c[0]).dtype, space.describe(torch.tensor([0.5, 1.0]))
        (torch.float32, {'command': [0.5, 1.0]})
    """

    def __init__(self, low: Sequence[float] | Tensor, high: Sequence[float] | Tensor, dtype: torch.dtype = torch.float32) -> None:
        low = torch.as_tensor(low, dtype=torch.float64)
        high = torch.as_tensor(high, dtype=torch.float64)
        if low.ndim != 1 or low.shape != high.shape or not len(low):
            raise ValueError(f"low and high must be 1-D of the same length, got shapes {tuple(low.shape)} and {tuple(high.shape)}")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (low < high).all()):
            raise ValueError(f"low and high must be finite with low < high, got low={low.tolist()}, high={high.tolist()}")
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating-point torch.dtype, got {dtype!r}")
        self.low, self.high, self.dtype = low, high, dtype

    @property
    def dim(self) -> int:
        return len(self.low)

    def sampler(self, n: int, generator: torch.Generator) -> Tensor:
        """``n`` commands drawn uniformly in the box."""
        return self.low + (self.high - self.low) * torch.rand(n, self.dim, generator=generator, dtype=torch.float64)

    def action(self, command: Tensor) -> Tensor:
        """The command as the environment's action."""
        return torch.as_tensor(command).to(self.dtype)

    def from_recorded(self, value: Tensor) -> Tensor:
        """The command vectors of recorded actions ``[..., d]``."""
        value = torch.as_tensor(value, dtype=torch.float64)
        if value.shape[-1:] != (self.dim,):
            raise ValueError(f"recorded command must have last dim {self.dim}, got shape {tuple(value.shape)}")
        return value

    def describe(self, command: Tensor) -> dict[str, Any]:
        """``{"command": [floats]}``."""
        return {"command": [round(float(v), 6) for v in command]}


@dataclasses.dataclass(frozen=True)
class LearnerOptions:
    """How the active loop learns.

    Attributes:
        kappa: a region splits once it holds more than kappa pushes (the
            original: number of sequences / 18, at least 4: 17 for 300 pushes).
        tau: learning-progress delay window (None: the original's 0.375 kappa).
        theta: learning-progress smoothing window (None: the original's 0.625 kappa).
        epsilon: probability of a uniformly random command (the paper's 0.3).
        n_candidates: random candidates ranked by their region's learning progress.
        split: partition the command space (False: one region, one model).
        updates_per_push: gradient updates of the region's model per push.
        batch_size: pushes per update: the new push plus pushes replayed from
            the region's buffer (1: the new push alone, as the paper).
        error_timing: record the region model's error on the new push
            ``"before"`` its update (the paper's Algorithm 2 and text; an
            unbiased, held-out estimate: the push is new to the model) or
            ``"after"`` it (the authors' code, which trains 100 passes and keeps
            the last error; biased low, as the model has just fitted the push).
        buffer_capacity: pushes each region's replay buffer can hold. A region keeps every push it
            gets until it splits: a push to a region whose buffer is full is refused (ValueError).
        replay_prior: also replay the learner's prior pushes (e.g. D_0) that
            lie in the region when updating its model, so that region models
            specialise on all the data of their region and do not forget it.
        consolidate_epochs: epochs of :meth:`RegionLearner.consolidate` (0: no
            consolidation): each leaf's model trained on all the pushes of its
            region (its buffer, plus its prior pushes with ``replay_prior``).
        consolidate_lr: learning rate of the consolidation (None: the region
            models' learning rate).
        consolidate_lr_decay: the consolidation's learning rate is multiplied
            by this after every epoch (None: the region models' ``lr_decay``).
        consolidate_holdout: share of a region's pushes held out to pick the
            consolidation's best epoch (0: the epoch with the lowest error on
            all the region's pushes).
        consolidate_min_pushes: a region with fewer pushes than this keeps its
            model as the loop left it (1: every region is consolidated). Many
            epochs on a handful of pushes overfit them and raise the held-out
            error of their part of the command space.
    """

    kappa: int = 17
    tau: int | None = None
    theta: int | None = None
    epsilon: float = 0.3
    n_candidates: int = 1000
    split: bool = True
    updates_per_push: int = 4
    batch_size: int = 8
    error_timing: Literal["before", "after"] = "before"
    buffer_capacity: int = 4096
    replay_prior: bool = True
    consolidate_epochs: int = 0
    consolidate_lr: float | None = None
    consolidate_lr_decay: float | None = None
    consolidate_holdout: float = 0.0
    consolidate_min_pushes: int = 1

    def __post_init__(self) -> None:
        for name in ("kappa", "updates_per_push", "batch_size", "n_candidates", "buffer_capacity", "consolidate_min_pushes"):
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"LearnerOptions.{name} must be a positive int, got {v!r}")
        if self.kappa < 2:
            raise ValueError(f"LearnerOptions.kappa must be >= 2, got {self.kappa!r}")
        for name in ("tau", "theta"):
            v = getattr(self, name)
            if v is not None and (not is_int(v) or v < 1):
                raise ValueError(f"LearnerOptions.{name} must be None (sized from kappa) or a positive int, got {v!r}")
        for name in ("split", "replay_prior"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"LearnerOptions.{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("epsilon", "consolidate_holdout"):
            if not is_real(getattr(self, name)):
                raise ValueError(f"LearnerOptions.{name} must be a real number, got {getattr(self, name)!r}")
        for name in ("consolidate_lr", "consolidate_lr_decay"):
            v = getattr(self, name)
            if v is not None and not is_real(v):
                raise ValueError(f"LearnerOptions.{name} must be None or a real number, got {v!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"LearnerOptions.epsilon must lie in [0, 1], got {self.epsilon!r}")
        if not is_int(self.consolidate_epochs) or self.consolidate_epochs < 0:
            raise ValueError(f"LearnerOptions.consolidate_epochs must be an int >= 0, got {self.consolidate_epochs!r}")
        if self.consolidate_lr is not None and not (math.isfinite(self.consolidate_lr) and self.consolidate_lr > 0):
            raise ValueError(f"LearnerOptions.consolidate_lr must be None or a finite number > 0, got {self.consolidate_lr!r}")
        if self.consolidate_lr_decay is not None and not 0.0 < self.consolidate_lr_decay <= 1.0:
            raise ValueError(f"LearnerOptions.consolidate_lr_decay must be None or lie in (0, 1], got {self.consolidate_lr_decay!r}")
        if not 0.0 <= self.consolidate_holdout < 1.0:
            raise ValueError(f"LearnerOptions.consolidate_holdout must lie in [0, 1), got {self.consolidate_holdout!r}")
        if self.error_timing not in ("before", "after"):
            raise ValueError(f"LearnerOptions.error_timing must be 'before' or 'after', got {self.error_timing!r}")

    def windows(self) -> tuple[int, int]:
        """(tau, theta), sized from kappa where not given."""
        tau, theta = windows_from_kappa(self.kappa)
        return (tau if self.tau is None else self.tau, theta if self.theta is None else self.theta)


def _nonfinite(obj: Any) -> bool:
    """Whether a (nested) optimizer state holds a NaN or infinite float or floating-point tensor."""
    if isinstance(obj, Tensor):
        return obj.is_floating_point() and not bool(torch.isfinite(obj).all())
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(_nonfinite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(_nonfinite(v) for v in obj)
    return False


def _layout(pushes: TensorDictBase) -> tuple[int, dict[NestedKey, tuple[torch.Size, torch.dtype]]]:
    """(steps, {entry: (shape of one step, dtype)}) of pushes ``[n, T]``: what every push a learner holds shares."""
    return pushes.batch_size[1], {k: (pushes.get(k).shape[2:], pushes.get(k).dtype) for k in pushes.keys(True, True)}


def _nonfinite_entries(td: TensorDictBase) -> list:
    """The floating-point entries of ``td`` that hold a NaN or an infinity."""
    return [k for k in td.keys(True, True) if td.get(k).is_floating_point() and not torch.isfinite(td.get(k)).all()]


def _extra_keys(a: TensorDictBase, b: TensorDictBase) -> list:
    """Keys of ``a`` that ``b`` lacks (so that the two can be concatenated)."""
    keys_b = set(b.keys(True, True))
    return [k for k in a.keys(True, True) if k not in keys_b]


def _is_factory(obj: Any) -> bool:
    """Whether ``obj`` is a factory of a chooser or partition (a class or a callable), not one already made."""
    return isinstance(obj, type) or (callable(obj) and not isinstance(obj, Chooser))


def _make_buffer(capacity: int) -> ReplayBuffer:
    return ReplayBuffer(storage=LazyTensorStorage(capacity))


class _StorageInitFilter(logging.Filter):
    """Drops torchrl's INFO line for each lazy storage it initialises (one per region buffer a learner fills)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.levelno == logging.INFO and record.getMessage().startswith("Initialized LazyTensorStorage"))


def _extend(buffer: ReplayBuffer, pushes: TensorDictBase) -> None:
    """``buffer.extend(pushes)``, without torchrl's line for the storage it initialises: the filter sits on
    torchrl's logger for this call only, so that the caller's logging is as it was."""
    logger, quiet = logging.getLogger("torchrl"), _StorageInitFilter()
    logger.addFilter(quiet)
    try:
        buffer.extend(pushes)
    finally:
        logger.removeFilter(quiet)


def _buffer_contents(buffer: ReplayBuffer) -> TensorDictBase | None:
    n = len(buffer)
    return buffer.storage[torch.arange(n)] if n else None


class RegionLearner:
    """IAC with one world model, optimiser and replay buffer per leaf region.

    Args:
        model: the initial machine M_0 (e.g. the offline model); copied, not modified.
            Its keys must match the environment's (``command_key``, the
            outcome and target keys).
        space: the command space (a :class:`CommandSpace`; for the push
            :class:`curio.envs.PushCommandSpace`, whose start positions are the
            ones the learner may choose).
        options: how it learns.
        train_config: the optimiser of the region models (lr, Adam/SGD, grad clip).
        prior: pushes known before the loop (D_0, [P, T]); with
            ``options.replay_prior`` a region's updates replay those that lie
            in it alongside its own. They do not count as the region's samples.
        seed: seed of every random draw (command choice and replay sampling).
        interest: the chooser of the commands (:class:`~curio.intrinsic.Chooser`).
            None (default): :class:`~curio.intrinsic.IAC` as in the paper. A
            factory (e.g. the class :class:`~curio.intrinsic.RIAC`, a
            ``functools.partial`` of :class:`~curio.intrinsic.IAC`, or what
            :func:`~curio.intrinsic.interest_from_spec` returns) is called as
            IAC is, with ``(space.low, space.high, kappa=, tau=, theta=,
            epsilon=, n_candidates=, seed=2 * seed + 1,
            candidate_sampler=space.sampler)`` from ``options``. An instance
            is used as it is: ``options``' kappa, windows, epsilon and
            n_candidates are then its own business. A model of IAC's family
            (an :class:`~curio.intrinsic.IAC` or subclass over ``space``'s
            box, with no sample yet, drawing with a ``candidate_sampler``) is
            its own partition. Any other chooser is :attr:`chooser` beside the
            ``partition``.
        partition: the region tree of a chooser that is not of IAC's family
            (None: the chooser's own ``partition`` attribute where it has one,
            else a :class:`~curio.intrinsic.RegionTree` with ``options``'
            kappa, or one region when ``options.split`` is False); an
            instance with no sample yet over ``space``'s box, or a factory
            called as ``interest``'s is. Must be None for a chooser of IAC's
            family, which grows its own.
        command_key: where an episode records the command it was made with
            (its first step is read; default the push's motor command).
        outcome_keys: the sensory outcome IAC splits regions by: these
            entries at steps 1..T-1 of an episode, concatenated (default the
            push's effector and polyflap poses).
        target_key: what the world model predicts (for :meth:`RegionEnsemble.evaluate`;
            default the push's polyflap pose).
        episode_steps: the length T of an episode (None: not checked); an
            observed episode of another length raises ``ValueError``.

    Examples:
        >>> from curio.envs import EPISODE_STEPS, make_push_env
        >>> from curio.experiments import push_region_learner
        >>> env = make_push_env()
        >>> learner = push_region_learner(env, seed=0)  # RegionLearner with the push's space and keys
        >>> push = env.rollout(EPISODE_STEPS, CuriosityPolicy(learner))
        >>> learner.observe(push)["region"]
        0
    """

    def __init__(
        self,
        model: LSTMWorldModel | WorldModel,
        space: CommandSpace,
        options: LearnerOptions | None = None,
        train_config: TrainConfig | None = None,
        *,
        prior: TensorDictBase | None = None,
        seed: int = 0,
        interest: Chooser | Callable[..., Chooser] | None = None,
        partition: IAC | Callable[..., IAC] | None = None,
        command_key: NestedKey = MOTOR_KEY,
        outcome_keys: Sequence[NestedKey] = OUTCOME_KEYS,
        target_key: NestedKey = TARGET_KEY,
        episode_steps: int | None = None,
    ) -> None:
        _check_world_model(model)
        if options is not None and not isinstance(options, LearnerOptions):
            raise ValueError(f"options must be None or a LearnerOptions, got {type(options).__name__}")
        if train_config is not None and not isinstance(train_config, TrainConfig):
            raise ValueError(f"train_config must be None or a TrainConfig, got {type(train_config).__name__}")
        if prior is not None and not isinstance(prior, TensorDictBase):
            raise ValueError(f"prior must be None or a TensorDict of pushes [P, T], got {type(prior).__name__}")
        if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or not 0 <= seed < 2**63:
            raise ValueError(f"seed must be an int in [0, 2**63), got {seed!r}")
        if not isinstance(space, CommandSpace):
            raise ValueError(
                "space must be a CommandSpace (dim, low, high, sampler, action, from_recorded, describe), "
                f"got {type(space).__name__}"
            )
        if episode_steps is not None and (not is_int(episode_steps)
                                          or episode_steps < 2):
            raise ValueError(f"episode_steps must be None or an int >= 2, got {episode_steps!r}")
        outcome_keys = (outcome_keys,) if isinstance(outcome_keys, str) else tuple(outcome_keys)
        if not outcome_keys:
            raise ValueError("outcome_keys must name at least one entry")
        self.command_key, self.outcome_keys, self.target_key = command_key, outcome_keys, target_key
        self.episode_steps = episode_steps
        if prior is not None and prior.batch_dims != 2:
            raise ValueError(f"prior must be pushes [P, T], got batch size {tuple(prior.batch_size)}")
        self.prior = prior if (prior is not None and (options is None or options.replay_prior)) else None
        if self.prior is not None:
            self._check_prior(model, space)
        self._prior_commands = (
            space.from_recorded(self.prior.get(command_key)[:, 0]) if self.prior is not None else None
        )
        self.space = space
        self.options = options or LearnerOptions()
        self.train_config = train_config or TrainConfig()
        self.seed = int(seed)
        self.iac, self.chooser = self._make_parts(interest, partition, space)
        if self._prior_commands is not None:
            try:
                self.iac.regions_of(self._prior_commands)
            except ValueError as e:
                raise ValueError(f"prior's commands (at command_key {command_key!r}) must lie in the command space's box: {e}") from None
        self.iac.add_split_callback(self._on_split)
        self.generator = torch.Generator().manual_seed(2 * self.seed)
        self.models: dict[int, LSTMWorldModel | WorldModel] = {0: model.clone()}
        self.optimizers: dict[int, torch.optim.Optimizer] = {0: make_optimizer(self.models[0], self.train_config)}
        self.buffers: dict[int, ReplayBuffer] = {0: _make_buffer(self.options.buffer_capacity)}
        self.pending: Tensor | None = None
        self.pending_random: bool | None = None
        self._queued: list[Tensor] = []  # commands drawn ahead by next_commands, after pending
        self.history: list[dict[str, Any]] = []

    def _model_keys(self, model: LSTMWorldModel | WorldModel) -> dict[NestedKey, int | None]:
        """The entries the world model reads, with their last dims (None: any)."""
        if not isinstance(model, LSTMWorldModel):
            return {k: None for k in model.in_keys}
        return {model.motor_key: model.layout.motor_dim, model.effector_key: model.layout.effector_dim,
                model.polyflap_key: model.layout.polyflap_dim}

    def _check_prior(self, model: LSTMWorldModel, space: CommandSpace) -> None:
        """Refuse prior pushes the learner cannot replay: the command and the model's entries, finite, of the right size."""
        prior = self.prior
        if prior.batch_dims != 2 or prior.batch_size[1] < 2:
            raise ValueError(f"prior must be pushes [P, T] (T >= 2), got batch size {tuple(prior.batch_size)}")
        if self.episode_steps is not None and prior.batch_size[1] != self.episode_steps:
            raise ValueError(f"prior must hold pushes of {self.episode_steps} steps (episode_steps), got {prior.batch_size[1]}")
        keys = set(prior.keys(True, True))
        wanted = {self.command_key: None, **self._model_keys(model)}
        lacks = [k for k in wanted if k not in keys]
        if lacks:
            raise ValueError(f"prior lacks the entries {lacks} the learner and its model read (command_key, the model's keys)")
        for k, dim in wanted.items():
            x = prior.get(k)
            if dim is not None and (not x.is_floating_point() or x.shape[2:] != (dim,)):
                raise ValueError(f"prior[{k!r}] must be floating-point [P, T, {dim}], got {x.dtype} {tuple(x.shape)}")
            if x.is_floating_point() and not torch.isfinite(x).all():
                raise ValueError(f"prior[{k!r}] has NaN or infinite values")
        try:
            space.from_recorded(prior.get(self.command_key)[:, 0])
        except ValueError as e:
            raise ValueError(f"prior's commands at command_key {self.command_key!r} are not the space's: {e}") from None

    def _check_push(self, push: TensorDictBase) -> None:
        """Refuse a push before anything changes: the entries the learner and the model read, of the buffers' steps,
        entries, shapes and dtypes, floating-point where they are read as numbers, finite."""
        steps = push.batch_size[0]
        if steps < 2:
            raise ValueError(f"push must have at least 2 steps, got {steps}")
        model = next(iter(self.models.values()))
        keys = set(push.keys(True, True))
        read = {self.command_key: None, **{k: None for k in self.outcome_keys}, self.target_key: None,
                **self._model_keys(model)}
        lacks = [k for k in read if k not in keys]
        if lacks:
            raise ValueError(f"push lacks the entries {lacks} the learner reads (command_key, outcome_keys, target_key "
                             f"and the model's keys); it has {sorted(map(str, keys))[:16]}")
        dims = self._model_keys(model)
        for k in read:
            x = push.get(k)
            dim = dims.get(k)
            if k != self.command_key and not x.is_floating_point():
                raise ValueError(f"push[{k!r}] must be floating-point, got {x.dtype}")
            if dim is not None and x.shape[1:] != (dim,):
                raise ValueError(f"push[{k!r}] must be [{steps}, {dim}] (the model's layout), got {tuple(x.shape)}")
            if k in self.outcome_keys and x.ndim < 2:
                raise ValueError(f"push[{k!r}] (an outcome key) must be [{steps}, ..., k], got {tuple(x.shape)}")
        bad = _nonfinite_entries(push)
        if bad:
            raise ValueError(f"push has NaN or infinite values in {bad}")
        held = next((_layout(b.storage[torch.arange(1)]) for b in self.buffers.values() if len(b)), None)
        if held is not None:
            held_steps, held_entries = held
            entries = _layout(push.unsqueeze(0))[1]
            if keys != set(held_entries):
                raise ValueError(f"push must have the entries of the pushes the learner holds: it lacks "
                                 f"{sorted(map(str, set(held_entries) - keys))} and has the extra "
                                 f"{sorted(map(str, keys - set(held_entries)))}")
            if held_steps != steps:
                raise ValueError(f"push has {steps} steps, but the pushes the learner holds have {held_steps}")
            other = [k for k in keys if entries[k] != held_entries[k]]
            if other:
                shape, dtype = held_entries[other[0]]
                raise ValueError(f"push's entries {other} do not have the shapes and dtypes of the pushes the learner holds "
                                 f"(e.g. {dtype} {tuple(shape)} a step)")
        if self.prior is not None and self.prior.batch_size[1] != steps:
            raise ValueError(f"push has {steps} steps, but the prior pushes the learner replays have {self.prior.batch_size[1]}")

    def _build(self, factory: Callable[..., Any], space: CommandSpace) -> Any:
        """What a factory of a chooser or partition makes, called with the learner's options."""
        tau, theta = self.options.windows()
        kappa = self.options.kappa if self.options.split else 2**31 - 1
        return factory(space.low, space.high, kappa=kappa, tau=tau, theta=theta, epsilon=self.options.epsilon,
                       n_candidates=self.options.n_candidates, seed=2 * self.seed + 1, candidate_sampler=space.sampler)

    def _make_parts(self, interest: Any, partition: Any, space: CommandSpace) -> tuple[IAC, Chooser]:
        """(the partition, the chooser): an IAC-family model is both; another chooser gets ``partition``'s tree."""
        made = self._build(interest or IAC, space) if interest is None or _is_factory(interest) else interest
        if isinstance(made, IAC):
            if partition is not None:
                raise ValueError(f"partition must be None for an interest model of IAC's family ({type(made).__name__}): "
                                 "it grows its own regions")
            return (made if made is not interest else self._check_tree(made, "interest", space, chooses=True)), made
        if not isinstance(made, Chooser):
            what = "interest factory returned" if made is not interest else "interest must be None, a factory or"
            raise ValueError(f"{what} a Chooser (sample, update, state_dict, load_state_dict), "
                             f"got {type(made).__name__}")
        if partition is None:
            partition = getattr(made, "partition", None) or RegionTree
        tree = self._build(partition, space) if _is_factory(partition) else partition
        if not isinstance(tree, IAC):
            raise ValueError(f"partition must be None, a RegionTree (or a model of IAC's family) or a factory "
                             f"of one, got {type(tree).__name__}")
        return self._check_tree(tree, "partition", space, chooses=False), made

    @staticmethod
    def _check_tree(tree: IAC, name: str, space: CommandSpace, chooses: bool) -> IAC:
        """Refuses a region tree the learner cannot grow its models along (``name`` is its argument)."""
        if tree.n_samples:
            raise ValueError(f"{name} must have no samples yet, got one with {tree.n_samples}")
        if not (torch.equal(tree.low, space.low.to(tree.low.dtype)) and torch.equal(tree.high, space.high.to(tree.high.dtype))):
            raise ValueError(f"{name} must be over the command space's box [space.low, space.high]")
        if chooses and tree.candidate_sampler is None:
            # it would draw anywhere in the box, and the space executes only its own commands (e.g. start points)
            raise ValueError(f"{name} has no candidate_sampler, so it draws commands anywhere in the box, not the "
                             "space's own commands: build it with candidate_sampler=space.sampler")
        return tree

    # ------------------------------------------------------------------ choice
    def next_command(self) -> Tensor:
        """The command of the next push (drawn once, then held until it is observed)."""
        if self.pending is None:
            if self._queued:
                self.pending, self.pending_random = self._queued.pop(0), True
            else:
                self.pending = self.chooser.sample()
                self.pending_random = getattr(self.chooser, "last_sample_random", None)
        return self.pending

    @property
    def partition(self) -> IAC:
        """The region tree the region models follow (:attr:`iac`; the chooser itself for a model of IAC's family)."""
        return self.iac

    @property
    def stateless_choice(self) -> bool:
        """Whether the chooser's draws do not depend on what it was told, so that :meth:`next_commands` may draw ahead."""
        return bool(getattr(self.chooser, "stateless_choice", False))

    def next_commands(self, n: int) -> Tensor:
        """The commands of the next ``n`` pushes ``[n, d]``, drawn now (the first is :meth:`next_command`).

        Only for an interest model whose choice does not depend on what it has
        seen (``interest.stateless_choice``, e.g. :class:`~curio.intrinsic.UniformInterest`):
        the commands are those that drawing one per push would give, so whole
        batches of pushes can be simulated at once (:class:`curio.envs.PushSimulator`)
        and then observed in this order.

        Raises:
            ValueError: ``n`` is not an int >= 1, or the interest model's choice depends on its samples.
        """
        if not is_int(n) or n < 1:
            raise ValueError(f"n must be an int >= 1, got {n!r}")
        if not self.stateless_choice:
            raise ValueError(f"next_commands needs an interest model whose choice does not depend on its samples "
                             f"(stateless_choice); {type(self.chooser).__name__}'s does: draw one command per push")
        self.next_command()
        while len(self._queued) < n - 1:
            self._queued.append(self.chooser.sample())
        return torch.stack([self.pending, *self._queued[: n - 1]])

    def next_action(self) -> Tensor:
        """The TorchRL action of :meth:`next_command`."""
        return self.space.action(self.next_command())

    # ---------------------------------------------------------------- learning
    def _train(self, region: int) -> None:
        buffer, model, opt = self.buffers[region], self.models[region], self.optimizers[region]
        n = len(buffer)
        prior_idx = torch.zeros(0, dtype=torch.long)
        if self.prior is not None:
            prior_idx = (self.iac.regions_of(self._prior_commands) == region).nonzero().reshape(-1)
        pool = n - 1 + len(prior_idx)  # replayable: the region's older pushes, then its prior pushes
        # Each update's batch: the new push, then its picks among the older pushes, then among the prior's
        # (pool rows: buffer 0..n-1, prior n..); the features of the pushes picked are built once for all updates.
        rows = []
        for _ in range(self.options.updates_per_push):
            picks = torch.randperm(pool, generator=self.generator)[: self.options.batch_size - 1] if pool else torch.zeros(0, dtype=torch.long)
            rows.append(torch.cat([torch.tensor([n - 1]), picks[picks < n - 1], picks[picks >= n - 1] + 1]))
        if isinstance(model, LSTMWorldModel) and type(model).forward_features is LSTMWorldModel.forward_features:
            picked, batches = torch.stack(rows).unique(return_inverse=True)
            own, from_prior = picked[picked < n], picked[picked >= n] - n
            x, y = model.training_pairs(buffer.storage[own])
            if len(from_prior):
                xp, yp = model.training_pairs(self.prior[prior_idx[from_prior]])
                x, y = torch.cat([x, xp]), torch.cat([y, yp])
            train_on_batches(model, opt, x, y, batches, grad_clip=self.train_config.grad_clip)
            return
        for row in rows:  # any other model (or an LSTM with features of its own): one batch of pushes per update
            batch = buffer.storage[row[row < n]]
            from_prior = row[row >= n] - n
            if len(from_prior):
                # the entries both hold (the model's are in both: _check_push, _check_prior); the others are not read
                batch = torch.cat([batch.exclude(*_extra_keys(batch, self.prior)),
                                   self.prior[prior_idx[from_prior]].exclude(*_extra_keys(self.prior, batch))], 0)
            _model_update(model, opt, batch, self.train_config.grad_clip)

    def _error(self, region: int, push: TensorDictBase) -> float:
        return float(_model_errors(self.models[region], push.unsqueeze(0))[0])

    def observe(self, push: TensorDictBase) -> dict[str, Any]:
        """Learn from one finished push (a trajectory [T], or [1, T] from a collector).

        Returns:
            ``iteration``, the entries of ``space.describe(command)`` (for
            :class:`curio.envs.PushCommandSpace`: ``position`` and
            ``theta_deg``; for a :class:`BoxCommandSpace`: ``command``),
            ``region`` (the leaf that now holds it), ``error``, ``random``
            (whether its command was a random pick), ``split`` (a
            :class:`SplitEvent` or ``None``), ``n_regions`` and
            ``learning_progress`` (the region's, after this push). The same
            record, with ``split`` a bool, is appended to :attr:`history`.
        """
        if not isinstance(push, TensorDictBase):
            raise ValueError(f"push must be a TensorDict trajectory [T] (or [1, T]), got {type(push).__name__}")
        push = push.reshape(-1) if push.batch_dims == 2 and push.batch_size[0] == 1 else push
        if push.batch_dims != 1:
            raise ValueError(f"push must be one trajectory [T] (or [1, T]), got batch size {tuple(push.batch_size)}")
        if self.episode_steps is not None and push.batch_size[0] != self.episode_steps:
            raise ValueError(f"push must have {self.episode_steps} steps (episode_steps), got {push.batch_size[0]}")
        self._check_push(push)
        command = self.space.from_recorded(push.get(self.command_key)[0])
        # pushes of commands drawn ahead come in their order (the queue is popped only once the push is accepted)
        pending = self.pending if self.pending is not None or not self._queued else self._queued[0]
        if pending is not None and not torch.allclose(command, pending.to(command.dtype), atol=1e-4):
            raise ValueError(
                f"push was made with command {command.tolist()}, not the learner's pending command {pending.tolist()}"
            )
        region = self.iac.region_of(command)
        if len(self.buffers[region]) >= self.options.buffer_capacity:
            # a full buffer would overwrite its oldest push, while the interest model and the splits count every push
            raise ValueError(
                f"region {region}'s replay buffer is full ({len(self.buffers[region])} pushes, LearnerOptions.buffer_capacity): "
                f"a region holds all its pushes; raise buffer_capacity (the region has not split: its pushes may be too alike)"
            )
        if self.pending is None and self._queued:
            self.next_command()
        _extend(self.buffers[region], push.unsqueeze(0).clone())
        if self.options.error_timing == "after":
            self._train(region)
        error = self._error(region, push)
        outcome = torch.cat([push.get(k)[1:] for k in self.outcome_keys], dim=-1)
        n_events = len(self.iac.events)
        leaf = self.iac.update(command, outcome, error)
        if self.chooser is not self.iac:
            self.chooser.update(command, outcome, error)
        if self.options.error_timing == "before":
            self._train(leaf)
        split = self.iac.events[-1] if len(self.iac.events) > n_events else None
        record = {
            "iteration": len(self.history), **self.space.describe(command), "region": leaf,
            "error": error, "random": self.pending_random, "split": split is not None,
            "n_regions": len(self.models), "learning_progress": self.iac.node(leaf).learning_progress,
        }
        self.history.append(record)
        self.pending, self.pending_random = None, None
        return {**record, "split": split}

    def _on_split(self, event: SplitEvent) -> None:
        parent_model = self.models.pop(event.parent)
        parent_opt = self.optimizers.pop(event.parent)
        contents = _buffer_contents(self.buffers.pop(event.parent))
        for child, indices in ((event.left, event.left_indices), (event.right, event.right_indices)):
            model = parent_model.clone()
            opt = make_optimizer(model, self.train_config)
            opt.load_state_dict(copy.deepcopy(parent_opt.state_dict()))
            buffer = _make_buffer(self.options.buffer_capacity)
            if indices:
                _extend(buffer, contents[torch.tensor(list(indices))])
            self.models[child], self.optimizers[child], self.buffers[child] = model, opt, buffer

    # ---------------------------------------------------------- consolidation
    def region_pushes(self, region: int) -> TensorDictBase | None:
        """All the pushes of a leaf region: its buffer, then the prior pushes that lie in it.

        The prior pushes count only where the learner replays them
        (``options.replay_prior``); ``None`` if the region holds none.
        """
        own = _buffer_contents(self.buffers[region])
        if self.prior is None:
            return own
        idx = (self.iac.regions_of(self._prior_commands) == region).nonzero().reshape(-1)
        if not len(idx):
            return own
        prior = self.prior[idx]
        if own is None:
            return prior
        return torch.cat([own.exclude(*_extra_keys(own, prior)), prior.exclude(*_extra_keys(prior, own))], 0)

    def consolidate(
        self,
        epochs: int | None = None,
        *,
        lr: float | None = None,
        lr_decay: float | None = None,
        holdout: float | None = None,
        min_pushes: int | None = None,
    ) -> dict[int, dict[str, float]]:
        """Train each leaf's model for some epochs on all the pushes of its region.

        Beyond the paper: after the loop, each region model has seen its
        region's pushes only in the few replayed updates that followed each
        new push. This pass runs Algorithm 1 (:func:`~curio.world_models.fit`:
        shuffled minibatches of ``options.batch_size``, the region models'
        optimiser settings, the best epoch kept) on
        :meth:`region_pushes`. The best epoch is the one with the lowest error
        on all of them, or with ``holdout`` on a held-out share of them
        (stopping after ``train_config.patience`` epochs without a new best).
        A region with fewer than ``min_pushes`` pushes keeps its model. One
        model and no partition (``options.split=False``) is the same pass over
        all the learner's pushes.

        Args:
            epochs: epochs per region (default ``options.consolidate_epochs``; 0 does nothing).
            lr: learning rate (default ``options.consolidate_lr``, else the region models').
            lr_decay: factor on the learning rate after each epoch (default
                ``options.consolidate_lr_decay``, else the region models' ``lr_decay``).
            holdout: share held out to pick the best epoch (default ``options.consolidate_holdout``).
            min_pushes: the fewest pushes a region must hold to be consolidated (an int >= 1;
                default ``options.consolidate_min_pushes``).

        Returns:
            per consolidated region: ``n`` (its pushes), ``before`` and ``after`` (their Avg
            SSE), ``best_epoch``. The regions left as they were are not in it.

        Raises:
            ValueError: ``epochs`` is not an int >= 0, ``holdout`` not a number in [0, 1),
                ``lr`` or ``lr_decay`` not a finite number > 0 (``lr_decay`` above 1 is refused by
                :class:`~curio.world_models.TrainConfig`), or ``min_pushes`` not an int >= 1.
        """
        if epochs is not None and (not is_int(epochs) or epochs < 0):
            raise ValueError(f"consolidate: epochs must be None or an int >= 0, got {epochs!r}")
        if holdout is not None and (not is_real(holdout) or not 0.0 <= holdout < 1.0):
            raise ValueError(f"consolidate: holdout must be None or a number in [0, 1), got {holdout!r}")
        for name, value in (("lr", lr), ("lr_decay", lr_decay)):
            if value is not None and (not is_real(value) or not math.isfinite(value) or value <= 0):
                raise ValueError(f"consolidate: {name} must be None or a finite number > 0, got {value!r}")
        if min_pushes is not None and (not is_int(min_pushes) or min_pushes < 1):
            raise ValueError(f"consolidate: min_pushes must be None or an int >= 1, got {min_pushes!r}")
        epochs = self.options.consolidate_epochs if epochs is None else epochs
        lr = lr if lr is not None else (self.options.consolidate_lr or self.train_config.lr)
        lr_decay = lr_decay if lr_decay is not None else (self.options.consolidate_lr_decay or self.train_config.lr_decay)
        holdout = self.options.consolidate_holdout if holdout is None else float(holdout)
        min_pushes = self.options.consolidate_min_pushes if min_pushes is None else min_pushes
        stats: dict[int, dict[str, float]] = {}
        if epochs == 0:
            return stats
        if not isinstance(next(iter(self.models.values())), LSTMWorldModel):
            raise ValueError(f"consolidate trains LSTMWorldModels (curio.world_models.fit); this learner's region models "
                             f"are {type(next(iter(self.models.values()))).__name__}: pass epochs=0")
        base = dataclasses.replace(self.train_config, lr=float(lr), lr_decay=float(lr_decay), max_epochs=epochs,
                                   batch_size=self.options.batch_size, open_loop_weight=0.0, input_noise=0.0)
        for region in sorted(self.models):
            data = self.region_pushes(region)
            if data is None or data.batch_size[0] < min_pushes:
                continue
            model, n = self.models[region], int(data.batch_size[0])
            n_test = int(n * holdout)
            if n_test >= 1 and n - n_test >= 1:
                perm = torch.randperm(n, generator=self.generator)
                train, test = data[perm[n_test:]], data[perm[:n_test]]
                config = dataclasses.replace(base, patience=min(epochs, self.train_config.patience))
            else:
                train = test = data
                config = dataclasses.replace(base, patience=epochs)
            before = float(_sequence_errors(model, data).mean())
            res = fit(model, train, test, config, generator=self.generator, progress=False, fit_normalization=False)
            stats[region] = {"n": n, "before": before, "after": float(_sequence_errors(model, data).mean()),
                             "best_epoch": res.best_epoch[0]}
        return stats

    # -------------------------------------------------------------- ensembles
    def ensemble(self) -> RegionEnsemble:
        """The current region models as one routed world model (a snapshot)."""
        iac = self.iac
        space = self.space

        def route(motor_command: Tensor) -> Tensor:
            return iac.regions_of(space.from_recorded(motor_command).to(iac.low.dtype))

        return RegionEnsemble({k: m.clone() for k, m in self.models.items()}, route, self.command_key, self.target_key)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: interest model, models, optimisers, buffers, generators.

        A copy: it does not change as the learner goes on.
        """
        return copy.deepcopy({
            "version": 1,
            "options": dataclasses.asdict(self.options),
            "iac": self.iac.state_dict(),
            "chooser": None if self.chooser is self.iac else self.chooser.state_dict(),
            "generator": self.generator.get_state(),
            "models": {k: m.state_dict() for k, m in self.models.items()},
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "buffers": {k: _buffer_contents(b) for k, b in self.buffers.items()},
            "pending": self.pending,
            "pending_random": self.pending_random,
            "queued": torch.stack(self._queued) if self._queued else None,
            "history": self.history,
        })

    def _check_buffer(self, region: int, pushes: Any, n_samples: int, reference: TensorDictBase | None) -> None:
        """Refuse a saved buffer that is not the region's pushes: pushes ``[n, T]`` within the capacity, the entries
        the learner reads, finite, one push per sample of the interest model's region, each of ``episode_steps``
        steps, the layout of the other buffers."""
        if not isinstance(pushes, TensorDictBase) or pushes.batch_dims != 2:
            raise ValueError(f"region {region}'s buffer must be None or pushes [n, T]")
        if pushes.batch_size[0] > self.options.buffer_capacity:
            raise ValueError(f"region {region}'s buffer holds {pushes.batch_size[0]} pushes, more than "
                             f"LearnerOptions.buffer_capacity ({self.options.buffer_capacity})")
        if pushes.batch_size[0] != n_samples:
            raise ValueError(f"region {region}'s buffer holds {pushes.batch_size[0]} pushes, but its interest-model "
                             f"region holds {n_samples}")
        if self.episode_steps is not None and pushes.batch_size[1] != self.episode_steps:
            raise ValueError(f"region {region}'s buffer holds pushes of {pushes.batch_size[1]} steps, not "
                             f"{self.episode_steps} (episode_steps)")
        keys = set(pushes.keys(True, True))
        lacks = [k for k in (self.command_key, self.target_key, *self.outcome_keys) if k not in keys]
        if lacks:
            raise ValueError(f"region {region}'s buffer lacks the entries {lacks} the learner reads")
        if reference is not None and _layout(pushes) != _layout(reference):
            raise ValueError(f"region {region}'s buffer does not have the steps, entries, shapes and dtypes of the other "
                             "regions' buffers")
        bad = _nonfinite_entries(pushes)
        if bad:
            raise ValueError(f"region {region}'s buffer has NaN or infinite values in {bad}")

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (into a learner built with the same model config and options).

        The state is checked before anything changes: a malformed one, or one
        of a learner with other options, another interest model or interest
        options (e.g. another floor), or another chooser's, raises
        ``ValueError`` and leaves the learner as it was.
        """
        if not isinstance(state, dict) or state.get("version") != 1:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"state must be a RegionLearner state_dict (version 1), got {got!r}")
        missing = sorted({"options", "iac", "generator", "models", "optimizers", "buffers", "pending", "pending_random",
                          "history"} - set(state))
        if missing:
            raise ValueError(f"state lacks the entries {missing}")
        saved = state["options"]
        if isinstance(saved, dict):  # states written before consolidate_min_pushes existed consolidated every region
            saved = {"consolidate_min_pushes": 1, **saved}
        if saved != dataclasses.asdict(self.options):
            raise ValueError("state was saved with other LearnerOptions than this learner's")
        models, opts, bufs = state["models"], state["optimizers"], state["buffers"]
        if not (isinstance(models, dict) and isinstance(opts, dict) and isinstance(bufs, dict)
                and set(models) == set(opts) == set(bufs) and models
                and all(is_int(k) for k in models)):
            raise ValueError("state's models, optimizers and buffers must be dicts over the same region ids")
        pending = state["pending"]
        if pending is not None and (not isinstance(pending, Tensor) or pending.shape != (self.space.dim,)
                                    or not torch.isfinite(pending).all()):
            raise ValueError(f"state's pending command must be None or a finite tensor [{self.space.dim}]")
        low, high = self.space.low.to(torch.float64), self.space.high.to(torch.float64)

        def in_box(commands: Tensor) -> bool:
            c = commands.to(torch.float64)
            return bool(((c >= low) & (c <= high)).all())

        if pending is not None and not in_box(pending):
            raise ValueError(f"state's pending command {pending.tolist()} must lie in the command space's box "
                             f"[{low.tolist()}, {high.tolist()}]")
        if state["pending_random"] not in (None, True, False) or not isinstance(state["history"], list):
            raise ValueError("state's pending_random must be None or a bool and its history a list")
        if not all(isinstance(item, dict) for item in state["history"]):
            raise ValueError("state's history must be a list of dicts (one record per observed push)")
        queued = state.get("queued")  # absent in states saved before next_commands existed
        if queued is not None and (not isinstance(queued, Tensor) or queued.ndim != 2 or queued.shape[1] != self.space.dim
                                   or not torch.isfinite(queued).all()):
            raise ValueError(f"state's queued commands must be None or a finite tensor [k, {self.space.dim}]")
        if queued is not None and not in_box(queued):
            raise ValueError(f"state's queued commands must lie in the command space's box [{low.tolist()}, {high.tolist()}]")
        # The learner's own interest model (IAC or a rival) checks its state into new objects, once; it changes
        # only at the end, with the rest, so that its split callbacks and candidate sampler stay.
        parsed = self.iac._parse_state(state["iac"])
        iac_low, iac_high = parsed["low"], parsed["high"]
        if not (torch.equal(iac_low, self.space.low.to(iac_low.dtype)) and torch.equal(iac_high, self.space.high.to(iac_high.dtype))):
            raise ValueError(f"state's interest-model box (low {iac_low.tolist()}, high {iac_high.tolist()}) is not the "
                             f"learner's command space's [{self.space.low.tolist()}, {self.space.high.tolist()}]")
        own = (self.iac.options, getattr(self.iac, "_extra_options", dict)())
        if (parsed["options"], parsed.get("extra_options", {})) != own:
            # an interest model's own load_state_dict adopts the options it is given; a learner's is built with them
            raise ValueError(f"state's interest model has other options ({parsed['options']}, "
                             f"{parsed.get('extra_options', {})}) than this learner's ({own[0]}, {own[1]})")
        held = {node.id: len(node.samples) for node in parsed["nodes"] if node.split is None}  # leaf id -> pushes
        if sorted(held) != sorted(models):
            raise ValueError(f"state's region models {sorted(models)} are not its interest model's regions {sorted(held)}")
        generator = torch.Generator()
        template = next(iter(self.models.values()))
        new_models, new_opts, new_bufs = {}, {}, {}
        reference: TensorDictBase | None = None  # the first buffer: the others must have its entries and shapes
        try:
            generator.set_state(state["generator"])
            for k, sd in models.items():
                model = template.clone()
                own = model.state_dict()
                if not isinstance(sd, dict) or set(sd) != set(own) or any(
                    not isinstance(sd[n], Tensor) or sd[n].shape != v.shape or sd[n].dtype != v.dtype
                    or (v.is_floating_point() and not torch.isfinite(sd[n]).all()) for n, v in own.items()
                ):
                    raise ValueError(f"region {k}'s model state does not fit the model (names, shapes, dtypes, finite)")
                model.load_state_dict(sd)
                opt = make_optimizer(model, self.train_config)
                if _nonfinite(opts[k]):
                    raise ValueError(f"region {k}'s optimizer state has NaN or infinite values")
                try:
                    opt.load_state_dict(opts[k])
                except ValueError as e:  # torch's message names no entry
                    raise ValueError(f"region {k}'s optimizer state does not fit its model's optimizer ({e})") from None
                buffer = _make_buffer(self.options.buffer_capacity)
                if bufs[k] is not None:
                    self._check_buffer(k, bufs[k], held[k], reference)
                    reference = reference if reference is not None else bufs[k]
                    _extend(buffer, bufs[k])
                elif held[k]:
                    raise ValueError(f"region {k}'s buffer is empty, but its interest-model region holds "
                                     f"{held[k]} pushes")
                new_models[k], new_opts[k], new_bufs[k] = model, opt, buffer
        except (TypeError, KeyError, RuntimeError, AttributeError, IndexError) as e:
            raise ValueError(f"state is malformed ({type(e).__name__}: {e})") from None
        chooser_state = state.get("chooser")  # absent in states saved before a chooser could stand beside the tree
        if (chooser_state is None) != (self.chooser is self.iac):
            raise ValueError(f"state's chooser must be {'None' if self.chooser is self.iac else 'a state of '}"
                             f"{'' if self.chooser is self.iac else type(self.chooser).__name__}: the state was saved by "
                             "a learner with another chooser")
        if chooser_state is not None:
            self.chooser.load_state_dict(chooser_state)  # a chooser refuses a malformed state and then changes nothing
        self.iac._apply_state(parsed)
        self.generator.set_state(state["generator"])
        self.models, self.optimizers, self.buffers = new_models, new_opts, new_bufs
        self.pending, self.pending_random = pending, state["pending_random"]
        self._queued = [] if queued is None else [c.clone() for c in queued.unbind(0)]
        self.history = copy.deepcopy(state["history"])


class CuriosityPolicy(TensorDictModuleBase):
    """Collector policy: at each episode start, the learner's next command, held for the episode.

    The command is drawn once per push and held until the learner observes
    the push, so the probe call a ``Collector`` makes while it is built
    costs no draw.

    Args:
        learner: the :class:`RegionLearner` (or anything with ``next_action()``); the
            action has the shape ``learner.next_action()`` gives.
        action_key: where to write the action.
        is_init_key: the episode-start flag (written by the push environment, or ``InitTracker``).
    """

    def __init__(self, learner: RegionLearner, action_key: str = "action", is_init_key: str = "is_init") -> None:
        super().__init__()
        self.learner = learner
        self.in_keys, self.out_keys = [is_init_key], [action_key]
        self.action_key, self.is_init_key = action_key, is_init_key
        self._held: Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key, None)
        if tensordict.batch_dims > 1 or (tensordict.batch_dims == 1 and tensordict.batch_size[0] != 1):
            raise ValueError(f"CuriosityPolicy drives one environment, got a tensordict of batch size {tuple(tensordict.batch_size)}")
        if self._held is None or is_init is None or bool(is_init.any()):
            self._held = self.learner.next_action()
        tensordict.set(self.action_key, self._held.expand(*tensordict.batch_size, *self._held.shape).clone())
        return tensordict


class RegionEnsemble(TensorDictModuleBase):
    """Region world models routed by each sequence's motor command.

    Usable wherever a single world model is: as a TensorDict module over
    trajectories [N, T] (recurrent mode), and through :meth:`sequence_errors`,
    :meth:`open_loop_forecast` and :meth:`evaluate`. These run the region
    models as one stack (:meth:`LSTMWorldModel.stack`, the mechanism the
    cross-validation folds and the offline seeds use): each region's sequences
    form one member's batch (padded to the largest region), computed in one
    batched pass and put back in ``batch``'s order.

    Args:
        models: region id -> world model.
        route: recorded commands [N, ...] (a trajectory's first step at ``motor_key``) -> region ids [N].
        motor_key: where a trajectory holds its command.
        target_key: what the models predict (the truth :meth:`evaluate` scores against).
    """

    def __init__(self, models: dict[int, LSTMWorldModel], route: Callable[[Tensor], Tensor], motor_key: NestedKey = MOTOR_KEY,
                 target_key: NestedKey = TARGET_KEY) -> None:
        super().__init__()
        if not models:
            raise ValueError("models must hold at least one region model")
        self.members = torch.nn.ModuleDict({str(k): m for k, m in models.items()})
        self.route = route
        self.motor_key, self.target_key = motor_key, target_key
        first = next(iter(models.values()))
        self.in_keys, self.out_keys = first.in_keys, first.out_keys

    def regions_of(self, batch: TensorDictBase) -> Tensor:
        """Region id [N] of each trajectory of ``batch`` [N, T]."""
        return self.route(batch.get(self.motor_key)[:, 0])

    def member(self, region: int) -> LSTMWorldModel:
        """The model of region ``region`` (one of the ids of ``models``).

        Raises:
            ValueError: ``region`` is not an int, or no member models it.
        """
        if not is_int(region) or str(region) not in self.members:
            raise ValueError(f"region must be one of the ensemble's regions {sorted(int(k) for k in self.members)}, "
                             f"got {region!r}")
        return self.members[str(region)]

    def map(self, fn: Callable[[LSTMWorldModel, TensorDictBase], Tensor], batch: TensorDictBase) -> Tensor:
        """``fn(model, sub_batch)`` for each region's sequences, reassembled in ``batch``'s order."""
        if batch.batch_dims != 2:
            raise ValueError(f"batch must be trajectories [N, T], got batch size {tuple(batch.batch_size)}")
        regions = self.regions_of(batch)
        out: Tensor | None = None
        for r in regions.unique().tolist():
            idx = (regions == r).nonzero().reshape(-1)
            if str(r) not in self.members:
                raise ValueError(f"no model for region {r}")
            value = fn(self.member(r), batch[idx])
            if out is None:
                out = value.new_zeros((batch.batch_size[0], *value.shape[1:]))
            out[idx] = value
        return out

    def _stacked(self, fn: Callable[[LSTMWorldModel, TensorDictBase], Tensor], batch: TensorDictBase) -> Tensor:
        """``fn`` of the region models as one stack on ``[R, n_max, T]`` (each region's sequences), in ``batch``'s order."""
        if batch.batch_dims != 2:
            raise ValueError(f"batch must be trajectories [N, T], got batch size {tuple(batch.batch_size)}")
        regions = self.regions_of(batch)
        present = regions.unique().tolist()
        missing = [r for r in present if str(r) not in self.members]
        if missing:
            raise ValueError(f"no model for region {missing[0]}")
        if len(present) == 1 or not all(type(self.member(r)) is LSTMWorldModel for r in present):
            return self.map(fn, batch)  # a stack is an LSTMWorldModel: a subclass's members keep their own forward
        idx = [(regions == r).nonzero().reshape(-1) for r in present]
        n_max = max(len(i) for i in idx)
        padded = torch.stack([torch.cat([i, i[:1].expand(n_max - len(i))]) for i in idx])  # [R, n_max]
        try:
            stack = LSTMWorldModel.stack([self.member(r) for r in present])
        except ValueError:  # members of different configs: one region at a time
            return self.map(fn, batch)
        value = fn(stack, torch.stack([batch[i] for i in padded]))  # [R, n_max, ..]
        out = value.new_zeros((batch.batch_size[0], *value.shape[2:]))
        for k, i in enumerate(idx):
            out[i] = value[k, : len(i)]
        return out

    def sequence_errors(self, batch: TensorDictBase) -> Tensor:
        """One-step error E_i [N] of each sequence by its region's model (normalised units)."""
        return self._stacked(_model_errors, batch)

    def open_loop_forecast(self, batch: TensorDictBase, **kwargs) -> Tensor:
        """Open-loop polyflap forecasts [N, T, 6] by each sequence's region model (LSTMWorldModels only)."""
        if not all(isinstance(m, LSTMWorldModel) for m in self.members.values()):
            raise ValueError("open_loop_forecast needs LSTMWorldModel members (curio.world_models.open_loop_forecast)")
        return self._stacked(lambda m, b: open_loop_forecast(m, b, **kwargs), batch)

    def predict(self, batch: TensorDictBase) -> Tensor:
        """One-step predictions p_{t+1} [N, T, 6] (teacher-forced) by each region's model."""

        def one(model: LSTMWorldModel, sub: TensorDictBase) -> Tensor:
            with torch.no_grad():
                return model(sub.clone()).get(model.out_keys[0])

        return self._stacked(one, batch)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        first = next(iter(self.members.values()))
        tensordict.set(first.out_keys[0], self.predict(tensordict))
        return tensordict

    def evaluate(self, batch: TensorDictBase) -> dict[str, float]:
        """``avg_sse``, ``std_sse``, ``n_regions`` and the one-step errors on ``batch``.

        The one-step errors are physical where the target is a 6-d pose
        (position and Euler angles, as the push's polyflap pose):
        ``position_mm`` and ``angle_deg``; for any other target, ``rmse`` (in
        the target's own units).
        """
        errs = self.sequence_errors(batch)
        pred = self.predict(batch)[:, :-1]
        true = batch.get(self.target_key)[:, 1:]
        out: dict[str, float] = {
            "avg_sse": float(errs.mean()),
            "std_sse": float(errs.std()) if len(errs) > 1 else 0.0,
        }
        if true.shape[-1] == 6:
            pe = pose_errors(pred, true)
            out.update(position_mm=float(pe["position_mm"].mean()), angle_deg=float(pe["angle_deg"].mean()))
        else:
            out["rmse"] = float((pred - true).pow(2).mean().sqrt())
        out["n_regions"] = len(self.members)
        return out
