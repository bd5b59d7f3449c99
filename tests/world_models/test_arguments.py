"""Arguments of LSTMWorldModel, PeepholeLSTM, TrainConfig and fit checked at the boundary, the argument named."""

from __future__ import annotations

import math

import pytest
import torch

from curio.world_models import LSTMWorldModel, PeepholeLSTM, TrainConfig, fit, make_synthetic_pushes, make_train_config


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"hidden_size": 0}, "hidden_size"), ({"hidden_size": 2.5}, "hidden_size"), ({"hidden_size": "10"}, "hidden_size"),
        ({"hidden_size": True}, "hidden_size"), ({"num_models": 0}, "num_models"), ({"num_models": "3"}, "num_models"),
        ({"init_range": math.nan}, "init_range"), ({"init_range": -0.1}, "init_range"), ({"init_range": "0.1"}, "init_range"),
        ({"init_range": math.inf}, "init_range"), ({"peephole": 1}, "peephole"), ({"residual": "yes"}, "residual"),
        ({"compile": None}, "compile"), ({"normalization": "zscore"}, "normalization"), ({"layout": {"motor_dim": 7}}, "layout"),
        ({"generator": 0}, "generator"), ({"device": "gpu0"}, "device"), ({"backend": "cuda"}, "backend"),
        ({"motor_key": ""}, "motor_key"), ({"out_key": ("next", 3)}, "out_key"), ({"is_init_key": None}, "is_init_key"),
        ({"default_recurrent_mode": 0}, "default_recurrent_mode"),
    ],
)
def test_world_model_arguments_are_checked(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LSTMWorldModel(**kwargs)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"input_size": 0}, "input_size"), ({"hidden_size": -1}, "hidden_size"), ({"peephole": "no"}, "peephole"),
     ({"dtype": torch.int64}, "dtype"), ({"backend": "gpu"}, "backend"), ({"init_range": 0}, "init_range")],
)
def test_layer_arguments_are_checked(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PeepholeLSTM(**{"input_size": 3, **kwargs})


@pytest.mark.parametrize(
    "field, value",
    [("lr", 0), ("lr", math.nan), ("lr", "1e-2"), ("momentum", 1.0), ("momentum", "0.9"), ("batch_size", 0),
     ("batch_size", 2.0), ("max_epochs", True), ("patience", -1), ("grad_clip", 0), ("grad_clip", math.inf),
     ("init_range", 0), ("input_noise", -1), ("input_noise", math.nan), ("open_loop_weight", math.inf),
     ("lr_decay", 0), ("lr_decay", 1.5), ("optimizer", "rmsprop"), ("backend", "cuda"), ("peephole", 1),
     ("residual", None), ("normalization", "unit")],
)
def test_train_config_fields_are_checked(field, value):
    with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
        TrainConfig(**{field: value})


def test_fit_arguments_are_checked():
    data = make_synthetic_pushes(6, T=8)
    model = LSTMWorldModel()
    cfg = make_train_config(max_epochs=1)
    cases = [
        (dict(model=torch.nn.LSTM(3, 4)), "model"),
        (dict(config={"lr": 1e-2}), "config"),
        (dict(generator=0), "generator"),
        (dict(logger=print), "logger"),
        (dict(log_prefix=3), "log_prefix"),
        (dict(progress="no"), "progress"),
        (dict(fit_normalization=1), "fit_normalization"),
        (dict(device="gpu:x"), "device"),
        (dict(train=data["next"]["polyflap_pose"]), "train"),
        (dict(test=data[0]), "test"),
    ]
    for override, name in cases:
        args = {**dict(model=model, train=data[:4], test=data[4:], config=cfg, progress=False), **override}
        with pytest.raises(ValueError, match=name):
            fit(args.pop("model"), args.pop("train"), args.pop("test"), **args)


def test_fit_refuses_non_finite_data():
    data = make_synthetic_pushes(6, T=8)
    model = LSTMWorldModel()
    model.fit_normalization(data[:4])
    bad = data[4:].clone()
    bad["next", "polyflap_pose"][0, 3, 2] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        fit(model, data[:4], bad, make_train_config(max_epochs=1), progress=False, fit_normalization=False)
