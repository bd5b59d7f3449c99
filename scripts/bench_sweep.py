"""Benchmark: the quickstart's 9 curiosity loops (3 seeds x 3 methods) on the process pool and on Ray, side by side.

D_0, the held-out set and the offline models are made once (not timed); then
the same 9 loop jobs (``curio.experiments._curiosity._loop_job``, each from a
fresh folder) run on the local process pool and on a local Ray instance of
as many CPUs, in one run. Timed: from the engine's start (pool processes, or
``ray.init``) to the last loop's result, and Ray's start alone. Prints the
ratio Ray / pool (target: at most 1.2) and checks that both engines made the
same pushes. The default is the quickstart's settings; --iterations (and the
others) make a cheaper run.

    python scripts/bench_sweep.py                      # the full quickstart loops (about 15 min here)
    python scripts/bench_sweep.py --iterations 20      # a cheaper run
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from curio._cli import check_fields, parse_config
from curio._engine import make_engine
from curio._io import atomic_write_json
from curio._tensorfile import load_tensors
from curio.experiments import METHODS, CuriosityConfig
from curio.experiments._data import _prepare_data
from curio.experiments._loop import _loop_job


@dataclasses.dataclass
class BenchSweepConfig:
    """Time the quickstart's loops on the process pool and on Ray.

    Attributes:
        iterations: pushes per loop (the quickstart: 300).
        seeds: seeds (the quickstart: 3); each runs the 3 methods.
        d0_size: pushes in each seed's D_0 (made once, not timed).
        offline_max_epochs: epoch cap of the offline training (once, not timed).
        consolidate_epochs: epochs of each loop's consolidation pass (timed, part of a loop; 0: none).
        workers: processes of the pool and CPUs of the Ray instance (default: all cores).
        folder: where the data and the loops go ('' : a temporary folder, removed at the end).
        out: JSON file for the results ('' to skip).
    """

    iterations: int = 300
    seeds: int = 3
    d0_size: int = 500
    offline_max_epochs: int = 150
    consolidate_epochs: int = 0
    workers: int | None = None
    folder: str = ""
    out: str = "runs/bench_sweep.json"


def _jobs(cfg: CuriosityConfig, data: Path, loops: Path) -> list[tuple]:
    # The experiment's own loop jobs: offline model, D_0, the held-out set (the learning curves), config, method, seed, folder.
    return [(str(data / f"seed_{s}" / "offline.pt"), str(data / f"seed_{s}" / "d0"), str(data / "heldout"),
             dataclasses.asdict(cfg), m, s, str(loops / f"seed_{s}" / m)) for s in cfg.seed_list for m in METHODS]


def _time(kind: str, cfg: CuriosityConfig, jobs: list[tuple], workers: int) -> dict[str, float]:
    start = time.perf_counter()
    with make_engine(kind, workers=workers) as engine:
        started = time.perf_counter()
        for _ in engine.map_unordered(_loop_job, jobs):
            pass
        end = time.perf_counter()
    return {"seconds": end - start, "start_seconds": started - start, "loops_seconds": end - started}


def run(b: BenchSweepConfig) -> dict:
    workers = b.workers or os.cpu_count() or 1
    root = Path(b.folder) if b.folder else Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    try:
        cfg = CuriosityConfig(out=str(root / "data"), seeds=b.seeds, d0_size=b.d0_size, iterations=b.iterations,
                              offline_max_epochs=b.offline_max_epochs, consolidate_epochs=b.consolidate_epochs,
                              workers=workers, progress=False)
        t = time.perf_counter()
        _prepare_data(cfg, root / "data")
        print(f"D_0 and offline models (once, not timed): {time.perf_counter() - t:.1f} s", flush=True)
        rows = {}
        for kind, name in (("local", "process pool"), ("ray", "local Ray")):
            loops = root / kind
            shutil.rmtree(loops, ignore_errors=True)
            rows[name] = _time(kind, cfg, _jobs(cfg, root / "data", loops), workers)
            print(f"{name}: {rows[name]['seconds']:.1f} s", flush=True)
        same = all(
            torch.equal(load_tensors(root / "local" / f"seed_{s}" / m / "result.pt", kind="curio.curiosity_loop_result")
                        ["pushes"]["action"],
                        load_tensors(root / "ray" / f"seed_{s}" / m / "result.pt", kind="curio.curiosity_loop_result")
                        ["pushes"]["action"])
            for s in cfg.seed_list for m in METHODS)
    finally:
        if not b.folder:
            shutil.rmtree(root, ignore_errors=True)
    pool, ray = rows["process pool"], rows["local Ray"]
    result = {"config": dataclasses.asdict(b), "workers": workers, "loops": b.seeds * len(METHODS), "rows": rows,
              "ratio_ray_to_pool": ray["seconds"] / pool["seconds"],
              "ratio_ray_to_pool_without_start": ray["loops_seconds"] / pool["loops_seconds"],
              "same_pushes": same, "load_average": os.getloadavg()}
    return result


def main(argv: list[str] | None = None) -> None:
    try:
        b = parse_config(BenchSweepConfig, argv, description=__doc__.split("\n")[0])
        check_fields(b, {"iterations": "int>=1", "seeds": "int>=1", "d0_size": "int>=4", "offline_max_epochs": "int>=1",
                         "consolidate_epochs": "int>=0", "workers": "?int>=1"})
    except (TypeError, ValueError) as e:
        sys.exit(f"bench_sweep.py: error: {e}")
    r = run(b)
    print(f"\n{r['loops']} loops of {b.iterations} pushes on {r['workers']} workers")
    print(f"{'engine':<16}{'total s':>10}{'start s':>10}{'loops s':>10}{'ratio':>8}")
    pool = r["rows"]["process pool"]["seconds"]
    for name, row in r["rows"].items():
        print(f"{name:<16}{row['seconds']:>10.1f}{row['start_seconds']:>10.1f}{row['loops_seconds']:>10.1f}"
              f"{row['seconds'] / pool:>8.2f}")
    print(f"Ray / pool: {r['ratio_ray_to_pool']:.2f} (target <= 1.2); without the engines' start "
          f"{r['ratio_ray_to_pool_without_start']:.2f}; same pushes on both: {r['same_pushes']}; "
          f"load average {r['load_average'][0]:.1f}")
    if b.out:
        atomic_write_json(b.out, r)


if __name__ == "__main__":
    main(sys.argv[1:])
