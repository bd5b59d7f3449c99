from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_script_runs_end_to_end(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train_world_model.py"), "--sizes", "20", "40", "--folds", "2",
         "--max-epochs", "3", "--synthetic", "--out", str(out), "--no-progress", "--kernel-threads", "2"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "cv_summary.json").read_text())
    assert set(summary["sizes"]) == {"20", "40"}
    for s in summary["sizes"].values():
        assert len(s["folds"]) == 2 and s["std_sse"] >= 0 and "mean_sse" in s
    assert summary["config"]["folds"] == 2 and summary["config"]["train"]["max_epochs"] == 3
    for name in ("fig4_sse_vs_size.png", "best_model.pt", "curves/size20_fold0.csv", "curves/size40_fold1.csv"):
        assert (out / name).is_file(), name
    assert (out / "curves" / "size40_fold1.csv").read_text().startswith("epoch,")
    assert any((out / "logs").rglob("*.csv"))
    machine = json.loads((out / "machine.json").read_text())  # the machine that made these numbers, once
    assert len(machine) == 1 and machine[0]["resumed"] is False and machine[0]["cores"] >= 1


def test_script_main_is_callable(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import train_world_model
    finally:
        sys.path.pop(0)
    summary = train_world_model.main(["--sizes", "10", "--folds", "2", "--max-epochs", "1", "--synthetic",
                                      "--out", str(tmp_path), "--no-progress", "--no-figures", "--logger", "none"])
    assert list(summary["sizes"]) == ["10"]


def test_a_run_from_a_config_file_and_its_run_json_runs_again(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import train_world_model
    finally:
        sys.path.pop(0)
    (tmp_path / "wm.toml").write_text("[data]\nsizes = [10]\nfolds = 2\nsynthetic = true\n[training]\nmax_epochs = 1\n"
                                      "[run]\nprogress = false\nfigures = false\nlogger = \"none\"\n")
    first = train_world_model.main(["--config", str(tmp_path / "wm.toml"), "--out", str(tmp_path / "a"), "--seed", "4"])
    assert first["config"]["folds"] == 2 and first["config"]["seed"] == 4
    again = train_world_model.main(["--config", str(tmp_path / "a" / "run.json"), "--out", str(tmp_path / "b")])
    assert again["sizes"]["10"]["mean_sse"] == first["sizes"]["10"]["mean_sse"]


def test_a_logger_whose_package_is_missing_is_refused_by_name(tmp_path):
    import importlib.util

    import pytest

    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import train_world_model
    finally:
        sys.path.pop(0)
    missing = next((m for m in ("mlflow", "wandb", "tensorboard") if importlib.util.find_spec(m) is None), None)
    if missing is None:
        pytest.skip("every optional logger is installed here")
    with pytest.raises(SystemExit, match=f"logger '{missing}' needs the {missing} package"):
        train_world_model.main(["--sizes", "10", "--folds", "2", "--synthetic", "--out", str(tmp_path / "x"),
                                "--logger", missing, "--no-progress"])
    assert not (tmp_path / "x").exists()  # refused before anything is written
