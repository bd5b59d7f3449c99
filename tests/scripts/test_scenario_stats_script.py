"""scripts/scenario_stats.py end to end, as a subprocess with tiny settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def test_scenario_stats_script(tmp_path, script_main):
    cmd = [sys.executable, str(REPO / "scripts" / "scenario_stats.py"), "--scenario", "distractor", "--n", "3",
           "--commands", "1", "--repeats", "3", "--seed", "1", "--out", str(tmp_path), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "18 pushes in" in proc.stdout
    stats = json.loads((tmp_path / "scenario_stats.json").read_text())
    sectors = stats["sectors"]
    assert set(sectors) == {"learnable", "unlearnable", "trivial"}
    # Repeats of one command: the learnable sector's land on the same pose, the trivial sector's never move.
    assert sectors["learnable"]["repeat_position_sd_mm"] == 0.0
    assert sectors["trivial"]["mean_moved_mm"] < 0.1 and sectors["trivial"]["outcome_rates"]["none"] == 1.0
    with pytest.raises(SystemExit, match="scenario"):  # in this process: refused before any work
        script_main("scenario_stats")(["--scenario", "noisy", "--out", str(tmp_path / "bad")])
    assert not (tmp_path / "bad").exists()
