"""curio's tensor files: exact round trips of any tree, and every corruption refused without running code."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from curio._tensorfile import TensorFileError, load_tensors, save_tensors

_DTYPES = [torch.float32, torch.float64, torch.int64, torch.uint8, torch.bool, torch.bfloat16]


@st.composite
def tensors(draw):
    dtype = draw(st.sampled_from(_DTYPES))
    shape = draw(st.lists(st.integers(0, 4), max_size=3))
    g = torch.Generator().manual_seed(draw(st.integers(0, 2**31)))
    return (torch.randn(shape, generator=g) * 10).to(dtype)


_leaves = st.one_of(st.none(), st.booleans(), st.integers(-2**62, 2**62), st.floats(allow_nan=False),
                    st.text(max_size=8), tensors())
_keys = st.one_of(st.text(max_size=6), st.integers(-5, 5), st.none())
trees = st.recursive(_leaves, lambda kids: st.one_of(st.lists(kids, max_size=4), st.tuples(kids, kids),
                                                     st.dictionaries(_keys, kids, max_size=4)), max_leaves=12)


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tree=trees)
def test_any_tree_of_tensors_and_json_round_trips_exactly(tree, tmp_path):
    path = save_tensors(tmp_path / "t.ct", tree, kind="test")
    assert _same(tree, load_tensors(path, kind="test"))


def test_tensordicts_and_non_finite_floats_round_trip(tmp_path):
    td = TensorDict({"a": torch.randn(3, 5, 2), "n": {"b": torch.ones(3, 5, 1, dtype=torch.bool)}}, [3, 5], names=[None, "time"])
    out = load_tensors(save_tensors(tmp_path / "x", {"td": td, "f": [float("nan"), float("inf")]}, kind="k"), kind="k")
    assert out["td"].names == [None, "time"] and (out["td"] == td).all()
    assert out["f"][0] != out["f"][0] and out["f"][1] == float("inf")


def test_objects_that_are_not_data_are_refused_at_save(tmp_path):
    for bad in ({"f": object()}, {(1, 2): 3}, [lambda: 0], {"c": torch.zeros(2).to(torch.float8_e4m3fn)}):
        with pytest.raises(TypeError, match="cannot store"):
            save_tensors(tmp_path / "x", bad, kind="k")
    assert not list(tmp_path.iterdir())  # nothing half-written


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_is_refused_unread(tmp_path):
    marker = tmp_path / "MARKER"
    for i, blob in enumerate([pickle.dumps(_Payload(marker))]):
        p = tmp_path / f"p{i}"
        p.write_bytes(blob)
        with pytest.raises(TensorFileError, match="not a curio tensor file"):
            load_tensors(p, kind="k")
    p = tmp_path / "t.pt"
    torch.save({"x": _Payload(marker)}, p)
    with pytest.raises(TensorFileError, match="pickle"):
        load_tensors(p, kind="k")
    assert not marker.exists()


@pytest.fixture
def good(tmp_path):
    return save_tensors(tmp_path / "good", {"w": torch.arange(100.0), "m": {"k": 1}}, kind="k")


@pytest.mark.parametrize("mutate, match", [
    (lambda b: b[: len(b) // 2], "truncated"),
    (lambda b: b[:-1], "truncated or grown"),
    (lambda b: b + b"\0" * 8, "truncated or grown"),
    (lambda b: b"", "not a curio tensor file"),
    (lambda b: b[:-5] + bytes([b[-5] ^ 1]) + b[-4:], "checksum"),
    (lambda b: b[:8] + (10**12).to_bytes(8, "little") + b[16:], "header claims"),
    (lambda b: b[:20] + b"\xff" + b[21:], "header does not parse"),
])
def test_corrupt_files_are_refused(good, mutate, match):
    good.write_bytes(mutate(good.read_bytes()))
    with pytest.raises(TensorFileError, match=match):
        load_tensors(good, kind="k")


def test_wrong_kind_and_missing_file(good, tmp_path):
    with pytest.raises(TensorFileError, match="not a 'other'"):
        load_tensors(good, kind="other")
    with pytest.raises(FileNotFoundError, match="no file at path=.*none"):
        load_tensors(tmp_path / "none", kind="k")
    assert torch.equal(load_tensors(good, kind="k", verify=False)["w"], torch.arange(100.0))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(at=st.integers(0, 10**6), value=st.integers(0, 255))
def test_any_single_byte_change_is_refused_or_harmless(good, at, value):
    raw = bytearray(good.read_bytes())
    at %= len(raw)
    changed = raw[at] != value
    raw[at] = value
    bad = good.with_name("bad")
    bad.write_bytes(bytes(raw))
    try:
        out = load_tensors(bad, kind="k")
    except TensorFileError:
        return
    # A change the checks let through (e.g. in JSON whitespace) must not change the data.
    assert torch.equal(out["w"], torch.arange(100.0)) and out["m"] == {"k": 1} or not changed
