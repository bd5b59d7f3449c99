"""Pushing to a goal with the learned world model, against real references.

Each seed collects training pushes and held-out pushes with random commands
(the batch path of the simulator). The goals are the held-out pushes'
outcomes: the polyflap's final position and yaw, and what the push did
(slide, flip, none), so every goal is reachable. Each method picks one
command per goal, the command is pushed in the simulator, and the goal counts
as reached when the polyflap ends within ``--position-tol`` (2 cm) and
``--yaw-tol`` (15 degrees) of it with the goal's affordance. The methods:

- ``planner_cem``: :class:`curio.planning.GoalPlanner` (the cross-entropy
  method, ``--candidates`` in all) with the world model (trained on the
  seed's training pushes for ``--epochs``, a stack of ``--members`` models
  averaged, or loaded from ``--checkpoint``);
- ``planner_random``: the same model's best of the seed's candidate set
  (random shooting over ``--candidates`` commands);
- ``oracle``: the same candidate set simulated, the truly best one taken
  (the bound of choosing among these candidates);
- ``nearest_neighbour``: the training push whose recorded outcome is closest
  to the goal (its command pushed again gives that outcome: the physics is
  deterministic);
- ``random``: one random command of the candidate set.

Success rates and final errors are pooled over the goals of all seeds, with
95 % bootstrap intervals over goals (``torchrl.collectors.bootstrap_estimate``);
per-seed values are kept too. The planning time per goal with
``--timing-candidates`` candidates (1,000) is measured in the run (the median over ``--timed-goals`` goals,
one goal at a time): wall-clock and the process's CPU time (robust to other processes' load; it counts every
torch thread). Writes OUT/goal_benchmark.json, OUT/goal_benchmark.csv and
OUT/goal_benchmark.png (the first seed's goals, the planner's predicted and
achieved outcomes).

    python scripts/goal_benchmark.py --out runs/goals
    python scripts/goal_benchmark.py --goals 20 --train 60 --candidates 100 --seeds 2 --out /tmp/goals
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import argparse
import csv
import dataclasses
import io
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from curio.seeds import stream_seed
from curio._io import atomic_write_bytes, atomic_write_json, atomic_write_text, json_safe

METHODS = ("planner_cem", "planner_random", "oracle", "nearest_neighbour", "random")


@dataclasses.dataclass
class GoalBenchmarkConfig:
    """What the goal benchmark runs.

    Attributes:
        goals: goals (held-out pushes) per seed.
        seeds: seeds; each draws its own training pushes, goals and candidates.
        seed: the first seed (seeds ``seed .. seed + seeds - 1``).
        train: training pushes per seed (also the nearest neighbour's data).
        candidates: candidate commands per goal (the planners' and the oracle's).
        cem_iterations: CEM rounds (``candidates / cem_iterations`` per round).
        epochs: training epochs of the world model (at most; early stopping on a held-out fifth).
        members: models trained together as one stack (``LSTMWorldModel(num_models=members)``, each from its own
            initial weights), their forecasts averaged; 1: a single model.
        checkpoint: a world-model checkpoint to plan with instead of training one per seed.
        positions: the start positions the commands may use (default all 18).
        position_tol: metres within which a final position reaches its goal.
        yaw_tol: degrees within which a final yaw reaches its goal.
        timed_goals: goals planned one at a time to measure the planning time.
        timing_candidates: candidates per goal of the timed plans.
        resamples: bootstrap resamples of the intervals.
        out: the output folder.
        progress: show progress bars.
    """

    goals: int = 200
    seeds: int = 3
    seed: int = 0
    train: int = 300
    candidates: int = 1000
    cem_iterations: int = 4
    epochs: int = 60
    members: int = 1
    checkpoint: str | None = None
    positions: tuple[int, ...] | None = None
    position_tol: float = 0.02
    yaw_tol: float = 15.0
    timed_goals: int = 20
    timing_candidates: int = 1000
    resamples: int = 2000
    out: str = "goal_benchmark"
    progress: bool = True


def parse_args(argv: list[str] | None) -> GoalBenchmarkConfig:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    defaults = GoalBenchmarkConfig()
    for field in dataclasses.fields(GoalBenchmarkConfig):
        flag = "--" + field.name.replace("_", "-")
        default = getattr(defaults, field.name)
        if field.name == "progress":
            p.add_argument("--no-progress", dest="progress", action="store_false")
        elif field.name == "positions":
            p.add_argument(flag, type=int, nargs="+", default=None)
        elif field.name == "checkpoint":
            p.add_argument(flag, default=None)
        else:
            p.add_argument(flag, type=type(default), default=default)
    cfg = GoalBenchmarkConfig(**vars(p.parse_args(argv)))
    for name in ("goals", "seeds", "train", "candidates", "cem_iterations", "epochs", "members", "timed_goals", "timing_candidates",
                 "resamples"):
        if getattr(cfg, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive int, got {getattr(cfg, name)}")
    if cfg.seed < 0:
        p.error(f"--seed must be >= 0, got {cfg.seed}")
    for name in ("candidates", "timing_candidates"):
        if getattr(cfg, name) < cfg.cem_iterations:
            p.error(f"--{name.replace('_', '-')} ({getattr(cfg, name)}) must be at least --cem-iterations ({cfg.cem_iterations})")
    if cfg.train < 5:
        p.error(f"--train must be at least 5 (a fifth is held out to stop the training), got {cfg.train}")
    if not (cfg.position_tol > 0 and cfg.yaw_tol > 0):
        p.error("--position-tol and --yaw-tol must be > 0")
    if cfg.checkpoint is not None and not Path(cfg.checkpoint).is_file():
        p.error(f"--checkpoint: no file at {cfg.checkpoint}")
    return cfg


def _int_seed(seed: int, use: str) -> int:
    """An int seed of the stream ``use`` of ``seed`` (:func:`curio.seeds.stream_seed`)."""
    return stream_seed(seed, use, bits=32)


def _pushes(commands: torch.Tensor, space, progress: bool, what: str):
    from curio.envs import rollout_pushes

    actions = torch.stack([space.action(c) for c in commands])
    if progress:
        print(f"simulating {len(actions)} {what}", file=sys.stderr)
    return rollout_pushes(actions, start_positions=space.start_positions, progress=progress)


def _train_model(train, cfg: GoalBenchmarkConfig, seed: int):
    from curio.world_models import fit, make_train_config, make_world_model

    config = make_train_config("default", max_epochs=cfg.epochs, patience=max(5, cfg.epochs // 5))
    stack = None if cfg.members == 1 else cfg.members
    model = make_world_model(config, num_models=stack,
                             generator=torch.Generator().manual_seed(_int_seed(seed, "world model weights")))
    n_test = max(1, len(train) // 5)
    fit_train, fit_test = train[n_test:], train[:n_test]
    if stack is not None:  # every member learns from the same pushes
        fit_train, fit_test = (d.expand(stack, *d.batch_size).clone() for d in (fit_train, fit_test))
    fit(model, fit_train, fit_test, config, generator=torch.Generator().manual_seed(_int_seed(seed, "training")),
        progress=cfg.progress)
    return model


def _labels(start: torch.Tensor, final: torch.Tensor) -> list[str]:
    from curio.envs import classify_outcomes

    return classify_outcomes(torch.stack([start.expand(len(final), 6), final], 1))


def _scores(final: torch.Tensor, goals: torch.Tensor, goal_labels: list[str], start: torch.Tensor,
            cfg: GoalBenchmarkConfig, cost) -> dict[str, torch.Tensor]:
    """Per goal: reached (pose within tolerance and the affordance right), the affordance right, the final errors and cost."""
    from curio.planning import goal_reached, yaw_error

    pose_goals = goals.clone()
    pose_goals[:, 3] = math.nan
    pose_ok = goal_reached(final, pose_goals, start, position_tolerance=cfg.position_tol, yaw_tolerance_deg=cfg.yaw_tol)
    affordance = torch.tensor([a == b for a, b in zip(_labels(start, final), goal_labels)], dtype=torch.bool)
    return {
        "success": (pose_ok & affordance).double(),
        "affordance_right": affordance.double(),
        "final_position_mm": 1000 * torch.linalg.vector_norm(final[:, :2] - goals[:, :2], dim=-1),
        "final_yaw_deg": torch.rad2deg(yaw_error(final[:, 5], goals[:, 2])),
        "final_cost": cost(final[:, None], goals)[:, 0],
    }


def _run_seed(seed: int, cfg: GoalBenchmarkConfig, space, checkpoint_model) -> dict[str, Any]:
    from curio.planning import GoalCost, GoalPlanner, PlannerOptions, PushOutcomeModel, stream_generator

    train_cmd = space.sampler(cfg.train, stream_generator(seed, "training commands"))
    goal_cmd = space.sampler(cfg.goals, stream_generator(seed, "goal commands"))
    cand_cmd = space.sampler(cfg.candidates, stream_generator(seed, "candidate commands"))
    train = _pushes(train_cmd, space, cfg.progress, "training pushes")
    held_out = _pushes(goal_cmd, space, cfg.progress, "held-out pushes")
    cands = _pushes(cand_cmd, space, cfg.progress, "candidate pushes (the oracle's)")
    model = checkpoint_model if checkpoint_model is not None else _train_model(train, cfg, seed)

    outcome = PushOutcomeModel.for_scene(model, space)
    start = outcome.polyflap_start
    final_of = lambda td: td["next", "polyflap_pose"][:, -1].double()  # noqa: E731
    goal_final = final_of(held_out)
    goal_labels = _labels(start, goal_final)
    goals = torch.cat([goal_final[:, [0, 1, 5]], torch.tensor([[1.0 if g == "flip" else 0.0] for g in goal_labels],
                                                                  dtype=torch.float64)], -1)
    cost = GoalCost(start, position_tolerance=cfg.position_tol, yaw_tolerance_deg=cfg.yaw_tol)

    # the candidate set: predicted once for every goal (random shooting), simulated once (the oracle)
    cand_true, cand_pred = final_of(cands), outcome(cand_cmd)
    pred_costs = cost(cand_pred.expand(cfg.goals, -1, 6), goals)
    true_costs = cost(cand_true.expand(cfg.goals, -1, 6), goals)
    pick_rs, pick_oracle = pred_costs.argmin(1), true_costs.argmin(1)
    pick_random = torch.randint(cfg.candidates, (cfg.goals,), generator=stream_generator(seed, "random method"))
    train_final = final_of(train)
    pick_nn = cost(train_final.expand(cfg.goals, -1, 6), goals).argmin(1)

    options = PlannerOptions(method="cem", population=cfg.candidates // cfg.cem_iterations, iterations=cfg.cem_iterations,
                             seed=_int_seed(seed, "planner"))
    planner = GoalPlanner(outcome, space, cost, options)
    plan = planner.plan(goals)
    cem_true = final_of(_pushes(plan.command, space, cfg.progress, "planned pushes"))

    finals = {"planner_cem": cem_true, "planner_random": cand_true[pick_rs], "oracle": cand_true[pick_oracle],
              "nearest_neighbour": train_final[pick_nn], "random": cand_true[pick_random]}
    scores = {m: _scores(f, goals, goal_labels, start, cfg, cost) for m, f in finals.items()}

    # planning time per goal, one goal at a time: random shooting over the whole budget, and CEM
    timing = {}
    n = cfg.timing_candidates
    for name, opts in (("random", PlannerOptions(method="random", population=n, seed=options.seed)),
                       ("cem", dataclasses.replace(options, population=n // cfg.cem_iterations))):
        p = GoalPlanner(outcome, space, cost, opts)
        p.plan(goals[:1])  # warm-up
        wall, cpu = [], []
        for g in goals[: cfg.timed_goals]:
            t, c = time.perf_counter(), time.process_time()
            p.plan(g[None])
            wall.append(1000 * (time.perf_counter() - t))
            cpu.append(1000 * (time.process_time() - c))
        timing[name] = statistics.median(wall)
        timing[name + "_cpu"] = statistics.median(cpu)
    return {"scores": scores, "goals": goals, "goal_labels": goal_labels, "planned": plan.outcome, "achieved": cem_true,
            "timing_ms": timing, "start": start}


def _summary(values: torch.Tensor, cfg: GoalBenchmarkConfig) -> dict[str, float]:
    from torchrl.collectors import bootstrap_estimate

    est = bootstrap_estimate(values.double(), statistic="mean", num_resamples=cfg.resamples,
                             generator=torch.Generator().manual_seed(_int_seed(cfg.seed, "bootstrap")))
    return {"mean": float(est["estimate"]), "ci_low": float(est["ci_low"]), "ci_high": float(est["ci_high"])}


def _figure(first: dict[str, Any], path: Path) -> Path:
    from matplotlib.figure import Figure

    goals, planned, achieved = first["goals"], first["planned"], first["achieved"]
    fig = Figure(figsize=(6.4, 5.2), layout="constrained")
    ax = fig.add_subplot()
    for g, a in zip(goals, achieved):
        ax.plot([g[0], a[0]], [g[1], a[1]], color="0.75", lw=0.7, zorder=1)
    ax.scatter(goals[:, 0], goals[:, 1], marker="o", facecolors="none", edgecolors="k", label="goal", zorder=2)
    ax.scatter(planned[:, 0], planned[:, 1], marker="x", color="tab:blue", label="planned (world model)", zorder=3)
    ax.scatter(achieved[:, 0], achieved[:, 1], marker=".", color="tab:red", label="achieved (simulator)", zorder=4)
    ax.scatter([first["start"][0]], [first["start"][1]], marker="s", color="tab:green", label="polyflap start", zorder=5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Goals and the CEM planner's final positions (first seed)", fontsize=10)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png", bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    from curio.envs import PushCommandSpace
    from curio.world_models import load_checkpoint

    space = PushCommandSpace(cfg.positions)
    checkpoint_model = load_checkpoint(cfg.checkpoint) if cfg.checkpoint else None
    seeds = list(range(cfg.seed, cfg.seed + cfg.seeds))
    t0 = time.perf_counter()
    runs = [_run_seed(s, cfg, space, checkpoint_model) for s in tqdm(seeds, desc="seeds", disable=not cfg.progress)]
    wall = time.perf_counter() - t0

    methods: dict[str, Any] = {}
    for m in METHODS:
        entry: dict[str, Any] = {}
        for metric in ("success", "affordance_right", "final_position_mm", "final_yaw_deg", "final_cost"):
            pooled = torch.cat([r["scores"][m][metric] for r in runs])
            entry[metric] = _summary(pooled, cfg)
            entry[metric]["per_seed"] = [float(r["scores"][m][metric].mean()) for r in runs]
        methods[m] = entry
    oracle = methods["oracle"]["success"]["mean"]
    ratios = {m: (methods[m]["success"]["mean"] / oracle if oracle > 0 else None) for m in METHODS}
    timing = {k: statistics.median(r["timing_ms"][k] for r in runs) for k in ("random", "cem", "random_cpu", "cem_cpu")}
    result = {
        "format": "curio.goal_benchmark",
        "config": dataclasses.asdict(cfg),
        "seeds": seeds,
        "goals_per_seed": cfg.goals,
        "goal_labels": {lab: sum(r["goal_labels"].count(lab) for r in runs) for lab in ("slide", "flip", "none")},
        "methods": methods,
        "success_ratio_to_oracle": ratios,
        "planning_ms_per_goal": {"candidates": cfg.timing_candidates, "random_shooting": timing["random"], "cem": timing["cem"],
                                 "random_shooting_cpu": timing["random_cpu"], "cem_cpu": timing["cem_cpu"],
                                 "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count()},
        "wall_seconds": wall,
        "load_average": os.getloadavg()[0],
    }
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "goal_benchmark.json", json_safe(result))
    rows = io.StringIO()
    w = csv.writer(rows)
    w.writerow(["method", "metric", "mean", "ci_low", "ci_high", *[f"seed_{s}" for s in seeds]])
    for m, entry in methods.items():
        for metric, v in entry.items():
            w.writerow([m, metric, v["mean"], v["ci_low"], v["ci_high"], *v["per_seed"]])
    atomic_write_text(out / "goal_benchmark.csv", rows.getvalue())
    _figure(runs[0], out / "goal_benchmark.png")

    print(f"{'method':<18} {'success':>22} {'affordance':>8} {'pos mm':>8} {'yaw deg':>8} {'/oracle':>8}")
    for m, entry in methods.items():
        s = entry["success"]
        ratio = ratios[m]
        print(f"{m:<18} {s['mean']:6.3f} [{s['ci_low']:.3f}, {s['ci_high']:.3f}] {entry['affordance_right']['mean']:10.3f} "
              f"{entry['final_position_mm']['mean']:8.1f} {entry['final_yaw_deg']['mean']:8.1f} "
              f"{'-' if ratio is None else f'{ratio:8.2f}'}")
    print(f"planning per goal, {cfg.timing_candidates} candidates (median wall / CPU of the process): random shooting "
          f"{timing['random']:.1f} / {timing['random_cpu']:.1f} ms, CEM {timing['cem']:.1f} / {timing['cem_cpu']:.1f} ms "
          f"(torch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.1f}); {wall:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
