"""Atomic writes, the folder swap and the clean-up of what killed writes left, with real kills."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from curio import _io
from curio._io import (atomic_write_json, atomic_write_text, check_closed, child_path, clean_leftovers, fresh_dir,
                      replace_dir, strict_json, temp_path)

REPO = Path(__file__).resolve().parents[1]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_leftovers_of_dead_writers_are_removed_and_live_ones_kept(tmp_path):
    target = tmp_path / "x.json"
    target.write_text("old")
    dead, live = _dead_pid(), os.getppid()
    (tmp_path / f".x.json.tmp-{dead}-0123abcd.json").write_text("half")
    (tmp_path / f".x.json.tmp-{live}-0123abcd.json").write_text("someone else is writing")
    (tmp_path / f".x.json.old-{dead}-0123abcd").mkdir()
    (tmp_path / ".other.tmp-1-0123abcd").write_text("not ours")
    atomic_write_text(target, "new")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([".other.tmp-1-0123abcd", f".x.json.tmp-{live}-0123abcd.json", "x.json"])
    assert target.read_text() == "new"


def test_an_old_folder_whose_swap_was_cut_is_put_back(tmp_path):
    out = tmp_path / "ds"
    old = tmp_path / f".ds.old-{_dead_pid()}-0123abcd"
    old.mkdir()
    (old / "v").write_text("old")
    assert clean_leftovers(out) == [old]
    assert (out / "v").read_text() == "old"


@pytest.mark.parametrize("exchange", [True, False])
def test_replace_dir_swaps_in_the_new_folder(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(_io, "_exchange", lambda a, b: False)
    out = tmp_path / "out"
    out.mkdir()
    (out / "v").write_text("old")
    new = temp_path(out)
    new.mkdir()
    (new / "v").write_text("new")
    replace_dir(new, out)
    assert (out / "v").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


_SWAPPER = r"""
import sys, os
sys.path.insert(0, {repo!r})
from curio import _io
if {fallback}:
    _io._exchange = lambda a, b: False
out = {out!r}
i = 0
print("ready", flush=True)
while True:
    i += 1
    tmp = _io.temp_path(out); tmp.mkdir()
    for k in range(20):
        (tmp / f"f{{k}}").write_text(str(i) * 2000)
    _io.replace_dir(tmp, out)
"""


@pytest.mark.parametrize("fallback", [False, True])
def test_a_kill_at_any_point_of_the_swap_leaves_a_whole_folder(tmp_path, fallback):
    out = tmp_path / "out"
    out.mkdir()
    for k in range(20):
        (out / f"f{k}").write_text("0" * 2000)
    for delay in (0.05, 0.11, 0.17, 0.23, 0.31, 0.37):
        p = subprocess.Popen([sys.executable, "-c", _SWAPPER.format(repo=str(REPO), out=str(out), fallback=fallback)],
                             stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        clean_leftovers(out)  # what the next run in that place does first
        files = sorted(out.iterdir())
        values = {f.read_text() for f in files}
        assert len(files) == 20 and len(values) == 1, f"a mix or a loss after a kill at {delay} s"
        assert [q.name for q in tmp_path.iterdir()] == ["out"]


def test_fresh_dir_replaces_only_its_own_folders(tmp_path):
    ours = lambda p: (p / "run.json").is_file()  # noqa: E731
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "precious").write_text("x")
    with pytest.raises(FileExistsError, match="not a run folder that curio wrote"):
        fresh_dir(foreign, "run.json", {}, overwrite=True, ours=ours, what="run")
    assert (foreign / "precious").exists()
    run = fresh_dir(tmp_path / "run", "run.json", {"a": 1}, overwrite=False, ours=ours, what="run")
    (run / "curve.csv").write_text("old")
    with pytest.raises(FileExistsError, match="overwrite"):
        fresh_dir(run, "run.json", {"a": 2}, overwrite=False, ours=ours, what="run")
    fresh_dir(run, "run.json", {"a": 2}, overwrite=True, ours=ours, what="run")
    assert sorted(p.name for p in run.iterdir()) == ["run.json"] and json.loads((run / "run.json").read_text()) == {"a": 2}


def test_json_markers_are_read_only_when_they_are_curio_files(tmp_path):
    import math

    from curio._io import json_safe, read_json_marker

    good = tmp_path / "config.json"
    good.write_text(json.dumps({"format": "curio.x", "n": 1}))
    assert read_json_marker(good, "curio.x") == {"format": "curio.x", "n": 1}
    assert read_json_marker(good, "curio.y") is None  # another format
    assert read_json_marker(tmp_path / "missing.json", "curio.x") is None
    (tmp_path / "bad.json").write_text("{not json")
    assert read_json_marker(tmp_path / "bad.json", "curio.x") is None
    (tmp_path / "list.json").write_text("[1, 2]")
    assert read_json_marker(tmp_path / "list.json", "curio.x") is None
    (tmp_path / "dir.json").mkdir()
    assert read_json_marker(tmp_path / "dir.json", "curio.x") is None
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"format": "curio.x", "pad": "x" * 2000}))
    assert read_json_marker(big, "curio.x", max_bytes=1000) is None
    assert read_json_marker(big, "curio.x", max_bytes=None)["format"] == "curio.x"
    os.mkfifo(tmp_path / "fifo.json")  # never opened: it would block a reader
    assert read_json_marker(tmp_path / "fifo.json", "curio.x") is None
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)  # under max_bytes, but too deep for json
    assert read_json_marker(tmp_path / "deep.json", "curio.x") is None
    assert json_safe({"a": [1.0, math.nan, (math.inf, 2)], "b": -math.inf, "c": "x"}) == {"a": [1.0, None, [None, 2]], "b": None, "c": "x"}


@pytest.mark.parametrize("bad, place", [
    ({"table": {"active": {"avg_sse": float("nan")}}}, "['table']['active']['avg_sse']"),
    ([1.0, float("inf")], "[1]"),
    ({"curve": torch.tensor([0.5, float("-inf")])}, "['curve']"),
    ({"x": np.float32("nan")}, "['x']"),
])
def test_json_is_written_strictly_and_the_old_file_stays(tmp_path, bad, place):
    target = tmp_path / "table1.json"
    atomic_write_json(target, {"good": 1.0})
    with pytest.raises(ValueError, match=re.escape(place)) as err:
        atomic_write_json(target, bad)
    assert "table1.json" in str(err.value) and "non-finite" in str(err.value)
    assert json.loads(target.read_text()) == {"good": 1.0}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table1.json"]


def test_strict_json_takes_finite_numbers_and_refuses_deep_nesting():
    assert json.loads(strict_json({"a": [1, 2.5, None, "nan"], "b": torch.ones(2, dtype=torch.int64).tolist()}, "x")) == \
        {"a": [1, 2.5, None, "nan"], "b": [1, 1]}
    deep: list = []
    node = deep
    for _ in range(300):
        node.append([])
        node = node[0]
    with pytest.raises(ValueError, match="would nest deeper"):
        strict_json(deep, "x.json")


def test_child_path_refuses_escapes_and_links_below_the_root(tmp_path):
    root = tmp_path / "run"
    (root / "seed_0").mkdir(parents=True)
    assert child_path(root, "seed_0", "active", "result.pt") == root / "seed_0" / "active" / "result.pt"
    for part in ("..", ".", "", "a/b", "a\0b"):
        with pytest.raises(ValueError, match="plain"):
            child_path(root, "seed_0", part)
    (root / "seed_0" / "active").symlink_to(tmp_path)
    with pytest.raises(ValueError, match="'seed_0/active' is a symlink"):
        child_path(root, "seed_0", "active", "result.pt", what="run folder")
    linked_root = tmp_path / "alias"
    linked_root.symlink_to(root)  # the root itself is the caller's choice
    assert child_path(linked_root, "seed_0") == linked_root / "seed_0"


def test_check_closed_finds_a_link_at_any_depth(tmp_path):
    root = tmp_path / "run"
    (root / "seed_0" / "active").mkdir(parents=True)
    (root / "seed_0" / "active" / "result.pt").write_bytes(b"x")
    assert check_closed(root) == root and check_closed(tmp_path / "missing") == tmp_path / "missing"
    (root / "seed_0" / "active" / "checkpoint.pt").symlink_to(tmp_path / "elsewhere.pt")  # dangling: still refused
    with pytest.raises(ValueError, match="'seed_0/active/checkpoint.pt' is a symlink"):
        check_closed(root, what="run folder")


def test_json_that_repeats_a_key_is_refused(tmp_path):
    from curio._io import parse_json, read_json_marker

    with pytest.raises(ValueError, match=r"'run/config.json' does not parse as JSON: an object holds the key 'seeds' twice"):
        parse_json('{"format": "x", "config": {"seeds": 1, "seeds": 5}}', "run/config.json")
    with pytest.raises(ValueError, match="nested too deep"):
        parse_json("[" * 100_000 + "]" * 100_000, "x.json")
    with pytest.raises(ValueError, match="x.json"):
        parse_json(b"\xff{}", "x.json")
    marker = tmp_path / "config.json"
    marker.write_text('{"format": "curio.run", "format": "curio.run"}')
    assert read_json_marker(marker, "curio.run") is None
    marker.write_text('{"format": "curio.run", "n": 1}')
    assert read_json_marker(marker, "curio.run") == {"format": "curio.run", "n": 1}
