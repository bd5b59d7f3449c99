"""The world-model benchmark script, run as a subprocess with tiny settings."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from curio.world_models import available_backends

ROOT = Path(__file__).resolve().parents[2]


def test_bench_runs_and_writes_every_row(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench_world_model.py"), "--sequences", "32", "--steps", "6",
         "--folds", "3", "--epochs", "2", "--kernel-threads", "2", "--torch-measure", "16", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    sec = res["seconds_per_epoch"]
    backends = [b for b in ("native", "torch") if available_backends()[b] == "available"]
    assert res["measured_backends"] == backends and res["kernel_threads"] == 2
    for b in (1, 16):
        assert sec[f"nn.LSTM b={b}"] > 0
        for be in backends:
            assert res["ratios"][f"peephole {be} / nn.LSTM, b={b}"] == sec[f"peephole {be} b={b}"] / sec[f"nn.LSTM b={b}"]
        if "native" in backends:  # the eager calls through the registered operators, beside the autograd Functions
            key = f"peephole native ops / native, b={b}"
            assert res["ratios"][key] == sec[f"peephole native ops b={b}"] / sec[f"peephole native b={b}"] and key in proc.stdout
    for be in backends:
        for label in ("train step", "plain SGD"):
            epochs = res["folds_epochs"][f"{be}, {label}"]
            assert len(epochs["batched"]) == 2 and len(epochs["sequential"]) == 2
            batched, sequential = sec[f"3 folds batched b=16, {be}, {label}"], sec[f"3 folds sequential b=16, {be}, {label}"]
            assert batched == min(epochs["batched"]) > 0
            key = f"sequential / batched, 3 folds, {be}, {label}"
            assert res["ratios"][key] == sequential / batched and key in proc.stdout
    if len(backends) == 2:
        assert "peephole torch / native, b=16" in proc.stdout and "3 folds batched torch / native, train step" in proc.stdout


def test_bench_refuses_a_bad_setting_by_its_flag():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_world_model.py"), "--folds", "0"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "--folds must be an int >= 1, got 0" in proc.stderr
