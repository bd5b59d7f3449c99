"""Dataset files that cannot lie: read-only loads, sizes and checksums, every metadata field, no pickle."""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from curio.envs import collect_dataset, load_dataset, load_dataset_metadata, save_dataset


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("dsf") / "pushes"
    data = collect_dataset(3, seed=0, out=out, num_workers=1, progress=False)
    return out, data


@pytest.fixture
def ds(source, tmp_path):
    return Path(shutil.copytree(source[0], tmp_path / "copy"))


def _tree(path: Path) -> dict[str, tuple[bytes, int]]:
    return {str(p.relative_to(path)): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(path.rglob("*")) if p.is_file()}


def _edit(ds: Path, fn) -> None:
    meta = json.loads((ds / "metadata.json").read_text())
    fn(meta)
    (ds / "metadata.json").write_text(json.dumps(meta))


def _rehash(ds: Path, key: str) -> None:
    digest = hashlib.sha256((ds / "data" / f"{key}.memmap").read_bytes()).hexdigest()
    _edit(ds, lambda m: m["entries"][key].update(sha256=digest))


def test_a_load_reads_only_and_gives_what_was_saved(ds, source):
    before = _tree(ds)
    data = load_dataset(ds)
    assert (data == source[1]).all() and data.names == [None, "time"]
    data["next", "polyflap_pose"] += 1.0  # the pushes are in memory: the files do not change
    assert _tree(ds) == before
    assert (load_dataset(ds, verify=False) == source[1]).all()


def test_every_entry_is_listed_with_its_dtype_shape_and_checksum(ds, source):
    meta = load_dataset_metadata(ds)
    leaves = {"/".join(k) if isinstance(k, tuple) else k for k in source[1].keys(True, True)}
    assert set(meta["entries"]) == leaves
    spec = meta["entries"]["next/polyflap_pose"]
    assert spec["dtype"] == "float32" and spec["shape"] == [3, 91, 6]
    assert spec["sha256"] == hashlib.sha256((ds / "data" / "next" / "polyflap_pose.memmap").read_bytes()).hexdigest()


@pytest.mark.parametrize("change, match", [
    (lambda b: b[:100], "truncated, emptied or grown"),
    (lambda b: b"", "truncated, emptied or grown"),
    (lambda b: b + b"\0" * 24, "truncated, emptied or grown"),
])
def test_truncated_emptied_or_grown_files_are_refused_and_left_as_they_are(ds, change, match):
    f = ds / "data" / "next" / "polyflap_pose.memmap"
    f.write_bytes(change(f.read_bytes()))
    before = _tree(ds)
    for verify in (True, False):
        with pytest.raises(ValueError, match=match):
            load_dataset(ds, verify=verify)
    assert _tree(ds) == before


def test_a_shape_ten_times_the_file_is_refused_before_mapping(ds):
    def ten(m):
        m["n"] = 30
        for k in ("positions", "thetas_deg", "outcomes"):
            m[k] = m[k] * 10
        for e in m["entries"].values():
            e["shape"][0] = 30
    _edit(ds, ten)
    sizes = {p: p.stat().st_size for p in (ds / "data").rglob("*.memmap")}
    with pytest.raises(ValueError, match="needs"):
        load_dataset(ds)
    assert {p: p.stat().st_size for p in sizes} == sizes


def test_a_changed_byte_fails_the_checksum_unless_verification_is_off(ds):
    f = ds / "data" / "joint_angles.memmap"
    raw = bytearray(f.read_bytes())
    raw[40] ^= 0x10
    f.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="checksum"):
        load_dataset(ds)
    assert load_dataset(ds, verify=False).batch_size == (3, 91)


@pytest.mark.parametrize("key", ["polyflap_pose", "next/effector_pose", "action", "next/reward"])
def test_nan_or_inf_in_any_floating_entry_is_refused(ds, key):
    f = ds / "data" / f"{key}.memmap"
    a = np.fromfile(f, dtype=np.float32)
    a[3] = np.nan if key != "action" else np.inf
    a.tofile(f)
    _rehash(ds, key)
    with pytest.raises(ValueError, match=f"entry '{key}' holds NaN or inf"):
        load_dataset(ds)


def test_a_dtype_other_than_the_files_is_refused(ds):
    _edit(ds, lambda m: m["entries"]["polyflap_pose"].update(dtype="float64"))
    with pytest.raises(ValueError, match="polyflap_pose"):
        load_dataset(ds)


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_entry_is_refused_and_never_runs(ds, tmp_path):
    marker = tmp_path / "MARKER"
    evil = TensorDict({}, [3, 91])
    evil.set_non_tensor("evil", _Payload(marker))
    evil.memmap(prefix=tmp_path / "evil")
    shutil.copytree(tmp_path / "evil" / "evil", ds / "data" / "evil")
    meta = json.loads((ds / "data" / "meta.json").read_text())
    meta["evil"] = {"type": "NonTensorData"}
    (ds / "data" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="unexpected file data/evil/other.pickle"):
        load_dataset(ds)
    assert not marker.exists()


def test_links_and_unsafe_keys_are_refused(ds):
    f = ds / "data" / "action.memmap"
    size = f.stat().st_size
    f.unlink()
    (ds / "zeros").write_bytes(b"\0" * size)
    f.symlink_to(ds / "zeros")
    with pytest.raises(ValueError, match="not a plain file"):
        load_dataset(ds)
    f.unlink()
    shutil.move(ds / "zeros", f)
    _edit(ds, lambda m: m["entries"].update({"../outside": m["entries"]["action"]}))
    with pytest.raises(ValueError, match="outside"):
        load_dataset(ds)


BAD_FIELDS = [
    ("start_positions", "abc"), ("start_positions", [99]), ("start_positions", [True]), ("start_positions", "12"),
    ("start_positions", [2, 1, 3] + list(range(4, 19))), ("thetas_deg", "x"), ("thetas_deg", [60.0, 200.0, 90.0]),
    ("thetas_deg", [60.0, None, 90.0]), ("positions", [1, 2]), ("positions", ["1", 2, 3]), ("positions", [1.5, 2, 3]),
    ("n", "3"), ("n", 0), ("n", True), ("episode_steps", 90), ("seed", "0"), ("seed", 1.5), ("outcomes", ["a", "b", "c"]),
    ("outcome_rates", {"slide": 2.0}), ("curio_version", None), ("command_encoding", "other"),
    ("observation_keys", ["polyflap_pose"]), ("entries", {}), ("scene", {"polyflap": {}}), ("format_version", 1),
    ("format", "other"),
]


@pytest.mark.parametrize("field, value", BAD_FIELDS, ids=[f"{f}={json.dumps(v)[:10]}" for f, v in BAD_FIELDS])
def test_every_metadata_field_is_checked_and_named(ds, field, value):
    _edit(ds, lambda m: m.update({field: value}))
    with pytest.raises(ValueError, match=field):
        load_dataset(ds)


@pytest.mark.parametrize("path, value", [
    (("scene", "polyflap", "fold_angle_deg"), "90"), (("scene", "polyflap", "mass"), -1.0),
    (("scene", "physics_timestep"), 0), (("scene", "arm", "joint_ranges_deg"), [[1, 0]] * 6),
    (("scene", "polyflap", "unknown"), 1.0), (("entries", "action", "shape"), [3, 91, -2]),
    (("entries", "action", "dtype"), "object"), (("entries", "action", "sha256"), "xyz"),
])
def test_nested_fields_are_checked_and_named(ds, path, value):
    def edit(m):
        node = m
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    _edit(ds, edit)
    with pytest.raises(ValueError, match=path[-1]):
        load_dataset(ds)


_json = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-100, 100), st.floats(allow_nan=True),
                               st.text(max_size=4)),
                     lambda kids: st.one_of(st.lists(kids, max_size=3), st.dictionaries(st.text(max_size=4), kids, max_size=3)),
                     max_leaves=6)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["n", "episode_steps", "seed", "scene", "start_positions", "positions", "thetas_deg",
                              "outcomes", "outcome_rates", "entries", "observation_keys", "format_version"]),
       value=_json)
def test_any_value_in_any_field_loads_the_same_data_or_is_refused_by_name(source, tmp_path_factory, field, value):
    src, data = source
    meta = json.loads((src / "metadata.json").read_text())
    bad = copy.deepcopy(meta)
    bad[field] = value
    ds = tmp_path_factory.mktemp("fuzz") / "ds"
    shutil.copytree(src, ds)
    (ds / "metadata.json").write_text(json.dumps(bad))
    try:
        loaded = load_dataset(ds)
    except ValueError as e:
        assert field in str(e) or "format" in str(e) or "corrupt" in str(e)
        return
    assert (loaded == data).all()


def test_save_refuses_what_load_would_refuse_and_never_replaces_a_foreign_folder(source, tmp_path):
    _, data = source
    meta = load_dataset_metadata(source[0])
    with pytest.raises(ValueError, match="thetas_deg"):
        save_dataset(data, {**meta, "thetas_deg": [1.0, 2.0, 3.0]}, tmp_path / "x")
    nan = data.clone()
    nan["polyflap_pose"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="polyflap_pose"):
        save_dataset(nan, meta, tmp_path / "nan")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "precious").write_text("keep")
    with pytest.raises(FileExistsError, match="not a curio dataset"):
        save_dataset(data, meta, foreign, overwrite=True)
    assert (foreign / "precious").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_overwrite_replaces_a_curio_dataset_whole(source, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(source[0], out)
    collect_dataset(2, seed=9, out=out, num_workers=1, progress=False, overwrite=True)
    assert load_dataset(out).batch_size == (2, 91) and load_dataset_metadata(out)["seed"] == 9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


@pytest.mark.parametrize("key, shape, match", [
    ("action", [3, 91, 1], r"entries\['action'\].shape"),
    ("action", [3, 91, 0], r"entries\['action'\].shape"),
    ("next/motor_command", [3, 91, 6], r"entries\['next/motor_command'\].shape"),
    ("next/done", [3, 91], r"entries\['next/done'\].shape"),
    ("reward", [3, 91, 1], r"entries\['reward'\]: one of a push's entries"),
])
def test_every_entry_has_the_shape_of_a_push(ds, key, shape, match):
    def edit(m):
        spec = m["entries"].get(key) or dict(m["entries"]["next/reward"])
        m["entries"][key] = {**spec, "shape": shape}
    _edit(ds, edit)
    with pytest.raises(ValueError, match=match):
        load_dataset(ds)


def test_a_missing_or_retyped_entry_is_refused(ds):
    meta = json.loads((ds / "metadata.json").read_text())
    _edit(ds, lambda m: m["entries"].pop("next/truncated"))
    with pytest.raises(ValueError, match=r"\['next/truncated'\] are missing"):
        load_dataset(ds)
    (ds / "metadata.json").write_text(json.dumps(meta))
    _edit(ds, lambda m: m["entries"]["next/done"].update(dtype="uint8"))
    with pytest.raises(ValueError, match=r"entries\['next/done'\].dtype: 'bool'"):
        load_dataset(ds)


def test_a_sparse_file_claiming_many_pushes_is_refused_before_allocation(ds):
    import tracemalloc

    n = 3000
    def many(m):
        m["n"] = n
        for k in ("positions", "thetas_deg", "outcomes"):
            m[k] = (m[k] * n)[:n]
        m["outcome_rates"] = {k: m["outcomes"].count(k) / n for k in m["outcome_rates"]}
        for e in m["entries"].values():
            e["shape"][0] = n
    _edit(ds, many)
    claimed = 0
    for f in (ds / "data").rglob("*.memmap"):
        size = f.stat().st_size // 3 * n
        os.truncate(f, size)  # a hole: no disk blocks
        claimed += size
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match="sparse file"):
            load_dataset(ds)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < claimed // 20


_entry_values = st.fixed_dictionaries({
    "dtype": st.one_of(st.sampled_from(["float32", "float64", "bool", "int64", "uint8"]), st.text(max_size=3), st.none()),
    "shape": st.one_of(st.lists(st.one_of(st.integers(-2, 8), st.sampled_from([3, 91]), st.integers(0, 2**62)), max_size=4),
                       st.text(max_size=2)),
})


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["action", "done", "next/reward", "next/polyflap_pose", "is_init", "motor_command", "x/y"]),
       value=_entry_values)
def test_any_entry_description_loads_the_same_data_or_is_refused_by_name(source, tmp_path_factory, key, value):
    src, data = source
    meta = json.loads((src / "metadata.json").read_text())
    old = meta["entries"].get(key, {"sha256": "0" * 64})
    meta["entries"][key] = {**old, **value}
    ds = tmp_path_factory.mktemp("entries") / "ds"
    shutil.copytree(src, ds)
    (ds / "metadata.json").write_text(json.dumps(meta))
    try:
        loaded = load_dataset(ds)
    except ValueError as e:
        assert f"entries[{key!r}]" in str(e) or key in str(e)
        return
    assert (loaded == data).all()


def test_metadata_that_repeats_a_key_is_refused(ds):
    text = (ds / "metadata.json").read_text()
    assert '"seed": 0,' in text
    (ds / "metadata.json").write_text(text.replace('"seed": 0,', '"seed": 0, "seed": 7,', 1))
    with pytest.raises(ValueError, match="metadata.json' does not parse as JSON: an object holds the key 'seed' twice"):
        load_dataset(ds)
