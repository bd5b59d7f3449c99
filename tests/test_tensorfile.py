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


def _write_raw(path: Path, header: dict, data: bytes) -> Path:
    """A file with ``header`` as it stands and a checksum that matches it, so the loader's later checks are reached."""
    import hashlib
    import json

    from curio._tensorfile import MAGIC, _digest

    try:
        header = {**header, "sha256": _digest(header["kind"], header["tree"], header["tensors"], hashlib.sha256(data))}
    except (TypeError, ValueError):
        pass
    raw = json.dumps(header).encode()
    path.write_bytes(MAGIC + len(raw).to_bytes(8, "little") + raw + data)
    return path


_dims = st.one_of(st.integers(0, 6), st.integers(-3, 2**70), st.floats(allow_nan=False), st.text(max_size=2))
_specs = st.fixed_dictionaries({
    "dtype": st.one_of(st.sampled_from(["float32", "int64", "bool", "float64"]), st.text(max_size=4), st.lists(st.none(), max_size=1)),
    "shape": st.one_of(st.lists(_dims, max_size=4), st.lists(st.integers(0, 3), min_size=30, max_size=40), st.integers()),
    "offset": st.one_of(st.sampled_from([0, 64, 128]), st.integers(-100, 10**20), st.none()),
    "nbytes": st.one_of(st.sampled_from([0, 4, 8, 16, 48]), st.integers(-5, 10**20), st.text(max_size=2)),
})
_tags = st.sampled_from(["__tensor__", "__float__", "__tuple__", "__dict__", "__tensordict__", "__other__"])
_json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.text(max_size=3), st.floats(allow_nan=False))
_nodes = st.recursive(_json_leaf, lambda kids: st.one_of(
    st.lists(kids, max_size=3),
    st.builds(lambda t, v: {t: v}, _tags, kids),
    st.builds(lambda ps: {"__dict__": ps}, st.lists(st.lists(kids, min_size=2, max_size=2), max_size=3)),
    st.builds(lambda bs, it: {"__tensordict__": {"batch_size": bs, "names": None, "items": it}},
              st.one_of(st.lists(st.integers(-1, 3), max_size=2), st.lists(st.integers(0, 2**62), max_size=3)), kids),
), max_leaves=10)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(specs=st.lists(_specs, max_size=3), tree=_nodes, data=st.binary(max_size=200))
def test_any_header_of_the_grammar_loads_or_is_refused_by_name(tmp_path, specs, tree, data):
    header = {"format": "curio.tensors", "version": 1, "kind": "k", "byteorder": "little", "tensors": specs,
              "data_bytes": len(data), "sha256": "", "tree": tree}
    path = _write_raw(tmp_path / "h.ct", header, data)
    try:
        load_tensors(path, kind="k", finite=True)
    except TensorFileError as e:
        assert "h.ct" in str(e)


@pytest.mark.parametrize("node, match", [
    ({"__dict__": [["w", {"__tensor__": 0}]]}, None),
    ("deep", "deeper than 64"),
    ({"__dict__": [["a", 1], ["a", 2]]}, "key 'a' twice"),
    ({"__tensordict__": {"batch_size": [0, 2**62, 2**62], "names": None, "items": {"__dict__": []}}}, "batch size"),
])
def test_absurd_trees_are_refused_naming_the_file(tmp_path, node, match):
    if node == "deep":
        node = 1
        for _ in range(500):
            node = [node]
    spec = [{"dtype": "float32", "shape": [2], "offset": 0, "nbytes": 8}]
    header = {"format": "curio.tensors", "version": 1, "kind": "k", "byteorder": "little", "tensors": spec,
              "data_bytes": 8, "sha256": "", "tree": node}
    path = _write_raw(tmp_path / "a.ct", header, torch.ones(2).numpy().tobytes())
    if match is None:
        assert torch.equal(load_tensors(path, kind="k")["w"], torch.ones(2))
        return
    with pytest.raises(TensorFileError, match=match) as err:
        load_tensors(path, kind="k")
    assert "a.ct" in str(err.value)


@pytest.mark.parametrize("shape", [[0, 2**62, 2**62], [0] * 40, [2**40, 2**40]])
def test_absurd_shapes_are_refused_before_any_allocation(tmp_path, shape):
    spec = [{"dtype": "float32", "shape": shape, "offset": 0, "nbytes": 0}]
    header = {"format": "curio.tensors", "version": 1, "kind": "k", "byteorder": "little", "tensors": spec,
              "data_bytes": 0, "sha256": "", "tree": {"__tensor__": 0}}
    with pytest.raises(TensorFileError, match="s.ct.*tensor 0"):
        load_tensors(_write_raw(tmp_path / "s.ct", header, b""), kind="k")


def test_finite_refuses_nan_states_naming_the_entry(tmp_path):
    state = {"stats": {"reward_var": torch.tensor(float("nan"))}, "w": torch.ones(2), "n": torch.arange(3)}
    path = save_tensors(tmp_path / "r.ct", state, kind="k")
    assert torch.isnan(load_tensors(path, kind="k")["stats"]["reward_var"])  # stored as it was
    with pytest.raises(TensorFileError, match=r"r.ct.*\['stats'\]\['reward_var'\] holds NaN or inf"):
        load_tensors(path, kind="k", finite=True)
    path = save_tensors(tmp_path / "f.ct", {"best": (1.0, float("inf"))}, kind="k")
    with pytest.raises(TensorFileError, match=r"\['best'\]\[1\] is inf"):
        load_tensors(path, kind="k", finite=True)
    ok = save_tensors(tmp_path / "ok.ct", {"w": torch.ones(2), "n": torch.arange(3), "e": torch.empty(0)}, kind="k")
    assert torch.equal(load_tensors(ok, kind="k", finite=True)["w"], torch.ones(2))


def test_too_deep_trees_are_refused_at_save(tmp_path):
    node: list = []
    for _ in range(100):
        node = [node]
    with pytest.raises(ValueError, match="deeper than 64"):
        save_tensors(tmp_path / "d.ct", node, kind="k")
    assert not list(tmp_path.iterdir())
