"""n-fold cross-validation of the world model over dataset sizes (the paper's section 5, Fig. 4).

A dataset of ``n`` sequences is split into ``folds`` disjoint test sets of
``n // folds`` sequences (a remainder is dropped, as in the authors' code);
fold ``k`` trains on the other folds and tests on its own. All folds of one size
train as one stacked model (:class:`LSTMWorldModel` with ``num_models=folds``),
each with its own normalisation fitted on its own training data.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from tensordict import TensorDictBase

from ._model import LSTMWorldModel
from ._training import FitResult, TrainConfig, fit, make_world_model

__all__ = ["kfold_indices", "CVResult", "cross_validate"]


def kfold_indices(n: int, folds: int, *, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Random equal folds of ``range(n)``.

    Args:
        n: number of sequences.
        folds: number of folds (2 <= folds <= n).
        generator: random source of the permutation.

    Returns:
        ``(train [folds, n_used - s], test [folds, s])`` index tensors with
        ``s = n // folds`` and ``n_used = folds * s``; the test sets are disjoint
        and together cover the ``n_used`` sequences kept.

    Examples:
        >>> tr, te = kfold_indices(10, 3, generator=torch.Generator().manual_seed(0))
        >>> tr.shape, te.shape, len(set(te.flatten().tolist()))
        (torch.Size([3, 6]), torch.Size([3, 3]), 9)
    """
    if not isinstance(folds, int) or folds < 2:
        raise ValueError(f"kfold_indices: folds must be an int >= 2, got {folds!r}")
    if not isinstance(n, int) or n < folds:
        raise ValueError(f"kfold_indices: n must be an int >= folds ({folds}), got {n!r}")
    s = n // folds
    perm = torch.randperm(n, generator=generator)[: folds * s].view(folds, s)
    test = perm
    train = torch.stack([torch.cat([perm[j] for j in range(folds) if j != k]) for k in range(folds)])
    return train, test


@dataclasses.dataclass
class CVResult:
    """The outcome of :func:`cross_validate` for one dataset.

    Attributes:
        fold_sse: best test Avg SSE of each fold (normalised units).
        mean_sse: mean of ``fold_sse``.
        std_sse: standard deviation of ``fold_sse`` (population).
        fit: the :class:`FitResult` of the stacked run (learning curves per fold).
        model: the trained stack (``num_models = folds``), each member at its best.
        train_index: ``[folds, n_train]`` indices into the dataset.
        test_index: ``[folds, n_test]`` indices into the dataset.
    """

    fold_sse: list[float]
    mean_sse: float
    std_sse: float
    fit: FitResult
    model: LSTMWorldModel
    train_index: torch.Tensor
    test_index: torch.Tensor

    @property
    def best_fold(self) -> int:
        """The fold with the lowest test error."""
        return min(range(len(self.fold_sse)), key=self.fold_sse.__getitem__)

    def summary(self) -> dict[str, Any]:
        """``{"mean_sse", "std_sse", "folds": [...], "best_epoch", "stopped_epoch"}`` (JSON-ready)."""
        return {
            "mean_sse": self.mean_sse,
            "std_sse": self.std_sse,
            "folds": self.fold_sse,
            "best_epoch": self.fit.best_epoch,
            "stopped_epoch": self.fit.stopped_epoch,
        }


def cross_validate(
    data: TensorDictBase,
    folds: int = 10,
    config: TrainConfig | None = None,
    *,
    generator: torch.Generator | None = None,
    logger: Any | None = None,
    log_prefix: str = "",
    progress: bool = True,
    device: torch.device | str | None = None,
    **model_kwargs: Any,
) -> CVResult:
    """Trains ``folds`` models at once, one per fold, and scores each on its held-out fold.

    Args:
        data: trajectories ``[n, T]``.
        folds: number of folds.
        config: the training settings.
        generator: random source of the folds, the initial weights and the shuffles.
        logger: a torchrl logger for the learning curves.
        log_prefix: prefix of the logged names.
        progress: show a progress bar.
        device: where the stacked model trains (``None``: the default device).
        **model_kwargs: extra :class:`LSTMWorldModel` arguments (keys).

    Examples:
        >>> from curio.world_models import make_synthetic_pushes, make_train_config
        >>> res = cross_validate(make_synthetic_pushes(6, T=9), folds=2,
        ...     config=make_train_config(max_epochs=2), generator=torch.Generator().manual_seed(0), progress=False)
        >>> len(res.fold_sse), res.model.num_models
        (2, 2)
    """
    if not isinstance(data, TensorDictBase) or data.batch_dims != 2:
        raise ValueError(f"cross_validate: data must be a TensorDict [n, T], got {getattr(data, 'batch_size', type(data))}")
    config = config or TrainConfig()
    train_idx, test_idx = kfold_indices(data.batch_size[0], folds, generator=generator)
    model = make_world_model(config, num_models=folds, generator=generator, device=device, **model_kwargs)
    result = fit(
        model, data[train_idx], data[test_idx], config, generator=generator, logger=logger, log_prefix=log_prefix, progress=progress
    )
    sse = torch.tensor(result.best_test_avg_sse)
    return CVResult(
        fold_sse=sse.tolist(),
        mean_sse=float(sse.mean()),
        std_sse=float(sse.std(correction=0)),
        fit=result,
        model=model,
        train_index=train_idx,
        test_index=test_idx,
    )
