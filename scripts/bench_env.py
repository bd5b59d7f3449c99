"""Benchmark: the same pushes in raw MuJoCo, dm_control, TorchRL and a 2-worker ParallelEnv.

Every variant runs the same model, the same commands and the same controller
(the task's cached joint-space plan: differential IK along the line, fed to
the position servos each 1/30 s), so the ratios show what each layer costs.
The raw loop also reads the two poses at 30 Hz, as any data collector must.
Optionally (--collect N) it also times ``collect_dataset`` on all cores.

    python scripts/bench_env.py --pushes 40 --out runs/bench_env.json
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import mujoco
import torch
from torchrl.envs import ParallelEnv

from curio._cli import parse_config
from curio._io import atomic_write_json
from curio.envs import EPISODE_STEPS, HoldCommand, actions_for, collect_dataset, make_push_env, sample_commands
from curio.envs.push import PUSH_STEPS, load


@dataclasses.dataclass
class BenchConfig:
    """Time pushes through each layer of the stack.

    Attributes:
        pushes: pushes per variant (a multiple of 2 for the ParallelEnv).
        repeats: timed repetitions per variant (the best is kept).
        seed: seed of the commands.
        collect: also time collect_dataset of this many pushes (0: skip).
        out: JSON file for the results ('' to skip).
    """

    pushes: int = 40
    repeats: int = 3
    seed: int = 0
    collect: int = 0
    out: str = "runs/bench_env.json"


def _best(fn, repeats: int) -> float:
    fn()  # warm-up: plans cached, workers started
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def run(cfg: BenchConfig) -> dict:
    torch.set_num_threads(1)
    positions, thetas = sample_commands(cfg.pushes, seed=cfg.seed)
    actions = actions_for(positions, thetas)

    dm_env = load()
    task, physics = dm_env.task, dm_env.physics
    m, d = physics.model.ptr, physics.data.ptr
    n_sub = round((1 / 30) / physics.model.opt.timestep)
    plans = [task.planner.plan(p, t) for p, t in zip(positions, thetas)]

    def raw() -> None:
        for plan in plans:
            dm_env.reset()
            physics.set_arm(plan.start_q)
            mujoco.mj_forward(m, d)
            for k in range(EPISODE_STEPS):
                d.ctrl[:] = plan.joint_targets[min(k, PUSH_STEPS)]
                for _ in range(n_sub):
                    mujoco.mj_step(m, d)
                physics.effector_pose(), physics.polyflap_pose()

    def dmc() -> None:
        for a in actions.numpy():
            dm_env.reset()
            for _ in range(EPISODE_STEPS):
                dm_env.step(a)

    env = make_push_env()

    def torchrl_env() -> None:
        for a in actions:
            env.rollout(EPISODE_STEPS, HoldCommand(a))

    penv = ParallelEnv(2, make_push_env)

    def parallel() -> None:
        for pair in actions.split(2):
            penv.rollout(EPISODE_STEPS, HoldCommand(pair))

    results = {}
    try:
        for name, fn in (("raw_mujoco", raw), ("dm_control", dmc), ("torchrl", torchrl_env), ("parallel_env_2", parallel)):
            seconds = _best(fn, cfg.repeats)
            results[name] = {"seconds": seconds, "pushes_per_s": cfg.pushes / seconds,
                             "steps_per_s": cfg.pushes * EPISODE_STEPS / seconds}
    finally:
        penv.close()
    base = results["raw_mujoco"]["seconds"]
    for r in results.values():
        r["time_ratio_to_raw"] = r["seconds"] / base
    print(f"{cfg.pushes} pushes of {EPISODE_STEPS} control steps ({n_sub} physics steps each), {os.cpu_count()} cores")
    print(f"{'variant':<16}{'pushes/s':>10}{'steps/s':>10}{'time / raw':>12}")
    for name, r in results.items():
        print(f"{name:<16}{r['pushes_per_s']:>10.1f}{r['steps_per_s']:>10.0f}{r['time_ratio_to_raw']:>12.2f}")
    summary = {"pushes": cfg.pushes, "episode_steps": EPISODE_STEPS, "physics_steps_per_control_step": n_sub,
               "cores": os.cpu_count(), "results": results}
    if cfg.collect:
        t = time.perf_counter()
        collect_dataset(cfg.collect, seed=cfg.seed, progress=False)
        summary["collect_dataset"] = {"pushes": cfg.collect, "seconds": time.perf_counter() - t}
        print(f"collect_dataset: {cfg.collect} pushes on all cores in {summary['collect_dataset']['seconds']:.1f} s")
    if cfg.out:
        atomic_write_json(cfg.out, summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    run(parse_config(BenchConfig, argv, description=__doc__.split("\n")[0]))


if __name__ == "__main__":
    main(sys.argv[1:])
