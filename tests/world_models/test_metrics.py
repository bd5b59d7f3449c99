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
    with pytest.raises(ValueError, match="prediction and target must both be"):
        sse_per_sequence(y, t[:, :3])


def test_pose_errors_units_and_wrapping():
    a = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, math.pi - 0.01]])
    b = torch.tensor([[0.0, 0.03, 0.04, 0.0, 0.0, -math.pi + 0.01]])
    err = pose_errors(a, b)
    assert float(err["position_mm"]) == pytest.approx(50.0, rel=1e-5)
    assert float(err["angle_deg"]) == pytest.approx(math.degrees(0.02) / 3, rel=1e-3)


def _hand_batch():
    """Two pushes of T = 4 steps: the polyflap of push 0 moves 1 cm along x per step, that of push 1 stays."""
    data = make_synthetic_pushes(2, T=4, noise=0.0)
    poses = torch.zeros(2, 4, 6)
    poses[:, :, :2] = 0.2
    poses[0, :, 0] += 0.01 * torch.arange(4.0)
    data["next", "polyflap_pose"] = poses
    return data


def _hand_model(data):
    """A seeded model whose polyflap normalisation is set by hand: loc 0, scale 1 cm."""
    model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    model.fit_normalization(data)
    model.features.polyflap_loc.zero_()
    model.features.polyflap_scale.fill_(0.01)
    return model


def test_baseline_and_evaluation():
    data = _hand_batch()
    model = _hand_model(data)
    # "nothing moves": every step of push 0 misses by 1 cm = 1 normalised unit in x, so E_0 = 1/(2*3) * 3 = 0.5
    base = baseline_sequence_errors(model, data)
    torch.testing.assert_close(base, torch.tensor([0.5, 0.0]))
    res = evaluate_one_step(model, data)
    assert res["baseline_avg_sse"] == pytest.approx(0.25)
    assert res["baseline_position_mm"] == pytest.approx(5.0, rel=1e-5)  # 10 mm per step of push 0, 0 for push 1
    assert res["baseline_angle_deg"] == 0.0
    assert res["avg_sse"] == pytest.approx(float(sequence_errors(model, data).mean()))
    assert res["ratio_to_baseline"] == pytest.approx(res["avg_sse"] / 0.25)


def test_open_loop_scores_the_last_forecast_pose_and_the_labels():
    data = _hand_batch()
    model = _hand_model(data)
    poses = data["next", "polyflap_pose"]

    def classify(q):  # push 0 always "a"; push 1 tells the true poses from any other
        return ["a", "true" if torch.equal(q[1], poses[1]) else "forecast"]

    res = evaluate_open_loop(model, data, classify=classify)
    forecast = res["forecast"]
    assert not torch.equal(forecast[1], poses[1])  # an untrained model does not forecast exactly
    err = pose_errors(forecast[:, -1], poses[:, -1])
    assert res["final_position_mm"] == pytest.approx(float(err["position_mm"].mean()))
    assert res["final_angle_deg"] == pytest.approx(float(err["angle_deg"].mean()))
    by_hand = 1000.0 * (forecast[:, -1, :3] - poses[:, -1, :3]).norm(dim=-1).mean()
    assert res["final_position_mm"] == pytest.approx(float(by_hand), rel=1e-5) and res["final_position_mm"] > 0
    assert res["true_labels"] == ["a", "true"] and res["predicted_labels"] == ["a", "forecast"]
    assert res["affordance_accuracy"] == 0.5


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
