"""scripts/learning_vs_data.py on a run folder whose errors follow a known power law."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BUDGETS = (0, 100, 200, 300)


def _write_run(folder: Path, shares: dict[str, list[float]], exponent: float, unlearnable: dict[str, float] | None = None,
               kappa: int = 17) -> None:
    """curves.csv, sector_shares.csv and config.json as curiosity_collect.py writes them: error = 0.01 * pushes^exponent.

    ``unlearnable``: each method's share of its pushes in the unlearnable sector (every seed and budget alike; default 0.3).
    """
    seeds = [f"seed_{i}" for i in range(len(next(iter(shares.values()))))]
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"format": "curio.curiosity_run", "config": {"kappa": kappa, "epsilon": 0.3}}))
    with (folder / "curves.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "sector", "pushes", "mean", "ci_low", "ci_high", *seeds])
        for method, per_seed in shares.items():
            for p in BUDGETS:
                errs = [0.01 * (s * p) ** exponent if p else 0.02 for s in per_seed]
                w.writerow([method, "learnable", p, sum(errs) / len(errs), 0, 0, *errs])
                w.writerow([method, "unlearnable", p, 0.05, 0, 0, *[0.05] * len(seeds)])
    with (folder / "sector_shares.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "sector", "pushes", "kind", "mean", "ci_low", "ci_high", *seeds])
        for method, per_seed in shares.items():
            for p in BUDGETS[1:]:
                w.writerow([method, "learnable", p, "cumulative", 0, 0, 0, *per_seed])
                w.writerow([method, "learnable", p, "window", 0, 0, 0, *[0.9] * len(seeds)])  # not read
                w.writerow([method, "unlearnable", p, "cumulative", 0, 0, 0, *[(unlearnable or {}).get(method, 0.3)] * len(seeds)])


def test_the_exponent_and_what_the_target_needs(tmp_path, script_main):
    run = tmp_path / "run"
    # active sends 0.5 of its pushes to the sector, random 0.25-0.35; error ~ pushes^-0.5 for both
    _write_run(run, {"active": [0.5, 0.5, 0.5], "random_regions": [0.25, 0.3, 0.35]}, exponent=-0.5,
               unlearnable={"active": 0.2, "random_regions": 0.3})
    cmd = [sys.executable, str(REPO / "scripts" / "learning_vs_data.py"), "--run", str(run), "--resamples", "50"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((run / "learning_vs_data.json").read_text())
    for method in ("active", "random_regions"):
        r = result["methods"][method]
        assert r["seeds"] == 3 and r["points"] == 9  # budgets 100, 200, 300 of each seed (0 is left out)
        assert r["exponent"] == pytest.approx(-0.5, abs=1e-9)
        assert r["exponent_ci"] == pytest.approx([-0.5, -0.5], abs=1e-9)
    c = result["comparison"]
    assert c["method_pushes"] == pytest.approx(150) and c["baseline_pushes"] == pytest.approx(90)
    assert c["data_ratio"] == pytest.approx(150 / 90)
    assert c["most_pushes_any_model_could_send"] == pytest.approx(300 * 0.7 + 0.3 * 90)
    by = c["by_exponent"]["active"]
    assert by["error_ratio_this_data_ratio_buys"] == pytest.approx((150 / 90) ** -0.5)
    assert by["data_ratio_the_target_needs"] == pytest.approx(0.85 ** (1 / -0.5))
    assert "a ratio of 0.85 needs 1.38x the pushes" in proc.stdout
    # the avoidance bound at 100 pushes, kappa 17: 18 uniform pushes, then 82 of which 0.3 are random
    a = result["avoidance"]
    assert a["kappa"] == 17 and a["uniform_pushes_before_the_first_split"] == 18 and a["baseline_share"] == pytest.approx(0.3)
    assert a["least_share"] == pytest.approx((18 + 82 * 0.3) * 0.3 / 100) and a["least_ratio"] == pytest.approx(0.426)
    assert a["greedy_share_the_target_allows"] == pytest.approx((15 - 18 * 0.3 - 82 * 0.3 * 0.3) / (82 * 0.7))
    assert a["methods"]["random_regions"]["greedy_share"] == pytest.approx(0.3)  # uniform choice: its greedy picks are uniform too
    assert a["methods"]["active"]["greedy_share"] == pytest.approx((20 - 5.4 - 7.38) / 57.4)
    assert a["methods"]["active"]["ratio"] == pytest.approx(2 / 3)
    assert "the least an IAC-family model could reach 0.128 (0.43x)" in proc.stdout
    # an exponent that is not negative: no data ratio reaches the target
    flat = tmp_path / "flat"
    _write_run(flat, {"active": [0.5, 0.5], "random_regions": [0.3, 0.3]}, exponent=0.0)
    script_main("learning_vs_data")(["--run", str(flat), "--resamples", "5"])
    assert json.loads((flat / "learning_vs_data.json").read_text())[
        "comparison"]["by_exponent"]["active"]["data_ratio_the_target_needs"] is None  # strict JSON: null, not Infinity


def _refused_run(tmp_path: Path, kind: str) -> Path:
    """A run folder of the given kind for a refusal test (see REFUSALS)."""
    run = tmp_path / "run"
    if kind == "missing":
        return tmp_path / "nothing"
    if kind == "one method":
        _write_run(run, {"active": [0.5, 0.5]}, exponent=-0.3)
        return run
    _write_run(run, {"active": [0.5, 0.5], "random_regions": [0.4, 0.6]}, exponent=-0.3, kappa=1 if kind == "kappa 1" else 17)
    if kind == "config not json":
        (run / "config.json").write_text("{not json")
    elif kind == "malformed curves":
        (run / "curves.csv").write_text("method,sector,pushes,seed_0\nactive,learnable,many,0.1\n")
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    return run


# (the run folder, the arguments after --run, what the one-line error says after "learning_vs_data.py: error: ")
REFUSALS = [
    ("missing", [], "--run: .*curves.csv is missing"),
    ("one method", [], "--baseline: 'random_regions' is not in the run"),
    ("kappa 1", [], "--run: .*config.json has kappa 1"),
    ("config not json", [], "--run: .*config.json gives no kappa"),
    ("malformed curves", [], "--run: .*malformed row"),
    ("two methods", ["--epsilon", "1.5"], "--epsilon"),
    ("two methods", ["--at", "400"], "--at: budget 400"),
    ("two methods", ["--avoid-at", "18"], "--avoid-at: 18 pushes end before the first split"),
    ("two methods", ["--avoid-at", "150"], "--avoid-at: budget 150"),
    ("two methods", ["--min-pushes", "1000"], "--min-pushes: 'active' \\(--method\\) has no budget >= 1000"),
    ("two methods", ["--baseline", "active"], "--baseline must differ from --method, got 'active'"),
    ("two methods", ["--method", "banana"], "--method: 'banana' is not in the run"),
    ("two methods", ["--resamples", "100000000000"], "--resamples must be an int >= 1 and <= 10000000"),
    ("two methods", ["--out", "{tmp}/folder"], "--out must be a file, got the folder"),
    ("two methods", ["--out", "{tmp}/file/x.json"], "--out: .* lies under .*which is a file"),
]


@pytest.mark.parametrize(("kind", "args", "message"), REFUSALS, ids=[f"{k}: {' '.join(a) or 'no flag'}" for k, a, _ in REFUSALS])
def test_a_refusal_names_the_flag_in_one_line_and_writes_nothing(tmp_path, script_main, capsys, kind, args, message):
    run = _refused_run(tmp_path, kind)
    with pytest.raises(SystemExit, match="learning_vs_data.py: error: " + message):
        script_main("learning_vs_data")(["--run", str(run), *(a.format(tmp=tmp_path) for a in args)])
    assert "Traceback" not in capsys.readouterr().err
    assert not (run / "learning_vs_data.json").exists() and not (run / "gaps.png").exists()


def test_coverage_by_start_position_on_a_real_run(tmp_path, script_main):
    """On a tiny real run: per start position of the sector, the loops' pushes, held-out errors and theta spread."""
    import numpy as np

    from curio.envs import load_dataset
    from curio.experiments import CuriosityConfig, load_loop_result, push_positions, run_curiosity_experiment

    run = tmp_path / "run"
    learnable = (2, 5, 6, 8, 9, 11, 12, 14, 15, 17, 18)
    cfg = CuriosityConfig(out=str(run), scenario="distractor", trivial_positions=(3,), seeds=2,
                          d0_size=8, test_size=30, iterations=8, offline_max_epochs=2, workers=1, kappa=2, n_candidates=20,
                          updates_per_push=1, batch_size=2, consolidate_epochs=0, curve_every=4, budgets=(4, 8),
                          bootstrap_resamples=100, checkpoint_every=4, methods=("active", "random_regions"), progress=False)
    run_curiosity_experiment(cfg)
    script_main("learning_vs_data")(["--run", str(run), "--at", "8", "--min-pushes", "4", "--avoid-at", "4", "--resamples", "20"])
    cov = json.loads((run / "learning_vs_data.json").read_text())["coverage"]
    assert cov["sector"] == "learnable" and cov["at"] == 8 and sorted(map(int, cov["positions"])) == list(learnable)
    test_positions = np.array(push_positions(load_dataset(run / "heldout")))
    for method in ("active", "random_regions"):
        loops = [load_loop_result(run, method, s) for s in (0, 1)]
        for q in learnable:
            row = cov["positions"][str(q)]
            assert row["test_pushes"] == int((test_positions == q).sum())
            counts = [sum(h["position"] == q for h in r["history"]) for r in loops]
            assert row[method]["pushes"] == pytest.approx(np.mean(counts))
            if row["test_pushes"]:
                errs = [float(r["curve"]["heldout_sse"][-1][test_positions == q].double().mean()) for r in loops]
                assert row[method]["error"] == pytest.approx(np.mean(errs))
            if any(counts):
                assert 0.2 <= row[method]["top_fifth"] <= 1.0  # at least a fifth of a position's pushes lie in its top fifth
            else:
                assert row[method]["top_fifth"] is None
        # the learnable pushes by 8, position by position, add up to the sector's share in sector_shares.csv
        with (run / "sector_shares.csv").open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if (r["method"], r["sector"], r["pushes"], r["kind"]) ==
                    (method, "learnable", "8", "cumulative")]
        assert sum(cov["positions"][str(q)][method]["pushes"] for q in learnable) == pytest.approx(8 * float(rows[0]["mean"]))
    assert sum(cov["positions"][str(q)]["active"]["pushes"] for q in learnable) > 0  # the check above had pushes to count
    # The gaps: each held-out learnable push's least theta distance to a push at its position that the machine
    # learned from (the loop's first 8 and D_0's), recomputed here from the pushes themselves.
    from curio.envs import action_to_command

    def commands(pushes):
        return np.array([action_to_command(a, None) for a in pushes["action"][:, 0].numpy()], dtype=float)

    gaps = json.loads((run / "learning_vs_data.json").read_text())["gaps"]
    test = commands(load_dataset(run / "heldout"))
    mine = np.isin(test[:, 0], learnable)
    for method in ("active", "random_regions"):
        found = []
        for s in (0, 1):
            seen = np.concatenate([commands(load_loop_result(run, method, s)["pushes"][:8]),
                                   commands(load_dataset(run / f"seed_{s}" / "d0"))])
            for q, th in test[mine]:
                here = seen[seen[:, 0] == q, 1]
                found.append(round(np.abs(here - th).min(), 3) if len(here) else math.inf)
        found = np.array(found)
        g = gaps["methods"][method]
        assert g["held_out"] == len(found) == 2 * int(mine.sum())
        assert g["share"] == pytest.approx([(found <= 2).mean(), ((found > 2) & (found <= 5)).mean(), (found > 5).mean()])
        assert sum(g["share"]) == pytest.approx(1.0) and g["mean_error"] > 0
    assert gaps["bins_deg"] == ["<= 2", "(2, 5]", "> 5"] and (run / "gaps.png").read_bytes()[:4] == b"\x89PNG"
    assert gaps["ratio"] == pytest.approx(gaps["methods"]["active"]["mean_error"] / gaps["methods"]["random_regions"]["mean_error"])
