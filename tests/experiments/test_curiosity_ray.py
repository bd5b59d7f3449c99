"""The curiosity experiment and a sweep on a real two-node Ray cluster, a worker killed mid-loop.

The session's cluster (tests/_ray_cluster.py: a head and a second node on
127.0.0.1, one CPU each). While the loops run, node 2's worker is SIGKILLed
once a loop has checkpointed; Ray reruns its task, which resumes
from the checkpoint in the run folder. The table (and every loop's pushes)
must equal a local run's with the same seeds. Skipped where Ray is missing.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

pytest.importorskip("ray")

from _ray_cluster import kill_worker_when, processes  # noqa: E402

from curio._tensorfile import load_tensors  # noqa: E402
from curio.experiments import CuriosityConfig, run_curiosity_experiment  # noqa: E402
from curio.experiments._sweep import run_sweep  # noqa: E402

TINY = dict(seeds=1, d0_size=12, iterations=12, test_size=6, offline_max_epochs=3, kappa=3, n_candidates=50,
            checkpoint_every=2, consolidate_epochs=2, updates_per_push=2, workers=1, progress=False)


def _without_timings(x):
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if not k.endswith("_seconds")}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


def _checkpoints(out: Path) -> int:
    return len(list(out.glob("**/checkpoint.pt")))


def _pushes(folder: Path) -> torch.Tensor:
    return load_tensors(folder / "result.pt", kind="curio.curiosity_loop_result")["pushes"]


def _same_pushes(a: Path, b: Path) -> None:
    results = sorted(p.parent.relative_to(a) for p in a.glob("**/result.pt"))
    assert results and results == sorted(p.parent.relative_to(b) for p in b.glob("**/result.pt"))
    for rel in results:
        pa, pb = _pushes(a / rel), _pushes(b / rel)
        assert pa.batch_size == pb.batch_size  # every push there: a finished loop holds all its pushes
        for key in pa.keys(True, True):
            assert torch.equal(pa.get(key), pb.get(key)), (rel, key)


def _run_killing_node2(cluster, out: Path, run) -> object:
    """``run()`` with node 2's loop worker killed mid-loop: once a loop has checkpointed, the first time node 2
    runs a loop (the killed loop resumes from its checkpoint, or starts again if it had none yet)."""
    thread, stop, killed = kill_worker_when(cluster["node2_session"], lambda: _checkpoints(out) >= 1)
    try:
        result = run()
    finally:
        stop.set()
        thread.join(5)
    assert killed, "node 2 ran no loop after the checkpoints (nothing was killed)"
    assert killed[0] not in processes()
    return result


def test_the_experiment_on_two_nodes_with_a_killed_worker_equals_the_local_run(ray_cluster, tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path / "local"), **TINY)
    local = run_curiosity_experiment(cfg)
    on_ray = dataclasses.replace(cfg, out=str(tmp_path / "ray"))
    table = _run_killing_node2(ray_cluster, tmp_path / "ray",
                               lambda: run_curiosity_experiment(on_ray, engine=ray_cluster["engine"]))
    assert _without_timings(table) == _without_timings(local)
    saved = json.loads((tmp_path / "ray" / "table1.json").read_text())
    assert _without_timings(saved) == _without_timings(json.loads((tmp_path / "local" / "table1.json").read_text()))
    _same_pushes(tmp_path / "local", tmp_path / "ray")
    assert _checkpoints(tmp_path / "ray") == 0  # finished loops leave their result, not a checkpoint


@pytest.mark.slow
def test_a_sweep_on_two_nodes_with_a_killed_worker_equals_the_local_sweep(ray_cluster, tmp_path):
    base = CuriosityConfig(**{**TINY, "seeds": 2})
    grid = {"method": ["active", "random"], "epsilon": [0.1, 0.5]}
    local = run_sweep(dataclasses.replace(base, out=str(tmp_path / "local")), grid, baseline={"method": "random"})
    table = _run_killing_node2(ray_cluster, tmp_path / "ray", lambda: run_sweep(
        dataclasses.replace(base, out=str(tmp_path / "ray")), grid, baseline={"method": "random"},
        engine=ray_cluster["engine"]))
    assert table["rows"] == local["rows"]
    _same_pushes(tmp_path / "local" / "runs", tmp_path / "ray" / "runs")
