"""scripts/measure_physics_step.py end to end, as a subprocess with tiny settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}  # this checkout's curio


def test_measure_physics_step_script(tmp_path, script_main):
    md, js = tmp_path / "step.md", tmp_path / "step.json"
    cmd = [sys.executable, str(REPO / "scripts" / "measure_physics_step.py"), "--pushes", "3", "--seed", "2",
           "--rates", "1200", "300", "--threads", "1", "--out-md", str(md), "--out-json", str(js), "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=ENV)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(js.read_text())
    ref, coarse = summary["rows"]["1200"], summary["rows"]["300"]
    assert ref["agreement"] == 1.0 and ref["final_position_mm"]["max"] == 0.0  # the reference against itself
    assert ref["substeps"] == 40 and coarse["substeps"] == 10
    assert 0.0 <= coarse["agreement"] <= 1.0 and coarse["final_position_mm"]["max"] > 0.0  # another step, other numbers
    assert summary["chosen_rate"] in (1200, 300)
    assert "| 1/300 s | 10 |" in md.read_text()
    with pytest.raises(SystemExit, match="multiples of 30"):  # in this process: refused before any work
        script_main("measure_physics_step")(["--rates", "1000", "--out-md", "", "--out-json", ""])
