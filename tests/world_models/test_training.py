from __future__ import annotations

import math
import os

import pytest
import torch

from curio.world_models import (
    FeatureLayout,
    WorldModelTrainer,
    baseline_sequence_errors,
    cross_validate,
    fit,
    kfold_indices,
    load_checkpoint,
    make_synthetic_pushes,
    make_train_config,
    make_world_model,
    save_checkpoint,
    sequence_errors,
)


def _g(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_training_lowers_test_error_by_a_large_factor():
    torch.manual_seed(0)
    train, test = make_synthetic_pushes(64, T=31, seed=0), make_synthetic_pushes(32, T=31, seed=1)
    cfg = make_train_config(max_epochs=25, batch_size=8, residual=False)
    model = make_world_model(cfg, generator=_g())
    model.fit_normalization(train)
    before = float(sequence_errors(model, test).mean())
    res = fit(model, train, test, cfg, generator=_g(), progress=False)
    after = float(sequence_errors(model, test).mean())
    assert after == pytest.approx(min(res.best_test_avg_sse), rel=1e-5)
    # measured: 73x (1.65 -> 0.0227); assert 30x
    assert before / after > 30


def test_residual_model_beats_the_nothing_moves_baseline():
    train, test = make_synthetic_pushes(64, T=31, seed=0), make_synthetic_pushes(32, T=31, seed=1)
    cfg = make_train_config(max_epochs=25, batch_size=8)
    model = make_world_model(cfg, generator=_g())
    fit(model, train, test, cfg, generator=_g(), progress=False)
    base = float(baseline_sequence_errors(model, test).mean())
    # measured: 0.0017 against a baseline of 0.0103 (6x); assert 3x
    assert float(sequence_errors(model, test).mean()) < base / 3


def test_early_stopping_stops_and_keeps_the_best():
    train, test = make_synthetic_pushes(8, T=9, seed=0), make_synthetic_pushes(4, T=9, seed=1)
    cfg = make_train_config(max_epochs=100, patience=3, lr=1e-12, grad_clip=None)
    model = make_world_model(cfg, generator=_g())
    res = fit(model, train, test, cfg, generator=_g(), progress=False)
    assert res.epochs_run == res.best_epoch[0] + 3 < 100
    assert res.stopped_epoch == [res.epochs_run]
    assert len(res.curve(0)) == res.epochs_run


def test_kfold_indices_are_disjoint_and_cover():
    train, test = kfold_indices(23, 5, generator=_g())
    assert test.shape == (5, 4) and train.shape == (5, 16)
    used = test.flatten().tolist()
    assert len(set(used)) == 20  # the remainder of 3 is dropped
    for k in range(5):
        assert set(train[k].tolist()).isdisjoint(test[k].tolist())
        assert set(train[k].tolist()) | set(test[k].tolist()) == set(used)
    with pytest.raises(ValueError, match=r"n must be an int >= folds \(5\), got 3"):
        kfold_indices(3, 5)


@pytest.mark.parametrize("backend", ["torch", "native"])
def test_stacked_folds_train_like_separate_runs(backend):
    # a stack gives the results of a loop over its members, each keeping its own best epoch
    from curio.world_models import available_backends

    if available_backends()[backend] != "available":
        pytest.skip(available_backends()[backend])
    data = make_synthetic_pushes(12, T=9, seed=0)
    tr_idx, te_idx = kfold_indices(12, 2, generator=_g())
    cfg = make_train_config(max_epochs=4, batch_size=6, backend=backend)  # full batch: the order does not matter
    stack = make_world_model(cfg, num_models=2, generator=_g(3))
    init = {k: v.clone() for k, v in stack.state_dict().items()}
    res = fit(stack, data[tr_idx], data[te_idx], cfg, generator=_g(), progress=False)
    for k in range(2):
        single = make_world_model(cfg)
        single.load_state_dict({n: v[k] for n, v in init.items()})
        r = fit(single, data[tr_idx[k]], data[te_idx[k]], cfg, generator=_g(), progress=False)
        assert r.best_test_avg_sse[0] == pytest.approx(res.best_test_avg_sse[k], rel=1e-4)
        assert r.best_epoch[0] == res.best_epoch[k]
        for n, v in single.state_dict().items():
            torch.testing.assert_close(v, stack.state_dict()[n][k], atol=1e-5, rtol=1e-4)


def test_a_stack_member_trains_the_same_whenever_the_others_stop():
    # fit trains only the members that have not stopped; a member's whole run (weights, best epoch, curve)
    # must not depend on when the others stop. Member 0 sees the same data in both stacks; the others differ,
    # and they stop at other epochs. Every batch holds 8 sequences (the lane kernel: bit for bit on every
    # number of models; batches under 4 take the per-sequence path, equal only to rounding).
    data = make_synthetic_pushes(60, T=9, seed=0)
    tr, te = data[:40], data[40:]
    others = make_synthetic_pushes(60, T=9, seed=1)
    cfg = make_train_config(max_epochs=30, patience=2, batch_size=8, input_noise=0.05, open_loop_weight=0.5)
    runs = []
    for mates in ((tr, te), (others[:40], others[40:])):
        train = torch.stack([tr, mates[0], mates[0]])
        test = torch.stack([te, mates[1], mates[1]])
        stack = make_world_model(cfg, num_models=3, generator=_g(3))
        res = fit(stack, train, test, cfg, generator=_g(), progress=False)
        runs.append((res, stack))
    (a, sa), (b, sb) = runs
    assert len(set(a.stopped_epoch)) > 1 and a.stopped_epoch[1:] != b.stopped_epoch[1:]  # stops at other epochs
    assert a.best_epoch[0] == b.best_epoch[0] and a.stopped_epoch[0] == b.stopped_epoch[0]
    assert a.best_test_avg_sse[0] == b.best_test_avg_sse[0] and a.curve(0) == b.curve(0)
    for n, v in sa.state_dict().items():
        assert torch.equal(v[0], sb.state_dict()[n][0]), n
    # after its stop a member is not trained: its history entries are NaN, its curve ends at its stop
    for res in (a, b):
        for k, stop in enumerate(res.stopped_epoch):
            assert len(res.curve(k)) == stop
            after = [h["test_avg_sse"][k] for h in res.history if h["epoch"] > stop]
            assert all(math.isnan(x) for x in after) and len(after) == res.epochs_run - stop


def test_cross_validate_is_deterministic():
    data = make_synthetic_pushes(12, T=9)
    cfg = make_train_config(max_epochs=2)
    a = cross_validate(data, 3, cfg, generator=_g(5), progress=False)
    b = cross_validate(data, 3, cfg, generator=_g(5), progress=False)
    assert a.fold_sse == b.fold_sse and torch.equal(a.test_index, b.test_index)
    assert a.model.num_models == 3 and len(a.summary()["folds"]) == 3


def test_trainer_step_on_one_trajectory():
    data = make_synthetic_pushes(3, T=15)
    model = make_world_model(generator=_g())
    model.fit_normalization(data)
    trainer = WorldModelTrainer(model, make_train_config(lr=1e-2))
    errs = [float(trainer.step(data[:1])) for _ in range(30)]
    assert errs[-1] < 0.5 * errs[0]
    assert trainer.errors(data).shape == (3,)


def test_checkpoint_round_trip_and_errors(tmp_path):
    data = make_synthetic_pushes(4, T=9)
    model = make_world_model(make_train_config(normalization="minmax"), generator=_g())
    model.fit_normalization(data)
    path = save_checkpoint(model, tmp_path / "sub" / "wm.pt", extra={"note": 1})
    loaded, extra = load_checkpoint(path, return_extra=True)
    assert extra == {"note": 1} and loaded.features.kind == "minmax" and loaded.residual == model.residual
    torch.testing.assert_close(sequence_errors(loaded, data), sequence_errors(model, data))
    with pytest.raises(ValueError, match="feature layout"):
        load_checkpoint(path, layout=FeatureLayout(motor_dim=3))
    with pytest.raises(FileNotFoundError, match="no checkpoint file at .*missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a curio tensor file"):
        load_checkpoint(bad)
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a"):
        load_checkpoint(tmp_path / "other.pt")
    assert not [p for p in os.listdir(tmp_path / "sub") if p.endswith(".tmp")]


def test_config_validation():
    with pytest.raises(ValueError, match="optimizer"):
        make_train_config(optimizer="rmsprop")
    with pytest.raises(ValueError, match="unknown fields"):
        make_train_config(learning_rate=1.0)
    with pytest.raises(ValueError, match="preset"):
        make_train_config("fast")
    p = make_train_config("paper")
    assert (p.optimizer, p.lr, p.momentum, p.batch_size, p.patience, p.init_range) == ("sgd", 1e-4, 0.9, 1, 20, 0.1)


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_train_on_batches_is_k_train_on_features_steps_bit_for_bit(optimizer):
    from curio.world_models import make_optimizer, train_on_batches, train_on_features

    data = make_synthetic_pushes(7, T=12, seed=3)
    cfg = make_train_config(optimizer=optimizer)
    first = make_world_model(cfg, generator=_g(1))
    first.fit_normalization(data)
    second = first.clone()
    x, y = first.training_pairs(data)
    batches = torch.tensor([[6, 0, 2], [6, 3, 3], [1, 5, 4]])
    opt = make_optimizer(first, cfg)
    looped = torch.stack([train_on_features(first, opt, x[b], y[b], grad_clip=0.05) for b in batches])
    at_once = train_on_batches(second, make_optimizer(second, cfg), x, y, batches, grad_clip=0.05)
    assert torch.equal(at_once, looped)
    for p, q in zip(first.parameters(), second.parameters()):
        assert torch.equal(p, q)
    assert not torch.equal(first.head.weight, make_world_model(cfg, generator=_g(1)).head.weight)  # it trained


def test_make_optimizer_updates_all_parameters_at_once_with_the_per_parameter_numbers():
    from curio.world_models import make_optimizer

    for optimizer in ("adam", "sgd"):
        cfg = make_train_config(optimizer=optimizer, lr=1e-2)
        models = [make_world_model(cfg, generator=_g(2)) for _ in range(2)]
        fast = make_optimizer(models[0], cfg)
        opts = [fast, type(fast)(models[1].parameters(), **{**fast.defaults, "foreach": False})]
        assert fast.param_groups[0]["foreach"] is True
        for _ in range(3):
            for m, o in zip(models, opts):
                for k, p in enumerate(m.parameters()):
                    p.grad = torch.full_like(p, 0.1 * (k + 1)).sin()
                o.step()
        for p, q in zip(models[0].parameters(), models[1].parameters()):
            assert torch.equal(p, q)


def test_train_on_batches_refuses_bad_arguments():
    from curio.world_models import LSTMWorldModel, make_optimizer, train_on_batches

    data = make_synthetic_pushes(4, T=6)
    model = make_world_model(generator=_g())
    model.fit_normalization(data)
    x, y = model.training_pairs(data)
    opt = make_optimizer(model)
    with pytest.raises(ValueError, match=r"batches must index rows in \[0, 4\), got values in \[0, 4\]"):
        train_on_batches(model, opt, x, y, torch.tensor([[0, 4]]))
    with pytest.raises(ValueError, match=r"batches must be integer row indices \[k, B\]"):
        train_on_batches(model, opt, x, y, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"batches must be integer row indices \[k, B\]"):
        train_on_batches(model, opt, x, y, torch.tensor([[0.0, 1.0]]))
    with pytest.raises(ValueError, match=r"x and y must be \[N, L, F\] tensors of the same N and L"):
        train_on_batches(model, opt, x, y[:3], torch.tensor([[0, 1]]))
    stack = LSTMWorldModel(num_models=2)
    with pytest.raises(ValueError, match="model must be a single model, got a stack of 2"):
        train_on_batches(stack, make_optimizer(stack), x, y, torch.tensor([[0, 1]]))
