"""scripts/collect_dataset.py end to end, as a subprocess with tiny settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from curio.envs import load_dataset

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}  # this checkout's curio


def test_collect_dataset_script(tmp_path, script_main):
    out = tmp_path / "ds"
    cmd = [sys.executable, str(REPO / "scripts" / "collect_dataset.py"), "--n", "4", "--seed", "1", "--out", str(out),
           "--workers", "2", "--no-progress", "--start-positions", "2", "17"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=ENV)
    assert proc.returncode == 0, proc.stderr
    assert "4 pushes in" in proc.stdout
    data = load_dataset(out, expect_start_positions=[2, 17])
    assert data.batch_size[0] == 4
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == 4 and set(summary["outcome_rates"]) == {"slide", "flip", "none"}
    labels = json.loads((out / "metadata.json").read_text())["outcomes"]
    for label in ("slide", "flip"):
        assert (out / "pictures" / f"{label}.png").exists() == (label in labels)
    with pytest.raises(SystemExit, match="overwrite"):  # in this process: refused before any work
        script_main("collect_dataset")(cmd[2:])
