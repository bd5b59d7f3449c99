"""Errors of the world model: the paper's SSE, physical units, and open-loop forecasts.

The paper's error (its eq. 5) for a sequence ``i`` of ``n_i`` predictions is
``E_i = 1/(2 n_i) sum_t sum_d (y - y')^2`` in normalised units; "Avg SSE" is the
mean of ``E_i`` over the test sequences (``original-setup.md``). The same
predictions are also scored in physical units: the mean Euclidean position
error (mm) and the mean absolute Euler-angle error (degrees, each difference
wrapped to [-180, 180]).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase

from ._model import LSTMWorldModel, NestedKey
from ._sse import sse_per_sequence

__all__ = [
    "sse_per_sequence",
    "sequence_errors",
    "baseline_sequence_errors",
    "pose_errors",
    "evaluate_one_step",
    "open_loop_forecast",
    "evaluate_open_loop",
]


def sequence_errors(model: LSTMWorldModel, batch: TensorDictBase) -> torch.Tensor:
    """One-step (teacher-forced) error ``E_i`` of every sequence, in normalised units.

    Args:
        model: a fitted model (single, or a stack of ``M``).
        batch: trajectories ``[N, T]`` (shared by all models of a stack) or ``[M, N, T]``.

    Returns:
        ``[N]``, or ``[M, N]`` for a stack.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(6, T=11)
        >>> model = LSTMWorldModel(); model.fit_normalization(data)
        >>> sequence_errors(model, data).shape
        torch.Size([6])
    """
    with torch.no_grad():
        x, y = model.training_pairs(batch)
        return model.sequence_sse_features(x, y)


def baseline_sequence_errors(model: LSTMWorldModel, batch: TensorDictBase) -> torch.Tensor:
    """``E_i`` of the "nothing moves" predictor ``p_{t+1} = p_t`` in the model's normalised units."""
    with torch.no_grad():
        x, y = model.training_pairs(batch)
        L = model.layout
        return sse_per_sequence(x[..., L.motor_dim + L.effector_dim :], y)


def pose_errors(prediction: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """Physical errors of 6-D poses ``[.., 6]`` (metres, radians): ``position_mm`` and ``angle_deg``.

    Returns per-pose tensors (the leading shape); average them as needed.

    Examples:
        >>> err = pose_errors(torch.tensor([[0.003, 0.004, 0, 0, 0, 6.2]]), torch.zeros(1, 6))
        >>> round(float(err["position_mm"]), 3), round(float(err["angle_deg"]), 2)
        (5.0, 1.59)
    """
    if prediction.shape != target.shape or prediction.shape[-1] != 6:
        raise ValueError(f"pose_errors: poses must both be [.., 6], got {tuple(prediction.shape)} and {tuple(target.shape)}")
    pos = (prediction[..., :3] - target[..., :3]).norm(dim=-1) * 1000.0
    d = prediction[..., 3:] - target[..., 3:]
    d = torch.remainder(d + math.pi, 2 * math.pi) - math.pi
    return {"position_mm": pos, "angle_deg": torch.rad2deg(d.abs()).mean(-1)}


def _expand_for(model: LSTMWorldModel, t: torch.Tensor, nd: int) -> torch.Tensor:
    if model.num_models is not None and t.dim() == nd:
        return t.unsqueeze(0).expand(model.num_models, *t.shape)
    return t


def evaluate_one_step(model: LSTMWorldModel, batch: TensorDictBase) -> dict[str, float]:
    """The one-step (teacher-forced) errors of a single model on test trajectories ``[N, T]``.

    Returns:
        ``avg_sse``, ``std_sse`` (normalised units), ``baseline_avg_sse`` (nothing
        moves), ``ratio_to_baseline``, ``position_mm``, ``angle_deg`` and the
        baseline's ``baseline_position_mm`` / ``baseline_angle_deg``.
    """
    if model.num_models is not None:
        raise ValueError("evaluate_one_step: pass a single model (use model.member(k) for a stack)")
    errs = sequence_errors(model, batch)
    base = baseline_sequence_errors(model, batch)
    with torch.no_grad():
        x, _ = model.training_pairs(batch)
        pred = model.features.denormalize("polyflap", model.forward_features(x)[0])
    _, _, p = model.trajectory_tensors(batch)
    pe = pose_errors(pred, p[:, 1:])
    be = pose_errors(p[:, :-1], p[:, 1:])
    avg, b = float(errs.mean()), float(base.mean())
    return {
        "avg_sse": avg,
        "std_sse": float(errs.std(correction=0)),
        "baseline_avg_sse": b,
        "ratio_to_baseline": avg / b if b > 0 else math.inf,
        "position_mm": float(pe["position_mm"].mean()),
        "angle_deg": float(pe["angle_deg"].mean()),
        "baseline_position_mm": float(be["position_mm"].mean()),
        "baseline_angle_deg": float(be["angle_deg"].mean()),
    }


def open_loop_forecast(
    model: LSTMWorldModel,
    batch: TensorDictBase,
    *,
    effector_key: NestedKey = ("next", "effector_target"),
) -> torch.Tensor:
    """Forecasts whole polyflap trajectories from the motor command and the commanded path only.

    The model starts from the true ``p_0`` and is fed its own predictions:
    ``f_0 = [m, e*_0, p_0]``, ``f_t = [0, e*_t, p^_t]``, where ``e*`` is the commanded
    effector pose (``effector_key``), never the measured one. Runs as one pass of
    :meth:`LSTMWorldModel.free_run_features` (equal to stepping the model one
    step at a time and feeding each prediction back).

    Args:
        model: a fitted model (single or a stack).
        batch: trajectories ``[N, T]`` (or ``[M, N, T]`` for a stack).
        effector_key: the commanded effector pose.

    Returns:
        predicted poses ``[(M,) N, T, 6]`` (metres / radians); index 0 is the true p_0.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(3, T=11)
        >>> model = LSTMWorldModel(); model.fit_normalization(data)
        >>> open_loop_forecast(model, data).shape
        torch.Size([3, 11, 6])
    """
    model.features.check_fitted()
    motor, _, poses = model.trajectory_tensors(batch)
    target = batch.get(effector_key, None)
    if target is None:
        raise ValueError(f"open_loop_forecast: batch has no commanded effector key {effector_key!r}")
    if not isinstance(target, torch.Tensor) or target.shape != poses.shape[:-1] + (model.layout.effector_dim,):
        raise ValueError(f"open_loop_forecast: batch[{effector_key!r}] must be {tuple(poses.shape[:-1])} + (6,), got {tuple(target.shape)}")
    target = target.to(poses.device, poses.dtype)
    motor, target, poses = _expand_for(model, motor, 2), _expand_for(model, target, 3), _expand_for(model, poses, 3)
    feats = model.features
    k = model.layout.motor_dim + model.layout.effector_dim
    with torch.no_grad():
        # one free-running pass (the same loop the open-loop training loss uses)
        x_ctrl = feats.inputs(motor, target[..., :-1, :], poses[..., :-1, :])[..., :k]
        p0 = poses[..., 0, :]
        pred = model.free_run_features(x_ctrl, feats.normalize("polyflap", p0))
        return torch.cat([p0.unsqueeze(-2), feats.denormalize("polyflap", pred)], -2)


def evaluate_open_loop(
    model: LSTMWorldModel,
    batch: TensorDictBase,
    *,
    classify: Callable[[torch.Tensor], Sequence[str]],
    effector_key: NestedKey = ("next", "effector_target"),
) -> dict[str, object]:
    """Scores open-loop forecasts of a single model on test trajectories ``[N, T]``.

    Args:
        model: a fitted single model.
        batch: test trajectories.
        classify: maps poses ``[N, T, 6]`` to labels such as ``"slide" | "flip" | "none"``:
            for the push :func:`curio.envs.classify_outcomes`, for synthetic
            pushes :func:`~curio.world_models.synthetic_classify_outcomes` (an
            argument, so that this package needs no physics engine).
        effector_key: the commanded effector pose.

    Returns:
        ``final_position_mm``, ``final_angle_deg`` (means over pushes),
        ``affordance_accuracy`` (share of pushes whose forecast label matches the
        true one), ``true_labels``, ``predicted_labels`` and ``forecast`` (the poses).
    """
    if model.num_models is not None:
        raise ValueError("evaluate_open_loop: pass a single model (use model.member(k) for a stack)")
    if not callable(classify):
        raise ValueError(f"classify must be a callable (poses [N, T, 6] -> labels), got {type(classify).__name__}")
    forecast = open_loop_forecast(model, batch, effector_key=effector_key)
    _, _, poses = model.trajectory_tensors(batch)
    err = pose_errors(forecast[:, -1], poses[:, -1])
    true_labels = list(classify(poses.cpu()))
    pred_labels = list(classify(forecast.cpu()))
    acc = sum(a == b for a, b in zip(true_labels, pred_labels)) / max(len(true_labels), 1)
    return {
        "final_position_mm": float(err["position_mm"].mean()),
        "final_angle_deg": float(err["angle_deg"].mean()),
        "affordance_accuracy": acc,
        "true_labels": true_labels,
        "predicted_labels": pred_labels,
        "forecast": forecast,
    }
