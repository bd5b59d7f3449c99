"""Benchmark: the same pushes in raw MuJoCo, dm_control, TorchRL, a 2-worker ParallelEnv, and the batch path.

Every per-step variant runs the same model, the same commands and the same
controller (the task's cached joint-space plan: differential IK along the
line, fed to the position servos each 1/30 s), so the ratios show what each
layer costs. The raw loop also reads the two poses at 30 Hz, as any data
collector must. Beside them, the same pushes through the whole-push
environment (``make_push_env(level="push")``: one TorchRL step per push,
simulated by ``mujoco.rollout``), alone and as a 2-worker ``ParallelEnv``,
and their physics alone (``physics_only``: ``mujoco.rollout`` of each push's
precomputed initial state and controls on the calling thread, one push at a
time); the last column is each row's time over that. The per-step rows are
timed in turn, one repetition of each after another, so that a change in the
machine's load falls on all of them alike.

The batch rows (``--batch-pushes``) time whole pushes in ``mujoco.rollout``'s
threads against the physics-only ceiling: ``mujoco.rollout`` of the same
pushes' precomputed initial states and controls on the same threads, with no
planning and no reading of poses. Every timed repetition of a batch row gets
commands never seen before (theta drawn continuously, a new seed each time),
so no plan comes from a cache: ``batch_*`` and ``collect_pushes_*`` include
all the planning a new dataset needs. ``collect_pushes_ray`` runs the pushes
as Ray tasks on a local Ray instance with as many CPUs as this machine has
cores (``--ray``; the instance's start is not timed). Optionally
(``--collect N``) it also times cold ``collect_dataset(N)`` calls (whole-degree
commands, plans cached by nothing before them, the simulator built inside the
timed call; run before the Ray row) against the physics-only ceiling of the
*same* N pushes (``mujoco.rollout`` of their precomputed states and controls,
timed before, between and after the collects: pushes differ about 3x in
physics cost, so the batch rows' ceiling, of other pushes, is printed beside
it but is not the yardstick), times the batch rows' ceiling again after them
(``physics_ceiling_N_again``, to show how far the machine's load drifted),
and prints the collect's CPU time per push by phase (planning, setup,
reading, assembling, the rollout threads' physics): CPU times, unlike wall
times, barely move when other processes share the cores, so the Python share
of the work is the figure to compare between busy machines.

    python scripts/bench_env.py --pushes 40 --batch-pushes 160 --out runs/bench_env.json
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import functools
import os
import sys
import time

import mujoco
import numpy as np
import torch
from torchrl.envs import ParallelEnv

from curio._cli import parse_config
from curio._io import atomic_write_json
from curio._engine import RayEngine, ray_available
from curio.envs import (
    EPISODE_STEPS,
    HoldCommand,
    PushSimulator,
    actions_for,
    collect_dataset,
    collect_pushes,
    make_push_env,
    sample_commands,
)
from curio.envs._batch import clear_simulators
from curio.envs.push import PUSH_STEPS, load


@dataclasses.dataclass
class BenchConfig:
    """Time pushes through each layer of the stack.

    Attributes:
        pushes: pushes per per-step variant (a multiple of 2 for the ParallelEnv).
        batch_pushes: pushes per batch-path variant (0: skip those rows).
        repeats: timed repetitions per variant (the best is kept).
        seed: seed of the commands.
        ray: also time collect_pushes on a local Ray instance (skipped without Ray).
        per_step: time the per-step variants (raw MuJoCo, dm_control, TorchRL, ParallelEnv).
        collect: also time collect_dataset of this many pushes (0: skip).
        out: JSON file for the results ('' to skip).
    """

    pushes: int = 40
    batch_pushes: int = 160
    repeats: int = 3
    seed: int = 0
    ray: bool = True
    per_step: bool = True
    collect: int = 0
    out: str = "runs/bench_env.json"


def _best(fn, repeats: int, cpu: list | None = None) -> float:
    """Best wall time of ``fn()`` over repetitions (after a warm-up); ``cpu`` gets the process CPU time of that repetition."""
    fn()  # warm-up: plans cached, workers started
    times = []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - t, time.process_time() - c))
    best = min(times)
    if cpu is not None:
        cpu.append(best[1])
    return best[0]


def _best_interleaved(fns: list, repeats: int) -> list[float]:
    """Best wall time of each of ``fns`` over repetitions taken in turn (one of each, then again), after a warm-up:
    a change in the machine's load during the run falls on every variant alike."""
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return [min(ts) for ts in times]


def _best_fresh(fn, make_input, repeats: int) -> float:
    """Best time of ``fn(make_input(k))`` over repetitions with new inputs (the input is made untimed)."""
    fn(make_input(-1))  # warm-up
    times = []
    for k in range(repeats):
        x = make_input(k)
        t = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t)
    return min(times)


def _fresh_commands(n: int, seed: int) -> tuple[list[int], list[float]]:
    """Commands no cache has seen: continuous theta."""
    return sample_commands(n, seed=seed, whole_degrees=False)


def time_collect(cfg: BenchConfig) -> dict:
    """One cold ``collect_dataset(cfg.collect)``: its simulator built and every plan made inside the timed call."""
    clear_simulators()
    t, cpu = time.perf_counter(), time.process_time()
    collect_dataset(cfg.collect, seed=cfg.seed, progress=False)
    seconds, cpu = time.perf_counter() - t, time.process_time() - cpu
    out = {"pushes": cfg.collect, "seconds": seconds, "pushes_per_s": cfg.collect / seconds, "cpu_seconds": cpu,
           "profile_ms_per_push": _profile(cfg.collect, cpu)}
    clear_simulators()
    return out


def time_collect_against_its_ceiling(cfg: BenchConfig, cores: int) -> dict:
    """Cold ``collect_dataset(cfg.collect)`` against the physics-only ceiling of *the same pushes*.

    The ceiling is ``mujoco.rollout`` of the same commands' precomputed initial states and
    controls on ``cores`` threads (one call, one push per job: the threads balanced as well as
    they can be). Pushes differ about 3x in physics cost, so a ceiling of other pushes (the
    batch rows') is no yardstick for these. The two alternate, ``cfg.repeats`` times each,
    ceiling first and last: every collect sits between two ceilings, and its ratio is to their
    mean (the load's drift cancels to first order). Reported: the best of each, their ratio,
    and the per-collect ratios.
    """
    with PushSimulator(nthread=cores) as sim:  # its own plan cache: the collects stay cold
        plans = sim.plans(actions_for(*sample_commands(cfg.collect, seed=cfg.seed)))
        state0, control = sim.initial_states(plans), sim.controls(plans)
        del plans
        out = sim.simulate(state0, control, chunk_size=1)  # warm-up, and the buffer the timed calls reuse

        ceiling_cpu: list[float] = []

        def ceiling(out: np.ndarray = out) -> float:
            t, c = time.perf_counter(), time.process_time()
            sim.simulate(state0, control, out, chunk_size=1)
            ceiling_cpu.append(time.process_time() - c)
            return time.perf_counter() - t

        ceilings, collects = [ceiling()], []
        for _ in range(cfg.repeats):
            collects.append(time_collect(cfg))
            ceilings.append(ceiling())
    del out
    n = cfg.collect
    best = min(collects, key=lambda c: c["seconds"])
    pair_ratios = [0.5 * (ceilings[i] + ceilings[i + 1]) / c["seconds"] for i, c in enumerate(collects)]
    return {**best, "collect_seconds": [c["seconds"] for c in collects],
            "same_pushes_ceiling_seconds": ceilings,
            "same_pushes_ceiling_pushes_per_s": n / min(ceilings),
            "ratio_to_same_pushes_ceiling": min(ceilings) / best["seconds"],
            "pair_ratios_to_same_pushes_ceiling": pair_ratios,
            # CPU, robust to other processes' load: the same physics alone against the whole collect
            "same_pushes_ceiling_cpu_ms_per_push": 1000 * min(ceiling_cpu) / n,
            "cpu_ratio_to_same_pushes_ceiling": min(ceiling_cpu) / min(c["cpu_seconds"] for c in collects)}


def run_batch(cfg: BenchConfig) -> tuple[dict, dict | None]:
    """The batch path, collect_pushes (local and Ray), collect_dataset and the physics-only ceiling, on the same cores.

    ``collect_dataset`` (``cfg.collect``) runs before the Ray row (no Ray process is about), and the
    ceiling on all cores is timed again after it: the two ceilings' difference shows how much the
    machine's load moved during the run.
    """
    n, cores = cfg.batch_pushes, os.cpu_count() or 1
    results: dict[str, dict] = {}

    def record(name: str, seconds: float) -> None:
        results[name] = {"seconds": seconds, "pushes_per_s": n / seconds}

    def fresh_actions(k: int) -> torch.Tensor:
        return actions_for(*_fresh_commands(n, 10_000 + 100 * cfg.seed + k))

    for threads in sorted({1, cores}):
        with PushSimulator(nthread=threads) as sim:
            plans = sim.plans(fresh_actions(-2))
            state0, control = sim.initial_states(plans), sim.controls(plans)
            out = sim.simulate(state0, control)  # the states array the timed calls write into again

            def ceiling(out=out):
                return sim.simulate(state0, control, out)

            cpu: list[float] = []
            record(f"physics_ceiling_{threads}", _best(ceiling, cfg.repeats, cpu))
            results[f"physics_ceiling_{threads}"]["cpu_ms_per_push"] = 1000 * cpu[0] / n
            if threads == cores:
                ceiling_inputs = (state0, control, out)
            del out
            record(f"batch_{threads}", _best_fresh(sim.rollout, fresh_actions, cfg.repeats))
    clear_simulators()

    def local(k: int) -> tuple:
        return _fresh_commands(n, 20_000 + 100 * cfg.seed + k)

    record("collect_pushes_local", _best_fresh(lambda c: collect_pushes(*c, progress=False), local, cfg.repeats))
    collect = None
    if cfg.collect:
        collect = time_collect_against_its_ceiling(cfg, cores)
        with PushSimulator(nthread=cores) as sim:
            record(f"physics_ceiling_{cores}_again", _best(lambda: sim.simulate(*ceiling_inputs), cfg.repeats))
        del ceiling_inputs
    if cfg.ray and ray_available():
        with RayEngine(num_cpus=cores) as engine:
            record("collect_pushes_ray", _best_fresh(lambda c: collect_pushes(*c, engine=engine, progress=False),
                                                     lambda k: _fresh_commands(n, 30_000 + 100 * cfg.seed + k),
                                                     cfg.repeats))
    ceiling = results[f"physics_ceiling_{cores}"]["pushes_per_s"]
    for r in results.values():
        r["ratio_to_ceiling"] = r["pushes_per_s"] / ceiling
    print(f"batch path: {n} pushes per run, physics step {1 / load().physics.model.opt.timestep:.0f} Hz, "
          f"ratios to the physics-only ceiling on {cores} threads")
    print(f"{'variant':<24}{'pushes/s':>10}{'/ ceiling':>11}")
    for name, r in results.items():
        print(f"{name:<24}{r['pushes_per_s']:>10.1f}{r['ratio_to_ceiling']:>11.3f}")
    if collect is not None:
        collect["ratio_to_ceiling"] = collect["pushes_per_s"] / ceiling
        collect["ceiling_cpu_ms_per_push"] = results[f"physics_ceiling_{cores}"]["cpu_ms_per_push"]
    return results, collect


def run(cfg: BenchConfig) -> dict:
    torch.set_num_threads(1)
    summary: dict = {"cores": os.cpu_count(), "physics_timestep": load().physics.model.opt.timestep}
    if cfg.per_step:
        summary.update(run_per_step(cfg))
    collect = None
    if cfg.batch_pushes:
        summary["batch_pushes"] = cfg.batch_pushes
        summary["batch"], collect = run_batch(cfg)
    elif cfg.collect:
        collect = time_collect_against_its_ceiling(cfg, os.cpu_count() or 1)
    if collect is not None:
        summary["collect_dataset"] = collect
        line = (f"collect_dataset: {cfg.collect} pushes on all cores, cold, best of {cfg.repeats} in "
                f"{collect['seconds']:.2f} s ({collect['pushes_per_s']:.1f} pushes/s)")
        if "ratio_to_ceiling" in collect:
            line += f", {collect['ratio_to_ceiling']:.3f} of the batch rows' ceiling (other pushes)"
        print(line)
        print(f"the same {cfg.collect} pushes' physics-only ceiling on all cores: best "
              f"{collect['same_pushes_ceiling_pushes_per_s']:.1f} pushes/s; collect_dataset / ceiling "
              f"{collect['ratio_to_same_pushes_ceiling']:.3f} (best against best); each collect against the "
              "mean of the ceilings before and after it: "
              + ", ".join(f"{r:.3f}" for r in collect["pair_ratios_to_same_pushes_ceiling"]))
        print(f"in CPU time (robust to other processes' load): the same pushes' physics alone "
              f"{collect['same_pushes_ceiling_cpu_ms_per_push']:.2f} ms per push, collect_dataset's whole process "
              f"{1000 * collect['cpu_seconds'] / cfg.collect:.2f}; ratio {collect['cpu_ratio_to_same_pushes_ceiling']:.3f}")
        prof = collect["profile_ms_per_push"]
        print("collect_dataset's CPU per push (ms; CPU time, so robust to other processes' load): "
              + ", ".join(f"{k} {v:.2f}" for k, v in prof.items() if k != "python_share")
              + f"; Python work / rollout threads' work {prof['python_share']:.3f}")
        if "ceiling_cpu_ms_per_push" in collect:
            print(f"the physics-only ceiling's CPU per push: {collect['ceiling_cpu_ms_per_push']:.2f} ms "
                  "(against the rollout threads' above: what sharing the cores with Python costs the physics)")
    if cfg.out:
        atomic_write_json(cfg.out, summary)
    return summary


def _profile(n: int, process_cpu: float) -> dict[str, float]:
    """CPU ms per push of the collect_dataset call just made, by phase (its simulators' counters)."""
    from curio.envs._batch import _SIMULATORS

    total = {k: sum(sim.cpu_seconds[k] for sim in _SIMULATORS) for k in ("plan", "setup", "read", "assemble", "rollout")}
    prof = {k: 1000 * v / n for k, v in total.items()}
    prof["other"] = 1000 * process_cpu / n - sum(prof.values())  # the simulator's construction, sampling, threads' waits
    prof["python_share"] = (prof["plan"] + prof["setup"] + prof["read"] + prof["assemble"]) / prof["rollout"]
    return prof


def run_per_step(cfg: BenchConfig) -> dict:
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
    whole = make_push_env(level="push")
    pwhole = ParallelEnv(2, functools.partial(make_push_env, level="push"))
    sim = PushSimulator()
    one_push = []
    for plan in sim.plans(actions):
        state0, control = sim.initial_states([plan]), sim.controls([plan])
        one_push.append((state0, control, sim.simulate(state0, control)))

    def parallel() -> None:
        for pair in actions.split(2):
            penv.rollout(EPISODE_STEPS, HoldCommand(pair))

    def whole_push() -> None:
        for a in actions:
            whole.rollout(1, HoldCommand(a))

    def parallel_whole_push() -> None:
        for pair in actions.split(2):
            pwhole.rollout(1, HoldCommand(pair))

    def physics_only() -> None:
        for state0, control, out in one_push:
            sim.simulate(state0, control, out)

    variants = {"raw_mujoco": raw, "dm_control": dmc, "torchrl": torchrl_env, "parallel_env_2": parallel,
                "physics_only": physics_only, "torchrl_whole_push": whole_push, "parallel_whole_push_2": parallel_whole_push}
    results = {}
    try:
        for seconds, name in zip(_best_interleaved(list(variants.values()), cfg.repeats), variants):
            results[name] = {"seconds": seconds, "pushes_per_s": cfg.pushes / seconds,
                             "steps_per_s": cfg.pushes * EPISODE_STEPS / seconds}
    finally:
        penv.close()
        pwhole.close()
        whole.close()
        sim.close()
    base, physics = results["raw_mujoco"]["seconds"], results["physics_only"]["seconds"]
    for r in results.values():
        r["time_ratio_to_raw"] = r["seconds"] / base
        r["time_ratio_to_physics"] = r["seconds"] / physics
    print(f"{cfg.pushes} pushes of {EPISODE_STEPS} control steps ({n_sub} physics steps each), {os.cpu_count()} cores")
    print(f"{'variant':<24}{'pushes/s':>10}{'steps/s':>10}{'time / raw':>12}{'/ physics':>11}")
    for name, r in results.items():
        print(f"{name:<24}{r['pushes_per_s']:>10.1f}{r['steps_per_s']:>10.0f}{r['time_ratio_to_raw']:>12.2f}"
              f"{r['time_ratio_to_physics']:>11.2f}")
    return {"pushes": cfg.pushes, "episode_steps": EPISODE_STEPS, "physics_steps_per_control_step": n_sub,
            "results": results}


def main(argv: list[str] | None = None) -> None:
    run(parse_config(BenchConfig, argv, description=__doc__.split("\n")[0]))


if __name__ == "__main__":
    main(sys.argv[1:])
