"""scripts/goal_benchmark.py at a tiny scale: its outputs, and the references it sets the planner against."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
METHODS = {"planner_cem", "planner_random", "oracle", "nearest_neighbour", "random"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("goals")
    cmd = [sys.executable, str(REPO / "scripts" / "goal_benchmark.py"), "--goals", "5", "--train", "20", "--candidates", "24",
           "--seeds", "2", "--epochs", "2", "--members", "2", "--timed-goals", "2", "--timing-candidates", "40", "--resamples", "100",
           "--positions", "5", "17", "--no-progress", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "goal_benchmark.json").read_text()), proc.stdout


def test_outputs_hold_every_method_with_intervals(run):
    out, result, stdout = run
    assert result["format"] == "curio.goal_benchmark" and result["seeds"] == [0, 1]
    assert result["config"]["members"] == 2  # the planner's model: a stack of two, averaged
    assert set(result["methods"]) == METHODS and sum(result["goal_labels"].values()) == 10
    for entry in result["methods"].values():
        for metric in ("success", "affordance_right", "final_position_mm", "final_yaw_deg", "final_cost"):
            v = entry[metric]
            assert v["ci_low"] <= v["mean"] <= v["ci_high"] and len(v["per_seed"]) == 2
        assert 0 <= entry["success"]["mean"] <= entry["affordance_right"]["mean"] <= 1
    timing = result["planning_ms_per_goal"]
    assert timing["candidates"] == 40 and timing["random_shooting"] > 0 and timing["cem"] > 0
    with (out / "goal_benchmark.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["method"] for r in rows} == METHODS and len(rows) == 5 * 5
    assert (out / "goal_benchmark.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "planner_cem" in stdout and "ms" in stdout


def test_the_oracle_is_the_best_of_the_candidate_set(run):
    _, result, _ = run
    m = result["methods"]
    # the oracle takes the truly cheapest of the candidates random shooting and the random method choose among
    for other in ("planner_random", "random"):
        for seed in range(2):
            assert m["oracle"]["final_cost"]["per_seed"][seed] <= m[other]["final_cost"]["per_seed"][seed] + 1e-9
    assert result["success_ratio_to_oracle"]["oracle"] == pytest.approx(1.0)


@pytest.mark.parametrize("args, flag", [(["--goals", "0"], "--goals"), (["--candidates", "2"], "--candidates"),
                                        (["--train", "3"], "--train"), (["--checkpoint", "/nonexistent/wm.pt"], "--checkpoint")])
def test_bad_flags_are_refused_naming_them(script_main, capsys, args, flag):
    with pytest.raises(SystemExit):
        script_main("goal_benchmark")(args)
    assert flag in capsys.readouterr().err
