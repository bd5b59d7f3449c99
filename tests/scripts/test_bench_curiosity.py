"""scripts/bench_curiosity.py as a subprocess, tiny: the parts of an active-loop iteration, timed side by side."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ROWS = ["push (collector)", "  its physics alone", "  its command's choice", "  its planning (IK)", "observe (all)",
        "  of which model updates", "    their arithmetic",
        "  of which error + IAC", "iteration", "physics + arithmetic"]
RATIOS = {"push / its physics": ("push (collector)", "  its physics alone"),
          "updates / their arithmetic": ("  of which model updates", "    their arithmetic"),
          "iteration / (physics + arithmetic)": ("iteration", "physics + arithmetic")}


@pytest.mark.parametrize("level", ["step", "push"])
def test_bench_curiosity_times_each_part_of_the_loop_beside_its_physics_and_arithmetic(tmp_path, level):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "bench_curiosity.py"), "--iterations", "3", "--kappa", "2",
                           "--updates-per-push", "1", "--batch-size", "1", "--level", level, "--out", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["config"] == {"iterations": 3, "kappa": 2, "updates_per_push": 1, "batch_size": 1, "seed": 0, "level": level,
                           "out": str(out)}
    per = r["per_iteration_seconds"]
    assert list(per) == ROWS and all(len(v) == 3 for v in per.values())
    rows = r["seconds_per_iteration"]
    assert list(rows) == ROWS
    assert all(math.isfinite(v) and v > 0 for v in rows.values()), rows
    ratios = {name: v / rows["push (collector)"] for name, v in rows.items()}
    assert all(math.isfinite(v) and v > 0 for v in ratios.values()) and ratios["push (collector)"] == 1.0
    # the parts add up: observe = model updates + the rest, an iteration = push + observe
    assert rows["  of which model updates"] + rows["  of which error + IAC"] == pytest.approx(rows["observe (all)"])
    assert rows["push (collector)"] + rows["observe (all)"] == pytest.approx(rows["iteration"])
    assert rows["  its physics alone"] + rows["    their arithmetic"] == pytest.approx(rows["physics + arithmetic"])
    assert rows["  its command's choice"] < rows["push (collector)"]  # the policy's call is a part of the push
    for name in ROWS:
        assert rows[name] == pytest.approx(sum(per[name]) / 3)
    assert {name: r["ratios"][name] for name in RATIOS} == {name: pytest.approx(rows[a] / rows[b]) for name, (a, b) in RATIOS.items()}
    assert isinstance(r["regions"], int) and r["regions"] >= 2  # kappa 2: the third push splits the one region
    assert isinstance(r["cores"], int) and r["cores"] >= 1
    # the printed table: each part's ms and its ratio to the push, from the same numbers
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(f"active loop ({level} env), 3 iterations, kappa 2, 1 updates x batch 1;")
    assert lines[0].endswith(f"{r['regions']} regions at the end")
    printed = {line[:28].rstrip(): line[28:].split() for line in lines[2:12]}
    assert list(printed) == [name.rstrip() for name in ROWS]
    for name in ROWS:
        ms, ratio = map(float, printed[name.rstrip()])
        assert ms == pytest.approx(rows[name] * 1000, abs=0.051) and ratio == pytest.approx(ratios[name], abs=0.0051)
    for line, name in zip(lines[12:15], RATIOS):
        assert line.startswith(name) and float(line[len(name):]) == pytest.approx(r["ratios"][name], abs=0.0051)


@pytest.mark.parametrize(("flag", "value", "what"), [("--iterations", "0", "an int >= 1"), ("--kappa", "1", "an int >= 2"),
                                                     ("--batch-size", "0", "an int >= 1"), ("--level", "episode", "'step' or 'push'")])
def test_bench_curiosity_refuses_settings_out_of_range(script_main, flag, value, what):
    with pytest.raises(SystemExit, match=rf"bench_curiosity.py: error: {flag} must be {what}, got {value}"):
        script_main("bench_curiosity")([flag, value, "--out", ""])


def test_bench_curiosity_defaults_to_the_experiments_settings(script_main):
    from curio.experiments._curiosity import CuriosityConfig

    script_main("bench_curiosity")
    cfg = sys.modules["_curio_script_bench_curiosity"].BenchCuriosityConfig()
    assert (cfg.updates_per_push, cfg.batch_size) == (CuriosityConfig().updates_per_push, CuriosityConfig().batch_size)
