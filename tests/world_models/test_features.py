from __future__ import annotations

import pytest
import torch

from curio.world_models import FeatureLayout, PushFeatures, make_synthetic_pushes, trajectory_tensors


def test_layout_and_pairs():
    data = make_synthetic_pushes(10, T=12)
    feats = PushFeatures().fit_data(data)
    m, e, p = trajectory_tensors(data)
    x, y = feats.pairs(m, e, p)
    assert x.shape == (10, 11, 19) and y.shape == (10, 11, 6)
    torch.testing.assert_close(x[:, 0, :7], feats.normalize("motor", m))
    assert torch.all(x[:, 1:, :7] == 0)
    torch.testing.assert_close(x[:, :, 7:13], feats.normalize("effector", e[:, :-1]))
    torch.testing.assert_close(x[:, :, 13:], feats.normalize("polyflap", p[:, :-1]))
    torch.testing.assert_close(y, feats.normalize("polyflap", p[:, 1:]))
    torch.testing.assert_close(feats.denormalize("polyflap", y), p[:, 1:])


def test_standard_is_fitted_on_training_data_only():
    train, test = make_synthetic_pushes(30, T=12, seed=0), make_synthetic_pushes(30, T=12, seed=1)
    feats = PushFeatures().fit_data(train)
    m, e, p = trajectory_tensors(train)
    torch.testing.assert_close(feats.effector_loc, e.flatten(0, 1).mean(0))
    en = feats.normalize("effector", e).flatten(0, 1)
    assert torch.allclose(en.mean(0), torch.zeros(6), atol=1e-4)
    big = e.flatten(0, 1).std(0, correction=0) > 1e-2
    assert torch.allclose(en.std(0, correction=0)[big], torch.ones(int(big.sum())), atol=1e-4)
    # the test data did not move the statistics
    loc = feats.effector_loc.clone()
    _ = feats.pairs(*trajectory_tensors(test))
    assert torch.equal(loc, feats.effector_loc)


def test_minmax_maps_training_data_to_unit_interval():
    data = make_synthetic_pushes(30, T=12)
    feats = PushFeatures(kind="minmax").fit_data(data)
    _, e, _ = trajectory_tensors(data)
    en = feats.normalize("effector", e)
    assert float(en.max()) <= 1 + 1e-5 and float(en.min()) >= -1 - 1e-5
    spread = (e.amax((0, 1)) - e.amin((0, 1))) / 2 > 1e-2
    torch.testing.assert_close(en.amax((0, 1))[spread], torch.ones(int(spread.sum())))
    # [-1, 1], not [0, 1]: the smallest training value of every spread feature maps to -1
    assert int(spread.sum()) > 0
    torch.testing.assert_close(en.amin((0, 1))[spread], -torch.ones(int(spread.sum())))


def test_stacked_normalisation_per_member():
    a, b = make_synthetic_pushes(10, T=8, seed=0), make_synthetic_pushes(10, T=8, seed=5)
    stack = PushFeatures(num_models=2)
    m, e, p = (torch.stack([u, v]) for u, v in zip(trajectory_tensors(a), trajectory_tensors(b)))
    stack.fit(m, e, p)
    single = PushFeatures().fit_data(b)
    torch.testing.assert_close(stack.member(1).polyflap_scale, single.polyflap_scale)


def test_errors():
    data = make_synthetic_pushes(4, T=8)
    with pytest.raises(ValueError, match="kind"):
        PushFeatures(kind="zscore")  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="not fitted"):
        PushFeatures().pairs(*trajectory_tensors(data))
    bad = data.clone()
    bad["next", "effector_pose"][0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        trajectory_tensors(bad)
    with pytest.raises(ValueError, match="no motor command key"):
        trajectory_tensors(data, motor_key="nope")
    with pytest.raises(ValueError, match="must be"):
        trajectory_tensors(data, layout=FeatureLayout(motor_dim=8))
    with pytest.raises(ValueError, match="batch dims"):
        trajectory_tensors(data[:, 0])
