"""scripts/bench_env.py's batch rows end to end, as a subprocess with tiny settings (no timing is asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}  # this checkout's curio


def test_bench_env_batch_rows(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(REPO / "scripts" / "bench_env.py"), "--no-per-step", "--batch-pushes", "3",
           "--repeats", "1", "--no-ray", "--collect", "2", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=ENV)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.read_text())
    cores = os.cpu_count() or 1
    rows = summary["batch"]
    assert {f"physics_ceiling_{cores}", f"batch_{cores}", "physics_ceiling_1", "batch_1", "collect_pushes_local",
            f"physics_ceiling_{cores}_again"} <= set(rows)
    assert rows[f"physics_ceiling_{cores}"]["ratio_to_ceiling"] == 1.0
    assert all(r["pushes_per_s"] > 0 and r["ratio_to_ceiling"] > 0 for r in rows.values())
    assert summary["collect_dataset"]["pushes"] == 2 and summary["collect_dataset"]["ratio_to_ceiling"] > 0
    assert "collect_pushes_local" in proc.stdout and "of the batch rows' ceiling" in proc.stdout
    # the same pushes' ceiling: timed before, between and after the collects (1 repeat: 2 ceilings, 1 collect)
    collect = summary["collect_dataset"]
    assert len(collect["same_pushes_ceiling_seconds"]) == 2 and len(collect["collect_seconds"]) == 1
    assert collect["ratio_to_same_pushes_ceiling"] == min(collect["same_pushes_ceiling_seconds"]) / collect["seconds"]
    assert collect["pair_ratios_to_same_pushes_ceiling"] == [
        sum(collect["same_pushes_ceiling_seconds"]) / 2 / collect["seconds"]]
    assert "the same 2 pushes' physics-only ceiling" in proc.stdout
    # the physics alone costs less CPU than the whole collect (planning, reading and the rest come on top)
    assert 0 < collect["cpu_ratio_to_same_pushes_ceiling"] < 1
    prof = summary["collect_dataset"]["profile_ms_per_push"]
    assert {"plan", "setup", "read", "assemble", "rollout", "other", "python_share"} <= set(prof)
    # 2 new pushes: each planned, each simulated (about 1,800 physics steps: milliseconds of CPU at least)
    assert prof["plan"] > 0 and prof["read"] > 0 and prof["rollout"] > 1.0
    assert prof["python_share"] == (prof["plan"] + prof["setup"] + prof["read"] + prof["assemble"]) / prof["rollout"]
    assert "Python work / rollout threads' work" in proc.stdout


@pytest.mark.slow
def test_bench_env_per_step_rows_beside_the_whole_push_env_and_its_physics(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(REPO / "scripts" / "bench_env.py"), "--pushes", "2", "--batch-pushes", "0",
           "--repeats", "1", "--no-ray", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=ENV)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(out.read_text())["results"]
    names = ["raw_mujoco", "dm_control", "torchrl", "parallel_env_2", "physics_only", "torchrl_whole_push",
             "parallel_whole_push_2"]
    assert list(rows) == names
    for r in rows.values():
        assert r["pushes_per_s"] == pytest.approx(2 / r["seconds"])
        assert r["time_ratio_to_raw"] == pytest.approx(r["seconds"] / rows["raw_mujoco"]["seconds"])
        assert r["time_ratio_to_physics"] == pytest.approx(r["seconds"] / rows["physics_only"]["seconds"])
    printed = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()[2:9]}
    assert list(printed) == names
    assert float(printed["torchrl_whole_push"][-1]) == pytest.approx(rows["torchrl_whole_push"]["time_ratio_to_physics"], abs=0.006)
