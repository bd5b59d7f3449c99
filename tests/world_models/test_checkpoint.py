"""Checkpoints are tensors plus JSON: exact round trips, corruption refused, a planted pickle never runs."""

from __future__ import annotations

import os
import pickle

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from curio.world_models import LSTMWorldModel, load_checkpoint, save_checkpoint


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hidden=st.integers(1, 24), peephole=st.booleans(), normalization=st.sampled_from(["standard", "minmax"]),
       seed=st.integers(0, 2**31), extra=st.dictionaries(st.text(max_size=5), st.one_of(st.integers(), st.text(max_size=5),
                                                                                     st.floats(allow_nan=False, allow_infinity=False))))
def test_any_model_round_trips_exactly(tmp_path, hidden, peephole, normalization, seed, extra):
    model = LSTMWorldModel(hidden_size=hidden, peephole=peephole, normalization=normalization,
                           generator=torch.Generator().manual_seed(seed))
    loaded, got = load_checkpoint(save_checkpoint(model, tmp_path / "m.pt", extra=extra), return_extra=True)
    assert got == extra and loaded.config() == model.config()
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and a.dtype == b.dtype and torch.equal(a, b)


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "MARKER"
    torch.save({"format": "curio.world_model/1", "x": _Payload(marker)}, tmp_path / "a.pt")
    (tmp_path / "b.pt").write_bytes(pickle.dumps(_Payload(marker)))
    for name in ("a.pt", "b.pt"):
        with pytest.raises(ValueError, match="not a curio tensor file"):
            load_checkpoint(tmp_path / name)
    assert not marker.exists()


@pytest.fixture
def saved(tmp_path):
    return save_checkpoint(LSTMWorldModel(generator=torch.Generator().manual_seed(0)), tmp_path / "m.pt")


@pytest.mark.parametrize("mutate, match", [
    (lambda b: b[:300], "truncated"),
    (lambda b: b + b"x", "truncated or grown"),
    (lambda b: b[:-20] + bytes([b[-20] ^ 4]) + b[-19:], "checksum"),
    (lambda b: os.urandom(len(b)), "not a curio tensor file"),
])
def test_corrupt_checkpoints_are_refused(saved, mutate, match):
    saved.write_bytes(mutate(saved.read_bytes()))
    with pytest.raises(ValueError, match=match):
        load_checkpoint(saved)


def test_non_finite_weights_and_bad_arguments_are_refused(tmp_path):
    model = LSTMWorldModel()
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        load_checkpoint(save_checkpoint(model, tmp_path / "nan.pt"))
    with pytest.raises(ValueError, match="extra"):
        save_checkpoint(LSTMWorldModel(), tmp_path / "x.pt", extra={"f": object()})
    with pytest.raises(ValueError, match="extra"):
        save_checkpoint(LSTMWorldModel(), tmp_path / "x.pt", extra={"f": float("nan")})
    with pytest.raises(TypeError, match="layout"):
        load_checkpoint(tmp_path / "nan.pt", layout="x")
    with pytest.raises(TypeError, match="path"):
        load_checkpoint(3)
    assert not (tmp_path / "x.pt").exists()


def _resaved(path, edit) -> None:
    """The checkpoint at ``path`` rewritten with ``edit`` applied to its payload (a valid file of another content)."""
    from curio._tensorfile import load_tensors, save_tensors

    payload = load_tensors(path, kind="curio.world_model")
    edit(payload)
    save_tensors(path, payload, kind="curio.world_model")


def test_a_config_claiming_a_huge_model_is_refused_before_it_is_built(saved):
    import tracemalloc

    _resaved(saved, lambda p: p["config"].update(hidden_size=10**6))
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"do not fit its config: lstm.weight_ih is torch.float32 \(40, 19\)"):
            load_checkpoint(saved)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**26  # a model of that size would need 16 TB


@pytest.mark.parametrize("entry, value", [("features.polyflap_scale", 0.0), ("features.motor_scale", -1.0)])
def test_normalisation_scales_must_be_positive(saved, entry, value):
    _resaved(saved, lambda p: p["state_dict"][entry].fill_(value))
    with pytest.raises(ValueError, match=f"normalisation scales \\['{entry}'\\] must be > 0"):
        load_checkpoint(saved)


def test_weights_of_another_configuration_are_refused(saved):
    other = LSTMWorldModel(hidden_size=12).state_dict()
    _resaved(saved, lambda p: p["state_dict"].update(other))
    with pytest.raises(ValueError, match=r"do not fit its config: lstm.weight_ih is torch.float32 \(48, 19\), the model needs torch.float32 \(40, 19\)"):
        load_checkpoint(saved)
