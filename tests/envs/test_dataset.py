"""Datasets: collection on several workers, the on-disk format, and its checks."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from curio.envs import (
    EPISODE_STEPS,
    collect_dataset,
    collect_pushes,
    load_dataset,
    load_dataset_metadata,
    sample_commands,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "pushes"
    data = collect_dataset(6, seed=3, out=out, num_workers=2, progress=False)
    return out, data


def test_commands_come_from_the_seed():
    a = sample_commands(50, seed=1)
    assert a == sample_commands(50, seed=1)
    assert a != sample_commands(50, seed=2)
    positions, thetas = sample_commands(400, seed=0, start_positions=[1, 10])
    assert set(positions) == {1, 10}
    assert all(60 <= t < 120 and t == int(t) for t in thetas)


def test_saved_dataset_round_trips_with_metadata(dataset):
    out, data = dataset
    loaded = load_dataset(out)
    assert loaded.batch_size == (6, EPISODE_STEPS)
    assert torch.equal(loaded["next", "polyflap_pose"], data["next", "polyflap_pose"])
    meta = load_dataset_metadata(out)
    assert meta["n"] == 6 and meta["seed"] == 3 and meta["start_positions"] == list(range(1, 19))
    assert meta["curio_version"] and "theta" in meta["command_encoding"]
    assert meta["scene"]["polyflap"]["width"] == pytest.approx(0.1)
    assert len(meta["outcomes"]) == 6 and sum(meta["outcome_rates"].values()) == pytest.approx(1.0)
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary folders left


def test_workers_do_not_change_the_result(dataset):
    _, data = dataset
    positions, thetas = sample_commands(6, seed=3)
    alone = collect_pushes(positions[:2], thetas[:2], num_workers=1, progress=False)
    assert torch.equal(alone["next", "polyflap_pose"], data[:2]["next", "polyflap_pose"])


def test_existing_output_is_not_overwritten_by_default(dataset):
    out, _ = dataset
    with pytest.raises(FileExistsError, match="overwrite"):
        collect_dataset(1, seed=0, out=out, num_workers=1, progress=False)


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_corrupt_or_mismatched_datasets_fail_clearly(dataset, tmp_path):
    out, _ = dataset
    with pytest.raises(FileNotFoundError, match="no dataset"):
        load_dataset(tmp_path / "nothing")
    bad_json = _copy(out, tmp_path / "bad_json")
    (bad_json / "metadata.json").write_text("{not json")
    with pytest.raises(ValueError, match="does not parse"):
        load_dataset(bad_json)
    no_meta = _copy(out, tmp_path / "no_meta")
    (no_meta / "metadata.json").unlink()
    with pytest.raises(ValueError, match="metadata.json is missing"):
        load_dataset(no_meta)
    wrong_n = _copy(out, tmp_path / "wrong_n")
    meta = json.loads((wrong_n / "metadata.json").read_text())
    meta["n"] = 7
    (wrong_n / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="field positions"):
        load_dataset(wrong_n)
    missing_data = _copy(out, tmp_path / "missing_data")
    victim = next(p for p in (missing_data / "data").rglob("*.memmap"))
    victim.unlink()
    with pytest.raises(ValueError, match="corrupt"):
        load_dataset(missing_data)
    with pytest.raises(ValueError, match="start positions"):
        load_dataset(out, expect_start_positions=[1, 2])


def test_interrupted_collection_leaves_no_dataset(tmp_path):
    out = tmp_path / "killed"
    n = 4000
    # A shell's background jobs inherit SIGINT ignored; give the child the default disposition,
    # so that Python turns Ctrl-C into KeyboardInterrupt as it does in a terminal.
    with open(tmp_path / "stdout", "w") as stdout:
        proc = subprocess.Popen(
            [sys.executable, str(REPO / "scripts" / "collect_dataset.py"), "--n", str(n), "--seed", "0", "--out", str(out)],
            stdout=stdout, stderr=subprocess.PIPE, start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
    chunks: list[bytes] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: proc.stderr.read1(4096), b"")), daemon=True)
    reader.start()

    def done_so_far() -> list[int]:
        return [int(k) for k in re.findall(rf"(\d+)/{n} ", b"".join(chunks).decode(errors="replace"))]

    try:
        # the progress bar says pushes are done but not all of them: the signal lands during the collection
        deadline = time.monotonic() + 300  # only a hang fails here
        while not any(0 < k < n for k in done_so_far()):
            assert proc.poll() is None, f"the collection ended before it could be interrupted: {b''.join(chunks)[-2000:]!r}"
            assert time.monotonic() < deadline, f"no progress from the collection: {b''.join(chunks)[-2000:]!r}"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=120) != 0  # interrupted, not finished
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reader.join(60)
    stderr = b"".join(chunks).decode(errors="replace")
    assert "KeyboardInterrupt" in stderr, stderr[-2000:]  # stopped by the signal, not by an error of its own
    assert max(done_so_far()) < n  # it never got to the end ...
    assert "pushes in" not in (tmp_path / "stdout").read_text()  # ... nor to its summary
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".killed")]
