"""examples/intrinsic_ppo.py at a tiny scale: PPO runs with each reward, and the rewards are what they say."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_comparison_runs_and_writes_its_curves(tmp_path):
    cmd = [sys.executable, str(REPO / "examples" / "intrinsic_ppo.py"), "--seeds", "2", "--frames", "200",
           "--frames-per-batch", "100", "--episode-steps", "50", "--minibatch", "50", "--ppo-epochs", "1",
           "--no-progress", "--out", str(tmp_path)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "intrinsic_ppo.json").read_text())
    methods = result["methods"]
    assert set(methods) == {"curio", "rnd", "none"}
    for m in methods.values():
        assert m["frames"] == [100, 200] and len(m["curve_mean"]) == 2 and len(m["final_return_per_seed"]) == 2
        assert m["final_return"]["ci_low"] <= m["final_return"]["estimate"] <= m["final_return"]["ci_high"]
        assert all(0.0 <= v <= 1.0 for v in m["curve_mean"])  # the task's reward per step lies in [0, 1]
    # the intrinsic rewards are there where they are added and nowhere else
    assert methods["curio"]["intrinsic_per_step_mean"] > 0 and methods["rnd"]["intrinsic_per_step_mean"] > 0
    assert methods["none"]["intrinsic_per_step_mean"] == 0.0
    with (tmp_path / "intrinsic_ppo.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 3 * 2
    assert (tmp_path / "intrinsic_ppo.png").read_bytes()[:4] == b"\x89PNG"
