"""Benchmark: the cost of one active-loop iteration, part by part.

Runs the active loop (a torchrl Collector driving CuriosityPolicy, one
push per batch) from a world model fitted on a few pushes, and times each
iteration's parts side by side: the push itself (collector), the learner's
observe (buffer, error, IAC update and split search, the region model's
updates) and, within it, the model updates alone. Ratios are to the push.

    python scripts/bench_curiosity.py --iterations 40
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import os
import sys
import time

import torch
from torchrl.collectors import Collector

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json
from curio.envs import EPISODE_STEPS, PushCommandSpace, collect_dataset, make_push_env
from curio.intrinsic import CuriosityPolicy, LearnerOptions, RegionLearner
from curio.world_models import make_world_model


@dataclasses.dataclass
class BenchCuriosityConfig:
    """Time the active loop.

    Attributes:
        iterations: active iterations to time.
        kappa: split threshold.
        updates_per_push: gradient updates per push.
        batch_size: pushes per update.
        seed: seed of the learner.
        out: JSON file for the results ('' to skip).
    """

    iterations: int = 40
    kappa: int = 17
    updates_per_push: int = 4
    batch_size: int = 8
    seed: int = 0
    out: str = "runs/bench_curiosity.json"


def run(cfg: BenchCuriosityConfig) -> dict:
    torch.set_num_threads(1)
    model = make_world_model(generator=torch.Generator().manual_seed(cfg.seed))
    model.fit_normalization(collect_dataset(8, seed=cfg.seed, num_workers=1, progress=False))
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=cfg.kappa, updates_per_push=cfg.updates_per_push,
                            batch_size=cfg.batch_size), seed=cfg.seed)
    train = learner._train
    t_train = [0.0]

    def timed_train(region: int) -> None:
        t = time.perf_counter()
        train(region)
        t_train[0] += time.perf_counter() - t

    learner._train = timed_train  # type: ignore[method-assign]
    collector = Collector(make_push_env(), CuriosityPolicy(learner), frames_per_batch=EPISODE_STEPS,
                          total_frames=EPISODE_STEPS * cfg.iterations)
    t_push = t_observe = 0.0
    t = time.perf_counter()
    try:
        for batch in collector:
            t_push += time.perf_counter() - t
            t = time.perf_counter()
            learner.observe(batch.reshape(-1).exclude("collector"))
            t_observe += time.perf_counter() - t
            t = time.perf_counter()
    finally:
        collector.shutdown()
    n = cfg.iterations
    rows = {"push (collector)": t_push / n, "observe (all)": t_observe / n, "  of which model updates": t_train[0] / n,
            "  of which error + IAC": (t_observe - t_train[0]) / n, "iteration": (t_push + t_observe) / n}
    print(f"active loop, {n} iterations, kappa {cfg.kappa}, {cfg.updates_per_push} updates x batch {cfg.batch_size}; "
          f"{len(learner.models)} regions at the end")
    print(f"{'part':<28}{'ms/iteration':>14}{'ratio to push':>15}")
    for name, sec in rows.items():
        print(f"{name:<28}{sec * 1000:>14.1f}{sec / rows['push (collector)']:>15.2f}")
    summary = {"config": dataclasses.asdict(cfg), "seconds_per_iteration": rows, "regions": len(learner.models),
               "cores": os.cpu_count()}
    if cfg.out:
        atomic_write_json(cfg.out, summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    try:
        cfg = parse_config(BenchCuriosityConfig, argv, description=__doc__.split("\n")[0])
        check_fields(cfg, {"iterations": "int>=1", "kappa": "int>=2", "updates_per_push": "int>=1", "batch_size": "int>=1",
                           "seed": "int>=0"})
    except (TypeError, ValueError) as e:
        sys.exit(f"bench_curiosity.py: error: {e}")
    run(cfg)


if __name__ == "__main__":
    main(sys.argv[1:])
