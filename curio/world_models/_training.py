"""Offline training: the paper's Algorithm 1, with presets, early stopping and batched stacks.

Each epoch runs over the training sequences in a fresh random order, evaluates
the test set (Avg SSE, normalised units), keeps the best network seen so far,
and stops once ``patience`` epochs passed without a new best. A stack of
``M`` models (``LSTMWorldModel(num_models=M)``, e.g. the folds of a
cross-validation) trains as one batched computation: the loss is the sum of the
members' losses, so each member's gradient is its own, and the optimisers used
here (SGD with momentum, Adam) act element-wise, so a member trains exactly as
it would alone; each member keeps its own best weights and stopping epoch.

The training loss of a sequence is RNNLIB's: ``1/2 sum_t sum_d (y - y')^2``
(the un-normalised SSE), averaged over the sequences of a minibatch. With
``TrainConfig.open_loop_weight > 0`` the same SSE of a free-running rollout
(the model fed its own predictions along the commanded effector path, as
:func:`~curio.world_models.open_loop_forecast` runs it) is added with that
weight, and the same sum on the test set selects the best epoch.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from curio._checks import is_finite_number, is_int
from ._metrics import sequence_errors
from ._model import LSTMWorldModel
from ._threads import single_intraop_thread

__all__ = [
    "TrainConfig",
    "PRESETS",
    "make_train_config",
    "make_world_model",
    "make_optimizer",
    "train_on_features",
    "train_on_sequences",
    "train_on_batches",
    "WorldModelTrainer",
    "FitResult",
    "fit",
]


@dataclasses.dataclass
class TrainConfig:
    """How a world model is built and trained.

    Attributes:
        optimizer: ``"sgd"`` (steepest descent with momentum; the paper) or ``"adam"``.
        lr: learning rate.
        momentum: SGD momentum (the paper's 0.9); ignored by Adam.
        batch_size: sequences per update (the paper: 1, one update per sequence).
        max_epochs: hard cap on epochs (the paper has none).
        patience: stop after this many epochs without a new best test error
            (the paper's 20; the authors' code effectively 50). The test error that
            selects the best epoch is the training objective on the test set: the
            one-step Avg SSE, plus ``open_loop_weight`` times the free-running one.
        grad_clip: clip each model's gradient norm to this (``None``: no clipping).
        hidden_size: LSTM memory blocks (one cell each).
        peephole: peephole connections in the LSTM.
        normalization: ``"standard"`` (mean 0 / std 1; paper) or ``"minmax"`` ([-1, 1]; code).
        init_range: initial weights from ``U[-init_range, init_range]``.
        compile: run the torch backend's LSTM loop through ``torch.compile``.
        backend: the LSTM backend: ``"auto"``, ``"torch"`` or ``"native"``
            (see :func:`curio.world_models.available_backends`).
        residual: the output layer predicts the pose change (``LSTMWorldModel(residual=True)``).
        input_noise: std of Gaussian noise added to the (normalised) polyflap-pose
            inputs during training, so that the model learns to rely less on its
            own pose input; makes open-loop forecasts (fed back predictions) sturdier.
        open_loop_weight: weight of a free-running (multi-step) loss added to the
            teacher-forced one: the model is rolled out on its own predictions along
            the commanded effector path (what :func:`open_loop_forecast` feeds it)
            and its trajectory SSE, in the same units as the one-step loss, is added
            with this weight (0: teacher forcing only, as in the paper).
        lr_decay: the learning rate is multiplied by this after every epoch
            (1: constant, as in the paper).
    """

    optimizer: Literal["sgd", "adam"] = "adam"
    lr: float = 1e-2
    momentum: float = 0.9
    batch_size: int = 16
    max_epochs: int = 250
    patience: int = 20
    grad_clip: float | None = 1.0
    hidden_size: int = 10
    peephole: bool = True
    normalization: Literal["standard", "minmax"] = "standard"
    init_range: float = 0.1
    compile: bool = False
    backend: Literal["auto", "torch", "native"] = "auto"
    residual: bool = True
    input_noise: float = 0.0
    open_loop_weight: float = 0.0
    lr_decay: float = 1.0

    def __post_init__(self) -> None:
        def number(name: str, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False, optional: bool = False) -> None:
            v = getattr(self, name)
            if optional and v is None:
                return
            ok = is_finite_number(v)
            ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                rng = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
                raise ValueError(f"TrainConfig.{name} must be a finite number in {rng}{' or None' if optional else ''}, got {v!r}")

        if self.optimizer not in ("sgd", "adam"):
            raise ValueError(f"TrainConfig.optimizer must be 'sgd' or 'adam', got {self.optimizer!r}")
        number("lr", 0, math.inf, lo_open=True, hi_open=True)
        number("momentum", 0, 1, hi_open=True)
        for name in ("batch_size", "max_epochs", "patience", "hidden_size"):
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive int, got {v!r}")
        number("grad_clip", 0, math.inf, lo_open=True, hi_open=True, optional=True)
        number("init_range", 0, math.inf, lo_open=True, hi_open=True)
        number("input_noise", 0, math.inf, hi_open=True)
        number("open_loop_weight", 0, math.inf, hi_open=True)
        number("lr_decay", 0, 1, lo_open=True)
        if self.backend not in ("auto", "torch", "native"):
            raise ValueError(f"TrainConfig.backend must be 'auto', 'torch' or 'native', got {self.backend!r}")
        for name in ("peephole", "compile", "residual"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TrainConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.normalization not in ("standard", "minmax"):
            raise ValueError(f"TrainConfig.normalization must be 'standard' or 'minmax', got {self.normalization!r}")

    def to_dict(self) -> dict[str, Any]:
        """The config as a plain dict."""
        return dataclasses.asdict(self)


PRESETS: dict[str, TrainConfig] = {
    # Algorithm 1 as published: steepest descent, one update per sequence.
    "paper": TrainConfig(optimizer="sgd", lr=1e-4, momentum=0.9, batch_size=1, max_epochs=2000, patience=20, grad_clip=None, residual=False),
    # Adam, residual head, plus a small free-running loss and a decaying learning rate:
    # the free-running term makes open-loop forecasts keep the affordance at a small cost
    # in one-step accuracy (measured in docs/results.md, "The world model").
    "default": TrainConfig(open_loop_weight=0.003, lr_decay=0.98),
}


def make_train_config(preset: Literal["default", "paper"] | str = "default", **overrides: Any) -> TrainConfig:
    """A copy of a preset with some fields replaced.

    Examples:
        >>> make_train_config("paper").optimizer, make_train_config(max_epochs=3).max_epochs
        ('sgd', 3)
    """
    if preset not in PRESETS:
        raise ValueError(f"make_train_config: preset must be one of {sorted(PRESETS)}, got {preset!r}")
    base = dataclasses.asdict(PRESETS[preset])
    unknown = set(overrides) - set(base)
    if unknown:
        raise ValueError(f"make_train_config: unknown fields {sorted(unknown)}; accepted: {sorted(base)}")
    base.update({k: v for k, v in overrides.items() if v is not None or k == "grad_clip"})
    return TrainConfig(**base)


def make_world_model(
    config: TrainConfig | None = None,
    *,
    num_models: int | None = None,
    generator: torch.Generator | None = None,
    **model_kwargs: Any,
) -> LSTMWorldModel:
    """An untrained :class:`LSTMWorldModel` shaped by a :class:`TrainConfig` (``model_kwargs``: keys, ``device``, ..).

    Examples:
        >>> make_world_model(num_models=2).num_models
        2
    """
    config = config or TrainConfig()
    return LSTMWorldModel(
        config.hidden_size,
        peephole=config.peephole,
        normalization=config.normalization,
        num_models=num_models,
        init_range=config.init_range,
        compile=config.compile,
        backend=config.backend,
        residual=config.residual,
        generator=generator,
        **model_kwargs,
    )


def make_optimizer(model: torch.nn.Module, config: TrainConfig | None = None) -> torch.optim.Optimizer:
    """The optimiser a :class:`TrainConfig` names, over ``model``'s parameters.

    It updates all parameters at once (``foreach=True``: one multi-tensor
    kernel per operation instead of a Python loop over the parameters), with
    the same numbers, bit for bit, as the per-parameter loop.
    """
    config = config or TrainConfig()
    if config.optimizer == "sgd":
        return torch.optim.SGD(model.parameters(), lr=config.lr, momentum=config.momentum, foreach=True)
    return torch.optim.Adam(model.parameters(), lr=config.lr, foreach=True)


def _clip_per_model(model: LSTMWorldModel, max_norm: float) -> None:
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    if not grads:
        return
    if model.num_models is None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), max_norm, foreach=True)
        return
    sq = sum(g.pow(2).flatten(1).sum(1) for g in grads)
    scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))


def _rows(t: torch.Tensor, flat: torch.Tensor, m: int) -> torch.Tensor:
    """``t[member, seq]`` of a contiguous ``[M, N, ..]`` tensor at the flat row indices ``member * N + seq``, as
    ``[m, len(flat) // m, ..]`` (one ``index_select`` of whole rows: faster than the two-tensor advanced index)."""
    return t.flatten(0, 1).index_select(0, flat).view(m, -1, *t.shape[2:])


def _select_members(
    model: LSTMWorldModel, optimizer: torch.optim.Optimizer, keep: torch.Tensor, config: TrainConfig
) -> tuple[LSTMWorldModel, torch.optim.Optimizer]:
    """The stack of ``model``'s members ``keep`` and an optimiser over it in the state ``optimizer`` had for them."""
    sub = model.select(keep)
    M = model.num_models
    old = optimizer.state_dict()
    opt = make_optimizer(sub, config)
    state = {i: {k: (v if not isinstance(v, torch.Tensor) else v.index_select(0, keep.to(v.device))
                     if v.dim() > 0 and v.shape[0] == M else v.clone())  # Adam's step too: nothing shared
                 for k, v in s.items()}
             for i, s in old["state"].items()}
    opt.load_state_dict({"state": state, "param_groups": old["param_groups"]})
    return sub, opt


def train_on_features(
    model: LSTMWorldModel,
    optimizer: torch.optim.Optimizer,
    x: torch.Tensor,
    y: torch.Tensor,
    *,
    grad_clip: float | None = None,
    open_loop: tuple[torch.Tensor, torch.Tensor, float] | None = None,
) -> torch.Tensor:
    """One update on normalised feature tensors: the step :func:`fit` takes for each batch.

    The loss is RNNLIB's ``1/2 sum_t sum_d (y - y')^2`` of each sequence (the
    errors of :meth:`LSTMWorldModel.sequence_sse_features`, fused into the
    kernel where it runs), averaged over the batch and summed over the models
    of a stack, plus ``weight`` times the same loss of the free-running
    forecast when ``open_loop = (x_ctrl, p0, weight)`` is given. A small CPU
    model's step runs on one torch intra-op thread, the caller's count restored
    after (``curio.world_models._threads``; the numbers are the same).

    Args:
        model: a single model or a stack of ``M``.
        optimizer: over ``model``'s parameters.
        x: inputs ``[(M,) B, L, 19]`` (see :meth:`LSTMWorldModel.training_pairs`).
        y: targets ``[(M,) B, L, 6]``.
        grad_clip: clip each model's gradient norm.
        open_loop: ``(x_ctrl [(M,) B, L, 13], p0 [(M,) B, 6], weight)`` (see
            :meth:`LSTMWorldModel.open_loop_pairs`).

    Returns:
        the teacher-forced mean error ``E_i`` of the batch before the update: a scalar, or ``[M]``.

    Examples:
        >>> model = LSTMWorldModel(num_models=2)
        >>> opt = torch.optim.Adam(model.parameters(), lr=1e-2)
        >>> x, y = torch.randn(2, 4, 9, 19), torch.randn(2, 4, 9, 6)
        >>> before = train_on_features(model, opt, x, y)
        >>> bool((model.sequence_sse_features(x, y).mean(-1) < before).all())
        True
    """
    with single_intraop_thread(model.parameters()):
        per_seq = model.sequence_sse_features(x, y)  # [(M,) B], 1/(2L) sum
        loss = (per_seq * y.shape[-2]).mean(-1).sum()
        if open_loop is not None:
            x_ctrl, p0, weight = open_loop
            loss = loss + weight * (model.free_run_sse_features(x_ctrl, p0, y) * y.shape[-2]).mean(-1).sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip is not None:
            _clip_per_model(model, grad_clip)
        optimizer.step()
    return per_seq.detach().mean(-1)


def train_on_sequences(
    model: LSTMWorldModel,
    optimizer: torch.optim.Optimizer,
    batch: TensorDictBase,
    *,
    grad_clip: float | None = None,
    open_loop_weight: float = 0.0,
) -> torch.Tensor:
    """One forward and backward pass and one update on a batch of trajectories.

    Args:
        model: a model with a fitted normalisation (single, or a stack of ``M``).
        optimizer: over ``model``'s parameters.
        batch: trajectories ``[B, T]`` (``[M, B, T]`` for a stack; ``[B, T]`` is then shared).
        grad_clip: clip each model's gradient norm.
        open_loop_weight: weight of the free-running loss (see :class:`TrainConfig`);
            it needs the commanded effector path ``("next", "effector_target")``.

    Returns:
        the (teacher-forced) mean error ``E_i`` of the batch *before* the update (normalised units):
        a scalar, or ``[M]`` for a stack.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(4, T=11)
        >>> model = LSTMWorldModel(); model.fit_normalization(data)
        >>> opt = torch.optim.Adam(model.parameters(), lr=1e-2)
        >>> train_on_sequences(model, opt, data[:1]).shape
        torch.Size([])
    """
    x, y = model.training_pairs(batch)
    ol = None
    if open_loop_weight > 0:
        x_ctrl, p0, _ = model.open_loop_pairs(batch)
        ol = (x_ctrl, p0, float(open_loop_weight))
    return train_on_features(model, optimizer, x, y, grad_clip=grad_clip, open_loop=ol)


def train_on_batches(
    model: LSTMWorldModel,
    optimizer: torch.optim.Optimizer,
    x: torch.Tensor,
    y: torch.Tensor,
    batches: torch.Tensor,
    *,
    grad_clip: float | None = None,
) -> torch.Tensor:
    """``k`` updates in a row, update ``i`` on the feature rows ``batches[i]``: ``k`` calls of :func:`train_on_features`.

    The numbers are those of ``train_on_features(model, optimizer, x[batches[i]],
    y[batches[i]], grad_clip=grad_clip)`` for ``i = 0 .. k-1``, bit for bit;
    what does not change between updates is done once: the ``k`` batches are
    gathered into one tensor, the arguments checked and the torch intra-op
    thread set once. A replayed push's features are built once however many
    of the ``k`` batches hold it (index ``x`` and ``y`` by the rows of the
    pushes the batches pick).

    Args:
        model: a single model (not a stack).
        optimizer: over ``model``'s parameters.
        x: normalised inputs ``[N, L, 19]`` of the pushes the batches pick from
            (see :meth:`LSTMWorldModel.training_pairs`).
        y: normalised targets ``[N, L, 6]``.
        batches: row indices into ``x`` and ``y``, ``[k, B]`` (an integer tensor).
        grad_clip: clip the gradient norm to this.

    Returns:
        each batch's teacher-forced mean error ``E_i`` before its update, ``[k]``.

    Raises:
        ValueError: ``model`` is a stack, ``x`` and ``y`` do not hold the same
            ``N`` sequences of ``L`` steps, or ``batches`` is not ``[k, B]``
            integer row indices in ``[0, N)``.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(6, T=11)
        >>> model = LSTMWorldModel(); model.fit_normalization(data)
        >>> opt = make_optimizer(model)
        >>> x, y = model.training_pairs(data)
        >>> train_on_batches(model, opt, x, y, torch.tensor([[5, 0, 1], [5, 2, 3]]), grad_clip=1.0).shape
        torch.Size([2])
    """
    if model.num_models is not None:
        raise ValueError(f"train_on_batches: model must be a single model, got a stack of {model.num_models}")
    if not isinstance(x, torch.Tensor) or not isinstance(y, torch.Tensor) or x.dim() != 3 or y.dim() != 3 \
            or x.shape[:2] != y.shape[:2]:
        raise ValueError(f"train_on_batches: x and y must be [N, L, F] tensors of the same N and L, got "
                         f"{tuple(getattr(x, 'shape', ()))} and {tuple(getattr(y, 'shape', ()))}")
    if not isinstance(batches, torch.Tensor) or batches.dim() != 2 or batches.dtype.is_floating_point \
            or batches.dtype == torch.bool or batches.numel() == 0:
        raise ValueError(f"train_on_batches: batches must be integer row indices [k, B] (k, B >= 1), got "
                         f"{getattr(batches, 'dtype', type(batches).__name__)} of shape {tuple(getattr(batches, 'shape', ()))}")
    if int(batches.min()) < 0 or int(batches.max()) >= x.shape[0]:
        raise ValueError(f"train_on_batches: batches must index rows in [0, {x.shape[0]}), got values in "
                         f"[{int(batches.min())}, {int(batches.max())}]")
    k, b = batches.shape
    flat = batches.reshape(-1).to(x.device)
    xs = x.index_select(0, flat).view(k, b, *x.shape[1:])
    ys = y.index_select(0, flat).view(k, b, *y.shape[1:])
    steps = y.shape[-2]
    errors = torch.empty(k, dtype=x.dtype, device=x.device)
    with single_intraop_thread(model.parameters()):
        for i in range(k):
            per_seq = model.sequence_sse_features(xs[i], ys[i])
            loss = (per_seq * steps).mean(-1)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip is not None:
                _clip_per_model(model, grad_clip)
            optimizer.step()
            errors[i] = per_seq.detach().mean(-1)
    return errors


class WorldModelTrainer:
    """A model and its optimiser, updated one batch of trajectories at a time.

    Args:
        model: a model with a fitted normalisation.
        config: optimiser settings (default :class:`TrainConfig`).
        optimizer: an optimiser to use instead of the one ``config`` names.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(4, T=11)
        >>> model = LSTMWorldModel(); model.fit_normalization(data)
        >>> trainer = WorldModelTrainer(model)
        >>> before = trainer.step(data)
        >>> trainer.errors(data).shape
        torch.Size([4])
    """

    def __init__(
        self,
        model: LSTMWorldModel,
        config: TrainConfig | None = None,
        optimizer: torch.optim.Optimizer | None = None,
    ) -> None:
        model.features.check_fitted()
        self.model = model
        self.config = config or TrainConfig()
        self.optimizer = optimizer or make_optimizer(model, self.config)

    def step(self, batch: TensorDictBase) -> torch.Tensor:
        """One update on ``batch``; returns its error before the update (see :func:`train_on_sequences`)."""
        return train_on_sequences(
            self.model, self.optimizer, batch, grad_clip=self.config.grad_clip, open_loop_weight=self.config.open_loop_weight
        )

    def errors(self, batch: TensorDictBase) -> torch.Tensor:
        """Per-sequence errors ``E_i`` of ``batch`` (``[N]`` or ``[M, N]``), no update."""
        return sequence_errors(self.model, batch)


@dataclasses.dataclass
class FitResult:
    """What :func:`fit` did; per-model entries are lists (one item for a single model).

    Attributes:
        best_epoch: epoch (1-based) of each model's best test error.
        best_test_avg_sse: each model's (one-step) test Avg SSE at its best epoch.
        stopped_epoch: last epoch each model counted before its early stop (or the cap).
        epochs_run: epochs run in all (a stack runs until every member stopped).
        history: one dict per epoch: ``epoch``, ``train_loss`` and ``test_avg_sse`` (lists over models;
            NaN for a stack member after its stop, when it is no longer trained).
    """

    best_epoch: list[int]
    best_test_avg_sse: list[float]
    stopped_epoch: list[int]
    epochs_run: int
    history: list[dict[str, Any]]

    def curve(self, k: int = 0) -> list[dict[str, float]]:
        """The learning curve of model ``k`` up to its stop: epoch, train loss, test Avg SSE, best so far."""
        rows, best = [], math.inf
        for h in self.history:
            if h["epoch"] > self.stopped_epoch[k]:
                break
            best = min(best, h["test_avg_sse"][k])
            row = {"epoch": h["epoch"], "train_avg_sse": h["train_loss"][k], "test_avg_sse": h["test_avg_sse"][k], "best_test_avg_sse": best}
            if "test_open_loop_sse" in h:
                row["test_open_loop_sse"] = h["test_open_loop_sse"][k]
            rows.append(row)
        return rows


def _check_fit_args(model, config, generator, logger, log_prefix, progress, fit_normalization) -> None:
    """Raises a ``ValueError`` naming the first :func:`fit` argument of the wrong type."""
    if not isinstance(model, LSTMWorldModel):
        raise ValueError(f"fit: model must be an LSTMWorldModel, got {type(model).__name__}")
    if config is not None and not isinstance(config, TrainConfig):
        raise ValueError(f"fit: config must be a TrainConfig or None, got {type(config).__name__}")
    if generator is not None and (not isinstance(generator, torch.Generator) or generator.device.type != "cpu"):
        raise ValueError(f"fit: generator must be a CPU torch.Generator or None, got {generator!r}")
    if logger is not None and not callable(getattr(logger, "log_scalar", None)):
        raise ValueError(f"fit: logger must have a log_scalar(name, value, step) method, got {type(logger).__name__}")
    if not isinstance(log_prefix, str):
        raise ValueError(f"fit: log_prefix must be a str, got {log_prefix!r}")
    for name, v in (("progress", progress), ("fit_normalization", fit_normalization)):
        if not isinstance(v, bool):
            raise ValueError(f"fit: {name} must be a bool, got {v!r}")


def fit(
    model: LSTMWorldModel,
    train: TensorDictBase,
    test: TensorDictBase,
    config: TrainConfig | None = None,
    *,
    generator: torch.Generator | None = None,
    logger: Any | None = None,
    log_prefix: str = "",
    progress: bool = True,
    fit_normalization: bool = True,
    device: torch.device | str | None = None,
) -> FitResult:
    """Trains ``model`` by Algorithm 1 and leaves it holding its best weights.

    Everything the training and the test evaluation compute lives on the
    model's device (``train`` and ``test`` may stay on the CPU: each is moved
    there once). The shuffles and the input noise are drawn on the CPU from
    ``generator`` and moved, so that a seed gives the same run on every device.
    A small CPU model trains on one torch intra-op thread (the calling
    thread's count is restored on return; the numbers do not depend on it:
    ``curio.world_models._threads``).

    A stack trains as one computation, of the members that have not stopped
    yet: a member that stops leaves it, so the epochs after the first stops
    cost less. Members never mix, so each trains as it would in the whole
    stack: bit for bit where every batch holds at least 4 sequences (the lane
    kernel); a smaller batch (the last of an epoch, say) takes the
    per-sequence path, whose batched torch ops may round differently for
    another number of models (in the last bits).

    Args:
        model: a single model, or a stack of ``M`` (trained as one computation).
        train: training trajectories ``[N, T]`` (``[M, N, T]`` for a stack: one set per member).
        test: test trajectories, same layout.
        config: optimiser and stopping settings. Its fields that build a model (``hidden_size``,
            ``peephole``, ``residual``, ``normalization``, ``init_range``, ``compile``, ``backend``) are
            not applied to ``model``: build the model from the same config with :func:`make_world_model`.
        generator: the random source of the shuffles.
        logger: a torchrl logger (``log_scalar(name, value, step)``), or ``None``.
        log_prefix: prefix of the logged names.
        progress: show a tqdm bar over epochs.
        fit_normalization: fit the normalisation on ``train`` first (else it must be fitted).
        device: move the model there first (``None``: train where it is).

    Returns:
        a :class:`FitResult`.

    Raises:
        ValueError: an argument of the wrong type, shape or range, or data with NaN
            or infinite values (the message names it).

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(12, T=11)
        >>> model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
        >>> res = fit(model, data[:8], data[8:], make_train_config(max_epochs=2), progress=False)
        >>> res.epochs_run, len(res.curve(0))
        (2, 2)
    """
    _check_fit_args(model, config, generator, logger, log_prefix, progress, fit_normalization)
    config = config or TrainConfig()
    if device is not None:
        try:
            device = torch.device(device)
        except (RuntimeError, TypeError) as err:
            raise ValueError(f"fit: device must be a torch.device or a device string, got {device!r}") from err
        model.to(device)
    with single_intraop_thread(model.parameters()):
        return _fit(model, train, test, config, generator=generator, logger=logger, log_prefix=log_prefix,
                    progress=progress, fit_normalization=fit_normalization)


def _fit(
    model: LSTMWorldModel,
    train: TensorDictBase,
    test: TensorDictBase,
    config: TrainConfig,
    *,
    generator: torch.Generator | None,
    logger: Any | None,
    log_prefix: str,
    progress: bool,
    fit_normalization: bool,
) -> FitResult:
    """:func:`fit` after its arguments are checked and the model is on its device."""
    dev = model.device
    M = model.num_models
    lead = 0 if M is None else 1
    for name, d in (("train", train), ("test", test)):
        if not isinstance(d, TensorDictBase) or d.batch_dims not in (2, 2 + lead):
            raise ValueError(f"fit: {name} must be a TensorDict [N, T]{' or [M, N, T]' if lead else ''}, got {getattr(d, 'batch_size', type(d))}")
    if fit_normalization:
        m, e, p = model.trajectory_tensors(train)
        if M is not None and train.batch_dims == 2:
            m, e, p = (t.unsqueeze(0).expand(M, *t.shape) for t in (m, e, p))
        model.features.fit(m, e, p)
    model.features.check_fitted()
    x_tr, y_tr = model.training_pairs(train)
    x_te, y_te = model.training_pairs(test)
    use_ol = config.open_loop_weight > 0
    c_tr, p0_tr = (model.open_loop_pairs(train)[:2]) if use_ol else (x_tr, x_tr)
    c_te, p0_te = (model.open_loop_pairs(test)[:2]) if use_ol else (x_te, x_te)
    if M is None:
        x_tr, y_tr, x_te, y_te, c_tr, p0_tr, c_te, p0_te = (
            t.unsqueeze(0) for t in (x_tr, y_tr, x_te, y_te, c_tr, p0_tr, c_te, p0_te)
        )
    Mx, N = x_tr.shape[:2]
    if N < 1 or x_te.shape[1] < 1:
        raise ValueError("fit: train and test must each hold at least one sequence")
    for name, t in (("train", x_tr), ("train", y_tr), ("test", x_te), ("test", y_te)):
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"fit: {name} holds NaN or infinite values (after normalisation)")
    optimizer = make_optimizer(model, config)
    best = torch.full((Mx,), math.inf, device=dev)  # the selection criterion
    best_sse = torch.full((Mx,), math.inf, device=dev)  # the one-step test Avg SSE at the best criterion
    best_epoch = [0] * Mx
    stopped = [0] * Mx
    since = torch.zeros(Mx, dtype=torch.long, device=dev)
    active = torch.ones(Mx, dtype=torch.bool, device=dev)
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    history: list[dict[str, Any]] = []
    # A stack trains only its members that have not stopped: once some stop, ``work`` is the stack of the others
    # (``LSTMWorldModel.select``) with their optimiser state, and ``members`` their indices. The members never
    # mix, the shuffles and the noise are still drawn for all of them, and the optimisers act element by element,
    # so each member trains as in the whole stack (to rounding on the per-sequence path: see the docstring).
    work, members = model, torch.arange(Mx, device=dev)
    # without the open-loop loss, c_* and p0_* only stand in for x_*: they are not carried (nor selected)
    carried = (x_tr, y_tr, x_te, y_te, c_tr, p0_tr, c_te, p0_te) if use_ol else (x_tr, y_tr, x_te, y_te)
    tensors = tuple(t.contiguous() for t in carried)
    bar = tqdm(range(1, config.max_epochs + 1), desc=log_prefix.rstrip("/") or "train", disable=not progress, leave=False)
    epoch = 0
    for epoch in bar:
        if M is not None and len(members) > int(active.sum()):
            keep = active[members].nonzero().flatten()
            work, optimizer = _select_members(work, optimizer, keep, config)
            members = members[keep]
            tensors = tuple(t.index_select(0, keep) for t in tensors)
        wx_tr, wy_tr, wx_te, wy_te = tensors[:4]
        wc_tr, wp0_tr, wc_te, wp0_te = tensors[4:] if use_ol else (None,) * 4
        Mw = len(members)
        rows = torch.arange(Mw, device=dev).unsqueeze(1) * N  # batch b of member m: rows m * N + perm[m, b]
        work.train()
        perm = torch.argsort(torch.rand(Mx, N, generator=generator), dim=1).to(dev)[members]
        train_err = torch.full((Mx,), math.nan, device=dev)
        train_err[members] = 0.0
        for start in range(0, N, config.batch_size):
            idx = perm[:, start : start + config.batch_size]
            flat = (rows + idx).reshape(-1)
            xb, yb = _rows(wx_tr, flat, Mw), _rows(wy_tr, flat, Mw)
            if config.input_noise > 0:
                xb = xb.clone()
                p0 = model.layout.motor_dim + model.layout.effector_dim
                noise = torch.randn((Mx, *xb.shape[1:-1], xb.shape[-1] - p0), generator=generator, dtype=xb.dtype)
                xb[..., p0:] += config.input_noise * noise.to(dev)[members]
            ol = None
            if use_ol:
                ol = (_rows(wc_tr, flat, Mw), _rows(wp0_tr, flat, Mw), config.open_loop_weight)
            if M is None:
                xb, yb = xb[0], yb[0]
                if ol is not None:
                    ol = (ol[0][0], ol[1][0], ol[2])
            err = train_on_features(work, optimizer, xb, yb, grad_clip=config.grad_clip, open_loop=ol)
            train_err[members] += err.reshape(Mw) * idx.shape[1]
        train_err /= N
        if config.lr_decay != 1.0:
            for group in optimizer.param_groups:
                group["lr"] *= config.lr_decay
        work.eval()
        test_err = torch.full((Mx,), math.nan, device=dev)
        test_ol = torch.full((Mx,), math.nan, device=dev)
        with torch.no_grad():
            err = work.sequence_sse_features(wx_te[0] if M is None else wx_te, wy_te[0] if M is None else wy_te)
            test_err[members] = err.reshape(Mw, -1).mean(-1)
            crit = test_err
            if use_ol:
                test_ol[members] = work.free_run_sse_features(
                    wc_te[0] if M is None else wc_te, wp0_te[0] if M is None else wp0_te, wy_te[0] if M is None else wy_te
                ).reshape(Mw, -1).mean(-1)
                crit = test_err + config.open_loop_weight * test_ol
        crit = torch.nan_to_num(crit, nan=math.inf)  # NaN: a diverged model, or a member that has stopped
        improved = (crit < best) & active
        if bool(improved.any()):
            best = torch.where(improved, crit, best)
            best_sse = torch.where(improved, test_err, best_sse)
            state = work.state_dict()
            if M is None:
                best_state = {k: v.detach().clone() for k, v in state.items()}
            else:
                local = improved[members]
                for k, v in state.items():
                    best_state[k][members[local]] = v.detach()[local]
            for k in improved.nonzero().flatten().tolist():
                best_epoch[k] = epoch
        since = torch.where(improved, torch.zeros_like(since), since + 1)
        for k in range(Mx):
            if active[k]:
                stopped[k] = epoch
        active &= since < config.patience
        row = {"epoch": epoch, "train_loss": train_err.tolist(), "test_avg_sse": test_err.tolist()}
        if use_ol:
            row["test_open_loop_sse"] = test_ol.tolist()
        history.append(row)
        if logger is not None:
            for k in range(Mx):
                if stopped[k] == epoch:
                    suffix = f"_{k}" if M is not None else ""
                    logger.log_scalar(f"{log_prefix}train_avg_sse{suffix}", float(train_err[k]), step=epoch)
                    logger.log_scalar(f"{log_prefix}test_avg_sse{suffix}", float(test_err[k]), step=epoch)
        bar.set_postfix(best=f"{float(best.min()):.4g}", active=int(active.sum()))
        if not bool(active.any()):
            break
    bar.close()
    model.load_state_dict(best_state)
    return FitResult(
        best_epoch=best_epoch,
        best_test_avg_sse=best_sse.tolist(),
        stopped_epoch=stopped,
        epochs_run=epoch,
        history=history,
    )
