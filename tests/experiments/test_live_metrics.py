"""A loop's metrics reach torchrl's loggers as they happen, once each, even across a SIGKILL and a resume."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from curio.experiments._metrics import check_logger, stream_logger

_LOOP = textwrap.dedent("""
    import os, signal, sys
    import torch
    import curio.experiments._loop as loop
    from curio.envs import collect_dataset, collect_pushes
    from curio.experiments import CuriosityConfig, run_loop
    from curio.world_models import LSTMWorldModel

    folder, kill_at = sys.argv[1], int(sys.argv[2])
    model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    model.fit_normalization(collect_pushes([2, 17, 1], [90.0, 70.0, 80.0], num_workers=1, progress=False))
    test = collect_dataset(4, seed=5, num_workers=1, progress=False, scenario="distractor")
    cfg = CuriosityConfig(out=folder, scenario="distractor", iterations=5, checkpoint_every=2, curve_every=1,
                          budgets=(5,), kappa=3, updates_per_push=1, batch_size=2, n_candidates=20,
                          consolidate_epochs=0, progress=False)
    score, calls = loop._score, [0]

    def killing_score(learner, data):  # dies, as a SIGKILL does, while scoring the push kill_at
        calls[0] += 1
        if calls[0] == kill_at + 1:
            os.kill(os.getpid(), signal.SIGKILL)
        return score(learner, data)

    loop._score = killing_score
    result = run_loop(model, cfg, "riac", 0, os.path.join(folder, "loop"), test=test)
    torch.save(result["curve"]["heldout_sse"].mean(1), os.path.join(folder, "curve.pt"))
""")


def _points(path: Path) -> list[tuple[int, float]]:
    return [(int(a), float(b)) for a, b in (line.split(",") for line in path.read_text().splitlines())]


def test_a_loop_killed_and_resumed_logs_every_point_once(tmp_path):
    """Killed while scoring push 4 (its checkpoint holds 2 pushes, its stream points 0-3), then resumed: each
    metric holds the points 0-5 once, and the held-out errors are the loop's curve."""
    run = [sys.executable, "-c", _LOOP, str(tmp_path)]
    killed = subprocess.run([*run, "4"], capture_output=True, text=True, timeout=600)
    assert killed.returncode == -9, killed.stderr[-3000:]
    stream = tmp_path / "loop" / "metrics" / "riac_seed0" / "scalars"
    assert [s for s, _ in _points(stream / "heldout_avg_sse.csv")] == [0, 1, 2, 3]  # logged as they happened
    resumed = subprocess.run([*run, "99"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    curve = torch.load(tmp_path / "curve.pt")
    held = _points(stream / "heldout_avg_sse.csv")
    assert [s for s, _ in held] == list(range(6))
    assert [v for _, v in held] == pytest.approx(curve.tolist(), rel=1e-12)
    for name in ("regions", "heldout_avg_sse/learnable", "share/unlearnable", "share/trivial"):
        steps = [s for s, _ in _points(stream / f"{name}.csv")]
        assert steps == (list(range(6)) if not name.startswith("share") else list(range(1, 6))), name
    shares = [sum(v for s, v in _points(stream / f"share/{x}.csv") if s == 5) for x in ("learnable", "unlearnable", "trivial")]
    assert sum(shares) == pytest.approx(1.0)


def test_a_logger_is_checked_before_anything_is_written(tmp_path):
    from curio.experiments import CuriosityConfig

    with pytest.raises(ValueError, match="CuriosityConfig.logger must be one of 'csv', 'tensorboard'"):
        CuriosityConfig(out=str(tmp_path), logger="stdout")
    try:
        import mlflow  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="logger 'mlflow' needs the mlflow package"):
            check_logger("mlflow")
    assert stream_logger("none", tmp_path, "x") is None and not any(tmp_path.iterdir())
