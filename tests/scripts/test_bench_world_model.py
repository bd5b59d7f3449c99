"""The world-model benchmark script, run as a subprocess with tiny settings."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bench_runs_and_writes_every_row(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench_world_model.py"), "--sequences", "32", "--steps", "6",
         "--folds", "3", "--epochs", "2", "--kernel-threads", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    sec = res["seconds_per_epoch"]
    for row in ("nn.LSTM b=1", "peephole eager b=1", "nn.LSTM b=16", "peephole eager b=16"):
        assert sec[row] > 0, row
    for label in ("train step", "plain SGD"):
        assert len(res["folds_epochs"][label]["batched"]) == 2 and len(res["folds_epochs"][label]["sequential"]) == 2
        batched, sequential = sec[f"3 folds batched b=16, {label}"], sec[f"3 folds sequential b=16, {label}"]
        assert batched == min(res["folds_epochs"][label]["batched"]) > 0
        assert res["ratios"][f"sequential / batched, 3 folds, {label}"] == sequential / batched
        assert f"sequential / batched, 3 folds, {label}" in proc.stdout
