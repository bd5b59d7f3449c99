"""scripts/sweep.py end to end on the local pool, as subprocesses: the table, its statistics, --resume."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "sweep.py"
TINY = ["--seeds", "2", "--d0-size", "12", "--iterations", "4", "--test-size", "6", "--offline-max-epochs", "3",
        "--kappa", "3", "--n-candidates", "50", "--checkpoint-every", "2", "--consolidate-epochs", "2",
        "--updates-per-push", "2", "--workers", "1", "--no-progress"]
GRID = ["--grid", "method=active,random", "kappa=3,4", "--baseline", "method=random"]


def _run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=900)


def _mtimes(runs: Path) -> dict[str, int]:
    return {str(p.relative_to(runs)): p.stat().st_mtime_ns for p in runs.glob("**/result.pt")}


def test_sweep_script_writes_the_table_and_resumes_skipping_finished_runs(tmp_path, sweep_main):
    out = tmp_path / "sweep"
    proc = _run("--out", out, *TINY, *GRID)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = json.loads((out / "sweep_table.json").read_text())
    names = [r["setting"] for r in table["rows"]]
    assert names == ["method=active,kappa=3", "method=active,kappa=4", "method=random,kappa=3", "method=random,kappa=4"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(names)
    for r in table["rows"]:
        per = r["per_seed"]["heldout_avg_sse"]
        assert len(per) == 2 and all(v > 0 for v in per)
        s = r["heldout_avg_sse"]
        assert s["mean"] == pytest.approx(sum(per) / 2) and s["ci_low"] <= s["mean"] <= s["ci_high"]
        assert min(per) - 1e-6 <= s["ci_low"] and s["ci_high"] <= max(per) + 1e-6
        v = r["vs_baseline"]
        assert v["baseline"] == r["setting"].replace("method=active", "method=random")
        base = next(b for b in table["rows"] if b["setting"] == v["baseline"])["per_seed"]["heldout_avg_sse"]
        assert v["delta"] == pytest.approx(sum(a - b for a, b in zip(per, base)) / 2)
        assert v["ci_low"] - 1e-6 <= v["delta"] <= v["ci_high"] + 1e-6
        lower = sum(0.5 if a == b else float(a < b) for a, b in zip(per, base)) / 2
        assert v["p_lower"] == pytest.approx(lower)
        for seed in range(2):  # every run finished with all its pushes
            assert (out / "runs" / r["setting"] / f"seed_{seed}" / "result.pt").is_file()
    baseline_rows = [r for r in table["rows"] if r["options"]["method"] == "random"]
    assert all(r["vs_baseline"]["delta"] == 0 for r in baseline_rows)
    rows = list(csv.DictReader((out / "sweep_table.csv").open()))
    assert [r["setting"] for r in rows] == names and float(rows[0]["heldout_avg_sse_mean"]) == pytest.approx(
        table["rows"][0]["heldout_avg_sse"]["mean"], rel=1e-5)
    assert "method=active,kappa=3" in proc.stdout and "(baseline)" in proc.stdout
    # both kappas share D_0 and the offline model (kappa shapes only the loops)
    assert len(list((out / "data").iterdir())) == 1

    # Half-finished: one run lost its result, another one is mid-loop (a checkpoint, no result).
    before = _mtimes(out / "runs")
    shutil.rmtree(out / "runs" / names[0] / "seed_1")
    (out / "runs" / names[3] / "seed_0" / "result.pt").unlink()
    (out / "sweep_table.json").unlink()
    again = _run("--resume", out, "--no-progress")
    assert again.returncode == 0, again.stderr[-3000:]
    after = _mtimes(out / "runs")
    assert set(after) == set(before)
    redone = {k for k in after if after[k] != before.get(k)}
    assert redone == {f"{names[0]}/seed_1/result.pt", f"{names[3]}/seed_0/result.pt"}  # only the unfinished runs ran
    assert json.loads((out / "sweep_table.json").read_text())["rows"] == table["rows"]
    assert [m["resumed"] for m in json.loads((out / "machine.json").read_text())] == [False, True]  # started, resumed

    # the refusals in this process: each is refused before any work
    with pytest.raises(SystemExit, match="holds a sweep; it is finished.*--resume"):
        sweep_main(["--out", str(out), *TINY, *GRID])
    with pytest.raises(SystemExit, match="--kappa cannot be given with --resume"):
        sweep_main(["--resume", str(out), "--kappa", "5"])


@pytest.mark.parametrize("args, message", [
    (["--grid", "alpha=1,2"], "'alpha' is not a setting a sweep can vary"),
    (["--grid", "kappa=3,x"], "grid kappa: 'x' is not an int"),
    (["--grid", "epsilon=0.1,nan"], "grid epsilon: 'nan' is not a finite number"),
    (["--grid", "kappa=3,3"], "values repeat"),
    (["--grid", "method=active,greedy"], "'greedy' is not one of"),
    (["--grid", "seeds=1,2"], "'seeds' is not a setting a sweep can vary"),
    (["--grid", "kappa"], "a grid entry is NAME=V1,V2"),
    (["--grid", "kappa=3,4", "--baseline", "kappa=5"], "the grid has no setting method=active,kappa=5"),
    (["--grid", "kappa=3,4", "--baseline", "lr=0.1"], "baseline: ['lr'] are not dimensions of the grid"),
    (["--grid", "epsilon=0.5,2.0"], "CuriosityConfig.epsilon must be a number in [0, 1]"),
    (["--metric", "return"], "--metric must be one of"),
    (["--ray", "not an address"], "--ray must be 'local'"),
])
def test_sweep_script_names_what_is_wrong_before_any_work(sweep_main, tmp_path, args, message):
    with pytest.raises(SystemExit) as e:
        sweep_main(["--out", str(tmp_path / "s"), "--no-progress", *args])
    assert str(e.value.code).startswith("sweep.py: error: ") and message in str(e.value.code)
    assert not (tmp_path / "s").exists()


@pytest.fixture
def sweep_main(script_main):
    """The script's main, imported (in this process: the error checks need no subprocess each)."""
    return script_main("sweep")
