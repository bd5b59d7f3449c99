"""scripts/curiosity_collect.py end to end, as a subprocess with tiny settings, and --resume."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from matplotlib.image import imread

from curio.envs import load_dataset
from curio.experiments import load_config, load_loop_result, restore_learner
from curio.experiments._seeds import stream_seed
from curio.world_models import load_checkpoint, sequence_errors

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "curiosity_collect.py"


def test_curiosity_collect_script_runs_and_resumes(tmp_path, script_main):
    out = tmp_path / "cur"
    tiny = ["--seeds", "1", "--d0-size", "12", "--iterations", "6", "--test-size", "6", "--offline-max-epochs", "3",
            "--kappa", "3", "--n-candidates", "50", "--checkpoint-every", "2", "--consolidate-epochs", "4", "--consolidate-min-pushes", "1",
            "--workers", "1", "--no-progress"]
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
    _table_recomputed_from_the_run_folder(out, table)
    for fig, size in (("fig5_start_position_frequency.png", (8, 6)), ("fig6_region_frequency.png", (8, 3.2)),
                      ("fig7_region_progress.png", (8, 3.6)), ("partition.png", (6 * 2, 4.6))):  # a panel a method but random
        _check_png(out / fig, size)
    # The consolidation tuning on the finished run: "none" gives the run's numbers before its pass, exactly.
    tune = subprocess.run([sys.executable, str(REPO / "scripts" / "tune_consolidation.py"), "--run", str(out),
                           "--settings", "3:0.03:0.99:0", "4:0.01:0.98:0.5", "--workers", "1", "--no-progress"],
                          capture_output=True, text=True, timeout=600)
    assert tune.returncode == 0, tune.stderr[-3000:]
    tuned = json.loads((out / "consolidation_tuning.json").read_text())
    assert len(tuned["rows"]) == 3 * 3 and tuned["seeds"] == [0]
    for name in ("active", "random", "random_regions"):
        none = next(r for r in tuned["rows"] if r["method"] == name and r["setting"] == "none")
        assert none["heldout_avg_sse"] == pytest.approx(table[name]["before_consolidation"]["heldout_avg_sse"], rel=1e-6)
        assert none["avg_sse"] == pytest.approx(table[name]["before_consolidation"]["avg_sse"], rel=1e-6)
        other = next(r for r in tuned["rows"] if r["method"] == name and r["setting"] == "3:0.03:0.99:0")
        assert other["avg_sse"] != none["avg_sse"]
    assert (out / "consolidation_tuning.csv").read_text().count("\n") == 1 + 9
    # The refusals run in this process (each is refused before any work; a subprocess would only add its start).
    with pytest.raises(SystemExit, match="lr_decay"):
        script_main("tune_consolidation")(["--run", str(out), "--settings", "3:0.03:1.5:0", "--no-progress"])
    again = subprocess.run([sys.executable, str(SCRIPT), "--resume", str(out), "--no-progress"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads((out / "table1.json").read_text())["active"] == table["active"]
    curiosity_collect = script_main("curiosity_collect")
    with pytest.raises(SystemExit, match="holds a curiosity run; it is finished.*--overwrite"):
        curiosity_collect(["--out", str(out), *tiny[:-1], "--iterations", "7"])
    with pytest.raises(SystemExit, match="config.json missing"):
        curiosity_collect(["--resume", str(tmp_path / "nothing")])
    _copied_runs_resume_in_place(out, tmp_path, curiosity_collect)


def _table_recomputed_from_the_run_folder(out: Path, table: dict) -> None:
    """Table 1 from the run folder's own files: each machine's Avg SSE on D_0 u D_1 of the active loop (and held out)."""
    cfg = load_config(out)
    assert cfg.seed_list == [0]
    d0, offline = load_dataset(out / "seed_0" / "d0"), load_checkpoint(out / "seed_0" / "offline.pt")
    loops = {m: load_loop_result(out, m, 0) for m in ("active", "random", "random_regions")}
    union = torch.cat([d0, loops["active"]["pushes"]], 0)
    assert union.batch_size[0] == 12 + 6
    test = load_dataset(out / "heldout")
    mine = {"offline": (float(sequence_errors(offline, union).mean()), float(sequence_errors(offline, test).mean()))}
    for method, res in loops.items():
        ensemble = restore_learner(offline, cfg, method, res["learner"]).ensemble()
        mine[method] = (float(ensemble.sequence_errors(union).mean()), float(ensemble.sequence_errors(test).mean()))
    for name, (value, held) in mine.items():
        assert table["per_seed"][0][name]["avg_sse"] == pytest.approx(value, rel=1e-6), name
        assert table[name]["per_seed"] == pytest.approx([value], rel=1e-6), name
        assert table[name]["avg_sse"] == pytest.approx(value, rel=1e-6) and table[name]["std"] == 0.0, name  # one seed
        assert table[name]["heldout_avg_sse"] == pytest.approx(held, rel=1e-6), name
    assert mine["active"][0] != mine["offline"][0]


def _check_png(path: Path, size_in: tuple[float, float]) -> None:
    """A whole PNG of a drawn figure: the signature, RGBA pixels of about the figure's size at 110 dpi (cropped to
    what is drawn: measured 0.85-1.03 of it), not blank."""

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path.name
    pixels = imread(path)
    (height, width, channels), (w_in, h_in) = pixels.shape, size_in
    assert channels == 4 and 0.7 < width / (110 * w_in) < 1.15 and 0.7 < height / (110 * h_in) < 1.15, (path.name, pixels.shape)
    assert len(torch.unique(torch.as_tensor(pixels).reshape(-1, 4), dim=0)) > 10, path.name  # lines and text drawn


def _tree(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        h.update(str(p.relative_to(path)).encode() + (p.read_bytes() if p.is_file() else b""))
    return h.hexdigest()


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _copied_runs_resume_in_place(out: Path, tmp_path: Path, curiosity_collect) -> None:
    def run(*args):
        return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=600)

    original = _tree(out)
    moved = tmp_path / "elsewhere" / "copy"
    shutil.copytree(out, moved)
    (moved / "table1.json").unlink()
    shutil.rmtree(moved / "seed_0" / "random")
    again = run("--resume", moved, "--progress", "--workers", "1")  # flags that cannot change results may differ
    assert again.returncode == 0, again.stderr[-3000:]
    assert (moved / "table1.json").exists() and (moved / "seed_0" / "random" / "result.pt").exists()
    assert _tree(out) == original  # the original was not touched
    assert json.loads((moved / "table1.json").read_text())["random"] == json.loads((out / "table1.json").read_text())["random"]
    for flags, name in ((["--iterations", "50"], "--iterations"), (["--kappa", "3"], "--kappa"), (["--overwrite"], "--overwrite")):
        with pytest.raises(SystemExit, match="cannot be given with --resume") as refused:  # in-process: refused before any work
            curiosity_collect(["--resume", str(moved), *flags])
        assert name in str(refused.value)
    marker = tmp_path / "MARKER"
    (moved / "seed_0" / "active" / "result.pt").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(SystemExit, match="result.pt"):  # refused as corrupt, never unpickled
        curiosity_collect(["--resume", str(moved), "--no-progress"])
    assert not marker.exists()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "precious").write_text("x")
    with pytest.raises(SystemExit, match="not a curiosity run folder"):
        curiosity_collect(["--out", str(foreign), "--overwrite", "--seeds", "1"])
    assert (foreign / "precious").exists()


def test_curiosity_collect_script_runs_the_distractor_scenario_with_rival_methods(tmp_path, script_main):
    out = tmp_path / "dis"
    tiny = ["--seeds", "1", "--seed-offset", "3", "--d0-size", "8", "--iterations", "4", "--test-size", "9",
            "--offline-max-epochs", "2", "--kappa", "3", "--n-candidates", "20", "--updates-per-push", "2",
            "--batch-size", "2", "--checkpoint-every", "2", "--consolidate-epochs", "2", "--workers", "1",
            "--curve-every", "2", "--budgets", "2", "4", "--bootstrap-resamples", "100", "--no-progress",
            "--scenario", "distractor", "--methods", "active", "riac", "error_max", "random_regions"]
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), *tiny], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = json.loads((out / "table1.json").read_text())
    assert table["config"]["scenario"] == "distractor" and table["config"]["seed_list"] == [3]
    assert set(table) >= {"offline", "active", "riac", "error_max", "random_regions"} and "random" not in table
    meta = json.loads((out / "heldout" / "metadata.json").read_text())
    assert meta["scenario"]["name"] == "distractor" and meta["seed"] == stream_seed(0, "heldout")
    curves = json.loads((out / "curves.json").read_text())
    assert curves["points"] == [0, 2, 4] and curves["sectors"][0] == "all" and curves["seeds"] == [3]
    stats = json.loads((out / "statistics.json").read_text())
    assert stats["reference"] == "active" and stats["rivals"] == ["riac", "error_max", "random_regions"]
    assert set(stats["heldout"]) == {"2", "4"}  and "targets" not in stats
    assert "| 4 | all | riac |" in proc.stdout and (out / "statistics.md").read_text().startswith("### Paired")
    for name in ("curves.csv", "sector_shares.csv", "learning_curves.png", "sector_shares.png"):
        assert (out / name).stat().st_size > 100, name
    with pytest.raises(SystemExit, match="scenario"):  # in this process: refused before any work
        script_main("curiosity_collect")(["--out", str(tmp_path / "bad"), "--scenario", "maze"])
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("flags, message", [
    (["--unlearnable-positions", "1", "4"], "--unlearnable-positions must be None in the paper's scenario"),
    (["--scenario", "distractor", "--trivial-positions", "0"], "--trivial-positions"),
    (["--scenario", "distractor", "--unlearnable-positions", "2", "--trivial-positions", "2"], "disjoint"),
])
def test_curiosity_collect_refuses_bad_sector_positions_by_name(tmp_path, script_main, flags, message):
    with pytest.raises(SystemExit, match=message):  # refused before any work
        script_main("curiosity_collect")(["--out", str(tmp_path / "bad"), *flags])
    assert not (tmp_path / "bad").exists()


_TINY = ["--seeds", "1", "--d0-size", "12", "--iterations", "4", "--test-size", "4", "--offline-max-epochs", "1",
         "--kappa", "3", "--n-candidates", "10", "--consolidate-epochs", "0", "--workers", "1", "--no-progress",
         "--curve-every", "2", "--budgets", "2", "4"]


@pytest.mark.parametrize("flags, message", [
    (["--seeds", "1000000000"], r"--seeds must be an int in \[1, 10000\]"),
    (["--iterations", str(10**6 + 1)], r"--iterations must be an int in \[1, 1000000\]"),
    (["--test-size", str(10**7)], "--test-size"),
    (["--bootstrap-resamples", str(10**8)], "--bootstrap-resamples"),
    (["--d0-size", "3"], r"--d0-size must be an int in \[4, 1000000\]"),
    (["--curve-every", "0"], "--curve-every"),
    (["--curve-every", "9"], r"--curve-every must be at most --iterations \(4\)"),
    (["--budgets", "999"], r"--budgets must be points of the learning curves.*\[999\]"),
    (["--budgets", "3"], r"--budgets .*\[3\]"),
    (["--device", "meta"], "--device must be 'cpu', 'cuda' or 'cuda:N'"),
    (["--device", "cuda:9"], "--device"),
    (["--device", "banana"], "--device"),
    (["--offline", "NOPE"], "--offline must be a curio world-model checkpoint.*no such file"),
    (["--offline", "PICKLE"], "--offline must be a curio world-model checkpoint.*pickle"),
])
def test_curiosity_collect_refuses_bad_flags_by_name_before_writing_anything(tmp_path, script_main, flags, message):
    marker = tmp_path / "MARKER"
    (tmp_path / "evil.pt").write_bytes(pickle.dumps(_Payload(marker)))
    flags = [{"NOPE": str(tmp_path / "nope.pt"), "PICKLE": str(tmp_path / "evil.pt")}.get(f, f) for f in flags]
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match=message) as refused:
        script_main("curiosity_collect")(["--out", str(out), *_TINY, *flags])
    assert "CuriosityConfig." not in str(refused.value)
    assert not out.exists() and not marker.exists()


def test_curiosity_collect_refuses_cuda_without_a_device(tmp_path, script_main):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is here")
    with pytest.raises(SystemExit, match="--device must be 'cpu' here: no CUDA device"):
        script_main("curiosity_collect")(["--out", str(tmp_path / "out"), *_TINY, "--device", "cuda"])
    assert not (tmp_path / "out").exists()


def test_curiosity_collect_refuses_an_unreachable_ray_cluster_by_name(tmp_path):
    # a subprocess: in this process another test's Ray connection may be open, which an address would then have to name
    pytest.importorskip("ray")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "out"), *_TINY, "--ray", "notahost:1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "error: --ray 'notahost:1': cannot start or join Ray" in last and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_run_starts_from_a_config_file_and_its_saved_config_reproduces_it(tmp_path, script_main):
    """--config FILE (TOML, in sections) with a flag beside it; the run folder's config.json, given as --config,
    runs the same experiment in another folder: the same Table 1 rows."""
    (tmp_path / "tiny.toml").write_text("""
methods = ["random"]
[data]
d0_size = 8
test_size = 3
[world_model]
offline_max_epochs = 1
[learner]
iterations = 2
kappa = 3
n_candidates = 5
updates_per_push = 1
batch_size = 2
[consolidation]
consolidate_epochs = 0
[statistics]
curve_every = 1
budgets = [2]
bootstrap_resamples = 10
[run]
seeds = 1
workers = 1
progress = false
""")
    curiosity_collect = script_main("curiosity_collect")
    first, second = tmp_path / "first", tmp_path / "second"
    curiosity_collect(["--config", str(tmp_path / "tiny.toml"), "--out", str(first), "--seed-offset", "2"])
    cfg = load_config(first)
    assert (cfg.iterations, cfg.methods, cfg.seed_list, cfg.budgets) == (2, ("random",), [2], (2,))
    curiosity_collect(["--config", str(first / "config.json"), "--out", str(second), "--no-progress"])
    assert json.loads((second / "config.json").read_text())["config"] == json.loads((first / "config.json").read_text())["config"]
    rows = [json.loads((out / "table1.json").read_text())["per_seed"] for out in (first, second)]
    assert rows[0] == rows[1] and rows[0][0]["seed"] == 2
    with pytest.raises(SystemExit, match="--iterations, --kappa, .*cannot be given with --resume"):
        curiosity_collect(["--resume", str(first), "--config", str(tmp_path / "tiny.toml")])
    with pytest.raises(SystemExit, match="'itertions' is not a setting"):
        (tmp_path / "typo.toml").write_text("itertions = 3\n")
        curiosity_collect(["--config", str(tmp_path / "typo.toml"), "--out", str(tmp_path / "third")])
