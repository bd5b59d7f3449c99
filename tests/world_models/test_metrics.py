from __future__ import annotations

import math

import pytest
import torch

from curio.world_models import (
    LSTMWorldModel,
    baseline_sequence_errors,
    evaluate_one_step,
    evaluate_open_loop,
    make_synthetic_pushes,
    open_loop_forecast,
    pose_errors,
    sequence_errors,
    sse_per_sequence,
    synthetic_classify_outcomes,
)


def test_sse_formula():
    y = torch.zeros(2, 4, 3)
    t = torch.zeros(2, 4, 3)
    t[0, 1, 2] = 2.0  # one error of 2 in sequence 0: 1/(2*4) * 4
    assert sse_per_sequence(y, t).tolist() == [0.5, 0.0]
    with pytest.raises(ValueError):
        sse_per_sequence(y, t[:, :3])


def test_pose_errors_units_and_wrapping():
    a = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, math.pi - 0.01]])
    b = torch.tensor([[0.0, 0.03, 0.04, 0.0, 0.0, -math.pi + 0.01]])
    err = pose_errors(a, b)
    assert float(err["position_mm"]) == pytest.approx(50.0, rel=1e-5)
    assert float(err["angle_deg"]) == pytest.approx(math.degrees(0.02) / 3, rel=1e-3)


def test_baseline_and_evaluation():
    data = make_synthetic_pushes(8, T=12)
    model = LSTMWorldModel()
    model.fit_normalization(data)
    base = baseline_sequence_errors(model, data)
    assert base.shape == (8,) and bool((base >= 0).all())
    res = evaluate_one_step(model, data)
    assert res["avg_sse"] == pytest.approx(float(sequence_errors(model, data).mean()))
    assert res["ratio_to_baseline"] == pytest.approx(res["avg_sse"] / res["baseline_avg_sse"])


def test_open_loop_starts_at_true_pose_and_ignores_measured_poses():
    data = make_synthetic_pushes(4, T=12)
    model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    model.fit_normalization(data)
    f = open_loop_forecast(model, data)
    assert f.shape == (4, 12, 6)
    torch.testing.assert_close(f[:, 0], data["next", "polyflap_pose"][:, 0])
    changed = data.clone()
    changed["next", "polyflap_pose"][:, 1:] += 1.0
    changed["next", "effector_pose"] += 1.0
    torch.testing.assert_close(open_loop_forecast(model, changed), f)
    res = evaluate_open_loop(model, data, classify=synthetic_classify_outcomes)
    assert 0.0 <= res["affordance_accuracy"] <= 1.0 and len(res["predicted_labels"]) == 4
    with pytest.raises(ValueError, match="commanded effector"):
        open_loop_forecast(model, data, effector_key="nope")
