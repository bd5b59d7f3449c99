"""The LSTM world model of the pushing scenario and its offline training (paper sections 4-5).

A :class:`LSTMWorldModel` (a TensorDict module: a peephole LSTM and a linear
layer over the paper's features ``f_0 = [m, e_0, p_0]``, ``f_t = [0, e_t, p_t]``)
predicts the next polyflap pose; :func:`fit` trains it by Algorithm 1,
:func:`cross_validate` runs n-fold cross-validation with all folds as one
batched computation. The paper's section-5 experiment that writes Fig. 4 and
Figs. 8-9 on top of them is :func:`curio.experiments.run_cv_experiment`.

Examples:
    >>> import torch
    >>> from curio.world_models import LSTMWorldModel, make_synthetic_pushes, sequence_errors
    >>> data = make_synthetic_pushes(6, T=11)
    >>> model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    >>> model.fit_normalization(data)
    >>> sequence_errors(model, data).shape
    torch.Size([6])

Backends: ``LSTMWorldModel(backend=...)`` takes ``"auto"`` (default),
``"torch"`` or ``"native"``; :func:`available_backends` says which this
machine has. The native kernel is built by ``python -m curio.world_models.build_kernel``.
"""

from __future__ import annotations

from ._backends import available_backends, kernel_threads, set_kernel_threads
from ._checkpoint import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from ._crossval import CVResult, cross_validate, kfold_indices
from ._features import FeatureLayout, PushFeatures, trajectory_tensors
from ._metrics import (
    baseline_sequence_errors,
    evaluate_one_step,
    evaluate_open_loop,
    open_loop_forecast,
    pose_errors,
    sequence_errors,
    sse_per_sequence,
)
from ._layer import PeepholeLSTM
from ._model import LSTMWorldModel
from ._synthetic import make_synthetic_pushes, synthetic_classify_outcomes
from ._training import (
    PRESETS,
    FitResult,
    TrainConfig,
    WorldModelTrainer,
    fit,
    make_optimizer,
    make_train_config,
    make_world_model,
    train_on_features,
    train_on_batches,
    train_on_sequences,
)

__all__ = [
    "available_backends",
    "CHECKPOINT_FORMAT",
    "CVResult",
    "FeatureLayout",
    "FitResult",
    "LSTMWorldModel",
    "PRESETS",
    "PeepholeLSTM",
    "PushFeatures",
    "TrainConfig",
    "WorldModelTrainer",
    "baseline_sequence_errors",
    "cross_validate",
    "evaluate_one_step",
    "evaluate_open_loop",
    "fit",
    "kernel_threads",
    "kfold_indices",
    "load_checkpoint",
    "make_optimizer",
    "make_synthetic_pushes",
    "make_train_config",
    "make_world_model",
    "open_loop_forecast",
    "pose_errors",
    "save_checkpoint",
    "set_kernel_threads",
    "sequence_errors",
    "sse_per_sequence",
    "synthetic_classify_outcomes",
    "train_on_features",
    "train_on_sequences",
    "train_on_batches",
    "trajectory_tensors",
]
