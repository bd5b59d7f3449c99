"""Benchmark: one active-loop iteration against the cost of its physics and its arithmetic.

Runs the active loop (a torchrl Collector driving CuriosityPolicy, one
push per batch) from a world model fitted on a few pushes, at the
experiment's settings (32 updates of 16 pushes per push), and times each
iteration's parts side by side in one process:

- the push through the collector, and its physics alone: the same command's
  planned servo targets run by ``mujoco.rollout`` from the same initial state
  (:meth:`curio.envs.PushSimulator.simulate`, no planning, no reading); and
  two parts of the push that are not physics: the policy's choice of the
  command (the interest model's ``next_action``, within the push's time) and
  the command's planning (the joint-space plan, made again beside the loop);
- the learner's observe, and within it the region model's updates, and
  their pure arithmetic: the kernel's forward and backward passes of the
  same batches (no sampling, no features, no optimiser), on a copy of the
  model, run after the updates (its time, and the physics-only run's, are
  kept out of the iteration's).

Ratios: the push to its physics, the updates to their arithmetic, and the
iteration to physics plus arithmetic. ``--level push`` drives the environment
with one step per whole push (``make_push_env(level="push")``) instead of the
per-step one: the same pushes, the same numbers.

    python scripts/bench_curiosity.py --iterations 40
    python scripts/bench_curiosity.py --iterations 40 --level push
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import sys
import time

import numpy as np
import torch
from torchrl.collectors import Collector

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json
from curio.envs import EPISODE_STEPS, PushCommandSpace, PushSimulator, collect_dataset, make_push_env
from curio.intrinsic import CuriosityPolicy, LearnerOptions, RegionLearner
from curio.intrinsic import _curiosity
from curio.world_models import make_world_model

ROWS = ("push (collector)", "  its physics alone", "  its command's choice", "  its planning (IK)", "observe (all)", "  of which model updates", "    their arithmetic",
        "  of which error + IAC", "iteration", "physics + arithmetic")


@dataclasses.dataclass
class BenchCuriosityConfig:
    """Time the active loop.

    Attributes:
        iterations: active iterations to time.
        kappa: split threshold.
        updates_per_push: gradient updates per push (the experiment's 32).
        batch_size: pushes per update (the experiment's 16).
        seed: seed of the learner.
        level: the environment's step: 'step' (a control step, 30 Hz) or 'push' (a whole push).
        out: JSON file for the results ('' to skip).
    """

    iterations: int = 40
    kappa: int = 17
    updates_per_push: int = 32
    batch_size: int = 16
    seed: int = 0
    level: str = "step"
    out: str = "runs/bench_curiosity.json"


class _Arithmetic:
    """Times the region-model updates and, beside them, the kernel's forward and backward passes of the same batches."""

    def __init__(self) -> None:
        self.updates = self.arithmetic = self.aside = 0.0
        self._train = _curiosity.train_on_batches

    def __call__(self, model, optimizer, x, y, batches, **kwargs):
        t = time.perf_counter()
        out = self._train(model, optimizer, x, y, batches, **kwargs)
        start = time.perf_counter()
        self.updates += start - t
        copy = model.clone()
        xs, ys = x[batches.reshape(-1)].view(*batches.shape, *x.shape[1:]), y[batches.reshape(-1)].view(*batches.shape, *y.shape[1:])
        t = time.perf_counter()
        for xb, yb in zip(xs, ys):
            copy.sequence_sse_features(xb, yb).mean().backward()
        self.arithmetic += time.perf_counter() - t
        self.aside += time.perf_counter() - start  # the measuring's own time, kept out of observe's
        return out


def run(cfg: BenchCuriosityConfig) -> dict:
    torch.set_num_threads(1)
    model = make_world_model(generator=torch.Generator().manual_seed(cfg.seed))
    model.fit_normalization(collect_dataset(8, seed=cfg.seed, num_workers=1, progress=False))
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=cfg.kappa, updates_per_push=cfg.updates_per_push,
                            batch_size=cfg.batch_size), seed=cfg.seed)
    timer = _Arithmetic()
    _curiosity.train_on_batches = timer  # the learner's updates, timed with their arithmetic beside them
    choosing = [0.0]
    next_action = learner.next_action

    def timed_next_action() -> torch.Tensor:
        t = time.perf_counter()
        out = next_action()
        choosing[0] += time.perf_counter() - t
        return out

    learner.next_action = timed_next_action  # type: ignore[method-assign]
    sim = PushSimulator()
    frames = EPISODE_STEPS if cfg.level == "step" else 1
    collector = Collector(make_push_env(level=cfg.level), CuriosityPolicy(learner), frames_per_batch=frames,
                          total_frames=frames * cfg.iterations)
    per: dict[str, list[float]] = {name: [] for name in ROWS}
    choosing[0] = 0.0  # (the collector's probe call while it was built is not an iteration's)
    t = time.perf_counter()
    try:
        for batch in collector:
            push = time.perf_counter() - t
            choice, choosing[0] = choosing[0], 0.0
            before = (timer.updates, timer.arithmetic, timer.aside)
            t = time.perf_counter()
            learner.observe(batch.reshape(-1).exclude("collector") if cfg.level == "step" else batch["next", "push"][0])
            observe = time.perf_counter() - t - (timer.aside - before[2])
            updates, arithmetic = timer.updates - before[0], timer.arithmetic - before[1]
            t = time.perf_counter()
            plans = sim.plans(batch["action"][:1])
            planning = time.perf_counter() - t
            state0, control = sim.initial_states(plans), sim.controls(plans)
            t = time.perf_counter()
            sim.simulate(state0, control)
            physics = time.perf_counter() - t
            for name, sec in zip(ROWS, (push, physics, choice, planning, observe, updates, arithmetic, observe - updates, push + observe,
                                        physics + arithmetic)):
                per[name].append(sec)
            t = time.perf_counter()
    finally:
        collector.shutdown()
        sim.close()
        _curiosity.train_on_batches = timer._train
    n = cfg.iterations
    rows = {name: float(np.mean(v)) for name, v in per.items()}
    ratios = {"push / its physics": rows["push (collector)"] / rows["  its physics alone"],
              "updates / their arithmetic": rows["  of which model updates"] / rows["    their arithmetic"],
              "iteration / (physics + arithmetic)": rows["iteration"] / rows["physics + arithmetic"]}
    print(f"active loop ({cfg.level} env), {n} iterations, kappa {cfg.kappa}, {cfg.updates_per_push} updates x batch {cfg.batch_size}; "
          f"{len(learner.models)} regions at the end")
    print(f"{'part':<28}{'ms/iteration':>14}{'ratio to push':>15}")
    for name, sec in rows.items():
        print(f"{name:<28}{sec * 1000:>14.1f}{sec / rows['push (collector)']:>15.2f}")
    for name, r in ratios.items():
        print(f"{name:<36}{r:>8.2f}")
    summary = {"config": dataclasses.asdict(cfg), "seconds_per_iteration": rows, "ratios": ratios,
               "per_iteration_seconds": per, "regions": len(learner.models), "cores": os.cpu_count()}
    if cfg.out:
        atomic_write_json(cfg.out, summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    try:
        cfg = parse_config(BenchCuriosityConfig, argv, description=__doc__.split("\n")[0])
        check_fields(cfg, {"iterations": "int>=1", "kappa": "int>=2", "updates_per_push": "int>=1", "batch_size": "int>=1",
                           "seed": "int>=0"})
        if cfg.level not in ("step", "push"):
            raise ValueError(f"--level must be 'step' or 'push', got {cfg.level}")
    except (TypeError, ValueError) as e:
        sys.exit(f"bench_curiosity.py: error: {e}")
    run(cfg)


if __name__ == "__main__":
    main(sys.argv[1:])
