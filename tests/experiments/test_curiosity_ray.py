"""The curiosity experiment and a sweep on a real two-node Ray cluster, a worker or the whole node 2 killed mid-loop.

The session's cluster (tests/_ray_cluster.py: a head and a second node on
127.0.0.1, one CPU each). While the loops run, node 2's worker is SIGKILLed
once a loop has checkpointed; Ray reruns its task, which resumes
from the checkpoint in the run folder. The table (and every loop's pushes)
must equal a local run's with the same seeds. One test kills all of node 2
(its raylet, its workers, every process of its ``ray start``) while it runs a
checkpointed loop: the experiment finishes on the head, the same, and the
killed loop is seen (in the workers' logs) to resume from the very checkpoint
it had left. Skipped where Ray is missing.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import threading
import time
from pathlib import Path

import pytest
import torch

ray = pytest.importorskip("ray")

from _ray_cluster import frozen, kill_sessions, kill_worker_when, processes, worker_log_lines  # noqa: E402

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


def _checkpoint_paths(out: Path) -> list[Path]:
    """Every ``checkpoint.pt`` under ``out``, read while the loops write: ``os.walk`` skips a folder that is
    renamed or removed mid-scan (a dataset's temporary folder), where ``Path.glob`` raises FileNotFoundError
    and would end the watching thread."""
    return [Path(root) / "checkpoint.pt" for root, _, files in os.walk(out) if "checkpoint.pt" in files]


def _checkpoints(out: Path) -> int:
    return len(_checkpoint_paths(out))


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
    if thread.error is not None:
        raise AssertionError("the thread watching for a loop to kill failed") from thread.error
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


_RESUMED = re.compile(r"^curio-log pid=(?P<pid>\d+) (?P<method>\w+) seed (?P<seed>\d+) resumes from checkpoint "
                      r"(?P<path>\S+) at (?P<k>\d+) of (?P<n>\d+) pushes$")


def _checkpointed_pushes(out: Path) -> dict[Path, int]:
    """Loop folder -> the pushes its checkpoint holds, for every checkpoint under ``out`` (one that a loop on the
    head removes, as it finishes, between the scan and the read is left out)."""
    found = {}
    for p in _checkpoint_paths(out):
        try:
            found[p.parent] = int(load_tensors(p, kind="curio.curiosity_loop_checkpoint")["pushes"].batch_size[0])
        except FileNotFoundError:
            continue
    return found


def test_the_experiment_finishes_on_the_head_after_node_2_is_killed(ray_cluster, tmp_path):
    """Kill every process of node 2 while it runs a checkpointed loop: the run finishes on the head, equal to the
    local run, every loop with all its pushes once, the killed loop resumed from its checkpoint."""
    cfg = CuriosityConfig(out=str(tmp_path / "local"), **TINY)
    local = run_curiosity_experiment(cfg)
    out = tmp_path / "ray"
    on_ray = dataclasses.replace(cfg, out=str(out))
    session, head = ray_cluster["node2_session"], ray_cluster["head_session"]
    node2_id = {n["NodeID"] for n in ray.nodes() if n["Alive"]} - {ray.get_runtime_context().get_node_id()}
    killed: list[tuple[int, str]] = []
    at_kill: dict[Path, int] = {}
    stop = threading.Event()

    def node2_runs_a_checkpointed_loop() -> bool:
        # Every running loop (a worker titled ray::_ray_job, on either node) has a checkpoint, and node 2 runs one:
        # so node 2's loop has a checkpoint (finished loops have removed theirs).
        jobs = [sid for _, sid, cmd in processes().values() if sid in (session, head) and cmd.startswith("ray::_ray_job")]
        return session in jobs and _checkpoints(out) >= len(jobs)

    errors: list[BaseException] = []

    def killer() -> None:
        try:
            while not stop.is_set():
                if node2_runs_a_checkpointed_loop():
                    # Freeze node 2 and look again: its loop may have ended between the look and the kill.
                    with frozen({session}):
                        if node2_runs_a_checkpointed_loop():
                            killed.extend(kill_sessions({session}))  # the raylet, its workers, agents: all of node 2
                            at_kill.update(_checkpointed_pushes(out))  # node 2 is gone: nobody writes its loop's folder
                            return
                time.sleep(0.005)
        except BaseException as e:  # raised below: a dead watcher must not read as "nothing to kill"
            errors.append(e)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    try:
        table = run_curiosity_experiment(on_ray, engine=ray_cluster["engine"])
    finally:
        stop.set()
        thread.join(10)
        try:
            assert not [pid for pid, (_, sid, _) in processes().items() if sid == session], "node 2 outlived its kill"
            deadline = time.monotonic() + 120  # the head's health checks give the node up (~15 s by Ray's defaults)
            while any(n["Alive"] for n in ray.nodes() if n["NodeID"] in node2_id) and time.monotonic() < deadline:
                time.sleep(0.5)
        finally:
            ray_cluster["add_node"]()  # the session's other tests get their second node back
    if errors:
        raise AssertionError("the thread watching for node 2's loop failed") from errors[0]
    # The whole node was killed (its raylet and the worker running the loop), and Ray saw it die.
    assert killed, "node 2 never ran a loop once every running loop had checkpointed (nothing was killed)"
    commands = [cmd for _, cmd in killed]
    assert any("/raylet/raylet " in cmd for cmd in commands) and any(c.startswith("ray::_ray_job") for c in commands), commands
    assert all(not n["Alive"] for n in ray.nodes() if n["NodeID"] in node2_id) and len(node2_id) == 1
    # (d) The killed loop resumed, on the head, from the checkpoint it had at the kill, and no other loop resumed.
    resumed = [m for m in map(_RESUMED.match, worker_log_lines(ray_cluster["temp_dir"])) if m and str(out) in m["path"]]
    assert len(resumed) == 1, [m.group(0) for m in resumed]
    folder, k = Path(resumed[0]["path"]).parent, int(resumed[0]["k"])
    assert folder in at_kill and k == at_kill[folder] and cfg.checkpoint_every <= k < cfg.iterations, (at_kill, k)
    assert int(resumed[0]["n"]) == cfg.iterations and int(resumed[0]["pid"]) not in {pid for pid, _ in killed}
    assert folder == out / f"seed_{resumed[0]['seed']}" / resumed[0]["method"]
    # (a, b) It finished with the local run's table, statistics and curves (timings aside).
    assert _without_timings(table) == _without_timings(local)
    for name in ("table1.json", "statistics.json", "curves.json"):
        a, b = (json.loads((tmp_path / run / name).read_text()) for run in ("local", "ray"))
        assert _without_timings(a) == _without_timings(b), name
    for name in ("statistics.md", "curves.csv", "sector_shares.csv"):
        assert (tmp_path / "local" / name).read_text() == (out / name).read_text(), name
    # (c) Every loop holds exactly its cfg.iterations pushes, those of the local loop, in order.
    _same_pushes(tmp_path / "local", out)
    loops = sorted(out.glob("**/result.pt"))
    assert len(loops) == len(cfg.methods) * cfg.seeds
    assert all(_pushes(p.parent).batch_size[0] == cfg.iterations for p in loops)
    # Nothing half-written left behind (the killed node's temporaries were cleaned by the resumed loop's writes).
    assert _checkpoints(out) == 0 and not list(out.glob("**/.*.tmp-*"))
