"""Collect a dataset of pushes with uniformly random commands, on all cores (or a Ray cluster).

Writes OUT/ (a memory-mapped TensorDict [n, 91] and metadata.json, see
``curio.envs.load_dataset``), OUT/summary.json (time, pushes/s, outcome
rates) and, with --render, OUT/pictures/{slide,flip}.png: the first slide and
the first flip of the dataset, rendered offscreen.

    python scripts/collect_dataset.py --n 500 --seed 0 --out runs/dataset
    python scripts/collect_dataset.py --n 100000 --engine ray --ray-address HEAD:6379 --out runs/big
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # --render draws offscreen: EGL where there is no display (before dm_control loads)

from curio._cli import check_fields, parse_config  # noqa: E402
from curio._io import atomic_write_json  # noqa: E402
from curio.envs import check_start_positions, collect_dataset, load_dataset_metadata, render_push  # noqa: E402


@dataclasses.dataclass
class CollectConfig:
    """Collect pushes into a dataset folder.

    Attributes:
        n: number of pushes.
        seed: seed of the random commands.
        out: the dataset folder to write.
        start_positions: allowed start positions (1-18; default all 18).
        workers: rollout threads (default: all cores); with --engine local, worker processes.
        engine: where the pushes run: this process's rollout threads (default), 'local'
            (curio's process pool) or 'ray' (Ray tasks; needs the curio[ray] extra).
        ray_address: the Ray cluster of --engine ray ('HOST:PORT'; default: start a local Ray).
        overwrite: replace the dataset at OUT (only a dataset folder that curio wrote).
        render: render the first slide and the first flip into OUT/pictures.
        progress: show a progress bar.
    """

    n: int = 500
    seed: int = 0
    out: str = "runs/dataset"
    start_positions: list[int] | None = None
    workers: int | None = None
    engine: str | None = None
    ray_address: str | None = None
    overwrite: bool = False
    render: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        check_fields(self, {"n": "int>=1", "seed": "int>=0", "out": "str", "workers": "?int>=1", "overwrite": "bool",
                            "render": "bool", "progress": "bool"})
        try:
            check_start_positions(self.start_positions)
        except ValueError as e:
            raise ValueError(f"--start-positions: {e}") from None


def run(cfg: CollectConfig) -> dict:
    """Collect, save, summarise and (optionally) render; returns the summary."""
    start = time.perf_counter()
    collect_dataset(cfg.n, seed=cfg.seed, out=cfg.out, start_positions=cfg.start_positions,
                    num_workers=cfg.workers, progress=cfg.progress, overwrite=cfg.overwrite, engine=cfg.engine,
                    ray_address=cfg.ray_address)
    seconds = time.perf_counter() - start
    meta = load_dataset_metadata(cfg.out)
    summary = {"n": cfg.n, "seconds": seconds, "pushes_per_second": cfg.n / seconds,
               "outcome_rates": meta["outcome_rates"], "config": dataclasses.asdict(cfg)}
    out = Path(cfg.out)
    atomic_write_json(out / "summary.json", summary)
    print(f"{cfg.n} pushes in {seconds:.1f} s ({cfg.n / seconds:.1f} pushes/s) -> {out}")
    print("outcomes: " + ", ".join(f"{k} {v:.1%}" for k, v in meta["outcome_rates"].items()))
    if cfg.render:
        for label in ("slide", "flip"):
            if label in meta["outcomes"]:
                i = meta["outcomes"].index(label)
                path = out / "pictures" / f"{label}.png"
                render_push(meta["positions"][i], meta["thetas_deg"][i], path)
                print(f"{label}: push {i} (position {meta['positions'][i]}, theta {meta['thetas_deg'][i]:g}) -> {path}")
    return summary


def main(argv: list[str] | None = None) -> None:
    try:
        cfg = parse_config(CollectConfig, argv, description=__doc__.split("\n")[0])
        run(cfg)
    except (OSError, ValueError, TypeError, ImportError) as e:
        sys.exit(f"collect_dataset.py: error: {e}")


if __name__ == "__main__":
    main(sys.argv[1:])
