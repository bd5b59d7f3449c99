"""scripts/curiosity_collect.py end to end, as a subprocess with tiny settings, and --resume."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "curiosity_collect.py"


def test_curiosity_collect_script_runs_and_resumes(tmp_path):
    out = tmp_path / "cur"
    tiny = ["--seeds", "1", "--d0-size", "12", "--iterations", "6", "--test-size", "6", "--offline-max-epochs", "3",
            "--kappa", "3", "--n-candidates", "50", "--checkpoint-every", "2", "--consolidate-epochs", "4", "--workers", "1", "--no-progress"]
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), *tiny], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = json.loads((out / "table1.json").read_text())
    for name in ("offline", "active", "random", "random_regions"):
        assert set(table[name]) >= {"avg_sse", "std", "heldout_avg_sse"}
        assert table[name]["avg_sse"] > 0
    assert table["config"]["iterations"] == 6
    for name in ("active", "random", "random_regions"):  # every method consolidated, the numbers before it kept
        assert set(table[name]["before_consolidation"]) >= {"avg_sse", "heldout_avg_sse"}
    assert "not consolidated" in proc.stdout and "active / offline" in proc.stdout
    for fig in ("fig5_start_position_frequency.png", "fig6_region_frequency.png", "fig7_region_progress.png", "partition.png"):
        assert (out / fig).stat().st_size > 1000, fig
    assert "active" in proc.stdout and "offline" in proc.stdout
    again = subprocess.run([sys.executable, str(SCRIPT), "--resume", str(out), "--no-progress"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads((out / "table1.json").read_text())["active"] == table["active"]
    other = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), *tiny[:-1], "--iterations", "7"],
                           capture_output=True, text=True, timeout=600)
    assert other.returncode != 0 and "holds a curiosity run; it is finished" in other.stderr and "--overwrite" in other.stderr
    missing = subprocess.run([sys.executable, str(SCRIPT), "--resume", str(tmp_path / "nothing")], capture_output=True, text=True, timeout=600)
    assert missing.returncode != 0 and "config.json missing" in missing.stderr
