"""The active loop on an environment that is not the push (examples/curiosity_other_env.py)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "curiosity_other_env.py"


def _example():
    spec = importlib.util.spec_from_file_location("curiosity_other_env", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def summary():
    return _example().run(episodes=60, seed=0, kappa=12, window=30)


def test_the_loop_learns_the_learnable_half_and_not_the_noise(summary):
    held = summary["held_out"]
    # the region models predict the drift well and the noise no better than its spread
    assert held["learnable"]["avg_sse"] < 0.1 * held["unlearnable"]["avg_sse"]
    assert held["unlearnable"]["rmse"] > 0.4  # uniform noise on [-1, 1] has std 0.577
    first, last = summary["windows"][0], summary["windows"][-1]
    assert last["error_learnable"] < first["error_learnable"]
    assert last["error_unlearnable"] > 10 * last["error_learnable"]


def test_regions_grow_and_hold_every_episode(summary):
    assert summary["splits"] >= 2
    assert sum(r["n"] for r in summary["regions"]) == 60
    for r in summary["regions"]:
        assert all(-1.0 <= lo < hi <= 1.0 for lo, hi in zip(r["low"], r["high"]))


def test_learner_rejects_a_wrong_episode_length_and_space():
    ex = _example()
    env = ex.TransformedEnv(ex.DriftOrNoiseEnv(6), ex.InitTracker())
    learner = ex.make_learner(env, 6, seed=0, kappa=4)
    policy = ex.CuriosityPolicy(learner)
    episode = env.rollout(6, policy)
    assert learner.observe(episode)["region"] == 0
    with pytest.raises(ValueError, match="6 steps"):
        learner.observe(env.rollout(5, policy))
    with pytest.raises(ValueError, match="CommandSpace"):
        ex.RegionLearner(next(iter(learner.models.values())), object())


def test_the_example_script_prints_its_table():
    out = subprocess.run([sys.executable, str(EXAMPLE), "--episodes", "24"], capture_output=True, text=True,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].split()[:3] == ["episodes", "learnable", "share"]
    assert any(l.startswith("held-out   learnable") for l in lines)
    assert "curio.envs" not in out.stdout and "Initialized" not in out.stdout + out.stderr
