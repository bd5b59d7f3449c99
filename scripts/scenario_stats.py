"""How predictable each sector of a scenario is: outcome rates and the spread of repeated pushes.

For each sector (learnable, unlearnable, trivial) of the scenario: N random
pushes (a start position of the sector uniformly, theta in whole degrees of
[60, 120)) give the outcome rates and the mean distance the polyflap moved;
then K random commands of the sector, each pushed R times in a row, give how
far apart the final poses of identical commands land (the standard deviation
over the repeats of the final position, in mm, and of the final yaw, in
degrees, averaged over the commands) and how often the repeats agree on the
outcome. Writes OUT/scenario_stats.json.

    python scripts/scenario_stats.py --scenario distractor --n 200 --seed 0 --out runs/scenario
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import collections
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from curio._cli import parse_config
from curio._io import atomic_write_json
from curio.envs import (
    EPISODE_STEPS,
    SECTORS,
    HoldCommand,
    check_scenario,
    classify_outcome,
    command_to_action,
    make_push_env,
)


@dataclasses.dataclass
class ScenarioStatsConfig:
    """Measure a scenario's sectors.

    Attributes:
        scenario: the scenario ("paper" or "distractor").
        n: random pushes per sector.
        commands: distinct commands per sector for the repeat test.
        repeats: pushes of each of those commands.
        seed: seed of the commands and of the environment's perturbations.
        out: folder of scenario_stats.json.
        progress: show a progress bar.
    """

    scenario: str = "distractor"
    n: int = 200
    commands: int = 5
    repeats: int = 10
    seed: int = 0
    out: str = "runs/scenario"
    progress: bool = True


def _final(push) -> np.ndarray:
    return push.get(("next", "polyflap_pose"))[-1].double().numpy()


def run(cfg: ScenarioStatsConfig) -> dict:
    """Run the pushes and return (and write) the statistics."""
    from tqdm import tqdm

    scenario = check_scenario(cfg.scenario)
    env = make_push_env(scenario=scenario, seed=cfg.seed)
    rng = np.random.RandomState(cfg.seed + 1)
    sectors = [s for s in SECTORS if scenario.positions(s)]
    total = len(sectors) * (cfg.n + cfg.commands * cfg.repeats)
    bar = tqdm(total=total, desc="pushes", disable=not cfg.progress)
    start = time.perf_counter()
    result: dict = {"scenario": scenario.to_dict(), "config": dataclasses.asdict(cfg), "sectors": {}}
    for sector in sectors:
        positions = scenario.positions(sector)

        def push(position: int, theta: float):
            td = env.rollout(EPISODE_STEPS, HoldCommand(command_to_action(position, theta)))
            bar.update(1)
            return td

        outcomes, moved = collections.Counter(), []
        for _ in range(cfg.n):
            td = push(int(rng.choice(positions)), float(rng.randint(60, 120)))
            outcomes[classify_outcome(td)] += 1
            p = td.get(("next", "polyflap_pose")).double()
            moved.append(float(torch.linalg.vector_norm(p[-1, :2] - p[0, :2])) * 1000)
        pos_sd, yaw_sd, agree = [], [], []
        for _ in range(cfg.commands):
            position, theta = int(rng.choice(positions)), float(rng.randint(60, 120))
            finals, labels = [], []
            for _ in range(cfg.repeats):
                td = push(position, theta)
                finals.append(_final(td))
                labels.append(classify_outcome(td))
            f = np.stack(finals)
            pos_sd.append(float(np.sqrt(f[:, :2].var(0).sum())) * 1000)
            yaw_sd.append(math.degrees(float(f[:, 5].std())))
            agree.append(collections.Counter(labels).most_common(1)[0][1] / cfg.repeats)
        result["sectors"][sector] = {
            "positions": list(positions),
            "n": cfg.n,
            "outcome_rates": {k: outcomes[k] / cfg.n for k in ("slide", "flip", "none")},
            "mean_moved_mm": float(np.mean(moved)),
            "repeat_position_sd_mm": float(np.mean(pos_sd)),
            "repeat_yaw_sd_deg": float(np.mean(yaw_sd)),
            "repeat_outcome_agreement": float(np.mean(agree)),
        }
    bar.close()
    result["seconds"] = time.perf_counter() - start
    atomic_write_json(Path(cfg.out) / "scenario_stats.json", result)
    print(f"scenario {scenario.name}: {total} pushes in {result['seconds']:.0f} s -> {Path(cfg.out) / 'scenario_stats.json'}")
    print(f"{'sector':12s} {'slide':>6s} {'flip':>6s} {'none':>6s} {'moved mm':>9s} {'rep. sd mm':>10s} "
          f"{'rep. sd deg':>11s} {'rep. agree':>10s}")
    for sector, s in result["sectors"].items():
        r = s["outcome_rates"]
        print(f"{sector:12s} {r['slide']:6.1%} {r['flip']:6.1%} {r['none']:6.1%} {s['mean_moved_mm']:9.1f} "
              f"{s['repeat_position_sd_mm']:10.2f} {s['repeat_yaw_sd_deg']:11.2f} {s['repeat_outcome_agreement']:10.1%}")
    return result


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(ScenarioStatsConfig, argv, description=__doc__.split("\n")[0])
    try:
        run(cfg)
    except ValueError as e:
        sys.exit(f"scenario_stats.py: error: {e}")


if __name__ == "__main__":
    main(sys.argv[1:])
